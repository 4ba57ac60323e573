"""The channels of a logged file, whatever wrote it: CSV, MATLAB ``.mat`` (v5, v7.3), LabVIEW TDMS, ASAM MDF4.

:func:`read_channels` picks the reader by the file's suffix and returns a :class:`ChannelTable`: every
numeric channel with the name the file gives it, the unit the file states (if any) and its own time
base (if it has one), in seconds. Which channel is which contract column, and in what unit, is the
channel map's business (:mod:`pneuid.daq.channels`); nothing here converts a unit but a time base's.

Formats (docs/design.md §3.1):

* ``.csv``: any column names; a header cell ``name [unit]`` or ``name (unit)`` states a unit; ``,``,
  ``;`` or tab separated (decimal commas with ``;`` or tab), ``#`` comment lines skipped.
* ``.mat`` v5 (scipy.io) and v7.3 (an HDF5 file with MATLAB's 512-byte header, read with h5py):
  variables, or a struct of them, as vectors (a matrix gives its columns ``name(1)``, ``name(2)``, …);
  a struct with ``Time`` and ``Data`` fields (a ``timeseries`` or a
  ``Simulink.SimulationData.Dataset`` element exported to arrays, optional ``Name`` and ``Units``; or
  ``{Name, Values: {Time, Data}}``); a
  Simulink "structure with time" (``time`` and ``signals(i).values``, ``.label``).
* ``.tdms`` (npTDMS): channels ``group/channel`` with their ``unit_string`` property; the waveform
  properties ``wf_increment``/``wf_start_offset`` are a channel's time base.
* ``.mf4``/``.mdf`` (asammdf): channels by name with their unit, the file's conversions applied; each
  channel group's master channel is its time base.

A vector named ``time``, ``t``, ``tout``, ``time_s`` or ``timestamps`` (any case) beside others of its
length is their time base (CSV columns, a struct's fields, a TDMS group's channels).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pneuid.daq import units
from pneuid.errors import InputError

__all__ = ["EXTRA_HINT", "SUFFIXES", "TIME_NAMES", "Channel", "ChannelTable", "read_channels"]

SUFFIXES: dict[str, str] = {".csv": "CSV", ".mat": "MATLAB", ".tdms": "TDMS", ".mf4": "MDF", ".mdf": "MDF"}
"""File suffix (lower case) → format read."""

EXTRA_HINT = 'pip install "pneuid[daq]"'
"""How to install the optional readers."""

TIME_NAMES = frozenset({"time", "t", "tout", "time_s", "timestamps"})
"""Names (any case) of a vector taken for the time base of the others of its length."""

_MAT73_MAGIC = b"MATLAB 7.3"
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_HEADER_UNIT = re.compile(r"^(.*?)\s*[\[(]\s*([^\])]*?)\s*[\])]\s*$")


@dataclass(frozen=True, eq=False)  # compared by identity: its fields hold arrays
class Channel:
    """One channel of a logged file.

    Parameters
    ----------
    name : str
        Its full name in the file (``P_A``, ``run.P_A``, ``Pressures/P_A``); the channel map may give
        this or :attr:`short`.
    values : numpy.ndarray
        The samples, float64, in the file's unit (an MDF conversion applied).
    unit : str or None
        The unit the file states, ``None`` when it states none.
    time_s : numpy.ndarray or None
        Its own time base [s], ``None`` when the file gives it none.
    time_base : str or None
        Where :attr:`time_s` comes from (``"TDMS wf_increment"``, ``"vector 'tout'"`` …).
    conversion : str or None
        The conversion the file applied to its raw values (MDF), for the report.
    short : str
        The last part of :attr:`name` (the channel's own name inside its group or struct).
    """

    name: str
    values: np.ndarray
    unit: str | None = None
    time_s: np.ndarray | None = None
    time_base: str | None = None
    conversion: str | None = None
    short: str = ""


@dataclass(frozen=True)
class ChannelTable:
    """Every numeric channel of one file.

    Parameters
    ----------
    path : Path
        The file.
    format : str
        What read it (``"CSV"``, ``"MATLAB v5"``, ``"MATLAB v7.3"``, ``"TDMS"``, ``"MDF 4.10"``).
    channels : tuple of Channel
    """

    path: Path
    format: str
    channels: tuple[Channel, ...]

    def names(self) -> list[str]:
        """The channels' full names, in file order."""
        return [c.name for c in self.channels]

    def find(self, name: str) -> Channel:
        """The channel called ``name`` (its full name, else its short name if only one has it).

        Raises
        ------
        KeyError
            No channel has that name, or several have it as their short name; the message lists the
            file's channels.
        """
        for c in self.channels:
            if c.name == name:
                return c
        hits = [c for c in self.channels if c.short == name]
        if len(hits) == 1:
            return hits[0]
        if hits:
            raise KeyError(f"{name!r} names {len(hits)} channels of {self.path.name} "
                           f"({', '.join(c.name for c in hits)}): give the full name")
        raise KeyError(f"no channel {name!r} in {self.path.name} (its channels: {self.listing()})")

    def has(self, name: str) -> bool:
        """True if :meth:`find` finds ``name``."""
        try:
            self.find(name)
        except KeyError:
            return False
        return True

    def listing(self, limit: int = 40) -> str:
        """The channel names for a message (the first ``limit``)."""
        names = self.names()
        more = f", … ({len(names) - limit} more)" if len(names) > limit else ""
        return (", ".join(names[:limit]) + more) if names else "none"


def _need(module: str, package: str, path: Path, what: str) -> Any:
    """Import an optional reader library, or one line naming the extra that provides it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise InputError(path, None, f"reading {what} needs the optional package {package}: {EXTRA_HINT}") from None


def read_channels(path: str | Path) -> ChannelTable:
    """Read every numeric channel of a logged file, the reader chosen by its suffix.

    Parameters
    ----------
    path : str or Path
        A ``.csv``, ``.mat``, ``.tdms``, ``.mf4`` or ``.mdf`` file.

    Returns
    -------
    ChannelTable

    Raises
    ------
    InputError
        The file is missing or unreadable, its suffix is none of these, or the library its format
        needs is not installed (``pip install "pneuid[daq]"``).
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(p, None, f"unknown log format {p.suffix!r} (pneuid reads {', '.join(SUFFIXES)})")
    if not p.is_file():
        raise InputError(p, None, "file not found" if not p.exists() else "not a file")
    reader = {".csv": _read_csv, ".mat": _read_mat, ".tdms": _read_tdms, ".mf4": _read_mdf, ".mdf": _read_mdf}[suffix]
    table = reader(p)
    if not table.channels:
        raise InputError(p, None, f"no numeric channel found in this {table.format} file")
    return table


# ---------------------------------------------------------------------------------------------- helpers
def _one_line(exc: BaseException, limit: int = 200) -> str:
    """A library's error text on one line (they may span several), shortened to ``limit`` characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short(name: str) -> str:
    return re.split(r"[./]", name)[-1]


def _numeric(a: Any) -> np.ndarray | None:
    """``a`` as a float64 array if it is a real numeric (or boolean) array with samples, else ``None``."""
    if isinstance(a, (str, bytes, Mapping)) or a is None:
        return None
    try:
        arr = np.asarray(a)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind not in "biuf" or arr.size < 2:
        return None
    return arr.astype(np.float64)


def _time_vector(a: np.ndarray | None, unit: str | None = None) -> np.ndarray | None:
    """A 1-D time vector in seconds (``unit``: its stated unit, default s), or ``None`` if it is not one."""
    if a is None:
        return None
    v = np.squeeze(a)
    if v.ndim != 1:
        return None
    try:
        f = units.factor(unit, "time") if unit else 1.0
    except ValueError:
        return None
    return v * float(f or 1.0)


def _with_time_siblings(chans: list[Channel], where: str) -> list[Channel]:
    """Give the channels of one group without a time base that of a time vector of their length among them."""
    clocks = [c for c in chans if c.short.lower() in TIME_NAMES and c.values.ndim == 1]
    if not clocks:
        return chans
    out = []
    for c in chans:
        if c.time_s is None and c not in clocks:
            for k in clocks:
                t = _time_vector(k.values, k.unit)
                if t is not None and len(t) == len(c.values):
                    c = Channel(c.name, c.values, c.unit, t, f"{where}{k.name!r}", c.conversion, c.short)
                    break
        out.append(c)
    return out


# ---------------------------------------------------------------------------------------------- CSV
def _read_csv(path: Path) -> ChannelTable:
    import pandas as pd

    try:
        raw = path.read_bytes()
        text = raw.decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"unreadable CSV ({_one_line(exc)})") from None
    lines = text.splitlines()
    head_i = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")), None)
    if head_i is None:
        raise InputError(path, None, "unreadable CSV (empty file, no header row)")
    head = lines[head_i]
    sep = "," if "," in head else ";" if ";" in head else "\t" if "\t" in head else ","
    decimal = "."
    if sep != ",":
        first = next((ln for ln in lines[head_i + 1:] if ln.strip() and not ln.lstrip().startswith("#")), "")
        decimal = "," if "," in first else "."
    import io

    try:
        frame = pd.read_csv(io.StringIO(text), sep=sep, decimal=decimal, comment="#", skip_blank_lines=True,
                            skipinitialspace=True)
    except (ValueError, pd.errors.ParserError) as exc:
        raise InputError(path, None, f"unreadable CSV ({_one_line(exc)})") from None
    chans = []
    for col in frame.columns:
        label = str(col).strip().strip('"')
        m = _HEADER_UNIT.match(label)
        name, unit = (m.group(1), m.group(2) or None) if m and m.group(1) else (label, None)
        values = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=np.float64)
        chans.append(Channel(name, values, unit, short=name))
    return ChannelTable(path, "CSV", tuple(_with_time_siblings(chans, "column ")))


# ---------------------------------------------------------------------------------------------- MATLAB
def _read_mat(path: Path) -> ChannelTable:
    with open(path, "rb") as fh:
        head = fh.read(520)
    if head.startswith(_MAT73_MAGIC) or head.startswith(_HDF5_MAGIC) or head[512:520] == _HDF5_MAGIC:
        return _read_mat73(path)
    import scipy.io

    try:
        tree = scipy.io.loadmat(str(path), simplify_cells=True)
    except NotImplementedError:  # scipy's answer to an HDF5-based file whose header does not say 7.3
        return _read_mat73(path)
    except Exception as exc:  # scipy raises MatReadError, ValueError, TypeError … on a broken file
        raise InputError(path, None, f"unreadable MATLAB file ({_one_line(exc)})") from None
    tree = {k: v for k, v in tree.items() if not k.startswith("__")}
    return ChannelTable(path, "MATLAB v5", tuple(_mat_channels(tree, "")))


def _read_mat73(path: Path) -> ChannelTable:
    h5py = _need("h5py", "h5py", path, "MATLAB v7.3 files")
    try:
        with h5py.File(path, "r") as f:
            tree = {k: _h5_value(f[k], f) for k in f if not k.startswith("#")}
    except Exception as exc:  # h5py raises OSError, KeyError, ValueError … on a broken file
        raise InputError(path, None, f"unreadable MATLAB v7.3 file ({_one_line(exc)})") from None
    return ChannelTable(path, "MATLAB v7.3", tuple(_mat_channels(tree, "")))


def _h5_value(obj: Any, f: Any) -> Any:
    """A v7.3 variable as loadmat(simplify_cells=True) would give it: dicts, lists, arrays, strings."""
    import h5py

    cls = obj.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if isinstance(obj, h5py.Group):
        fields = {k: _h5_value(obj[k], f) for k in obj}
        # a struct array keeps each field as references, one per element: give a list of structs
        sizes = {len(v) for v in fields.values() if isinstance(v, list)}
        if fields and len(sizes) == 1 and all(isinstance(v, list) for v in fields.values()):
            n = sizes.pop()
            return [{k: v[i] for k, v in fields.items()} for i in range(n)]
        return fields
    if "MATLAB_empty" in obj.attrs and obj.attrs["MATLAB_empty"]:
        return np.zeros(0)
    data = obj[()]
    if obj.dtype == h5py.ref_dtype:
        items = [_h5_value(f[r], f) for r in np.asarray(data).T.ravel()]  # MATLAB's column-major order
        return items if len(items) != 1 else items[0]
    if cls == "char":
        return "".join(chr(c) for c in np.asarray(data).T.ravel())
    arr = np.asarray(data)
    return np.squeeze(arr.T) if arr.ndim >= 2 else arr  # MATLAB stores column-major: transpose back


def _text(v: Any) -> str | None:
    if isinstance(v, str):
        return v.strip() or None
    if isinstance(v, np.ndarray) and v.dtype.kind in "US" and v.size == 1:
        return str(v.item()).strip() or None
    return None


def _fields_ci(d: Mapping[str, Any]) -> dict[str, str]:
    return {k.lower(): k for k in d}


def _columns(name: str, arr: np.ndarray, n_time: int | None) -> Iterator[tuple[str, np.ndarray]]:
    """A vector as itself, a matrix as its columns ``name(1)``, ``name(2)``, … (samples along the time axis)."""
    if arr.ndim == 1:
        yield name, arr
        return
    if arr.ndim != 2:
        return
    if (n_time is not None and arr.shape[1] == n_time and arr.shape[0] != n_time) or \
            (n_time is None and arr.shape[0] < arr.shape[1]):
        arr = arr.T
    for j in range(arr.shape[1]):
        yield f"{name}({j + 1})", arr[:, j]


def _mat_channels(tree: Mapping[str, Any], path: str, name_hint: str | None = None) -> list[Channel]:
    """The channels of a MATLAB struct (or the file's variables), walked depth first.

    ``name_hint``: the name of the signal whose ``Values`` this struct is (a Dataset element exported as
    ``{Name, Values: {Time, Data}}``).
    """
    keys = _fields_ci(tree)
    here = f"struct {path!r}" if path else "the file's variables"
    # a Dataset element exported as {Name, Values: {Time, Data}}: the signal is called by its Name
    values = tree.get(keys.get("values", ""), None)
    if isinstance(values, Mapping) and "data" in _fields_ci(values) and "signals" not in keys:
        name = _text(tree.get(keys.get("name", ""), None))
        return _mat_channels(values, f"{path}.{keys['values']}" if path else keys["values"], name or path or None)
    # a timeseries / Dataset element exported to arrays: Time and Data (optional Name, Units)
    if "time" in keys and "data" in keys and _numeric(tree[keys["data"]]) is not None:
        t = _time_vector(_numeric(tree[keys["time"]]))
        data = _numeric(tree[keys["data"]])
        if data is None:  # pragma: no cover - checked just above
            return []
        name = _text(tree.get(keys.get("name", ""), None)) or name_hint or path or "Data"
        unit = _text(tree.get(keys.get("units", ""), None))
        info = tree.get(keys.get("datainfo", ""), None)
        if unit is None and isinstance(info, Mapping):
            unit = _text(info.get(_fields_ci(info).get("units", ""), None))
        out = []
        for cname, v in _columns(name, np.squeeze(data), None if t is None else len(t)):
            tt = t if t is not None and len(t) == len(v) else None
            out.append(Channel(cname, v, unit, tt, f"{path or name}.Time" if tt is not None else None,
                               short=_short(cname)))
        return out
    # a Simulink "structure with time": time and signals(i).values
    if "signals" in keys and "time" in keys:
        t = _time_vector(_numeric(tree[keys["time"]]))
        sigs = tree[keys["signals"]]
        sigs = [sigs] if isinstance(sigs, Mapping) else list(sigs) if isinstance(sigs, (list, tuple, np.ndarray)) else []
        out = []
        for i, s in enumerate(sigs):
            if not isinstance(s, Mapping):
                continue
            sk = _fields_ci(s)
            vals = _numeric(s.get(sk.get("values", ""), None))
            if vals is None:
                continue
            label = _text(s.get(sk.get("label", ""), None)) or _text(s.get(sk.get("blockname", ""), None)) \
                or f"{path}.signals({i + 1})"
            for cname, v in _columns(label, np.squeeze(vals), None if t is None else len(t)):
                tt = t if t is not None and len(t) == len(v) else None
                out.append(Channel(cname, v, None, tt, f"{path}.time" if tt is not None else None,
                                   short=_short(cname)))
        return out
    out: list[Channel] = []
    flat: list[Channel] = []
    for k, v in tree.items():
        full = f"{path}.{k}" if path else k
        if isinstance(v, Mapping):
            out += _mat_channels(v, full)
        elif isinstance(v, list) and v and all(isinstance(e, Mapping) for e in v):
            for i, e in enumerate(v):
                out += _mat_channels(e, f"{full}({i + 1})")
        else:
            arr = _numeric(v)
            if arr is None:
                continue
            for cname, col in _columns(full, np.squeeze(arr), None):
                flat.append(Channel(cname, col, None, short=_short(cname)))
    return _with_time_siblings(flat, f"{here}: vector ") + out


# ---------------------------------------------------------------------------------------------- TDMS
def _read_tdms(path: Path) -> ChannelTable:
    nptdms = _need("nptdms", "npTDMS", path, "TDMS files")
    try:
        f = nptdms.TdmsFile.read(str(path))
    except Exception as exc:  # npTDMS raises ValueError, KeyError, struct.error … on a broken file
        raise InputError(path, None, f"unreadable TDMS file ({type(exc).__name__}: {_one_line(exc)})") from None
    out: list[Channel] = []
    for g in f.groups():
        chans = []
        for c in g.channels():
            props = dict(c.properties)
            raw = c[:]
            if np.asarray(raw).dtype.kind == "M":  # a timestamp channel: seconds from its first sample
                raw = (raw - raw[0]) / np.timedelta64(1, "s")
            values = _numeric(raw)
            if values is None:
                continue
            unit = _text(props.get("unit_string"))
            t = None
            base = None
            if "wf_increment" in props:
                try:
                    t = np.asarray(c.time_track(), dtype=np.float64)
                    base = "TDMS wf_increment"
                except (KeyError, ValueError):
                    t = None
            chans.append(Channel(f"{g.name}/{c.name}", values, unit, t, base, short=c.name))
        out += _with_time_siblings(chans, f"TDMS group {g.name!r}: channel ")
    return ChannelTable(path, "TDMS", tuple(out))


# ---------------------------------------------------------------------------------------------- MDF
def _describe_conversion(conv: Any) -> str | None:
    if conv is None:
        return None
    kind = int(getattr(conv, "conversion_type", -1))
    if kind == 1 and hasattr(conv, "a"):  # MDF4 linear conversion: phys = a·raw + b
        return f"MDF linear conversion {float(conv.a):.10g}·raw + {float(conv.b):.10g}"
    return f"MDF conversion (type {kind})"


def _read_mdf(path: Path) -> ChannelTable:
    asammdf = _need("asammdf", "asammdf", path, "MDF files")
    try:
        mdf = asammdf.MDF(str(path))
    except Exception as exc:  # asammdf raises MdfException, ValueError … on a file it cannot read
        raise InputError(path, None, f"unreadable MDF file ({type(exc).__name__}: {_one_line(exc)})") from None
    out: list[Channel] = []
    try:
        counts: dict[str, int] = {}
        for g in mdf.groups:
            for ch in g.channels:
                counts[ch.name] = counts.get(ch.name, 0) + 1
        masters = getattr(mdf, "masters_db", {})
        for gi, g in enumerate(mdf.groups):
            master = masters.get(gi)
            for ci, ch in enumerate(g.channels):
                try:
                    sig = mdf.get(group=gi, index=ci)
                except Exception:  # a channel asammdf cannot decode (a structure, a byte array)
                    continue
                values = _numeric(sig.samples)
                if values is None or values.ndim != 1:
                    continue
                name = ch.name if counts[ch.name] == 1 else f"group{gi}/{ch.name}"
                t = None if ci == master else np.asarray(sig.timestamps, dtype=np.float64)
                base = None if ci == master else f"MDF master channel of group {gi}"
                out.append(Channel(name, values, _text(sig.unit), t, base,
                                   _describe_conversion(getattr(ch, "conversion", None)), ch.name))
        version = str(getattr(mdf, "version", "4"))
    finally:
        mdf.close()
    return ChannelTable(path, f"MDF {version}", tuple(out))
