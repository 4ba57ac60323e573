"""The linear design model the tuner works on, with the exact delay.

Everything here is a *design* model: small, linear, continuous-time, and evaluated at s = jω with
e^{−jωτ} kept exact (never a Padé approximation).  It exists twice, on purpose:

* numerically, as :mod:`pneuid.analysis` objects (:class:`~pneuid.analysis.DelayLoop`,
  :class:`~pneuid.analysis.DelayTF`), which the tuner uses to *verify* a result (margins by dense
  scanning and root finding, stability by the argument principle);
* symbolically, as CasADi expressions of the design variables at (possibly symbolic) frequencies
  (:class:`~pneuid.control.blocks.CX`, :func:`pressure_loop_cx`, :func:`position_loop_cx`), which the optimiser uses, with
  exact derivatives.  Complex numbers are (re, im) pairs; e^{−jωτ} = cos ωτ − j sin ωτ.

The tests check that both agree to round-off.

Choices (each one is an assumption of the design model; the simulator is where they are tested)
--------------------------------------------------------------------------------------------------
Pressure loop of chamber i, from the commanded pressure rate Ṗ_i,cmd [Pa/s] to the *measured*
pressure P_i,m [Pa]::

    P_i(s) = e^{−τ_i s} · 1/s · 1/(1 + τ_l,i s) · 1/(1 + τ_m s)

* Unit gain and a pure integrator: the cascade turns Ṗ_cmd into ṁ_ref by (8) and ṁ_ref into valve
  commands by NL⁻¹.  If NL⁻¹ inverts the valve exactly and the flows are *isothermal-equivalent*
  (the fitted model's convention, :mod:`pneuid.identify.valve_model`), then Ṗ = Ṗ_cmd whatever the
  pressure and volume, i.e. the model is the same at every operating point; it is written down at
  P_set and mid-stroke (equal chamber volumes), where the two chambers are identical apart from
  their valve timing.  What this ignores: the fit error of NL, valve saturation, and the residual
  air spring of a polytropic plant — (8) removes P·V̇/V but a polytropic chamber responds with
  n·P·V̇/V, leaving (n − 1)·P·V̇/V as a disturbance that the pressure loop rejects.
* τ_i = valve transport delay + T_s/2.  The controller runs at T_s and its output is held for one
  sample (ZOH), which in a continuous design is an extra delay of T_s/2 on average.  The output of
  a sample reaches the valve in the same sample (the simulator's timing), so there is no further
  computation delay.  A fitted valve delay was identified from the *measured* pressures and so
  contains τ_m already: it enters as transport − τ_m (τ_m then comes back as the lag below).
* τ_l,i: first-order valve lag after the delay (the mean of chamber i's supply and exhaust valve
  when taken from the plant configuration; the fitted model's lag otherwise; omitted if zero).
* τ_m: pressure-sensor lag (omitted if zero).

Dead-time compensator M(s) (:mod:`pneuid.control.predictors`): none, the Smith predictor with
P_n = 1/s, or the modified Smith predictor M = K·(1 − e^{−τ_n s})/(s + ε).  Its nominal plant
P_n = 1/s knows neither the lags nor the exact delay, exactly as the discrete cascade implements it
(:mod:`pneuid.control.cascade`).  The discrete correction filters the held controller output, so it
sees the hold's T_s/2 as the plant does: M_h = M e^{−sT_s/2}.  The loop seen by C_fb^P is then
analysis' ``DelayLoop(C, P_i, τ_i, M_h)``: L_i = C(P_i e^{−τ_i s} + M_h), S_i = 1/(1 + L_i) and
the closed pressure loop T_i = y/r = C P_i e^{−τ_i s}/(1 + L_i).

Force response (10): with the force split (7), P_1,ref = P_set + f_ref/(2A) and
P_2,ref = P_set − f_ref/(2A), so f̂ = A(P_1,m − P_2,m) gives f̂/f_ref = (T_1 + T_2)/2.

Position loop: from f_ref to the table position x (encoder)::

    G_x(s) = (f/f_ref)(s) · G_mech(s),   (f/f_ref) = (f̂/f_ref)·(1 + τ_m s)

The force that moves the stage is made by the *true* pressures, which lead the measured ones by
the sensor lag (a few degrees at the position crossover; it is kept because it is exact).  (8)
compensates the air spring through V̇, so G_mech is the bare mechanics of (6): the piston (mass
M·φ) carries the force and the viscous friction b, the rod couples it to the table (mass
M·(1 − φ)) with stiffness k = μω_m² and damping 2ζ_mμω_m (μ the reduced mass, ω_m = 2π·mode_Hz),
and the encoder reads the table::

    G_mech = (c s + k) / { s·[ m_p m_t s³ + (m_p c + m_t (b + c)) s² + (k M + b c) s + b k ] }

or 1/(M s² + b s) with the mode disabled.  Then L_x = C_fb^x · G_x and x/x_ref = L_x/(1 + L_x).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import control
import numpy as np

from pneuid.analysis import DelayLoop, DelayTF
from pneuid.config import PlantConfig
from pneuid.control.blocks import CX, lead_cx, notch_cx, pi_cx
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.control.predictors import HeldCompensator
from pneuid.errors import InputError

__all__ = [
    "ValveTiming",
    "as_valve_timing",
    "valve_timing_from_plant",
    "load_valve_timing",
    "PressureModel",
    "MechanicalModel",
    "DesignModel",
    "jw",
    "controller_cx",
    "gains_cx",
    "predictor_cx",
    "pressure_plant_cx",
    "pressure_loop_cx",
    "force_response_cx",
    "mech_cx",
    "position_plant_cx",
    "position_loop_cx",
]


# ====================================================================== valve timing
@dataclass(frozen=True)
class ValveTiming:
    """Dead time and lag of the valves of one chamber.

    Parameters
    ----------
    delay_s : float
        Pure (transport) delay from command to valve opening [s], without the ZOH.
    lag_s : float
        First-order lag of the opening after the delay [s] (0: none).
    measured : bool
        The timing was identified from *measured* pressures (a fitted valve model), so ``delay_s``
        already holds the pressure sensor's lag τ_m; the design model then takes τ_m out of the
        delay instead of adding it a second time.
    """

    delay_s: float
    lag_s: float = 0.0
    measured: bool = False

    def __post_init__(self) -> None:
        for name in ("delay_s", "lag_s"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be a non-negative number of seconds, got {v!r}")
            object.__setattr__(self, name, v)


def as_valve_timing(obj: Any) -> ValveTiming:
    """Read (delay, lag) from any object that has them.

    A fitted :class:`pneuid.identify.valve_model.ValveModel` has ``transport_delay_s`` (the pure
    delay) and ``lag_s``; its ``delay_s`` is the *effective* delay transport + lag, so
    ``transport_delay_s`` is preferred when present (otherwise the lag would be counted twice), and
    the timing is marked ``measured`` (fitted to sensor readings, so it contains the sensor lag).
    Anything else needs ``delay_s`` and may have ``lag_s``.
    """
    if isinstance(obj, ValveTiming):
        return obj
    delay = getattr(obj, "transport_delay_s", None)
    measured = delay is not None
    if delay is None:
        delay = getattr(obj, "delay_s", None)
    if delay is None:
        raise TypeError(f"{type(obj).__name__} has neither transport_delay_s nor delay_s")
    return ValveTiming(float(delay), float(getattr(obj, "lag_s", 0.0) or 0.0), measured)


def valve_timing_from_plant(plant: PlantConfig) -> tuple[ValveTiming, ValveTiming]:
    """Per-chamber timing from the plant configuration: its valve delay and the mean lag of the chamber's two valves."""
    v = plant.valves
    d = plant.timing.valve_delay_s
    return ValveTiming(d, 0.5 * (v[0].lag_s + v[1].lag_s)), ValveTiming(d, 0.5 * (v[2].lag_s + v[3].lag_s))


