"""The sidecar's channel map: which channel of a logged file is which contract column, in what unit.

A run's sidecar may carry a ``[channels]`` table (docs/design.md §3.1)::

    [channels]
    p1_Pa = { name = "P_A", unit = "bar", gauge = true }    # gauge: + [conditions].p_ambient_Pa
    x_m = { name = "enc", unit = "counts", resolution_m = 1e-7 }
    u1_in_V = { name = "AO0" }                               # unit: the file's, else V
    time_s = { name = "t", unit = "ms" }                     # absent: the file's own time base
    step_s = 1e-3                                            # resample onto this step

A column the map does not name is looked up by its own name (``u2_out_V``); ``x_m`` may be absent (a
blocked-piston run). A unit comes from the map, else from the file (a TDMS ``unit_string``, an MDF
channel's unit, a CSV header ``P_A [bar]``), else it is the column's SI unit. :func:`apply_map` turns
the channels into the contract's SI columns and, when the channels do not share one uniform time
base (or ``step_s`` asks for another step), interpolates them linearly onto one uniform step: ``step_s``,
else the step of the fastest channel, over the span all channels cover. Every conversion and the
resampling are stated in :attr:`Mapped.notes`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pneuid import tables
from pneuid.daq import units
from pneuid.daq.readers import Channel, ChannelTable
from pneuid.errors import InputError

__all__ = ["EXTRA_COLUMNS", "MAP_TABLE", "STEP_KEY", "ChannelMap", "ChannelSpec", "Mapped", "MappedColumn",
           "annotate", "apply_map", "parse_map", "split_sidecar"]

MAP_TABLE = "channels"
"""The sidecar table of the channel map."""
STEP_KEY = "step_s"
"""The key of ``[channels]`` giving the uniform step to resample onto [s]."""
EXTRA_COLUMNS: tuple[str, ...] = ("x_ref_m",)
"""Columns the map may name besides the run's: the scan reference (``pneuid learn`` needs it; ``inspect``
reports it); they are converted but are not part of a :class:`~pneuid.data.Run`."""
_ENTRY_KEYS = ("name", "unit", "gauge", "resolution_m", "offset_m")
UNIFORM_RTOL = 1e-6
"""Relative spread of the steps under which a shared time base counts as uniform (the loader's own tolerance)."""


@dataclass(frozen=True)
class ChannelSpec:
    """One entry of the channel map.

    Parameters
    ----------
    column : str
        The contract column (``p1_Pa``, ``x_m``, ``time_s`` …).
    name : str
        The channel's name in the file.
    unit : str or None
        Its unit as the map states it (``None``: the file's, else the column's SI unit).
    gauge : bool
        A pressure logged relative to ambient: ``[conditions].p_ambient_Pa`` is added.
    resolution_m : float or None
        Metres per count of an encoder channel (``unit = "counts"``).
    offset_m : float
        Added to a position after scaling [m] (the encoder's zero is not mid-stroke).
    explicit : bool
        ``False`` for a column the map does not name (looked up by its own name).
    """

    column: str
    name: str
    unit: str | None = None
    gauge: bool = False
    resolution_m: float | None = None
    offset_m: float = 0.0
    explicit: bool = True


@dataclass(frozen=True)
class ChannelMap:
    """The ``[channels]`` table of a sidecar: an entry per mapped column and the resampling step.

    Parameters
    ----------
    specs : dict
        Column → :class:`ChannelSpec`.
    step_s : float or None
        The uniform step to resample onto [s] (``None``: the fastest channel's when resampling is needed).
    source : str
        The sidecar.
    """

    specs: dict[str, ChannelSpec] = field(default_factory=dict)
    step_s: float | None = None
    source: str = "<sidecar>"


def split_sidecar(raw: Mapping[str, Any], source: str, columns: Sequence[str]) -> tuple[ChannelMap | None, dict[str, Any]]:
    """The channel map of a parsed sidecar (``None`` when it has none) and the rest of its tables."""
    rest = {k: v for k, v in raw.items() if k != MAP_TABLE}
    if MAP_TABLE not in raw:
        return None, rest
    return parse_map(raw[MAP_TABLE], source, columns), rest


def parse_map(table: Any, source: str, columns: Sequence[str]) -> ChannelMap:
    """Check a ``[channels]`` table.

    Parameters
    ----------
    table : mapping
        The table as parsed.
    source : str
        The sidecar, named in messages.
    columns : sequence of str
        The contract columns (the map may also name :data:`EXTRA_COLUMNS`).

    Raises
    ------
    InputError
        ``[channels].<key>``: a key that is no column, an entry that is not a table, an unknown entry
        key, a wrong type, a unit that is not one of the column's quantity, ``gauge`` on a column that
        is no pressure, ``resolution_m`` or ``offset_m`` on one that is no position.
    """
    where = f"[{MAP_TABLE}]"
    tab = tables.table(table, source, where)
    allowed = (*columns, *EXTRA_COLUMNS)
    tables.check_keys(tab, (*allowed, STEP_KEY), source, where)
    step = None
    if STEP_KEY in tab:
        step = tables.number(tab[STEP_KEY], source, tables.key(where, STEP_KEY), gt=0.0)
    specs: dict[str, ChannelSpec] = {}
    for col in allowed:
        if col not in tab:
            continue
        fld = tables.key(where, col)
        entry = tab[col]
        if isinstance(entry, str):  # p1_Pa = "P_A": the name alone
            entry = {"name": entry}
        entry = tables.table(entry, source, fld)
        tables.check_keys(entry, _ENTRY_KEYS, source, fld)
        kind = units.kind_of(col)
        name = tables.string(entry.get("name", col), source, tables.key(fld, "name"), non_empty=True).strip()
        unit = None
        if "unit" in entry:
            unit = tables.string(entry["unit"], source, tables.key(fld, "unit"), non_empty=True).strip()
            try:
                units.factor(unit, kind)
            except ValueError as exc:
                raise InputError(source, tables.key(fld, "unit"), f"{exc} for {col}") from None
        gauge = False
        if "gauge" in entry:
            gauge = tables.boolean(entry["gauge"], source, tables.key(fld, "gauge"))
            if kind != "pressure":
                raise InputError(source, tables.key(fld, "gauge"), f"only a pressure is gauge or absolute, not {col}")
        res = None
        offset = 0.0
        for key in ("resolution_m", "offset_m"):
            if key in entry and kind != "length":
                raise InputError(source, tables.key(fld, key), f"applies to a position, not {col}")
        if "resolution_m" in entry:
            res = tables.number(entry["resolution_m"], source, tables.key(fld, "resolution_m"), gt=0.0)
            if unit is not None and unit != units.COUNTS:
                raise InputError(source, tables.key(fld, "resolution_m"),
                                 f"given, but the unit is {unit!r}: a resolution scales unit = \"counts\"")
        if "offset_m" in entry:
            offset = tables.number(entry["offset_m"], source, tables.key(fld, "offset_m"))
        if unit == units.COUNTS and res is None:
            raise InputError(source, tables.key(fld, "resolution_m"),
                             "missing: unit \"counts\" needs the encoder's resolution in metres per count")
        specs[col] = ChannelSpec(col, name, unit, gauge, res, offset)
    return ChannelMap(specs, step, source)


@dataclass(frozen=True)
class MappedColumn:
    """How one contract column was read.

    Parameters
    ----------
    column : str
        The contract column.
    channel : Channel
        The file's channel.
    unit : str
        The unit it was read in.
    unit_from : str
        ``"sidecar"``, ``"file"`` or ``"assumed"`` (neither states one: the column's SI unit).
    note : str
        One line: source, unit, conversion.
    """

    column: str
    channel: Channel
    unit: str
    unit_from: str
    note: str


@dataclass(frozen=True)
class Mapped:
    """The contract columns read from a file through the channel map.

    Parameters
    ----------
    arrays : dict
        Column → float64 samples in SI (``time_s`` and the mapped run columns), all on one time base.
    extras : dict
        :data:`EXTRA_COLUMNS` found, on the same time base.
    columns : dict
        Column → :class:`MappedColumn` (``time_s`` when it came from a channel).
    time_base : str
        Where the time came from.
    resampled : bool
        True if the channels were interpolated onto a new uniform step.
    step_s : float
        The median step of ``time_s`` [s].
    notes : tuple of str
        Every conversion and the resampling, one line each (what :attr:`pneuid.data.Run.conversions` holds).
    """

    arrays: dict[str, np.ndarray]
    extras: dict[str, np.ndarray]
    columns: dict[str, MappedColumn]
    time_base: str
    resampled: bool
    step_s: float
    notes: tuple[str, ...]


def _unit_for(spec: ChannelSpec, ch: Channel, kind: str, table: ChannelTable, sidecar: str) -> tuple[str, str, float | None]:
    if spec.unit is not None:
        unit, origin = spec.unit, "sidecar"
    elif ch.unit is not None:
        unit, origin = ch.unit, "file"
    else:
        unit, origin = units.SI_UNIT[kind], "assumed"
    try:
        f = units.factor(unit, kind)
    except ValueError as exc:
        # only the file's unit can be wrong here (the map's was checked when it was read)
        raise InputError(table.path, f"channel {ch.name!r}",
                         f"{exc} for {spec.column}; state the unit in {sidecar} [channels].{spec.column}.unit") from None
    if f is None and spec.resolution_m is None:
        raise InputError(sidecar, f"[{MAP_TABLE}].{spec.column}.resolution_m",
                         f"missing: channel {ch.name!r} is in counts, which need the encoder's resolution in metres per count")
    if f is not None and spec.resolution_m is not None:
        raise InputError(sidecar, f"[{MAP_TABLE}].{spec.column}.resolution_m",
                         f"given, but channel {ch.name!r} is in {unit!r}: a resolution scales counts")
    return unit, origin, f


def _fmt(x: float) -> str:
    return f"{x:.10g}"


def apply_map(table: ChannelTable, cmap: ChannelMap | None, p_ambient_Pa: float, required: Sequence[str],
              optional: Sequence[str], sidecar: str) -> Mapped:
    """Read the contract columns from ``table`` through ``cmap`` and put them on one uniform time base.

    Parameters
    ----------
    table : ChannelTable
        The file's channels (:func:`pneuid.daq.readers.read_channels`).
    cmap : ChannelMap or None
        The sidecar's map; ``None``: every column is looked up by its own name.
    p_ambient_Pa : float
        Ambient pressure p_a [Pa abs], added to a gauge pressure.
    required, optional : sequence of str
        The run's required columns (``time_s`` first) and its optional ones (``x_m``).
    sidecar : str
        The sidecar, named in messages about the map.

    Returns
    -------
    Mapped

    Raises
    ------
    InputError
        A mapped name not in the file or naming several channels, a required channel missing, a unit
        of the file that is none of its column's quantity, counts without a resolution, a NaN or
        infinite sample, channels of different lengths on one time channel, no time base, time bases
        that do not increase or do not overlap.
    """
    specs = dict(cmap.specs) if cmap is not None else {}
    step_req = cmap.step_s if cmap is not None else None
    where = f"[{MAP_TABLE}]"
    chosen: dict[str, tuple[ChannelSpec, Channel]] = {}
    for col in (*required, *optional, *EXTRA_COLUMNS):
        spec = specs.get(col) or ChannelSpec(col, col, explicit=False)
        try:
            ch = table.find(spec.name)
        except KeyError as exc:
            msg = exc.args[0]
            if spec.explicit:
                raise InputError(sidecar, f"{where}.{col}.name", msg) from None
            if col in required and col != "time_s":
                raise InputError(sidecar, f"{where}.{col}", f"missing required channel: the map does not name it, and {msg}")
            continue
        chosen[col] = (spec, ch)

    values: dict[str, np.ndarray] = {}
    info: dict[str, MappedColumn] = {}
    notes: list[str] = []
    for col, (spec, ch) in chosen.items():
        if col == "time_s":
            continue
        kind = units.kind_of(col)
        unit, origin, f = _unit_for(spec, ch, kind, table, sidecar)
        v = ch.values * (spec.resolution_m if f is None else f)
        stated = {"sidecar": "unit from the sidecar", "file": "unit from the file"}.get(origin, "no unit stated: taken as SI")
        how = f"{col} <- {ch.name!r} in {unit} ({stated})"
        if f is None:
            how += f", x {_fmt(spec.resolution_m or 0.0)} m per count"
        elif f != 1.0:
            how += f", x {_fmt(f)}"
        if spec.offset_m:
            v = v + spec.offset_m
            how += f", + {_fmt(spec.offset_m)} m"
        if spec.gauge:
            v = v + p_ambient_Pa
            how += f", gauge: + p_ambient_Pa {_fmt(p_ambient_Pa)} Pa"
        if ch.conversion:
            how += f"; the file's {ch.conversion}"
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            i = int(bad[0])
            raw = ch.values[i]
            raise InputError(table.path, f"channel {ch.name!r} ({col}), sample {i + 1}",
                             "NaN value (or not a number)" if np.isnan(raw) else f"infinite value ({raw!r})")
        values[col] = v
        info[col] = MappedColumn(col, ch, unit, origin, how)
        notes.append(how)

    # ---- the time base of each channel
    times: dict[str, np.ndarray] = {}
    if "time_s" in chosen:
        spec, ch = chosen["time_s"]
        unit, origin, f = _unit_for(spec, ch, "time", table, sidecar)
        t = ch.values * float(f or 1.0)
        if not np.all(np.isfinite(t)):
            i = int(np.flatnonzero(~np.isfinite(t))[0])
            raise InputError(table.path, f"channel {ch.name!r} (time_s), sample {i + 1}", "not a finite time")
        for col, v in values.items():
            if len(v) != len(t):
                raise InputError(sidecar, f"{where}.time_s",
                                 f"channel {ch.name!r} has {len(t)} samples, {info[col].channel.name!r} ({col}) "
                                 f"has {len(v)}: a time channel must be as long as the channels it times")
            times[col] = t
        time_base = f"time_s <- {ch.name!r} in {unit}" + (f", x {_fmt(f)}" if f not in (None, 1.0) else "")
        info["time_s"] = MappedColumn("time_s", ch, unit, origin, time_base)
    else:
        bases = set()
        for col, v in values.items():
            ch = info[col].channel
            if ch.time_s is not None:
                times[col] = ch.time_s
                bases.add(ch.time_base or "the file's")
            elif step_req is not None:
                times[col] = np.arange(len(v)) * step_req
                bases.add(f"{where}.{STEP_KEY} from the first sample")
            else:
                raise InputError(sidecar, f"{where}.time_s",
                                 f"not given, and channel {ch.name!r} ({col}) has no time base in {table.path.name}: "
                                 f"map time_s to a channel, or give {where}.{STEP_KEY}")
        time_base = "time_s <- the file's own time base (" + "; ".join(sorted(bases)) + ")"
    notes.insert(0, time_base)

    # ---- one uniform time base
    cols = list(values)
    t_first = times[cols[0]]
    shared = all(times[c] is t_first or (len(times[c]) == len(t_first) and np.array_equal(times[c], t_first))
                 for c in cols)
    resampled = False
    if shared:
        steps = np.diff(t_first)
        med = float(np.median(steps)) if steps.size else 0.0
        uniform = steps.size > 0 and med > 0 and float(np.max(np.abs(steps - med))) <= UNIFORM_RTOL * med
        if step_req is None or (uniform and abs(med - step_req) <= UNIFORM_RTOL * step_req):
            t = np.array(t_first, dtype=np.float64)
        else:
            t, values, note = _resample(times, values, info, step_req, table)
            notes.append(note)
            resampled = True
    else:
        t, values, note = _resample(times, values, info, step_req, table)
        notes.append(note)
        resampled = True
    arrays = {"time_s": t, **{c: values[c] for c in cols if c not in EXTRA_COLUMNS}}
    extras = {c: values[c] for c in cols if c in EXTRA_COLUMNS}
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return Mapped(arrays, extras, info, time_base, resampled, step, tuple(notes))


def _resample(times: dict[str, np.ndarray], values: dict[str, np.ndarray], info: dict[str, MappedColumn],
              step: float | None, table: ChannelTable) -> tuple[np.ndarray, dict[str, np.ndarray], str]:
    """Interpolate every channel linearly onto one uniform grid over the span they all cover."""
    rates = {}
    for c, t in times.items():
        d = np.diff(t)
        if d.size == 0 or not np.all(d > 0):
            i = int(np.flatnonzero(d <= 0)[0]) + 1 if d.size else 0
            raise InputError(table.path, f"channel {info[c].channel.name!r} ({c}), sample {i + 1}",
                             "its time base does not strictly increase: the channels cannot be resampled onto one step")
        rates[c] = float(np.median(d))
    fastest = min(rates, key=lambda c: rates[c])
    dt = step if step is not None else rates[fastest]
    t0 = max(float(t[0]) for t in times.values())
    t1 = min(float(t[-1]) for t in times.values())
    n = int(np.floor((t1 - t0) / dt * (1.0 + 1e-12))) + 1 if t1 > t0 else 0
    if n < 2:
        raise InputError(table.path, None, f"the channels' time bases overlap over {max(t1 - t0, 0.0):g} s only: "
                                           "nothing to resample onto one step")
    grid = t0 + dt * np.arange(n)
    out = {c: np.interp(grid, times[c], v) for c, v in values.items()}
    why = f"[{MAP_TABLE}].{STEP_KEY}" if step is not None else \
        f"the step of the fastest channel, {info[fastest].channel.name!r} ({fastest})"
    listed = ", ".join(f"{c} {1.0 / r:.6g} Hz" for c, r in rates.items())
    note = (f"resampled by linear interpolation onto a uniform {dt:.6g} s step ({why}) over "
            f"{t0:.6g}..{grid[-1]:.6g} s ({n} samples); the channels' rates: {listed}")
    return grid, out, note


_ROW = re.compile(r"row (\d+) \(line \d+\)")


def annotate(exc: InputError, mapped: Mapped) -> InputError:
    """The loader's error about a mapped column, with the channel it was read from (rows become samples)."""
    fld = exc.field or ""
    fld = _ROW.sub(lambda m: f"sample {m.group(1)}", fld)
    problem = exc.problem
    for col, mc in mapped.columns.items():
        if re.search(rf"\b{re.escape(col)}\b", fld):
            stated = "stated by the sidecar" if mc.unit_from == "sidecar" else \
                "stated by the file" if mc.unit_from == "file" else "no unit stated"
            problem += f" [read from channel {mc.channel.name!r} in {mc.unit}, {stated}]"
            break
    return InputError(exc.source, fld or None, problem)
