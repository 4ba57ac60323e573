"""The simulation plant of docs/design.md §4, written once for CasADi, numpy and plain Python.

State vector (12 entries, :data:`STATE_NAMES`)::

    P1, P2      chamber pressures [Pa abs]
    xp, vp      piston position [m] (0 = mid-stroke) and velocity [m/s]
    xt, vt      table position and velocity (equal to the piston's without the structural mode)
    ue1..ue4    valve command after the first-order valve lag [V], valve order VALVE_NAMES
    pm1, pm2    pressure-sensor outputs after the sensor lag [Pa]

followed, only when the option is on (docs/design.md §4.7), by::

    z           LuGre bristle deflection [m]                 ([friction] model = "lugre")
    T1, T2      chamber gas temperatures [K]                 ([heat])
    ve1..ve4    spool velocity [V/s] of each spool valve      ([[valves]] spool_Hz)
    w1..w4      play-operator output [V] of each valve with hysteresis ([[valves]] hysteresis_V)
    Ps          pressure in the supply volume [Pa abs]       ([supply] volume_m3)

:func:`state_names` gives a configuration's layout; :class:`Plant` asks it (``n_state``, ``index``).

Inputs: the four valve commands after the pure valve delay [V] (and after the play operator of a
valve with hysteresis, which :attr:`Plant.substep` applies).

Equations: chambers (5) with a polytropic index n, Ṗ_i = n(−P_i V̇_i + ṁ_i R T)/V_i (or the energy
equation with heat exchange); stage (6) with viscous (and optionally seal) friction, end stops as
stiff spring-dampers, and the optional two-mass structural mode; valves by ISO 6358 (or the
fitted flow maps of a ``[valve_model]``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from pneuid.config import R_AIR, RHO_ANR, T_ANR, PlantConfig, Valve
from pneuid.models.ops import CASADI, NUMPY

STATE_NAMES = ("P1", "P2", "xp", "vp", "xt", "vt", "ue1", "ue2", "ue3", "ue4", "pm1", "pm2")
"""The base state layout (every option off); an option's states follow it (:func:`state_names`)."""
N_STATE = len(STATE_NAMES)
"""Length of the base layout; a plant's own length is :attr:`Plant.n_state`."""


def state_names(cfg: PlantConfig) -> tuple[str, ...]:
    """The state layout of ``cfg``'s plant: :data:`STATE_NAMES`, then the states of the options that are on."""
    names = list(STATE_NAMES)
    if cfg.friction.enabled and cfg.friction.model == "lugre":
        names.append("z")
    if cfg.heat.enabled:
        names += ["T1", "T2"]
    names += [f"ve{i + 1}" for i, v in enumerate(cfg.valves) if v.spool_Hz > 0]
    names += [f"w{i + 1}" for i, v in enumerate(cfg.valves) if v.hysteresis_V > 0]
    if cfg.supply.enabled:
        names.append("Ps")
    return tuple(names)


@lru_cache(maxsize=16)
def _load_fitted(path: str, sha256: str) -> Any:
    # The checksum is part of the key: a changed file is a different model.
    from pneuid.identify.valve_model import load_valve

    return load_valve(path)


def fitted_valve_model(cfg: PlantConfig) -> Any | None:
    """The :class:`~pneuid.identify.valve_model.ValveModel` of ``cfg.valve_model`` (None without one)."""
    ref = cfg.valve_model
    return None if ref is None else _load_fitted(ref.path or ref.file, ref.sha256)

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