def _timings(valve_timing: Any, plant: PlantConfig) -> tuple[ValveTiming, ValveTiming]:
    if valve_timing is None:
        return valve_timing_from_plant(plant)
    if isinstance(valve_timing, Sequence) and not isinstance(valve_timing, (str, bytes)):
        items = list(valve_timing)
        if len(items) != 2:
            raise ValueError("valve_timing must be one object or one per chamber (two)")
        return as_valve_timing(items[0]), as_valve_timing(items[1])
    t = as_valve_timing(valve_timing)
    return t, t


# ====================================================================== numeric models
def _lag_poly(*lags: float) -> np.ndarray:
    p = np.array([1.0])
    for t in lags:
        if t > 0.0:
            p = np.polymul(p, [t, 1.0])
    return p


@dataclass(frozen=True)
class PressureModel:
    """Design model of one pressure loop: P(s) = e^{−τs} / (s (1 + τ_l s)(1 + τ_m s)).

    Parameters
    ----------
    delay_s : float
        τ: valve transport delay plus T_s/2 (ZOH) [s].
    valve_lag_s : float
        τ_l [s] (0: none).
    sensor_lag_s : float
        τ_m [s] (0: none).
    hold_s : float
        θ_h: the hold delay T_s/2 that the predictor's correction sees too [s] (it filters the held
        controller output, see :class:`pneuid.control.predictors.HeldCompensator`).
    gain : float
        k_v: the plant's Ṗ per commanded Ṗ (1, the design assumption of an exact NL⁻¹; a robustness
        study, :mod:`pneuid.robustness`, sets it to model a valve whose flow differs from the
        inverse's by that factor). It multiplies P(s) but not the predictor's nominal 1/s.
    """

    delay_s: float
    valve_lag_s: float = 0.0
    sensor_lag_s: float = 0.0
    hold_s: float = 0.0
    gain: float = 1.0

    def plant_tf(self) -> control.TransferFunction:
        """Delay-free part k_v/(s (1 + τ_l s)(1 + τ_m s)) as a python-control transfer function."""
        return control.tf([self.gain], np.polymul(_lag_poly(self.valve_lag_s, self.sensor_lag_s), [1.0, 0.0]))

    def plant_delaytf(self) -> DelayTF:
        """P(s) with its exact delay."""
        return DelayTF.from_tf(self.plant_tf()) * DelayTF.delay(self.delay_s)

    def loop(self, gains: LoopGains, predictor: PredictorSpec) -> DelayLoop:
        """The loop of C_fb^P = ``gains`` with the dead-time compensator of ``predictor``."""
        comp = predictor.compensator()
        if self.hold_s > 0.0 and predictor.type != "none":
            comp = HeldCompensator(comp, self.hold_s)
        return DelayLoop(gains.block(), self.plant_tf(), self.delay_s, comp)


