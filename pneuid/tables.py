"""Checking the tables of a TOML (or JSON) file against what a reader expects: one error line per problem.

The plant file (:mod:`pneuid.config`), the tuning spec (:mod:`pneuid.tuning.spec`), the
controller file (:mod:`pneuid.control.cascade`), the run sidecar (:mod:`pneuid.data`) and the valve
model (:mod:`pneuid.identify.valve_model`, JSON) are read with these checks, so a problem reads the
same whichever file has it: ``<file>: <table>.<key>: <problem>`` (one :class:`~pneuid.errors.InputError`).

Every check has the form ``check(value, source, field, **options)`` and returns the value converted
(a ``float``, an ``int``, a ``tuple``) or raises. ``source`` is the file named in the message and
``field`` the key, e.g. ``"geometry.mass_kg"`` (:func:`key` joins a table and a key).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import fields, replace
from typing import Any

from pneuid.errors import InputError

__all__ = [
    "REQUIRED",
    "as_float",
    "boolean",
    "bounds_pair",
    "build",
    "check_keys",
    "choice",
    "document",
    "key",
    "number",
    "numbers",
    "shown",
    "string",
    "table",
    "take",
    "whole",
]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED: Any = _Required()
"""Default of :func:`take` for a key the table must have."""

Check = Callable[..., Any]


def key(where: str, name: str | int) -> str:
    """The field of ``name`` in table ``where``: ``"geometry.mass_kg"``, ``"valves[2]"``; a top-level key bare."""
    if isinstance(name, int):
        return f"{where}[{name}]"
    return f"{where}.{name}" if where else name


def shown(value: Any) -> str:
    """A short, one-line rendering of a bad value for an error message."""
    text = repr(value) if not isinstance(value, (dict, list)) else f"a {'table' if isinstance(value, dict) else 'list'}"
    text = text.replace("\n", " ")  # repr keeps a string's newlines escaped; this guards any other value
    return text if len(text) <= 40 else text[:37] + "..."


def as_float(value: Any) -> float | None:
    """``value`` as a finite float, or None (booleans, strings, NaN, ±inf and ints too large for a float)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        f = float(value)
    except OverflowError:
        return None
    return f if math.isfinite(f) else None


def check_keys(data: Mapping[str, Any], allowed: Iterable[str], source: str, where: str, what: str = "key",
               hint: str = "") -> None:
    """Refuse a key of ``data`` outside ``allowed`` (the first in sorted order is named).

    Parameters
    ----------
    data : mapping
        The table as parsed.
    allowed : iterable of str
        The keys the table may have; the message lists them sorted.
    source : str
        File named in the message.
    where : str
        The table's name ("" for the top level of the file).
    what : str
        What a key is called in the message ("key"; "section" for the tables of a file).
    hint : str
        Advice appended to the message, e.g. where extra information belongs.

    Raises
    ------
    InputError
        ``<where>.<key>: unknown key (expected one of: ...)``.
    """
    allowed = sorted(allowed)
    extra = sorted(str(k) for k in data if k not in allowed)
    if extra:
        raise InputError(source, key(where, extra[0]),
                         f"unknown {what} (expected one of: {', '.join(allowed)}{'; ' + hint if hint else ''})")


def document(data: Any, source: str) -> dict[str, Any]:
    """``data`` if it is a table: the whole file, as a reader's ``*_from_dict`` is given it."""
    if not isinstance(data, dict):
        raise InputError(source, None, "must be a TOML table")
    return data


def table(value: Any, source: str, field: str | None, required: bool = False, what: str = "table") -> dict[str, Any]:
    """``value`` if it is a table; None is a missing table when ``required``.

    ``what`` is what a table is called in the message: "table" in TOML, "object" in JSON.
    """
    if value is None and required:
        raise InputError(source, field, f"missing {what}")
    if not isinstance(value, dict):
        raise InputError(source, field, f"must be a{'n' if what[:1] in 'aeiou' else ''} {what}, got {shown(value)}")
    return value


def number(value: Any, source: str, field: str | None, *, gt: float | None = None, ge: float | None = None,
           lt: float | None = None, le: float | None = None, limit: float | None = None) -> float:
    """``value`` as a finite float inside its bounds.

    Parameters
    ----------
    value : Any
        The value as parsed.
    source, field : str
        File and key named in the message.
    gt, ge, lt, le : float, optional
        Bounds (``>``, ``>=``, ``<``, ``<=``); a bound at zero is said "positive" / "not negative".
    limit : float, optional
        Largest plausible value: beyond it the value is refused as absurd rather than as out of range.

    Raises
    ------
    InputError
        Not a finite number (booleans and strings are not numbers), or outside a bound.
    """
    f = as_float(value)
    if f is None:
        raise InputError(source, field, f"must be a finite number, got {shown(value)}")
    if gt is not None and not f > gt:
        raise InputError(source, field, f"must be positive, got {f:g}" if gt == 0 else f"must be > {gt:g}, got {f:g}")
    if ge is not None and not f >= ge:
        raise InputError(source, field,
                         f"must not be negative, got {f:g}" if ge == 0 else f"must be >= {ge:g}, got {f:g}")
    if lt is not None and not f < lt:
        raise InputError(source, field, f"must be < {lt:g}, got {f:g}")
    if le is not None and not f <= le:
        raise InputError(source, field, f"must be <= {le:g}, got {f:g}")
    if limit is not None and f > limit:
        raise InputError(source, field, f"{f:g} is beyond the plausible limit {limit:g}")
    return f


