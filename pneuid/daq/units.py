"""The units a logged channel may carry, by the quantity of the contract column it is mapped to.

Each unit is a factor to the column's SI unit (Pa, m, s, V); ``counts`` (an encoder) has none of its
own: the channel map gives its resolution in metres per count.
"""

from __future__ import annotations

__all__ = ["KINDS", "SI_UNIT", "COUNTS", "kind_of", "factor", "known"]

COUNTS = "counts"
"""The unit of an encoder channel; the channel map's ``resolution_m`` turns counts into metres."""

_PSI_PA = 6894.757293168361  # 1 lbf/in² in Pa (exact by the definitions of lbf and inch)

KINDS: dict[str, dict[str, float | None]] = {
    "pressure": {"Pa": 1.0, "kPa": 1e3, "bar": 1e5, "mbar": 1e2, "psi": _PSI_PA, "MPa": 1e6},
    "length": {"m": 1.0, "mm": 1e-3, "µm": 1e-6, "um": 1e-6, COUNTS: None},
    "time": {"s": 1.0, "ms": 1e-3, "µs": 1e-6, "us": 1e-6},
    "voltage": {"V": 1.0, "mV": 1e-3},
}
"""Per quantity: unit → factor to SI (``None``: counts, scaled by the channel map's resolution)."""

SI_UNIT = {"pressure": "Pa", "length": "m", "time": "s", "voltage": "V"}
"""The SI unit of each quantity (the unit a contract column is stored in)."""

# Other spellings of the same units: the micro sign and the Greek mu, and what DAQ software writes.
_ALIASES = {"μm": "µm", "μs": "µs", "count": COUNTS, "cnt": COUNTS, "PSI": "psi", "sec": "s", "Bar": "bar"}

_SUFFIX_KIND = {"_Pa": "pressure", "_m": "length", "_s": "time", "_V": "voltage"}


def kind_of(column: str) -> str:
    """The quantity of a contract column, from its unit suffix (``p1_Pa`` → ``"pressure"``)."""
    for suffix, kind in _SUFFIX_KIND.items():
        if column.endswith(suffix):
            return kind
    raise KeyError(column)


def known(kind: str) -> str:
    """The units of ``kind``, for a message ("Pa, kPa, bar, mbar, psi, MPa")."""
    return ", ".join(KINDS[kind])


def factor(unit: str, kind: str) -> float | None:
    """The factor from ``unit`` to the SI unit of ``kind`` (``None`` for counts).

    Raises
    ------
    ValueError
        ``unit`` is not a unit of ``kind``; the message says which quantity it is a unit of, if any,
        and lists the units of ``kind``.
    """
    name = _ALIASES.get(unit.strip(), unit.strip())
    if name in KINDS[kind]:
        return KINDS[kind][name]
    other = [k for k, units in KINDS.items() if name in units]
    what = f"a {other[0]} unit, not a {kind} one" if other else f"not a known {kind} unit"
    raise ValueError(f"unit {unit!r} is {what} (known: {known(kind)})")
