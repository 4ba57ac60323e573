"""The models of the staged stage fit (``pneuid fit-stage``'s default; the fit itself is
:func:`pneuid.identify.stage.fit_staged`), docs/design.md §5.5.

Two output-error problems instead of one, so that the fitted valve model's mismatch does not reach
the mechanics:

1. **Mechanics.** The piston force A(P1 − P2) is (nearly) measured: the logged pressures, the
   sensor lag τ_m undone on a cubic spline of each (P̂ = P_m + τ_m·Ṗ_m), give the force at every
   RK4 stage time. The two-mass stage of docs/design.md §4.3 driven by it,
   F = A(P̂1 − P̂2) + F_0 − b·v_p − F_c·tanh(v_p/v_c), is fitted to the encoder by output error:
   M, b, F_c, f_m, ζ_m, φ and the force offset F_0 = −A(β1 − β2) the sensor biases make.
2. **Chambers.** With the mechanics held (the same stage, driven by the same measured force, so the
   piston motion is the fitted one), the chambers Ṗ_i = (R T q_i − n P_i V̇_i)/V_i with the fitted
   valve model NL (delay τ less the sensor lag τ_m, which fit-valve's delay carries; each valve's
   own lag T_j, started from the model's common T) and the sensor lag τ_m give the logged
   pressures P_i,m − β_i: n, the biases' mean β̄, the four T_j and each segment's initial pressures
   are fitted by output error on p1, p2; β1 − β2 = −F_0/A is the mechanics'.

The mechanics' residuals are whitened against the force noise the measured pressures bring
(:func:`whitening_filter`), and once both stages have been fitted the force between samples is
corrected by the chamber model's own spline error and both are fitted again (:func:`_correct_force`).
The second stage's standard errors include the first stage's uncertainty, propagated through the
second stage's sensitivity to the held parameters (:func:`propagated_covariance`).

The fitted plant is simulated whole by :class:`StagedPlantKernel` (the chambers of 2 driving the
stage with their own force): the NRMSE of the fitted and held-out runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pneuid.identify import basis
from pneuid.identify.params import Parameters
from pneuid.identify.valve_model import ValveModel
from pneuid.models.ops import CASADI
from pneuid.runtime.compile import compile_function

MECH_NAMES = ("mass_kg", "viscous_N_s_m", "coulomb_N", "mode_Hz", "mode_zeta", "piston_fraction", "force_offset_N")
"""The parameters of the mechanics stage, in the order of its parameter vector."""
MECH_INITIAL = ("x", "v", "dx_mode", "dv_mode")
"""The mechanics' initial state per segment: piston position [m], velocity [m/s], the table's
deflection from the piston [m] and its relative velocity [m/s]."""
VALVE_LAG_NAMES = ("lag_u1_in_s", "lag_u1_out_s", "lag_u2_in_s", "lag_u2_out_s")
"""Per valve, its own first-order lag T_j [s] (nuisance parameters of the chamber stage, started from
the valve model's common T): real valves differ by a few per cent, and one T for four moves n."""
CHAMBER_NAMES = ("polytropic_n", "bias_mean_Pa", *VALVE_LAG_NAMES)
"""The parameters of the chamber stage: n, the biases' mean β̄ = (β1 + β2)/2 (their difference is the
mechanics' F_0: β1 = β̄ − F_0/(2A), β2 = β̄ + F_0/(2A)) and the valves' lags T_j [s]."""
CHAMBER_INITIAL = ("p1", "p2")
"""The chambers' initial (true) pressures per segment [Pa]."""
CHUNK = 250
"""Samples per compiled ``mapaccum`` call."""
COULOMB_V_M_S = 1.0e-3
"""Velocity scale v_c of the smoothed Coulomb friction F_c·tanh(v/v_c) [m/s] (as the joint fit)."""


def rk4(x: Any, h: Any, f_start: Callable[[Any], Any], f_mid: Callable[[Any], Any] | None = None,
        f_end: Callable[[Any], Any] | None = None) -> tuple[Any, Any]:
    """One classical Runge–Kutta step of ẋ = f(x) over h: the state after it and its first stage k1.

    ``f_mid`` and ``f_end`` are the right-hand side with the inputs at the step's middle and end
    (a force sampled between samples); both default to ``f_start`` (inputs held over the step).
    """
    f_mid = f_mid or f_start
    f_end = f_end or f_mid
    k1 = f_start(x)
    k2 = f_mid(x + h / 2 * k1)
    k3 = f_mid(x + h / 2 * k2)
    k4 = f_end(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), k1


def _mech_rhs(z: Any, force_in: Any, th: Any) -> Any:
    """dz/dt of the two-mass stage (x_p, v_p, x_t, v_t) driven by the measured piston force [N]."""
    xp, vp, xt, vt = (z[i] for i in range(4))
    M, b, fc, fm, zeta, phi, f0 = (th[i] for i in range(7))
    force = force_in + f0 - b * vp - fc * ca.tanh(vp * (1.0 / COULOMB_V_M_S))
    mp, mt = M * phi, M * (1.0 - phi)
    mu = M * phi * (1.0 - phi)
    om = 2.0 * math.pi * fm
    coupling = mu * om * om * (xt - xp) + 2.0 * zeta * mu * om * (vt - vp)
    return ca.vertcat(vp, (force + coupling) / mp, vt, -coupling / mt)


def chamber_rates(c: Any, nv: int, d: int, m: int, variable: Any, eff: Sequence[Any], P1: Any, P2: Any,
                  xp: Any, vp: Any, n: Any) -> tuple[Any, Any]:
    """Ṗ1, Ṗ2 [Pa/s] of the chambers: the fitted valve map's isothermal-equivalent flows and the polytropic (5).

    ``c`` holds each valve's ``nv`` map constants, then P_s, P_a, A, half the stroke, V_0 and R·T;
    ``eff`` the four valves' effective commands [V]; ``xp``, ``vp`` the piston's position [m] and
    velocity [m/s]; ``n`` the polytropic index.  The joint fit's whole-plant model and the staged
    fit's chamber model both use it.
    """
    r0 = 4 * nv
    ps, pa, A, half, V0, RT = (c[r0 + i] for i in range(6))
    flows = []
    for j in range(4):
        base = j * nv
        uc, us, xlo, xhi, pref = (c[base + i] for i in range(5))
        a = [[c[base + 5 + i * (m + 1) + k] for k in range(m + 1)] for i in range(d + 1)]
        p = P1 if j < 2 else P2
        fac, w = basis.pressure_feature(p, j % 2 == 0, variable, xlo, xhi, ps, pa, pref, CASADI)
        v = basis.unit_interval(eff[j], uc, us, CASADI)
        flows.append(fac * basis.bernstein_eval(basis.command_coefficients(a, w, d, m), v))
    m1, m2 = flows[0] - flows[1], flows[2] - flows[3]
    V1 = ca.fmax(V0 + A * (half + xp), 0.2 * V0)
    V2 = ca.fmax(V0 + A * (half - xp), 0.2 * V0)
    return (m1 * RT - n * P1 * A * vp) / V1, (m2 * RT + n * P2 * A * vp) / V2


def segment_edges(n: int, dt: float, segment_s: float | None, min_samples: int) -> list[int]:
    """Sample indices that cut ``n`` samples into stretches of ``segment_s`` (one stretch for None).

    A stretch has at least ``min_samples``; a tail shorter than half a stretch joins the one before it.
    """
    L = n if segment_s is None else max(int(round(segment_s / dt)), min_samples)
    edges = list(range(0, n, L)) + [n]
    if len(edges) > 2 and edges[-1] - edges[-2] < L // 2:
        del edges[-2]
    return edges


class _Kernel:
    """A one-sample model step run over a segment by a compiled ``mapaccum`` with forward sensitivities.

    A subclass sets ``n_state``, ``n_in``, ``n_out``, ``n_const``, ``global_names``,
    ``initial_names`` and ``label`` and defines ``_step`` and ``initial_state``.
    """

    n_state: int
    n_in: int
    n_out: int
    n_const: int
    global_names: tuple[str, ...]
    initial_names: tuple[str, ...]
    label: str

    @property
    def n_local(self) -> int:
        return len(self.global_names) + len(self.initial_names)

    def _build(self, compiled: bool) -> None:
        step = self._step()
        self._plain, self.native = self._chunk(step, False, compiled)
        self._sens, _ = self._chunk(step, True, compiled)

    def _step(self) -> ca.Function:  # pragma: no cover - abstract
        raise NotImplementedError

    def _outputs(self, z: Any, th: Any, c: Any) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def _chunk(self, step: ca.Function, sens: bool, compiled: bool) -> tuple[ca.Function, bool]:
        nl = self.n_local
        z = ca.SX.sym("z", self.n_state)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", nl)
        c = ca.SX.sym("c", self.n_const)
        ymeas = inp[self.n_in - self.n_out:]
        y = self._outputs(z, th, c)
        zn = step(z, inp, th, c)
        if sens:
            S = ca.SX.sym("S", self.n_state, nl)
            sn = ca.jacobian(zn, z) @ S + ca.jacobian(zn, th)
            dy = ca.jacobian(y, z) @ S + ca.jacobian(y, th)
            f = ca.Function(f"{self.label}_sens_step", [ca.vertcat(z, ca.vec(S)), inp, th, c],
                            [ca.vertcat(zn, ca.vec(sn)), ca.vertcat(y - ymeas, ca.vec(dy))])
            nz = self.n_state * (1 + nl)
        else:
            f = ca.Function(f"{self.label}_plain_step", [z, inp, th, c], [zn, y - ymeas])
            nz = self.n_state
        acc = f.mapaccum("acc", CHUNK)
        Z = ca.MX.sym("z", nz)
        D = ca.MX.sym("D", self.n_in, CHUNK)
        X = ca.MX.sym("theta", nl)
        C = ca.MX.sym("c", self.n_const)
        zs, out = acc(Z, D, ca.repmat(X, 1, CHUNK), ca.repmat(C, 1, CHUNK))
        name = f"pneuid_{self.label}_{'sens' if sens else 'sim'}_{CHUNK}"
        return compile_function(ca.Function(name, [Z, D, X, C], [zs[:, -1], out]), compiled)

    def initial_state(self, seg: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def run(self, seg: Any, theta: np.ndarray, sens: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals model − measured (N, n_out) and, with ``sens``, their Jacobian (N, n_out, n_local)."""
        fun = self._sens if sens else self._plain
        nl, no = self.n_local, self.n_out
        z, S = self.initial_state(seg, theta)
        if sens:
            z = np.concatenate([z, S.ravel(order="F")])
        inputs = self.inputs(seg)
        n = len(inputs)
        out = np.empty((n, no * (1 + (nl if sens else 0))))
        th = np.asarray(theta, dtype=float)
        consts = self.consts(seg)
        pad = np.zeros((CHUNK, self.n_in))
        for start in range(0, n, CHUNK):
            stop = min(start + CHUNK, n)
            k = stop - start
            blk = inputs[start:stop]
            if k < CHUNK:
                pad[:k] = blk
                pad[k:] = blk[-1]
                blk = pad
            zn, o = fun(z, blk.T, th, consts)
            z = np.asarray(zn).ravel()
            out[start:stop] = np.asarray(o).T[:k]
        r = out[:, :no]
        if not sens:
            return r, None
        return r, out[:, no:].reshape(n, nl, no).transpose(0, 2, 1)

    def states_at(self, seg: Any, theta: np.ndarray, indices: Sequence[int]) -> np.ndarray:
        """The model state at the given sample indices of ``seg`` (sorted; each before that sample's step)."""
        if getattr(self, "_step_fn", None) is None:
            self._step_fn = self._step()
        z, _ = self.initial_state(seg, theta)
        inputs, consts = self.inputs(seg), self.consts(seg)
        th = np.asarray(theta, dtype=float)
        out, k = [], 0
        for i in indices:
            while k + CHUNK <= i:
                z = np.asarray(self._plain(z, inputs[k:k + CHUNK].T, th, consts)[0]).ravel()
                k += CHUNK
            while k < i:
                z = np.asarray(self._step_fn(z, inputs[k], th, consts)).ravel()
                k += 1
            out.append(z.copy())
        return np.asarray(out)

    def inputs(self, seg: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def consts(self, seg: Any) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class MechanicsKernel(_Kernel):
    """The two-mass stage driven by the measured piston force; output the table position x_t.

    Inputs per sample: the force at the 2S + 1 half-sub-step times of the sample [N], then the
    measured x [m]. Constants: the sub-step h [s].
    """

    global_names = MECH_NAMES
    initial_names = MECH_INITIAL
    n_state, n_out, n_const = 4, 1, 1

    def __init__(self, substeps: int, compiled: bool = True) -> None:
        self.substeps = substeps
        self.n_in = 2 * substeps + 1 + 1
        self.label = f"mech_s{substeps}"
        self._build(compiled)

    def _outputs(self, z: Any, th: Any, c: Any) -> Any:
        return z[2]

    def _step(self) -> ca.Function:
        z = ca.SX.sym("z", self.n_state)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", self.n_local)
        c = ca.SX.sym("c", self.n_const)
        h = c[0]
        x = z
        for j in range(self.substeps):
            fa, fm, fb = inp[2 * j], inp[2 * j + 1], inp[2 * j + 2]
            x, _ = rk4(x, h, lambda y, f=fa: _mech_rhs(y, f, th), lambda y, f=fm: _mech_rhs(y, f, th),
                       lambda y, f=fb: _mech_rhs(y, f, th))
        return ca.Function("mech_step", [z, inp, th, c], [x])

    def initial_state(self, seg: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nb = len(MECH_NAMES)
        x0, v0, dx, dv = theta[nb:nb + 4]
        S = np.zeros((4, self.n_local))
        S[0, nb] = S[2, nb] = 1.0
        S[1, nb + 1] = S[3, nb + 1] = 1.0
        S[2, nb + 2] = S[3, nb + 3] = 1.0
        return np.array([x0, v0, x0 + dx, v0 + dv]), S

    def inputs(self, seg: Any) -> np.ndarray:
        return seg.mech_inputs

    def consts(self, seg: Any) -> np.ndarray:
        return np.array([seg.dt / self.substeps])


def _valve_consts(valve: ValveModel) -> np.ndarray:
    """Per valve: u_c, u_s, x_lo, x_hi, P_ref and the (d+1)(m+1) Bernstein coefficients [kg/s]."""
    out = []
    for vm in valve.valves:
        out += [vm.u_crack_V, vm.u_sat_V, float(vm.x_lo), float(vm.x_hi), vm.p_supply_Pa]
        out += list(np.asarray(vm.coefficients, dtype=float).ravel())
    return np.asarray(out, dtype=float)


def _chamber_setup(kern: Any, prefix: str, degree: tuple[int, int], variable: str, lag: bool, substeps: int,
                   sensor_lag: bool) -> None:
    """The chamber kernels' structure: map degree, pressure variable, lags, sub-steps, constants' layout, label."""
    kern.d, kern.m = degree
    kern.variable, kern.lag, kern.substeps, kern.sensor_lag = variable, lag, substeps, sensor_lag
    kern.n_valve = 5 + (kern.d + 1) * (kern.m + 1)
    kern.n_const = 4 * kern.n_valve + 9
    kern.label = (f"{prefix}_d{kern.d}m{kern.m}{'s' if variable == 'sqrt_ratio' else 'p'}"
                  f"{'_lag' if lag else ''}{'_slag' if sensor_lag else ''}_s{substeps}")


def _chamber_state_rates(kern: Any, z: Any, u: Any, th: Any, c: Any, xp: Any, vp: Any) -> list[Any]:
    """dP1, dP2, the four valve-lag states' and the two sensor outputs' rates of a chamber kernel's state ``z``.

    ``xp``, ``vp``: the piston position and velocity the volumes follow; ``th[0]`` is n, ``th[2:6]``
    the valves' lags T_j.
    """
    nv = kern.n_valve
    P1, P2 = z[0], z[1]
    e = [z[2 + i] for i in range(4)]
    s1, s2 = z[6], z[7]
    tau_m = c[4 * nv + 7]
    eff = e if kern.lag else [u[i] for i in range(4)]
    dP1, dP2 = chamber_rates(c, nv, kern.d, kern.m, kern.variable, eff, P1, P2, xp, vp, th[0])
    de = [(u[i] - e[i]) / th[2 + i] for i in range(4)] if kern.lag else [0.0 * vp] * 4
    # A lag shorter than half a sub-step would make RK4 unstable: the sensor then follows P.
    ds = [(P1 - s1) / tau_m, (P2 - s2) / tau_m] if kern.sensor_lag else [dP1, dP2]
    return [dP1, dP2, *de, *ds]


def _sensed_pressures(z: Any, th: Any, c: Any, n_valve: int) -> tuple[Any, Any]:
    """The sensors' p1, p2: their lagged outputs plus the biases β̄ ∓ (β1 − β2)/2.

    β1 − β2 = −F_0/A is the mechanics' (held by the chambers): only the mean β̄ is the chambers'.
    """
    half_diff = th[len(CHAMBER_NAMES) + 6] / (2.0 * c[4 * n_valve + 2])
    return z[6] + th[1] - half_diff, z[7] + th[1] + half_diff


class ChamberKernel(_Kernel):
    """The chambers with the fitted valve model, the sensor lag and the held mechanics; outputs p1, p2.

    State: P1, P2, the four valve-lag states, the two sensor outputs (after τ_m), and the stage
    (x_p, v_p, x_t, v_t) driven by the measured force, as in :class:`MechanicsKernel`. Inputs per
    sample: the delayed commands of each sub-step (4·S), the force at the half-sub-step times
    (2S + 1), then the measured p1, p2. Constants: the valve maps, p_s, p_a, A, L/2, V0, R·T,
    the valve lag T, the sensor lag τ_m and the sub-step h. Parameters: :data:`CHAMBER_NAMES`
    (n, β̄, the valves' lags T_j), then :data:`MECH_NAMES` (held by the fit; F_0 sets β1 − β2).
    """

    global_names = CHAMBER_NAMES + MECH_NAMES
    initial_names = CHAMBER_INITIAL + MECH_INITIAL
    n_state, n_out = 12, 2

    def __init__(self, degree: tuple[int, int], variable: str, lag: bool, substeps: int,
                 compiled: bool = True, sensor_lag: bool = True) -> None:
        _chamber_setup(self, "chamber", degree, variable, lag, substeps, sensor_lag)
        self.n_in = 4 * substeps + 3 * (2 * substeps + 1) + 2
        self._trace: ca.Function | None = None
        self._build(compiled)

    def _outputs(self, z: Any, th: Any, c: Any) -> Any:
        return ca.vertcat(*_sensed_pressures(z, th, c, self.n_valve))

    def _rhs(self, z: Any, u: Any, w: tuple[Any, Any, Any], th: Any, c: Any) -> Any:
        """dz/dt; ``w`` = (measured force [N], the mechanics' drift from the encoder [m] and its rate [m/s])."""
        force_in, drift_x, drift_v = w
        mech = z[8:12]
        # The volumes follow the measured motion: the simulated piston less its drift from the encoder.
        rates = _chamber_state_rates(self, z, u, th, c, mech[0] - drift_x, mech[1] - drift_v)
        nc = len(CHAMBER_NAMES)
        return ca.vertcat(*rates, _mech_rhs(mech, force_in, th[nc:nc + len(MECH_NAMES)]))

    def _w(self, inp: Any, i: int) -> tuple[Any, Any, Any]:
        """Force, drift and drift rate at the i-th half-sub-step time of the sample."""
        b, k = 4 * self.substeps, 2 * self.substeps + 1
        return inp[b + i], inp[b + k + i], inp[b + 2 * k + i]

    def _step(self) -> ca.Function:
        z = ca.SX.sym("z", self.n_state)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", self.n_local)
        c = ca.SX.sym("c", self.n_const)
        h = c[4 * self.n_valve + 8]
        x = z
        for j in range(self.substeps):
            x, _ = self._substep(x, inp, j, th, c, h)
        return ca.Function("chamber_step", [z, inp, th, c], [x])

    def _substep(self, x: Any, inp: Any, j: int, th: Any, c: Any, h: Any) -> tuple[Any, Any]:
        """One RK4 sub-step j of the sample: the state after it and its first stage k1."""
        u = inp[4 * j:4 * j + 4]
        fa, fm, fb = (self._w(inp, 2 * j + i) for i in range(3))
        return rk4(x, h, lambda y: self._rhs(y, u, fa, th, c), lambda y: self._rhs(y, u, fm, th, c),
                   lambda y: self._rhs(y, u, fb, th, c))

    def initial_state(self, seg: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nb = len(self.global_names)
        p1, p2, x0, v0, dx, dv = theta[nb:nb + 6]
        # The sensor starts behind the true pressure by τ_m·Ṗ (from the data's spline).
        s0 = np.array([p1, p2]) - seg.sensor_offset
        z = np.array([p1, p2, *(seg.e0 if self.lag else np.zeros(4)), *s0, x0, v0, x0 + dx, v0 + dv])
        S = np.zeros((self.n_state, self.n_local))
        S[0, nb] = S[6, nb] = 1.0
        S[1, nb + 1] = S[7, nb + 1] = 1.0
        S[8, nb + 2] = S[10, nb + 2] = 1.0
        S[9, nb + 3] = S[11, nb + 3] = 1.0
        S[10, nb + 4] = S[11, nb + 5] = 1.0
        return z, S

    def inputs(self, seg: Any) -> np.ndarray:
        return seg.chamber_inputs

    def trace(self, seg: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's true force A(P1 − P2) at the 2S + 1 half-sub-step times of every sample [N]
        and its sensor outputs s1, s2 at the samples [Pa] (biases not added).

        Sub-step ends come from the RK4 steps, their midpoints from the cubic Hermite of P and Ṗ
        there (no command changes inside a sub-step, so the pressures are smooth across it).
        """
        if self._trace is None:
            S, nv = self.substeps, self.n_valve
            z = ca.SX.sym("z", self.n_state)
            inp = ca.SX.sym("in", self.n_in)
            th = ca.SX.sym("theta", self.n_local)
            c = ca.SX.sym("c", self.n_const)
            h = c[4 * nv + 8]
            x, rows = z, []
            for j in range(S):
                xn, k1 = self._substep(x, inp, j, th, c, h)
                db = self._rhs(xn, inp[4 * j:4 * j + 4], self._w(inp, 2 * j + 2), th, c)
                mid = (x[:2] + xn[:2]) / 2 + h / 8 * (k1[:2] - db[:2])
                if j == 0:
                    rows.append(x[0] - x[1])
                rows += [mid[0] - mid[1], xn[0] - xn[1]]
                x = xn
            f = ca.Function("chamber_trace", [z, inp, th, c], [x, ca.vertcat(*rows, z[6], z[7])])
            self._trace = f
        z0, _ = self.initial_state(seg, theta)
        inputs, consts = self.inputs(seg), self.consts(seg)
        out = np.empty((len(inputs), 2 * self.substeps + 3))
        z = z0
        fun = self._trace
        for k in range(len(inputs)):
            zn, o = fun(z, inputs[k], theta, consts)
            z = np.asarray(zn).ravel()
            out[k] = np.asarray(o).ravel()
        area = float(consts[4 * self.n_valve + 2])
        return area * out[:, :2 * self.substeps + 1], out[:, -2:]

    def consts(self, seg: Any) -> np.ndarray:
        return seg.chamber_consts


class StagedPlantKernel(_Kernel):
    """The staged fit's whole plant, simulated from the commands alone (held-out runs, NRMSE); outputs p1, p2, x.

    The chambers of :class:`ChamberKernel` (the fitted valve model NL with each valve's own lag T_j,
    the polytropic index n, the sensor lag τ_m) drive the two-mass stage of
    :class:`MechanicsKernel` with their own force A(P1 − P2): no measured force, no force offset
    (F_0 is the sensors' −A(β1 − β2), which the outputs carry as the biases). State: P1, P2, the
    four valve-lag states, the two sensor outputs, x_p, v_p, x_t, v_t. Inputs per sample: the
    delayed commands of each sub-step (4·S), then the measured p1, p2, x. Constants and parameters
    as :class:`ChamberKernel`'s. No sensitivities: it only simulates.
    """

    global_names = CHAMBER_NAMES + MECH_NAMES
    initial_names = CHAMBER_INITIAL + MECH_INITIAL
    n_state, n_out = 12, 3

    def __init__(self, degree: tuple[int, int], variable: str, lag: bool, substeps: int,
                 compiled: bool = True, sensor_lag: bool = True) -> None:
        _chamber_setup(self, "staged_plant", degree, variable, lag, substeps, sensor_lag)
        self.n_in = 4 * substeps + 3
        step = self._step()
        self._plain, self.native = self._chunk(step, False, compiled)

    def _outputs(self, z: Any, th: Any, c: Any) -> Any:
        return ca.vertcat(*_sensed_pressures(z, th, c, self.n_valve), z[10])

    def _rhs(self, z: Any, u: Any, th: Any, c: Any) -> Any:
        mech = z[8:12]
        rates = _chamber_state_rates(self, z, u, th, c, mech[0], mech[1])
        nc = len(CHAMBER_NAMES)
        # The true pressures push the piston: the force offset F_0 (the biases') is left out.
        mth = ca.vertcat(th[nc:nc + len(MECH_NAMES) - 1], 0.0)
        force = c[4 * self.n_valve + 2] * (z[0] - z[1])
        return ca.vertcat(*rates, _mech_rhs(mech, force, mth))

    def _step(self) -> ca.Function:
        z = ca.SX.sym("z", self.n_state)
        inp = ca.SX.sym("in", self.n_in)
        th = ca.SX.sym("theta", self.n_local)
        c = ca.SX.sym("c", self.n_const)
        h = c[4 * self.n_valve + 8]
        x = z
        for j in range(self.substeps):
            u = inp[4 * j:4 * j + 4]
            x, _ = rk4(x, h, lambda y, u=u: self._rhs(y, u, th, c))
        return ca.Function("staged_plant_step", [z, inp, th, c], [x])

    def initial_state(self, seg: Any, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        nb = len(self.global_names)
        p1, p2, x0, v0, dx, dv = theta[nb:nb + 6]
        s0 = np.array([p1, p2]) - seg.sensor_offset
        z = np.array([p1, p2, *(seg.e0 if self.lag else np.zeros(4)), *s0, x0, v0, x0 + dx, v0 + dv])
        return z, np.zeros((self.n_state, self.n_local))

    def inputs(self, seg: Any) -> np.ndarray:
        return np.ascontiguousarray(np.c_[seg.chamber_inputs[:, :4 * self.substeps], seg.meas])

    def consts(self, seg: Any) -> np.ndarray:
        return seg.chamber_consts

    def run(self, seg: Any, theta: np.ndarray, sens: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """Residuals model − measured (N, 3); it has no sensitivities."""
        if sens:
            raise NotImplementedError("StagedPlantKernel only simulates")
        return super().run(seg, theta, False)


_KERNELS: dict[tuple[Any, ...], _Kernel] = {}


def mechanics_kernel(substeps: int, compiled: bool = True) -> MechanicsKernel:
    """The (cached) compiled mechanics model."""
    key = ("mech", substeps, compiled)
    if key not in _KERNELS:
        _KERNELS[key] = MechanicsKernel(substeps, compiled)
    return _KERNELS[key]  # type: ignore[return-value]


def chamber_kernel(valve: ValveModel, substeps: int, compiled: bool = True,
                   sensor_lag: bool = True) -> ChamberKernel:
    """The (cached) compiled chamber model for ``valve``'s structure (``sensor_lag``: with the τ_m state)."""
    key = ("chamber", valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps, compiled, sensor_lag)
    if key not in _KERNELS:
        _KERNELS[key] = ChamberKernel(valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps, compiled,
                                      sensor_lag)
    return _KERNELS[key]  # type: ignore[return-value]


def staged_plant_kernel(valve: ValveModel, substeps: int, compiled: bool = True,
                        sensor_lag: bool = True) -> StagedPlantKernel:
    """The (cached) compiled whole staged plant for ``valve``'s structure (``sensor_lag``: with the τ_m state)."""
    key = ("staged_plant", valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps, compiled, sensor_lag)
    if key not in _KERNELS:
        _KERNELS[key] = StagedPlantKernel(valve.degree, valve.valves[0].variable, valve.lag_s > 0, substeps,
                                          compiled, sensor_lag)
    return _KERNELS[key]  # type: ignore[return-value]


@dataclass
class StagedSegment:
    """A stretch of a free-piston run prepared for both stages."""

    name: str
    run: str
    n: int
    dt: float
    x0: float
    start: int
    mech_inputs: np.ndarray
    """(N, 2S + 2): the measured force A(P̂1 − P̂2) at the half-sub-step times [N], then x [m]."""
    chamber_inputs: np.ndarray
    """(N, 4S + 2S + 1 + 2): delayed sub-step commands [V], the force [N], measured p1, p2 [Pa]."""
    chamber_consts: np.ndarray
    meas: np.ndarray
    """(N, 3) measured p1 [Pa], p2 [Pa], x [m]."""
    e0: np.ndarray
    sensor_offset: np.ndarray
    """τ_m·Ṗ_m at the first sample [Pa]: how far the sensor lags the true pressure there."""
    time: np.ndarray
    force0: np.ndarray
    """(N, 2S + 1): the force reconstructed from the logged pressures alone [N]."""


def measured_force(t: np.ndarray, p1: np.ndarray, p2: np.ndarray, area: float, sensor_lag_s: float,
                   substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The piston force A(P̂1 − P̂2) [N] at the 2S + 1 half-sub-step times of every sample, and τ_m·Ṗ_m.

    P̂ = S + τ_m·S′ undoes the first-order sensor lag τ_m [s], S the cubic spline of the logged
    pressure (its derivative is continuous, so the force the RK4 stages see is too). The force
    still carries the biases' offset −A(β1 − β2), which the mechanics fit takes as F_0.

    Returns
    -------
    force : ndarray (N, 2S + 1)
    lag_offset : ndarray (N, 2)
        τ_m·Ṗ_m at the samples [Pa].
    """
    from scipy.interpolate import CubicSpline

    n = len(t)
    dt = float(np.median(np.diff(t)))
    frac = np.arange(2 * substeps + 1) / (2 * substeps)
    tt = (t[:, None] + frac[None, :] * dt).ravel()
    out = []
    offs = []
    for p in (p1, p2):
        s = CubicSpline(t, p)
        out.append(s(tt) + sensor_lag_s * s(tt, 1))
        offs.append(sensor_lag_s * s(t, 1))
    force = area * (out[0] - out[1])
    return force.reshape(n, 2 * substeps + 1), np.c_[offs[0], offs[1]]


def _correct_force(by_run: dict[str, list[StagedSegment]], ck: ChamberKernel, params: Any, sensor_lag_s: float,
                   substeps: int) -> None:
    """Replace each segment's force between samples by the spline's plus the model's own spline error.

    The spline of 1 kHz pressures misses what happens between samples (the commands step at the
    samples, so the pressures' curvature jumps there); at the structural mode that shifts the force
    by microseconds, which the mode's damping feels. The chamber model, run with the fitted
    parameters, knows that intersample shape: its true force minus the same reconstruction from its
    own sensor samples is the reconstruction's error, up to the model's mismatch, and is added.
    """
    for run_segs in by_run.values():
        model_f, model_s = [], []
        for seg in run_segs:
            th = np.array([params[n].value for n in (*ck.global_names,)]
                          + [params[f"p0.{seg.name}.{k}"].value for k in ck.initial_names])
            f, sv = ck.trace(seg, th)
            model_f.append(f)
            model_s.append(sv)
        F, Sv = np.vstack(model_f), np.vstack(model_s)
        t = np.concatenate([seg.time for seg in run_segs])
        recon, _ = measured_force(t, Sv[:, 0], Sv[:, 1], 1.0, sensor_lag_s, substeps)
        a = 0
        for seg in run_segs:
            area = float(seg.chamber_consts[4 * ck.n_valve + 2])
            corr = F[a:a + seg.n] - area * recon[a:a + seg.n]
            seg.mech_inputs[:, :2 * substeps + 1] = seg.force0 + corr
            seg.chamber_inputs[:, 4 * substeps:6 * substeps + 1] = seg.force0 + corr
            seg.mech_inputs = np.ascontiguousarray(seg.mech_inputs)
            a += seg.n


def pressure_noise(p: np.ndarray) -> float:
    """Robust estimate of white noise on a logged pressure [Pa]: the MAD of its third difference.

    For white noise of σ the third difference has variance 20σ²; the signal's share (dt³·P⃛) is
    what a median mostly ignores.
    """
    d3 = np.diff(np.asarray(p, dtype=float), 3)
    return float(1.4826 * np.median(np.abs(d3 - np.median(d3))) / math.sqrt(20.0))


def whitening_filter(mass: float, viscous: float, sigma_force: float, sigma_x: float,
                     dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The discrete filter W applied to the mechanics' position residuals (and their Jacobian).

    The residual of a stage driven by a noisy measured force is the stage's response to that
    noise, 1/(M s² + b s)·w_F, plus the encoder's white noise: it is dominated by slow wander
    below ω_c⁴ = σ_F²/(M²σ_x²) and white above. W(s) = s(s + b/M)/(s² + √2ω_c s + ω_c²) makes it
    roughly white (its gain is 1 above ω_c): the slow wander no longer outweighs the structural
    mode. It kills a constant, so the piston's initial position is set afterwards (the stage is
    translation-invariant); a velocity's ramp and the force offset's survive as a constant.
    Bilinear transform at ``dt``.
    """
    from scipy.signal import bilinear

    wc = (max(sigma_force, 1e-12) ** 2 / (mass ** 2 * max(sigma_x, 1e-12) ** 2)) ** 0.25
    # Keep the corner inside the band the mechanics can be told apart in.
    wc = float(np.clip(wc, 2.0 * math.pi * 1.0, 0.4 * math.pi / dt))
    num = np.array([1.0, max(viscous, 0.0) / mass, 0.0])
    den = np.array([1.0, math.sqrt(2.0) * wc, wc * wc])
    b, a = bilinear(num, den, 1.0 / dt)
    return np.asarray(b), np.asarray(a)


def _filter(ba: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """W along the samples, started in its steady state for the first sample (a constant gives zero)."""
    from scipy.signal import lfilter, lfilter_zi

    x = np.asarray(x, dtype=float)
    zi = lfilter_zi(*ba)
    zi = zi[:, None] * x[:1].reshape(1, -1) if x.ndim > 1 else zi * x[0]
    return lfilter(ba[0], ba[1], x, axis=0, zi=zi.reshape((len(zi),) + x.shape[1:]))[0]


def _shift_positions(prob: Any, params: Any, segs: Sequence[StagedSegment]) -> None:
    """Set each segment's initial piston position so that the simulated table has the measured mean."""
    th = np.array([p.value for p in params])
    raw = prob.raw_residuals(prob.xi(th))
    for s, r in zip(segs, raw):
        key = f"p0.{s.name}.x"
        params[key].value = float(params[key].value - np.mean(r) * prob.sigma[0])


def _set_drift(raw: dict[str, np.ndarray], by_run: dict[str, list[StagedSegment]], substeps: int,
               cutoff_hz: float) -> None:
    """Give the chamber stage the mechanics' drift from the encoder, segment by segment.

    Driven by a noisy measured force, the simulated stage wanders slowly away from the measured
    table (the noise integrated twice); the chambers' volumes must follow the measured motion, so
    the residual x_t − x_m of each run (``raw``), low-passed (zero phase, ``cutoff_hz``), and its
    rate are subtracted from the piston's position and velocity there. Above the cut-off the
    motion is the model's.
    """
    from scipy.interpolate import CubicSpline
    from scipy.signal import butter, filtfilt

    frac = np.arange(2 * substeps + 1) / (2 * substeps)
    k = 2 * substeps + 1
    for name, run_segs in by_run.items():
        dt = run_segs[0].dt
        b, a = butter(2, min(2.0 * cutoff_hz * dt, 0.9))
        d = filtfilt(b, a, np.asarray(raw[name], dtype=float).ravel())
        t = np.arange(len(d)) * dt
        sp = CubicSpline(t, d)
        for seg in run_segs:
            tt = (t[seg.start:seg.start + seg.n, None] + frac[None, :] * dt).ravel()
            base = 4 * substeps + k
            seg.chamber_inputs[:, base:base + k] = sp(tt).reshape(seg.n, k)
            seg.chamber_inputs[:, base + k:base + 2 * k] = sp(tt, 1).reshape(seg.n, k)


def propagated_covariance(J_free: np.ndarray, J_held: np.ndarray, cov_held: np.ndarray) -> np.ndarray:
    """Covariance of a fit's free parameters caused by the uncertainty of parameters it held.

    At the optimum the free parameters move by δθ_f = −(J_fᵀJ_f)⁻¹J_fᵀJ_h·δθ_h when the held ones
    move by δθ_h: the covariance is K·Cov_h·Kᵀ with that K (in the units of the columns of J).

    Parameters
    ----------
    J_free : ndarray (R, p)
        Jacobian of the weighted residuals in the free parameters.
    J_held : ndarray (R, q)
        Jacobian in the held parameters.
    cov_held : ndarray (q, q)
        Their covariance (from the fit that gave them).
    """
    K = -np.linalg.lstsq(J_free, J_held, rcond=None)[0]
    return K @ cov_held @ K.T


def _put(params: Parameters, p: Any, **changes: Any) -> None:
    """Add a copy of parameter ``p`` (with ``changes``: value, vary, stderr) to ``params``."""
    f = {**vars(p), **changes}
    q = params.add(f["name"], f["value"], f["min"], f["max"], f["vary"], f["unit"], f["scale"], f["doc"])
    q.stderr = f["stderr"]




__all__ = ["CHAMBER_INITIAL", "CHAMBER_NAMES", "MECH_INITIAL", "MECH_NAMES", "VALVE_LAG_NAMES", "ChamberKernel",
           "MechanicsKernel", "StagedPlantKernel",
           "StagedSegment", "chamber_kernel", "measured_force", "mechanics_kernel",
           "propagated_covariance", "staged_plant_kernel"]
