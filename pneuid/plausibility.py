"""Physical plausibility of every number pneuid reads: one table of ranges, one way to report.

A pneumatic scan stage has numbers that can only lie in narrow bands: a piston area of square
centimetres, a supply of a few bar, an ambient pressure near 1 atm, valve delays of milliseconds.
A value far outside its band is almost always a unit slip (cm² written as m², ms as s, hPa as Pa),
and a fit or a tuning on it "succeeds" with nonsense. This module holds those bands
(:data:`RANGES`) and the checks that use them, for the run sidecars, the logged columns, the plant
configuration, the valve model and the tuning spec; the loaders call them.

Two levels:

* **error** — outside the *hard* range (no cylinder or valve of this kind has such a value): the
  loader raises one :class:`~pneuid.errors.InputError` line naming the file, the key, the value,
  the range and the likely unit slip;
* **warning** — inside the hard range but outside the *typical* one: a
  :class:`PlausibilityWarning` (a ``UserWarning``) is issued, printed on the command line as one
  ``warning: <file>: <key>: <problem>`` line on stderr.

An intended oddity is stated in the file itself: ``[plausibility] accept = ["area_m2"]`` in a TOML
file (``"plausibility": {"accept": [...]}`` in a valve-model JSON) skips the range and consistency
checks of the named keys. A name matches the bare key (``lag_s`` matches every valve's lag) or
the full field (``valves[2].lag_s``). Names that no check uses are refused, so a misspelt name
does not silently accept nothing.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneuid.errors import InputError

__all__ = [
    "ACCEPT_TABLE",
    "Finding",
    "PlausibilityWarning",
    "RANGES",
    "Range",
    "check_value",
    "parse_accept",
    "report",
]

ACCEPT_TABLE = "plausibility"
"""Name of the table (TOML) or object (JSON) whose ``accept`` list names the intended oddities."""


class PlausibilityWarning(UserWarning):
    """A value inside what is physically possible but outside what is usual (a likely slip)."""


@dataclass(frozen=True)
class Range:
    """The band a physical quantity can have, and the unit slips that would explain a value outside it.

    Parameters
    ----------
    what : str
        The quantity, as the message names it ("a cylinder's piston area").
    unit : str
        Its SI unit as printed ("m²").
    hard : (float, float)
        Outside ``[lo, hi]`` the value is refused.
    typical : (float, float)
        Outside ``[lo, hi]`` (but inside ``hard``) the value is warned about.
    slips : tuple of (str, callable)
        Unit slips tried in this order: the name of the unit the value may have been written in and
        the map from that unit to SI. The first slip that maps the value into ``typical`` is named.
    """

    what: str
    unit: str
    hard: tuple[float, float]
    typical: tuple[float, float]
    slips: tuple[tuple[str, Callable[[float], float]], ...] = ()

    def slip(self, value: float) -> str:
        """A hint naming the unit the value was likely written in, or ``""``."""
        for name, to_si in self.slips:
            si = to_si(value)
            if self.typical[0] <= si <= self.typical[1]:
                return f"; {value:g} looks like {name} ({si:.4g} {self.unit})"
        return ""


def _scale(f: float) -> Callable[[float], float]:
    return lambda v: v * f


_PRESSURE_SLIPS = (("bar", _scale(1e5)), ("psi", _scale(6894.757)), ("kPa", _scale(1e3)),
                   ("hPa (mbar)", _scale(1e2)), ("MPa", _scale(1e6)))
_TIME_SLIPS = (("ms", _scale(1e-3)), ("µs", _scale(1e-6)))

# The bands: hard = what any pneumatic cylinder, proportional valve and lab can have; typical = what a
# precision scan stage of this kind has (bores of a few mm to 16 cm, supplies of 1.5–16 bar abs, valve
# delays and lags of milliseconds). Every band is wide enough that the bundled logs and the default
# plant sit well inside its typical part.
RANGES: dict[str, Range] = {
    "area_m2": Range("a cylinder's piston area", "m²", (1e-6, 1e-1), (1e-5, 2e-2),
                     (("cm²", _scale(1e-4)), ("mm²", _scale(1e-6)))),
    "bore_m": Range("a cylinder's bore", "m", (1e-3, 0.4), (4e-3, 0.2),
                    (("mm", _scale(1e-3)), ("cm", _scale(1e-2)))),
    "rod_m": Range("a piston rod's diameter", "m", (0.0, 0.3), (0.0, 0.1),
                   (("mm", _scale(1e-3)), ("cm", _scale(1e-2)))),
    "stroke_m": Range("a cylinder's stroke", "m", (1e-3, 6.0), (5e-3, 2.0),
                      (("mm", _scale(1e-3)), ("cm", _scale(1e-2)))),
    "dead_volume_m3": Range("a chamber's dead volume", "m³", (1e-9, 1e-2), (1e-8, 1e-3),
                            (("cm³ (ml)", _scale(1e-6)), ("mm³", _scale(1e-9)), ("litres", _scale(1e-3)))),
    "mass_kg": Range("the moving mass of a pneumatic stage", "kg", (1e-3, 5e3), (1e-2, 1e3),
                     (("g", _scale(1e-3)),)),
    "p_ambient_Pa": Range("ambient pressure (sea level to 9 km)", "Pa abs", (3e4, 1.2e5), (7e4, 1.1e5),
                          _PRESSURE_SLIPS),
    "p_supply_Pa": Range("a pneumatic supply pressure", "Pa abs", (3e4, 2.6e6), (1.5e5, 1.7e6), _PRESSURE_SLIPS),
    "paper_supply_Pa": Range("a pneumatic supply pressure", "Pa", (1e4, 2.6e6), (5e4, 1.7e6), _PRESSURE_SLIPS),
    "paper_set_Pa": Range("a chamber set pressure", "Pa", (1e3, 2.6e6), (2e4, 1.7e6), _PRESSURE_SLIPS),
    "temperature_K": Range("the supply air temperature", "K", (200.0, 400.0), (263.15, 333.15),
                           (("degrees Celsius", lambda v: v + 273.15),)),
    "time_step_s": Range("the sample step of a valve log (the valves act within milliseconds)", "s",
                         (1e-7, 0.02), (1e-5, 2e-3), _TIME_SLIPS),
    "ts_s": Range("a pressure controller's sample time (the valves act within milliseconds)", "s",
                  (1e-5, 0.02), (1e-4, 5e-3), _TIME_SLIPS),
    "delay_s": Range("a proportional valve's delay", "s", (0.0, 0.5), (0.0, 0.05), _TIME_SLIPS),
    "lag_s": Range("a proportional valve's lag", "s", (0.0, 0.2), (0.0, 0.02), _TIME_SLIPS),
    "sensor_lag_s": Range("a pressure sensor's lag", "s", (0.0, 0.1), (0.0, 0.01), _TIME_SLIPS),
    "c_max_m3_s_Pa": Range("a proportional valve's sonic conductance", "m³/(s·Pa)", (1e-12, 1e-5), (1e-11, 1e-6),
                           (("dm³/(s·bar)", _scale(1e-8)), ("l/(min·bar)", _scale(1e-3 / 60 / 1e5)))),
    "command_V": Range("a valve command voltage", "V", (0.0, 12.0), (0.0, 10.5), (("mV", _scale(1e-3)),)),
    "pressure_noise_Pa": Range("a pressure sensor's noise", "Pa rms", (0.0, 5e4), (0.0, 5e3), ()),
    "pressure_bias_Pa": Range("a pressure sensor's bias", "Pa", (-2e4, 2e4), (-5e3, 5e3), ()),
    "encoder_resolution_m": Range("an encoder's resolution", "m", (1e-10, 1e-3), (1e-9, 1e-4),
                                  (("µm", _scale(1e-6)), ("nm", _scale(1e-9)), ("mm", _scale(1e-3)))),
    "encoder_noise_m": Range("an encoder's noise", "m rms", (0.0, 1e-3), (0.0, 1e-4), (("µm", _scale(1e-6)),)),
    "mode_Hz": Range("a stage's structural mode", "Hz", (1e-1, 1e4), (5.0, 2e3), ()),
    "flow_kg_s": Range("the largest mass flow of a proportional valve", "kg/s", (0.0, 10.0), (0.0, 0.5),
                       (("g/s", _scale(1e-3)),)),
    "park_margin_V": Range("the margin below cracking of a parked valve", "V", (0.0, 3.0), (0.0, 1.0),
                           (("mV", _scale(1e-3)),)),
    "msp_K": Range("a modified Smith predictor gain K", "", (0.0, 10.0), (0.0, 2.0), ()),
    "eps_rad_s": Range("a modified Smith predictor high-pass cut-off ε", "rad/s", (0.0, 1e4), (0.1, 300.0), ()),
}


@dataclass(frozen=True)
class Finding:
    """One plausibility problem.

    Parameters
    ----------
    level : str
        ``"error"`` or ``"warning"``.
    key : str
        The name an ``accept`` list uses for it (``area_m2``, ``p1_Pa``, ``time_s``, ``lag_s`` …).
    field : str
        Where in the file (``[geometry].area_m2``, ``valves[2].lag_s``, ``column p1_Pa`` …).
    problem : str
        What is wrong and the likely slip.
    """

    level: str
    key: str
    field: str
    problem: str


def check_value(kind: str, value: float, field: str, key: str | None = None) -> Finding | None:
    """Check one value against its band in :data:`RANGES`.

    Parameters
    ----------
    kind : str
        Key of :data:`RANGES`.
    value : float
        The value, in the SI unit of the band.
    field : str
        Where it is, for the message.
    key : str, optional
        The accept name (default: the last part of ``field``).

    Returns
    -------
    Finding or None
        An error outside the hard band, a warning outside the typical band, else ``None``.
    """
    r = RANGES[kind]
    key = key or _bare(field)
    unit = f" {r.unit}" if r.unit else ""
    lo, hi = r.hard
    if not lo <= value <= hi:
        return Finding("error", key, field, f"{value:g} is implausible: {r.what} is {lo:g}..{hi:g}{unit}"
                                            f"{r.slip(value)}")
    lo, hi = r.typical
    if not lo <= value <= hi:
        return Finding("warning", key, field, f"{value:g} is unusual: {r.what} is typically {lo:g}..{hi:g}{unit}"
                                              f"{r.slip(value)}; if it is meant, add {key!r} to "
                                              f"[{ACCEPT_TABLE}] accept")
    return None


def _bare(field: str) -> str:
    """``[geometry].area_m2`` → ``area_m2``; ``valves[2].lag_s`` → ``lag_s``; ``column p1_Pa`` → ``p1_Pa``."""
    tail = field.rsplit(".", 1)[-1].rsplit(" ", 1)[-1]
    return tail.split("[", 1)[0] if not tail.startswith("[") else tail


def parse_accept(raw: Any, source: str | Path, known: Iterable[str], where: str = f"[{ACCEPT_TABLE}]") -> tuple[str, ...]:
    """Read the ``accept`` list of a ``[plausibility]`` table.

    Parameters
    ----------
    raw : Any
        The parsed table (``None`` when the file has none).
    source : str or Path
        File named in errors.
    known : iterable of str
        Names a check of this kind of file can use (bare keys or full fields).
    where : str
        The table's name in messages.

    Returns
    -------
    tuple of str

    Raises
    ------
    InputError
        The table is not a table, has another key, ``accept`` is not a list of strings, or names
        a key no check uses.
    """
    if raw is None:
        return ()
    if not isinstance(raw, Mapping):
        raise InputError(source, where, f"must be a table with one key accept = [...], got {type(raw).__name__}")
    extra = [k for k in raw if k != "accept"]
    if extra:
        raise InputError(source, f"{where}.{extra[0]}", "unknown key (the table has one key: accept)")
    acc = raw.get("accept", [])
    if not isinstance(acc, list) or not all(isinstance(a, str) for a in acc):
        raise InputError(source, f"{where}.accept", f"must be a list of key names (strings), got {acc!r}")
    known = set(known)
    for a in acc:
        if a not in known and _bare(a) not in known:
            raise InputError(source, f"{where}.accept", f"{a!r} names no plausibility check "
                                                        f"(known: {', '.join(sorted(known))})")
    return tuple(acc)


def is_accepted(finding: Finding, accept: Sequence[str]) -> bool:
    """True if ``accept`` names the finding's key or its field."""
    return finding.key in accept or finding.field in accept