def valve_flows(cfg: PlantConfig, u: Any, p1: Any, p2: Any, ops: SimpleNamespace = NUMPY, p_supply: Any = None,
                temperatures: tuple[Any, Any] | None = None) -> tuple[Any, Any, Any, Any]:
    """Signed mass flows [kg/s] of the four valves: supply → chamber 1, chamber 1 → ambient, supply →
    chamber 2, chamber 2 → ambient, for valve openings u = (u1_in, u1_out, u2_in, u2_out) [V].

    Parameters
    ----------
    p_supply : optional
        Supply pressure at the valves [Pa abs] (default P_s; a state with a drooping supply).
    temperatures : (T1, T2), optional
        Chamber gas temperatures [K], the upstream temperature of the exhaust valves (default T).

    With a ``[valve_model]`` the flows are its fitted maps divided by the index (n, or γ with heat
    exchange) that makes the isothermal-equivalent map produce the same Ṗ (docs/design.md §4.7.8).
    """
    c, lam = cfg.conditions, cfg.timing.laminar_ratio
    ps = cfg.p_supply if p_supply is None else p_supply
    pa, T = cfg.p_ambient, c.temperature_K
    t1, t2 = (T, T) if temperatures is None else temperatures
    fitted = fitted_valve_model(cfg)
    v = cfg.valves
    if fitted is not None:
        k = 1.0 / (cfg.heat.gamma if cfg.heat.enabled else c.polytropic_n)
        ref = cfg.valve_model.c_max_ref  # type: ignore[union-attr]
        # A valve's C_max changed since the file was read (a valve gain, as robustness varies it) scales its map.
        gain = [v[j].c_max_m3_s_Pa * (k / ref[j]) if ref else k for j in range(4)]
        m = fitted.valves
        return (m[0].flow(u[0], p1, ops) * gain[0], m[1].flow(u[1], p1, ops) * gain[1],
                m[2].flow(u[2], p2, ops) * gain[2], m[3].flow(u[3], p2, ops) * gain[3])
    return (valve_mass_flow(v[0], u[0], ps, p1, T, lam, ops), valve_mass_flow(v[1], u[1], p1, pa, t1, lam, ops),
            valve_mass_flow(v[2], u[2], ps, p2, T, lam, ops), valve_mass_flow(v[3], u[3], p2, pa, t2, lam, ops))