def whole(value: Any, source: str, field: str | None, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int (a float with no fraction counts), in ``lo..hi`` when given."""
    f = as_float(value)
    ok = f is not None and f.is_integer() and (lo is None or f >= lo) and (hi is None or f <= hi)
    if not ok:
        span = f" in {lo}..{hi}" if lo is not None and hi is not None else ""
        raise InputError(source, field, f"must be a whole number{span}, got {shown(value)}")
    return int(value)


def boolean(value: Any, source: str, field: str | None) -> bool:
    """``value`` if it is ``true`` or ``false``."""
    if not isinstance(value, bool):
        raise InputError(source, field, f"must be true or false, got {shown(value)}")
    return value


def string(value: Any, source: str, field: str | None, non_empty: bool = False) -> str:
    """``value`` if it is a string (with more than blanks, when ``non_empty``)."""
    if not isinstance(value, str) or (non_empty and not value.strip()):
        raise InputError(source, field, f"must be a {'non-empty ' if non_empty else ''}string, got {shown(value)}")
    return value


def choice(value: Any, source: str, field: str | None, options: Sequence[str]) -> str:
    """``value`` if it is one of ``options``."""
    if not isinstance(value, str) or value not in options:
        raise InputError(source, field, f"must be one of {', '.join(options)}, got {shown(value)}")
    return value


def numbers(value: Any, source: str, field: str, n: int = 2, **bounds: float) -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats, each inside ``bounds`` (as :func:`number`).

    An element that is wrong is named with its index, ``field[i]``.
    """
    if not isinstance(value, list) or len(value) != n:
        raise InputError(source, field, f"must be a list of {n} numbers, got {shown(value)}")
    return tuple(number(v, source, key(field, i), **bounds) for i, v in enumerate(value))


def bounds_pair(value: Any, source: str, field: str, **bounds: float) -> tuple[float, float]:
    """A range ``[low, high]``: two numbers inside ``bounds``, low below high."""
    a, b = numbers(value, source, field, 2, **bounds)
    if not a < b:
        raise InputError(source, field, f"low must be below high, got [{a:g}, {b:g}]")
    return a, b


def take(data: Mapping[str, Any], name: str, source: str, where: str, check: Check = number,
         default: Any = REQUIRED, **options: Any) -> Any:
    """``data[name]`` passed through ``check``, or ``default`` when absent.

    Parameters
    ----------
    data : mapping
        The table.
    name : str
        The key.
    source, where : str
        File and table named in the message.
    check : callable
        One of this module's checks (default :func:`number`); ``options`` go to it.
    default : Any
        Value of an absent key; :data:`REQUIRED`: the key must be there.

    Raises
    ------
    InputError
        ``<where>.<name>: missing``, or what ``check`` refuses.
    """
    if name not in data:
        if default is REQUIRED:
            raise InputError(source, key(where, name), "missing")
        return default
    return check(data[name], source, key(where, name), **options)


def _check_for(default: Any) -> tuple[Check, dict[str, Any]]:
    """The check a field takes from the type of its default value."""
    if isinstance(default, bool):
        return boolean, {}
    if isinstance(default, int):
        return whole, {}
    if isinstance(default, float):
        return number, {}
    if isinstance(default, str):
        return string, {}
    if isinstance(default, tuple) and all(isinstance(v, float) for v in default):
        return numbers, {"n": len(default)}
    raise TypeError(f"no check for a field whose default is {default!r}: give one in checks")


def build(cls: type, data: Any, source: str, where: str, base: Any = None,
          checks: Mapping[str, Check] | None = None) -> Any:
    """A frozen dataclass from a table: ``base`` (default ``cls()``) with the table's keys replaced.

    Parameters
    ----------
    cls : type
        The dataclass; its field names are the keys the table may have.
    data : Any
        The table as parsed.
    source, where : str
        File and table named in messages.
    base : cls, optional
        The values of the keys the table does not give.
    checks : mapping of str to callable, optional
        ``check(value, source, field)`` per key; a key without one is checked by the type of its
        default (bool: true/false, int: whole number, float: finite number, str: string, tuple of
        floats: a list of as many numbers).

    Raises
    ------
    InputError
        Not a table, an unknown key, or a value its check refuses.
    """
    data = table(data, source, where)
    names = [f.name for f in fields(cls)]
    check_keys(data, names, source, where)
    base = cls() if base is None else base
    checks = checks or {}
    kw: dict[str, Any] = {}
    for name, value in data.items():
        if name in checks:
            kw[name] = checks[name](value, source, key(where, name))
        else:
            check, options = _check_for(getattr(base, name))
            kw[name] = check(value, source, key(where, name), **options)
    return replace(base, **kw)