def report(findings: Iterable[Finding | None], source: str | Path, accept: Sequence[str] = (),
           warn: bool = True) -> None:
    """Raise the first error and warn about the warnings that ``accept`` does not name.

    Parameters
    ----------
    findings : iterable of Finding or None
        ``None`` entries (checks that passed) are skipped.
    source : str or Path
        File named in the error or warning.
    accept : sequence of str
        Keys or fields stated in the file as intended.
    warn : bool
        Issue :class:`PlausibilityWarning` for the warnings (``False``: errors only).

    Raises
    ------
    InputError
        For the first error-level finding not accepted.
    """
    kept = [f for f in findings if f is not None and not is_accepted(f, accept)]
    for f in kept:
        if f.level == "error":
            raise InputError(source, f.field, f.problem)
    if warn:
        for f in kept:
            warnings.warn(f"{source}: {f.field}: {f.problem}", PlausibilityWarning, stacklevel=3)


def errors_only(findings: Iterable[Finding | None], accept: Sequence[str] = ()) -> list[Finding]:
    """The error-level findings that ``accept`` does not name."""
    return [f for f in findings if f is not None and f.level == "error" and not is_accepted(f, accept)]


# -- command-line display ------------------------------------------------------------------------------
# The command line prints its warnings as one "warning: ..." line (as `pneuid tune` does); a
# PlausibilityWarning shown through Python's default format would carry a file position and a
# source line of pneuid's own code, which tell a user nothing. Only the format of this category
# changes (not how warnings are shown or recorded), so warning filters and test recorders work as usual.
_format_default = warnings.formatwarning