def chamber_mass_flows(cfg: PlantConfig, u: Any, p1: Any, p2: Any, ops: SimpleNamespace = NUMPY) -> tuple[Any, Any]:
    """Net mass flows (ṁ1, ṁ2) [kg/s] into the chambers for valve commands u = (u1_in, u1_out, u2_in, u2_out)."""
    f = valve_flows(cfg, u, p1, p2, ops)
    return f[0] - f[1], f[2] - f[3]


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
    """Right-hand side dx/dt of the plant state (:func:`state_names`) for delayed commands u [V].

    A valve with hysteresis takes u as the play operator's output (:attr:`Plant.substep` applies the
    play between sub-steps); its state w is constant here.
    """
    P1, P2, xp, vp, xt, vt, ue1, ue2, ue3, ue4, pm1, pm2 = (x[i] for i in range(N_STATE))
    names = state_names(cfg) if len(x) > N_STATE else STATE_NAMES  # only an option's state lengthens x
    extra = {name: x[i] for i, name in enumerate(names) if i >= N_STATE}
    rates: dict[str, Any] = {}
    g, st, c = cfg.geometry, cfg.structure, cfg.conditions
    A, half = g.area_m2, g.stroke_m / 2.0
    (A1, A2), (V01, V02) = g.areas_m2, g.dead_volumes_m3
    n, RT = c.polytropic_n, R_AIR * c.temperature_K
    heat, fr, leak = cfg.heat, cfg.friction, cfg.leakage

    # Valve lag: the opening follows the delayed command through a first-order lag, or a spool
    # through its second-order response ÿ = ω²(u − y) − 2ζω·ẏ.
    ue = (ue1, ue2, ue3, ue4)
    due = []
    for i, v in enumerate(cfg.valves):
        if v.spool_Hz > 0:
            w, ve = 2.0 * math.pi * v.spool_Hz, extra[f"ve{i + 1}"]
            due.append(ve)
            rates[f"ve{i + 1}"] = (u[i] - ue[i]) * (w * w) - (2.0 * v.spool_zeta * w) * ve
        else:
            due.append((u[i] - ue[i]) * (1.0 / v.lag_s))
    T1, T2 = (extra["T1"], extra["T2"]) if heat.enabled else (None, None)
    ps = extra["Ps"] if cfg.supply.enabled else None
    if heat.enabled or ps is not None or cfg.valve_model is not None or leak.enabled:
        f = valve_flows(cfg, ue, P1, P2, ops, ps, (T1, T2) if heat.enabled else None)
        # Laminar leaks: across the piston (1 → 2) and from each chamber to ambient.
        l12 = leak.piston_kg_s_Pa * (P1 - P2)
        la1 = leak.ambient_kg_s_Pa * (P1 - cfg.p_ambient)
        la2 = leak.ambient_kg_s_Pa * (P2 - cfg.p_ambient)
        m1 = f[0] - f[1] - l12 - la1
        m2 = f[2] - f[3] + l12 - la2
    else:
        m1, m2 = chamber_mass_flows(cfg, ue, P1, P2, ops)

    # Volumes from the piston position; the floor only guards a deep end-stop penetration.
    V1 = ops.fmax(V01 + A1 * (half + xp), 0.2 * V01)
    V2 = ops.fmax(V02 + A2 * (half - xp), 0.2 * V02)
    dV1, dV2 = A1 * vp, -A2 * vp
    if heat.enabled:
        # Energy equation of an open chamber (ideal gas, c_p/c_v = γ): each flow carries its upstream
        # temperature (supply and ambient at T, a chamber at its own T_i); the wall, at T, exchanges
        # Q̇_i = h·A_w,i·(T − T_i) with A_w,i = 2·A_i + π·bore·V_i/A_i (end faces and barrel).
        gam, Tw, R = heat.gamma, c.temperature_K, R_AIR

        def up(q: Any, t_from: Any, t_to: Any) -> Any:
            return ops.where(q >= 0, t_from, t_to)

        H1 = R * (f[0] * up(f[0], Tw, T1) - f[1] * up(f[1], T1, Tw) - l12 * up(l12, T1, T2) - la1 * up(la1, T1, Tw))
        H2 = R * (f[2] * up(f[2], Tw, T2) - f[3] * up(f[3], T2, Tw) + l12 * up(l12, T1, T2) - la2 * up(la2, T2, Tw))
        Q1 = heat.h_W_m2_K * (2.0 * A1 + (math.pi * g.bore_m / A1) * V1) * (Tw - T1)
        Q2 = heat.h_W_m2_K * (2.0 * A2 + (math.pi * g.bore_m / A2) * V2) * (Tw - T2)
        dP1 = (gam * (H1 - P1 * dV1) + (gam - 1.0) * Q1) / V1
        dP2 = (gam * (H2 - P2 * dV2) + (gam - 1.0) * Q2) / V2
        # T = P·V/(m·R): Ṫ/T = Ṗ/P + V̇/V − ṁ/m.
        rates["T1"] = T1 * (dP1 / P1 + dV1 / V1) - m1 * R * T1 * T1 / (P1 * V1)
        rates["T2"] = T2 * (dP2 / P2 + dV2 / V2) - m2 * R * T2 * T2 / (P2 * V2)
    else:
        dP1 = (-P1 * dV1 + m1 * RT) * (n / V1)
        dP2 = (-P2 * dV2 + m2 * RT) * (n / V2)
    if ps is not None:
        sp = cfg.supply
        rates["Ps"] = (sp.line_kg_s_Pa * (cfg.p_supply - ps) - f[0] - f[2]) * (RT / sp.volume_m3)

    if blocked:
        dxp = dvp = dxt = dvt = 0.0 * vp
        if fr.enabled and fr.model == "lugre":
            rates["z"] = 0.0 * vp
    else:
        over = ops.fmax(xp - half, 0.0)
        under = ops.fmin(xp + half, 0.0)
        stop = -st.stop_stiffness_N_m * (over + under) - st.stop_damping_N_s_m * vp * ops.where(
            over + (-under) > 0, 1.0, 0.0)
        if g.rod_side == "both":
            push = (P1 - P2) * A
        else:  # a single rod: ambient acts on the rod's cross-section A1 − A2
            push = P1 * A1 - P2 * A2 - cfg.p_ambient * (A1 - A2)
        force = push - st.viscous_N_s_m * vp + stop
        if fr.enabled:
            fs, fc = fr.breakaway_N, fr.coulomb_N
            gv = fc + (fs - fc) * ops.exp(-(vp * (1.0 / fr.stribeck_velocity_m_s)) ** 2)
            if fr.model == "lugre":
                z, s0 = extra["z"], fr.sigma0
                # Default σ1: the presliding mode of the whole moving mass on σ0 damped at ζ = 0.5.
                s1 = fr.bristle_damping_N_s_m if fr.bristle_damping_N_s_m > 0 else (s0 * g.mass_kg) ** 0.5
                dz = vp - s0 * ops.fabs(vp) * z / gv
                rates["z"] = dz
                force = force - (s0 * z + s1 * dz)
            else:
                force = force - gv * vp / ops.sqrt(vp * vp + fr.smoothing_velocity_m_s**2)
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
    for name in names[N_STATE:]:
        if name.startswith("w"):
            rates[name] = 0.0 * vp  # the play output changes only between sub-steps
    return [dP1, dP2, dxp, dvp, dxt, dvt, *due, dpm1, dpm2, *(rates[name] for name in names[N_STATE:])]


