"""Logged runs: the CSV + TOML sidecar contract (docs/design.md §3.1), its loader, validator and writer.

A run is ``<stem>.csv`` (header row, SI columns, uniform sampling) plus ``<stem>.toml`` (test conditions
and geometry). :func:`load_run` reads and checks both and rejects any broken file with one
:class:`~pneuid.errors.InputError` line naming the file, the row/column/key and the problem;
:func:`save_run` writes both files atomically so that ``load_run(save_run(run, meta, path))`` gives the
same numbers bit for bit.

All quantities are SI; pressures are absolute Pa.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid import checks, plausibility, tables
from pneuid.errors import InputError
from pneuid.io import atomic_open, read_toml, to_toml_plain

__all__ = [
    "COMMAND_COLUMNS",
    "CSV_COLUMNS",
    "OPTIONAL_COLUMNS",
    "PRESSURE_COLUMNS",
    "REQUIRED_COLUMNS",
    "Run",
    "RunMeta",
    "load_run",
    "run_files",
    "run_paths",
    "save_run",
    "validate_frame",
]

#: Valve command columns, V: supply- and exhaust-side valve of chamber 1 and 2.
COMMAND_COLUMNS: tuple[str, ...] = ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V")
#: Chamber pressure columns, absolute Pa.
PRESSURE_COLUMNS: tuple[str, ...] = ("p1_Pa", "p2_Pa")
#: Columns every run must have, in the order they are stored.
REQUIRED_COLUMNS: tuple[str, ...] = ("time_s", *COMMAND_COLUMNS, *PRESSURE_COLUMNS)
#: Optional columns (a run without ``x_m`` is a blocked-piston run).
OPTIONAL_COLUMNS: tuple[str, ...] = ("x_m",)
#: Every column the contract allows, in storage order.
CSV_COLUMNS: tuple[str, ...] = (*REQUIRED_COLUMNS, *OPTIONAL_COLUMNS)

# Plausibility limits (see docs/design.md §3.1).
COMMAND_RANGE_V: tuple[float, float] = (-1.0, 12.0)
"""Commands outside this range (V) are rejected as a unit or channel mix-up."""
GAUGE_FRACTION = 0.5
"""A pressure below this fraction of ambient is taken for gauge pressure."""
SUPPLY_FACTOR = 1.5
"""A pressure above this multiple of the supply pressure is implausible."""
BAR_LIMIT_PA = 50.0
"""A pressure column whose values all stay below this (Pa) is taken for bar (or MPa)."""
STROKE_MARGIN = 0.01
"""Relative margin on ±stroke/2 for the measured position."""
TIME_STEP_RTOL = 1e-6
"""Relative tolerance on the uniform time step (times printed with all their digits)."""
PRINTED_STEP_MAX = 0.05
"""Largest deviation of a step, as a fraction of the step, that the printed precision of the times may excuse.