def _format(message: Any, category: type[Warning], filename: str, lineno: int, line: str | None = None) -> str:
    if isinstance(category, type) and issubclass(category, PlausibilityWarning):
        return f"warning: {message}\n"
    return _format_default(message, category, filename, lineno, line)


if getattr(warnings.formatwarning, "__module__", None) != __name__:
    warnings.formatwarning = _format


# -- the checks of each kind of file -------------------------------------------------------------------
SIDECAR_KEYS: dict[str, str] = {
    "p_supply_Pa": "[conditions].p_supply_Pa",
    "p_ambient_Pa": "[conditions].p_ambient_Pa",
    "temperature_K": "[conditions].temperature_K",
    "area_m2": "[geometry].area_m2",
    "stroke_m": "[geometry].stroke_m",
    "dead_volume_m3": "[geometry].dead_volume_m3",
}
"""Sidecar keys with a band, and their field in messages."""

RUN_KEYS = ("time_s", "p1_Pa", "p2_Pa")
"""Accept names of the checks across a run's columns (time step; chamber pressures against supply and ambient)."""

BLOCKED_ABOVE_SUPPLY = 0.05
"""A blocked chamber above p_supply by more than this fraction of it is refused: with the piston held it can
only be filled from the supply, so only sensor noise and bias (a few hundred Pa) can put it above."""
FREE_ABOVE_SUPPLY = 0.2
"""The same for a free piston, which can compress a closed chamber a little above the supply."""
BLOCKED_BELOW_AMBIENT = 0.1
"""A blocked chamber below ambient by more than this fraction of it is refused: an exhaust only vents to ambient."""
FREE_BELOW_AMBIENT = 0.3
"""The same for a free piston, whose motion can expand a closed chamber somewhat below ambient."""
NOISE_MARGIN_PA = 5.0e3
"""Above supply or below ambient by more than this (but within the limits above), a warning: beyond sensor noise."""


