"""The sampled design model: the loops as the 1 kHz controller runs them.

The controller runs at T_s with the discrete blocks of :mod:`pneuid.control.blocks` (PI by its ZOH
form, lead and notch by Tustin prewarped at their centres) and the predictor in its discrete form
with its shift register (:class:`~pneuid.control.predictors.DiscreteCompensator`); the simulator and
``pneuid export`` run exactly these.  The plant sees the controller output through a zero-order
hold and a transport delay D = d·T_s + δ (d whole samples, 0 ≤ δ < T_s), and the pressure is read
by the sampler at the start of each period, as in the simulator.  For a piecewise-constant input
delayed by D, the plant state at the sampling instants obeys exactly

    x[k+1] = Φ x[k] + Γ_0 u[k−d] + Γ_1 u[k−d−1],
    Φ = e^{A T_s},  Γ_0 = ∫_0^{T_s−δ} e^{Aσ} dσ B,  Γ_1 = e^{A(T_s−δ)} ∫_0^{δ} e^{Aσ} dσ B

(the modified z-transform, written in state space; :func:`zoh_delayed`).  Every loop is then a
finite-dimensional discrete system: its frequency response at z = e^{jωT_s} is exact up to the
Nyquist frequency, and its stability verdict is the spectral radius of its closed-loop matrix.

What stays from the continuous design model (:mod:`pneuid.tuning.model`): the linearisation (unit
integrator Ṗ = Ṗ_cmd through NL⁻¹ and (8), valve lag, sensor lag, the bare mechanics), and the
timing per chamber.  What changes: the hold is no longer the T_s/2 approximation, the delay keeps its
fractional sample, and the blocks are the discretised ones (Tustin's frequency warping, the ZOH PI,
the predictor's z-domain filter).

The position loop sees the two inner loops through the *true* chamber pressures: with the force
split (7), x = ½ Σ_i H_i(z) C_i(z) S_i(z) · f_ref, H_i the sampled map from chamber i's valve
command to the table position (delay, valve lag, integrator, mechanics), S_i = 1/(1 + L_i) and
L_i = C_i(G_i + M_i), G_i the sampled map to the *measured* pressure.  Stability of the whole
cascade is decided on one state matrix holding all of it (:func:`cascade_state_matrix`).

Two evaluations exist, on purpose: numerically, with :class:`~pneuid.control.blocks.DiscreteSS`
objects (used to verify), and symbolically as CasADi expressions of the design variables at
possibly symbolic frequencies (:func:`controller_dcx`, :func:`predictor_dcx`,
:meth:`SampledPlant.cx`, used by the optimiser).  The tests check that they agree to round-off.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from pneuid.control.blocks import CX, DiscreteSS, lead_cx, notch_cx
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.control.predictors import delay_samples
from pneuid.tuning.model import DesignModel, MechanicalModel, PressureModel

__all__ = [
    "zoh_delayed",
    "SampledPlant",
    "pressure_plant",
    "position_path",
    "z_cx",
    "controller_dcx",
    "predictor_dcx",
    "pressure_loop_dcx",
    "SampledLoops",
    "sampled_loops",
    "cascade_state_matrix",
    "spectral_radius",
    "predicted_responses",
]


# ====================================================================== ZOH with a fractional delay
def _integrals(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{Ah}, ∫_0^h e^{Aσ} dσ B) from one matrix exponential of [[A, B], [0, 0]]·h (Van Loan)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * h)
    return E[:n, :n], E[:n, n:]


def zoh_delayed(A: Any, B: Any, C: Any, ts: float, delays: Sequence[float]) -> DiscreteSS:
    """Exact sampled system of ẋ = Ax + Σ_j B_j u_j(t − D_j), y = Cx, with held inputs u_j.

    Parameters
    ----------
    A, B, C : array_like
        Continuous, strictly proper realisation (n states, m inputs, p outputs).
    ts : float
        Sampling period T_s [s].
    delays : sequence of float
        Transport delay D_j ≥ 0 of each input [s], in whole and fractional samples.

    Returns
    -------
    DiscreteSS
        States ``[x, line_1, ..., line_m]``, line_j = (u_j[k−1], ..., u_j[k−L_j]) with
        L_j = d_j + (1 if δ_j > 0): the whole-sample delay line and the previous sample that the
        fractional part of the period still sees.  Strictly proper (y[k] = C x[k]).
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    C = np.asarray(C, dtype=float).reshape(-1, A.shape[0])
    n, m = B.shape
    if len(delays) != m:
        raise ValueError(f"one delay per input: {m} inputs, {len(delays)} delays")
    ts = float(ts)
    Phi, _ = _integrals(A, B, ts)
    parts = []  # per input: (d, frac, Γ0 column, Γ1 column)
    for j, D in enumerate(delays):
        D = float(D)
        if not math.isfinite(D) or D < 0.0:
            raise ValueError(f"delay {D!r} must be a non-negative number of seconds")
        d = int(math.floor(D / ts + 1e-9))
        delta = max(D - d * ts, 0.0)
        if delta < 1e-12 * ts:
            delta = 0.0
        b = B[:, j : j + 1]
        E0, G0 = _integrals(A, b, ts - delta)
        if delta > 0.0:
            _, I1 = _integrals(A, b, delta)
            G1 = E0 @ I1
        else:
            G1 = np.zeros((n, 1))
        parts.append((d, delta > 0.0, G0[:, 0], G1[:, 0]))
    lens = [d + (1 if frac else 0) for d, frac, _, _ in parts]
    N = n + sum(lens)
    Ad = np.zeros((N, N))
    Bd = np.zeros((N, m))
    Ad[:n, :n] = Phi
    off = n
    for j, ((d, frac, g0, g1), L) in enumerate(zip(parts, lens)):
        # u_j[k − d] drives Γ0, u_j[k − d − 1] drives Γ1; line index i holds u_j[k − 1 − i]
        if d == 0:
            Bd[:n, j] += g0
        else:
            Ad[:n, off + d - 1] += g0
        if frac:
            Ad[:n, off + d] += g1
        if L:
            Bd[off, j] = 1.0
            for i in range(1, L):
                Ad[off + i, off + i - 1] = 1.0
        off += L
    Cd = np.hstack([C, np.zeros((C.shape[0], N - n))])
    return DiscreteSS(Ad, Bd, Cd, np.zeros((C.shape[0], m)), ts)


