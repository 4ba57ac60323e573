"""Stability margins of a loop gain: one type and one definition for the design and the measured loop (docs/design.md §8).

:func:`pneuid.analysis.margins` (an exact frequency function) and
:func:`pneuid.sim.freqresp.loop_margins` (a loop measured at discrete lines) each locate the
crossings their own way and hand them to :meth:`Margins.from_crossings`, which picks the reported
gain and phase margin by the one rule.  numpy only: ``analysis``, ``tuning`` and ``sim`` import it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Margins"]

TAU = 2.0 * math.pi


def _hz(w: float) -> float:
    return float(w) / TAU if w is not None and math.isfinite(w) else math.nan


def _finite_or_none(x: Any) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def _array(v: Sequence[float]) -> np.ndarray:
    a = np.array(v, dtype=float).ravel()
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Margins:
    """Gain, phase and stability margins of a loop gain L (docs/design.md §8).

    Attributes
    ----------
    gain_margin_db : float
        GM = −20 log10 |L| [dB] at the phase crossover (∠L = −180° mod 360°, L real and negative)
        that :meth:`from_crossings` picks: among the crossovers above the gain crossover ω_gc, the
        one with the smallest |GM| (the gain-increase margin of the paper's Table II); all
        crossovers when none lies above ω_gc or there is no gain crossover.  inf if the phase never
        crosses −180°.
    phase_crossover_hz : float
        Frequency of that crossover [Hz]; nan if none.
    phase_margin_deg : float
        PM = ∠L + 180° in [−180°, 180°) [deg] at the gain crossover (|L| = 1) with the smallest
        |PM|; inf if |L| never crosses 1.
    gain_crossover_hz : float
        Frequency of that crossover [Hz]; nan if none.
    all_gain_margins_db, all_phase_crossovers_hz : numpy.ndarray
        Every phase crossover found and its −20 log10 |L| [dB, Hz], by frequency.
    all_phase_margins_deg, all_gain_crossovers_hz : numpy.ndarray
        Every gain crossover found and its PM [deg, Hz], by frequency.
    stability_margin : float
        min |1 + L| [-] over the analysed range (1/M_s); nan if not computed.
    stability_margin_hz : float
        Frequency of that minimum [Hz].
    source : str
        ``"design"`` (an exact frequency function) or ``"measured"`` (lines of a measurement).
    omega_limits : (float, float) or None
        The design loop's analysed range [rad/s] (None for a measurement: its lines bound it).
    """

    gain_margin_db: float
    phase_crossover_hz: float
    phase_margin_deg: float
    gain_crossover_hz: float
    all_gain_margins_db: np.ndarray = field(default_factory=lambda: _array(()))
    all_phase_crossovers_hz: np.ndarray = field(default_factory=lambda: _array(()))
    all_phase_margins_deg: np.ndarray = field(default_factory=lambda: _array(()))
    all_gain_crossovers_hz: np.ndarray = field(default_factory=lambda: _array(()))
    stability_margin: float = math.nan
    stability_margin_hz: float = math.nan
    source: str = "design"
    omega_limits: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for k in ("all_gain_margins_db", "all_phase_crossovers_hz", "all_phase_margins_deg", "all_gain_crossovers_hz"):
            object.__setattr__(self, k, _array(getattr(self, k)))

    # ------------------------------------------------------------------ the one definition
    @classmethod
    def from_crossings(cls, phase_crossovers_hz: Sequence[float], gain_margins_db: Sequence[float],
                       gain_crossovers_hz: Sequence[float], phase_margins_deg: Sequence[float], *,
                       stability_margin: float = math.nan, stability_margin_hz: float = math.nan,
                       source: str = "design", omega_limits: tuple[float, float] | None = None) -> Margins:
        """The margins of a loop whose crossings are known (the rule of docs/design.md §8).

        Parameters
        ----------
        phase_crossovers_hz, gain_margins_db : sequence of float
            Each phase crossover [Hz] and −20 log10 |L| there [dB].
        gain_crossovers_hz, phase_margins_deg : sequence of float
            Each gain crossover [Hz] and ∠L + 180° there [deg].
        stability_margin, stability_margin_hz : float
            min |1 + L| [-] and where [Hz].
        source : str
            ``"design"`` or ``"measured"``.
        omega_limits : (float, float), optional
            The analysed range [rad/s].

        Returns
        -------
        Margins
            Crossings sorted by frequency; PM the smallest |PM|; GM the smallest |GM| among the
            phase crossovers above that gain crossover (all of them when none lies above).
        """
        pcs = sorted(zip(map(float, phase_crossovers_hz), map(float, gain_margins_db)))
        gcs = sorted(zip(map(float, gain_crossovers_hz), map(float, phase_margins_deg)))
        if gcs:
            fgc, pm = min(gcs, key=lambda c: abs(c[1]))
        else:
            fgc, pm = math.nan, math.inf
        # A conditionally stable loop (PI on a double integrator) also crosses −180° below ω_gc, where
        # |L| > 1: that crossing bounds a gain *decrease* and is kept in the all_* fields only.
        upper = [c for c in pcs if math.isnan(fgc) or c[0] > fgc]
        pool = [c for c in (upper or pcs) if math.isfinite(c[1])]
        if pool:
            fpc, gm = min(pool, key=lambda c: abs(c[1]))
        else:
            fpc, gm = math.nan, math.inf
        return cls(gm, fpc, pm, fgc, [g for _, g in pcs], [f for f, _ in pcs], [p for _, p in gcs],
                   [f for f, _ in gcs], float(stability_margin), float(stability_margin_hz), source,
                   None if omega_limits is None else (float(omega_limits[0]), float(omega_limits[1])))

    # ------------------------------------------------------------------ other units
    @property
    def gain_margin(self) -> float:
        """GM as a factor 1/|L(jω_pc)| [-] (inf if none)."""
        return 10.0 ** (self.gain_margin_db / 20.0) if math.isfinite(self.gain_margin_db) else math.inf

    @property
    def phase_crossover_omega(self) -> float:
        """ω_pc [rad/s]."""
        return TAU * self.phase_crossover_hz

    @property
    def gain_crossover_omega(self) -> float:
        """ω_gc [rad/s]."""
        return TAU * self.gain_crossover_hz

    @property
    def stability_margin_omega(self) -> float:
        """Frequency of min |1 + L| [rad/s]."""
        return TAU * self.stability_margin_hz

    @property
    def max_sensitivity_db(self) -> float:
        """M_s = 1/min|1 + L| [dB] (inf for a loop through −1, nan if not computed)."""
        sm = self.stability_margin
        if math.isnan(sm):
            return math.nan
        return -20.0 * math.log10(sm) if sm > 0 else math.inf

    @property
    def all_gain_margins(self) -> np.ndarray:
        """Every phase crossover's 1/|L| [-]."""
        return 10.0 ** (self.all_gain_margins_db / 20.0)

    @property
    def all_phase_crossovers(self) -> np.ndarray:
        """Every phase crossover [rad/s]."""
        return TAU * self.all_phase_crossovers_hz

    @property
    def all_gain_crossovers(self) -> np.ndarray:
        """Every gain crossover [rad/s]."""
        return TAU * self.all_gain_crossovers_hz

    # ------------------------------------------------------------------ output
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: the scalars (None where not finite) and the ``all_*`` lists."""
        d: dict[str, Any] = {k: _finite_or_none(getattr(self, k)) for k in (
            "gain_margin_db", "phase_crossover_hz", "phase_margin_deg", "gain_crossover_hz",
            "stability_margin", "stability_margin_hz")}
        for k in ("all_gain_margins_db", "all_phase_crossovers_hz", "all_phase_margins_deg", "all_gain_crossovers_hz"):
            d[k] = [_finite_or_none(v) for v in getattr(self, k)]
        return d

    as_dict = to_dict

    def summary(self) -> dict[str, Any]:
        """The entry of a loop in a controller file's ``[achieved]`` table (docs/design.md §9.5; Hz, dB, deg)."""
        return {
            "phase_margin_deg": float(self.phase_margin_deg),
            "gain_crossover_hz": float(self.gain_crossover_hz),
            "gain_margin_db": float(self.gain_margin_db),
            "phase_crossover_hz": float(self.phase_crossover_hz),
            "max_sensitivity_db": self.max_sensitivity_db,
            "max_sensitivity_hz": float(self.stability_margin_hz),
            "all_gain_crossovers_hz": [round(float(f), 4) for f in self.all_gain_crossovers_hz],
            "all_phase_margins_deg": [round(float(p), 3) for p in self.all_phase_margins_deg],
            "all_gain_margins_db": [round(float(g), 3) for g in self.all_gain_margins_db],
            "all_phase_crossovers_hz": [round(float(f), 4) for f in self.all_phase_crossovers_hz],
        }

    def report(self) -> str:
        """One line: GM at ω_pc, PM at ω_gc, min |1 + L|."""
        def at(x: float, unit: str, f: float, fmt: str) -> str:
            if not math.isfinite(x):
                return "none in the band"
            return f"{x:{fmt}} {unit}" + (f" at {f:.2f} Hz" if math.isfinite(f) else "")

        s = (f"gain margin {at(self.gain_margin_db, 'dB', self.phase_crossover_hz, '.2f')}, "
             f"phase margin {at(self.phase_margin_deg, 'deg', self.gain_crossover_hz, '.1f')}")
        if math.isfinite(self.stability_margin):
            s += f", min|1 + L| {self.stability_margin:.3f} at {self.stability_margin_hz:.2f} Hz"
        return s