@dataclass(frozen=True)
class MechanicalModel:
    """Force (on the piston) → table position of the stage (6) with friction and the two-mass mode.

    Parameters
    ----------
    mass_kg : float
        Total moving mass M.
    viscous_N_s_m : float
        Viscous friction b on the piston.
    mode_enabled : bool
        Two-mass structural mode on.
    mode_hz, mode_zeta, piston_fraction : float
        Mode frequency, damping ratio and the piston's share φ of M (as :class:`pneuid.config.Structure`).
    """

    mass_kg: float
    viscous_N_s_m: float = 0.0
    mode_enabled: bool = False
    mode_hz: float = 80.0
    mode_zeta: float = 0.02
    piston_fraction: float = 0.1

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """(numerator, denominator) of G_mech, highest power first."""
        M, b = self.mass_kg, self.viscous_N_s_m
        if not self.mode_enabled:
            return np.array([1.0]), np.array([M, b, 0.0])
        mp = M * self.piston_fraction
        mt = M - mp
        mu = mp * mt / M
        w = 2.0 * math.pi * self.mode_hz
        k = mu * w * w
        c = 2.0 * self.mode_zeta * mu * w
        # (mp s² + (b + c) s + k)(mt s² + c s + k) − (c s + k)² = s·[mp mt s³ + (mp c + mt(b + c)) s² + (k M + b c) s + b k]
        cubic = np.array([mp * mt, mp * c + mt * (b + c), k * M + b * c, b * k])
        return np.array([c, k]), np.polymul(cubic, [1.0, 0.0])

    def tf(self) -> control.TransferFunction:
        """G_mech as a python-control transfer function."""
        num, den = self.coefficients()
        return control.tf(num, den)