def sidecar_findings(values: Mapping[str, float | None]) -> list[Finding]:
    """Bands of a run sidecar's conditions and geometry (positive, finite values)."""
    out: list[Finding | None] = [check_value(k, float(values[k]), f, k)  # type: ignore[arg-type]
                                 for k, f in SIDECAR_KEYS.items() if values.get(k) is not None]
    return [f for f in out if f is not None]


def run_findings(arrays: Mapping[str, Any], p_supply: float, p_ambient: float, free: bool,
                 cell: Callable[[int, str], str]) -> list[Finding]:
    """Consistency of a run's columns with each other and with its sidecar.

    Parameters
    ----------
    arrays : mapping of str to ndarray
        The finite columns (``time_s``, ``p1_Pa``, ``p2_Pa`` are used).
    p_supply, p_ambient : float
        Supply and ambient pressure of the sidecar [Pa abs].
    free : bool
        A free-piston run (its motion can compress or expand a closed chamber).
    cell : callable
        ``cell(row, column)`` → field text of a cell (``row`` 0-based).

    Returns
    -------
    list of Finding
        The sample step against the valve dynamics (time in ms?), each chamber against the supply
        (a gauge supply with absolute chambers) and against ambient (a gauge-pressure log).
    """
    import numpy as np

    out: list[Finding] = []
    t = arrays["time_s"]
    if len(t) >= 2:
        dt = float(np.median(np.diff(t)))
        f = check_value("time_step_s", dt, "column time_s", "time_s")
        if f is not None:
            out.append(Finding(f.level, f.key, f.field, f"sample step {f.problem}"))
    above = FREE_ABOVE_SUPPLY if free else BLOCKED_ABOVE_SUPPLY
    below = FREE_BELOW_AMBIENT if free else BLOCKED_BELOW_AMBIENT
    kind = "free-piston" if free else "blocked-piston"
    for col in ("p1_Pa", "p2_Pa"):
        p = arrays[col]
        k = int(np.argmax(p))
        hi = float(p[k])
        if hi > p_supply + NOISE_MARGIN_PA:
            level = "error" if hi > (1 + above) * p_supply else "warning"
            hint = (f"; p_supply_Pa looks like gauge (absolute would be {p_supply + p_ambient:.6g} Pa)"
                    if hi <= (1 + above) * (p_supply + p_ambient) else "; check the unit of the column and of p_supply_Pa")
            out.append(Finding(level, col, cell(k, col),
                               f"chamber pressure {hi:.6g} Pa is {hi - p_supply:.4g} Pa above p_supply_Pa "
                               f"({p_supply:.6g} Pa): beyond sensor noise for a {kind} run{hint}"))
        k = int(np.argmin(p))
        lo = float(p[k])
        if lo < p_ambient - NOISE_MARGIN_PA:
            level = "error" if lo < (1 - below) * p_ambient else "warning"
            out.append(Finding(level, col, cell(k, col),
                               f"chamber pressure {lo:.6g} Pa is {p_ambient - lo:.4g} Pa below p_ambient_Pa "
                               f"({p_ambient:.6g} Pa): an exhaust only vents to ambient; looks like gauge pressure "
                               "(the contract wants absolute Pa)"))
    return out