Times printed to a fixed number of decimals (µs-rounded) or large ones (epoch seconds, whose float64 spacing
is 0.2 µs) have steps that differ by up to one printed digit (plus the float spacing) although the sampling
was uniform; a log printed so coarsely that this exceeds 5 % of its step cannot show a gap, and a deviation
larger than that is taken for one."""

_TABLES: dict[str, tuple[str, ...]] = {
    "conditions": ("p_supply_Pa", "p_ambient_Pa", "temperature_K"),
    "geometry": ("area_m2", "stroke_m", "dead_volume_m3"),
}
_OPTIONAL_KEYS: dict[str, tuple[str, ...]] = {"conditions": (), "geometry": ("x_blocked_m",)}


# --------------------------------------------------------------------------------------------------
# metadata
# --------------------------------------------------------------------------------------------------
def _meta_problems(values: Mapping[str, float | None], accept: Sequence[str] = ()) -> list[tuple[str, str]]:
    """Physical consistency of sidecar values: a list of ``(field, problem)``, empty when all is well.

    Values outside their hard band (:data:`pneuid.plausibility.RANGES`) are problems unless ``accept``
    names them; values outside the typical band are not (the loader warns about them).
    """
    out: list[tuple[str, str]] = []
    where = {k: f"[{t}].{k}" for t, keys in _TABLES.items() for k in keys}
    where["x_blocked_m"] = "[geometry].x_blocked_m"
    for key in ("p_supply_Pa", "p_ambient_Pa", "temperature_K", "area_m2", "stroke_m", "dead_volume_m3"):
        v = values[key]
        assert v is not None
        if not v > 0:
            out.append((where[key], f"must be > 0, got {v:g}"))
    if out:
        return out
    pa, ps = values["p_ambient_Pa"], values["p_supply_Pa"]
    out += [(f.field, f.problem) for f in plausibility.errors_only(plausibility.sidecar_findings(values), accept)]
    if not out and ps <= pa:
        out.append(
            (
                where["p_supply_Pa"],
                f"p_supply_Pa ({ps:g} Pa) must exceed p_ambient_Pa ({pa:g} Pa): contradictory sidecar "
                f"(gauge supply pressure, absolute {ps + pa:g} Pa? or wrong unit?)",
            )
        )
    xb, stroke = values.get("x_blocked_m"), values["stroke_m"]
    assert stroke is not None
    if xb is not None and abs(xb) > stroke / 2:
        out.append((where["x_blocked_m"], f"{xb:g} m lies outside the stroke ±{stroke / 2:g} m"))
    return out


def _as_float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"must be a number, got {type(value).__name__} {value!r}")
    return float(value)


@dataclass(frozen=True)
class RunMeta:
    """Conditions and geometry of one logged run (the TOML sidecar).

    Parameters
    ----------
    p_supply_Pa : float
        Supply pressure, absolute Pa.
    p_ambient_Pa : float
        Ambient (exhaust) pressure, absolute Pa.
    temperature_K : float
        Supply air temperature, K.
    area_m2 : float
        Piston area A, m².
    stroke_m : float
        Full stroke L, m; the position x runs over [-L/2, L/2].
    dead_volume_m3 : float
        Dead volume V0 of each chamber at its end of stroke, m³.
    x_blocked_m : float or None
        Position of a blocked piston, m; ``None`` for a free-piston run (one with an ``x_m`` column).
    accept : tuple of str
        Keys whose plausibility checks the sidecar waives (its ``[plausibility] accept`` list, see
        :mod:`pneuid.plausibility`): an intended oddity such as a very small cylinder.
    notes : dict
        Free-form extra information, written to and read from an optional ``[notes]`` table. It must
        hold only values TOML can store. (The dict makes instances unhashable.)

    Raises
    ------
    ValueError
        If a value is not a finite number, geometry is not positive, the supply pressure does not exceed
        ambient, a pressure looks like bar/kPa, the temperature looks like °C, or ``|x_blocked_m|``
        exceeds half the stroke.
    """

    p_supply_Pa: float
    p_ambient_Pa: float
    temperature_K: float
    area_m2: float
    stroke_m: float
    dead_volume_m3: float
    x_blocked_m: float | None = None
    notes: dict[str, Any] = field(default_factory=dict)
    accept: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        values: dict[str, float | None] = {}
        if isinstance(self.accept, str) or not all(isinstance(a, str) for a in self.accept):
            raise ValueError(f"accept: must be a sequence of key names, got {self.accept!r}")
        object.__setattr__(self, "accept", tuple(self.accept))
        for f in dataclasses.fields(self):
            if f.name in ("notes", "accept"):
                continue
            raw = getattr(self, f.name)
            if raw is None and f.name == "x_blocked_m":
                values[f.name] = None
                continue
            try:
                v = _as_float(raw)
            except TypeError as exc:
                raise ValueError(f"{f.name}: {exc}") from None
            if not math.isfinite(v):
                raise ValueError(f"{f.name}: must be finite, got {v!r}")
            values[f.name] = v
            object.__setattr__(self, f.name, v)
        problems = _meta_problems(values, self.accept)
        if problems:
            where, what = problems[0]
            raise ValueError(f"{where}: {what}")
        if not isinstance(self.notes, Mapping):
            raise ValueError(f"notes: must be a dict, got {type(self.notes).__name__}")
        object.__setattr__(self, "notes", dict(self.notes))

    # -- geometry helpers ------------------------------------------------------------------------
    def volumes(self, x: float | np.ndarray) -> tuple[Any, Any]:
        """Chamber volumes at piston position ``x``.

        Parameters
        ----------
        x : float or array_like
            Piston position, m (0 at mid stroke).

        Returns
        -------
        V1, V2 : float or ndarray
            ``V1 = V0 + A (L/2 + x)`` and ``V2 = V0 + A (L/2 − x)``, m³.
        """
        x = np.asarray(x, dtype=float) if not np.isscalar(x) else float(x)
        half = self.stroke_m / 2
        return (
            self.dead_volume_m3 + self.area_m2 * (half + x),
            self.dead_volume_m3 + self.area_m2 * (half - x),
        )

    def volume_rates(self, v: float | np.ndarray) -> tuple[Any, Any]:
        """Rates of change of the chamber volumes at piston velocity ``v``.

        Parameters
        ----------
        v : float or array_like
            Piston velocity, m/s.

        Returns
        -------
        dV1, dV2 : float or ndarray
            ``dV1 = A v`` and ``dV2 = −A v``, m³/s.
        """
        v = np.asarray(v, dtype=float) if not np.isscalar(v) else float(v)
        return self.area_m2 * v, -self.area_m2 * v

    # -- (de)serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The sidecar as nested tables (``conditions``, ``geometry``, and ``notes`` when not empty)."""
        geometry: dict[str, Any] = {k: getattr(self, k) for k in _TABLES["geometry"]}
        if self.x_blocked_m is not None:
            geometry["x_blocked_m"] = self.x_blocked_m
        out: dict[str, Any] = {
            "conditions": {k: getattr(self, k) for k in _TABLES["conditions"]},
            "geometry": geometry,
        }
        if self.notes:
            out["notes"] = dict(self.notes)
        if self.accept:
            out[plausibility.ACCEPT_TABLE] = {"accept": list(self.accept)}
        return out

    @classmethod
    def from_dict(cls, raw: Mapping[str, Any], source: str | Path = "<sidecar>") -> RunMeta:
        """Check a parsed sidecar and build a :class:`RunMeta`.

        Parameters
        ----------
        raw : mapping
            Parsed TOML: tables ``conditions`` and ``geometry``, optional tables ``notes`` and
            ``plausibility`` (``accept = [...]``, see :mod:`pneuid.plausibility`).
        source : str or Path
            File named in error messages.

        Raises
        ------
        InputError
            Missing, unknown or mistyped table or key, or physically inconsistent or implausible values;
            the field is given as ``[table].key``.

        Warns
        -----
        PlausibilityWarning
            A value outside its typical band (and not accepted).
        """
        for name, value in raw.items():
            if name not in (*_TABLES, "notes", plausibility.ACCEPT_TABLE):
                what = "unknown table" if isinstance(value, Mapping) else "unknown top-level key"
                raise InputError(source, f"[{name}]" if isinstance(value, Mapping) else name,
                                 f"{what} (expected [conditions], [geometry] and optionally [notes], "
                                 f"[{plausibility.ACCEPT_TABLE}])")
        accept = plausibility.parse_accept(raw.get(plausibility.ACCEPT_TABLE), source,
                                           (*plausibility.SIDECAR_KEYS, *plausibility.RUN_KEYS))
        src = str(source)
        values: dict[str, float | None] = {}
        for name, keys in _TABLES.items():
            where = f"[{name}]"  # a sidecar names its tables as TOML writes them
            if name not in raw:
                raise InputError(src, where, f"missing table (needs keys {', '.join(keys)})")
            tab = tables.table(raw[name], src, where)
            allowed = (*keys, *_OPTIONAL_KEYS[name])
            unknown = [k for k in tab if k not in allowed]
            for key in keys:
                if key not in tab:
                    # a required key missing beside an unknown one is most likely that one misspelt
                    hint = f" (found unknown key {', '.join(map(repr, unknown))}: misspelt?)" if unknown else ""
                    raise InputError(src, tables.key(where, key), f"missing key{hint}")
            tables.check_keys(tab, allowed, src, where, hint="put extra information in [notes]")
            for key in allowed:
                values[key] = tables.take(tab, key, src, where, default=None)
        problems = _meta_problems(values, accept)
        if problems:
            raise InputError(src, *problems[0])
        notes = tables.table(raw.get("notes", {}), src, "[notes]")
        plausibility.report(plausibility.sidecar_findings(values), source, accept)
        return cls(notes=dict(notes), accept=accept, **values)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------------------
