"""The identification model of one chamber, simulated over logged commands (the output-error model).

For chamber i of one run the model is the paper's isothermal chamber equation (5) fed by the
valve polynomial NL, with the valve delay τ and (optionally) a first-order valve lag T:

    ũ(t) = u(t − τ)                      pure delay (the commands are zero-order held)
    T·ė = ũ − e                          lag of the valve opening (e = ũ when there is no lag)
    Ṗ_i = (R T_gas / V_i)·(q_in(e_in, P_i) − q_out(e_out, P_i)) − P_i·V̇_i/V_i

with q the valve maps of :mod:`pneuid.identify.basis` (each run with its own P_s, P_a, T_gas and
geometry).

V_i and V̇_i come from the run's geometry and its measured (or blocked) position. One sample step
of length h = Δt:

- delay: τ = x·h with a real x = n + f. The command applied over step k is
  ũ_k = Σ_j B₂(x − j)·u[k − j], B₂ the quadratic B-spline (support ±1.5 samples, weights summing
  to one, centroid exactly x). This is the linear interpolation of the zero-order-held command
  (its exact average over the sample interval) followed by a one-sample moving average. Linear
  interpolation alone makes the fit's cost kinked at every integer delay (where the optimum of a
  log taken on the command's own sample grid tends to sit, and a Gauss–Newton line search
  stalls); the B-spline makes it C¹ in τ at the price of an extra smoothing of h²/12 in variance,
  negligible beside the valve lag. TAPS taps j = n−1 … n+TAPS−2 serve −0.5 ≤ f ≤ TAPS − 2.5 (2.8 ms
  at 5 kHz), so a fit moves the integer n only when τ reaches the edge of that window;
- lag: exact exponential, e(t_k + θh) = ũ + (e_k − ũ)·exp(−θh/T), evaluated at the RK4 stage times;
- pressure: one classical RK4 step;
- start: each segment starts at a sample after which all delayed commands are logged, from an
  initial pressure P0 that the fit estimates (nothing is assumed about commands before the log),
  with the lag at rest at the delayed command.

The step is one CasADi Function; ``mapaccum`` runs it over a chunk of samples and the chunk
function is compiled to native code (:func:`pneuid.runtime.compile.compile_function`, cached on disk).
A second variant carries the forward sensitivities S = ∂z/∂θ (z_{k+1} = F(z_k, θ),
S_{k+1} = F_z S_k + F_θ, exact derivatives by CasADi), which gives the residual Jacobian of the
Gauss–Newton fit in the same sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np
from scipy.signal import savgol_filter

from pneuid.config import R_AIR
from pneuid.identify import basis
from pneuid.models.ops import CASADI
from pneuid.runtime.compile import compile_function

CHUNK = 4096
"""Samples per compiled ``mapaccum`` call; longer segments call it repeatedly."""
TAPS = 16
"""Command taps per valve of the delay interpolation (u[k−n+1] … u[k−n−TAPS+2])."""
N_IN = 2 * TAPS + 2
"""Rows of the per-sample input: the taps of both valves, R·T/V and V̇/V."""
N_CONST = 8
"""Constants of a segment: variable range of both valves, step h, P_s, P_a, P_ref."""
F_RANGE = (-0.5, TAPS - 2.5)
"""Range of the delay offset f = τ/h − n served by one tap window (TAPS − 2 samples wide)."""
INPUT_CACHE_MAX = 4_000_000
"""Largest per-segment input matrix (elements) kept between evaluations (the window's taps)."""
F_CENTRE = (TAPS - 3) // 2
"""A new window is placed with τ/h − n in [F_CENTRE, F_CENTRE + 1): room on both sides."""


def bspline2(t: Any, ops: SimpleNamespace = CASADI) -> Any:
    """Quadratic B-spline B₂(t) (support |t| < 1.5, C¹, ∫ = 1)."""
    a = abs(t)
    inner = 0.75 - a * a
    outer = 0.5 * ops.fmax(1.5 - a, 0.0) ** 2
    return ops.where(a <= 0.5, inner, outer)


def tap_weights(f: Any, ops: SimpleNamespace = CASADI) -> list[Any]:
    """Weights of taps u[k−n+1], u[k−n], …, u[k−n−TAPS+2] for τ/h = n + f."""
    return [bspline2(f + 1.0 - i, ops) for i in range(TAPS)]


def layout(d: int, m: int) -> dict[str, slice | int]:
    """Indices of the per-chamber parameter vector θ_seg of the kernels.

    θ_seg = [δ_in (d(m+1)), u_c,in, u_s,in, δ_out (d(m+1)), u_c,out, u_s,out, f, T [s], P0 [Pa]];
    δ in kg/s, voltages in V, f = τ/h − n ∈ F_RANGE the delay's offset in its tap window.
    """
    nc = d * (m + 1)
    return {"d_in": slice(0, nc), "uc_in": nc, "us_in": nc + 1,
            "d_out": slice(nc + 2, 2 * nc + 2), "uc_out": 2 * nc + 2, "us_out": 2 * nc + 3,
            "f": 2 * nc + 4, "lag": 2 * nc + 5, "p0": 2 * nc + 6, "n": 2 * nc + 7}


@dataclass
class Segment:
    """The samples of one chamber of one run, prepared for the chamber model.

    Attributes
    ----------
    run : int
        Index of the run in the fit.
    run_name : str
    chamber : int
        1 or 2.
    dt : float
        Sample step h [s].
    u_in, u_out : ndarray
        Logged commands of the chamber's supply and exhaust valve [V].
    p_meas : ndarray
        Measured chamber pressure [Pa abs].
    g : ndarray
        R·T_gas/V_i per sample [Pa/kg].
    hv : ndarray
        V̇_i/V_i per sample [1/s] (zero for a blocked piston).
    volume : ndarray
        V_i per sample [m³].
    temperature_K : float
    p_supply_Pa, p_ambient_Pa : float
    """

    run: int
    run_name: str
    chamber: int
    dt: float
    u_in: np.ndarray
    u_out: np.ndarray
    p_meas: np.ndarray
    g: np.ndarray
    hv: np.ndarray
    volume: np.ndarray
    temperature_K: float
    p_supply_Pa: float
    p_ambient_Pa: float

    u_in_hist: np.ndarray | None = None
    """Commands before the first sample (oldest first), used by the delay; None: a run that starts here."""
    u_out_hist: np.ndarray | None = None
    start: int = 0
    """Index of the first sample in the original run."""
    p0_guess: float | None = None
    """Smoothed measured pressure at the first sample [Pa] (the initial-pressure guess)."""

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.p_meas)

    @property
    def label(self) -> str:
        """``<run>:p<chamber>``."""
        return f"{self.run_name}:p{self.chamber}"

    def initial_pressure(self) -> float:
        """Initial-pressure guess [Pa]: the smoothed measurement at the first sample."""
        if self.p0_guess is not None:
            return float(self.p0_guess)
        return float(np.mean(self.p_meas[: max(1, min(10, self.n))]))

    def noise_std(self) -> float:
        """Robust estimate of the pressure-sensor noise σ [Pa] (MAD of second differences)."""
        if self.n < 5:
            return 0.0
        d2 = np.diff(self.p_meas, 2)
        return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))

    def trim(self, k0: int) -> Segment:
        """The segment from sample k0 on; the earlier commands become the delay's history.

        The simulation then starts at k0 from a fitted initial pressure, and the delayed commands
        it needs are all logged: no assumption about commands before the log is made.
        """
        k0 = int(min(max(k0, 0), self.n - 1))
        ps, _ = smooth_derivative(self.p_meas, self.dt, 0.002)

        def hist(h: np.ndarray | None, u: np.ndarray) -> np.ndarray:
            parts = ([] if h is None else [h]) + [u[:k0]]
            return np.concatenate(parts) if parts else np.zeros(0)

        return Segment(self.run, self.run_name, self.chamber, self.dt, self.u_in[k0:], self.u_out[k0:],
                       self.p_meas[k0:], self.g[k0:], self.hv[k0:], self.volume[k0:], self.temperature_K,
                       self.p_supply_Pa, self.p_ambient_Pa, hist(self.u_in_hist, self.u_in),
                       hist(self.u_out_hist, self.u_out), self.start + k0, float(ps[k0]))

    def inputs(self, n: int, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Per-sample inputs of samples start…stop−1 for window n, shape (stop − start, N_IN), C-ordered.

        Columns: taps u_in[k−n+1], …, u_in[k−n−TAPS+2], the same for u_out, then R·T/V and V̇/V.
        Commands before the first sample come from the history; beyond it they are taken equal
        to the earliest known one (a run that starts at rest); a tap after the last sample repeats
        the last.
        """
        stop = self.n if stop is None else stop
        cache = self.__dict__.get("_inputs_cache")
        if cache is not None and cache[0] == n:
            return cache[1][start:stop]
        if start == 0 and stop == self.n and self.n * N_IN <= INPUT_CACHE_MAX:
            full_inputs = self._inputs(n, 0, self.n)
            self.__dict__["_inputs_cache"] = (n, full_inputs)
            return full_inputs
        return self._inputs(n, start, stop)

    def _inputs(self, n: int, start: int, stop: int) -> np.ndarray:
        out = np.empty((stop - start, N_IN))
        k = np.arange(start, stop)
        lags = n - 1 + np.arange(TAPS)
        for col, (u, h) in enumerate(((self.u_in, self.u_in_hist), (self.u_out, self.u_out_hist))):
            full = u if h is None or h.size == 0 else np.concatenate([h, u])
            off = len(full) - len(u)
            idx = np.clip(k[:, None] + off - lags[None, :], 0, len(full) - 1)
            out[:, col * TAPS:(col + 1) * TAPS] = full[idx]
        out[:, 2 * TAPS] = self.g[start:stop]
        out[:, 2 * TAPS + 1] = self.hv[start:stop]
        return out


def smooth_derivative(y: np.ndarray, dt: float, window_s: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky–Golay smoothed signal and its time derivative (quadratic, zero phase).

    Parameters
    ----------
    y : ndarray
        Uniformly sampled signal.
    dt : float
        Sample step [s].
    window_s : float
        Length of the smoothing window [s] (at least 5 samples).
    """
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n < 5:
        return y.copy(), (np.gradient(y, dt) if n > 1 else np.zeros(n))
    win = max(5, int(round(window_s / dt)) | 1)
    if win > n:
        win = n if n % 2 else n - 1
    ys = savgol_filter(y, win, 2, mode="interp")
    dy = savgol_filter(y, win, 2, deriv=1, delta=dt, mode="interp")
    return ys, dy


def segments_from_run(run: object, index: int, name: str) -> list[Segment]:
    """The two chamber segments of a logged :class:`pneuid.data.Run`.

    A free-piston run uses the measured position for V_i(x) and its smoothed derivative for V̇_i.
    """
    data = run.data  # type: ignore[attr-defined]
    meta = run.meta  # type: ignore[attr-defined]
    dt = float(run.dt)  # type: ignore[attr-defined]
    x = np.asarray(run.position(), dtype=float)  # type: ignore[attr-defined]
    if run.blocked:  # type: ignore[attr-defined]
        xs, vx = x, np.zeros_like(x)
    else:
        xs, vx = smooth_derivative(x, dt, 0.005)
    v1, v2 = meta.volumes(xs)
    dv1, dv2 = meta.volume_rates(vx)
    rt = R_AIR * float(meta.temperature_K)
    segs = []
    for c, vol, dvol in ((1, np.asarray(v1, float), np.asarray(dv1, float)), (2, np.asarray(v2, float), np.asarray(dv2, float))):
        vol = np.broadcast_to(vol, x.shape).astype(float)
        dvol = np.broadcast_to(dvol, x.shape).astype(float)
        segs.append(Segment(
            run=index, run_name=name, chamber=c, dt=dt,
            u_in=data[f"u{c}_in_V"].to_numpy(dtype=float), u_out=data[f"u{c}_out_V"].to_numpy(dtype=float),
            p_meas=data[f"p{c}_Pa"].to_numpy(dtype=float), g=rt / vol, hv=dvol / vol, volume=vol,
            temperature_K=float(meta.temperature_K), p_supply_Pa=float(meta.p_supply_Pa),
            p_ambient_Pa=float(meta.p_ambient_Pa)))
    return segs


class ChamberKernel:
    """The compiled chamber model for polynomial degree (d, m), with or without the valve lag.

    Use :func:`kernel` (cached per structure). :meth:`residuals` and :meth:`jacobian` run the
    model over a :class:`Segment`.
    """

    def __init__(self, d: int, m: int, lag: bool, variable: str = "sqrt_ratio", compiled: bool = True) -> None:
        if variable not in basis.VARIABLES:
            raise ValueError(f"unknown pressure variable {variable!r}")
        self.d, self.m, self.lag, self.variable = d, m, lag, variable
        self.idx = layout(d, m)
        self.npar = int(self.idx["n"])  # type: ignore[arg-type]
        self.nz = 3 if lag else 1
        step = self._step()
        self._plain, self.native = self._chunk(step, sens=False, compiled=compiled)
        self._sens, _ = self._chunk(step, sens=True, compiled=compiled)

    def _step(self) -> ca.Function:
        d, m, ix = self.d, self.m, self.idx
        x = ca.SX.sym("theta", self.npar)
        c = ca.SX.sym("c", N_CONST)
        inp = ca.SX.sym("in", N_IN)
        z = ca.SX.sym("z", self.nz)
        plo_i, phi_i, plo_o, phi_o, h, ps, pa, pref = (c[j] for j in range(N_CONST))
        nc = d * (m + 1)
        d_in = [x[j] for j in range(nc)]
        d_out = [x[nc + 2 + j] for j in range(nc)]
        uc_i, us_i, uc_o, us_o = x[ix["uc_in"]], x[ix["us_in"]], x[ix["uc_out"]], x[ix["us_out"]]
        w = tap_weights(x[ix["f"]])
        u_in = sum(w[i] * inp[i] for i in range(TAPS))
        u_out = sum(w[i] * inp[TAPS + i] for i in range(TAPS))
        g, hv = inp[2 * TAPS], inp[2 * TAPS + 1]
        P = z[0]

        def commands(theta: float) -> tuple[ca.SX, ca.SX]:
            if not self.lag:
                return u_in, u_out
            a = ca.exp(-theta * h / x[ix["lag"]])
            return u_in + (z[1] - u_in) * a, u_out + (z[2] - u_out) * a

        def basis_at(theta: float) -> tuple[list[ca.SX], list[ca.SX]]:
            ei, eo = commands(theta)
            vi = basis.unit_interval(ei, uc_i, us_i, CASADI)
            vo = basis.unit_interval(eo, uc_o, us_o, CASADI)
            return basis.tail_sums(basis.bernstein(d, vi)), basis.tail_sums(basis.bernstein(d, vo))

        def q(deltas: list[ca.SX], cv: list[ca.SX], p: ca.SX, lo: ca.SX, hi: ca.SX, supply: bool) -> ca.SX:
            fac, w = basis.pressure_feature(p, supply, self.variable, lo, hi, ps, pa, pref, CASADI)
            bw = basis.bernstein(m, w)
            return fac * sum(deltas[i * (m + 1) + k] * cv[i] * bw[k] for i in range(d) for k in range(m + 1))

        def rhs(p: ca.SX, cvs: tuple[list[ca.SX], list[ca.SX]]) -> ca.SX:
            return g * (q(d_in, cvs[0], p, plo_i, phi_i, True) - q(d_out, cvs[1], p, plo_o, phi_o, False)) - hv * p

        b0, b5, b1 = basis_at(0.0), basis_at(0.5), basis_at(1.0)
        k1 = rhs(P, b0)
        k2 = rhs(P + h / 2 * k1, b5)
        k3 = rhs(P + h / 2 * k2, b5)
        k4 = rhs(P + h * k3, b1)
        pn = P + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if self.lag:
            ei, eo = commands(1.0)
            zn = ca.vertcat(pn, ei, eo)
        else:
            zn = pn
        return ca.Function("chamber_step", [z, inp, x, c], [zn])

    def _chunk(self, step: ca.Function, sens: bool, compiled: bool) -> tuple[ca.Function, bool]:
        nz, npar = self.nz, self.npar
        z = ca.SX.sym("z", nz)
        x = ca.SX.sym("theta", npar)
        c = ca.SX.sym("c", N_CONST)
        inp = ca.SX.sym("in", N_IN)
        y = ca.SX.sym("y")
        zn = step(z, inp, x, c)
        if sens:
            S = ca.SX.sym("S", nz, npar)
            sn = ca.jacobian(zn, z) @ S + ca.jacobian(zn, x)
            zz = ca.vertcat(z, ca.vec(S))
            f = ca.Function("chamber_sens_step", [zz, inp, x, c, y],
                            [ca.vertcat(zn, ca.vec(sn)), ca.vertcat(z[0] - y, S[0, :].T)])
        else:
            zz = z
            f = ca.Function("chamber_plain_step", [zz, inp, x, c, y], [zn, z[0] - y])
        acc = f.mapaccum("acc", CHUNK)
        Z = ca.MX.sym("z", zz.shape[0])
        D = ca.MX.sym("D", N_IN, CHUNK)
        X = ca.MX.sym("theta", npar)
        C = ca.MX.sym("c", N_CONST)
        Y = ca.MX.sym("y", 1, CHUNK)
        zs, out = acc(Z, D, ca.repmat(X, 1, CHUNK), ca.repmat(C, 1, CHUNK), Y)
        tag = "s" if self.variable == "sqrt_ratio" else "p"
        name = f"pneuid_chamber_{'sens' if sens else 'sim'}_d{self.d}m{self.m}{tag}{'_lag' if self.lag else ''}_{CHUNK}"
        fun = ca.Function(name, [Z, D, X, C, Y], [zs[:, -1], out])
        return compile_function(fun, compiled)

    def _z0(self, seg: Segment, D0: np.ndarray, theta: np.ndarray, sens: bool) -> np.ndarray:
        # The lag starts at rest at the delayed command of the first sample (D0: its inputs).
        f = theta[self.idx["f"]]
        w, dw = self._weights(f)
        z = [theta[self.idx["p0"]]]
        if self.lag:
            z += [float(w @ D0[:TAPS]), float(w @ D0[TAPS:2 * TAPS])]
        z = np.asarray(z, dtype=float)
        if not sens:
            return z
        S = np.zeros((self.nz, self.npar))
        S[0, self.idx["p0"]] = 1.0
        if self.lag:
            S[1, self.idx["f"]] = float(dw @ D0[:TAPS])
            S[2, self.idx["f"]] = float(dw @ D0[TAPS:2 * TAPS])
        return np.concatenate([z, S.ravel(order="F")])

    def _weights(self, f: float) -> tuple[np.ndarray, np.ndarray]:
        if not hasattr(self, "_wfun"):
            fs = ca.SX.sym("f")
            w = ca.vertcat(*tap_weights(fs))
            self._wfun = ca.Function("tap_weights", [fs], [w, ca.jacobian(w, fs)])
        w, dw = self._wfun(f)
        return np.asarray(w).ravel(), np.asarray(dw).ravel()

    def _run(self, fun: ca.Function, seg: Segment, n_shift: int, theta: np.ndarray, consts: np.ndarray,
             sens: bool) -> np.ndarray:
        """Run ``fun`` chunk by chunk; returns its stacked outputs, shape (N, rows)."""
        n = seg.n
        rows = 1 + (self.npar if sens else 0)
        y = np.ascontiguousarray(seg.p_meas, dtype=float)
        out = np.empty((n, rows))
        allin = seg.inputs(n_shift) if seg.n * N_IN <= INPUT_CACHE_MAX else None
        z = self._z0(seg, (allin if allin is not None else seg.inputs(n_shift, 0, 1))[0], theta, sens)
        z_next = np.empty_like(z)
        th = np.ascontiguousarray(theta, dtype=float)
        cs = np.ascontiguousarray(consts, dtype=float)
        buf, evaluate = fun.buffer()
        buf.set_arg(2, memoryview(th))
        buf.set_arg(3, memoryview(cs))
        buf.set_res(0, memoryview(z_next))
        pad_d = np.empty((CHUNK, N_IN))
        pad_y = np.zeros(CHUNK)
        pad_o = np.empty((CHUNK, rows))
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            k = stop - start
            # CasADi's buffers are column-major: a C-ordered (k, N_IN) array is the (N_IN, k) input.
            DT = allin[start:stop] if allin is not None else seg.inputs(n_shift, start, stop)
            if k == CHUNK:
                dc, yc, oc = DT, y[start:stop], out[start:stop]
            else:
                pad_d[:k] = DT
                pad_d[k:] = DT[-1]
                pad_y[:k] = y[start:stop]
                dc, yc, oc = pad_d, pad_y, pad_o
            buf.set_arg(0, memoryview(z))
            buf.set_arg(1, memoryview(dc))
            buf.set_arg(4, memoryview(yc))
            buf.set_res(1, memoryview(oc))
            evaluate()
            if k < CHUNK:
                out[start:stop] = pad_o[:k]
            z, z_next = z_next, z
            buf.set_res(0, memoryview(z_next))
        return out

    def residuals(self, seg: Segment, n_shift: int, theta: np.ndarray, consts: np.ndarray) -> np.ndarray:
        """Simulated minus measured pressure [Pa] over the segment."""
        return self._run(self._plain, seg, n_shift, theta, consts, False)[:, 0]

    def jacobian(self, seg: Segment, n_shift: int, theta: np.ndarray,
                 consts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals [Pa] and their Jacobian ∂r/∂θ_seg (N, npar) by forward sensitivities."""
        out = self._run(self._sens, seg, n_shift, theta, consts, True)
        return out[:, 0], out[:, 1:]


@lru_cache(maxsize=16)
def kernel(d: int, m: int, lag: bool, variable: str = "sqrt_ratio", compiled: bool = True) -> ChamberKernel:
    """The (cached) compiled chamber kernel for degree (d, m), the valve lag on or off, and the pressure variable."""
    return ChamberKernel(d, m, lag, variable, compiled)


def segment_consts(seg: Segment, x_in: tuple[float, float], x_out: tuple[float, float], p_ref: float) -> np.ndarray:
    """The kernel's constants for a segment: variable ranges, step, the run's P_s and P_a, P_ref."""
    return np.array([x_in[0], x_in[1], x_out[0], x_out[1], seg.dt, seg.p_supply_Pa, seg.p_ambient_Pa, p_ref])


def split_delay(tau: float, dt: float) -> tuple[int, float]:
    """τ = (n + f)·dt with an integer window n ≥ 0 that puts f near the centre of :data:`F_RANGE`."""
    q = tau / dt
    n = max(int(math.floor(q + 1e-12)) - F_CENTRE, 0)
    return n, float(q - n)


def segment_theta(model: object, seg: Segment, p0: float | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """θ_seg, constants and integer delay for simulating ``seg`` with a :class:`ValveModel`."""
    d, m = model.degree  # type: ignore[attr-defined]
    ix = layout(d, m)
    vin = model.valves[2 * (seg.chamber - 1)]  # type: ignore[attr-defined]
    vout = model.valves[2 * (seg.chamber - 1) + 1]  # type: ignore[attr-defined]
    n, f = split_delay(model.transport_delay_s, seg.dt)  # type: ignore[attr-defined]
    th = np.zeros(int(ix["n"]))  # type: ignore[arg-type]
    th[ix["d_in"]] = basis.coefficients_to_increments(vin.coefficients)
    th[ix["d_out"]] = basis.coefficients_to_increments(vout.coefficients)
    th[ix["uc_in"]], th[ix["us_in"]] = vin.u_crack_V, vin.u_sat_V
    th[ix["uc_out"]], th[ix["us_out"]] = vout.u_crack_V, vout.u_sat_V
    th[ix["f"]] = f
    th[ix["lag"]] = max(model.lag_s, 1e-9)  # type: ignore[attr-defined]
    th[ix["p0"]] = seg.initial_pressure() if p0 is None else p0
    consts = segment_consts(seg, (vin.x_lo, vin.x_hi), (vout.x_lo, vout.x_hi), vin.p_supply_Pa)
    return th, consts, n


def simulate_segment(model: object, seg: Segment, p0: float | None = None, compiled: bool = True) -> np.ndarray:
    """Chamber pressure [Pa] simulated by a :class:`ValveModel` over the segment's commands.

    Starts from ``p0`` (default: the mean of the first measured samples).
    """
    th, consts, n = segment_theta(model, seg, p0)
    d, m = model.degree  # type: ignore[attr-defined]
    k = kernel(d, m, model.lag_s > 0, model.valves[0].variable, compiled)  # type: ignore[attr-defined]
    return k.residuals(seg, n, th, consts) + seg.p_meas