# -- the plant configuration ---------------------------------------------------------------------------
_PLANT_FIELDS: tuple[tuple[str, str, str], ...] = (
    # (section, key, band)
    ("conditions", "p_ambient_Pa", "p_ambient_Pa"),
    ("conditions", "temperature_K", "temperature_K"),
    ("conditions", "paper_supply_Pa", "paper_supply_Pa"),
    ("conditions", "paper_set_Pa", "paper_set_Pa"),
    ("geometry", "bore_m", "bore_m"),
    ("geometry", "rod_m", "rod_m"),
    ("geometry", "stroke_m", "stroke_m"),
    ("geometry", "dead_volume_m3", "dead_volume_m3"),
    ("geometry", "mass_kg", "mass_kg"),
    ("structure", "mode_Hz", "mode_Hz"),
    ("sensors", "pressure_noise_Pa", "pressure_noise_Pa"),
    ("sensors", "pressure_lag_s", "sensor_lag_s"),
    ("sensors", "encoder_resolution_m", "encoder_resolution_m"),
    ("sensors", "encoder_noise_m", "encoder_noise_m"),
    ("timing", "ts_s", "ts_s"),
    ("timing", "valve_delay_s", "delay_s"),
)
_VALVE_FIELDS: tuple[tuple[str, str], ...] = (
    ("c_max_m3_s_Pa", "c_max_m3_s_Pa"), ("u_crack_V", "command_V"), ("u_sat_V", "command_V"), ("lag_s", "lag_s"),
)
PLANT_KEYS: tuple[str, ...] = (
    *(f"{s}.{k}" for s, k, _ in _PLANT_FIELDS), *(k for _, k, _ in _PLANT_FIELDS), "pressure_bias_Pa",
    "p_supply_Pa", *(k for k, _ in _VALVE_FIELDS), *(f"valves[{i}].{k}" for i in range(4) for k, _ in _VALVE_FIELDS),
)
"""Accept names of the plant checks: ``section.key`` or the bare key (``valves[i].key`` or the bare key for valves)."""


