"""Whole-plant identification from free-piston runs (``pneuid fit-stage``), docs/design.md §5.5.

:func:`fit_stage` runs the staged fit of :mod:`pneuid.identify.mechanics` by default (the
mechanics from the measured pressures, then the chambers) or, with ``method="joint"``, the joint
fit of this module; both share :class:`StageProblem`, the covariance, the identifiability check
and the result :class:`StageFit`.

The joint fit model is the stage of docs/design.md §4.2–4.3 driven by the fitted valve model NL
(held fixed, read by :func:`pneuid.identify.valve_model.load_valve`):

- valves: the logged commands delayed by the valve model's transport delay τ (resolved to one
  sub-step), its first-order lag T, and its isothermal-equivalent flows q(u, P);
- chambers: Ṗ_i = (R T q_i − n P_i V̇_i)/V_i, the polytropic (5) written with
  isothermal-equivalent flows (§4.2), so the index n enters through the piston motion only;
- stage: A(P1 − P2) − b·v_p − F_c·tanh(v_p/v_c) on the piston (mass M·φ), coupled to the table
  (mass M·(1 − φ)) by the rod's stiffness μω_m² and damping 2ζ_mμω_m, μ the reduced mass;
- outputs: P1 + β1, P2 + β2 (pressure-sensor biases) and the table position x_t (the encoder).

Fitted: M, b, F_c, n, f_m, ζ_m, φ, β1, β2 and the initial pressures of every run. The model
step (RK4 sub-steps over one sample, with its forward sensitivities) is one ``casadi.Function``,
run over the samples with ``mapaccum`` and compiled when a C compiler is present; IPOPT solves
the output-error problem with the Gauss–Newton Hessian, every parameter scaled to O(1)
(:func:`pneuid.identify.oe.solve_window`, the solver of ``fit-valve``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd

from pneuid.config import R_AIR, PlantConfig
from pneuid.errors import IdentifiabilityError, InputError, SolverError
from pneuid.identify.mechanics import (CHAMBER_INITIAL, CHAMBER_NAMES, MECH_INITIAL, MECH_NAMES, VALVE_LAG_NAMES,
                                      StagedSegment, _correct_force, _filter, _put, _set_drift, _shift_positions,
                                      _valve_consts, chamber_kernel, chamber_rates, measured_force, mechanics_kernel,
                                      pressure_noise, rk4, segment_edges, staged_plant_kernel, whitening_filter)
from pneuid.identify.params import Parameters, ScaledProblem
from pneuid.identify.valve_model import ValveModel
from pneuid.runtime.compile import compile_function

GLOBAL_NAMES = ("mass_kg", "viscous_N_s_m", "coulomb_N", "polytropic_n", "mode_Hz", "mode_zeta",
                "piston_fraction", "bias1_Pa", "bias2_Pa")
"""The plant parameters fit-stage identifies, in the order of the model's parameter vector."""

N_STATE = 10  # P1, P2, xp, vp, xt, vt, e1..e4
INITIAL_NAMES = ("p1", "p2", "x", "v", "dx_mode", "dv_mode")
"""The initial state fitted per segment: pressures [Pa], piston position [m] and velocity [m/s], and
the table's deflection from the piston [m] and its relative velocity [m/s] (the mode's state)."""
N_LOCAL = len(GLOBAL_NAMES) + len(INITIAL_NAMES)
N_OUT = 3  # p1, p2, x
CHUNK = 250
"""Samples per compiled ``mapaccum`` call."""
COULOMB_V_M_S = 1.0e-3
"""Velocity scale v_c of the smoothed Coulomb friction F_c·tanh(v/v_c) [m/s]."""
NOMINAL_SIGMA = (1.0e3, 1.0e3, 1.0e-5)
"""Residual scales of the first pass: p1, p2 [Pa], x [m]; the second pass uses the fitted noise."""

_DOCS = {
    "mass_kg": ("kg", "total moving mass M"),
    "viscous_N_s_m": ("N·s/m", "viscous friction b"),
    "coulomb_N": ("N", "Coulomb friction F_c (smoothed by tanh(v/1 mm/s))"),
    "polytropic_n": ("", "polytropic index n of the chambers"),
    "mode_Hz": ("Hz", "structural mode frequency f_m"),
    "mode_zeta": ("", "structural mode damping ratio ζ_m"),
    "piston_fraction": ("", "piston share φ of the moving mass (the mode's mass fraction)"),
    "bias1_Pa": ("Pa", "pressure-sensor bias β1 of chamber 1"),
    "bias2_Pa": ("Pa", "pressure-sensor bias β2 of chamber 2"),
}

STAGED_FIXABLE = ("force_offset_N", "bias_mean_Pa", *VALVE_LAG_NAMES)
"""Parameters of the staged fit beside :data:`GLOBAL_NAMES` that ``fix`` may hold (SI units)."""

_WHY = {
    "mass_kg": "the moving mass needs the stage accelerated (a run without motion cannot give it)",
    "viscous_N_s_m": "viscous and Coulomb friction need motion at several speeds",
    "coulomb_N": "viscous and Coulomb friction need motion at several speeds",
    "polytropic_n": "the polytropic index needs the chamber volumes to change (piston motion)",
    "mode_Hz": "the structural mode needs excitation near its frequency (a chirp or multisine through it)",
    "mode_zeta": "the structural mode needs excitation near its frequency (a chirp or multisine through it)",
    "piston_fraction": "the structural mode needs excitation near its frequency (a chirp or multisine through it)",
    "bias1_Pa": "a sensor bias needs valve flow at several pressures (it is otherwise an initial pressure)",
    "bias2_Pa": "a sensor bias needs valve flow at several pressures (it is otherwise an initial pressure)",
    "force_offset_N": "the biases' force offset needs the stage accelerated (a run without motion cannot give it)",
    "bias_mean_Pa": "a sensor bias needs valve flow at several pressures (it is otherwise an initial pressure)",
    **{n: "a valve's own lag needs its command varied faster than the lag (a dither, or --no-valve-lags)"
       for n in VALVE_LAG_NAMES},
}


# --------------------------------------------------------------------------------------------------
# The model
N_RUN_CONST = 8  # p_s, p_a, A, L/2, V0, R·T, T_lag, h_sub


