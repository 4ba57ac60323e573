"""Plant configuration: every physical parameter of the simulation plant, in SI units.

The defaults are the consistent set of docs/design.md §4.6. A configuration round-trips through TOML
(:func:`load_plant`, :meth:`PlantConfig.save`); unknown or mistyped keys, and values no pneumatic
stage can have (:mod:`pneuid.plausibility`), are rejected with one clear line naming the file and
the key. An intended oddity is stated in the file: ``[plausibility] accept = ["mass_kg"]``.
"""

from __future__ import annotations

import dataclasses
import math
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

    @property
    def area_m2(self) -> float:
        """Piston area A [m²]."""
        return math.pi / 4.0 * (self.bore_m**2 - self.rod_m**2)

    def volumes(self, x: Any) -> tuple[Any, Any]:
        """Chamber volumes (V1, V2) [m³] at piston position x [m] (x = 0 mid-stroke)."""
        a, half = self.area_m2, self.stroke_m / 2.0
        return self.dead_volume_m3 + a * (half + x), self.dead_volume_m3 + a * (half - x)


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
        """A [m²]."""
        return self.geometry.area_m2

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
        for key, ok, problem in checks:
            if not ok:
                raise InputError(source, key, problem)
        plausibility.report(plausibility.plant_findings(self), source, self.accept, warn=warn)
        return self

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict (the TOML layout)."""
        d = dataclasses.asdict(self)
        d["valves"] = [dataclasses.asdict(v) for v in self.valves]
        d["sensors"]["pressure_bias_Pa"] = list(self.sensors.pressure_bias_Pa)
        del d["accept"]
        if self.accept:
            d[plausibility.ACCEPT_TABLE] = {"accept": list(self.accept)}
        return d

    def save(self, path: str | Path) -> Path:
        """Write the configuration as TOML, atomically."""
        return write_toml(path, self.to_dict())


def plant_from_dict(data: dict[str, Any], source: str = "plant configuration", warn: bool = True) -> PlantConfig:
    """Build a :class:`PlantConfig` from a nested dict (missing keys take the defaults).

    Parameters
    ----------
    data : dict
        The TOML layout: tables ``conditions``, ``geometry``, ``structure``, ``sensors``, ``timing``,
        the array ``valves`` of 4 tables, and optionally ``plausibility`` (``accept = [...]``).
    source : str
        File named in messages.
    warn : bool
        Issue a :class:`~pneuid.plausibility.PlausibilityWarning` per borderline value.

    Raises
    ------
    InputError
        One line naming the file, the key and the problem (unknown or mistyped key, impossible or
        implausible value with its likely unit slip).
    """
    tables.document(data, source)
    sections = {"conditions": Conditions, "geometry": Geometry, "structure": Structure,
                "sensors": Sensors, "timing": Timing}
    tables.check_keys(data, [*sections, "valves", plausibility.ACCEPT_TABLE], source, "", what="section")
    kw: dict[str, Any] = {}
    for key, value in data.items():
        if key == "valves":
            if not isinstance(value, list) or len(value) != 4:
                raise InputError(source, "valves", "must be a list of 4 tables (u1_in, u1_out, u2_in, u2_out)")
            # Keys not given keep this valve's own default, not the generic one.
            kw["valves"] = tuple(tables.build(Valve, v, source, f"valves[{i}]", base)
                                 for i, (v, base) in enumerate(zip(value, _default_valves())))
        elif key in sections:
            kw[key] = tables.build(sections[key], value, source, key)
        else:
            kw["accept"] = plausibility.parse_accept(value, source, plausibility.PLANT_KEYS, key)
    return PlantConfig(**kw).validate(source, warn=warn)


def load_plant(path: str | Path | None = None) -> PlantConfig:
    """Read a plant configuration TOML; ``None`` gives the defaults."""
    if path is None:
        return PlantConfig().validate()
    return plant_from_dict(read_toml(path), str(path))  # warns about borderline values