def plant_findings(plant: Any) -> list[Finding]:
    """Bands of every physical parameter of a :class:`~pneuid.config.PlantConfig` and their relations.

    The absolute supply (paper supply, plus ambient when read as gauge) is checked as a supply pressure;
    the controller's sample time against the valve delay (a predictor cannot model a delay shorter than
    a sample); the bias of each pressure sensor.
    """
    out: list[Finding | None] = []
    for sec, key, band in _PLANT_FIELDS:
        out.append(check_value(band, float(getattr(getattr(plant, sec), key)), f"{sec}.{key}", key))
    for i, b in enumerate(plant.sensors.pressure_bias_Pa):
        out.append(check_value("pressure_bias_Pa", float(b), f"sensors.pressure_bias_Pa[{i}]", "pressure_bias_Pa"))
    for i, v in enumerate(plant.valves):
        for key, band in _VALVE_FIELDS:
            out.append(check_value(band, float(getattr(v, key)), f"valves[{i}].{key}", key))
    ps = float(plant.p_supply)
    f = check_value("p_supply_Pa", ps, "conditions.paper_supply_Pa", "p_supply_Pa")
    if f is not None:
        out.append(Finding(f.level, f.key, f.field, f"absolute supply {f.problem}"))
    t = plant.timing
    if t.ts_s > t.valve_delay_s + min(v.lag_s for v in plant.valves) and t.ts_s > 0:
        out.append(Finding("warning", "ts_s", "timing.ts_s",
                           f"{t.ts_s:g} s is longer than the valve delay and lag ({t.valve_delay_s:g} s + lag): "
                           "the controller cannot see the valve dynamics (ms written as s?)"))
    return [x for x in out if x is not None]


# -- the tuning spec -----------------------------------------------------------------------------------
SPEC_KEYS: tuple[str, ...] = ("tau_n_s", "K", "eps_rad_s", "K_bounds", "eps_bounds_rad_s",
                              "pressure.tau_n_s", "pressure.K", "pressure.eps_rad_s", "pressure.K_bounds",
                              "pressure.eps_bounds_rad_s")
"""Accept names of the spec checks."""


def spec_findings(pressure: Any, given: Mapping[str, Any]) -> list[Finding]:
    """Bands of the predictor settings of a spec's pressure targets.

    Parameters
    ----------
    pressure : PressureTargets
        The targets after the file's values were applied to the preset.
    given : mapping
        The file's ``[pressure]`` table: only the values the file sets are checked (the presets are
        pneuid's own).
    """
    out: list[Finding | None] = []
    if "tau_n_s" in given:
        out.append(check_value("delay_s", float(pressure.tau_n_s), "pressure.tau_n_s", "tau_n_s"))
    if "K" in given and pressure.K is not None:
        out += [check_value("msp_K", float(k), "pressure.K", "K") for k in pressure.K]
    if "K_bounds" in given:
        out += [check_value("msp_K", float(k), "pressure.K_bounds", "K_bounds") for k in pressure.K_bounds]
    if "eps_rad_s" in given and pressure.eps_rad_s is not None:
        out.append(check_value("eps_rad_s", float(pressure.eps_rad_s), "pressure.eps_rad_s", "eps_rad_s"))
    if "eps_bounds_rad_s" in given:
        out += [check_value("eps_rad_s", float(e), "pressure.eps_bounds_rad_s", "eps_bounds_rad_s")
                for e in pressure.eps_bounds_rad_s]
    return [x for x in out if x is not None]