@dataclass(frozen=True, eq=False)
class SampledPlant:
    """A single-input single-output sampled plant z^{−d}·G_δ(z): whole samples d and the rest.

    Attributes
    ----------
    ss : DiscreteSS
        The whole sampled plant, delay line included (for closed-loop matrices).
    d : int
        Whole samples of delay.
    num : numpy.ndarray
        Numerator coefficients of G_δ(z) (highest power first).
    poles : numpy.ndarray
        Poles of G_δ(z) (eigenvalues of its state matrix: e^{p T_s} of the continuous poles, and 0
        for the fractional sample's state).
    """

    ss: DiscreteSS
    d: int
    num: np.ndarray
    poles: np.ndarray

    @property
    def ts(self) -> float:
        """Sampling period T_s [s]."""
        return self.ss.ts

    def __call__(self, z: Any) -> np.ndarray:
        """G(z) at complex ``z`` (array)."""
        z = np.asarray(z, dtype=complex)
        out = np.polyval(self.num, z) * z ** (-self.d)
        for p in self.poles:
            out = out / (z - p)
        return out

    def frequency_response(self, omega: Any) -> np.ndarray:
        """G(e^{jωT_s}) for ``omega`` [rad/s]."""
        return self(np.exp(1j * np.asarray(omega, dtype=float) * self.ts))

    def cx(self, w: Any) -> CX:
        """G(e^{jωT_s}) as a :class:`~pneuid.control.blocks.CX` (ω may be a CasADi expression)."""
        ts = self.ts
        z = z_cx(w, ts)
        num = CX(0.0, 0.0)
        for a in self.num:
            num = num * z + float(a)
        den = CX(1.0, 0.0)
        for p in self.poles:
            den = den * (z - CX(float(np.real(p)), float(np.imag(p))))
        return num / den * CX.expj(-w * (self.d * ts))


