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

The data checks (:func:`bench_run_findings`, :func:`free_run_findings`, :func:`fit_set_findings`) look at
what a run's samples show (a sensor that clips, an offset, a free run not at rest, gauge among absolute
runs, a valve never opened, a "blocked" piston that moves, the sample step, a tiled log);
:func:`pneuid.data.check_fit_runs` reports them at the start of ``fit_valve`` and ``fit_stage``.

An intended oddity is stated in the file itself: ``[plausibility] accept = ["area_m2"]`` in a TOML
file (``"plausibility": {"accept": [...]}`` in a valve-model JSON) skips the range and consistency
checks of the named keys. A name matches the bare key (``lag_s`` matches every valve's lag) or
the full field (``valves[2].lag_s``). Names that no check uses are refused, so a misspelt name
does not silently accept nothing.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pneuid.errors import InputError

__all__ = [
    "ACCEPT_TABLE",
    "DATA_KEYS",
    "Finding",
    "PlausibilityWarning",
    "RANGES",
    "Range",
    "bench_run_findings",
    "check_value",
    "fit_set_findings",
    "free_run_findings",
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

DATA_KEYS: tuple[str, ...] = ("saturation", "offset", "rest", "gauge", "valve_open", "blocked_motion",
                              "sample_step", "seams")
"""Accept names of the data checks of a fit (``[plausibility] accept = ["offset"]`` in the sidecar waives one;
see the data checks below)."""

RUN_KEYS = ("time_s", "p1_Pa", "p2_Pa", *DATA_KEYS)
"""Accept names of the checks across a run's columns (time step; chamber pressures against supply and ambient)
and of the data checks."""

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
            hint = (f"; p_supply_Pa looks like gauge (absolute would be {p_supply + p_ambient:.6g} Pa), or the "
                    "sensor reads offset"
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


# -- the data themselves: what the samples of a run can show ------------------------------------------
# The checks above look at units and ranges; these look at what a pneumatic stage's samples can do
# (docs/design.md §3.1): a pressure sensor that clips, one that reads offset, a free run that does not
# start at rest, gauge and absolute logs in one fit, a valve never opened, a "blocked" piston that
# moves, a sample step the fit cannot use, and a log tiled from copies of itself. Each returns
# Findings (key = the accept name below); the fits call :func:`check_fit_runs` (in pneuid.data,
# which loads the runs) before any work.

OPEN_V = 3.0
"""A valve counts as clearly open above this command [V] (cracking is about 1.5 V)."""
CLOSED_V = 1.0
"""... and as closed below this one [V]."""
CRACK_LEVEL_V = 2.0
"""A valve whose command never exceeds this [V] in any run of a valve fit is never seen open: its map,
cracking and saturation voltages are not identifiable (proportional valves crack near 1.5 V)."""
SATURATION_SAMPLES = 10
"""This many consecutive samples exactly at a pressure column's largest (smallest) value, while the
valve that drives it further is open, are a sensor that clips (noise never repeats a value so long)."""
OFFSET_HOLD_S = 0.08
"""A chamber held vented (or on supply) this long [s] is settled: it must read ambient (supply)."""
OFFSET_SETTLE_S = 0.01
OFFSET_SETTLED_PA = 500.0
"""... settled meaning the means of its last two 10 ms differ by less than this [Pa] (a fill still
approaching supply at that rate is within about 1.5 kPa of it)."""
OFFSET_ERROR_PA = 1.0e4
"""A settled chamber off its reference by more than this [Pa] is refused (a sensor bias is typically
below 5 kPa: RANGES["pressure_bias_Pa"]); between NOISE_MARGIN_PA and this, a warning."""
REST_WINDOW_S = 0.02
"""A free run must start at rest: over its first 20 ms (at least 5 samples) the piston ..."""
REST_MOTION_M = 1.0e-5
"""... moves less than this [m] (an encoder's noise is a fraction of a µm) ..."""
REST_PRESSURE_PA = 1.0e4
"""... and neither chamber's pressure changes by more than this [Pa] (the fit starts its pressures,
position and velocity from rest there)."""
MOTION_WINDOW_S = 0.01
"""Blocked-motion check: the pressure change of a chamber over this window [s] ..."""
MOTION_HISTORY_S = 0.025
"""... whose supply valve has been open (above CRACK_LEVEL_V) and exhaust closed (or the reverse) for this
long before and throughout (longer than the valves' delay and lag, about 10 ms, so the valve state is what
the chamber sees; a valve with a much longer delay needs 'blocked_motion' accepted) ..."""
MOTION_PA = 3.0e3
"""... must not go the wrong way by more than this [Pa]: a held piston's chamber can only fill through an
open supply valve and empty through an open exhaust; against that, its volume changes."""
MOTION_EVENTS = 2
"""This many separate wrong-way changes are refused (one could be a glitch)."""
VALVE_STEP_MAX_S = 2.0e-3
"""Largest sample step [s] of a valve fit: the valves' delay and lag (about 10 ms) need five samples or more."""
STAGE_STEP_FACTOR = 4.0
"""A stage fit refuses runs sampled more than this many times slower than the controller's T_s ..."""
STAGE_STEP_FAST = 50.0
"""... and warns about runs sampled this many times faster (every sample is integrated: slow, no gain)."""
SEAM_ROWS = 20
"""A repeat offset shared by at least this many changing rows is one seam of a tiled log."""
GAUGE_SHIFT = (0.75, 1.25)
"""Mixed gauge/absolute: one run's chamber pressures lower than another's by this multiple of ambient."""


def _name(run: Any, name: str | None = None) -> str:
    path = getattr(run, "path", None)
    return str(path) if path is not None else (name or "run")


def _stretches(mask: Any) -> list[tuple[int, int]]:
    """(start, stop) of each run of True in a boolean array."""
    import numpy as np

    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _rows(a: int, b: int) -> str:
    return f"rows {a + 1}–{b}"


def saturation_findings(run: Any) -> list[Finding]:
    """Flat tops: a pressure column that sits exactly at its extreme for many samples while the valve pushing
    it further is open (a sensor that clips, e.g. at 451 kPa below a 501 kPa supply).

    A flat top within sensor noise of p_supply_Pa (a flat bottom near p_ambient_Pa) is what a noise-free
    log of a full (vented) chamber shows and is not flagged.
    """

    d, meta = run.data, run.meta
    ps, pa = float(meta.p_supply_Pa), float(meta.p_ambient_Pa)
    out: list[Finding] = []
    for c in (1, 2):
        col = f"p{c}_Pa"
        p = d[col].to_numpy(dtype=float)
        for top in (True, False):
            v = float(p.max() if top else p.min())
            if (top and v >= ps - NOISE_MARGIN_PA) or (not top and v <= pa + NOISE_MARGIN_PA):
                continue
            drive = d[f"u{c}_{'in' if top else 'out'}_V"].to_numpy(dtype=float) > OPEN_V
            flat = [(a, b) for a, b in _stretches(p == v) if b - a >= SATURATION_SAMPLES and drive[a:b].any()]
            if not flat:
                continue
            n = sum(b - a for a, b in flat)
            ref = (f"{ps - v:.4g} Pa below p_supply_Pa ({ps:.6g} Pa)" if top
                   else f"{v - pa:.4g} Pa above p_ambient_Pa ({pa:.6g} Pa)")
            out.append(Finding("error", "saturation", f"column {col}", (
                f"{n} samples ({_rows(*flat[0])}{' and more' if len(flat) > 1 else ''}) sit exactly at its "
                f"{'largest' if top else 'smallest'} value {v:.6g} Pa, {ref}, while u{c}_{'in' if top else 'out'}_V "
                f"holds the valve open: the pressure sensor saturates (clips) there; use a sensor whose range covers "
                "ambient..supply or drop those rows (or add 'saturation' to [plausibility] accept)")))
    return out


def _settled_levels(run: Any, c: int) -> list[tuple[str, float, float, int, int]]:
    """(reference, reference pressure, settled pressure, start, stop) of each long hold of chamber ``c``:
    vented (exhaust open, supply closed) reads ambient, supplied (the reverse) reads supply."""
    import numpy as np

    d, meta = run.data, run.meta
    t = d["time_s"].to_numpy(dtype=float)
    dt = float((t[-1] - t[0]) / (len(t) - 1))
    hold = max(8, int(math.ceil(OFFSET_HOLD_S / dt)))
    p = d[f"p{c}_Pa"].to_numpy(dtype=float)
    u_in = d[f"u{c}_in_V"].to_numpy(dtype=float)
    u_out = d[f"u{c}_out_V"].to_numpy(dtype=float)
    out = []
    for ref, ref_p, mask in (("p_ambient_Pa", float(meta.p_ambient_Pa), (u_out > OPEN_V) & (u_in < CLOSED_V)),
                             ("p_supply_Pa", float(meta.p_supply_Pa), (u_in > OPEN_V) & (u_out < CLOSED_V))):
        for a, b in _stretches(mask):
            if b - a < hold:
                continue
            q = max(4, int(round(OFFSET_SETTLE_S / dt)))
            before, last = float(np.mean(p[b - 2 * q:b - q])), float(np.mean(p[b - q:b]))
            if abs(last - before) < OFFSET_SETTLED_PA:
                out.append((ref, ref_p, last, a, b))
    return out


def pressure_offsets(run: Any) -> dict[int, float]:
    """Each chamber's pressure offset [Pa] seen where the run holds it vented or on supply (median over the
    settled holds; a chamber without one is left out)."""
    import numpy as np

    out = {}
    for c in (1, 2):
        lv = _settled_levels(run, c)
        if lv:
            out[c] = float(np.median([v - r for _, r, v, _, _ in lv]))
    return out


def offset_findings(run: Any) -> list[Finding]:
    """Pressure offsets of a blocked-piston run: a chamber held vented must settle at ambient, one held on its
    open supply valve at supply (a +20 kPa offset reads ambient + 20 kPa and supply + 20 kPa)."""
    import numpy as np

    if not getattr(run, "blocked", False):
        return []
    pa = float(run.meta.p_ambient_Pa)
    out: list[Finding] = []
    for c in (1, 2):
        lv = _settled_levels(run, c)
        if not lv:
            continue
        off = float(np.median([v - r for _, r, v, _, _ in lv]))
        if abs(off) <= NOISE_MARGIN_PA:
            continue
        ref, rp, v, a, b = max(lv, key=lambda x: x[4] - x[3])  # the longest hold as the example
        seen = " and ".join(sorted({"vented" if r == "p_ambient_Pa" else "on its supply" for r, *_ in lv}, reverse=True))
        what = ("looks like gauge pressure (the contract wants absolute Pa)" if abs(off + pa) < 0.25 * pa
                else f"a pressure-sensor offset of {off / 1e3:+.1f} kPa: subtract it from the column")
        level = "error" if abs(off) > OFFSET_ERROR_PA else "warning"
        out.append(Finding(level, "offset", f"column p{c}_Pa", (
            f"held {seen}, the chamber settles {off / 1e3:+.1f} kPa off its reference (e.g. {v:.6g} Pa in "
            f"{_rows(a, b)} against {ref} {rp:.6g} Pa): {what}; a fit on it gives a wrong valve map "
            "(or add 'offset' to [plausibility] accept)")))
    return out


def blocked_motion_findings(run: Any) -> list[Finding]:
    """Motion in a blocked-piston run: a chamber whose pressure falls while only its supply valve is open
    (or rises while only its exhaust is), which only a changing volume does."""
    import numpy as np

    if not getattr(run, "blocked", False):
        return []
    d, meta = run.data, run.meta
    ps, pa = float(meta.p_supply_Pa), float(meta.p_ambient_Pa)
    t = d["time_s"].to_numpy(dtype=float)
    n = len(t)
    dt = float((t[-1] - t[0]) / (n - 1))
    w = max(2, int(round(MOTION_WINDOW_S / dt)))
    h = max(1, int(round(MOTION_HISTORY_S / dt)))
    s = min(5, w // 2)
    if n < h + w + 2 * s + 1:
        return []
    events: list[tuple[int, float, str, int]] = []
    for c in (1, 2):
        p = d[f"p{c}_Pa"].to_numpy(dtype=float)
        # averages over s samples at each end of the window: noise does not make a wrong-way change
        ps_ = np.convolve(p, np.ones(s) / s, mode="valid")
        dp = ps_[w:] - ps_[:-w]
        k0 = np.arange(len(dp))
        u_in = d[f"u{c}_in_V"].to_numpy(dtype=float)
        u_out = d[f"u{c}_out_V"].to_numpy(dtype=float)
        if np.ptp(u_in) == 0.0 or np.ptp(u_out) == 0.0:
            # A command that never varies (a dead or unlogged channel) explains a "wrong-way" pressure
            # better than motion does: the valve fit names that valve instead.
            continue
        for state, rising in (((u_in > CRACK_LEVEL_V) & (u_out < CLOSED_V), True),
                              ((u_out > CRACK_LEVEL_V) & (u_in < CLOSED_V), False)):
            cs = np.concatenate(([0], np.cumsum(state)))
            # state held over [k - h, k + w + s)
            lo = np.clip(k0 - h, 0, n)
            hi = np.clip(k0 + w + s, 0, n)
            held = (cs[hi] - cs[lo]) == (hi - lo)
            held &= k0 >= h
            p0 = ps_[:-w]
            if rising:  # filling: room to rise, yet it falls
                bad = held & (p0 < ps - 0.05 * (ps - pa)) & (dp < -MOTION_PA)
            else:
                bad = held & (p0 > pa + 0.05 * (ps - pa)) & (dp > MOTION_PA)
            for a, b in _stretches(bad):
                k = a + int(np.argmax(np.abs(dp[a:b])))
                events.append((k, float(dp[k]), "falls" if rising else "rises", c))
    if len(events) < MOTION_EVENTS:
        return []
    k, v, how, c = max(events, key=lambda e: abs(e[1]))
    valve = f"u{c}_in_V" if how == "falls" else f"u{c}_out_V"
    return [Finding("error", "blocked_motion", f"column p{c}_Pa", (
        f"in {len(events)} places a chamber's pressure goes against its open valve (e.g. it {how} by "
        f"{abs(v) / 1e3:.1f} kPa in {MOTION_WINDOW_S * 1e3:.0f} ms from row {k + 1} while only {valve} is open): a held "
        "piston's chamber cannot, its volume changes; the sidecar gives [geometry].x_blocked_m but the piston "
        "moves (log x_m and drop x_blocked_m, or add 'blocked_motion' to [plausibility] accept)"))]


def rest_findings(run: Any) -> list[Finding]:
    """A free run must start at rest: no motion and settled pressures over its first :data:`REST_WINDOW_S`
    (a log cut mid-motion is otherwise fitted as if from rest)."""
    import numpy as np

    d = run.data
    if "x_m" not in d.columns:
        return []
    t = d["time_s"].to_numpy(dtype=float)
    dt = float((t[-1] - t[0]) / (len(t) - 1))
    k = min(len(t), max(5, int(math.ceil(REST_WINDOW_S / dt)) + 1))
    x = d["x_m"].to_numpy(dtype=float)[:k]
    out: list[Finding] = []
    moved = float(np.ptp(x))
    if moved > REST_MOTION_M:
        out.append(Finding("error", "rest", "column x_m", (
            f"the piston moves {moved * 1e3:.3g} mm in the first {k} samples ({(k - 1) * dt * 1e3:.0f} ms): the run "
            "does not start at rest (cut mid-motion?) and fit-stage starts each run from rest; start the log "
            "before the motion (or add 'rest' to [plausibility] accept)")))
        return out
    m = min(5, k // 4)
    for c in (1, 2):
        p = d[f"p{c}_Pa"].to_numpy(dtype=float)[:k]
        change = float(np.mean(p[-m:]) - np.mean(p[:m]))
        if abs(change) > REST_PRESSURE_PA:
            out.append(Finding("error", "rest", f"column p{c}_Pa", (
                f"the chamber pressure changes by {change / 1e3:+.1f} kPa in the first {k} samples "
                f"({(k - 1) * dt * 1e3:.0f} ms): the run does not start in equilibrium and fit-stage starts each run "
                "from rest; start the log earlier (or add 'rest' to [plausibility] accept)")))
    return out


def sample_step_findings(run: Any, fit: str, ts_s: float | None = None) -> list[Finding]:
    """A sample step the fit cannot use: a valve fit needs steps of at most :data:`VALVE_STEP_MAX_S`; a stage
    fit steps within a factor of the controller's sample time T_s (``ts_s``)."""
    t = run.data["time_s"].to_numpy(dtype=float)
    dt = float((t[-1] - t[0]) / (len(t) - 1))
    if fit == "valve" and dt > VALVE_STEP_MAX_S:
        return [Finding("error", "sample_step", "column time_s", (
            f"sample step {dt * 1e3:.4g} ms ({1 / dt:.4g} Hz): a valve fit needs {VALVE_STEP_MAX_S * 1e3:g} ms or "
            "less (the valves' delay and lag, about 10 ms, need five samples or more); time in other units? "
            "(or add 'sample_step' to [plausibility] accept)"))]
    if fit == "stage" and ts_s:
        if dt > STAGE_STEP_FACTOR * ts_s:
            return [Finding("error", "sample_step", "column time_s", (
                f"sample step {dt * 1e3:.4g} ms is {dt / ts_s:.3g} × the controller's T_s ({ts_s * 1e3:g} ms): the "
                f"stage fit needs the run sampled at most {STAGE_STEP_FACTOR:g} × slower than T_s; time in other "
                "units, or a decimated log? (or add 'sample_step' to [plausibility] accept)"))]
        if dt * STAGE_STEP_FAST < ts_s:
            return [Finding("warning", "sample_step", "column time_s", (
                f"sample step {dt * 1e6:.4g} µs is {ts_s / dt:.3g} × faster than the controller's T_s "
                f"({ts_s * 1e3:g} ms): every sample is integrated (slow); decimate the log to about T_s"))]
    return []


def seam_count(run: Any) -> tuple[int, float]:
    """Seams of a log tiled from copies of one stretch, and the fraction of its changing rows that are copies.

    Rows (all columns but time) repeated exactly elsewhere in the log: sensor noise never repeats a row
    of six or seven readings; each distinct offset between a row and its first copy that is shared by
    :data:`SEAM_ROWS` rows or more is one seam. Rows equal to the row before (a held, noise-free state)
    are left out.
    """
    import numpy as np

    d = run.data
    cols = [c for c in d.columns if c != "time_s"]
    a = np.ascontiguousarray(d[cols].to_numpy(dtype=np.float64))
    n = len(a)
    if n < 2 * SEAM_ROWS:
        return 0, 0.0
    import pandas as pd

    a = a + 0.0  # -0.0 and 0.0 as one value
    # one 64-bit hash per row, then a sort of integers (a sort of whole rows is ten times slower)
    rows = pd.util.hash_pandas_object(pd.DataFrame(a), index=False).to_numpy()
    _, first, inverse, counts = np.unique(rows, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    changing = np.concatenate(([True], np.any(a[1:] != a[:-1], axis=1)))
    dup = changing & (counts[inverse] > 1)
    idx = np.flatnonzero(dup)
    offset = idx - first[inverse[idx]]
    offset = offset[offset > 0]
    if not offset.size:
        return 0, 0.0
    _, support = np.unique(offset, return_counts=True)
    seams = int(np.sum(support >= SEAM_ROWS))
    return seams, float(dup.sum() / max(1, changing.sum()))


def seam_findings(run: Any) -> list[Finding]:
    """A log tiled from copies of one stretch (repeated segments): refused with the count of seams."""
    seams, frac = seam_count(run)
    if not seams:
        return []
    return [Finding("error", "seams", "rows", (
        f"{frac:.0%} of the rows repeat other rows exactly ({seams} seam{'s' if seams > 1 else ''}: the log is "
        f"tiled from copies of one stretch); copies add no information and only make the fit slow: give the "
        "stretch once (or add 'seams' to [plausibility] accept)"))]


def bench_run_findings(run: Any) -> list[Finding]:
    """The data checks of a run given to a valve fit: saturation, offsets and piston motion (blocked runs),
    the sample step, seams."""
    return [*sample_step_findings(run, "valve"), *saturation_findings(run), *blocked_motion_findings(run),
            *offset_findings(run), *seam_findings(run)]


def free_run_findings(run: Any, ts_s: float | None = None) -> list[Finding]:
    """The data checks of a free-piston run given to a stage fit: saturation, start at rest, the sample step
    against the controller's T_s [s], seams."""
    return [*sample_step_findings(run, "stage", ts_s), *saturation_findings(run), *rest_findings(run),
            *seam_findings(run)]


def _level(run: Any) -> tuple[float, float]:
    import numpy as np

    return (float(np.median(run.data["p1_Pa"].to_numpy(dtype=float))),
            float(np.median(run.data["p2_Pa"].to_numpy(dtype=float))))


def fit_set_findings(runs: Sequence[Any], names: Sequence[str] | None = None, fit: str = "valve",
                     train: int | None = None) -> list[tuple[Any, Finding]]:
    """Checks across the runs of one fit: mixed gauge/absolute runs, and (valve fit) a valve no training run
    opens.

    Parameters
    ----------
    runs : sequence of Run
        The training runs, then the held-out ones.
    names : sequence of str, optional
        Their names in messages (default: their paths).
    fit : str
        ``"valve"`` or ``"stage"``.
    train : int, optional
        How many of ``runs`` are training runs (default all).

    Returns
    -------
    list of (run, Finding)
        Each finding with the run it names (whose sidecar's ``accept`` applies).
    """
    out: list[tuple[Any, Finding]] = []
    names = list(names) if names is not None else [_name(r) for r in runs]
    pa = [float(r.meta.p_ambient_Pa) for r in runs]
    offsets = [pressure_offsets(r) for r in runs]
    levels = [_level(r) for r in runs]
    lo, hi = GAUGE_SHIFT
    for i, r in enumerate(runs):
        for j, s in enumerate(runs):
            if i == j or abs(pa[i] - pa[j]) > 0.05 * pa[j]:
                continue
            # held vented/on supply: one run reads ambient low by ~ambient where the other reads right
            gauge = [c for c in offsets[i] if c in offsets[j] and abs(offsets[j][c]) <= OFFSET_ERROR_PA
                     and lo * pa[i] <= -offsets[i][c] <= hi * pa[i]]
            # or both chambers' medians lower by ~ambient than in another run
            shift = [levels[j][k] - levels[i][k] for k in (0, 1)]
            if gauge or all(lo * pa[i] <= x <= hi * pa[i] for x in shift):
                what = (f"held vented or on supply it reads {offsets[i][gauge[0]] / 1e3:+.0f} kPa off where "
                        f"{names[j]} reads right" if gauge else
                        f"its chamber pressures (medians {levels[i][0] / 1e3:.0f}, {levels[i][1] / 1e3:.0f} kPa) lie "
                        f"{shift[0] / 1e3:.0f}, {shift[1] / 1e3:.0f} kPa below those of {names[j]} "
                        f"({levels[j][0] / 1e3:.0f}, {levels[j][1] / 1e3:.0f} kPa)")
                out.append((r, Finding("error", "gauge", "columns p1_Pa, p2_Pa", (
                    f"{what}, about one ambient pressure ({pa[i] / 1e3:.1f} kPa): gauge and absolute runs mixed in "
                    "one fit? the contract wants absolute Pa (add p_ambient_Pa to a gauge log; or add 'gauge' to "
                    "[plausibility] accept)"))))
                break
    if fit == "valve":
        n_train = len(runs) if train is None else train
        tr = list(runs[:n_train])
        for col in ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"):
            top = max(float(r.data[col].max()) for r in tr) if tr else 0.0
            span = top - min(float(r.data[col].min()) for r in tr) if tr else 0.0
            # a command that never varies is fit-valve's own refusal ("its command never varies")
            if tr and top <= CRACK_LEVEL_V and span >= 0.5:
                out.append((tr[0], Finding("error", "valve_open", f"column {col}", (
                    f"valve {col[:-2]} is never opened: its command stays at or below {top:.3g} V in "
                    f"{'every run' if len(tr) > 1 else 'the run'} ({', '.join(names[:n_train])}), below the "
                    f"{CRACK_LEVEL_V:g} V a proportional valve needs to open (it cracks near 1.5 V): its map, cracking "
                    "and saturation voltages are not identifiable; drive it open (steps or ramps to 10 V), or add "
                    "'valve_open' to [plausibility] accept"))))
    return out


_LABEL_SWAPS = ({"p1_Pa": "p2_Pa", "p2_Pa": "p1_Pa"}, {"u1_in_V": "u1_out_V", "u1_out_V": "u1_in_V"},
                {"u2_in_V": "u2_out_V", "u2_out_V": "u2_in_V"})
_LABEL_KEYS = ("offset", "blocked_motion")


def swapped_labels_explain(run: Any, found: Sequence[Finding]) -> bool:
    """True when offsets or "motion" of a blocked run vanish with two of its columns' labels swapped: the fit's
    label check then names the swap, which is the better message."""
    from types import SimpleNamespace

    if not any(f.level == "error" and f.key in _LABEL_KEYS for f in found):
        return False
    for swap in _LABEL_SWAPS:
        other = SimpleNamespace(data=run.data.rename(columns=swap), meta=run.meta, blocked=run.blocked, path=None)
        if not [f for f in (*offset_findings(other), *blocked_motion_findings(other)) if f.level == "error"]:
            return True
    return False