@dataclass(frozen=True)
class DesignModel:
    """The whole linear design model: two pressure loops, the force split and the mechanics.

    Build it with :meth:`from_plant`.
    """

    ts_s: float
    pressure: tuple[PressureModel, PressureModel]
    mech: MechanicalModel
    area_m2: float
    p_set_Pa: float
    timing: tuple[ValveTiming, ValveTiming]

    @classmethod
    def from_plant(cls, plant: PlantConfig, valve_timing: Any = None) -> DesignModel:
        """The design model of ``plant`` linearised at P_set, mid-stroke.

        Parameters
        ----------
        plant : PlantConfig
            Geometry, mass, friction, structural mode, sensor lag and the sample time.
        valve_timing : optional
            One object (both chambers) or two (per chamber) with ``delay_s``/``lag_s`` (or a fitted
            valve model: ``transport_delay_s``/``lag_s``, see :func:`as_valve_timing`); default the
            plant configuration's own valve delay and lags.
        """
        ts = plant.timing.ts_s
        t1, t2 = _timings(valve_timing, plant)
        tm = plant.sensors.pressure_lag_s
        # A fitted delay was identified from sensor readings and so already contains τ_m: the model
        # keeps τ_m as a lag (its shape) and takes its low-frequency equivalent out of the delay.
        pm = tuple(PressureModel(max(t.delay_s - (tm if t.measured else 0.0), 0.0) + 0.5 * ts, t.lag_s, tm, 0.5 * ts)
                   for t in (t1, t2))
        st, g = plant.structure, plant.geometry
        mech = MechanicalModel(g.mass_kg, st.viscous_N_s_m, st.mode_enabled, st.mode_Hz, st.mode_zeta,
                               st.piston_fraction)
        return cls(ts, pm, mech, g.area_m2, plant.p_set, (t1, t2))  # type: ignore[arg-type]

    @property
    def sensor_lag_s(self) -> float:
        """τ_m [s]."""
        return self.pressure[0].sensor_lag_s

    # -------------------------------------------------------------- numeric objects
    def pressure_loops(self, gains: Sequence[LoopGains], predictors: Sequence[PredictorSpec]) -> tuple[DelayLoop, DelayLoop]:
        """Both pressure loops as :class:`~pneuid.analysis.DelayLoop`."""
        return tuple(m.loop(g, p) for m, g, p in zip(self.pressure, gains, predictors))  # type: ignore[return-value]

    @staticmethod
    def force_response(loops: Sequence[DelayLoop]) -> DelayTF:
        """f̂/f_ref = (T_1 + T_2)/2 (10) from the two closed pressure loops."""
        return (loops[0].y_r() + loops[1].y_r()) * 0.5

    def actuator(self, loops: Sequence[DelayLoop]) -> DelayTF:
        """True force over f_ref: (f̂/f_ref)·(1 + τ_m s)."""
        F = self.force_response(loops)
        if self.sensor_lag_s > 0.0:
            F = F * DelayTF.from_tf(control.tf([self.sensor_lag_s, 1.0], [1.0]))
        return F

    def position_plant(self, loops: Sequence[DelayLoop]) -> DelayTF:
        """G_x = (f/f_ref)·G_mech: f_ref → table position on the closed inner loops."""
        return self.actuator(loops) * DelayTF.from_tf(self.mech.tf())

    def position_loop_gain(self, gains: LoopGains, loops: Sequence[DelayLoop]) -> DelayTF:
        """L_x = C_fb^x · G_x."""
        return DelayTF.from_tf(gains.tf()) * self.position_plant(loops)

    def position_closed_loop(self, gains: LoopGains, loops: Sequence[DelayLoop]) -> DelayTF:
        """x/x_ref = L_x/(1 + L_x); its denominator is the characteristic function of the whole cascade."""
        return self.position_loop_gain(gains, loops).feedback(1.0)


# ====================================================================== jω forms of the design model
def jw(w: Any) -> CX:
    """s = jω."""
    return CX(0.0, w)


def _first_order(tau: float, w: Any) -> CX:
    """1 + jωτ."""
    return CX(1.0, w * tau)


def controller_cx(w: Any, kp: Any, ki: Any, lead: tuple[Any, Any] | None = None,
                  notches: Sequence[tuple[Any, Any, Any]] = ()) -> CX:
    """C(jω) = PI · lead · notches; ``lead`` = (f_hz, phase_rad)."""
    c = pi_cx(kp, ki, w)
    if lead is not None:
        c = c * lead_cx(lead[0], lead[1], w)
    for f, d, z in notches:
        c = c * notch_cx(f, d, z, w)
    return c


def gains_cx(g: LoopGains, w: Any) -> CX:
    """C(jω) of numeric :class:`~pneuid.control.cascade.LoopGains` (ω may be symbolic)."""
    lead = (g.lead_f_hz, math.radians(g.lead_phase_deg)) if g.lead_f_hz else None
    return controller_cx(w, g.kp, g.ki, lead, g.notches)