class StageKernel:
    """The compiled stage model for one valve-model structure (degree, pressure variable, lag) and sub-steps.

    Parameters
    ----------
    degree : (d, m)
        Degree of the valve polynomial.
    variable : str
        Its pressure variable.
    lag : bool
        The valve model has a first-order lag.
    substeps : int
        RK4 steps per sample.
    compiled : bool
        Compile to native code when a C compiler is present.
    """

    def __init__(self, degree: tuple[int, int], variable: str, lag: bool, substeps: int,
                 compiled: bool = True) -> None:
        self.d, self.m = degree
        self.variable, self.lag, self.substeps = variable, lag, substeps
        self.n_valve = 5 + (self.d + 1) * (self.m + 1)
        self.n_const = 4 * self.n_valve + N_RUN_CONST
        self.n_in = 4 * substeps + N_OUT
        step = self._step()
        self._plain, self.native = self._chunk(step, sens=False, compiled=compiled)
        self._sens, _ = self._chunk(step, sens=True, compiled=compiled)

    def _rhs(self, z: Any, u: Any, th: Any, c: Any) -> Any:
        d, m, nv = self.d, self.m, self.n_valve
        P1, P2, xp, vp, xt, vt = (z[i] for i in range(6))
        e = [z[6 + i] for i in range(4)]
        M, b, fc, n, fm, zeta, phi = (th[i] for i in range(7))
        A, T_lag = c[4 * nv + 2], c[4 * nv + 6]
        eff = e if self.lag else [u[i] for i in range(4)]
        dP1, dP2 = chamber_rates(c, nv, d, m, self.variable, eff, P1, P2, xp, vp, n)
        force = A * (P1 - P2) - b * vp - fc * ca.tanh(vp * (1.0 / COULOMB_V_M_S))
        mp, mt = M * phi, M * (1.0 - phi)
        mu = M * phi * (1.0 - phi)
        om = 2.0 * math.pi * fm
        coupling = mu * om * om * (xt - xp) + 2.0 * zeta * mu * om * (vt - vp)
        dvp = (force + coupling) / mp
        dvt = -coupling / mt
        de = [(u[i] - e[i]) / T_lag for i in range(4)] if self.lag else [0.0 * vp] * 4
        return ca.vertcat(dP1, dP2, vp, dvp, vt, dvt, *de)

    def _step(self) -> ca.Function:
        z = ca.SX.sym("z", N_STATE)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", N_LOCAL)
        c = ca.SX.sym("c", self.n_const)
        h = c[4 * self.n_valve + 7]
        x = z
        for j in range(self.substeps):
            u = inp[4 * j:4 * j + 4]
            x, _ = rk4(x, h, lambda y, u=u: self._rhs(y, u, th, c))
        return ca.Function("stage_step", [z, inp, th, c], [x])

    def step_function(self) -> ca.Function:
        """``step(z[10], in[4·S + 3], θ[11], c) -> z_next``: one sample of the model (not compiled)."""
        return self._step()

    def _chunk(self, step: ca.Function, sens: bool, compiled: bool) -> tuple[ca.Function, bool]:
        z = ca.SX.sym("z", N_STATE)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", N_LOCAL)
        c = ca.SX.sym("c", self.n_const)
        nb = len(GLOBAL_NAMES)
        ymeas = inp[4 * self.substeps:]
        y = ca.vertcat(z[0] + th[nb - 2], z[1] + th[nb - 1], z[4])
        zn = step(z, inp, th, c)
        if sens:
            S = ca.SX.sym("S", N_STATE, N_LOCAL)
            sn = ca.jacobian(zn, z) @ S + ca.jacobian(zn, th)
            dy = ca.vertcat(S[0, :], S[1, :], S[4, :]) + ca.jacobian(y, th)
            zz = ca.vertcat(z, ca.vec(S))
            f = ca.Function("stage_sens_step", [zz, inp, th, c], [ca.vertcat(zn, ca.vec(sn)),
                                                                 ca.vertcat(y - ymeas, ca.vec(dy))])
        else:
            zz = z
            f = ca.Function("stage_plain_step", [zz, inp, th, c], [zn, y - ymeas])
        acc = f.mapaccum("acc", CHUNK)
        Z = ca.MX.sym("z", zz.shape[0])
        D = ca.MX.sym("D", self.n_in, CHUNK)
        X = ca.MX.sym("theta", N_LOCAL)
        C = ca.MX.sym("c", self.n_const)
        zs, out = acc(Z, D, ca.repmat(X, 1, CHUNK), ca.repmat(C, 1, CHUNK))
        name = (f"pneuid_stage_{'sens' if sens else 'sim'}_d{self.d}m{self.m}"
                f"{'s' if self.variable == 'sqrt_ratio' else 'p'}{'_lag' if self.lag else ''}_s{self.substeps}_{CHUNK}")
        return compile_function(ca.Function(name, [Z, D, X, C], [zs[:, -1], out]), compiled)

    def run(self, seg: StageSegment, theta: np.ndarray, sens: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals model − measured (N, 3) and, with ``sens``, their Jacobian (N, 3, N_LOCAL)."""
        fun = self._sens if sens else self._plain
        n = seg.n
        nb = len(GLOBAL_NAMES)
        p1, p2, x0, v0, dx, dv = theta[nb:nb + len(INITIAL_NAMES)]
        z = np.array([p1, p2, x0, v0, x0 + dx, v0 + dv, *(seg.e0 if self.lag else np.zeros(4))])
        if sens:
            S = np.zeros((N_STATE, N_LOCAL))
            S[0, nb] = S[1, nb + 1] = 1.0
            S[2, nb + 2] = S[4, nb + 2] = 1.0
            S[3, nb + 3] = S[5, nb + 3] = 1.0
            S[4, nb + 4] = S[5, nb + 5] = 1.0
            z = np.concatenate([z, S.ravel(order="F")])
        rows = N_OUT * (1 + (N_LOCAL if sens else 0))
        out = np.empty((n, rows))
        th = np.asarray(theta, dtype=float)
        pad = np.zeros((CHUNK, self.n_in))
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            k = stop - start
            blk = seg.inputs[start:stop]
            if k < CHUNK:
                pad[:k] = blk
                pad[k:] = blk[-1]
                blk = pad
            zn, o = fun(z, blk.T, th, seg.consts)
            z = np.asarray(zn).ravel()
            out[start:stop] = np.asarray(o).T[:k]
        r = out[:, :N_OUT]
        if not sens:
            return r, None
        J = out[:, N_OUT:].reshape(n, N_LOCAL, N_OUT).transpose(0, 2, 1)
        return r, J


_KERNELS: dict[tuple[Any, ...], StageKernel] = {}


def stage_kernel(valve: ValveModel, substeps: int, compiled: bool = True) -> StageKernel:
    """The (cached) compiled stage model for ``valve``'s structure."""
    key = (valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps, compiled)
    if key not in _KERNELS:
        _KERNELS[key] = StageKernel(valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps, compiled)
    return _KERNELS[key]


@dataclass
class StageSegment:
    """A stretch of a free-piston run prepared for the model: delayed sub-step commands, measurements, constants."""

    name: str
    run: str
    n: int
    dt: float
    x0: float
    inputs: np.ndarray
    """(N, 4·S + 3): the delayed commands of each sub-step, then the measured p1, p2, x."""
    consts: np.ndarray
    meas: np.ndarray
    """(N, 3) measured p1 [Pa], p2 [Pa], x [m]."""
    time: np.ndarray
    e0: np.ndarray
    """The four valve states after the lag at the first sample (the lag run from the run's start)."""
    start: int = 0
    """Index of the first sample in the run."""


def delayed_substep_commands(u: np.ndarray, delay_s: float, dt: float, substeps: int) -> np.ndarray:
    """(N, 4·S): the commands each sub-step sees after the delay τ, resolved to one sub-step.

    Before the first sample a valve is taken to have held its first logged command.
    """
    n = u.shape[0]
    sub = np.repeat(u, substeps, axis=0)
    shift = int(round(delay_s / (dt / substeps)))
    if shift > 0:
        sub = np.vstack([np.repeat(u[:1], shift, axis=0), sub[:-shift]]) if shift < len(sub) else \
            np.repeat(u[:1], len(sub), axis=0)
    return sub.reshape(n, substeps * 4)


def run_constants(valve: ValveModel, meta: Any, dt: float, substeps: int) -> np.ndarray:
    """The model's constants for a run: the valve maps, then conditions, geometry, lag and sub-step [SI]."""
    m = meta
    return np.concatenate([_valve_consts(valve), [m.p_supply_Pa, m.p_ambient_Pa, m.area_m2, m.stroke_m / 2.0,
                                                  m.dead_volume_m3, R_AIR * m.temperature_K,
                                                  max(valve.lag_s, 1e-9), dt / substeps]])


def _lag_states(inputs: np.ndarray, lag_s: float, h: float, substeps: int) -> np.ndarray:
    """(N, 4): the lag states at each sample, by the model's own RK4 (exact for the linear lag)."""
    n = inputs.shape[0]
    if lag_s <= 0.0:
        # No lag: the valve is where its (delayed) command is (the RK4 factor below would overflow).
        return inputs[:, :4].copy()
    a = h / max(lag_s, 1e-12)
    g = 1.0 - a + a**2 / 2 - a**3 / 6 + a**4 / 24  # RK4 of e' = (u − e)/T with u held
    e = inputs[0, :4].copy()
    out = np.empty((n, 4))
    for k in range(n):
        out[k] = e
        for j in range(substeps):
            u = inputs[k, 4 * j:4 * j + 4]
            e = u + (e - u) * g
    return out


def prepare_segments(run: Any, name: str, valve: ValveModel, substeps: int,
                     segment_s: float | None) -> list[StageSegment]:
    """:class:`StageSegment` stretches of ``segment_s`` (the whole run for None) of a free-piston run."""
    df = run.data
    t = df["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    u = df[["u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"]].to_numpy(dtype=float)
    meas = np.c_[df["p1_Pa"].to_numpy(float), df["p2_Pa"].to_numpy(float), df["x_m"].to_numpy(float)]
    inputs = np.c_[delayed_substep_commands(u, valve.transport_delay_s, dt, substeps), meas]
    consts = run_constants(valve, run.meta, dt, substeps)
    e = _lag_states(inputs, valve.lag_s, dt / substeps, substeps)
    n = len(t)
    edges = segment_edges(n, dt, segment_s, CHUNK)
    segs = []
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        segs.append(StageSegment(name if len(edges) == 2 else f"{name}#{i}", name, b - a, dt, float(meas[a, 2]),
                                 np.ascontiguousarray(inputs[a:b]), consts, meas[a:b], t[a:b], e[a], a))
    return segs


# --------------------------------------------------------------------------------------------------
# The least-squares problem (the interface :func:`pneuid.identify.oe.solve_window` drives)
class StageProblem(ScaledProblem):
    """Weighted output error over the runs in scaled variables ξ = (θ − θ_start)/scale."""

    def __init__(self, segs: list[StageSegment], kern: StageKernel, params: Parameters,
                 sigma: Sequence[float], progress: Callable[[Any], None] | None = None) -> None:
        self.segs, self.kern, self.params, self.progress = segs, kern, params, progress
        self.names = params.names()
        self.pos = {n: i for i, n in enumerate(self.names)}
        self.free = [self.pos[p.name] for p in params.free()]
        self.scale = np.array([params[self.names[i]].scale for i in self.free])
        self.ref = np.array([params[self.names[i]].value for i in self.free])
        self.sigma = np.asarray(sigma, dtype=float)
        # The staged fit's kernels (pneuid.identify.mechanics) name their own parameters and outputs.
        self.global_names = tuple(getattr(kern, "global_names", GLOBAL_NAMES))
        self.initial_names = tuple(getattr(kern, "initial_names", INITIAL_NAMES))
        self.n_out = int(getattr(kern, "n_out", N_OUT))
        self.n_local = len(self.global_names) + len(self.initial_names)
        self.n_total = sum(s.n * self.n_out for s in segs)
        self.iteration = 0
        self._cache_r: tuple[bytes, float] | None = None
        self._cache_j: tuple[bytes, float, np.ndarray, np.ndarray] | None = None
        # Global index of each entry of a run's local parameter vector.
        self._maps = [[self.pos[n] for n in self.global_names]
                      + [self.pos[f"p0.{s.name}.{k}"] for k in self.initial_names] for s in segs]

    def local(self, j: int, th: np.ndarray) -> np.ndarray:
        return th[self._maps[j]]

    def residuals(self, xi: np.ndarray) -> list[np.ndarray]:
        """Weighted residuals (N, 3) per run."""
        th = self.theta(xi)
        return [self.kern.run(s, self.local(j, th), False)[0] / self.sigma for j, s in enumerate(self.segs)]

    def cost(self, xi: np.ndarray) -> float:
        key = np.asarray(xi, dtype=float).tobytes()
        if self._cache_r is None or self._cache_r[0] != key:
            f = 0.5 * sum(float(np.sum(r * r)) for r in self.residuals(xi)) / self.n_total
            self._cache_r = (key, f if math.isfinite(f) else 1e30)
        return self._cache_r[1]

    def jacobian(self, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stacked weighted residuals (R,) and their Jacobian in ξ (R, n_free)."""
        th = self.theta(xi)
        col = {g: k for k, g in enumerate(self.free)}
        rs, Js = [], []
        for j, s in enumerate(self.segs):
            r, J = self.kern.run(s, self.local(j, th), True)
            A = np.zeros((self.n_local, len(self.free)))
            for li, gi in enumerate(self._maps[j]):
                if gi in col:
                    A[li, col[gi]] = self.scale[col[gi]]
            Jw = (J / self.sigma[None, :, None]) @ A
            rs.append((r / self.sigma).ravel())
            Js.append(Jw.reshape(-1, len(self.free)))
        return np.concatenate(rs), np.vstack(Js)

    def gauss_newton(self, xi: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        key = np.asarray(xi, dtype=float).tobytes()
        if self._cache_j is None or self._cache_j[0] != key:
            r, J = self.jacobian(xi)
            w = 1.0 / self.n_total
            f, g, H = 0.5 * float(r @ r) * w, (J.T @ r) * w, (J.T @ J) * w
            if not (math.isfinite(f) and np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
                f, g, H = 1e30, np.zeros(len(self.free)), np.eye(len(self.free))
            self._cache_j = (key, f, g, H)
        return self._cache_j[1], self._cache_j[2], self._cache_j[3]

    def report_iteration(self, xi: np.ndarray) -> None:
        self.iteration += 1
        if self.progress is not None:
            self.progress(self.iteration, self.cost(xi))


# --------------------------------------------------------------------------------------------------
def _identifiability(prob: StageProblem, J: np.ndarray, cov: np.ndarray | None = None,
                     values: np.ndarray | None = None) -> None:
    """Raise :class:`IdentifiabilityError` naming what the data cannot determine (see :func:`_undetermined`)."""
    _raise_undetermined(_undetermined(prob, J, cov, values))


def _undetermined(prob: StageProblem, J: np.ndarray, cov: np.ndarray | None = None,
                  values: np.ndarray | None = None) -> list[str]:
    """The parameters the data cannot determine.

    From the Jacobian: a parameter with no effect on the outputs, a direction the normalised
    information matrix is singular in, or (after the fit, ``cov``) a standard error larger than
    half the parameter's magnitude (its scale for a parameter whose value may be zero).
    """
    names = [prob.names[i] for i in prob.free]
    norms = np.linalg.norm(J, axis=0)
    bad: list[str] = []
    top = max(float(norms.max()), 1e-300)
    bad += [n for n, c in zip(names, norms) if c <= 1e-9 * top]
    ok = norms > 1e-9 * top
    if ok.any():
        Jn = J[:, ok] / norms[ok]
        # Every direction the normalised information is singular in, not only the weakest.
        _, sv, Vt = np.linalg.svd(Jn, full_matrices=False)
        sub = [n for n, k in zip(names, ok) if k]
        for j in np.flatnonzero(sv <= 1e-5 * sv[0]):
            v = np.abs(Vt[j])
            bad += [sub[k] for k in np.argsort(v)[::-1] if v[k] >= 0.25 * v.max() and sub[k] not in bad]
    if not bad and cov is not None and values is not None:
        for k, n in enumerate(names):
            # Undetermined: a standard error above half the value (or above a floor for a value
            # that may be zero: 1 N of Coulomb friction, 2 kPa of bias).
            floor = {"coulomb_N": 1.0, "bias1_Pa": 2e3, "bias2_Pa": 2e3, "bias_mean_Pa": 2e3}.get(n, 0.0)
            reported = n in GLOBAL_NAMES or n in CHAMBER_NAMES
            if reported and math.sqrt(max(cov[k, k], 0.0)) > 0.5 * max(abs(values[k]), floor):
                bad.append(n)
    return bad


_MOTION: dict[str, float] | None = None
"""What the runs of the current fit show of their motion (:func:`_motion`), for the messages."""


def _why(name: str) -> str | None:
    """Why the data cannot give ``name``, worded on what the runs show."""
    m = _MOTION
    if m is not None and name in ("mass_kg", "force_offset_N") and m["v_max_m_s"] > 0.01:
        what = "the moving mass" if name == "mass_kg" else "the biases' force offset"
        return (f"{what} is not determined although the runs move (±{m['span_m'] * 500:.0f} mm, up to "
                f"{m['v_max_m_s']:.2f} m/s): the stage stands still (|v| < 1 mm/s over 5 ms) in "
                f"{m['rest_fraction'] * 100:.0f} % of the samples, where the model's friction (viscous, smoothed "
                "Coulomb) explains the force no better than the mass does; if it sticks there, seal friction "
                "(stiction) is outside this model: runs without dwells, or the biases held (--fix)")
    return _WHY.get(name)


def _raise_undetermined(bad: Sequence[str]) -> None:
    """Raise the one-line :class:`IdentifiabilityError` for ``bad`` (nothing when it is empty)."""
    if not bad:
        return
    glob = [n for n in dict.fromkeys((*GLOBAL_NAMES, "force_offset_N", *CHAMBER_NAMES)) if n in bad]
    segs = sorted({n.split(".")[1] for n in bad if n.startswith("p0.")})
    what = ", ".join(glob) + (("; " if glob else "") + f"the initial state of {len(segs)} run segment(s)"
                              if segs else "")
    why = []
    for n in [*glob, *(n for n in bad if n not in glob)]:
        tail = n.rsplit(".", 1)[-1]
        reason = _why(n) or (_WHY["mode_Hz"] if tail in ("dx_mode", "dv_mode") else
                                 "a segment's initial state needs its samples (use longer segments)")
        if reason not in why:
            why.append(reason)
    err = IdentifiabilityError(f"the data cannot determine {what}: {'; '.join(why)} "
                               "(or hold them with --fix NAME=VALUE)")
    err.undetermined = list(bad)  # type: ignore[attr-defined]
    raise err


def _polish(prob: StageProblem, xi: np.ndarray, lb: np.ndarray, ub: np.ndarray, max_steps: int = 20,
            decrement: float = 1e-4) -> tuple[np.ndarray, int]:
    """Gauss–Newton steps after IPOPT until the predicted χ² decrease is below ``decrement``.

    IPOPT's settled-objective stop can leave a linearly converging large-residual problem a
    fraction of a standard error short of its optimum; a full Gauss–Newton step (halved until the
    cost falls, kept inside the bounds) closes that gap. The decrement rᵀJ(JᵀJ)⁻¹Jᵀr is in units of
    the weighted residuals, so below 1e-4 every parameter is within 1 % of its standard error.
    """
    steps = 0
    for _ in range(max_steps):
        r, J = prob.jacobian(xi)
        g = J.T @ r
        dx = -np.linalg.lstsq(J, r, rcond=None)[0]
        if float(-(g @ dx)) < decrement:
            break
        f0, t = float(r @ r), 1.0
        while t > 1e-4:
            trial = np.clip(xi + t * dx, lb, ub)
            if 2.0 * prob.n_total * prob.cost(trial) < f0:
                xi = trial
                break
            t *= 0.5
        else:
            break
        steps += 1
    return xi, steps


def _covariance(prob: StageProblem, r: np.ndarray, J: np.ndarray) -> np.ndarray:
    """Covariance in ξ: the largest (per parameter) of σ̂²(JᵀJ)⁻¹, a batch-means sandwich and σ̂²τ_int(JᵀJ)⁻¹."""
    from pneuid.identify.oe import batch_length, integrated_time

    p = J.shape[1]
    # (JᵀJ)⁻¹ from the SVD of J with unit-norm columns: forming JᵀJ squares a condition number
    # that the initial states of the segments make large, and its inverse would lose every digit.
    d = np.maximum(np.linalg.norm(J, axis=0), 1e-300)
    _, sv, Vt = np.linalg.svd(J / d, full_matrices=False)
    Hi = (Vt.T / sv**2) @ Vt / np.outer(d, d)
    dof = max(len(r) - p, 1)
    s2 = float(r @ r) / dof
    cov_w = s2 * Hi
    # Batches over time within each run (the rows are sample-major, 3 outputs per sample).
    omega = np.zeros((p, p))
    start = 0
    tau_sum = 0.0
    for s in prob.segs:
        no = prob.n_out
        rows = s.n * no
        rr, JJ = r[start:start + rows].reshape(s.n, no), J[start:start + rows].reshape(s.n, no, p)
        # Each output's weight in the residual sum is its sum of squares: τ_int weighted alike.
        ss = [float(rr[:, k] @ rr[:, k]) for k in range(no)]
        tau_sum += sum(w * integrated_time(rr[:, k]) for k, w in enumerate(ss))
        L = max(min(batch_length(rr[:, k]) for k in range(no)), 1)
        for b0 in range(0, s.n - L + 1, L):
            g = np.einsum("nk,nkp->p", rr[b0:b0 + L], JJ[b0:b0 + L])
            omega += np.outer(g, g)
        start += rows
    cov_b = Hi @ omega @ Hi * (len(r) / dof)
    # σ̂²τ_int(JᵀJ)⁻¹: the effective number of independent samples (docs/design.md §5.6), which the
    # batch means fall short of when the fit has taken its share of strongly coloured residuals.
    tau = tau_sum / max(float(r @ r), 1e-300)
    var = np.maximum(np.maximum(np.diag(cov_w), np.diag(cov_b)), tau * np.diag(cov_w))
    dw = np.sqrt(np.maximum(np.diag(cov_w), 1e-300))
    return cov_w / np.outer(dw, dw) * np.sqrt(np.outer(var, var))


def valve_flow_error(valve: ValveModel) -> tuple[np.ndarray, str] | None:
    """Each valve map's relative flow error σ_g,j (a gain-equivalent standard error) and where it comes from.

    Taken from the valve model's ``fit`` record: its ``flow_error_rel`` (four numbers, as
    :func:`pneuid.identify.synth.plant_valve_model` records its map's error against the plant's
    law) when present; else, from the standard errors σ_k of the map's increments δ_k that
    ``pneuid fit-valve`` saves, σ_g,j = (Σ_k (δ_k/σ_k)²)^(−1/2): the standard error of a common gain
    on valve j's map, were its increments independent. None when the record carries neither.

    Parameters
    ----------
    valve : ValveModel

    Returns
    -------
    (ndarray (4,), str) or None
        σ_g per valve (u1_in, u1_out, u2_in, u2_out; relative, 0.01 = 1 %) and its source.

    Raises
    ------
    InputError
        ``flow_error_rel`` is not four finite numbers ≥ 0.
    """
    rec = valve.fit or {}
    given = rec.get("flow_error_rel")
    if given is not None:
        vals = given if isinstance(given, (list, tuple)) else [given]
        ok = len(vals) == 4 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                    and v >= 0 for v in vals)
        if not ok:
            raise InputError("valve model", "fit.flow_error_rel",
                             f"must be 4 numbers ≥ 0 (one per valve), got {given!r}")
        return np.asarray(vals, dtype=float), "the valve model's recorded flow error"
    pars = rec.get("parameters")
    if not isinstance(pars, dict):
        return None
    out = []
    for vm in valve.valves:
        d, m = vm.degree
        info = 0.0
        for i in range(1, d + 1):
            for k in range(m + 1):
                e = pars.get(f"{vm.name}.d{i}{k}")
                if not isinstance(e, dict):
                    continue
                val, se = e.get("value"), e.get("stderr")
                if isinstance(val, (int, float)) and isinstance(se, (int, float)) and val > 0 and se > 0 \
                        and math.isfinite(val) and math.isfinite(se):
                    info += (val / se) ** 2
        if info <= 0.0:
            return None
        out.append(info ** -0.5)
    return np.asarray(out), "fit-valve's standard errors of the map's increments"


def _flow_gain_sensitivity(prob: StageProblem, J: np.ndarray, scale: np.ndarray, n_valve: int,
                           eps: float = 1e-4) -> np.ndarray:
    """(p, 4): how a fit's free parameters move per unit relative flow gain g_j of each valve map [θ units].

    A gain g_j scales valve j's Bernstein coefficients (its flow) and is held at 1. The weighted
    residuals' derivative in it, J_g, comes from central differences (the model is smooth in g);
    the parameters then move as for any held parameter, δθ = −(JᵀJ)⁻¹JᵀJ_g·δg (``J`` in ξ, the
    columns of the parameters kept, ``scale`` theirs).
    """
    th = np.array([p.value for p in prob.params])
    xi = prob.xi(th)
    saved = [s.chamber_consts for s in prob.segs]  # type: ignore[attr-defined]
    cols = []
    try:
        for j in range(4):
            coef = slice(j * n_valve + 5, (j + 1) * n_valve)
            out = []
            for sign in (1.0, -1.0):
                for s, c in zip(prob.segs, saved):
                    c = c.copy()
                    c[coef] *= 1.0 + sign * eps
                    s.chamber_consts = c  # type: ignore[attr-defined]
                out.append(np.concatenate([r.ravel() for r in prob.residuals(xi)]))
            cols.append((out[0] - out[1]) / (2.0 * eps))
    finally:
        for s, c in zip(prob.segs, saved):
            s.chamber_consts = c  # type: ignore[attr-defined]
    return -np.linalg.lstsq(J, np.stack(cols, axis=1), rcond=None)[0] * scale[:, None]


# --------------------------------------------------------------------------------------------------
@dataclass
class StageFit:
    """The result of :func:`fit_stage`.

    Attributes
    ----------
    params : Parameters
        Every parameter with value, bounds, ``vary`` and ``stderr`` (the globals of
        :data:`GLOBAL_NAMES`, then ``p0.<run>.p1``/``p2``).
    start : PlantConfig
        The plant the fit started from; :meth:`plant` changes the fitted fields of it.
    valve : ValveModel
        The valve model the fit held fixed.
    nrmse : dict
        {run: {"p1", "p2", "x"}}: RMS(sim − meas)/(max − min of meas) of the fitted runs.
    validation : dict
        The same for held-out runs.
    stats : dict
        Runs, samples, iterations, status, residual noise per channel, timing.
    warnings : list of str
    """

    params: Parameters
    start: PlantConfig
    valve: ValveModel
    nrmse: dict[str, dict[str, float]]
    validation: dict[str, dict[str, float]]
    stats: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    correlation: pd.DataFrame | None = None
    _segs: dict[str, list[Any]] = field(default_factory=dict, repr=False)
    """Per run, its :class:`StageSegment` (joint fit) or :class:`StagedSegment` (staged) stretches."""
    _kern: Any = field(default=None, repr=False)
    """What :meth:`simulate` runs: the joint fit's :class:`StageKernel` or the staged fit's
    :class:`pneuid.identify.mechanics.StagedPlantKernel`."""
    adequacy: Any = None
    """:class:`pneuid.identify.adequacy.Adequacy`: residual analysis and the verdict (docs/design.md §5.6)."""
    valve_file: Path | None = None
    """The valve model's JSON, when known: :meth:`save` names it (path and SHA-256) in ``[valve_model]``."""
    _commands: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    """Per run, its logged commands (N, 4) [V]: the inputs of the residual analysis."""

    @property
    def adequate(self) -> bool:
        """The adequacy verdict (True when no check failed)."""
        return bool(self.adequacy is None or self.adequacy.adequate)

    def residuals(self, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per fitted segment of run ``name``: simulated − measured (n, 3) [Pa, Pa, m] and the commands (n, 4) [V]."""
        kern = self._kern if self._kern is not None else stage_kernel(self.valve, self.stats.get("substeps", 4))
        names = getattr(kern, "global_names", GLOBAL_NAMES)
        out = []
        u = self._commands.get(name)
        for seg in self._segs[name]:
            th = np.array([self.value(n) for n in names] + list(self._initial(seg)))
            r, _ = kern.run(seg, th, False)
            cmd = u[seg.start:seg.start + seg.n] if u is not None else np.zeros((seg.n, 4))
            out.append((np.asarray(r, float), cmd))
        return out

    def value(self, name: str) -> float:
        """Fitted value of a parameter (SI, see :data:`GLOBAL_NAMES`)."""
        return self.params[name].value

    def plant(self) -> PlantConfig:
        """The start plant with the fitted mass, friction, index, mode and biases (the Coulomb term has no key)."""
        v = self.value
        return self.start.with_changes(
            geometry={"mass_kg": v("mass_kg")},
            structure={"viscous_N_s_m": max(v("viscous_N_s_m"), 0.0), "mode_enabled": True,
                       "mode_Hz": v("mode_Hz"), "mode_zeta": v("mode_zeta"), "piston_fraction": v("piston_fraction")},
            conditions={"polytropic_n": v("polytropic_n")},
            sensors={"pressure_bias_Pa": (v("bias1_Pa"), v("bias2_Pa"))},
        ).validate("fitted plant")

    def to_frame(self) -> pd.DataFrame:
        """One row per parameter (value, stderr, bounds, vary, unit, at_bound, doc)."""
        return self.params.to_frame()

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary: parameters ± standard errors, NRMSE, warnings, statistics."""
        def clean(x: float | None) -> float | None:
            return None if x is None or not math.isfinite(x) else float(x)

        parts = self.stats.get("stderr_parts") or {}

        def entry(p: Any) -> dict[str, Any]:
            e = {"value": p.value, "stderr": clean(p.stderr), "unit": p.unit, "vary": p.vary,
                 "at_bound": p.at_bound(1e-5)}
            if p.name in parts:
                # The staged fit's chamber parameters: stderr is the root sum square of the two.
                e["stderr_statistical"] = clean(parts[p.name]["statistical"])
                e["stderr_valve_model"] = clean(parts[p.name]["valve_model"])
            return e

        return {
            "format": "pneuid.stage_fit", "version": 1,
            "parameters": {p.name: entry(p) for p in self.params},
            "nrmse": self.nrmse, "validation_nrmse": self.validation,
            "stats": {k: v for k, v in self.stats.items() if isinstance(v, (int, float, str, list, dict))},
            "warnings": list(self.warnings),
            "adequate": self.adequate,
            "adequacy": self.adequacy.to_dict() if self.adequacy is not None else None,
            "correlation": ({"names": [str(n) for n in self.correlation.index],
                             "matrix": [[clean(float(x)) for x in row] for row in self.correlation.to_numpy()]}
                            if self.correlation is not None else None),
        }

    def plant_tables(self, path: str | Path | None = None) -> dict[str, Any]:
        """The plant file's layout :meth:`save` writes: :meth:`plant`, the valve model's timing and lags, and the
        tables ``[friction]`` (the identified Coulomb force) and ``[valve_model]`` (file relative to ``path``, SHA-256).

        The valve model's delay τ carries the pressure sensor's lag τ_m (fit-valve models none), which the plant
        simulates itself: ``[timing] valve_delay_s`` = τ − τ_m. Each valve's ``lag_s`` is its fitted lag T_j
        (staged fit with valve lags) or the valve model's common lag T.
        """
        import hashlib
        import os

        data = self.plant().to_dict()
        sensor_lag = float(self.stats.get("sensor_lag_s", 0.0) or 0.0) if self.stats.get("method") == "staged" else 0.0
        data.setdefault("timing", {})["valve_delay_s"] = max(self.valve.transport_delay_s - sensor_lag, 0.0)
        lags = [self.value(n) if n in self.params and self.params[n].vary else self.valve.lag_s
                for n in VALVE_LAG_NAMES]
        for v, T in zip(data.get("valves", []), lags):
            v["lag_s"] = float(T)
        pc = self.params["coulomb_N"] if "coulomb_N" in self.params else None
        fc = pc.value if pc is not None else 0.0
        # On its zero bound the data found none: no table (the plant without [friction] has none).
        if pc is not None and fc > 0.0 and pc.at_bound(1e-5) != "min":
            data["friction"] = {"coulomb_N": float(fc)}
        if self.valve_file is not None and Path(self.valve_file).is_file():
            vf = Path(self.valve_file).resolve()
            base = Path(path).resolve().parent if path is not None else Path.cwd()
            data["valve_model"] = {"file": Path(os.path.relpath(vf, base)).as_posix(),
                                   "sha256": hashlib.sha256(vf.read_bytes()).hexdigest()}
        return data

    def save(self, path: str | Path) -> Path:
        """Write :meth:`plant_tables` as a plant TOML (atomically), with the fit summary and the verdict as comments."""
        import tomli_w

        from pneuid.io import write_text

        lines = ["# Plant identified by pneuid fit-stage (docs/design.md §5.5) from "
                 + ", ".join(self.stats["runs"]) + ".",
                 "# Fitted: geometry.mass_kg, structure.viscous_N_s_m/mode_*/piston_fraction, "
                 "conditions.polytropic_n, sensors.pressure_bias_Pa, friction.coulomb_N; timing.valve_delay_s and "
                 "valves[].lag_s from the valve model (and the fitted lags); the rest is the start plant."]
        # The verdict, in a line every reader of the plant format passes over and pneuid's tools look for
        # (docs/design.md §5.6).
        lines.append(f"# adequate = {'true' if self.adequate else 'false'}")
        if self.adequacy is not None:
            lines += [f"# inadequate: {r}" for r in self.adequacy.reasons]
        for p in self.params:
            if p.name in GLOBAL_NAMES:
                se = "fixed" if not p.vary else (f"± {p.stderr:.4g}" if p.stderr is not None and math.isfinite(p.stderr)
                                                  else "(no stderr)")
                lines.append(f"# {p.name} = {p.value:.6g} {se} {p.unit}".rstrip())
        text = "\n".join(lines) + "\n\n" + tomli_w.dumps(self.plant_tables(path))
        return write_text(path, text)

    def report(self) -> str:
        """The fit report as text (parameters at a bound flagged)."""
        st = self.stats
        lines = ["stage fit (pneuid fit-stage)", "=" * 28,
                 f"runs: {', '.join(st['runs'])} ({st['samples']} samples)"
                 + (f"; held out: {', '.join(st['validation_runs'])}" if st["validation_runs"] else ""),
                 *self._model_lines(),
                 f"solver: IPOPT, Gauss–Newton Hessian, {st['iterations']} iterations, status {st['status']}, "
                 f"{st['time_s']:.1f} s; residual noise p1 {st['sigma'][0]:.3g} Pa, p2 {st['sigma'][1]:.3g} Pa, "
                 f"x {st['sigma'][2] * 1e6:.3g} µm", ""]
        lines.append(self.params.fit_report(names=list(GLOBAL_NAMES)))
        lines += ["", "NRMSE of the simulated outputs (RMS error / range of the measurement):"]
        for label, table in (("", self.nrmse), ("  [held out]", self.validation)):
            for name, v in table.items():
                lines.append(f"  {name:<16} p1 {v['p1'] * 100:6.2f} %   p2 {v['p2'] * 100:6.2f} %   "
                             f"x {v['x'] * 100:6.3f} %{label}")
        if st.get("method") == "staged":
            lines += ["", *self._parts_lines(),
                      "standard errors: the largest of σ̂²(JᵀJ)⁻¹, a batch-means estimate and σ̂²τ_int(JᵀJ)⁻¹ per "
                      "stage (docs/design.md §5.6); those of "
                      "n, the biases and the lags include the mechanics' uncertainty (propagated)"
                      + ("" if st.get("valve_flow_error") else "; they do not include the bias of the valve "
                         "model's mismatch, which reaches n and the biases only (the valve model carries no flow "
                         "uncertainty)"),
                      "NRMSE: the whole fitted plant (valve model with each valve's lag, chambers, sensor lag, stage "
                      "driven by the chambers' force) simulated segment by segment; held-out runs whole from rest"]
        else:
            lines += ["", "standard errors: the largest of σ̂²(JᵀJ)⁻¹, a batch-means estimate and σ̂²τ_int(JᵀJ)⁻¹; they "
                      "do not include "
                      "the bias of the model's mismatch (the valve model is held fixed)"]
        if self.warnings:
            lines += ["", "warnings:"] + [f"  - {w}" for w in self.warnings]
        if self.adequacy is not None:
            lines += ["", *self.adequacy.report_lines(), "", self.adequacy.block()]
        return "\n".join(lines)

    def _model_lines(self) -> list[str]:
        st = self.stats
        valve = (f"fitted valve NL held fixed (delay {self.valve.transport_delay_s * 1e3:.2f} ms, lag "
                 f"{self.valve.lag_s * 1e3:.2f} ms)")
        if st.get("method") == "staged":
            return [f"model (staged): 1. two-mass stage with viscous and Coulomb friction driven by the measured "
                    f"piston force (sensor lag {st['sensor_lag_s'] * 1e3:.2f} ms undone, force offset of the biases), "
                    "output error on x; 2. polytropic chambers with the " + valve + f" (the commands delayed by "
                    f"it less the sensor lag, which the chambers model), the sensor lag and biases, "
                    f"the stage of 1 held, output error on p1, p2; RK4, {st['substeps']} sub-steps per sample",
                    f"force offset F_0 = {self.value('force_offset_N'):.4g} N (−A(β1 − β2) from the mechanics)",
                    *self._lag_lines()]
        return [f"model: {valve}, polytropic chambers, two-mass stage with viscous and Coulomb "
                f"friction, sensor biases; RK4, {st['substeps']} sub-steps per sample"]

    def _parts_lines(self) -> list[str]:
        """The chamber parameters' standard errors split into the statistical and the valve model's part."""
        fe, parts = self.stats.get("valve_flow_error"), self.stats.get("stderr_parts") or {}
        if not fe or not parts:
            return []
        lines = ["standard errors of the chambers' parameters = √(statistical² + valve model²); the valve model's "
                 "part: each map's relative flow error σ_g (" + ", ".join(f"{x * 100:.3g}" for x in fe["per_valve"])
                 + f" %, {fe['source']}) taken as an unknown gain on that valve",
                 f"  {'parameter':<20} {'statistical':>11} {'valve model':>11}  unit"]
        for n, v in parts.items():
            if v["valve_model"] is None:
                continue
            lines.append(f"  {n:<20} {v['statistical']:>11.3g} {v['valve_model']:>11.3g}  {self.params[n].unit}")
        return lines + [""]

    def _lag_lines(self) -> list[str]:
        """The chambers' per-valve lags, when they were fitted."""
        if not self.stats.get("valve_lags") or VALVE_LAG_NAMES[0] not in self.params:
            return []
        parts = []
        for n in VALVE_LAG_NAMES:
            p = self.params[n]
            se = f" ± {p.stderr * 1e3:.3f}" if p.stderr is not None and math.isfinite(p.stderr) else ""
            parts.append(f"{n[4:-2]} {p.value * 1e3:.3f}{se}")
        return ["valve lags T_j of the chambers (nuisance, the valve model's common lag refined) [ms]: "
                + ", ".join(parts)]

    def simulate(self, name: str) -> pd.DataFrame:
        """Measured and simulated p1, p2, x of a fitted run (segment by segment, as fitted) or a held-out run.

        A held-out run is simulated whole from rest, from its first samples (less the fitted biases).
        The model is the fit's own: for the staged fit its chambers (each valve's lag, the sensor
        lag) driving the stage with their force.
        """
        kern = self._kern if self._kern is not None else stage_kernel(self.valve, self.stats.get("substeps", 4))
        names = getattr(kern, "global_names", GLOBAL_NAMES)
        frames = []
        for seg in self._segs[name]:
            th = np.array([self.value(n) for n in names] + list(self._initial(seg)))
            r, _ = kern.run(seg, th, False)
            sim = seg.meas + r
            frames.append(pd.DataFrame({"time_s": seg.time, "p1_Pa": seg.meas[:, 0], "p2_Pa": seg.meas[:, 1],
                                        "x_m": seg.meas[:, 2], "p1_sim_Pa": sim[:, 0], "p2_sim_Pa": sim[:, 1],
                                        "x_sim_m": sim[:, 2]}))
        return pd.concat(frames, ignore_index=True)

    def _initial(self, seg: Any) -> tuple[float, ...]:
        keys = [f"p0.{seg.name}.{k}" for k in INITIAL_NAMES]
        if keys[0] in self.params:
            return tuple(self.params[k].value for k in keys)
        # The true pressure leads the lagged sensor by τ_m·Ṗ (a staged segment knows it).
        lead = getattr(seg, "sensor_offset", np.zeros(2))
        return (seg.meas[0, 0] - self.value("bias1_Pa") + lead[0], seg.meas[0, 1] - self.value("bias2_Pa") + lead[1],
                seg.x0, 0.0, 0.0, 0.0)

    def plot(self, out_dir: str | Path) -> list[Path]:
        """One PNG per run (``stage_<run>.png``): measured and simulated p1, p2, x and their errors; and the
        residual analysis (``residuals.png``)."""
        from pneuid.identify.plots import _pyplot, _save

        plt = _pyplot()
        out = []
        for name in self._segs:
            df = self.simulate(name)
            t = df["time_s"].to_numpy()
            fig, axes = plt.subplots(2, 3, figsize=(15, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
            for k, (col, unit, sc) in enumerate((("p1", "kPa", 1e-3), ("p2", "kPa", 1e-3), ("x", "mm", 1e3))):
                meas = df[f"{col}_Pa" if col != "x" else "x_m"].to_numpy() * sc
                sim = df[f"{col}_sim_Pa" if col != "x" else "x_sim_m"].to_numpy() * sc
                axes[0, k].plot(t, meas, lw=0.8, label="measured")
                axes[0, k].plot(t, sim, lw=0.8, label="simulated (fitted stage)")
                axes[0, k].set_title(f"{name}: {col}" + (" [held out]" if name in self.validation else ""))
                axes[0, k].set_ylabel(f"{col} [{unit}]")
                axes[0, k].grid(True, alpha=0.3)
                axes[0, k].legend(fontsize=8)
                axes[1, k].plot(t, sim - meas, lw=0.6, color="C3")
                axes[1, k].set_ylabel(f"sim − meas [{unit}]")
                axes[1, k].set_xlabel("t [s]")
                axes[1, k].grid(True, alpha=0.3)
            fig.tight_layout()
            safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
            out.append(_save(fig, Path(out_dir) / f"stage_{safe}.png"))
            plt.close(fig)
        if self.adequacy is not None:
            from pneuid.identify.adequacy import plot_residual_tests
            from pneuid.identify.plots import residuals_plot_path

            out.append(plot_residual_tests(self.adequacy.tests, residuals_plot_path(out_dir), "stage fit"))
        return out


# --------------------------------------------------------------------------------------------------
_BIAS_NAMES = frozenset({"bias1_Pa", "bias2_Pa", "bias_mean_Pa", "force_offset_N"})
"""β1 = β̄ − F_0/(2A), β2 = β̄ + F_0/(2A): correlations among these are by construction, not of the data."""

_PHYSICAL_BOUNDS = {"mass_kg": ("min", "max"), "viscous_N_s_m": ("max",), "coulomb_N": ("max",),
                    "polytropic_n": ("min", "max"), "mode_Hz": ("min", "max"), "mode_zeta": ("min", "max"),
                    "piston_fraction": ("min", "max"), "bias1_Pa": ("min", "max"), "bias2_Pa": ("min", "max"),
                    "bias_mean_Pa": ("min", "max"), "force_offset_N": ("min", "max"),
                    **{n: ("min", "max") for n in VALVE_LAG_NAMES}}
"""The bounds of each parameter that mean the model was pressed to an edge (zero friction is no edge)."""


def stage_adequacy(fit: StageFit, max_lag: int = 50, held: Sequence[str] = ()) -> Any:
    """Residual analysis of p1, p2 and x against the four commands over the fitted runs, and the verdict."""
    from pneuid.identify.adequacy import assess, residual_test

    pieces = [pc for name in fit.stats["runs"] for pc in fit.residuals(name)]
    inputs = ("u1_in", "u1_out", "u2_in", "u2_out")
    tests = [residual_test(o, [(r[:, k], u) for r, u in pieces], inputs, max_lag) for k, o in enumerate(("p1", "p2", "x"))]
    bounds = []
    for n, sides in _PHYSICAL_BOUNDS.items():
        if n in fit.params:
            p = fit.params[n]
            side = p.at_bound(1e-5)
            if side in sides:
                bounds.append(f"{n} = {p.value:.4g} {p.unit} [at {side}]".replace("  ", " "))
    n_free = sum(1 for p in fit.params if p.vary and not p.name.startswith("p0."))
    return assess(tests, fit.nrmse, fit.validation, ("p1", "p2", "x"), at_bound=bounds, n_params=n_free,
                  correlation=fit.correlation, correlation_skip=[set(_BIAS_NAMES)],
                  held=held, kind="stage")


def _run_name(run: Any, i: int) -> str:
    return Path(run.path).stem if getattr(run, "path", None) is not None else f"run{i + 1}"


def _check_run(run: Any, name: str, valve: ValveModel) -> None:
    src = run.path if run.path is not None else name
    if "x_m" not in run.data.columns:
        raise InputError(src, "x_m", "a blocked-piston run (no x_m column): fit-stage needs free-piston runs")
    if len(run.data) < 2 * CHUNK:
        raise InputError(src, None, f"{len(run.data)} samples are too few for fit-stage (at least {2 * CHUNK})")
    if abs(run.meta.p_supply_Pa - valve.p_supply_Pa) > 0.05 * valve.p_supply_Pa:
        raise InputError(src, "[conditions].p_supply_Pa", f"{run.meta.p_supply_Pa:.0f} Pa differs from the valve "
                         f"model's {valve.p_supply_Pa:.0f} Pa by more than 5 %: the valve map does not hold there")


def _start_parameters(start: PlantConfig, segs: Sequence[StageSegment], fix: Mapping[str, float]) -> Parameters:
    st, g = start.structure, start.geometry
    b1, b2 = start.sensors.pressure_bias_Pa
    vals = {"mass_kg": g.mass_kg, "viscous_N_s_m": st.viscous_N_s_m, "coulomb_N": 1.0,
            "polytropic_n": start.conditions.polytropic_n, "mode_Hz": st.mode_Hz, "mode_zeta": st.mode_zeta,
            "piston_fraction": st.piston_fraction, "bias1_Pa": b1, "bias2_Pa": b2}
    nyq = 0.5 / min(s.dt for s in segs)
    bounds = {"mass_kg": (0.01 * g.mass_kg, 100.0 * g.mass_kg), "viscous_N_s_m": (0.0, math.inf),
              "coulomb_N": (0.0, math.inf), "polytropic_n": (1.0, 1.4),
              "mode_Hz": (max(0.2 * st.mode_Hz, 1.0), min(5.0 * st.mode_Hz, 0.9 * nyq)), "mode_zeta": (1e-4, 1.0),
              "piston_fraction": (0.01, 0.99), "bias1_Pa": (-2e4, 2e4), "bias2_Pa": (-2e4, 2e4)}
    scales = {"mass_kg": g.mass_kg, "viscous_N_s_m": max(st.viscous_N_s_m, 10.0), "coulomb_N": 5.0,
              "polytropic_n": 0.1, "mode_Hz": st.mode_Hz, "mode_zeta": max(st.mode_zeta, 0.01),
              "piston_fraction": 0.1, "bias1_Pa": 500.0, "bias2_Pa": 500.0}
    p = Parameters()
    for n in GLOBAL_NAMES:
        unit, doc = _DOCS[n]
        v = float(fix.get(n, vals[n]))
        p.add(n, v, *bounds[n], vary=n not in fix, unit=unit, scale=scales[n], doc=doc)
    for s in segs:
        for c in (1, 2):
            p.add(f"p0.{s.name}.p{c}", float(s.meas[0, c - 1] - vals[f"bias{c}_Pa"]), 1e3, 2e6, unit="Pa",
                  scale=1e3, doc=f"initial pressure of chamber {c} in {s.name}")
        half = float(s.consts[-5])  # L/2
        p.add(f"p0.{s.name}.x", s.x0, -half, half, unit="m", scale=1e-5, doc=f"initial position in {s.name}")
        # A run starts at rest (the mode relaxed); a later segment starts in motion.
        moving = s.start > 0
        v0 = float(s.meas[2, 2] - s.meas[0, 2]) / (2 * s.dt) if moving else 0.0
        p.add(f"p0.{s.name}.v", v0, -5.0, 5.0, vary=moving, unit="m/s", scale=1e-3,
              doc=f"initial velocity in {s.name}")
        p.add(f"p0.{s.name}.dx_mode", 0.0, -1e-3, 1e-3, vary=moving, unit="m", scale=1e-6,
              doc=f"initial table deflection from the piston in {s.name}")
        p.add(f"p0.{s.name}.dv_mode", 0.0, -1.0, 1.0, vary=moving, unit="m/s", scale=1e-3,
              doc=f"initial table velocity relative to the piston in {s.name}")
    return p


def _nrmse(r: np.ndarray, meas: np.ndarray) -> dict[str, float]:
    rng = np.maximum(meas.max(axis=0) - meas.min(axis=0), 1e-300)
    v = np.sqrt(np.mean(r * r, axis=0)) / rng
    return {"p1": float(v[0]), "p2": float(v[1]), "x": float(v[2])}


def fit_stage(runs: Sequence[Any], valve: ValveModel | str | Path, *, start: PlantConfig | None = None,
              validate: Sequence[Any] = (), fix: Mapping[str, float] | None = None, substeps: int = 4,
              segment_s: float | None = 0.25, method: str = "staged", sensor_lag_s: float | None = None,
              max_iter: int = 200, compiled: bool = True,
              progress: Callable[[int, float], None] | None = None, valve_lags: bool = True,
              flow_error: float | Sequence[float] | None = None) -> StageFit:
    """Identify the stage of free-piston runs with the valve model held fixed (docs/design.md §5.5).

    Parameters
    ----------
    runs : sequence of pneuid.data.Run or paths
        Free-piston runs (``x_m`` logged) to fit.
    valve : ValveModel or path
        The valve model NL, its delay τ and lag T (``pneuid fit-valve``), held fixed.
    start : PlantConfig, optional
        Start values (mass M [kg], viscous friction b [N·s/m], index n, mode f_m [Hz], ζ_m, φ,
        biases β [Pa]) and the plant the result is written into; default the plant defaults.
    validate : sequence of Run or paths
        Held-out runs: NRMSE only.
    fix : mapping, optional
        {name: value} of parameters held (names of :data:`GLOBAL_NAMES`, SI units).
    substeps : int
        RK4 steps per sample.
    segment_s : float or None
        Length of the stretches each run is cut into [s], each with its own fitted initial state
        (pressures, position, velocity, the mode's deflection), so that a small force error of the
        fixed valve model does not integrate into a large position error over a long run; None
        fits every run as one stretch from rest.
    method : str
        ``"staged"`` (default): the mechanics from the measured pressures, then n and the biases
        from the chambers (:mod:`pneuid.identify.mechanics`), so the valve model's mismatch does not
        reach the mechanics; ``"joint"``: one output-error problem over the whole plant.
    sensor_lag_s : float, optional
        Pressure-sensor lag τ_m [s] the staged fit undoes and models; default the start plant's
        ``sensors.pressure_lag_s``; 0 ignores it. The joint fit has no sensor lag.
    max_iter : int
        IPOPT iterations per pass.
    compiled : bool
        Compile the model to native code when a C compiler is present.
    progress : callable(iteration, cost), optional
    valve_lags : bool
        Staged fit: fit each valve's own first-order lag T_j (four nuisance parameters, started
        from the valve model's common lag T) beside n and the biases' mean; False holds the common
        lag. The joint fit holds it.
    flow_error : float or sequence of 4 floats, optional
        Staged fit: the valve maps' relative flow error σ_g (one for the four valves, or one per
        valve; 0.001 = 0.1 %), which enters the standard errors of n, the biases and the lags as a
        systematic term (each valve's error taken as an unknown gain on its map); default from
        the valve model (:func:`valve_flow_error`); 0 leaves the term out.

    Returns
    -------
    StageFit

    Raises
    ------
    InputError
        A blocked-piston run, too short a run, a supply pressure the valve map was not made at, an
        unknown ``fix`` name, an unknown ``method``, a sensor lag outside [0, 0.1) s, a
        ``flow_error`` that is not 1 or 4 numbers ≥ 0.
    IdentifiabilityError
        The data cannot determine a segment's initial state (the message names what is missing). A
        plant parameter the data cannot determine is instead held at the start plant's value and the
        fit run again; the result lists it (``stats["held"]``, a warning, the adequacy record).
    SolverError
        The solver fails, the simulated model diverges or its sensitivities are not finite.
    """
    from pneuid import checks  # the API refuses what the command line refuses
    if isinstance(checks.instance(valve, (ValveModel, str, Path), "valve", "a ValveModel or a path"), ValveModel):
        checks.valve_model(valve, "valve")
    checks.instance(start, (PlantConfig, type(None)), "start")
    from pneuid.data import check_fit_runs  # the data's plausibility before any work (docs/design.md §3.1)
    runs, validate = check_fit_runs(runs, validate, fit="stage", plant=start)
    import time

    from pneuid.data import load_run
    from pneuid.identify.oe import solve_window
    from pneuid.identify.valve_model import load_valve

    t0 = time.process_time()
    if not isinstance(valve, ValveModel):
        valve = load_valve(valve)
    start = start or PlantConfig()
    fix = dict(fix or {})
    for n in fix:
        if n not in GLOBAL_NAMES + STAGED_FIXABLE:
            raise InputError("--fix", n, f"not a fit-stage parameter (one of {', '.join(GLOBAL_NAMES + STAGED_FIXABLE)})")
    runs = [load_run(r) if isinstance(r, (str, Path)) else r for r in runs]
    validate = [load_run(r) if isinstance(r, (str, Path)) else r for r in validate]
    if not runs:
        raise InputError("fit-stage", "RUN", "no run given")
    names: list[str] = []
    for i, r in enumerate([*runs, *validate]):
        n = _run_name(r, i)
        while n in names:
            n += "_"
        names.append(n)
    for r, n in zip([*runs, *validate], names):
        _check_run(r, n, valve)
    if method not in ("staged", "joint"):
        raise InputError("--method", None, f"{method!r}: one of staged, joint")
    if method == "joint" and any(n in STAGED_FIXABLE for n in fix):
        n = next(n for n in fix if n in STAGED_FIXABLE)
        raise InputError("--fix", n, "a parameter of the staged fit (--method staged); the joint fit holds "
                         f"one of {', '.join(GLOBAL_NAMES)}")
    valve, lag_note = _usable_lag(valve, [*runs, *validate], substeps)
    motion = _motion([*runs, *validate][:len(runs)])
    global _MOTION
    try:
        fit, fix, held = _fit_holding(runs, names, validate, valve, start, fix, substeps, segment_s, method,
                                      sensor_lag_s, max_iter, compiled, progress, valve_lags, flow_error, t0, motion)
    finally:
        _MOTION = None  # the messages of a later fit see their own runs
    if lag_note:
        fit.warnings.insert(0, lag_note)
    if held:
        fit.warnings.insert(0, "held at the start plant's values (the data cannot determine them): "
                            + ", ".join(f"{n} = {fix[n]:.6g}" for n in held))
        fit.stats["held"] = held
    fit._commands = {n: np.asarray(r.data[["u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"]].to_numpy(float))
                     for r, n in zip([*runs, *validate], names)}
    fit.adequacy = stage_adequacy(fit, held=held)
    return fit


def _fit_holding(runs: list[Any], names: list[str], validate: list[Any], valve: ValveModel, start: PlantConfig,
                 fix: dict[str, float], substeps: int, segment_s: float | None, method: str,
                 sensor_lag_s: float | None, max_iter: int, compiled: bool, progress: Any, valve_lags: bool,
                 flow_error: Any, t0: float, motion: dict[str, float]) -> tuple[StageFit, dict[str, float], list[str]]:
    """:func:`_fit_stage`, again with what the data cannot determine held at the start plant's value."""
    held: list[str] = []
    while True:
        try:
            fit = _fit_stage(runs, names, validate, valve, start, fix, substeps, segment_s, method, sensor_lag_s,
                             max_iter, compiled, progress, valve_lags, flow_error, t0, motion)
            break
        except np.linalg.LinAlgError as exc:
            raise SolverError(f"fit-stage: the model's sensitivities are not finite at the solver's result ({exc}); "
                              "start from a plant closer to the data (--plant) or check the valve model's delay and "
                              "lag") from None
        except IdentifiabilityError as exc:
            # What the data cannot determine is held at the start plant's value and the fit run again;
            # what cannot be held (a segment's initial state) stays an error.
            bad = list(getattr(exc, "undetermined", []))
            hold = {n: v for n, v in _plant_values(start, runs, valve).items() if n in bad and n not in fix}
            allowed = GLOBAL_NAMES + (STAGED_FIXABLE if method == "staged" else ())
            if not bad or any(n not in hold or n not in allowed for n in bad):
                raise
            fix = {**fix, **hold}
            held += list(hold)
    return fit, fix, held


def _plant_values(start: PlantConfig, runs: Sequence[Any], valve: ValveModel) -> dict[str, float]:
    """The value each parameter has in the start plant (the plant format has no Coulomb force: 0)."""
    st, g = start.structure, start.geometry
    b1, b2 = start.sensors.pressure_bias_Pa
    area = float(runs[0].meta.area_m2)
    return {"mass_kg": g.mass_kg, "viscous_N_s_m": st.viscous_N_s_m, "coulomb_N": 0.0,
            "polytropic_n": start.conditions.polytropic_n, "mode_Hz": st.mode_Hz, "mode_zeta": st.mode_zeta,
            "piston_fraction": st.piston_fraction, "bias1_Pa": b1, "bias2_Pa": b2,
            "bias_mean_Pa": (b1 + b2) / 2.0, "force_offset_N": -area * (b1 - b2),
            **{n: valve.lag_s for n in VALVE_LAG_NAMES}}


def _usable_lag(valve: ValveModel, runs: Sequence[Any], substeps: int) -> tuple[ValveModel, str | None]:
    """The valve model with a lag the model's RK4 sub-step can integrate, and a note when it was changed.

    A lag T shorter than half a sub-step h is below what the sampled model resolves, and RK4 on
    ė = (u − e)/T is unstable for h/T > 2.8: such a lag is folded into the transport delay (τ + T kept).
    """
    from dataclasses import replace

    dts = [float(np.median(np.diff(r.data["time_s"].to_numpy(float)))) for r in runs]
    h = min(dts) / max(int(substeps), 1)
    T = float(valve.lag_s)
    if not (0.0 < T < 0.5 * h):
        return valve, None
    err = (valve.fit or {}).get("parameters", {}).get("lag", {}).get("stderr") if isinstance(valve.fit, dict) else None
    se = f" ± {err * 1e3:.3g} ms" if isinstance(err, (int, float)) and math.isfinite(err) else ""
    note = (f"the valve model's lag {T * 1e3:.3g}{se} ms is shorter than half a model sub-step ({0.5 * h * 1e3:.3g} "
            f"ms): taken as a pure delay of {(valve.transport_delay_s + T) * 1e3:.3f} ms (τ + T)")
    return replace(valve, transport_delay_s=valve.transport_delay_s + T, lag_s=0.0), note


def _motion(runs: Sequence[Any]) -> dict[str, float]:
    """What the runs' motion shows: position span [m], top speed [m/s], fraction of samples at rest (|v| < 1 mm/s)."""
    spans, vmax, rest, n = [], 0.0, 0, 0
    for r in runs:
        x = r.data["x_m"].to_numpy(float)
        t = r.data["time_s"].to_numpy(float)
        dt = float(np.median(np.diff(t)))
        # Velocity over 5 ms: the encoder's quantisation would otherwise read as motion.
        k = max(1, int(round(0.005 / dt)))
        v = (x[k:] - x[:-k]) / (k * dt)
        spans.append(float(x.max() - x.min()))
        vmax = max(vmax, float(np.max(np.abs(v))) if v.size else 0.0)
        rest += int(np.sum(np.abs(v) < 1e-3))
        n += v.size
    return {"span_m": max(spans, default=0.0), "v_max_m_s": vmax, "rest_fraction": rest / max(n, 1)}


def _fit_stage(runs: list[Any], names: list[str], validate: list[Any], valve: ValveModel, start: PlantConfig,
               fix: dict[str, float], substeps: int, segment_s: float | None, method: str,
               sensor_lag_s: float | None, max_iter: int, compiled: bool, progress: Any, valve_lags: bool,
               flow_error: Any, t0: float, motion: dict[str, float]) -> StageFit:
    """The body of :func:`fit_stage` after its checks (the staged or the joint fit)."""
    import time

    from pneuid.identify.oe import solve_window

    global _MOTION
    _MOTION = motion
    if method == "staged":
        lag = start.sensors.pressure_lag_s if sensor_lag_s is None else float(sensor_lag_s)
        if not (math.isfinite(lag) and 0.0 <= lag < 0.1):
            raise InputError("--sensor-lag-s", None, f"{lag!r} s: a pressure-sensor lag in [0, 0.1) s")
        errors: tuple[np.ndarray, str] | None
        if flow_error is None:
            errors = valve_flow_error(valve)
        else:
            given = np.atleast_1d(np.asarray(flow_error, dtype=float)).ravel()
            if given.size not in (1, 4) or not np.all(np.isfinite(given)) or np.any(given < 0):
                raise InputError("--valve-flow-error", None,
                                 f"{flow_error!r}: one relative flow error ≥ 0, or four (one per valve)")
            errors = (np.broadcast_to(given, (4,)).copy(), "as given to fit-stage")
        return fit_staged(runs, names[:len(runs)], validate, names[len(runs):], valve, start, fix, substeps,
                          segment_s, lag, max_iter, compiled, progress, valve_lags=valve_lags, flow_error=errors)
    kern = stage_kernel(valve, substeps, compiled)
    by_run = {n: prepare_segments(r, n, valve, substeps, segment_s) for r, n in zip(runs, names)}
    segs = [s for v in by_run.values() for s in v]
    vsegs = {n: prepare_segments(r, n, valve, substeps, None) for r, n in zip(validate, names[len(runs):])}
    params = _start_parameters(start, segs, fix)

    status, iterations = "?", 0
    sigma = np.array(NOMINAL_SIGMA)
    theta = np.array([p.value for p in params])
    for npass in range(2):
        prob = StageProblem(segs, kern, params, sigma, progress)
        xi0 = prob.xi(theta)
        lb = np.array([(params[prob.names[i]].min - r) / s for i, r, s in zip(prob.free, prob.ref, prob.scale)])
        ub = np.array([(params[prob.names[i]].max - r) / s for i, r, s in zip(prob.free, prob.ref, prob.scale)])
        # The first pass (nominal weights) only has to come near: the weighted second pass refines.
        xs, st = solve_window(prob, xi0, lb, ub, max_iter if npass else min(max_iter, 40), 1e-12)
        status, iterations = st["status"], iterations + st["iterations"]
        if npass:
            xs, polish = _polish(prob, xs, lb, ub)
            iterations += polish
        theta = prob.theta(xs)
        for p, v in zip(params, theta):
            p.value = float(v)
        res = prob.residuals(prob.xi(theta))
        raw = np.vstack([r * sigma for r in res])
        # Second pass: each output weighted by its own residual noise (a floor keeps noise-free data finite).
        sigma = np.maximum(np.sqrt(np.mean(raw * raw, axis=0)), [1e-6, 1e-6, 1e-12])
    if not math.isfinite(prob.cost(prob.xi(theta))) or prob.cost(prob.xi(theta)) >= 1e29:
        raise SolverError("fit-stage: the simulated stage diverged; start from a plant closer to the data (--plant)")
    prob = StageProblem(segs, kern, params, sigma, None)
    r, J = prob.jacobian(prob.xi(theta))
    # Parameters on a bound get no standard error and leave the covariance.
    names_free = [prob.names[i] for i in prob.free]
    on_bound = np.array([params[n].at_bound(1e-5) is not None for n in names_free])
    keep = ~on_bound
    warnings: list[str] = []
    cov = np.full((len(names_free), len(names_free)), np.nan)
    # At the optimum, bound or not: first what the Jacobian cannot separate at all, then (below)
    # what the noise leaves open.
    _identifiability(prob, J)
    if keep.any():
        probk = _Sub(prob, [i for i, k in zip(prob.free, keep) if k])
        sub = _covariance(prob, r, J[:, keep])
        vals = np.array([params[n].value for n in names_free])[keep]
        _identifiability(probk, J[:, keep], sub * np.outer(prob.scale[keep], prob.scale[keep]), vals)  # type: ignore[arg-type]
        cov[np.ix_(keep, keep)] = sub * np.outer(prob.scale[keep], prob.scale[keep])
    for k, n in enumerate(names_free):
        params[n].stderr = float(math.sqrt(cov[k, k])) if keep[k] else math.nan
        if on_bound[k] and n in GLOBAL_NAMES:
            warnings.append(f"{n} ended on its {params[n].at_bound(1e-5)} bound ({params[n].value:.4g} "
                            f"{params[n].unit}): no standard error")
    gi = [k for k, n in enumerate(names_free) if n in GLOBAL_NAMES and keep[k]]
    sd = np.sqrt(np.diag(cov)[gi])
    corr = cov[np.ix_(gi, gi)] / np.outer(sd, sd)
    gnames = [names_free[k] for k in gi]
    for a in range(len(gi)):
        for b in range(a + 1, len(gi)):
            if abs(corr[a, b]) > 0.99:
                warnings.append(f"{gnames[a]} and {gnames[b]} are strongly correlated ({corr[a, b]:+.3f}): "
                                "the data barely tell them apart")
    fit = StageFit(params, start, valve, {}, {}, {}, warnings, pd.DataFrame(corr, index=gnames, columns=gnames),
                   {**by_run, **vsegs}, kern)
    for table, group in ((fit.nrmse, by_run), (fit.validation, vsegs)):
        for name in group:
            df = fit.simulate(name)
            meas = df[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
            table[name] = _nrmse(df[["p1_sim_Pa", "p2_sim_Pa", "x_sim_m"]].to_numpy() - meas, meas)
    fit.stats = {"runs": list(by_run), "validation_runs": list(vsegs),
                 "samples": int(sum(s.n for s in segs)), "segments": len(segs), "segment_s": segment_s,
                 "iterations": iterations, "status": status, "substeps": substeps,
                 "sigma": [float(x) for x in sigma], "time_s": time.process_time() - t0, "method": "joint"}
    return fit


# --------------------------------------------------------------------------------------------------
# The staged fit (its models and helpers in pneuid.identify.mechanics)
def prepare_staged_segments(run: Any, name: str, valve: ValveModel, substeps: int, segment_s: float | None,
                            sensor_lag_s: float) -> list[StagedSegment]:
    """:class:`StagedSegment` stretches of ``segment_s`` (the whole run for None) of a free-piston run."""
    df = run.data
    m = run.meta
    t = df["time_s"].to_numpy(dtype=float)
    dt = float(np.median(np.diff(t)))
    u = df[["u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"]].to_numpy(dtype=float)
    meas = np.c_[df["p1_Pa"].to_numpy(float), df["p2_Pa"].to_numpy(float), df["x_m"].to_numpy(float)]
    force, lag_off = measured_force(t, meas[:, 0], meas[:, 1], m.area_m2, sensor_lag_s, substeps)
    # The valve model's delay τ is fit-valve's, whose chambers have no sensor lag: it carries τ_m,
    # which the chambers here model themselves.
    cmds = delayed_substep_commands(u, max(valve.transport_delay_s - sensor_lag_s, 0.0), dt, substeps)
    mech_in = np.c_[force, meas[:, 2]]
    ch_in = np.c_[cmds, force, np.zeros((len(t), 2 * (2 * substeps + 1))), meas[:, :2]]
    consts = np.concatenate([_valve_consts(valve), [m.p_supply_Pa, m.p_ambient_Pa, m.area_m2, m.stroke_m / 2.0,
                                                    m.dead_volume_m3, R_AIR * m.temperature_K,
                                                    max(valve.lag_s, 1e-9), max(sensor_lag_s, 1e-6),
                                                    dt / substeps]])
    e = _lag_states(cmds, valve.lag_s, dt / substeps, substeps)
    n = len(t)
    edges = segment_edges(n, dt, segment_s, CHUNK)
    segs = []
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        segs.append(StagedSegment(name if len(edges) == 2 else f"{name}#{i}", name, b - a, dt, float(meas[a, 2]), a,
                                  np.ascontiguousarray(mech_in[a:b]), np.ascontiguousarray(ch_in[a:b]), consts,
                                  meas[a:b], e[a], lag_off[a] if sensor_lag_s > 0 else np.zeros(2), t[a:b],
                                  force[a:b].copy()))
    return segs


class WhitenedProblem(StageProblem):
    """A :class:`pneuid.identify.stage.StageProblem` whose residuals and Jacobian pass, segment by
    segment, through the fixed filter ``ba`` = (b, a) of :func:`whitening_filter`."""

    def __init__(self, segs: Sequence[StagedSegment], kern: Any, params: Parameters, sigma: Sequence[float],
                 progress: Callable[[int, float], None] | None, ba: tuple[np.ndarray, np.ndarray]) -> None:
        super().__init__(segs, kern, params, sigma, progress)  # type: ignore[arg-type]
        self.ba = ba

    def raw_residuals(self, xi: np.ndarray) -> list[np.ndarray]:
        """The weighted residuals before the filter, per segment."""
        return StageProblem.residuals(self, xi)

    def residuals(self, xi: np.ndarray) -> list[np.ndarray]:
        return [_filter(self.ba, r) for r in StageProblem.residuals(self, xi)]

    def jacobian(self, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, J = StageProblem.jacobian(self, xi)
        rows, a = [], 0
        for s in self.segs:
            m = s.n * self.n_out
            rows.append((_filter(self.ba, r[a:a + m]), _filter(self.ba, J[a:a + m])))
            a += m
        return np.concatenate([x[0] for x in rows]), np.vstack([x[1] for x in rows])

def _solve(prob: Any, params: Any, max_iter: int) -> tuple[np.ndarray, str, int]:
    """IPOPT, then Gauss–Newton polish; the parameters take the result. Returns θ, status, iterations."""
    from pneuid.identify.oe import solve_window

    xi0 = prob.xi(np.array([p.value for p in params]))
    lb = np.array([(params[prob.names[i]].min - r) / s for i, r, s in zip(prob.free, prob.ref, prob.scale)])
    ub = np.array([(params[prob.names[i]].max - r) / s for i, r, s in zip(prob.free, prob.ref, prob.scale)])
    xs, st = solve_window(prob, xi0, lb, ub, max_iter, 1e-12)
    xs, polish = _polish(prob, xs, lb, ub)
    theta = prob.theta(xs)
    for p, v in zip(params, theta):
        p.value = float(v)
    return theta, st["status"], st["iterations"] + polish


def fit_staged(runs: Sequence[Any], names: Sequence[str], validate: Sequence[Any], vnames: Sequence[str],
               valve: ValveModel, start: Any, fix: dict[str, float], substeps: int, segment_s: float | None,
               sensor_lag_s: float, max_iter: int, compiled: bool, progress: Any, intersample: bool = True,
               valve_lags: bool = True, flow_error: tuple[np.ndarray, str] | None = None) -> Any:
    """The staged fit behind :func:`fit_stage` (``method="staged"``, :mod:`pneuid.identify.mechanics`), docs/design.md §5.5.

    Parameters
    ----------
    runs, names : sequences
        The checked free-piston runs (``pneuid.data.Run``, starting at rest) and their names.
    validate, vnames : sequences
        Held-out runs and their names (NRMSE of the whole fitted plant only).
    valve : ValveModel
        The valve model NL with its delay τ [s] and lag T [s], held (stage 2 only).
    start : PlantConfig
        Start values and bounds (as the joint fit), and the encoder's resolution and noise [m]
        that weight the mechanics.
    fix : dict
        Held parameters {name: value} (SI); F_0 is held when both biases are.
    substeps : int
        RK4 steps per sample.
    segment_s : float or None
        Length of the chamber stage's segments [s]; None: whole runs.
    sensor_lag_s : float
        Pressure-sensor lag τ_m [s] undone in the force and modelled in the chambers.
    max_iter : int
        IPOPT iterations per solve.
    compiled : bool
        Compile the models when a C compiler is present.
    progress : callable(iteration, cost) or None
    intersample : bool
        Correct the force between samples by the chamber model and fit both stages again.
    valve_lags : bool
        Fit a lag T_j per valve beside n and the biases' mean (nuisance parameters, started from
        the valve model's common lag); False holds the common lag.
    flow_error : (ndarray (4,), str) or None
        The valve maps' relative flow errors σ_g,j and their source (:func:`valve_flow_error`);
        None: the chambers' standard errors are statistical only.

    Returns
    -------
    pneuid.identify.stage.StageFit
        With ``stats["method"] == "staged"`` and, among the parameters, the force offset
        ``force_offset_N`` F_0 [N], the biases' mean ``bias_mean_Pa`` β̄ [Pa] (β1, β2 derived from
        β̄ and F_0, with their propagated standard errors) and the valves' lags ``lag_*_s`` T_j [s];
        ``stats["stderr_parts"]`` splits the standard errors of these (n, β̄, β1, β2, T_j) into the
        statistical part and the valve model's (None without ``flow_error``), and
        ``stats["flow_gain_sensitivity"]`` holds their ∂θ/∂g_j per valve.
    """
    import time

    t0 = time.process_time()
    have_flow_error = flow_error is not None
    sigma_g = np.zeros(4) if flow_error is None else np.asarray(flow_error[0], dtype=float)
    mk = mechanics_kernel(substeps, compiled)
    dt_min = min(float(np.median(np.diff(r.data["time_s"].to_numpy(float)))) for r in runs)
    ck = chamber_kernel(valve, substeps, compiled, sensor_lag=sensor_lag_s >= 0.5 * dt_min / substeps)
    by_run = {n: prepare_staged_segments(r, n, valve, substeps, segment_s, sensor_lag_s) for r, n in zip(runs, names)}
    segs = [s for v in by_run.values() for s in v]
    # The mechanics are fitted to whole runs from rest (their whitened residuals do not drift);
    # the chambers to the segments, each started from the mechanics' state there.
    whole = {n: prepare_staged_segments(r, n, valve, substeps, None, sensor_lag_s) for r, n in zip(runs, names)}
    wsegs = [v[0] for v in whole.values()]
    wbase = _start_parameters(start, [prepare_segments(r, n, valve, substeps, None)[0] for r, n in zip(runs, names)],
                              fix)
    joint = {n: prepare_segments(r, n, valve, substeps, segment_s) for r, n in zip(runs, names)}
    base = _start_parameters(start, [s for v in joint.values() for s in v], fix)
    area = float(runs[0].meta.area_m2)
    b1, b2 = base["bias1_Pa"].value, base["bias2_Pa"].value

    iterations = 0
    # Stage 1 and 2; then the force between samples corrected by the model's own intersample
    # error, and both stages again from where they ended.
    for rnd in range(1 + int(intersample)):
        if rnd:
            _correct_force(by_run, ck, p2, sensor_lag_s, substeps)
            for name, run_segs in by_run.items():
                for seg in run_segs:
                    whole[name][0].mech_inputs[seg.start:seg.start + seg.n] = seg.mech_inputs
        # Stage 1: the mechanics from the measured force.
        if rnd == 0:
            p1 = Parameters()
            for n in MECH_NAMES:
                if n == "force_offset_N":
                    # The biases' force is known only when both are held.
                    held = "bias1_Pa" in fix and "bias2_Pa" in fix or n in fix
                    p1.add(n, float(fix.get(n, -area * (b1 - b2))), -area * 4e4, area * 4e4, vary=not held, unit="N",
                           scale=0.1,
                           doc="force offset F_0 = −A(β1 − β2) of the pressure-sensor biases")
                else:
                    _put(p1, base[n])
            for s in wsegs:
                for k in MECH_INITIAL:
                    # The whitened residuals do not see a constant: the position is set after the fit.
                    _put(p1, wbase[f"p0.{s.name}.{k}"],
                                                       **({"vary": False} if k == "x" else {}))
            # What weights the mechanics' residuals: the noise of the measured force and of the encoder.
            sigma_force = area * math.hypot(*(pressure_noise(r.data[c].to_numpy(float)) for r in runs[:1]
                                              for c in ("p1_Pa", "p2_Pa")))
            sn = start.sensors
            sigma_enc = math.hypot(sn.encoder_resolution_m / math.sqrt(12.0), sn.encoder_noise_m)
        ba = whitening_filter(p1["mass_kg"].value, p1["viscous_N_s_m"].value, sigma_force, sigma_enc, dt_min)
        prob1 = WhitenedProblem(wsegs, mk, p1, [1e-6], progress, ba)
        _, st1, it = _solve(prob1, p1, max_iter)
        iterations += it
        _shift_positions(prob1, p1, wsegs)
        r1 = np.concatenate([r.ravel() for r in prob1.residuals(prob1.xi(np.array([p.value for p in p1])))]) * 1e-6
        sigma_x = max(float(np.sqrt(np.mean(r1 * r1))), 1e-12)
        prob1 = WhitenedProblem(wsegs, mk, p1, [sigma_x], None, ba)
        th1 = np.array([p.value for p in p1])
        if not math.isfinite(prob1.cost(prob1.xi(th1))) or prob1.cost(prob1.xi(th1)) >= 1e29:
            raise SolverError("fit-stage: the simulated stage diverged; start from a plant closer to the data "
                              "(--plant)")

        # Stage 2: the chambers with the mechanics (and the motion they give) held.
        wc = (sigma_force / (p1["mass_kg"].value * sigma_enc)) ** 0.5
        raw1 = prob1.raw_residuals(prob1.xi(th1))
        _set_drift({s.run: r.ravel() * sigma_x for s, r in zip(wsegs, raw1)}, by_run, substeps,
                   max(wc / (4.0 * math.pi), 1.0))
        # Each segment's stage starts where the whole run's simulated stage is at that sample.
        seg_state: dict[str, np.ndarray] = {}
        for w in wsegs:
            thw = np.array([p1[n].value for n in MECH_NAMES] + [p1[f"p0.{w.name}.{k}"].value for k in MECH_INITIAL])
            run_segs = by_run[w.run]
            for seg, z in zip(run_segs, mk.states_at(w, thw, [sg.start for sg in run_segs])):
                seg_state[seg.name] = np.array([z[0], z[1], z[2] - z[0], z[3] - z[1]])
        old = p2 if rnd else None
        p2 = Parameters()
        # A held bias holds the mean too (β1 − β2 = −F_0/A: the other follows from the mechanics).
        f0 = p1["force_offset_N"].value
        mean = {"bias1_Pa": b1 + f0 / (2 * area), "bias2_Pa": b2 - f0 / (2 * area)}
        held_mean = (float(fix["bias_mean_Pa"]) if "bias_mean_Pa" in fix else
                     next((mean[k] for k in ("bias1_Pa", "bias2_Pa") if k in fix), None))
        # dβ̄/dF_0 when exactly one bias is held (β̄ then follows F_0), else 0.
        held_slope = 0.0
        if ("bias1_Pa" in fix) != ("bias2_Pa" in fix):
            held_slope = (1.0 if "bias1_Pa" in fix else -1.0) / (2 * area)
        for n in CHAMBER_NAMES:
            if old is not None:
                _put(p2, old[n], **({"value": held_mean} if n == "bias_mean_Pa" and held_mean is not None else {}))
            elif n == "bias_mean_Pa":
                p2.add(n, (b1 + b2) / 2 if held_mean is None else held_mean, -2e4, 2e4, vary=held_mean is None,
                       unit="Pa", scale=500.0, doc="mean β̄ = (β1 + β2)/2 of the pressure-sensor biases")
            elif n in VALVE_LAG_NAMES:
                T = max(valve.lag_s, 1e-9)
                # Never below half a sub-step: RK4 on the lag is stable there (h/T ≤ 2).
                lo = max(0.2 * T, 0.5 * dt_min / substeps) if valve.lag_s > 0 else 0.2 * T
                p2.add(n, float(fix.get(n, T)), min(lo, T), 5.0 * T, vary=valve_lags and valve.lag_s > 0 and n not in fix,
                       unit="s", scale=0.02 * T,
                       doc=f"first-order lag T of valve {n[4:-2]} (the valve model's common lag refined)")
            else:
                _put(p2, base[n])
        for n in MECH_NAMES:
            _put(p2, p1[n], vary=False)
        for s in segs:
            for k in CHAMBER_INITIAL:
                key = f"p0.{s.name}.{k}"
                _put(p2, old[key] if old is not None else base[key])
            for i, k in enumerate(MECH_INITIAL):
                _put(p2, base[f"p0.{s.name}.{k}"], value=float(seg_state[s.name][i]),
                                                   vary=False, stderr=None)
        sigma_p = np.array([1e3, 1e3])
        st2 = "?"
        for _ in range(2):
            prob2 = StageProblem(segs, ck, p2, sigma_p, progress)
            th2, st2, it = _solve(prob2, p2, max_iter)
            iterations += it
            raw = np.vstack([r * sigma_p for r in prob2.residuals(prob2.xi(th2))])
            # Each pressure weighted by its own residual noise (a floor keeps noise-free data finite).
            sigma_p = np.maximum(np.sqrt(np.mean(raw * raw, axis=0)), 1e-6)
        prob2 = StageProblem(segs, ck, p2, sigma_p, None)
        th2 = np.array([p.value for p in p2])
        if not math.isfinite(prob2.cost(prob2.xi(th2))) or prob2.cost(prob2.xi(th2)) >= 1e29:
            raise SolverError("fit-stage: the simulated chambers diverged; start from a plant closer to the data "
                              "(--plant)")

    rr1, J1 = prob1.jacobian(prob1.xi(th1))
    free1 = [prob1.names[i] for i in prob1.free]
    keep1 = np.array([p1[n].at_bound(1e-5) is None for n in free1])
    bad = _undetermined(prob1, J1)
    cov1 = np.full((len(free1), len(free1)), np.nan)
    if keep1.any() and not bad:
        c = _covariance(prob1, rr1, J1[:, keep1]) * np.outer(prob1.scale[keep1], prob1.scale[keep1])
        cov1[np.ix_(keep1, keep1)] = c
    rr2, J2 = prob2.jacobian(prob2.xi(th2))
    free2 = [prob2.names[i] for i in prob2.free]
    keep2 = np.array([p2[n].at_bound(1e-5) is None for n in free2])
    bad2 = _undetermined(prob2, J2)
    bad += [n for n in bad2 if n not in bad]
    cov2 = np.full((len(free2), len(free2)), np.nan)
    cross = np.zeros((len(free2), len(free1)))
    gain_k = np.full((len(free2), 4), np.nan)
    cov2_valve = np.zeros((len(free2), len(free2)))
    if keep2.any() and not bad:
        own = _covariance(prob2, rr2, J2[:, keep2]) * np.outer(prob2.scale[keep2], prob2.scale[keep2])
        # The first stage's uncertainty, through the chambers' sensitivity to what they hold.
        pall = p2.copy()
        for n in free1:
            pall[n].vary = True
        if held_slope and "force_offset_N" in free1:
            pall["bias_mean_Pa"].vary = True
        proba = StageProblem(segs, ck, pall, sigma_p, None)
        _, Ja = proba.jacobian(proba.xi(np.array([p.value for p in pall])))
        Ja = Ja / proba.scale  # per unit of θ
        fa = [proba.names[i] for i in proba.free]
        if held_slope and "force_offset_N" in free1:
            # With one bias held, β̄ moves with F_0: the chambers see F_0 through it too.
            Ja[:, fa.index("force_offset_N")] += held_slope * Ja[:, fa.index("bias_mean_Pa")]
        cf = [fa.index(n) for k, n in enumerate(free2) if keep2[k]]
        ch = [fa.index(n) for k, n in enumerate(free1) if keep1[k]]
        c1 = cov1[np.ix_(keep1, keep1)]
        K = -np.linalg.lstsq(Ja[:, cf], Ja[:, ch], rcond=None)[0]
        cov2[np.ix_(keep2, keep2)] = own + K @ c1 @ K.T
        cross[np.ix_(keep2, keep1)] = K @ c1
        gain_k[keep2] = _flow_gain_sensitivity(prob2, J2[:, keep2], prob2.scale[keep2], ck.n_valve)
        # The valve maps' flow errors, each taken as an unknown gain on its valve (independent between
        # valves): a systematic term the data cannot average out.
        cov2_valve[np.ix_(keep2, keep2)] = (gain_k[keep2] * sigma_g**2) @ gain_k[keep2].T
    # The identifiability verdict after both stages: one message naming everything missing.
    if not bad:
        # What the data cannot determine: the statistical covariance (the valve model's part is not the data's).
        for prob, J, cov, keep, free, pp in ((prob1, J1, cov1, keep1, free1, p1), (prob2, J2, cov2, keep2, free2, p2)):
            if keep.any():
                sub = _Sub(prob, [i for i, k in zip(prob.free, keep) if k])
                vals = np.array([pp[n].value for n in free])[keep]
                bad += [n for n in _undetermined(sub, J[:, keep], cov[np.ix_(keep, keep)], vals)  # type: ignore[arg-type]
                        if n not in bad]
    _raise_undetermined(bad)

    # The globals' covariance over both stages (the chambers' part carries the mechanics' through K).
    allnames = free1 + free2
    # The chambers' standard errors: statistical (with the mechanics' propagated) plus the valve model's.
    cov2 = cov2 + cov2_valve
    C = np.full((len(allnames), len(allnames)), np.nan)
    C[:len(free1), :len(free1)] = cov1
    C[len(free1):, len(free1):] = cov2
    C[len(free1):, :len(free1)] = cross
    C[:len(free1), len(free1):] = cross.T
    Cv = np.zeros_like(C)
    Cv[len(free1):, len(free1):] = cov2_valve
    # β1 = β̄ − F_0/(2A), β2 = β̄ + F_0/(2A): linear in the two stages' parameters, so their covariance
    # (and their correlation with the rest) follows by the same map.
    f0, mean = p1["force_offset_N"].value, p2["bias_mean_Pa"].value
    bias = {"bias1_Pa": mean - f0 / (2 * area), "bias2_Pa": mean + f0 / (2 * area)}
    T = np.zeros((2, len(allnames)))
    for row, sign in ((0, -1.0), (1, 1.0)):
        if "bias_mean_Pa" in free2:
            T[row, len(free1) + free2.index("bias_mean_Pa")] = 1.0
        if "force_offset_N" in free1:
            T[row, free1.index("force_offset_N")] = sign / (2 * area) + held_slope
    cols = np.flatnonzero(np.any(T != 0.0, axis=0))
    derived = [n for n in ("bias1_Pa", "bias2_Pa") if n not in fix]
    T = T[[("bias1_Pa", "bias2_Pa").index(n) for n in derived]]
    C, Cv = (np.block([[X, X[:, cols] @ T[:, cols].T],
                       [(X[:, cols] @ T[:, cols].T).T, T[:, cols] @ X[np.ix_(cols, cols)] @ T[:, cols].T]])
             for X in (C, Cv))
    allnames = allnames + derived

    # One parameter set: the globals in the joint fit's order, the force offset, the chambers'
    # nuisance parameters, the initial states.
    params = Parameters()
    for n in GLOBAL_NAMES:
        if n in bias:
            _put(params, base[n], value=float(bias[n]))
        else:
            _put(params, p1[n] if n in p1 else p2[n])
    _put(params, p1["force_offset_N"])
    for n in CHAMBER_NAMES:
        if n not in params:
            _put(params, p2[n])
    for s in segs:
        for k in ("p1", "p2", "x", "v", "dx_mode", "dv_mode"):
            key = f"p0.{s.name}.{k}"
            _put(params, p2[key])
    for free, cov, keep in ((free1, cov1, keep1), (free2, cov2, keep2)):
        for k, n in enumerate(free):
            params[n].stderr = float(math.sqrt(cov[k, k])) if keep[k] and math.isfinite(cov[k, k]) else math.nan
    for n in derived:
        v = C[allnames.index(n), allnames.index(n)]
        params[n].stderr = float(math.sqrt(v)) if math.isfinite(v) else math.nan
    # Each chamber parameter's standard error in its two parts (the reported one is their root sum square).
    stderr_parts: dict[str, dict[str, float | None]] = {}
    for n in (*CHAMBER_NAMES, *derived):
        k = allnames.index(n) if n in allnames else None
        if k is None or not params[n].vary and n not in derived or not math.isfinite(C[k, k]):
            continue
        valve_var = float(Cv[k, k]) if have_flow_error else math.nan
        stat_var = float(C[k, k]) - (valve_var if have_flow_error else 0.0)
        stderr_parts[n] = {"statistical": math.sqrt(max(stat_var, 0.0)),
                           "valve_model": math.sqrt(max(valve_var, 0.0)) if have_flow_error else None}
    warnings: list[str] = []
    for n in (*GLOBAL_NAMES, "force_offset_N", *CHAMBER_NAMES):
        p = params[n]
        if p.vary and p.at_bound(1e-5) is not None and n not in bias:
            warnings.append(f"{n} ended on its {p.at_bound(1e-5)} bound ({p.value:.4g} {p.unit}): no standard error")
    reported = (*GLOBAL_NAMES, "force_offset_N", *CHAMBER_NAMES)
    gi = [k for k, n in enumerate(allnames) if n in reported and math.isfinite(C[k, k])]
    sd = np.sqrt(np.diag(C)[gi])
    corr = C[np.ix_(gi, gi)] / np.outer(sd, sd)
    gnames = [allnames[k] for k in gi]
    for a in range(len(gi)):
        for b in range(a + 1, len(gi)):
            # β1 and β2 share β̄ by construction: their correlation with it is no warning.
            if abs(corr[a, b]) > 0.99 and not {gnames[a], gnames[b]} <= _BIAS_NAMES:
                warnings.append(f"{gnames[a]} and {gnames[b]} are strongly correlated ({corr[a, b]:+.3f}): "
                                "the data barely tell them apart")
    # The whole fitted plant, simulated by the staged fit's own chambers (each valve's lag, the sensor
    # lag) driving the stage with their force: the fitted runs segment by segment, as fitted.
    vsegs = {n: prepare_staged_segments(r, n, valve, substeps, None, sensor_lag_s) for r, n in zip(validate, vnames)}
    fit = StageFit(params, start, valve, {}, {}, {}, warnings, pd.DataFrame(corr, index=gnames, columns=gnames),
                   {**by_run, **vsegs}, staged_plant_kernel(valve, substeps, compiled, ck.sensor_lag))
    for table, group in ((fit.nrmse, by_run), (fit.validation, vsegs)):
        for name in group:
            df = fit.simulate(name)
            meas = df[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
            table[name] = _nrmse(df[["p1_sim_Pa", "p2_sim_Pa", "x_sim_m"]].to_numpy() - meas, meas)
    fit.stats = {"method": "staged", "runs": list(by_run), "validation_runs": list(vsegs),
                 "samples": int(sum(s.n for s in segs)), "segments": len(segs), "segment_s": segment_s,
                 "iterations": iterations, "status": f"mechanics: {st1}; chambers: {st2}", "substeps": substeps,
                 "sensor_lag_s": sensor_lag_s, "sigma": [float(sigma_p[0]), float(sigma_p[1]), sigma_x],
                 "valve_lags": bool(valve_lags),
                 "flow_gain_sensitivity": {n: [float(x) for x in gain_k[k]] for k, n in enumerate(free2)
                                           if n in CHAMBER_NAMES and keep2[k] and np.all(np.isfinite(gain_k[k]))},
                 "valve_flow_error": ({"per_valve": [float(x) for x in sigma_g], "source": flow_error[1]}
                                      if flow_error is not None else None),
                 "stderr_parts": stderr_parts,
                 "time_s": time.process_time() - t0}
    return fit


class _Sub:
    """A view of a problem restricted to some free parameters (for the identifiability message)."""

    def __init__(self, prob: StageProblem, free: list[int]) -> None:
        self.names, self.free, self.params = prob.names, free, prob.params


__all__ = ["GLOBAL_NAMES", "StageFit", "StageKernel", "WhitenedProblem", "fit_stage", "fit_staged",
           "prepare_staged_segments", "stage_kernel", "valve_flow_error"]