@dataclass
class Run:
    """One logged run: samples plus conditions.

    Parameters
    ----------
    path : Path or None
        The CSV file it was read from (``None`` for a run built in memory).
    data : pandas.DataFrame
        Exactly the contract columns (``time_s``, ``u1_in_V``, ``u1_out_V``, ``u2_in_V``, ``u2_out_V``,
        ``p1_Pa``, ``p2_Pa`` and optionally ``x_m``), float64, in that order. SI units, absolute Pa.
    meta : RunMeta
        Conditions and geometry. For a blocked run whose ``meta.x_blocked_m`` is ``None`` the piston is
        taken to be at x = 0 (docs/design.md §3.1) and ``meta`` is replaced by a copy with ``x_blocked_m = 0.0``.

    Notes
    -----
    Construction checks only the column set and the blocked/free consistency; use
    :func:`validate_frame` (which :func:`load_run` and :func:`save_run` apply) for the full contract.
    """

    path: Path | None
    data: pd.DataFrame
    meta: RunMeta
    conversions: tuple[str, ...] = ()
    """How a run read through a channel map got its columns (sources, units, resampling), one line each;
    empty for a run read from a contract CSV (docs/design.md §3.1)."""

    def __post_init__(self) -> None:
        if self.path is not None:
            self.path = Path(self.path)
        cols = list(self.data.columns)
        missing = [c for c in REQUIRED_COLUMNS if c not in cols]
        unknown = [c for c in cols if c not in CSV_COLUMNS]
        if missing or unknown or len(set(cols)) != len(cols):
            raise ValueError(f"Run.data columns must be {', '.join(REQUIRED_COLUMNS)} [+ x_m]; "
                             f"missing {missing}, unknown {unknown}")
        order = [c for c in CSV_COLUMNS if c in cols]
        if cols != order:
            self.data = self.data[order]
        if "x_m" in cols and self.meta.x_blocked_m is not None:
            raise ValueError("a run with an x_m column is a free-piston run: meta.x_blocked_m must be None")
        if "x_m" not in cols and self.meta.x_blocked_m is None:
            self.meta = dataclasses.replace(self.meta, x_blocked_m=0.0)

    @property
    def time_s(self) -> np.ndarray:
        """Sample times, s."""
        return self.data["time_s"].to_numpy()

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return len(self.data)

    @property
    def dt(self) -> float:
        """The uniform sampling step, s (span divided by the number of steps)."""
        t = self.time_s
        return float((t[-1] - t[0]) / (len(t) - 1))

    @property
    def blocked(self) -> bool:
        """True for a blocked-piston run (no ``x_m`` column)."""
        return "x_m" not in self.data.columns

    def position(self) -> np.ndarray:
        """Piston position at every sample, m: ``x_m``, or the constant ``meta.x_blocked_m``."""
        if self.blocked:
            return np.full(self.n_samples, float(self.meta.x_blocked_m or 0.0))
        return self.data["x_m"].to_numpy(dtype=float, copy=True)

    def to_frame(self) -> pd.DataFrame:
        """A copy of the samples with the contract columns (what :func:`save_run` writes)."""
        return self.data.copy()


# --------------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------------
def _cell(row: int, col: str, lines: Any) -> str:
    """Field text for a cell; ``row`` is the 0-based data row."""
    line = lines[row] if lines is not None else row + 2
    return f"row {row + 1} (line {line}), column {col}"


def _printed_quantum(t: np.ndarray) -> float:
    """The finest decimal place the values of ``t`` are printed to [s] (10⁻ᵏ), as far as float64 tells.

    A value counts as printed to k decimals when 10ᵏ·t is a whole number within the float64 rounding of
    ``t``; the finest k that all values need is taken (the time column's printing precision).
    """
    scale = np.abs(t)
    for k in range(0, 19):
        s = t * 10.0**k
        if np.all(np.abs(s - np.round(s)) <= 4.0 * np.finfo(float).eps * np.abs(s) + 1e-300):
            return 10.0**-k
    return 0.0 if not scale.size else float(np.spacing(np.max(scale)))


