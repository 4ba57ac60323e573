"""Plant configuration: every physical parameter of the simulation plant, in SI units.

The defaults are the consistent set of docs/design.md §4.6. A configuration round-trips through TOML
(:func:`load_plant`, :meth:`PlantConfig.save`); unknown or mistyped keys, and values no pneumatic
stage can have (:mod:`pneuid.plausibility`), are rejected with one clear line naming the file and
the key. An intended oddity is stated in the file: ``[plausibility] accept = ["mass_kg"]``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from pneuid import plausibility, tables
from pneuid.errors import InputError
from pneuid.io import read_toml, write_toml

R_AIR = 287.05
"""Specific gas constant of air R [J/(kg·K)]."""

RHO_ANR = 1.185
"""Air density at the ISO 6358 reference condition ρ0 [kg/m³] (ANR: 293.15 K, 100 kPa, 65 % RH)."""

T_ANR = 293.15
"""ISO 6358 reference temperature T0 [K]."""

VALVE_NAMES = ("u1_in", "u1_out", "u2_in", "u2_out")
"""Order of the four valves everywhere in pneuid: supply and exhaust valve of chamber 1, then of chamber 2."""


@dataclass(frozen=True)
class Conditions:
    """Supply and ambient conditions.

    The paper's supply 4×10⁵ Pa and set pressure 2.0×10⁵ Pa are read as gauge by default
    (``paper_pressures_are = "gauge"``), giving the absolute values below; set it to
    ``"absolute"`` for the other reading.
    """

    paper_supply_Pa: float = 4.0e5
    paper_set_Pa: float = 2.0e5
    paper_pressures_are: str = "gauge"
    p_ambient_Pa: float = 101325.0
    temperature_K: float = 293.15
    polytropic_n: float = 1.2
    """Polytropic index n of the chamber process (1 = isothermal, 1.4 = adiabatic)."""

    @property
    def p_supply_Pa(self) -> float:
        """Absolute supply pressure P_s [Pa]."""
        return self.paper_supply_Pa + (self.p_ambient_Pa if self.paper_pressures_are == "gauge" else 0.0)

    @property
    def p_set_Pa(self) -> float:
        """Absolute set pressure P_set [Pa] of both chambers."""
        return self.paper_set_Pa + (self.p_ambient_Pa if self.paper_pressures_are == "gauge" else 0.0)


@dataclass(frozen=True)
class Geometry:
    """Cylinder and stage geometry."""

    bore_m: float = 0.020
    rod_m: float = 0.008
    """Through-rod diameter [m]; the rod passes through both chambers, so both areas are equal."""
    stroke_m: float = 0.100
    dead_volume_m3: float = 3.0e-6
    """Dead volume V0 of each chamber at the end of stroke [m³]."""
    mass_kg: float = 10.0
    """Total moving mass M [kg] (table plus piston and rod)."""
    rod_side: str = "both"
    """``"both"``: a through rod, equal areas; ``"chamber2"``: a single rod through chamber 2 only (A1 > A2)."""
    dead_volume2_m3: float = 0.0
    """Dead volume of chamber 2 [m³]; 0: the same as ``dead_volume_m3`` (which is then chamber 1's)."""

    @property
    def area_m2(self) -> float:
        """Annular piston area A = π/4·(bore² − rod²) [m²]: both areas of a through rod, A2 of a single rod."""
        return math.pi / 4.0 * (self.bore_m**2 - self.rod_m**2)

    @property
    def areas_m2(self) -> tuple[float, float]:
        """Piston areas (A1, A2) [m²] of chamber 1 and 2 (equal for a through rod)."""
        a = self.area_m2
        return (math.pi / 4.0 * self.bore_m**2, a) if self.rod_side == "chamber2" else (a, a)

    @property
    def dead_volumes_m3(self) -> tuple[float, float]:
        """Dead volumes (V01, V02) [m³] of chamber 1 and 2."""
        v0 = self.dead_volume_m3
        return v0, (self.dead_volume2_m3 if self.dead_volume2_m3 > 0 else v0)

    def volumes(self, x: Any) -> tuple[Any, Any]:
        """Chamber volumes (V1, V2) [m³] at piston position x [m] (x = 0 mid-stroke)."""
        (a1, a2), (v01, v02), half = self.areas_m2, self.dead_volumes_m3, self.stroke_m / 2.0
        return v01 + a1 * (half + x), v02 + a2 * (half - x)


@dataclass(frozen=True)
class Structure:
    """Stage mechanics: friction, end stops and the optional structural mode.

    With ``mode_enabled`` the table (mass M·(1 − piston_fraction)) is coupled to the piston
    and rod (mass M·piston_fraction) through the rod's stiffness, tuned so that the two-mass
    mode sits at ``mode_Hz`` with damping ratio ``mode_zeta``. The encoder reads the table.
    """

    viscous_N_s_m: float = 20.0
    mode_enabled: bool = True
    mode_Hz: float = 80.0
    mode_zeta: float = 0.02
    piston_fraction: float = 0.1
    stop_stiffness_N_m: float = 2.0e6
    stop_damping_N_s_m: float = 2.0e3


@dataclass(frozen=True)
class Valve:
    """One proportional poppet valve (ISO 6358 flow with a nonlinear opening law).

    Opening s = (1 − κ)·λ + κ·λ² with λ = clip((u − u_crack)/(u_sat − u_crack), 0, 1) and the
    progressivity κ ∈ [0, 1); sonic conductance C = C_max·s;
    critical pressure ratio b = b0 − b1·s.
    """

    c_max_m3_s_Pa: float = 2.0e-9
    u_crack_V: float = 1.5
    u_sat_V: float = 9.0
    progressivity: float = 0.3
    b0: float = 0.45
    b1: float = 0.15
    lag_s: float = 0.002
    """First-order lag τ_lag of the valve [s], after the pure delay."""
    hysteresis_V: float = 0.0
    """Width H of the valve's hysteresis band [V] (a play operator on the command; 0: none)."""
    spool_Hz: float = 0.0
    """Natural frequency f_v of a second-order spool response [Hz] in place of the lag (0: the lag)."""
    spool_zeta: float = 0.7
    """Damping ratio ζ_v of the second-order spool response (used only with ``spool_Hz``)."""


def _default_valves() -> tuple[Valve, Valve, Valve, Valve]:
    # Each valve slightly different (a few per cent), so a fit must treat them separately.
    return (
        Valve(c_max_m3_s_Pa=2.00e-9, u_crack_V=1.50, u_sat_V=9.0, progressivity=0.30, lag_s=0.0020),
        Valve(c_max_m3_s_Pa=2.10e-9, u_crack_V=1.45, u_sat_V=9.1, progressivity=0.25, lag_s=0.0021),
        Valve(c_max_m3_s_Pa=1.92e-9, u_crack_V=1.58, u_sat_V=8.9, progressivity=0.35, lag_s=0.0019),
        Valve(c_max_m3_s_Pa=2.05e-9, u_crack_V=1.52, u_sat_V=9.0, progressivity=0.28, lag_s=0.0020),
    )


@dataclass(frozen=True)
class Sensors:
    """Pressure sensors and encoder."""

    pressure_noise_Pa: float = 200.0
    """Pressure noise σ [Pa rms], white at the sample rate."""
    pressure_bias_Pa: tuple[float, float] = (150.0, -100.0)
    pressure_lag_s: float = 3.0e-4
    encoder_resolution_m: float = 1.0e-7
    encoder_noise_m: float = 0.0
    pressure_quantization_Pa: float = 0.0
    """Quantization step of the pressure readings [Pa] (applied to pressure + bias + noise; 0: none)."""


FRICTION_MODELS = ("lugre", "stribeck")
"""Seal-friction models of the ``[friction]`` table (docs/design.md §4.7.1)."""

PRESLIDING_M = 5.0e-5
"""Bristle deflection z_c = F_c/σ0 [m] at which the default bristle stiffness puts the Coulomb force."""

FRICTION_CHECK_SPEED_M_S = 1.0
"""Piston speed [m/s] up to which the bristle dynamics must stay inside RK4's stability region."""

RK4_STABILITY = 2.78
"""RK4's stability limit on the real axis: |λ|·h ≤ 2.78 for a real eigenvalue λ."""


@dataclass(frozen=True)
class Friction:
    """Seal friction on the piston (docs/design.md §4.7.1); off while ``coulomb_N`` is 0.

    ``model = "lugre"``: the LuGre model with bristle deflection z (one more state),
    ż = v − σ0·|v|·z/g(v), F = σ0·z + σ1·ż, g(v) = F_c + (F_s − F_c)·exp(−(v/v_s)²).
    ``model = "stribeck"``: the static F = g(v)·v/√(v² + v_ε²) (no state; the piston creeps
    below the breakaway force at speeds of order v_ε).
    """

    model: str = "lugre"
    coulomb_N: float = 0.0
    """Coulomb force F_c [N]; 0 switches friction off."""
    stiction_N: float = 0.0
    """Breakaway (static) force F_s ≥ F_c [N]; 0: equal to F_c (no Stribeck peak)."""
    stribeck_velocity_m_s: float = 0.01
    """Stribeck velocity v_s [m/s]: how fast the friction falls from F_s to F_c."""
    bristle_stiffness_N_m: float = 0.0
    """LuGre σ0 [N/m]; 0: F_c/z_c with z_c = 5×10⁻⁵ m (stable at h = 10⁻⁴ s up to 1.39 m/s)."""
    bristle_damping_N_s_m: float = 0.0
    """LuGre σ1 [N·s/m]; 0: √(σ0·M) with M the moving mass (the presliding mode damped at ζ = 0.5)."""
    smoothing_velocity_m_s: float = 1.0e-3
    """Stribeck model only: v_ε [m/s] of the smoothed sign."""

    @property
    def enabled(self) -> bool:
        """Whether the plant has seal friction (F_c > 0)."""
        return self.coulomb_N > 0

    @property
    def breakaway_N(self) -> float:
        """F_s [N] (``stiction_N``, or F_c when that is 0)."""
        return self.stiction_N if self.stiction_N > 0 else self.coulomb_N

    @property
    def sigma0(self) -> float:
        """Bristle stiffness σ0 [N/m] in use."""
        return self.bristle_stiffness_N_m if self.bristle_stiffness_N_m > 0 else self.coulomb_N / PRESLIDING_M


@dataclass(frozen=True)
class Heat:
    """Heat exchange between the gas and the cylinder wall (docs/design.md §4.7.2); off while ``h_W_m2_K`` is 0.

    On, each chamber's gas temperature is a state and the chambers follow the energy equation with
    the adiabatic index γ, inflow at the supply temperature and the wall at ``conditions.temperature_K``;
    the polytropic index n is then not used.
    """

    h_W_m2_K: float = 0.0
    """Wall heat-transfer coefficient h [W/(m²·K)]; 0 switches the option off."""
    gamma: float = 1.4
    """Adiabatic index γ = c_p/c_v of the gas."""

    @property
    def enabled(self) -> bool:
        """Whether the chambers carry a temperature state."""
        return self.h_W_m2_K > 0


@dataclass(frozen=True)
class Leakage:
    """Laminar leakage (docs/design.md §4.7.4): ṁ = G·ΔP across the piston seal and from each chamber to ambient."""

    piston_kg_s_Pa: float = 0.0
    """Conductance G_12 across the piston [kg/(s·Pa)] (0: none)."""
    ambient_kg_s_Pa: float = 0.0
    """Conductance G_a from each chamber to ambient [kg/(s·Pa)] (0: none)."""

    @property
    def enabled(self) -> bool:
        return self.piston_kg_s_Pa > 0 or self.ambient_kg_s_Pa > 0


@dataclass(frozen=True)
class Supply:
    """A supply line that droops under flow (docs/design.md §4.7.5): a volume V_s fed from the fixed
    source P_s through the laminar conductance G_s; off while ``volume_m3`` is 0."""

    volume_m3: float = 0.0
    """Supply volume V_s between the line and the valves [m³] (0: the supply is the fixed P_s)."""
    line_kg_s_Pa: float = 1.0e-7
    """Line conductance G_s [kg/(s·Pa)] from the source to the supply volume."""

    @property
    def enabled(self) -> bool:
        return self.volume_m3 > 0


@dataclass(frozen=True)
class ValveModelRef:
    """The identified valve model the plant's valves follow (docs/design.md §4.7.8): ``[valve_model]``.

    ``file`` (as written, relative to the plant file) and ``sha256`` are the table's keys; the
    others are filled in when the file is read.
    """

    file: str = field(compare=False)
    """As written in the file (two references to the same file at the same checksum are equal)."""
    sha256: str
    path: str = ""
    """The resolved path of the valve model [not a key]."""
    transport_delay_s: float = 0.0
    """The valve model's transport delay τ [s] [not a key]."""
    lag_s: float = 0.0
    """The valve model's lag T [s] [not a key]."""
    c_max_ref: tuple[float, ...] = ()
    """Each valve's ``c_max_m3_s_Pa`` when the file was read [not a key]: a changed C_max (a valve gain)
    scales that valve's fitted map by C_max/C_max_ref."""


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, as 64 hex digits."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class Timing:
    """Sampling of the controller and integration of the plant."""

    ts_s: float = 1.0e-3
    """Controller sample time T_s [s]."""
    substeps: int = 10
    """RK4 sub-steps of the plant per controller sample."""
    valve_delay_s: float = 0.008
    """Pure delay τ_d of the valves [s] (command to opening), before the lag."""
    laminar_ratio: float = 0.995
    """Pressure ratio above which the ISO flow function is continued linearly to zero (laminar region)."""


@dataclass(frozen=True)
class PlantConfig:
    """All parameters of the simulation plant (docs/design.md §4).

    Use :func:`load_plant` to read one from TOML and :meth:`save` to write one.
    """

    conditions: Conditions = field(default_factory=Conditions)
    geometry: Geometry = field(default_factory=Geometry)
    structure: Structure = field(default_factory=Structure)
    valves: tuple[Valve, Valve, Valve, Valve] = field(default_factory=_default_valves)
    sensors: Sensors = field(default_factory=Sensors)
    timing: Timing = field(default_factory=Timing)
    friction: Friction = field(default_factory=Friction)
    heat: Heat = field(default_factory=Heat)
    leakage: Leakage = field(default_factory=Leakage)
    supply: Supply = field(default_factory=Supply)
    valve_model: ValveModelRef | None = None
    """The identified valve model whose flow maps replace the ISO 6358 valves (``[valve_model]``)."""
    accept: tuple[str, ...] = ()
    """Keys whose plausibility checks the file waives (its ``[plausibility] accept`` list)."""

    # Convenience views of the values most code needs.
    @property
    def p_supply(self) -> float:
        """P_s [Pa abs]."""
        return self.conditions.p_supply_Pa

    @property
    def p_ambient(self) -> float:
        """P_a [Pa abs]."""
        return self.conditions.p_ambient_Pa

    @property
    def p_set(self) -> float:
        """P_set [Pa abs]."""
        return self.conditions.p_set_Pa

    @property
    def area(self) -> float:
        """A [m²] (through rod; for a single rod this is A2, see :attr:`areas`)."""
        return self.geometry.area_m2

    @property
    def areas(self) -> tuple[float, float]:
        """Piston areas (A1, A2) [m²] of chamber 1 and 2."""
        return self.geometry.areas_m2

    @property
    def dead_volumes(self) -> tuple[float, float]:
        """Dead volumes (V01, V02) [m³] of chamber 1 and 2."""
        return self.geometry.dead_volumes_m3

    @property
    def total_delay_s(self) -> float:
        """Valve delay plus the mean valve lag [s], the 'about 10 ms' of Fig. 4."""
        return self.timing.valve_delay_s + sum(v.lag_s for v in self.valves) / 4.0

    def with_changes(self, **sections: dict[str, Any]) -> PlantConfig:
        """A copy with fields of sections changed, e.g. ``with_changes(geometry={"mass_kg": 12})``."""
        kw: dict[str, Any] = {}
        for name, changes in sections.items():
            current = getattr(self, name)
            kw[name] = replace(current, **changes)
        return replace(self, **kw)

    def validate(self, source: str = "plant configuration", warn: bool = False) -> PlantConfig:
        """Raise :class:`InputError` on physically impossible or implausible values; return self.

        Parameters
        ----------
        source : str
            File (or description) named in the message.
        warn : bool
            Also issue a :class:`~pneuid.plausibility.PlausibilityWarning` per borderline value.
        """
        c, g, t, s, st = self.conditions, self.geometry, self.timing, self.sensors, self.structure
        checks = [
            ("conditions.paper_pressures_are", c.paper_pressures_are in ("gauge", "absolute"),
             "must be 'gauge' or 'absolute'"),
            ("conditions.p_ambient_Pa", c.p_ambient_Pa > 0, "must be positive"),
            ("conditions.paper_supply_Pa", self.p_supply > self.p_set > self.p_ambient,
             "needs supply > set > ambient (absolute)"),
            ("conditions.temperature_K", c.temperature_K > 0, "must be positive"),
            ("conditions.polytropic_n", 1.0 <= c.polytropic_n <= 1.4, "must lie in [1, 1.4]"),
            ("geometry.bore_m", g.bore_m > g.rod_m >= 0, "bore must exceed the rod diameter"),
            ("geometry.stroke_m", g.stroke_m > 0, "must be positive"),
            ("geometry.dead_volume_m3", g.dead_volume_m3 > 0, "must be positive"),
            ("geometry.mass_kg", g.mass_kg > 0, "must be positive"),
            ("structure.piston_fraction", 0 < self.structure.piston_fraction < 1, "must lie in (0, 1)"),
            ("structure.mode_Hz", self.structure.mode_Hz > 0, "must be positive"),
            ("timing.ts_s", t.ts_s > 0, "must be positive"),
            ("timing.substeps", 1 <= t.substeps <= 1000, "must be a whole number in 1..1000"),
            ("timing.valve_delay_s", t.valve_delay_s >= 0, "must not be negative"),
            ("timing.laminar_ratio", 0.9 < t.laminar_ratio < 1.0, "must lie in (0.9, 1)"),
            ("structure.viscous_N_s_m", st.viscous_N_s_m >= 0, "must not be negative"),
            ("structure.mode_zeta", 0 <= st.mode_zeta < 1, "must lie in [0, 1)"),
            ("structure.stop_stiffness_N_m", st.stop_stiffness_N_m > 0, "must be positive"),
            ("structure.stop_damping_N_s_m", st.stop_damping_N_s_m >= 0, "must not be negative"),
            ("sensors.pressure_noise_Pa", s.pressure_noise_Pa >= 0, "must not be negative (an rms value)"),
            ("sensors.pressure_lag_s", s.pressure_lag_s >= 0, "must not be negative"),
            ("sensors.encoder_resolution_m", s.encoder_resolution_m > 0, "must be positive"),
            ("sensors.encoder_noise_m", s.encoder_noise_m >= 0, "must not be negative (an rms value)"),
        ]
        for i, v in enumerate(self.valves):
            checks += [
                (f"valves[{i}].c_max_m3_s_Pa", v.c_max_m3_s_Pa > 0, "must be positive"),
                (f"valves[{i}].u_sat_V", v.u_sat_V > v.u_crack_V >= 0, "needs u_sat > u_crack >= 0"),
                (f"valves[{i}].progressivity", 0 <= v.progressivity < 1, "must lie in [0, 1)"),
                (f"valves[{i}].b0", 0 < v.b0 - v.b1 and v.b0 < 1, "critical ratio b must stay in (0, 1)"),
                (f"valves[{i}].lag_s", v.lag_s > 0, "must be positive"),
            ]
        checks += [
            ("geometry.rod_side", g.rod_side in ("both", "chamber2"), "must be 'both' or 'chamber2'"),
            ("geometry.dead_volume2_m3", g.dead_volume2_m3 >= 0, "must not be negative (0: as dead_volume_m3)"),
            ("sensors.pressure_quantization_Pa", 0 <= s.pressure_quantization_Pa <= 1e4,
             "must lie in [0, 1e4] Pa (0: none)"),
        ]
        for i, v in enumerate(self.valves):
            checks += [
                (f"valves[{i}].hysteresis_V", 0 <= v.hysteresis_V <= 5, "must lie in [0, 5] V"),
                (f"valves[{i}].spool_Hz", v.spool_Hz >= 0, "must not be negative (0: the first-order lag)"),
                # RK4 on the spool's λ = ω·(−ζ ± j√(1 − ζ²)) stays stable for ω·h below about 2.5.
                (f"valves[{i}].spool_Hz", 2 * math.pi * v.spool_Hz * self.h_s <= 2.5,
                 f"must be at most {2.5 / (2 * math.pi * self.h_s):.0f} Hz at the integration step "
                 f"h = {self.h_s:g} s (RK4 stability)"),
                (f"valves[{i}].spool_zeta", 0 < v.spool_zeta <= 2, "must lie in (0, 2]"),
                (f"valves[{i}].spool_Hz", not (v.spool_Hz > 0 and self.valve_model is not None),
                 "cannot be given with [valve_model] (the fitted valve model brings its own lag)"),
            ]
        fr = self.friction
        checks += [
            ("friction.model", fr.model in FRICTION_MODELS, f"must be one of {', '.join(FRICTION_MODELS)}"),
            ("friction.coulomb_N", 0 <= fr.coulomb_N <= 1e4, "must lie in [0, 1e4] N (0: no friction)"),
            ("friction.stiction_N", fr.stiction_N == 0 or fr.stiction_N >= fr.coulomb_N,
             "must be at least coulomb_N (or 0: equal to it)"),
            ("friction.stiction_N", fr.stiction_N <= 1e4, "must be at most 1e4 N"),
            ("friction.coulomb_N", fr.coulomb_N > 0 or fr.stiction_N == 0,
             "must be positive when stiction_N is given (coulomb_N = 0 switches friction off)"),
            ("friction.stribeck_velocity_m_s", fr.stribeck_velocity_m_s > 0, "must be positive"),
            ("friction.bristle_stiffness_N_m", fr.bristle_stiffness_N_m >= 0, "must not be negative (0: default)"),
            ("friction.bristle_damping_N_s_m", fr.bristle_damping_N_s_m >= 0, "must not be negative (0: default)"),
            ("friction.smoothing_velocity_m_s", fr.smoothing_velocity_m_s > 0, "must be positive"),
        ]
        if fr.enabled and fr.model == "lugre":
            # The bristle rate's eigenvalue −σ0·|v|/g(v) is largest at g = F_c: keep it in RK4's region.
            stiff = fr.sigma0 * FRICTION_CHECK_SPEED_M_S / fr.coulomb_N * self.h_s
            checks.append(("friction.bristle_stiffness_N_m", stiff <= RK4_STABILITY,
                           f"σ0 = {fr.sigma0:g} N/m is too stiff for F_c = {fr.coulomb_N:g} N at the step "
                           f"h = {self.h_s:g} s (σ0·h·{FRICTION_CHECK_SPEED_M_S:g} m/s / F_c = {stiff:.3g} > "
                           f"{RK4_STABILITY}); lower it or raise timing.substeps"))
        if fr.enabled and fr.model == "stribeck" and g.mass_kg > 0 and 0 < st.piston_fraction < 1:
            m_f = g.mass_kg * (st.piston_fraction if st.mode_enabled else 1.0)
            stiff = fr.breakaway_N / fr.smoothing_velocity_m_s / m_f * self.h_s
            checks.append(("friction.smoothing_velocity_m_s", stiff <= RK4_STABILITY,
                           f"{fr.smoothing_velocity_m_s:g} m/s makes the smoothed sign too steep for the step "
                           f"h = {self.h_s:g} s (F_s·h/(v_ε·m) = {stiff:.3g} > {RK4_STABILITY})"))
        he, lk, sp = self.heat, self.leakage, self.supply
        checks += [
            ("heat.h_W_m2_K", 0 <= he.h_W_m2_K <= 1e4, "must lie in [0, 1e4] W/(m²·K) (0: no heat exchange)"),
            ("heat.gamma", 1.0 < he.gamma <= 1.7, "must lie in (1, 1.7]"),
            ("leakage.piston_kg_s_Pa", 0 <= lk.piston_kg_s_Pa <= 1e-6, "must lie in [0, 1e-6] kg/(s·Pa)"),
            ("leakage.ambient_kg_s_Pa", 0 <= lk.ambient_kg_s_Pa <= 1e-6, "must lie in [0, 1e-6] kg/(s·Pa)"),
            ("supply.volume_m3", 0 <= sp.volume_m3 <= 1.0, "must lie in [0, 1] m³ (0: a fixed supply)"),
            ("supply.line_kg_s_Pa", 0 < sp.line_kg_s_Pa <= 1e-3, "must lie in (0, 1e-3] kg/(s·Pa)"),
            ("supply.volume_m3", not (sp.enabled and self.valve_model is not None),
             "cannot droop the supply of a fitted [valve_model] (its maps know only the supply they were fitted at)"),
        ]
        if sp.enabled:
            # The supply volume's rate −G_s·R·T/V_s must stay inside RK4's region.
            rate = sp.line_kg_s_Pa * R_AIR * c.temperature_K / sp.volume_m3 * self.h_s
            checks.append(("supply.volume_m3", rate <= RK4_STABILITY,
                           f"is too small for the line conductance at the step h = {self.h_s:g} s "
                           f"(G_s·R·T·h/V_s = {rate:.3g} > {RK4_STABILITY})"))
        for key, ok, problem in checks:
            if not ok:
                raise InputError(source, key, problem)
        plausibility.report(plausibility.plant_findings(self), source, self.accept, warn=warn)
        return self

    @property
    def h_s(self) -> float:
        """Integration step h = T_s / substeps [s] of the plant's RK4."""
        return self.timing.ts_s / max(self.timing.substeps, 1)  # (substeps < 1 is refused by validate)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (the TOML layout).

        The options of docs/design.md §4.7 appear only where they differ from their defaults, so
        a plant without them is written as before.
        """
        d = {name: dataclasses.asdict(getattr(self, name))
             for name in ("conditions", "geometry", "structure", "sensors", "timing")}
        d["valves"] = [_without_defaults(v, Valve(), OPTION_KEYS["valves"]) for v in self.valves]
        for name in ("geometry", "sensors"):
            d[name] = _without_defaults(getattr(self, name), type(getattr(self, name))(), OPTION_KEYS[name])
        d["sensors"]["pressure_bias_Pa"] = list(self.sensors.pressure_bias_Pa)
        d = {k: d[k] for k in ("conditions", "geometry", "structure", "valves", "sensors", "timing")}
        for name in ("friction", "heat", "leakage", "supply"):
            value = getattr(self, name)
            if value != type(value)():
                d[name] = dataclasses.asdict(value)
        if self.valve_model is not None:
            d["valve_model"] = {"file": self.valve_model.file, "sha256": self.valve_model.sha256}
        if self.accept:
            d[plausibility.ACCEPT_TABLE] = {"accept": list(self.accept)}
        return d

    def save(self, path: str | Path) -> Path:
        """Write the configuration as TOML, atomically (a valve model's path is rewritten relative to ``path``)."""
        d = self.to_dict()
        vm = self.valve_model
        if vm is not None and vm.path:
            d["valve_model"]["file"] = Path(os.path.relpath(vm.path, Path(path).resolve().parent)).as_posix()
        return write_toml(path, d)


OPTION_KEYS = {"valves": ("hysteresis_V", "spool_Hz", "spool_zeta"), "geometry": ("rod_side", "dead_volume2_m3"),
               "sensors": ("pressure_quantization_Pa",)}
"""Keys of the existing tables that belong to the options of docs/design.md §4.7 (written only when set)."""


def _without_defaults(value: Any, default: Any, optional: tuple[str, ...]) -> dict[str, Any]:
    """``asdict(value)`` without the ``optional`` keys that equal ``default``'s."""
    d = dataclasses.asdict(value)
    for k in optional:
        if d[k] == getattr(default, k):
            del d[k]
    return d


def _valve_model_ref(value: Any, source: str, base_dir: Path) -> ValveModelRef:
    """The ``[valve_model]`` table: the file exists, its checksum matches, and its delay and lag are read."""
    t = tables.table(value, source, "valve_model")
    tables.check_keys(t, ("file", "sha256"), source, "valve_model")
    name = tables.take(t, "file", source, "valve_model", tables.string, non_empty=True)
    digest = tables.take(t, "sha256", source, "valve_model", tables.string, non_empty=True).strip().lower()
    path = Path(name) if Path(name).is_absolute() else base_dir / name
    if not path.is_file():
        raise InputError(source, "valve_model.file", f"valve model {path} not found")
    actual = file_sha256(path)
    if actual != digest:
        raise InputError(source, "valve_model.sha256",
                         f"does not match the valve model {path} (its sha256 is {actual}): the file changed")
    try:
        delay = json.loads(path.read_text(encoding="utf-8"))["delay"]
        tau, lag = float(delay["transport_s"]), float(delay["lag_s"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise InputError(path, "delay", f"valve model without a readable delay ({exc})") from None
    if not (math.isfinite(tau) and math.isfinite(lag) and tau >= 0 and lag >= 0):
        raise InputError(path, "delay", "transport_s and lag_s must be finite and not negative")
    return ValveModelRef(name, digest, str(path.resolve()), tau, lag)


def with_valve_model(cfg: PlantConfig, ref: ValveModelRef) -> PlantConfig:
    """``cfg`` following the valve model ``ref``: its transport delay in ``timing.valve_delay_s`` and its lag
    in every valve's ``lag_s`` (a model without a lag gets one integration step, a lag the plant resolves as none)."""
    lag = ref.lag_s if ref.lag_s > 0 else cfg.h_s
    valves = tuple(replace(v, lag_s=lag) for v in cfg.valves)
    ref = replace(ref, c_max_ref=tuple(v.c_max_m3_s_Pa for v in cfg.valves))
    return replace(cfg.with_changes(timing={"valve_delay_s": ref.transport_delay_s}), valves=valves,
                   valve_model=ref)


def plant_from_dict(data: dict[str, Any], source: str = "plant configuration", warn: bool = True,
                    base_dir: str | Path | None = None) -> PlantConfig:
    """Build a :class:`PlantConfig` from a nested dict (missing keys take the defaults).

    Parameters
    ----------
    data : dict
        The TOML layout: tables ``conditions``, ``geometry``, ``structure``, ``sensors``, ``timing``,
        the array ``valves`` of 4 tables, the options ``friction``, ``heat``, ``leakage``,
        ``supply``, ``valve_model`` (docs/design.md §4.7), and optionally ``plausibility``
        (``accept = [...]``).
    source : str
        File named in messages.
    warn : bool
        Issue a :class:`~pneuid.plausibility.PlausibilityWarning` per borderline value.
    base_dir : str or Path, optional
        Folder a relative ``[valve_model] file`` is read from (default: the working directory).

    Raises
    ------
    InputError
        One line naming the file, the key and the problem (unknown or mistyped key, impossible or
        implausible value with its likely unit slip).
    """
    tables.document(data, source)
    sections = {"conditions": Conditions, "geometry": Geometry, "structure": Structure,
                "sensors": Sensors, "timing": Timing, "friction": Friction, "heat": Heat, "leakage": Leakage,
                "supply": Supply}
    tables.check_keys(data, [*sections, "valves", "valve_model", plausibility.ACCEPT_TABLE], source, "",
                      what="section")
    kw: dict[str, Any] = {}
    ref = None
    for key, value in data.items():
        if key == "valve_model":
            ref = _valve_model_ref(value, source, Path(base_dir) if base_dir is not None else Path.cwd())
        elif key == "valves":
            if not isinstance(value, list) or len(value) != 4:
                raise InputError(source, "valves", "must be a list of 4 tables (u1_in, u1_out, u2_in, u2_out)")
            # Keys not given keep this valve's own default, not the generic one.
            kw["valves"] = tuple(tables.build(Valve, v, source, f"valves[{i}]", base)
                                 for i, (v, base) in enumerate(zip(value, _default_valves())))
        elif key in sections:
            kw[key] = tables.build(sections[key], value, source, key)
        else:
            kw["accept"] = plausibility.parse_accept(value, source, plausibility.PLANT_KEYS, key)
    cfg = PlantConfig(**kw)
    if ref is not None:
        cfg = with_valve_model(cfg, ref)
    return cfg.validate(source, warn=warn)


def load_plant(path: str | Path | None = None) -> PlantConfig:
    """Read a plant configuration TOML; ``None`` gives the defaults.

    A ``[valve_model] file`` is read relative to the plant file's folder.
    """
    if path is None:
        return PlantConfig().validate()
    return plant_from_dict(read_toml(path), str(path), base_dir=Path(path).parent)  # warns about borderline values