# -- the valve model -----------------------------------------------------------------------------------
VALVE_MODEL_KEYS: tuple[str, ...] = (
    "p_supply_Pa", "p_ambient_Pa", "temperature_K", "transport_s", "lag_s", "margin_V", "u_crack_V", "u_sat_V",
    "p_range_Pa", "coefficients_kg_s",
    "conditions.p_supply_Pa", "conditions.p_ambient_Pa", "conditions.temperature_K", "delay.transport_s",
    "delay.lag_s", "park.margin_V",
    *(f"valves[{i}].{k}" for i in range(4) for k in ("u_crack_V", "u_sat_V", "p_range_Pa", "coefficients_kg_s")),
)
"""Accept names of the valve-model checks."""


def valve_model_findings(model: Any) -> list[Finding]:
    """Bands of a :class:`~pneuid.identify.valve_model.ValveModel` and the consistency of its parts.

    The conditions (a supply of 5 Pa is 5 bar), delay and lag (ms written as s), each valve's cracking
    and saturation voltages, its largest flow, and its pressure range against the model's supply and
    ambient (a map identified on pressures in bar, or at another supply).
    """
    out: list[Finding | None] = [
        check_value("p_supply_Pa", float(model.p_supply_Pa), "conditions.p_supply_Pa", "p_supply_Pa"),
        check_value("p_ambient_Pa", float(model.p_ambient_Pa), "conditions.p_ambient_Pa", "p_ambient_Pa"),
        check_value("temperature_K", float(model.temperature_K), "conditions.temperature_K", "temperature_K"),
        check_value("delay_s", float(model.transport_delay_s), "delay.transport_s", "transport_s"),
        check_value("lag_s", float(model.lag_s), "delay.lag_s", "lag_s"),
        check_value("park_margin_V", float(model.park_margin_V), "park.margin_V", "margin_V"),
    ]
    ps, pa = float(model.p_supply_Pa), float(model.p_ambient_Pa)
    if not ps > pa:
        out.append(Finding("error", "p_supply_Pa", "conditions.p_supply_Pa",
                           f"p_supply_Pa ({ps:g} Pa) must exceed p_ambient_Pa ({pa:g} Pa) (gauge supply, absolute "
                           f"{ps + pa:g} Pa?)"))
    for j, v in enumerate(model.valves):
        w = f"valves[{j}]"
        out.append(check_value("command_V", float(v.u_crack_V), f"{w}.u_crack_V", "u_crack_V"))
        out.append(check_value("command_V", float(v.u_sat_V), f"{w}.u_sat_V", "u_sat_V"))
        top = float(max(abs(float(x)) for x in v.coefficients.ravel())) if v.coefficients.size else 0.0
        f = check_value("flow_kg_s", top, f"{w}.coefficients_kg_s", "coefficients_kg_s")
        if f is not None:
            out.append(Finding(f.level, f.key, f.field, f"largest coefficient {f.problem}"))
        lo, hi = float(v.p_lo_Pa), float(v.p_hi_Pa)
        if ps > pa and (lo < 0.5 * pa or hi > 1.5 * ps):
            out.append(Finding("error", "p_range_Pa", f"{w}.p_range_Pa",
                               f"[{lo:g}, {hi:g}] Pa lies outside ambient..supply ({pa:g}..{ps:g} Pa abs): a chamber "
                               "pressure range in another unit (bar, kPa) or gauge, or conditions of another run"))
    return [x for x in out if x is not None]