def _check_numbers(
    arrays: Mapping[str, np.ndarray], meta: RunMeta, source: str | Path, lines: Any,
    warn: bool = True,
) -> None:
    """Contract checks on finite numeric columns (time, pressures, commands, position), then plausibility.

    ``warn``: issue :class:`~pneuid.plausibility.PlausibilityWarning` for borderline values (errors always raise).
    """
    n = len(arrays["time_s"])
    if n < 2:
        raise InputError(source, "data rows", f"{n} data row(s); a run needs at least 2")

    t = arrays["time_s"]
    step = np.diff(t)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        r = int(bad[0]) + 1
        raise InputError(source, _cell(r, "time_s", lines),
                         f"time not strictly increasing ({float(t[r])!r} s after {float(t[r - 1])!r} s)")
    expected = float(np.median(step))
    tol = TIME_STEP_RTOL * expected
    bad = np.flatnonzero(np.abs(step - expected) > tol)
    if bad.size:  # only then is the printed precision worth working out
        quantum = _printed_quantum(t)
        tol = max(tol, min(quantum + 2 * float(np.spacing(np.max(np.abs(t)))), PRINTED_STEP_MAX * expected))
        bad = np.flatnonzero(np.abs(step - expected) > tol)
    if bad.size:
        r = int(bad[0]) + 1
        raise InputError(source, _cell(r, "time_s", lines),
                         f"non-uniform time step: found {step[r - 1]:.9g} s, expected {expected:.9g} s "
                         f"(tolerance {tol:.3g} s: {TIME_STEP_RTOL:g} relative, or what the printed precision of the "
                         f"times excuses, at most {PRINTED_STEP_MAX:.0%} of the step)")

    pa, ps = meta.p_ambient_Pa, meta.p_supply_Pa
    for col in PRESSURE_COLUMNS:
        p = arrays[col]
        amax = float(np.max(np.abs(p)))
        if amax < BAR_LIMIT_PA:
            raise InputError(source, f"column {col}",
                             f"all values below {BAR_LIMIT_PA:g} (max {amax:g}) while p_ambient_Pa is {pa:g}: "
                             "looks like bar (or MPa); the contract wants absolute Pa")
        if p.min() < GAUGE_FRACTION * pa and p.min() >= GAUGE_FRACTION * pa / 1000 \
                and p.max() <= SUPPLY_FACTOR * ps / 1000:
            raise InputError(source, f"column {col}",
                             f"values {p.min():g}..{p.max():g} while p_ambient_Pa is {pa:g}: "
                             "looks like kPa; the contract wants absolute Pa")
        bad = np.flatnonzero((p < GAUGE_FRACTION * pa) | (p > SUPPLY_FACTOR * ps))
        if bad.size:
            r = int(bad[0])
            v = float(p[r])
            if v <= 0:
                what = (f"pressure {v:g} Pa is not positive (absolute pressure must be > 0): "
                        "looks like gauge pressure")
            elif v < GAUGE_FRACTION * pa:
                what = (f"pressure {v:g} Pa is below {GAUGE_FRACTION:g} x ambient ({pa:g} Pa): "
                        "looks like gauge pressure; the contract wants absolute Pa")
            else:
                what = (f"pressure {v:g} Pa is above {SUPPLY_FACTOR:g} x p_supply_Pa ({ps:g} Pa): "
                        "implausible (check the unit or [conditions].p_supply_Pa)")
            raise InputError(source, _cell(r, col, lines), what)

    lo, hi = COMMAND_RANGE_V
    for col in COMMAND_COLUMNS:
        u = arrays[col]
        bad = np.flatnonzero((u < lo) | (u > hi))
        if bad.size:
            r = int(bad[0])
            raise InputError(source, _cell(r, col, lines),
                             f"command {u[r]:g} V outside the sane range [{lo:g}, {hi:g}] V (check the unit)")

    if "x_m" in arrays:
        x = arrays["x_m"]
        half = meta.stroke_m / 2
        bad = np.flatnonzero(np.abs(x) > half * (1 + STROKE_MARGIN))
        if bad.size:
            r = int(bad[0])
            raise InputError(source, _cell(r, "x_m", lines),
                             f"position {x[r]:g} m outside the stroke ±{half:g} m "
                             f"(+{STROKE_MARGIN:.0%} margin; metres expected)")

    findings = plausibility.run_findings(arrays, ps, pa, "x_m" in arrays, lambda r, c: _cell(r, c, lines))
    plausibility.report(findings, source, meta.accept, warn=warn)


def _check_columns(cols: Sequence[str], source: str | Path) -> None:
    seen: set[str] = set()
    for c in cols:
        if c in seen:
            raise InputError(source, f"column {c}", f"appears {list(cols).count(c)} times in the header")
        seen.add(c)
    missing = [c for c in REQUIRED_COLUMNS if c not in cols]
    unknown = [c for c in cols if c not in CSV_COLUMNS]
    allowed = f"allowed: {', '.join(REQUIRED_COLUMNS)} and optionally {', '.join(OPTIONAL_COLUMNS)}"
    if missing:
        hint = f"; unknown column(s) present: {', '.join(map(repr, unknown))}" if unknown else ""
        raise InputError(source, f"column{'s' if len(missing) > 1 else ''} {', '.join(missing)}",
                         f"missing required column{'s' if len(missing) > 1 else ''}{hint}")
    if unknown:
        raise InputError(source, f"column{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}",
                         f"unknown column{'s' if len(unknown) > 1 else ''} ({allowed})")


def _check_blocked(cols: Sequence[str], meta: RunMeta, sidecar: str | Path) -> RunMeta:
    if "x_m" in cols and meta.x_blocked_m is not None:
        raise InputError(sidecar, "[geometry].x_blocked_m",
                         "given, but the CSV has an x_m column (a free-piston run): contradictory; drop one")
    if "x_m" not in cols and meta.x_blocked_m is None:
        return dataclasses.replace(meta, x_blocked_m=0.0)
    return meta


