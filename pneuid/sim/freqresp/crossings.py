"""Crossovers, bandwidths and margins read off responses measured at discrete lines (linear in log frequency)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneuid.margins import Margins

__all__ = ["MeasuredMargins", "MeasuredBandwidths", "phase_crossover_hz", "magnitude_crossover_hz", "loop_margins"]


def _unwrapped_deg(H: np.ndarray, low: float = -180.0) -> np.ndarray:
    """Phase [deg] unwrapped along the lines, the first value in (low, low + 360]."""
    ph = np.degrees(np.unwrap(np.angle(H)))
    if ph.size:
        ph = ph - 360.0 * np.ceil((ph[0] - low - 360.0) / 360.0)
    return ph


def _interp_at(logf: np.ndarray, y: np.ndarray, i: int, x: float) -> float:
    t = (x - logf[i]) / (logf[i + 1] - logf[i])
    return float(y[i] + t * (y[i + 1] - y[i]))


def _crossings(logf: np.ndarray, y: np.ndarray, level: float) -> list[tuple[int, float, int]]:
    """Crossings of ``level`` by y: (i, log10 f, direction ±1) between lines i and i + 1, linear in log f.

    A value exactly at the level counts once, as the right end of the segment before it (or at the
    first line).
    """
    out: list[tuple[int, float, int]] = []
    d = np.asarray(y, dtype=float) - level
    for i in range(len(d) - 1):
        a, b = d[i], d[i + 1]
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        if i == 0 and a == 0.0 and b != 0.0:
            out.append((0, float(logf[0]), 1 if b > 0 else -1))
        elif a * b < 0.0:
            out.append((i, float(logf[i] + a / (a - b) * (logf[i + 1] - logf[i])), 1 if b > 0 else -1))
        elif b == 0.0 and a != 0.0:
            out.append((i, float(logf[i + 1]), 1 if a < 0 else -1))
    return out


MeasuredMargins = Margins
"""The margins of a measured loop: :class:`pneuid.margins.Margins` (one type and one definition for design and measurement)."""


@dataclass(frozen=True)
class MeasuredBandwidths:
    """Bandwidths of the measured closed loops.

    Attributes
    ----------
    pressure_hz : float
        First −90° crossing of the unwrapped phase of f̂/f_ref [Hz] (the paper's pressure bandwidth,
        Table I); nan if the phase stays above −90° in the band or starts below it.
    position_hz : float
        First frequency where |T| falls below 1/√2 (−3 dB re the unit DC gain of the integrating
        loop) [Hz]; nan if it does not within the band or is below it at the lowest line.
    """

    pressure_hz: float
    position_hz: float

    def as_dict(self) -> dict[str, float | None]:
        return {"pressure_hz": _finite_or_none(self.pressure_hz), "position_hz": _finite_or_none(self.position_hz)}


def _finite_or_none(x: Any) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def phase_crossover_hz(f_hz: np.ndarray, H: np.ndarray, phase_deg: float = -90.0) -> float:
    """First downward crossing of ``phase_deg`` by the phase of measured H (unwrapped from its principal value at the lowest line) [Hz]."""
    logf = np.log10(f_hz)
    ph = _unwrapped_deg(H, -180.0)
    if ph.size < 2 or ph[0] <= phase_deg:
        return math.nan
    for _i, x, direction in _crossings(logf, ph, phase_deg):
        if direction < 0:
            return float(10.0 ** x)
    return math.nan


def magnitude_crossover_hz(f_hz: np.ndarray, H: np.ndarray, level_db: float = -3.0103) -> float:
    """First downward crossing of ``level_db`` by 20 log10 |H| (interpolated in log frequency) [Hz]."""
    logf = np.log10(f_hz)
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(np.abs(H))
    if db.size < 2 or db[0] <= level_db:
        return math.nan
    for _i, x, direction in _crossings(logf, db, level_db):
        if direction < 0:
            return float(10.0 ** x)
    return math.nan


def loop_margins(f_hz: np.ndarray, L: np.ndarray) -> MeasuredMargins:
    """Gain and phase margins of a loop gain L measured at ``f_hz`` (interpolated in log frequency).

    Phase crossovers are where the unwrapped phase passes an odd multiple of 180°; gain
    crossovers where |L| passes 0 dB. Between two lines phase [deg] and magnitude [dB] are linear in
    log10 f.  The reported margins follow the one definition of docs/design.md §8
    (:meth:`pneuid.margins.Margins.from_crossings`, as for a design loop).
    """
    f = np.asarray(f_hz, dtype=float)
    L = np.asarray(L, dtype=complex)
    logf = np.log10(f)
    ph = _unwrapped_deg(L, -360.0)
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(np.abs(L))
    pcs: list[tuple[float, float]] = []
    if ph.size:
        levels = 180.0 + 360.0 * np.arange(math.floor((np.min(ph) - 180.0) / 360.0), math.ceil((np.max(ph) - 180.0) / 360.0) + 1)
        for level in levels:
            for i, x, _d in _crossings(logf, ph, float(level)):
                pcs.append((float(10.0 ** x), -_interp_at(logf, db, min(i, len(f) - 2), x)))
        pcs.sort()
    gcs: list[tuple[float, float]] = []
    for i, x, _d in _crossings(logf, db, 0.0):
        phase = _interp_at(logf, ph, i, x)
        gcs.append((float(10.0 ** x), float(np.remainder(phase, 360.0) - 180.0)))
    dist = np.abs(1.0 + L)
    k = int(np.argmin(dist)) if dist.size else 0
    return Margins.from_crossings([x for x, _ in pcs], [g for _, g in pcs], [x for x, _ in gcs], [p for _, p in gcs],
                                  stability_margin=float(dist[k]) if dist.size else math.nan,
                                  stability_margin_hz=float(f[k]) if dist.size else math.nan, source="measured")
