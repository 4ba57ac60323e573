"""The simulation plant of docs/design.md §4, written once for CasADi, numpy and plain Python.

State vector (12 entries, :data:`STATE_NAMES`)::

    P1, P2      chamber pressures [Pa abs]
    xp, vp      piston position [m] (0 = mid-stroke) and velocity [m/s]
    xt, vt      table position and velocity (equal to the piston's without the structural mode)
    ue1..ue4    valve command after the first-order valve lag [V], valve order VALVE_NAMES
    pm1, pm2    pressure-sensor outputs after the sensor lag [Pa]

Inputs: the four valve commands after the pure valve delay [V].

Equations: chambers (5) with a polytropic index n, Ṗ_i = n(−P_i V̇_i + ṁ_i R T)/V_i; stage (6) with
viscous friction, end stops as stiff spring-dampers, and the optional two-mass structural mode;
valves by ISO 6358.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from pneuid.config import R_AIR, RHO_ANR, T_ANR, PlantConfig, Valve
from pneuid.models.ops import CASADI, NUMPY

STATE_NAMES = ("P1", "P2", "xp", "vp", "xt", "vt", "ue1", "ue2", "ue3", "ue4", "pm1", "pm2")
N_STATE = len(STATE_NAMES)

RUNTIME_FIELDS = (("conditions", "paper_supply_Pa"), ("conditions", "temperature_K"), ("conditions", "polytropic_n"),
                  ("geometry", "mass_kg"), ("structure", "viscous_N_s_m"), ("structure", "mode_Hz"),
                  ("structure", "mode_zeta"))
"""Plant fields a run-time plant (``Plant(..., runtime=True)``) takes as inputs, not as constants."""
RUNTIME_VALVE_FIELDS = ("c_max_m3_s_Pa", "lag_s")
"""Fields of every valve a run-time plant takes as inputs (after :data:`RUNTIME_FIELDS`, valve by valve)."""
N_RUNTIME = len(RUNTIME_FIELDS) + 4 * len(RUNTIME_VALVE_FIELDS)


def runtime_values(cfg: PlantConfig) -> np.ndarray:
    """The run-time parameter vector q of ``cfg`` (:data:`RUNTIME_FIELDS`, then each valve's :data:`RUNTIME_VALVE_FIELDS`)."""
    head = [getattr(getattr(cfg, sec), name) for sec, name in RUNTIME_FIELDS]
    return np.array(head + [getattr(v, name) for v in cfg.valves for name in RUNTIME_VALVE_FIELDS], dtype=float)


def with_runtime(cfg: PlantConfig, q: Any) -> PlantConfig:
    """``cfg`` with the run-time fields taken from the entries of ``q`` (numbers or CasADi symbols).

    Every other field stays a constant of ``cfg``; this is the configuration a run-time plant's
    equations are written with, and, with structural fields set to fixed values, the key that makes
    all plants of one structure share one compiled simulator.
    """
    sections: dict[str, dict[str, Any]] = {}
    for k, (sec, name) in enumerate(RUNTIME_FIELDS):
        sections.setdefault(sec, {})[name] = q[k]
    nv = len(RUNTIME_VALVE_FIELDS)
    o = len(RUNTIME_FIELDS)
    valves = tuple(replace(v, **{name: q[o + nv * i + j] for j, name in enumerate(RUNTIME_VALVE_FIELDS)})
                   for i, v in enumerate(cfg.valves))
    return replace(cfg.with_changes(**sections), valves=valves)


def valve_opening(v: Valve, u: Any, ops: SimpleNamespace = NUMPY) -> Any:
    """Normalised opening s ∈ [0, 1] of valve ``v`` at command u [V]: zero below cracking, one above saturation."""
    # Constant divisions are written as products: a division costs several multiplications.
    lin = ops.fmin(ops.fmax((u - v.u_crack_V) * (1.0 / (v.u_sat_V - v.u_crack_V)), 0.0), 1.0)
    # A progressive law s = (1 − κ)·lin + κ·lin² (a poppet opens slowly, then fast): a
    # polynomial, because a power law costs more than the rest of the valve model together.
    return lin * ((1.0 - v.progressivity) + v.progressivity * lin)


def iso_flow(c: Any, b: Any, p_up: Any, p_down: Any, temperature: float, laminar_ratio: float,
             ops: SimpleNamespace = NUMPY) -> Any:
    """ISO 6358 mass flow [kg/s] through conductance c [m³/(s·Pa)] from p_up to p_down (p_up ≥ p_down).

    Φ = 1 for r ≤ b, else √(1 − ((r − b)/(1 − b))²); above ``laminar_ratio`` Φ is continued
    linearly to zero at r = 1 (the laminar region of ISO 6358-2), which keeps the flow Lipschitz
    near equilibrium so a fixed-step integrator does not chatter.
    """
    r = p_down / p_up
    rl = laminar_ratio
    # Branch-free: z is clipped to [0, z(rl)], and the factor (1 − r)/(1 − rl) only bites above rl,
    # so one square root serves the choked, subsonic and laminar parts (b < rl always).
    z = ops.fmax((ops.fmin(r, rl) - b) / (1.0 - b), 0.0)
    phi = ops.sqrt(1.0 - z * z) * ops.fmin(1.0, (1.0 - r) * (1.0 / (1.0 - rl)))
    return (RHO_ANR * (T_ANR / temperature) ** 0.5) * c * p_up * phi


def valve_mass_flow(v: Valve, u: Any, p_a: Any, p_b: Any, temperature: float, laminar_ratio: float,
                    ops: SimpleNamespace = NUMPY) -> Any:
    """Signed mass flow [kg/s] from port a to port b through valve ``v`` at command u [V]."""
    s = valve_opening(v, u, ops)
    c = v.c_max_m3_s_Pa * s
    b = v.b0 - v.b1 * s
    hi, lo = ops.fmax(p_a, p_b), ops.fmin(p_a, p_b)
    q = iso_flow(c, b, hi, lo, temperature, laminar_ratio, ops)
    return ops.where(p_a >= p_b, q, -q)


def chamber_mass_flows(cfg: PlantConfig, u: Any, p1: Any, p2: Any, ops: SimpleNamespace = NUMPY) -> tuple[Any, Any]:
    """Net mass flows (ṁ1, ṁ2) [kg/s] into the chambers for valve commands u = (u1_in, u1_out, u2_in, u2_out)."""
    c, lam = cfg.conditions, cfg.timing.laminar_ratio
    ps, pa, T = cfg.p_supply, cfg.p_ambient, c.temperature_K
    v = cfg.valves
    m1 = valve_mass_flow(v[0], u[0], ps, p1, T, lam, ops) - valve_mass_flow(v[1], u[1], p1, pa, T, lam, ops)
    m2 = valve_mass_flow(v[2], u[2], ps, p2, T, lam, ops) - valve_mass_flow(v[3], u[3], p2, pa, T, lam, ops)
    return m1, m2


def true_valve_flow(cfg: PlantConfig, valve: int, u: Any, p_chamber: Any, isothermal_equivalent: bool = True) -> np.ndarray:
    """Steady flow of one valve of the plant, numpy-vectorised: the truth an identification is checked against.

    Parameters
    ----------
    valve : int
        0..3 in the order u1_in, u1_out, u2_in, u2_out.
    u : array_like
        Command [V].
    p_chamber : array_like
        Chamber pressure [Pa abs].
    isothermal_equivalent : bool
        Multiply by the polytropic index n, giving the flow that the isothermal identification
        model (5) needs to produce the same Ṗ.

    Returns
    -------
    numpy.ndarray
        Mass flow into the chamber [kg/s] (positive for a supply valve, negative for an exhaust valve).
    """
    c = cfg.conditions
    v = cfg.valves[valve]
    u = np.asarray(u, dtype=float)
    p = np.asarray(p_chamber, dtype=float)
    if valve in (0, 2):
        q = valve_mass_flow(v, u, cfg.p_supply, p, c.temperature_K, cfg.timing.laminar_ratio, NUMPY)
    else:
        q = -valve_mass_flow(v, u, p, cfg.p_ambient, c.temperature_K, cfg.timing.laminar_ratio, NUMPY)
    return q * (c.polytropic_n if isothermal_equivalent else 1.0)


def plant_rhs(cfg: PlantConfig, x: Any, u: Any, ops: SimpleNamespace = NUMPY, blocked: bool = False) -> list[Any]:
    """Right-hand side dx/dt of the plant state (see module docstring) for delayed commands u [V]."""
    P1, P2, xp, vp, xt, vt, ue1, ue2, ue3, ue4, pm1, pm2 = (x[i] for i in range(N_STATE))
    g, st, c = cfg.geometry, cfg.structure, cfg.conditions
    A, half, V0 = g.area_m2, g.stroke_m / 2.0, g.dead_volume_m3
    n, RT = c.polytropic_n, R_AIR * c.temperature_K

    # Valve lag: the opening follows the delayed command through a first-order lag.
    ue = (ue1, ue2, ue3, ue4)
    due = [(u[i] - ue[i]) * (1.0 / cfg.valves[i].lag_s) for i in range(4)]
    m1, m2 = chamber_mass_flows(cfg, ue, P1, P2, ops)

    # Volumes from the piston position; the floor only guards a deep end-stop penetration.
    V1 = ops.fmax(V0 + A * (half + xp), 0.2 * V0)
    V2 = ops.fmax(V0 + A * (half - xp), 0.2 * V0)
    dV1, dV2 = A * vp, -A * vp
    dP1 = (-P1 * dV1 + m1 * RT) * (n / V1)
    dP2 = (-P2 * dV2 + m2 * RT) * (n / V2)

    if blocked:
        dxp = dvp = dxt = dvt = 0.0 * vp
    else:
        over = ops.fmax(xp - half, 0.0)
        under = ops.fmin(xp + half, 0.0)
        stop = -st.stop_stiffness_N_m * (over + under) - st.stop_damping_N_s_m * vp * ops.where(
            over + (-under) > 0, 1.0, 0.0)
        force = (P1 - P2) * A - st.viscous_N_s_m * vp + stop
        if st.mode_enabled:
            mp = g.mass_kg * st.piston_fraction
            mt = g.mass_kg - mp
            mu = mp * mt / g.mass_kg
            w = 2.0 * np.pi * st.mode_Hz
            k = mu * w * w
            cr = 2.0 * st.mode_zeta * mu * w
            coupling = k * (xt - xp) + cr * (vt - vp)
            dxp, dvp = vp, (force + coupling) * (1.0 / mp)
            dxt, dvt = vt, coupling * (-1.0 / mt)
        else:
            dxp, dvp = vp, force * (1.0 / g.mass_kg)
            dxt, dvt = vp, dvp
    tau_s = cfg.sensors.pressure_lag_s
    dpm1 = (P1 - pm1) * (1.0 / tau_s)
    dpm2 = (P2 - pm2) * (1.0 / tau_s)
    return [dP1, dP2, dxp, dvp, dxt, dvt, *due, dpm1, dpm2]


def rk4(f: Any, x: Any, u: Any, h: float) -> Any:
    """One classical Runge–Kutta step of dx/dt = f(x, u) with u held."""
    k1 = f(x, u)
    k2 = f(x + h / 2 * k1, u)
    k3 = f(x + h / 2 * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@dataclass(frozen=True)
class Plant:
    """The simulation plant as CasADi Functions, built once per configuration.

    Use :func:`build_plant`. Attributes are ``casadi.Function`` objects:

    - ``rhs(x[12], u[4]) -> dx[12]``
    - ``substep(x, u) -> x_next``: one RK4 step of length ``h = ts/substeps``

    With ``runtime`` the fields of :data:`RUNTIME_FIELDS` and :data:`RUNTIME_VALVE_FIELDS` are an
    input q (:func:`runtime_values`) instead of constants: ``rhs(x, u, q)``, ``substep(x, u, q)``,
    and the values in ``cfg`` are not used; one compiled simulator then serves every plant that
    differs only in those.
    """

    cfg: PlantConfig
    blocked: bool = False
    runtime: bool = False

    @property
    def h(self) -> float:
        """Integration step h = T_s / substeps [s]."""
        return self.cfg.timing.ts_s / self.cfg.timing.substeps

    @cached_property
    def rhs(self) -> ca.Function:
        x = ca.SX.sym("x", N_STATE)
        u = ca.SX.sym("u", 4)
        if self.runtime:
            q = ca.SX.sym("q", N_RUNTIME)
            cfg = with_runtime(self.cfg, ca.vertsplit(q))
            dx = ca.vertcat(*plant_rhs(cfg, ca.vertsplit(x), ca.vertsplit(u), CASADI, self.blocked))
            return ca.Function("plant_rhs", [x, u, q], [dx], ["x", "u", "q"], ["dx"])
        dx = ca.vertcat(*plant_rhs(self.cfg, ca.vertsplit(x), ca.vertsplit(u), CASADI, self.blocked))
        return ca.Function("plant_rhs", [x, u], [dx], ["x", "u"], ["dx"])

    @cached_property
    def substep(self) -> ca.Function:
        x = ca.SX.sym("x", N_STATE)
        u = ca.SX.sym("u", 4)
        f = self.rhs
        if self.runtime:
            q = ca.SX.sym("q", N_RUNTIME)
            xn = rk4(lambda xx, uu: f(xx, uu, q), x, u, self.h)
            return ca.Function("plant_rk4", [x, u, q], [xn], ["x", "u", "q"], ["x_next"])
        xn = rk4(lambda xx, uu: f(xx, uu), x, u, self.h)
        return ca.Function("plant_rk4", [x, u], [xn], ["x", "u"], ["x_next"])

    def initial_state(self, p1: float, p2: float, x: float = 0.0, u: tuple[float, ...] = (0.0,) * 4) -> np.ndarray:
        """A state at rest at pressures p1, p2 [Pa], position x [m] and valve commands u [V]."""
        s = np.zeros(N_STATE)
        s[0], s[1], s[2], s[4] = p1, p2, x, x
        s[6:10] = u
        s[10], s[11] = p1, p2
        return s

    def equilibrium_state(self, p1: float, p2: float) -> np.ndarray:
        """At rest with the structural mode relaxed: the piston force balance at x = 0 holds only for p1 = p2."""
        return self.initial_state(p1, p2, 0.0)


def build_plant(cfg: PlantConfig | None = None, blocked: bool = False, runtime: bool = False) -> Plant:
    """Build the simulation plant's CasADi model for ``cfg`` (defaults: docs/design.md §4).

    Parameters
    ----------
    cfg : PlantConfig, optional
        The plant parameters.
    blocked : bool
        Piston held at its initial position (valve-bench runs).
    runtime : bool
        The fields of :data:`RUNTIME_FIELDS` and :data:`RUNTIME_VALVE_FIELDS` are an input of the
        model, not constants; the returned plant's ``cfg`` holds fixed values in their place (and
        in the valve delay's, which the simulator applies), so plants that differ only in them are
        equal (one compiled simulator).
    """
    cfg = cfg or PlantConfig()
    if runtime:  # the delay is the simulator's (not the plant's equations'): a placeholder too
        cfg = with_runtime(cfg, np.zeros(N_RUNTIME)).with_changes(timing={"valve_delay_s": 0.0})
    return Plant(cfg, blocked, runtime)