def predictor_cx(kind: str, w: Any, K: Any = 1.0, eps: Any = 0.0, tau_n: float = 0.0) -> CX | None:
    """M(jω): None for "none"; Smith (1 − e^{−jωτ_n})/(jω); msp K(1 − e^{−jωτ_n})/(jω + ε)."""
    if kind == "none":
        return None
    one_minus = CX(1.0 - ca.cos(w * tau_n), ca.sin(w * tau_n))  # 1 − e^{−jωτ_n}
    if kind == "smith":
        return one_minus / jw(w)
    if kind == "msp":
        return (one_minus * K) / CX(eps, w)
    raise ValueError(f"predictor must be none, smith or msp, got {kind!r}")


def pressure_plant_cx(m: PressureModel, w: Any) -> CX:
    """P(jω) e^{−jωτ} of the pressure model."""
    den = jw(w)
    for t in (m.valve_lag_s, m.sensor_lag_s):
        if t > 0.0:
            den = den * _first_order(t, w)
    return CX.expj(-w * m.delay_s) * m.gain / den


def pressure_loop_cx(m: PressureModel, C: CX, M: CX | None, w: Any) -> dict[str, CX]:
    """L, T = y/r and S of one pressure loop at ω for controller value C and compensator value M."""
    Pd = pressure_plant_cx(m, w)
    if M is not None and m.hold_s > 0.0:
        M = M * CX.expj(-w * m.hold_s)
    L = C * (Pd if M is None else Pd + M)
    one_plus = L + 1.0
    return {"L": L, "T": (C * Pd) / one_plus, "S": 1.0 / one_plus}


def force_response_cx(T1: CX, T2: CX) -> CX:
    """f̂/f_ref = (T_1 + T_2)/2."""
    return (T1 + T2) * 0.5


def mech_cx(mech: MechanicalModel, w: Any) -> CX:
    """G_mech(jω)."""
    num, den = mech.coefficients()

    def poly(c: np.ndarray) -> CX:
        out = CX(0.0, 0.0)
        s = jw(w)
        for a in c:
            out = out * s + float(a)
        return out

    return poly(num) / poly(den)


def position_plant_cx(model: DesignModel, gains: Sequence[LoopGains], predictors: Sequence[PredictorSpec], w: Any) -> CX:
    """G_x(jω) = (f̂/f_ref)(1 + jωτ_m) G_mech for numeric inner-loop settings (ω may be symbolic)."""
    T = []
    for m, g, p in zip(model.pressure, gains, predictors):
        M = predictor_cx(p.type, w, p.K, p.eps_rad_s, p.tau_n_s)
        T.append(pressure_loop_cx(m, gains_cx(g, w), M, w)["T"])
    F = force_response_cx(T[0], T[1])
    if model.sensor_lag_s > 0.0:
        F = F * _first_order(model.sensor_lag_s, w)
    return F * mech_cx(model.mech, w)


def position_loop_cx(Cx: CX, Gx: CX) -> dict[str, CX]:
    """L_x, closed loop x/x_ref and S_x from the values of C_fb^x and G_x."""
    L = Cx * Gx
    one_plus = L + 1.0
    return {"L": L, "T": L / one_plus, "S": 1.0 / one_plus}


def load_valve_timing(valve: str | Path, plant: PlantConfig) -> tuple[Any, str, Any]:
    """The valve timing of the design model, from the plant or from a fitted valve model file.

    Parameters
    ----------
    valve : str or Path
        ``"plant"`` (the plant configuration's valve delay and lags, and its own valve law), or the
        path of a fitted valve model (JSON, as ``pneuid fit-valve`` writes it).
    plant : PlantConfig

    Returns
    -------
    timing
        Per-chamber :class:`ValveTiming` (``"plant"``) or one for both chambers (a fitted model:
        its transport delay and lag τ_v).
    valve_model : str
        ``valve_model`` of the controller file: ``"plant"`` or the valve model's path.
    model : ValveModel or None
        The loaded valve model (None for ``"plant"``).

    Raises
    ------
    InputError
        The file cannot be read as a valve model, or it has no usable delay.
    """
    if str(valve) == "plant":
        return valve_timing_from_plant(plant), "plant", None
    from pneuid.identify.valve_model import load_valve

    path = Path(valve)
    vm = load_valve(path)
    try:
        timing = as_valve_timing(vm)
    except (TypeError, ValueError) as exc:
        raise InputError(path, "delay", f"no usable delay in the valve model ({exc})") from None
    return timing, str(path), vm