def validate_frame(data: pd.DataFrame, meta: RunMeta, source: str | Path = "<frame>") -> pd.DataFrame:
    """Check an in-memory frame against the run contract.

    Parameters
    ----------
    data : pandas.DataFrame
        Contract columns (any order), numeric.
    meta : RunMeta
        Conditions and geometry the samples are checked against.
    source : str or Path
        Name used in error messages.

    Returns
    -------
    pandas.DataFrame
        A float64 copy in storage column order with a fresh ``RangeIndex``.

    Raises
    ------
    InputError
        On the first broken rule (same rules and messages as :func:`load_run`; rows are 1-based data
        rows, "line" the line they would have in the CSV).
    """
    cols = [str(c) for c in data.columns]
    _check_columns(cols, source)
    if "x_m" in cols and meta.x_blocked_m is not None:
        raise InputError(source, "x_m", "a free-piston run (x_m column) must have meta.x_blocked_m = None")
    arrays: dict[str, np.ndarray] = {}
    first: tuple[int, int, str] | None = None
    for j, c in enumerate(col for col in CSV_COLUMNS if col in cols):
        try:
            a = np.asarray(data[c].to_numpy(), dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(source, f"column {c}", "not numeric") from None
        arrays[c] = a
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size and (first is None or (int(bad[0]), j) < first[:2]):
            first = (int(bad[0]), j, c)
    if first is not None:
        r, _, c = first
        v = arrays[c][r]
        raise InputError(source, _cell(r, c, None), "NaN value" if np.isnan(v) else f"infinite value ({v!r})")
    _check_numbers(arrays, meta, source, None, warn=False)
    return pd.DataFrame({c: arrays[c] for c in CSV_COLUMNS if c in arrays})


# --------------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------------
def run_files(paths: Any) -> list[Path]:
    """The CSV and the TOML sidecar of each logged run in ``paths`` (given as CSV, TOML or stem)."""
    return [f for p in paths for f in run_paths(p)]


def run_paths(path: str | Path) -> tuple[Path, Path]:
    """The CSV and sidecar paths of a run given as its CSV, its TOML or its stem.

    Parameters
    ----------
    path : str or Path
        ``bench_01.csv``, ``bench_01.toml`` or ``bench_01``; or a DAQ file (``bench_01.mat``, ``.tdms``,
        ``.mf4``, ``.mdf``), which a sidecar or stem also names when no CSV of that stem exists and
        exactly one such file does.

    Returns
    -------
    csv_path, toml_path : Path
        The data file (CSV or DAQ file) and the sidecar.
    """
    from pneuid.daq.readers import SUFFIXES

    p = Path(path)
    if p.suffix.lower() in SUFFIXES:  # a CSV or a DAQ file (.mat, .tdms, .mf4, .mdf)
        return p, p.with_suffix(".toml")
    base = p.with_suffix("") if p.suffix.lower() == ".toml" else p
    csv_path = base.with_name(base.name + ".csv")
    if not csv_path.exists():  # a sidecar or stem of a DAQ file: the one such file beside it
        found = [q for s in SUFFIXES if s != ".csv" and (q := base.with_name(base.name + s)).is_file()]
        if len(found) == 1:
            return found[0], base.with_name(base.name + ".toml")
    return csv_path, csv_path.with_suffix(".toml")


@dataclass(frozen=True)
class _Layout:
    """Where a CSV's header and data lie, and how its cells are separated.

    ``skip`` lines (blank or ``#`` comments) come before the header line; ``sep`` separates cells and
    ``decimal`` is the decimal mark (``","`` only in a ``;``- or tab-separated file). The data lines are
    ``raw[start:end]`` (trailing blank lines excluded); offsets, not a copy, so that a large log is held
    in memory once.
    """

    header: list[str]
    skip: int
    sep: str
    decimal: str
    raw: bytes
    start: int
    end: int

    @property
    def body(self) -> bytes:
        """The data lines (a copy)."""
        return self.raw[self.start:self.end]


_SEPARATORS = {",": "','", ";": "';'", "\t": "tab"}


def _layout(raw: bytes, csv_path: Path) -> _Layout:
    """Find the header line (after blank and ``#`` comment lines) and the separator and decimal mark."""
    pos, skip = (3 if raw.startswith(b"\xef\xbb\xbf") else 0), 0
    while pos < len(raw):
        nl = raw.find(b"\n", pos)
        end = len(raw) if nl < 0 else nl
        line = raw[pos:end].strip()
        if line and not line.startswith(b"#"):
            break
        pos, skip = end + 1, skip + 1
    else:
        raise InputError(csv_path, None, "unreadable CSV (empty file, no header row)")
    nl = raw.find(b"\n", pos)
    end = len(raw) if nl < 0 else nl
    try:
        head = raw[pos:end].decode("utf-8").strip()
    except UnicodeDecodeError as exc:
        raise InputError(csv_path, None, f"unreadable CSV ({exc})") from None
    sep = ","
    if "," not in head:
        sep = ";" if ";" in head else "\t" if "\t" in head else ","
    header = [h.strip().strip('"').strip() for h in head.split(sep)]
    start = end + 1 if nl >= 0 else len(raw)
    stop = len(raw)
    while stop > start and raw[stop - 1] in b" \t\r\n":
        stop -= 1
    decimal = "."
    if sep != ",":
        # The first data line tells the decimal mark: a comma inside a ';'/tab-separated line is one.
        nl = raw.find(b"\n", start, stop)
        if b"," in raw[start:stop if nl < 0 else nl]:
            decimal = ","
    return _Layout(header, skip, sep, decimal, raw, start, stop)


class _LineNumbers:
    """File line of a 0-based data row when the data lines follow the header without gaps."""

    def __init__(self, first: int) -> None:
        self.first = first

    def __getitem__(self, row: int) -> int:
        return self.first + row


def _parse_fast(layout: _Layout) -> tuple[Any, Any] | None:
    """Parse a well-formed CSV body with pyarrow: a table of float64 columns and the file line of each row.

    Returns ``None`` when the body is not plain (a blank line inside, a cell that is not a number, a
    ragged row, pyarrow missing ...): the exact reader then finds the first broken cell and names it,
    so both readers give the same messages.
    """
    try:
        import pyarrow as pa
        import pyarrow.csv as pacsv
    except ImportError:  # pragma: no cover - pyarrow is a dependency; the exact reader still works
        return None
    raw, start, end = layout.raw, layout.start, layout.end
    first_line = layout.skip + 2
    lines: Any = _LineNumbers(first_line)
    if raw.find(b"#", start, end) >= 0:  # comment lines inside the data: drop them, keep each row's file line
        kept, numbers = [], []
        for i, line in enumerate(raw[start:end].split(b"\n")):
            if not line.lstrip().startswith(b"#"):
                kept.append(line)
                numbers.append(first_line + i)
        raw = b"\n".join(kept).rstrip()
        start, end = 0, len(raw)
        lines = np.asarray(numbers, dtype=np.int64)
    if end <= start:
        return None
    names = layout.header
    try:
        table = pacsv.read_csv(
            pa.py_buffer(raw).slice(start, end - start),
            read_options=pacsv.ReadOptions(column_names=names),
            # A blank line inside the data is then a one-field row: refused, and named by the exact reader.
            parse_options=pacsv.ParseOptions(delimiter=layout.sep, ignore_empty_lines=False),
            convert_options=pacsv.ConvertOptions(
                column_types={c: pa.float64() for c in names}, null_values=[], strings_can_be_null=False,
                quoted_strings_can_be_null=False, decimal_point=layout.decimal),
        )
    except (pa.ArrowException, ValueError):
        return None
    if isinstance(lines, np.ndarray) and len(lines) != table.num_rows:
        return None  # a quoted line break: leave it to the exact reader
    return table, lines


def _fast_columns(table: Any) -> dict[str, np.ndarray] | None:
    """The table's columns as float64 arrays, or ``None`` if a value is not finite (the exact reader names it)."""
    arrays: dict[str, np.ndarray] = {}
    for c in list(table.column_names):
        # One column at a time, each dropped from the table once copied: the log is in memory once.
        a = np.ascontiguousarray(table.column(c).to_numpy(), dtype=np.float64)
        table = table.drop_columns([c])
        if not np.isfinite(a).all():
            return None
        arrays[c] = a
    return arrays


def _read_csv_cells(csv_path: Path, layout: _Layout) -> tuple[list[str], list[list[str]], list[int]]:
    """Header, rows of raw cell strings and the file line of each row (the exact, slow reader)."""
    try:
        text = layout.body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(csv_path, None, f"unreadable CSV ({exc})") from None
    header = layout.header
    rows: list[list[str]] = []
    lines: list[int] = []
    first = layout.skip + 2
    try:
        for i, line in enumerate(text.split("\n")):
            line = line.rstrip("\r")
            if line.lstrip().startswith("#"):
                continue
            rec = next(csv.reader([line], delimiter=layout.sep)) if line else []
            if layout.decimal == ",":
                rec = [c.replace(",", ".") for c in rec]
            rows.append(rec)
            lines.append(first + i)
    except csv.Error as exc:
        raise InputError(csv_path, None, f"unreadable CSV ({exc})") from None
    while rows and not any(c.strip() for c in rows[-1]):  # trailing blank lines
        rows.pop()
        lines.pop()
    for i, rec in enumerate(rows):
        if len(rec) != len(header):
            if not rec or not any(c.strip() for c in rec):
                what = "blank line inside the data"
            else:
                what = f"unreadable CSV row: {len(rec)} fields, the header has {len(header)}"
                if layout.sep == "," and len(rows[0]) > len(header):
                    what += ("; every row has more fields than the header: decimal commas in a ','-separated "
                             "file? (pneuid reads decimal commas only with ';' or tab as the separator)")
            raise InputError(csv_path, f"row {i + 1} (line {lines[i]})", what)
    return header, rows, lines


_DECIMAL_COMMA = re.compile(r"[+-]?\d*,\d+([eE][+-]?\d+)?")


def _parse_cells(cells: list[str]) -> tuple[np.ndarray | None, int, str]:
    """Parse a column of strings exactly; ``(array, -1, "")`` or ``(None, bad_row, problem)``."""
    try:
        a = np.array([float(s) for s in cells], dtype=np.float64)
    except ValueError:
        a = None
    if a is not None:
        bad = np.flatnonzero(~np.isfinite(a))
        if not bad.size:
            return a, -1, ""
    for i, s in enumerate(cells):
        text = s.strip()
        if not text:
            return None, i, "empty cell (every sample needs a value)"
        try:
            v = float(text)
        except ValueError:
            hint = (" (a decimal comma? pneuid reads decimal commas only with ';' or tab as the separator)"
                    if _DECIMAL_COMMA.fullmatch(text) else "")
            return None, i, f"not a number: {s!r}{hint}"
        if math.isnan(v):
            return None, i, f"NaN value ({s!r}); every sample needs a finite value"
        if math.isinf(v):
            return None, i, f"infinite value ({s!r})"
    raise AssertionError("unreachable")  # pragma: no cover


def load_run(path: str | Path, sidecar: str | Path | None = None) -> Run:
    """Read and validate a logged run.

    Parameters
    ----------
    path : str or Path
        The run's CSV (``bench_01.csv``), its sidecar (``bench_01.toml``) or its stem (``bench_01``);
        or a DAQ file (``.mat`` v5/v7.3, ``.tdms``, ``.mf4``/``.mdf``), read by :mod:`pneuid.daq.readers`.
    sidecar : str or Path, optional
        The sidecar TOML (default: the one of the same stem). A sidecar with a ``[channels]`` table (the
        channel map, :mod:`pneuid.daq.channels`) maps the file's channels and units onto the contract
        columns; a DAQ file without one has its channels looked up by the contract's names.

    Returns
    -------
    Run
        ``data`` holds exactly the contract columns as float64 (parsed exactly from the text), ``meta``
        the sidecar; a blocked run without ``x_blocked_m`` gets ``x_blocked_m = 0.0``.

    Raises
    ------
    InputError
        One clear line for the first broken rule: missing CSV or sidecar, unreadable CSV, missing,
        duplicated or unknown column, empty/NaN/non-numeric cell, fewer than 2 rows, time not strictly
        increasing or not uniform (tolerance 1e-6 of the step, or what the printed precision of the
        times excuses), pressures not positive or looking like gauge pressure, bar or kPa, or above
        1.5 x supply, commands outside [-1, 12] V, position outside the stroke (+1 %),
        missing/unknown/mistyped sidecar table or key, non-positive geometry, supply not above ambient,
        ``x_blocked_m`` contradicting an ``x_m`` column or the stroke, and the plausibility checks of
        :mod:`pneuid.plausibility` (values no pneumatic stage has, chambers above supply or below
        ambient beyond sensor noise, a sample step too slow for the valves); for a file read through
        the channel map also its problems (:func:`pneuid.daq.channels.apply_map`: a unit not of its
        column's quantity, a channel name not in the file, a missing required channel, no time base)
        and an unreadable DAQ file or a missing optional reader (``pip install "pneuid[daq]"``).

    Warns
    -----
    PlausibilityWarning
        A borderline value (see :mod:`pneuid.plausibility`).

    Notes
    -----
    The CSV may be ``,``-, ``;``- or tab-separated (decimal commas with ``;`` or tab), start with a
    UTF-8 byte-order mark and carry ``#`` comment lines; it is parsed by pyarrow, and a file that
    pyarrow does not read cleanly is read again cell by cell to name its first broken cell.
    """
    checks.path(path)  # the API refuses what the command line refuses
    csv_path, toml_path = run_paths(path)
    toml_path = toml_path if sidecar is None else Path(sidecar)
    if not csv_path.is_file():
        raise InputError(csv_path, None, "file not found" if not csv_path.exists() else "not a file")
    if not toml_path.is_file():
        raise InputError(toml_path, None, "sidecar file not found (every run needs a .toml of the same stem)")
    raw_meta = read_toml(toml_path)
    if csv_path.suffix.lower() != ".csv" or "channels" in raw_meta:
        return _load_mapped(csv_path, toml_path, raw_meta)
    meta = RunMeta.from_dict(raw_meta, source=toml_path)

    try:
        raw = csv_path.read_bytes()
    except OSError as exc:
        raise InputError(csv_path, None, f"unreadable CSV ({exc})") from None
    layout = _layout(raw, csv_path)
    del raw  # the layout holds the only reference: released once parsed
    header = layout.header
    _check_columns(header, csv_path)
    meta = _check_blocked(header, meta, toml_path)

    fast = _parse_fast(layout)
    got: dict[str, np.ndarray] | None = None
    if fast is not None:
        layout = None  # type: ignore[assignment]  # the file's bytes are not needed any more
        table, lines = fast
        del fast
        got = _fast_columns(table)
        del table
        if got is None:  # a NaN or infinite cell: read the file again, cell by cell, to name it
            layout = _layout(csv_path.read_bytes(), csv_path)
    if got is not None:
        arrays = got
        if len(arrays["time_s"]) < 2:
            raise InputError(csv_path, "data rows", f"{len(arrays['time_s'])} data row(s); a run needs at least 2")
    else:
        header, rows, lines = _read_csv_cells(csv_path, layout)
        if len(rows) < 2:
            raise InputError(csv_path, "data rows", f"{len(rows)} data row(s); a run needs at least 2")
        arrays = {}
        first: tuple[int, int, str, str] | None = None
        for j, name in enumerate(header):
            a, r, problem = _parse_cells([rec[j] for rec in rows])
            if a is None:
                if first is None or (r, j) < first[:2]:
                    first = (r, j, name, problem)
            else:
                arrays[name] = a
        if first is not None:
            r, _, name, problem = first
            raise InputError(csv_path, _cell(r, name, lines), problem)
    layout = None  # type: ignore[assignment]
    _check_numbers(arrays, meta, csv_path, lines)
    data = pd.DataFrame({c: arrays.pop(c) for c in CSV_COLUMNS if c in arrays}, copy=False)
    return Run(path=csv_path, data=data, meta=meta)


def _load_mapped(path: Path, toml_path: Path, raw: dict[str, Any]) -> Run:
    """A run read through the channel map (:mod:`pneuid.daq`), then checked as a contract CSV is."""
    from pneuid.daq import channels, readers

    cmap, rest = channels.split_sidecar(raw, str(toml_path), CSV_COLUMNS)
    meta = RunMeta.from_dict(rest, source=toml_path)
    mapped = channels.apply_map(readers.read_channels(path), cmap, meta.p_ambient_Pa, REQUIRED_COLUMNS,
                                OPTIONAL_COLUMNS, str(toml_path))
    meta = _check_blocked(list(mapped.arrays), meta, toml_path)
    try:
        _check_numbers(mapped.arrays, meta, path, None)
    except InputError as exc:
        raise channels.annotate(exc, mapped) from None
    data = pd.DataFrame({c: mapped.arrays[c] for c in CSV_COLUMNS if c in mapped.arrays})
    return Run(path=path, data=data, meta=meta, conversions=mapped.notes)





def save_run(run_or_frame: Run | pd.DataFrame, meta: RunMeta | None, path: str | Path) -> Path:
    """Validate a run and write its CSV and TOML sidecar atomically.

    Parameters
    ----------
    run_or_frame : Run or pandas.DataFrame
        The samples (contract columns, SI, absolute Pa).
    meta : RunMeta or None
        Conditions and geometry; ``None`` takes ``run_or_frame.meta`` (a :class:`Run` only).
    path : str or Path
        Target CSV, TOML or stem; both ``<stem>.csv`` and ``<stem>.toml`` are written.

    Returns
    -------
    Path
        The CSV written (``load_run`` of it returns the same numbers bit for bit: floats are written as
        their shortest round-trip repr).

    Raises
    ------
    InputError
        If the run breaks the contract (nothing is written), or ``notes`` cannot be written as TOML.

    Notes
    -----
    Both files are written to temporary files beside the targets and renamed into place; if either
    write or rename fails, neither new file is left behind and a sidecar that was overwritten is
    restored.
    """
    import tomli_w

    csv_path, toml_path = run_paths(path)
    if isinstance(run_or_frame, Run):
        frame = run_or_frame.data
        meta = run_or_frame.meta if meta is None else meta
    else:
        frame = run_or_frame
        if meta is None:
            raise TypeError("save_run needs meta when given a DataFrame")
    source = f"run to save as {csv_path}"
    if "x_m" not in frame.columns and meta.x_blocked_m is None:
        meta = dataclasses.replace(meta, x_blocked_m=0.0)
    data = validate_frame(frame, meta, source)

    try:
        toml_bytes = tomli_w.dumps(to_toml_plain(meta.to_dict())).encode("utf-8")
    except (TypeError, ValueError) as exc:
        raise InputError(source, "[notes]", f"cannot be written as TOML ({exc})") from None
    columns = [[repr(x) for x in data[c].to_numpy().tolist()] for c in data.columns]
    csv_text = ",".join(data.columns) + "\n" + "".join(",".join(r) + "\n" for r in zip(*columns))

    old_toml = toml_path.read_bytes() if toml_path.is_file() else None
    toml_done = False
    try:
        with atomic_open(csv_path, "w") as fc:
            fc.write(csv_text)
            with atomic_open(toml_path, "wb", encoding=None) as ft:
                ft.write(toml_bytes)
            toml_done = True
    except BaseException:
        if toml_done:  # the CSV rename failed after the sidecar was replaced: undo the sidecar
            if old_toml is None:
                try:
                    os.unlink(toml_path)
                except FileNotFoundError:
                    pass
            else:
                with atomic_open(toml_path, "wb", encoding=None) as ft:
                    ft.write(old_toml)
        raise
    return csv_path


# --------------------------------------------------------------------------------------------------
# the runs of a fit
# --------------------------------------------------------------------------------------------------
def _fit_run_list(runs: Any, what: str) -> list[Run]:
    """Runs given as a Run, a path, or a sequence of them, loaded; anything else is one InputError line."""
    if runs is None:
        return []
    if isinstance(runs, (str, os.PathLike, Run)):
        runs = [runs]
    elif isinstance(runs, (pd.DataFrame, Mapping)) or not isinstance(runs, Sequence):
        raise checks.ArgumentError(what, None, "expected a Run, a path to a run, or a list of them; got "
                                               f"{type(runs).__name__}")
    out: list[Run] = []
    for i, r in enumerate(runs):
        if isinstance(r, (str, os.PathLike)):
            out.append(load_run(r))
        elif isinstance(r, Run):
            out.append(r)
        else:
            raise checks.ArgumentError(what, f"[{i}]", f"expected a Run or a path to a run; got {type(r).__name__}")
    return out


def check_fit_runs(runs: Any, validate: Any = None, *, fit: str, plant: Any = None) -> tuple[list[Run], list[Run]]:
    """Load the runs of a fit and check what their data show before any work (docs/design.md §3.1).

    Parameters
    ----------
    runs, validate : Run, path, or a sequence of them
        The training and held-out runs (``validate`` may be ``None``).
    fit : str
        ``"valve"`` (``fit_valve``: :func:`pneuid.plausibility.bench_run_findings` of each run) or ``"stage"``
        (``fit_stage``: :func:`pneuid.plausibility.free_run_findings` of each free-piston run, its sample
        step against the plant's T_s).
    plant : PlantConfig, optional
        The stage fit's start plant (its ``timing.ts_s``; default 1 ms).

    Returns
    -------
    runs, validate : list of Run

    Raises
    ------
    InputError
        A run that is not a Run or a path, and the first data finding of
        :func:`pneuid.plausibility.fit_set_findings` and the per-run checks that the run's sidecar does
        not accept (one line naming the file, the column and the problem).

    Warns
    -----
    PlausibilityWarning
        A borderline finding.
    """
    train = _fit_run_list(runs, "runs")
    held = _fit_run_list(validate, "validate")
    every = [*train, *held]
    names = [plausibility._name(r, f"run{i + 1}") for i, r in enumerate(every)]
    for r, f in plausibility.fit_set_findings(every, names, fit, len(train)):
        plausibility.report([f], names[every.index(r)], r.meta.accept)
    ts = getattr(getattr(plant, "timing", None), "ts_s", None) or 1.0e-3
    for r, name in zip(every, names):
        if fit == "stage" and r.blocked:
            continue  # fit-stage refuses a blocked run with its own message
        found = plausibility.bench_run_findings(r) if fit == "valve" else plausibility.free_run_findings(r, ts)
        if fit == "valve" and plausibility.swapped_labels_explain(r, found):
            found = [f for f in found if f.key not in ("offset", "blocked_motion")]  # fit-valve names the swap
        plausibility.report(found, name, r.meta.accept)
    return train, held
