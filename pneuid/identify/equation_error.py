"""Equation-error first guess of the valve maps and the delay (linear least squares).

From (5), the isothermal-equivalent net mass flow into a chamber is
ṁ = (V·Ṗ + P·V̇)/(R T); Ṗ comes from a Savitzky–Golay smoothed derivative of the logged pressure
and V from the geometry. The valve polynomial is linear in its increments δ ≥ 0 (see
:mod:`pneuid.identify.basis`), so for a given delay, cracking and saturation voltage the fit
is a non-negative least-squares problem; the delay and the voltages are found by grid search
around it. The result starts the output-error fit; it is biased (smoothing, no lag), which is
why it is only a first guess.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import nnls

from pneuid.identify import basis
from pneuid.identify.chamber import Segment, smooth_derivative

MAX_ROWS = 8_000
"""Rows of the regression per chamber (the samples are thinned evenly beyond this)."""


@dataclass
class EquationErrorResult:
    """First guess: delay, and per valve increments δ [kg/s], cracking and saturation voltage [V]."""

    delay_s: float
    deltas: list[np.ndarray]
    cracks: list[float]
    sats: list[float]
    rms_flow: list[float] = field(default_factory=list)
    """RMS equation error per chamber [kg/s]."""
    max_flow: float = 0.0
    """Largest |ṁ| seen in the data [kg/s]."""


@dataclass
class _Rows:
    t_index: np.ndarray   # sample index k of each row (within its segment)
    seg: np.ndarray       # segment number of each row
    p: np.ndarray         # smoothed pressure [Pa]
    mdot: np.ndarray      # equation-error flow [kg/s]
    p_supply: np.ndarray  # the row's run supply pressure [Pa]
    p_ambient: np.ndarray  # the row's run ambient pressure [Pa]


def _rows(segs: Sequence[Segment], window_s: float) -> _Rows:
    n_total = sum(s.n for s in segs)
    stride = max(1, int(np.ceil(n_total / MAX_ROWS)))
    ks, ss, ps, ms, sup, amb = [], [], [], [], [], []
    for j, s in enumerate(segs):
        ps_, dp = smooth_derivative(s.p_meas, s.dt, window_s)
        mdot = (dp + ps_ * s.hv) / s.g
        edge = max(2, int(round(window_s / s.dt / 2)))
        k = np.arange(edge, s.n - edge, stride)
        if k.size == 0:
            k = np.arange(s.n)
        ks.append(k)
        ss.append(np.full(k.size, j))
        ps.append(ps_[k])
        ms.append(mdot[k])
        sup.append(np.full(k.size, s.p_supply_Pa))
        amb.append(np.full(k.size, s.p_ambient_Pa))
    return _Rows(np.concatenate(ks), np.concatenate(ss), np.concatenate(ps), np.concatenate(ms),
                 np.concatenate(sup), np.concatenate(amb))


def delayed(u: np.ndarray, k: np.ndarray, shift: float) -> np.ndarray:
    """The zero-order-held command u delayed by ``shift`` samples, averaged over sample interval k.

    Linear interpolation between u[k−n] and u[k−n−1] (the model of :mod:`~pneuid.identify.chamber`).
    """
    return np.interp(k - shift, np.arange(len(u)), u, left=u[0], right=u[-1])


class _Chamber:
    """Equation-error regression of one chamber over all its segments.

    The state of the search (delay, cracking and saturation voltage of both valves) is kept
    here; the columns of the valve not being searched are cached with their normal-equation
    blocks, so one trial costs one valve's columns.
    """

    def __init__(self, segs: Sequence[Segment], d: int, m: int, x_ranges: tuple[tuple[float, float], tuple[float, float]],
                 variable: str, p_ref: float, keep: np.ndarray, window_s: float, crack: float, sat: float) -> None:
        self.segs = list(segs)
        self.d, self.m = d, m
        self.rows = _rows(self.segs, window_s)
        self.scale = max(float(np.max(np.abs(self.rows.mdot))), 1e-12)
        self.y = self.rows.mdot / self.scale
        self.yy = float(self.y @ self.y)
        self.keep = keep
        r = self.rows
        self._bw = []
        for k in (0, 1):
            fac, w = basis.pressure_feature(r.p, k == 0, variable, x_ranges[k][0], x_ranges[k][1], r.p_supply,
                                            r.p_ambient, p_ref)
            self._bw.append(np.stack(basis.bernstein(m, w), axis=1) * np.broadcast_to(fac, r.p.shape)[:, None])
        self.crack = [crack, crack]
        self.sat = [sat, sat]
        self.set_delay(0.0)

    def set_delay(self, tau: float) -> None:
        r = self.rows
        self.u = [np.empty(r.p.size), np.empty(r.p.size)]
        for j, s in enumerate(self.segs):
            sel = r.seg == j
            self.u[0][sel] = delayed(s.u_in, r.t_index[sel], tau / s.dt)
            self.u[1][sel] = delayed(s.u_out, r.t_index[sel], tau / s.dt)

    def columns(self, side: int, uc: float | None = None, us: float | None = None) -> np.ndarray:
        """Columns of one valve (side 0: supply, +; side 1: exhaust, −) at its current or given voltages."""
        uc = self.crack[side] if uc is None else uc
        us = self.sat[side] if us is None else us
        v = basis.unit_interval(self.u[side], uc, us)
        cv = np.stack(basis.tail_sums(basis.bernstein(self.d, v)), axis=1)
        X = (cv[:, :, None] * self._bw[side][:, None, :]).reshape(len(v), -1)[:, self.keep]
        return X if side == 0 else -X

    def solve(self, X: np.ndarray) -> tuple[np.ndarray, float]:
        """NNLS on the flow scaled to O(1); returns (δ [kg/s], residual sum of squares [(kg/s)²])."""
        return self._nnls(X.T @ X, X.T @ self.y)

    def _nnls(self, A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        # NNLS on the Cholesky factor of the normal equations: the same minimiser as on the rows.
        A = A.copy()
        A[np.diag_indices_from(A)] += 1e-10 * max(np.trace(A) / len(A), 1e-30)
        L = np.linalg.cholesky(A)
        rhs = np.linalg.solve(L, b)
        coef, rnorm = nnls(L.T, rhs, maxiter=50 * len(b))
        sse = max(rnorm**2 + self.yy - float(rhs @ rhs), 0.0)
        return coef * self.scale, sse * self.scale**2

    def current(self) -> tuple[np.ndarray, float]:
        return self.solve(np.hstack([self.columns(0), self.columns(1)]))

    def search(self, side: int) -> None:
        """Grid search of the cracking, then the saturation voltage of one valve (the other held)."""
        Xo = self.columns(1 - side)
        Aoo, bo = Xo.T @ Xo, Xo.T @ self.y
        nc = Xo.shape[1]

        def sse(uc: float, us: float) -> float:
            Xs = self.columns(side, uc, us)
            A = np.empty((2 * nc, 2 * nc))
            sl, ol = (slice(0, nc), slice(nc, 2 * nc)) if side == 0 else (slice(nc, 2 * nc), slice(0, nc))
            A[sl, sl] = Xs.T @ Xs
            A[sl, ol] = Xs.T @ Xo
            A[ol, sl] = A[sl, ol].T
            A[ol, ol] = Aoo
            b = np.empty(2 * nc)
            b[sl], b[ol] = Xs.T @ self.y, bo
            return self._nnls(A, b)[1]

        lo, hi = self.crack_range[side]
        self.crack[side] = _grid_min(lambda uc: sse(uc, self.sat[side]), lo, hi, 0.1, 0.02)
        lo, hi = self.sat_range
        self.sat[side] = _grid_min(lambda us: sse(self.crack[side], us), max(lo, self.crack[side] + 0.5), hi, 0.25, 0.05)


def _grid_min(fun: Callable[[float], float], lo: float, hi: float, coarse: float, fine: float) -> float:
    """Minimiser of a scalar function on a coarse grid over [lo, hi], refined on a fine grid around it."""
    if hi <= lo:
        return float(lo)
    grid = np.append(np.arange(lo, hi, coarse), hi)
    best = float(grid[int(np.argmin([fun(x) for x in grid]))])
    grid = np.arange(max(lo, best - coarse), min(hi, best + coarse) + 1e-9, fine)
    return float(grid[int(np.argmin([fun(x) for x in grid]))])


def equation_error(segs: Sequence[Segment], degree: tuple[int, int], x_ranges: Sequence[tuple[float, float]],
                   max_delay_s: float, crack_bounds: tuple[float, float] = (0.0, 5.0),
                   sat_bounds: tuple[float, float] = (5.5, 10.0), window_s: float = 0.004,
                   crack_cap: Sequence[float] | None = None, variable: str = "sqrt_ratio",
                   p_ref: float | None = None) -> EquationErrorResult:
    """Equation-error first guess of all four valve maps and the (shared) delay.

    Parameters
    ----------
    segs : sequence of Segment
        All chamber segments of the fit.
    degree : (d, m)
        Polynomial degree in the command and the pressure.
    x_ranges : 4 pairs
        Range of the pressure variable of each valve's polynomial.
    max_delay_s : float
        Upper end of the delay search [s].
    crack_bounds, sat_bounds : (float, float)
        Search ranges of the cracking and saturation voltages [V].
    window_s : float
        Savitzky–Golay window of the pressure derivative [s].
    crack_cap : 4 floats, optional
        Highest cracking voltage worth trying per valve (just below its largest command).
    variable : str
        Pressure variable (``"sqrt_ratio"``: the increments at σ = 0 are zero and not fitted).
    p_ref : float, optional
        Reference pressure of the coefficients (default: the first segment's supply pressure).

    Returns
    -------
    EquationErrorResult
    """
    d, m = degree
    caps = list(crack_cap) if crack_cap is not None else [crack_bounds[1]] * 4
    crack0 = float(np.clip(1.0, *crack_bounds))
    p_ref = float(segs[0].p_supply_Pa if p_ref is None else p_ref)
    keep = np.array([not (variable == "sqrt_ratio" and k == 0) for i in range(d) for k in range(m + 1)])
    chambers = []
    for c in (1, 2):
        cs = [s for s in segs if s.chamber == c]
        ch = _Chamber(cs, d, m, (tuple(x_ranges[2 * c - 2]), tuple(x_ranges[2 * c - 1])), variable, p_ref, keep,  # type: ignore[arg-type]
                      window_s, min(crack0, caps[2 * c - 2], caps[2 * c - 1]), sat_bounds[1])
        ch.crack_range = [(crack_bounds[0], max(min(crack_bounds[1], caps[2 * c - 2 + k]), crack_bounds[0])) for k in (0, 1)]
        ch.sat_range = sat_bounds
        chambers.append(ch)

    def cost(tau: float) -> float:
        total = 0.0
        for ch in chambers:
            ch.set_delay(tau)
            total += ch.current()[1]
        return total

    dt_min = min(s.dt for s in segs)
    coarse = np.arange(0.0, max_delay_s + 1e-12, max(5e-4, dt_min))
    tau = float(coarse[int(np.argmin([cost(t) for t in coarse]))])

    # Cracking and saturation voltages by coordinate search per valve, with the delay fixed; then
    # the delay again on the sample grid.
    for _ in range(2):
        for ch in chambers:
            ch.set_delay(tau)
            ch.search(0)
            ch.search(1)
        fine = np.arange(max(0.0, tau - 2e-3), min(max_delay_s, tau + 2e-3) + 1e-12, dt_min)
        tau = float(fine[int(np.argmin([cost(t) for t in fine]))])

    deltas: list[np.ndarray] = []
    rms = []
    nk = int(keep.sum())
    for ch in chambers:
        ch.set_delay(tau)
        coef, sse = ch.current()
        for part in (coef[:nk], coef[nk:]):
            full = np.zeros(keep.size)
            full[keep] = part
            deltas.append(full)
        rms.append(float(np.sqrt(sse / max(ch.rows.p.size, 1))))
    cracks = [ch.crack[k] for ch in chambers for k in (0, 1)]
    sats = [ch.sat[k] for ch in chambers for k in (0, 1)]
    return EquationErrorResult(tau, deltas, cracks, sats, rms, max(ch.scale for ch in chambers))