def _siso_sampled(A: np.ndarray, B: np.ndarray, C: np.ndarray, ts: float, delay: float) -> SampledPlant:
    full = zoh_delayed(A, B, C, ts, [delay])
    d = int(math.floor(delay / ts + 1e-9))
    # max(…, 0): a delay of whole samples leaves a round-off residue of either sign (0.007 − 7·0.001 < 0).
    frac = zoh_delayed(A, B, C, ts, [max(delay - d * ts, 0.0)])
    poles = np.linalg.eigvals(frac.A)
    # The numerator from values on the unit circle (a well-conditioned Vandermonde system, a DFT in
    # effect): ss2tf's characteristic-polynomial route loses digits when poles crowd z = 1.
    n = frac.n_states
    k = max(16, 2 * (n + 1))
    z = np.exp(2j * math.pi * (np.arange(k) + 0.5) / k)
    vals = frac(z) * np.prod(z[:, None] - poles[None, :], axis=1)
    V = z[:, None] ** np.arange(n - 1, -1, -1)[None, :] if n else np.ones((k, 1))
    coef, *_ = np.linalg.lstsq(V, vals, rcond=None)
    num = np.real(coef)
    return SampledPlant(full, d, num if num.size else np.zeros(1), poles)


def _lags_ss(lags: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """State space of 1/(s Π(1 + τ s)): the input passes the lags in turn, then the integrator (state 0, the output)."""
    taus = [t for t in lags if t > 0.0]
    n = 1 + len(taus)
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    for k, t in enumerate(taus, 1):  # ẋ_k = (input_k − x_k)/τ_k, input_1 = u, input_k = x_{k−1}
        A[k, k] = -1.0 / t
        if k == 1:
            B[k, 0] = 1.0 / t
        else:
            A[k, k - 1] = 1.0 / t
    if taus:
        A[0, n - 1] = 1.0
    else:
        B[0, 0] = 1.0
    C = np.zeros((1, n))
    C[0, 0] = 1.0
    return A, B, C


@functools.lru_cache(maxsize=64)
def pressure_plant(m: PressureModel, ts: float) -> SampledPlant:
    """Sampled map from chamber i's commanded pressure rate Ṗ_cmd [Pa/s] to its *measured* pressure [Pa].

    Continuous part 1/(s (1 + τ_l s)(1 + τ_m s)) behind the transport delay D = τ − θ_h (the
    design model's delay without its T_s/2 stand-in for the hold, which is now modelled exactly).
    """
    A, B, C = _lags_ss([m.valve_lag_s, m.sensor_lag_s])
    return _siso_sampled(A, B * m.gain, C, ts, max(m.delay_s - m.hold_s, 0.0))


def _mech_ss(mech: MechanicalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical form of G_mech = num/den (strictly proper)."""
    num, den = (np.asarray(c, dtype=float) for c in mech.coefficients())
    num, den = num / den[0], den / den[0]
    n = len(den) - 1
    if len(num) > n:
        raise ValueError("the mechanics must be strictly proper")
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, n))
    C[0, n - len(num):] = num
    return A, B, C


def _chamber_to_position(m: PressureModel, mech: MechanicalModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous Ṗ_cmd → true pressure (integrator, valve lag) → force per unit area → G_mech → position."""
    Ap, Bp, Cp = _lags_ss([m.valve_lag_s])
    Am, Bm, Cm = _mech_ss(mech)
    n1, n2 = Ap.shape[0], Am.shape[0]
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = Ap
    A[n1:, n1:] = Am
    A[n1:, :n1] = Bm @ Cp
    B = np.vstack([Bp * m.gain, np.zeros((n2, 1))])
    C = np.hstack([np.zeros((1, n1)), Cm])
    return A, B, C


@functools.lru_cache(maxsize=64)
def position_path(m: PressureModel, mech: MechanicalModel, ts: float) -> SampledPlant:
    """Sampled map H_i from chamber i's Ṗ_cmd to the table position, per unit of force per pascal.

    With the force split (7), x = ½ Σ_i H_i C_i S_i · f_ref (the chamber-2 sign and the area cancel).
    """
    A, B, C = _chamber_to_position(m, mech)
    return _siso_sampled(A, B, C, ts, max(m.delay_s - m.hold_s, 0.0))


# ====================================================================== symbolic (CasADi) responses
def z_cx(w: Any, ts: float) -> CX:
    """z = e^{jωT_s}."""
    return CX.expj(w * ts)


def _warp(w: Any, w0: Any, ts: float) -> Any:
    """Ω = ω_0 tan(ωT_s/2)/tan(ω_0T_s/2): the frequency at which a Tustin block prewarped at ω_0 answers ω."""
    return w0 * ca.tan(w * (0.5 * ts)) / ca.tan(w0 * (0.5 * ts))


def controller_dcx(w: Any, ts: float, kp: Any, ki: Any, lead: tuple[Any, Any] | None = None,
                   notches: Sequence[tuple[Any, Any, Any]] = ()) -> CX:
    """C_d(e^{jωT_s}) of PI (ZOH: k_p + k_i T_s/(z − 1)) · lead · notches (Tustin prewarped at their centres)."""
    z = z_cx(w, ts)
    c = CX(kp, 0.0) + CX(ki * ts, 0.0) / (z - 1.0)
    if lead is not None:
        f, ph = lead
        c = c * lead_cx(f, ph, _warp(w, 2.0 * math.pi * f, ts))
    for f, d, zeta in notches:
        c = c * notch_cx(f, d, zeta, _warp(w, 2.0 * math.pi * f, ts))
    return c


def gains_dcx(g: LoopGains, w: Any, ts: float) -> CX:
    """C_d(e^{jωT_s}) of numeric :class:`~pneuid.control.cascade.LoopGains`."""
    lead = (g.lead_f_hz, math.radians(g.lead_phase_deg)) if g.lead_f_hz else None
    return controller_dcx(w, ts, g.kp, g.ki, lead, g.notches)


def predictor_dcx(kind: str, w: Any, ts: float, K: Any = 1.0, eps: Any = 0.0, tau_n: float = 0.0) -> CX | None:
    """M_d(e^{jωT_s}) = K b (1 − z^{−N})/(z − a), a = e^{−εT_s}, b = (1 − a)/ε (T_s at ε = 0); None for "none".

    The ZOH-exact predictor of :class:`~pneuid.control.predictors.ModifiedSmithPredictor` (Smith:
    K = 1, ε = 0) with its N = τ_n/T_s-sample shift register.
    """
    if kind == "none":
        return None
    n = delay_samples(tau_n, ts)
    z = z_cx(w, ts)
    taps = CX(1.0, 0.0) - CX.expj(-w * (n * ts))
    if kind == "smith":
        return taps * ts / (z - 1.0)
    if kind == "msp":
        if isinstance(eps, (int, float)):
            a = math.exp(-eps * ts)
            b = ts if eps == 0.0 else -math.expm1(-eps * ts) / eps
        else:
            a = ca.exp(-eps * ts)
            b = (1.0 - a) / eps
        return taps * (K * b) / (z - a)
    raise ValueError(f"predictor must be none, smith or msp, got {kind!r}")


def pressure_loop_dcx(G: SampledPlant, C: CX, M: CX | None, w: Any) -> dict[str, CX]:
    """L = C(G + M), T = CG/(1 + L) (reference to measured pressure) and S = 1/(1 + L) at ω."""
    Gw = G.cx(w)
    L = C * (Gw if M is None else Gw + M)
    one_plus = L + 1.0
    return {"L": L, "T": (C * Gw) / one_plus, "S": 1.0 / one_plus, "CS": C / one_plus}


def position_plant_dcx(model: DesignModel, gains: Sequence[LoopGains], preds: Sequence[PredictorSpec], w: Any) -> CX:
    """G_x(e^{jωT_s}) = ½ Σ_i H_i C_i S_i for numeric inner loops (ω may be symbolic)."""
    ts = model.ts_s
    out = CX(0.0, 0.0)
    for m, g, p in zip(model.pressure, gains, preds):
        M = predictor_dcx(p.type, w, ts, p.K, p.eps_rad_s, p.tau_n_s)
        r = pressure_loop_dcx(pressure_plant(m, ts), gains_dcx(g, w, ts), M, w)
        out = out + position_path(m, model.mech, ts).cx(w) * r["CS"]
    return out * 0.5


# ====================================================================== numeric loops
@dataclass(frozen=True, eq=False)
class SampledLoops:
    """The implemented loops of one controller on the sampled design model, evaluated numerically.

    Attributes
    ----------
    ts : float
        T_s [s].
    controllers : tuple of DiscreteSS
        C_d of both pressure loops.
    compensators : tuple
        Discrete predictors (:class:`~pneuid.control.predictors.DiscreteCompensator`).
    plants : tuple of SampledPlant
        G_i (to the measured pressure).
    paths : tuple of SampledPlant
        H_i (to the table position).
    """

    ts: float
    controllers: tuple[DiscreteSS, DiscreteSS]
    compensators: tuple[Any, Any]
    plants: tuple[SampledPlant, SampledPlant]
    paths: tuple[SampledPlant, SampledPlant]

    def loop_gain(self, i: int, z: np.ndarray) -> np.ndarray:
        """L_i(z) = C_i (G_i + M_i)."""
        return self.controllers[i](z) * (self.plants[i](z) + self.compensators[i](z))

    def closed(self, i: int, z: np.ndarray) -> np.ndarray:
        """T_i(z) = C_i G_i/(1 + L_i): pressure reference to measured pressure."""
        c = self.controllers[i](z)
        g = self.plants[i](z)
        return c * g / (1.0 + c * (g + self.compensators[i](z)))

    def force(self, z: np.ndarray) -> np.ndarray:
        """f̂/f_ref = (T_1 + T_2)/2."""
        return 0.5 * (self.closed(0, z) + self.closed(1, z))

    def position_plant(self, z: np.ndarray) -> np.ndarray:
        """G_x(z) = ½ Σ_i H_i C_i S_i."""
        out = np.zeros(np.shape(z), dtype=complex)
        for i in (0, 1):
            c = self.controllers[i](z)
            s = 1.0 / (1.0 + c * (self.plants[i](z) + self.compensators[i](z)))
            out = out + self.paths[i](z) * c * s
        return 0.5 * out

    def pressure_state_matrix(self, i: int) -> np.ndarray:
        """Closed-loop state matrix of pressure loop i (controller, plant with its delay line, predictor)."""
        from pneuid.analysis import DiscreteDelayLoop

        return DiscreteDelayLoop(self.controllers[i], self.plants[i].ss, 0, self.compensators[i]).closed_loop.A


def sampled_loops(model: DesignModel, gains: Sequence[LoopGains], preds: Sequence[PredictorSpec]) -> SampledLoops:
    """The sampled loops of the pressure controllers ``gains`` with predictors ``preds`` on ``model``."""
    ts = model.ts_s
    return SampledLoops(
        ts,
        tuple(g.block().discrete(ts) for g in gains),  # type: ignore[arg-type]
        tuple(p.compensator().discrete(ts) for p in preds),  # type: ignore[arg-type]
        tuple(pressure_plant(m, ts) for m in model.pressure),  # type: ignore[arg-type]
        tuple(position_path(m, model.mech, ts) for m in model.pressure),  # type: ignore[arg-type]
    )


def cascade_state_matrix(model: DesignModel, xgains: LoopGains, gains: Sequence[LoopGains],
                         preds: Sequence[PredictorSpec]) -> np.ndarray:
    """State matrix of the whole sampled cascade (position controller, both pressure loops, plant).

    The plant has both chambers' valve commands as inputs and the two measured pressures and the
    position as outputs, each input behind its own delay (:func:`zoh_delayed`); the position
    controller's f_ref is split by (7) into r_1 = f_ref/(2A), r_2 = −f_ref/(2A), and the force
    on the piston is A(P_1 − P_2) of the true pressures.
    """
    ts = model.ts_s
    A_area = model.area_m2
    # continuous plant: per chamber [integrator, valve lag] for the true pressure, a sensor lag, then the mechanics
    blocks = []
    for m in model.pressure:
        Ap, Bp, Cp = _lags_ss([m.valve_lag_s])
        blocks.append((Ap, Bp * m.gain, Cp, m.sensor_lag_s))
    Am, Bm, Cm = _mech_ss(model.mech)
    sizes = [b[0].shape[0] + (1 if b[3] > 0.0 else 0) for b in blocks]
    n = sum(sizes) + Am.shape[0]
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    C = np.zeros((3, n))
    off = 0
    true_rows = []
    for i, ((Ap, Bp, Cp, tm), sz) in enumerate(zip(blocks, sizes)):
        k = Ap.shape[0]
        A[off : off + k, off : off + k] = Ap
        B[off : off + k, i : i + 1] = Bp
        true_rows.append((off, k, Cp))
        if tm > 0.0:
            s = off + k
            A[s, off : off + k] = Cp[0] / tm
            A[s, s] = -1.0 / tm
            C[i, s] = 1.0
        else:
            C[i, off : off + k] = Cp[0]
        off += sz
    mo = off
    A[mo:, mo:] = Am
    sign = (1.0, -1.0)
    for i, (o, k, Cp) in enumerate(true_rows):
        A[mo:, o : o + k] += sign[i] * A_area * (Bm @ Cp)
    C[2, mo:] = Cm[0]
    delays = [max(m.delay_s - m.hold_s, 0.0) for m in model.pressure]
    plant = zoh_delayed(A, B, C, ts, delays)
    # discrete parts
    cx = xgains.block().discrete(ts)
    cps = [g.block().discrete(ts) for g in gains]
    mps = [p.compensator().discrete(ts).ss() for p in preds]
    # Interconnection.  Signals: f = Cx_C xc + Cx_D (−x);  e_i = r_i − y_i − w_i;  u_i = Cp_C xp_i + Cp_D e_i.
    # Every output used is a function of states only except through the feedthroughs D of the controllers,
    # and y, x, w do not depend on u in the same sample (strictly proper), so the loop is explicit.
    parts = [cx, cps[0], cps[1], mps[0], mps[1], plant]
    sizes2 = [p.n_states for p in parts]
    offs = np.concatenate([[0], np.cumsum(sizes2)])
    N = int(offs[-1])
    Acl = np.zeros((N, N))

    def sl(j: int) -> slice:
        return slice(int(offs[j]), int(offs[j + 1]))

    # expressions of the signals as rows over the full state
    Cp_ = plant.C
    y = [np.zeros(N), np.zeros(N)]
    xpos = np.zeros(N)
    for i in (0, 1):
        y[i][sl(5)] = Cp_[i]
    xpos[sl(5)] = Cp_[2]
    w = [np.zeros(N), np.zeros(N)]
    for i in (0, 1):
        w[i][sl(3 + i)] = mps[i].C[0]
    f = np.zeros(N)
    f[sl(0)] = cx.C[0]
    f += cx.D[0, 0] * (-xpos)
    ex = -xpos
    r = [f / (2.0 * A_area), -f / (2.0 * A_area)]
    e = [r[i] - y[i] - w[i] for i in (0, 1)]
    u = []
    for i in (0, 1):
        ui = np.zeros(N)
        ui[sl(1 + i)] = cps[i].C[0]
        u.append(ui + cps[i].D[0, 0] * e[i])
    # state updates
    Acl[sl(0), sl(0)] += cx.A
    Acl[sl(0), :] += np.outer(cx.B[:, 0], ex)
    for i in (0, 1):
        Acl[sl(1 + i), sl(1 + i)] += cps[i].A
        Acl[sl(1 + i), :] += np.outer(cps[i].B[:, 0], e[i])
        Acl[sl(3 + i), sl(3 + i)] += mps[i].A
        Acl[sl(3 + i), :] += np.outer(mps[i].B[:, 0], u[i])
    Acl[sl(5), sl(5)] += plant.A
    for i in (0, 1):
        Acl[sl(5), :] += np.outer(plant.B[:, i], u[i])
    return Acl


def spectral_radius(A: np.ndarray) -> float:
    """max |λ(A)| (0 for an empty matrix): the sampled loop is stable iff it is below 1."""
    if A.size == 0:
        return 0.0
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def predicted_responses(model: DesignModel, spec: Any) -> dict[str, dict[str, Any]]:
    """What the design models predict for the controller ``spec`` (a CascadeSpec), to overlay on measurements.

    Returns ``{"pressure_loop": {label: H}, "position_open_loop": {...}, "position_closed_loop": {...}}``
    with H a callable ω [rad/s] ↦ complex response (f̂/f_ref, L_x, x/x_ref): the sampled design model
    the tuner worked on, and the continuous exact-delay model (:mod:`pneuid.tuning.model`) beside it.
    """
    loops = model.pressure_loops(spec.pressure, spec.predictor)
    sl = sampled_loops(model, spec.pressure, spec.predictor)
    Cx = spec.position.block().discrete(model.ts_s)
    ts = model.ts_s

    def z(w: Any) -> np.ndarray:
        return np.exp(1j * np.asarray(w, dtype=float) * ts)

    def lx(w: Any) -> np.ndarray:
        return Cx(z(w)) * sl.position_plant(z(w))

    tuned, cont = "sampled design model (as tuned)", "exact-delay continuous model"
    return {"pressure_loop": {tuned: lambda w: sl.force(z(w)), cont: model.force_response(loops).frequency_response},
            "position_open_loop": {tuned: lx, cont: model.position_loop_gain(spec.position, loops).frequency_response},
            "position_closed_loop": {tuned: lambda w: lx(w) / (1.0 + lx(w)),
                                     cont: model.position_closed_loop(spec.position, loops).frequency_response}}