def apply_play(cfg: PlantConfig, x: list[Any], u: list[Any], ops: SimpleNamespace = NUMPY) -> tuple[list[Any], list[Any]]:
    """The play operator of each valve with hysteresis: w ← clip(w, u − H/2, u + H/2); (state, input) after it.

    The output w stays until the command has moved a band width H from its last reversal, then
    follows it at a distance H/2 (docs/design.md §4.7.3).
    """
    names = state_names(cfg)
    x, u = list(x), list(u)
    for i, v in enumerate(cfg.valves):
        if v.hysteresis_V > 0:
            j = names.index(f"w{i + 1}")
            half = 0.5 * v.hysteresis_V
            w = ops.fmin(ops.fmax(x[j], u[i] - half), u[i] + half)
            x[j], u[i] = w, w
    return x, u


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
    def state_names(self) -> tuple[str, ...]:
        """The state layout (:func:`state_names`)."""
        return state_names(self.cfg)

    @property
    def n_state(self) -> int:
        """Length of the state vector."""
        return len(self.state_names)

    def index(self, name: str) -> int:
        """Position of state ``name`` (e.g. ``"pm1"``, ``"xt"``) in the state vector."""
        return self.state_names.index(name)

    @cached_property
    def rhs(self) -> ca.Function:
        x = ca.SX.sym("x", self.n_state)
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
        x = ca.SX.sym("x", self.n_state)
        u = ca.SX.sym("u", 4)
        f = self.rhs
        xi, ui = x, u
        if any(v.hysteresis_V > 0 for v in self.cfg.valves):  # the play acts once per sub-step, on the held command
            xl, ul = apply_play(self.cfg, ca.vertsplit(x), ca.vertsplit(u), CASADI)
            xi, ui = ca.vertcat(*xl), ca.vertcat(*ul)
        if self.runtime:
            q = ca.SX.sym("q", N_RUNTIME)
            xn = rk4(lambda xx, uu: f(xx, uu, q), xi, ui, self.h)
            return ca.Function("plant_rk4", [x, u, q], [xn], ["x", "u", "q"], ["x_next"])
        xn = rk4(lambda xx, uu: f(xx, uu), xi, ui, self.h)
        return ca.Function("plant_rk4", [x, u], [xn], ["x", "u"], ["x_next"])

    def initial_state(self, p1: float, p2: float, x: float = 0.0, u: tuple[float, ...] = (0.0,) * 4,
                      plant: PlantConfig | None = None) -> np.ndarray:
        """A state at rest at pressures p1, p2 [Pa], position x [m] and valve commands u [V].

        The options' states start at rest: no bristle deflection, the gas at the wall temperature,
        spools still, each play output at its command, the supply volume at P_s. ``plant`` gives
        those values for a run-time plant, whose own ``cfg`` holds placeholders.
        """
        cfg = plant or self.cfg
        s = np.zeros(self.n_state)
        s[0], s[1], s[2], s[4] = p1, p2, x, x
        s[6:10] = u
        s[10], s[11] = p1, p2
        for j, name in enumerate(self.state_names[N_STATE:], start=N_STATE):
            if name in ("T1", "T2"):
                s[j] = cfg.conditions.temperature_K
            elif name.startswith("w"):
                s[j] = u[int(name[1]) - 1]
            elif name == "Ps":
                s[j] = cfg.p_supply
        return s

    def equilibrium_state(self, p1: float, p2: float) -> np.ndarray:
        """At rest with the structural mode relaxed: the piston force balance at x = 0 holds only for p1 = p2
        (a through rod; a single rod balances at P1·A1 − P2·A2 = P_a·(A1 − A2), docs/design.md §4.7.6)."""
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
