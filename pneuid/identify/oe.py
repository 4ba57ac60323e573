"""The output-error least-squares problem and its IPOPT solve (the second stage of :func:`fit_valve`).

Decision variables ξ are the free parameters scaled to O(1) (ξ = (θ − θ_ref)/scale). The cost is
½·mean((P_sim − P_meas)/1 kPa)² over all chamber samples. IPOPT (through CasADi's ``nlpsol``)
gets the gradient Jᵀr and the Gauss–Newton Hessian JᵀJ from the compiled forward-sensitivity
sweep of :mod:`pneuid.identify.chamber` (exact derivatives, one sweep per iterate, cached), by
CasADi callbacks; the IPOPT banner is silenced and progress goes to a callback.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pneuid.config import VALVE_NAMES
from pneuid.errors import IdentifiabilityError, SolverError, interruptible
from pneuid.identify.chamber import F_RANGE, ChamberKernel, Segment, layout, segment_consts, split_delay
from pneuid.identify.params import Parameters, ScaledProblem

P_SCALE = 1.0e3
"""Pressure residual scale [Pa] of the objective."""


# --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitProgress:
    """What a progress callback receives: once per stage, and once per IPOPT iteration.

    Attributes
    ----------
    stage : str
        ``"equation-error"``, ``"output-error"`` or ``"done"``.
    iteration : int
        IPOPT iteration within the current delay window (0 for the other stages).
    window : int
        Delay window (integer part of τ/Δt of the first run).
    cost : float
        ½·mean((r/1 kPa)²) at the current iterate (nan outside the output-error stage).
    rms_Pa : float
        RMS pressure residual [Pa].
    delay_s : float
        Current transport delay τ [s].
    message : str
    """

    stage: str
    iteration: int = 0
    window: int = 0
    cost: float = math.nan
    rms_Pa: float = math.nan
    delay_s: float = math.nan
    message: str = ""


def stderr_progress(p: FitProgress) -> None:
    """A progress callback printing one line per event to stderr."""
    if p.stage == "output-error":
        print(f"  [oe] window {p.window:3d} iter {p.iteration:3d}  rms {p.rms_Pa:9.1f} Pa  "
              f"τ {p.delay_s * 1e3:7.3f} ms", file=sys.stderr, flush=True)
    else:
        print(f"  [{p.stage}] {p.message}", file=sys.stderr, flush=True)


class OutputErrorProblem(ScaledProblem):
    """The output-error least-squares problem in scaled variables ξ (with one evaluation cache).

    Parameters
    ----------
    segs : list of Segment
        The (trimmed) chamber segments of the fit.
    kern : ChamberKernel
        The compiled chamber model.
    params : Parameters
        All parameters: valve increments ``<valve>.d<i><k>``, ``<valve>.u_crack``, ``<valve>.u_sat``,
        ``delay``, ``lag`` and the initial pressures ``p0.<run>.p<chamber>``.
    degree : (d, m)
    x_ranges : 4 pairs
        Range of each valve's pressure variable.
    p_ref : float
        Reference pressure of the coefficients [Pa].
    progress : callable or None
        Receives a :class:`FitProgress` per IPOPT iteration.
    """

    def __init__(self, segs: list[Segment], kern: ChamberKernel, params: Parameters, degree: tuple[int, int],
                 x_ranges: list[tuple[float, float]], p_ref: float,
                 progress: Callable[[FitProgress], None] | None) -> None:
        self.segs = segs
        self.kern = kern
        self.params = params
        self.d, self.m = degree
        self.ix = layout(*degree)
        self.x_ranges = x_ranges
        self.p_ref = p_ref
        self.progress = progress
        self.names = params.names()
        self.pos = {n: i for i, n in enumerate(self.names)}
        self.free = [self.pos[p.name] for p in params.free()]
        self.scale = np.array([params[self.names[i]].scale for i in self.free])
        self.ref = np.array([self._ref(self.names[i]) for i in self.free])
        self.n_total = sum(s.n for s in segs)
        self.window: dict[int, int] = {}
        self._cache_r: tuple[bytes, float] | None = None
        self._cache_j: tuple[bytes, float, np.ndarray, np.ndarray] | None = None
        self.iteration = 0
        self.window_label = 0
        self._maps = [self._seg_map(s) for s in segs]

    def _ref(self, name: str) -> float:
        return self.params[name].value if name.startswith("p0.") else 0.0

    def _seg_map(self, s: Segment) -> list[tuple[int, int, float]]:
        """(θ_seg index, global index, factor) for segment s (f = τ/Δt − n, the rest one to one)."""
        ix, c = self.ix, s.chamber
        vin, vout = VALVE_NAMES[2 * c - 2], VALVE_NAMES[2 * c - 1]
        d, m = self.d, self.m
        out = []
        for side, vname in ((0, vin), (1, vout)):
            base = ix["d_in"].start if side == 0 else ix["d_out"].start  # type: ignore[union-attr]
            for i in range(d):
                for k in range(m + 1):
                    out.append((base + i * (m + 1) + k, self.pos[f"{vname}.d{i + 1}{k}"], 1.0))
            out.append((ix["uc_in" if side == 0 else "uc_out"], self.pos[f"{vname}.u_crack"], 1.0))  # type: ignore[arg-type]
            out.append((ix["us_in" if side == 0 else "us_out"], self.pos[f"{vname}.u_sat"], 1.0))  # type: ignore[arg-type]
        out.append((ix["f"], self.pos["delay"], 1.0 / s.dt))  # type: ignore[arg-type]
        out.append((ix["lag"], self.pos["lag"], 1.0))  # type: ignore[arg-type]
        out.append((ix["p0"], self.pos[f"p0.{s.run_name}.p{s.chamber}"], 1.0))  # type: ignore[arg-type]
        return out

    # -- parameters ------------------------------------------------------------------------------
    def seg_theta(self, j: int, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        s = self.segs[j]
        ts = np.zeros(self.kern.npar)
        for si, gi, fac in self._maps[j]:
            ts[si] = th[gi] * fac
        n = self.window[s.run]
        ts[self.ix["f"]] -= n  # type: ignore[index]
        c = s.chamber
        consts = segment_consts(s, self.x_ranges[2 * c - 2], self.x_ranges[2 * c - 1], self.p_ref)
        return ts, consts, n

    # -- evaluations -----------------------------------------------------------------------------
    def residuals(self, xi: np.ndarray) -> list[np.ndarray]:
        th = self.theta(xi)
        out = []
        for j, s in enumerate(self.segs):
            ts, consts, n = self.seg_theta(j, th)
            out.append(self.kern.residuals(s, n, ts, consts))
        return out

    def cost(self, xi: np.ndarray) -> float:
        key = np.asarray(xi, dtype=float).tobytes()
        if self._cache_r is None or self._cache_r[0] != key:
            r = self.residuals(xi)
            f = 0.5 * sum(float(x @ x) for x in r) / (P_SCALE**2 * self.n_total)
            self._cache_r = (key, f if math.isfinite(f) else 1e30)
        return self._cache_r[1]

    def seg_jacobian(self, j: int, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residuals [Pa], Jacobian w.r.t. θ_seg (N_seg, npar) and the map A: ∂θ_seg/∂ξ (npar, n_free)."""
        s = self.segs[j]
        ts, consts, n = self.seg_theta(j, th)
        r, Js = self.kern.jacobian(s, n, ts, consts)
        return r, Js, self._seg_A[j]

    @property
    def _seg_A(self) -> list[np.ndarray]:
        if not hasattr(self, "_A_cache"):
            col = {g: k for k, g in enumerate(self.free)}
            mats = []
            for maps in self._maps:
                A = np.zeros((self.kern.npar, len(self.free)))
                for si, gi, fac in maps:
                    if gi in col:
                        A[si, col[gi]] += fac * self.scale[col[gi]]
                mats.append(A)
            self._A_cache = mats
        return self._A_cache

    def gauss_newton(self, xi: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(cost, gradient, Gauss–Newton Hessian) in ξ."""
        key = np.asarray(xi, dtype=float).tobytes()
        if self._cache_j is None or self._cache_j[0] != key:
            th = self.theta(xi)
            nf = len(self.free)
            H = np.zeros((nf, nf))
            g = np.zeros(nf)
            ssr = 0.0
            for j in range(len(self.segs)):
                r, Js, A = self.seg_jacobian(j, th)
                # JᵀJ in the segment's own (smaller) parameter space, then mapped: J = Js·A.
                H += A.T @ (Js.T @ Js) @ A
                g += A.T @ (Js.T @ r)
                ssr += float(r @ r)
            w = 1.0 / (P_SCALE**2 * self.n_total)
            f = 0.5 * ssr * w
            if not (math.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
                f, g, H = 1e30, np.zeros(nf), np.eye(nf)
            self._cache_j = (key, f, g * w, H * w)
        return self._cache_j[1], self._cache_j[2], self._cache_j[3]

    def report_iteration(self, xi: np.ndarray) -> None:
        self.iteration += 1
        if self.progress is None:
            return
        f = self.cost(xi)
        th = self.theta(xi)
        self.progress(FitProgress("output-error", self.iteration, self.window_label, f,
                                  math.sqrt(2 * f) * P_SCALE, float(th[self.pos["delay"]])))


# ---- IPOPT through CasADi, with the Gauss–Newton pieces supplied by callbacks -------------------
class _Objective(ca.Callback):
    def __init__(self, prob: OutputErrorProblem, n: int) -> None:
        ca.Callback.__init__(self)
        self.prob, self.n = prob, n
        self.construct("pneuid_oe_f", {})

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.prob.cost(np.asarray(arg[0]).ravel())]

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list[str], onames: list[str], opts: dict[str, Any]) -> ca.Function:
        self._jac = _ObjectiveJacobian(self.prob, self.n, name, opts)
        return self._jac


class _ObjectiveJacobian(ca.Callback):
    def __init__(self, prob: OutputErrorProblem, n: int, name: str, opts: dict[str, Any]) -> None:
        ca.Callback.__init__(self)
        self.prob, self.n = prob, n
        self.construct(name, opts)

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, self.n)

    def eval(self, arg: list[Any]) -> list[Any]:
        return [self.prob.gauss_newton(np.asarray(arg[0]).ravel())[1][None, :]]


class _Gradient(ca.Callback):
    def __init__(self, prob: OutputErrorProblem, n: int) -> None:
        ca.Callback.__init__(self)
        self.prob, self.n = prob, n
        self.construct("pneuid_oe_grad_f", {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 2

    def get_name_in(self, i: int) -> str:
        return ("x", "p")[i]

    def get_name_out(self, i: int) -> str:
        return ("f", "grad_f_x")[i]

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n, 1) if i == 0 else ca.Sparsity.dense(0, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(1, 1) if i == 0 else ca.Sparsity.dense(self.n, 1)

    def eval(self, arg: list[Any]) -> list[Any]:
        f, g, _ = self.prob.gauss_newton(np.asarray(arg[0]).ravel())
        return [f, g]


class _Hessian(ca.Callback):
    def __init__(self, prob: OutputErrorProblem, n: int) -> None:
        ca.Callback.__init__(self)
        self.prob, self.n = prob, n
        self.construct("pneuid_oe_hess_gn", {})

    def get_n_in(self) -> int:
        return 4

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i: int) -> str:
        return "triu_hess_gamma_x_x"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return (ca.Sparsity.dense(self.n, 1), ca.Sparsity.dense(0, 1), ca.Sparsity.dense(1, 1),
                ca.Sparsity.dense(0, 1))[i]

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.upper(self.n)

    def eval(self, arg: list[Any]) -> list[Any]:
        _, _, H = self.prob.gauss_newton(np.asarray(arg[0]).ravel())
        return [ca.triu(ca.DM(float(arg[2]) * H))]


class _Iterate(ca.Callback):
    """IPOPT's per-iteration hook: progress, the best iterate, and the stall test.

    Output error with model mismatch is a large-residual, piecewise-smooth problem (clipping at
    the cracking and saturation voltages): Gauss–Newton converges linearly near the end and the
    line search can stall at the kinks long before IPOPT's KKT test is met. The fit stops when
    the best objective has improved by less than ``rtol`` (relative) over ``window`` iterations;
    then every parameter is within a small fraction of its standard error of the optimum.
    """

    def __init__(self, prob: OutputErrorProblem, n: int, rtol: float = 1e-9, window: int = 4) -> None:
        ca.Callback.__init__(self)
        self.prob, self.n, self.rtol, self.window = prob, n, rtol, window
        self.history: list[float] = []
        self.best: tuple[float, np.ndarray] | None = None
        self.stalled = False
        self.construct("pneuid_oe_iteration", {})

    def get_n_in(self) -> int:
        return ca.nlpsol_n_out()

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return ca.nlpsol_out(i)

    def get_name_out(self, i: int) -> str:
        return "ret"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n)
        if name == "f":
            return ca.Sparsity.dense(1)
        return ca.Sparsity(0, 0)

    def eval(self, arg: list[Any]) -> list[Any]:
        xi = np.asarray(arg[0]).ravel().copy()
        f = float(arg[1])
        if self.best is None or f < self.best[0]:
            self.best = (f, xi)
        self.history.append(self.best[0])
        self.prob.report_iteration(xi)
        h = self.history
        if len(h) > self.window and h[-1 - self.window] - h[-1] <= self.rtol * max(abs(h[-1]), 1e-300):
            self.stalled = True
            return [1]
        return [0]


def solve_window(prob: OutputErrorProblem, xi0: np.ndarray, lb: np.ndarray, ub: np.ndarray, max_iter: int,
           tol: float, extra: Mapping[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    n = len(xi0)
    f_cb, g_cb, h_cb, it_cb = _Objective(prob, n), _Gradient(prob, n), _Hessian(prob, n), _Iterate(prob, n)
    x = ca.MX.sym("xi", n)
    opts = {
        "grad_f": g_cb, "hess_lag": h_cb, "iteration_callback": it_cb, "print_time": False, "calc_lam_p": False,
        "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol,
                  # Output error with model mismatch is a large-residual problem (and piecewise smooth
                  # in the voltages and the delay): Gauss–Newton then converges linearly once the
                  # objective has settled. Stop when it has settled to 1e-10 relative over 3 iterations.
                  "acceptable_tol": 1e-2, "acceptable_iter": 3, "acceptable_obj_change_tol": 1e-9,
                  "mu_strategy": "adaptive", "nlp_scaling_method": "none",
                  "bound_push": 1e-6, "bound_frac": 1e-6, **dict(extra or {})},
    }
    solver = ca.nlpsol("pneuid_fit_valve", "ipopt", {"x": x, "f": f_cb(x)}, opts)
    # CasADi reports Ctrl-C as a failed solve ("NonIpopt_Exception_Thrown"), and the best iterate
    # would then be taken as the fit: make it an interrupt instead.
    with interruptible():
        sol = solver(x0=np.clip(xi0, lb, ub), lbx=lb, ubx=ub)
    stats = dict(solver.stats())
    xs = np.asarray(sol["x"]).ravel()
    status = str(stats.get("return_status", "?"))
    success = bool(stats.get("success", False))
    if it_cb.stalled and it_cb.best is not None:
        xs, status, success = it_cb.best[1], "Converged (objective settled)", True
    elif it_cb.best is not None and it_cb.best[0] < prob.cost(xs):
        xs = it_cb.best[1]
    # Keep the callbacks alive until IPOPT is done with them.
    del f_cb, g_cb, h_cb, it_cb
    return xs, {"status": status, "iterations": int(stats.get("iter_count", 0)), "success": success}


def window_bounds(tau: float, segs: Sequence[Segment], max_delay_s: float) -> tuple[dict[int, int], float, float]:
    """Integer delay n per run and the τ interval its tap window serves for every run.

    Run r serves (n_r + f)·Δt_r with f in :data:`~pneuid.identify.chamber.F_RANGE`; the interval
    is the intersection over the runs, clipped to [0, max_delay_s].
    """
    window: dict[int, int] = {}
    lo, hi = 0.0, max_delay_s
    for s in segs:
        if s.run in window:
            continue
        n, _ = split_delay(tau, s.dt)
        window[s.run] = n
        lo, hi = max(lo, (n + F_RANGE[0]) * s.dt), min(hi, (n + F_RANGE[1]) * s.dt)
    return window, lo, hi


def integrated_time(r: np.ndarray) -> float:
    """Integrated autocorrelation time τ_int = 1 + 2Σρ(k) of a residual [samples], summed up to where ρ < 0.05.

    N/τ_int is the effective number of independent samples; σ̂²τ_int(JᵀJ)⁻¹ the covariance of a
    least-squares fit whose residual is that correlated and whose sensitivities vary slowly against it.
    """
    r = r - r.mean()
    n = len(r)
    if n < 20 or not np.any(r):
        return 1.0
    spec = np.fft.rfft(r, 2 * n)
    ac = np.fft.irfft(spec * np.conj(spec))[:n]
    ac = ac / ac[0]
    neg = np.flatnonzero(ac < 0.05)
    cut = int(neg[0]) if neg.size else n
    return max(1.0, 1.0 + 2.0 * float(np.sum(ac[1:cut])))


def batch_length(r: np.ndarray) -> int:
    """Samples per batch for the batch-means covariance: ~10× the integrated autocorrelation time."""
    n = len(r)
    if n < 20 or not np.any(r - r.mean()):
        return 1
    return int(np.clip(math.ceil(10.0 * integrated_time(r)), 1, max(1, n // 20)))


@dataclass
class Information:
    """Gauss–Newton information at a point: H = JᵀJ, the batch-means Ω = Σ_b g_b g_bᵀ, the residual sum."""

    H: np.ndarray
    Omega: np.ndarray
    ssr: float
    n: int
    batch_samples: list[int]
    tau_int: float = 1.0
    """The residuals' integrated autocorrelation time, weighted by the segments' samples [samples]."""


def information(prob: OutputErrorProblem, xi: np.ndarray) -> Information:
    """One sensitivity sweep at ξ: JᵀJ and the batch sums of Jᵀr (g_b = Σ_{k∈b} J_kᵀ r_k), in ξ.

    Works in each segment's own parameter space (J = J_seg·A), so no N × n_free matrix is formed.
    """
    th = prob.theta(xi)
    nf = len(prob.free)
    H = np.zeros((nf, nf))
    Omega = np.zeros((nf, nf))
    ssr, n = 0.0, 0
    batches = []
    tau_sum = 0.0
    for j in range(len(prob.segs)):
        r, Js, A = prob.seg_jacobian(j, th)
        H += A.T @ (Js.T @ Js) @ A
        ssr += float(r @ r)
        n += len(r)
        tau_sum += len(r) * integrated_time(r)
        B = batch_length(r)
        batches.append(B)
        nb = len(r) // B
        sums = np.einsum("bkp,bk->bp", Js[: nb * B].reshape(nb, B, -1), r[: nb * B].reshape(nb, B)) if nb else \
            np.zeros((0, Js.shape[1]))
        rest = (Js[nb * B:].T @ r[nb * B:])[None, :]
        g = np.vstack([sums, rest]) @ A
        Omega += g.T @ g
    return Information(H, Omega, ssr, n, batches, tau_sum / max(n, 1))


def covariance(info: Information, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, dict[str, Any]]:
    """White-noise σ̂²H⁻¹ and correlated-residual covariances (in ξ) of the parameters in ``keep``.

    The second is, per parameter, the larger of the batch-means sandwich H⁻¹ΩH⁻¹ and σ̂²τ_int H⁻¹
    (the effective number of independent samples, docs/design.md §5.6).

    Also returns σ̂² and the smallest eigenvalue / eigenvector of the scaled information matrix
    (an identifiability measure).
    """
    p = int(np.sum(keep))
    sigma2 = info.ssr / max(info.n - p, 1)
    Hk = info.H[np.ix_(keep, keep)]
    # Scaled to a correlation-like matrix, the conditioning says something about identifiability.
    dg = np.sqrt(np.maximum(np.diag(Hk), 1e-300))
    w, V = np.linalg.eigh(Hk / np.outer(dg, dg))
    extra = {"eig_min": float(w[0]) if w.size else 1.0, "eig_max": float(w[-1]) if w.size else 1.0,
             "null_vector": V[:, 0] if w.size else np.zeros(0), "batch_samples": info.batch_samples}
    Hinv = np.linalg.pinv(Hk, rcond=1e-14)
    # The sandwich's batch means see the residuals after the fit has taken its own share of their slow
    # part (worst for the parameters the slow part resembles), so it falls short with strongly coloured
    # residuals; σ̂²τ_int H⁻¹ (the effective number of independent samples) does not. The larger is the sandwich.
    bm = Hinv @ info.Omega[np.ix_(keep, keep)] @ Hinv
    eff = sigma2 * info.tau_int * Hinv
    extra["tau_int"] = info.tau_int
    return sigma2 * Hinv, _larger(bm, eff), sigma2, extra


def _larger(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per parameter the larger variance of two covariances, with the correlations of the first."""
    var = np.maximum(np.diag(a), np.diag(b))
    d = np.sqrt(np.maximum(np.diag(a), 1e-300))
    return a / np.outer(d, d) * np.sqrt(np.outer(var, var))


def profile_delay(prob: OutputErrorProblem, max_iter: int, tol: float, max_windows: int,
                  ipopt_options: Mapping[str, Any] | None) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """Solve the output-error problem, moving the delay's tap window until τ is inside it.

    The delay is real-valued inside a window of integer offsets (see
    :mod:`pneuid.identify.chamber`); if IPOPT ends with τ on the window's edge the window moves
    there and the problem is solved again from that point. Returns the best parameter vector θ
    and one statistics dict per window solved.

    Raises
    ------
    SolverError
        IPOPT fails, or the simulation at its result is not finite.
    """
    params, segs = prob.params, prob.segs
    free = [params[prob.names[i]] for i in prob.free]
    lb0 = np.array([(p.min - r) / p.scale for p, r in zip(free, prob.ref)])
    ub0 = np.array([(p.max - r) / p.scale for p, r in zip(free, prob.ref)])
    k_tau = next((k for k, i in enumerate(prob.free) if prob.names[i] == "delay"), None)
    theta = np.array([p.value for p in params])
    tau = params["delay"].value
    tau_max = params["delay"].max
    visited: dict[tuple[int, ...], tuple[float, np.ndarray]] = {}
    stats: list[dict[str, Any]] = []
    eps = 1e-6 * min(s.dt for s in segs)
    for _ in range(max_windows):
        window, lo, hi = window_bounds(tau, segs, tau_max)
        prob.window = window
        prob.window_label = window[segs[0].run]
        prob.iteration = 0
        key = tuple(window[r] for r in sorted(window))
        lb, ub = lb0.copy(), ub0.copy()
        if k_tau is not None:
            scale = free[k_tau].scale
            lb[k_tau], ub[k_tau] = lo / scale, hi / scale
        theta[prob.pos["delay"]] = min(max(tau, lo), hi)
        xi, st = solve_window(prob, prob.xi(theta), lb, ub, max_iter, tol, ipopt_options)
        stats.append({"window": prob.window_label, **st})
        if not st["success"] and st["status"] != "Solved_To_Acceptable_Level":
            raise SolverError(f"IPOPT failed in the output-error fit: {st['status']} after {st['iterations']} "
                              f"iterations (delay window {prob.window_label}); no fit is reported")
        cost = prob.cost(xi)
        if not math.isfinite(cost) or cost >= 1e29:
            raise SolverError("the output-error simulation diverged (non-finite pressures) at the solver's result")
        theta = prob.theta(xi)
        visited[key] = (cost, theta.copy())
        tau = float(theta[prob.pos["delay"]])
        if k_tau is None:
            break
        if tau >= hi - eps and hi < tau_max - eps:
            nxt = hi
        elif tau <= lo + eps and lo > eps:
            nxt = lo
        else:
            break
        if tuple(window_bounds(nxt, segs, tau_max)[0][r] for r in sorted(window)) in visited:
            break
        tau = nxt
    best = min(visited, key=lambda k: visited[k][0])
    prob.window = dict(zip(sorted(prob.window), best))
    prob._cache_r = prob._cache_j = None
    return visited[best][1], stats


@dataclass
class Uncertainty:
    """Standard errors and covariance of the fitted parameters (see :func:`uncertainty`)."""

    covariance: np.ndarray
    """Reported covariance of the kept parameters, in their units."""
    names: list[str]
    """Names of the kept parameters (free, not on a bound, identified)."""
    residual_std_Pa: float
    batch_samples: list[int]
    warnings: list[str]
    tau_int: float = 1.0
    """The residuals' integrated autocorrelation time [samples]."""


def uncertainty(prob: OutputErrorProblem, theta: np.ndarray) -> Uncertainty:
    """Standard errors at the optimum θ: flag parameters on a bound, check identifiability, set ``stderr``.

    Parameters on a bound (within 1e-5 of their scale) are set exactly on it and get no standard
    error (NaN). The covariance is the larger, per parameter, of σ̂²(JᵀJ)⁻¹ (white residuals) and
    the larger of σ̂²τ_int(JᵀJ)⁻¹ (τ_int the residuals' integrated autocorrelation time) and
    a batch-means sandwich (JᵀJ)⁻¹ Ω (JᵀJ)⁻¹ with Ω from sums of Jᵀr over batches ~10× the
    residuals' correlation time (correlated residuals from model mismatch), with the correlations
    of the first. A saturation voltage the data do not determine (no commands above it) is kept
    and flagged; any other singular direction raises.

    Raises
    ------
    IdentifiabilityError
        The Gauss–Newton information matrix is singular in parameters other than a saturation voltage.
    """
    params = prob.params
    warnings: list[str] = []
    active = np.zeros(len(prob.free), dtype=bool)
    for k, i in enumerate(prob.free):
        p = params[prob.names[i]]
        p.value = float(theta[i])
        tol_b = 1e-5 * p.scale
        if p.value - p.min <= tol_b or p.max - p.value <= tol_b:
            p.value = p.min if p.value - p.min <= tol_b else p.max
            active[k] = True
    theta = np.array([p.value for p in params])
    xi = prob.xi(theta)
    excluded = active.copy()
    info_matrix = information(prob, xi)
    while True:
        cov_w, cov_b, sigma2, info = covariance(info_matrix, ~excluded)
        kept = [prob.free[k] for k in range(len(prob.free)) if not excluded[k]]
        names = [prob.names[i] for i in kept]
        if info["eig_min"] >= 1e-10 * max(info["eig_max"], 1.0):
            break
        order = [names[k] for k in np.argsort(np.abs(info["null_vector"]))[::-1]]
        worst = order[0]
        if worst.endswith(".u_sat"):
            # A saturation voltage is seen only through commands above it (below it, a change of
            # u_s is an affine change of the command variable, which the polynomial absorbs).
            excluded[prob.free.index(prob.pos[worst])] = True
            warnings.append(f"{worst} is not identified by the data (too few commands above "
                            f"{params[worst].value:.2f} V): kept at that value without a standard error")
            continue
        valves = sorted({n.split(".")[0] for n in order[:3] if n.split(".")[0] in VALVE_NAMES})
        raise IdentifiabilityError(
            "the data cannot tell apart " + ", ".join(order[:3]) + " (the fit is singular in them)"
            + (f": excite valve{'s' if len(valves) > 1 else ''} {', '.join(valves)} across "
               "command and pressure" if valves else ""))
    sc = np.array([params[n].scale for n in names])
    var = np.maximum(np.diag(cov_w), np.diag(cov_b))
    dw = np.sqrt(np.maximum(np.diag(cov_w), 1e-300))
    cov = cov_w / np.outer(dw, dw) * np.sqrt(np.outer(var, var)) * np.outer(sc, sc)
    for k, n in enumerate(names):
        params[n].stderr = float(math.sqrt(max(cov[k, k], 0.0)))
    for k, i in enumerate(prob.free):
        if excluded[k]:
            params[prob.names[i]].stderr = math.nan
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd, sd)
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            if abs(corr[a, b]) > 0.999 and not (names[a].startswith("p0.") or names[b].startswith("p0.")):
                warnings.append(f"parameters {names[a]} and {names[b]} are strongly correlated "
                                f"({corr[a, b]:+.4f}): the data barely tell them apart")
    return Uncertainty(cov, names, math.sqrt(sigma2), info["batch_samples"], warnings, float(info["tau_int"]))
