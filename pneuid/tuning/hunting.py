"""Do the loops hunt?  Describing-function checks of a tuned controller on its sampled design model.

Two nonlinearities a real rig adds to the linear design model make a well-margined loop oscillate
(docs/design.md §9.9):

* **valve hysteresis** in each pressure loop: a play of band h on the valve command, in the physical
  path only (the predictor's internal model does not pass through the valve), so the linear part the
  play sees is G_h = C·G/(1 + C·M) with C the pressure controller, G the sampled chamber and M the
  predictor's correction.  A play's describing function depends on h/A only, so whether a cycle
  exists, and at which frequency, does not depend on h: the check needs no band; the band only
  scales the amplitude, which is reported per volt of hysteresis.  The chamber gain is scanned over
  the range the gas allows, isothermal to adiabatic: k ∈ [1/n, 1.4/n] of the design's.
* **Coulomb friction** in the position loop: a relay of level F_c on the piston velocity; the linear
  part it sees is G_f = jω·P_p/(1 + L_x), the friction force to the piston's velocity through the
  closed position loop (P_p the piston's own receptance: the seal rubs on the piston, the encoder
  reads the table).  Stiction above F_c makes a stick-slip cycle more likely than this relay test says;
  the nonlinear simulator with the plant's ``[friction]`` option is the check of that.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from dataclasses import replace

import numpy as np

from pneuid.analysis.limit_cycle import Backlash, LimitCycleResult, Relay, find_limit_cycles
from pneuid.config import R_AIR, PlantConfig
from pneuid.models.plant import true_valve_flow
from pneuid.tuning.model import DesignModel
from pneuid.tuning.sampled import sampled_loops

__all__ = ["HuntingCheck", "PressureHunting", "hunting_check", "hold_slope", "plant_gain_range", "gas_gain_range", "GAS_INDEX_RANGE",
           "DEFAULT_HYSTERESIS_V"]

DEFAULT_HYSTERESIS_V = 0.1
"""Valve hysteresis band [V] the amplitudes are stated for when the plant declares none."""

_SLOPE_SPAN_V = 0.5
"""Command span above cracking [V] over which :func:`hold_slope` averages the valve's slope."""

GAS_INDEX_RANGE = (1.0, 1.4)
"""Effective polytropic index of the chamber gas between isothermal and adiabatic air [−]."""


@dataclass(frozen=True)
class PressureHunting:
    """One pressure loop against the chamber's gain range and its valves' hysteresis.

    Attributes
    ----------
    chamber : int
        1 or 2.
    needed : (float, float)
        Plant-gain factors k the gas can give, lowest and highest (``gas_index_range`` / n).
    stable : (float, float)
        Plant-gain factors between which the loop 1 + C(k·G + M) is stable (the plant-gain margins
        of G_h = C·G/(1 + C·M); the predictor's model M does not scale with the plant).
    hysteresis_V : float
        h [V] the cycles are computed for.
    declared : bool
        The plant declares that band (else it is :data:`DEFAULT_HYSTERESIS_V`, a sensitivity only).
    cycles : tuple of LimitCycleResult
        The describing-function results at the scanned k inside the stable range.
    """

    chamber: int
    needed: tuple[float, float]
    stable: tuple[float, float]
    hysteresis_V: float
    declared: bool
    cycles: tuple[LimitCycleResult, ...]

    @property
    def unstable_in_range(self) -> bool:
        """The loop goes unstable for a plant gain the gas can give."""
        return self.needed[0] < self.stable[0] or self.needed[1] > self.stable[1]

    @property
    def sustained(self) -> bool:
        """A sustained describing-function cycle at some k of the range."""
        return any(r.hunts for r in self.cycles)

    @property
    def hunts(self) -> bool:
        """Unstable in the gain range, or a sustained cycle with a hysteresis the plant declares."""
        return self.unstable_in_range or (self.declared and self.sustained)

    def report(self) -> str:
        """Lines of text."""
        verdict = "HUNTS" if self.hunts else ("cycles with hysteresis" if self.sustained else "ok")
        lines = [f"pressure loop {self.chamber}: stable for plant gain ×{self.stable[0]:.3g} … ×{self.stable[1]:.3g}, "
                 f"the gas needs ×{self.needed[0]:.3g} … ×{self.needed[1]:.3g}: "
                 + ("UNSTABLE in that range" if self.unstable_in_range else "inside")]
        src = "the plant's" if self.declared else "not declared; shown for"
        for r in self.cycles:
            for c in r.sustained:
                lines.append(f"  gain ×{r.gain:.3g}, valve hysteresis {self.hysteresis_V:g} V ({src} band): "
                             f"{c.frequency_Hz:.1f} Hz, {c.observed_amplitude:.3g} Pa")
        lines[0] += f"  [{verdict}]"
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON)."""
        return {"chamber": self.chamber, "needed_gain": list(self.needed), "stable_gain": list(self.stable),
                "unstable_in_range": self.unstable_in_range, "hysteresis_V": self.hysteresis_V,
                "hysteresis_declared": self.declared, "hunts": self.hunts,
                "cycles": [r.to_dict() for r in self.cycles]}


@dataclass(frozen=True)
class HuntingCheck:
    """Result of :func:`hunting_check`.

    Attributes
    ----------
    pressure : tuple of PressureHunting
        Both pressure loops.
    position : LimitCycleResult or None
        The position loop with Coulomb friction (None when no friction force was given).
    coulomb_N : float
        F_c of the position test [N] (0: not run).
    """

    pressure: tuple[PressureHunting, ...]
    position: LimitCycleResult | None
    coulomb_N: float = 0.0

    @property
    def hunts(self) -> bool:
        """True when any loop is predicted to hunt."""
        return any(p.hunts for p in self.pressure) or bool(self.position and self.position.hunts)

    @property
    def verdict(self) -> str:
        """"hunts" or "no limit cycle predicted"."""
        return "hunts" if self.hunts else "no limit cycle predicted"

    def report(self) -> str:
        """The verdict, then one block per loop."""
        lines = [f"limit-cycle check (describing function, docs/design.md §9.9): {self.verdict}"]
        lines += ["  " + line for p in self.pressure for line in p.report().splitlines()]
        if self.position is not None:
            lines.append(f"  position loop, Coulomb friction {self.coulomb_N:g} N: "
                         + ("; ".join(f"{c.frequency_Hz:.1f} Hz, velocity amplitude {c.amplitude:.3g} m/s"
                                      for c in self.position.sustained) or
                            f"no limit cycle predicted (clearance {self.position.clearance:.2f})"))
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON)."""
        return {"verdict": self.verdict, "hunts": self.hunts,
                "pressure": [p.to_dict() for p in self.pressure], "coulomb_N": self.coulomb_N,
                "position": None if self.position is None else self.position.to_dict()}


def plant_gain_range(values: np.ndarray) -> tuple[float, float]:
    """(k_lo, k_hi): the plant-gain factors at which 1 + k·G_h first touches zero, from G_h on a grid.

    Each crossing of the negative real axis at G_h = −r is a boundary k = 1/r; those above 1 bound
    the range from above, those below 1 from below (the nominal k = 1 must be stable).
    """
    g = np.asarray(values, dtype=complex)
    lo, hi = 0.0, math.inf
    im = g.imag
    for j in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        t = im[j] / (im[j] - im[j + 1])
        re = g[j].real + t * (g[j + 1].real - g[j].real)
        if re < 0.0:
            k = -1.0 / re
            if k > 1.0:
                hi = min(hi, k)
            else:
                lo = max(lo, k)
    return lo, hi


def _piston_receptance(model: DesignModel) -> tuple[np.ndarray, np.ndarray]:
    """(numerator, denominator) of P_p = x_piston / F_piston of the design mechanics."""
    m = model.mech
    num, den = m.coefficients()
    if not m.mode_enabled:
        return num, den
    mp = m.mass_kg * m.piston_fraction
    mt = m.mass_kg - mp
    mu = mp * mt / m.mass_kg
    w = 2.0 * math.pi * m.mode_hz
    # the table's own impedance mt s² + c s + k over the determinant of the two-mass system
    return np.array([mt, 2.0 * m.mode_zeta * mu * w, mu * w * w]), den


def hold_slope(plant: PlantConfig, chamber: int) -> float:
    """dṖ/du [Pa/(s·V)] of a chamber's valves near the hold: Ṗ per volt above cracking at P_set, mid-stroke.

    The mean of the chamber's supply and exhaust valve, each averaged over the first
    ``_SLOPE_SPAN_V`` above its cracking voltage (the commands a hold dithers in), from the plant's
    valve law as the isothermal-equivalent flow n·ṁ, so Ṗ = R T n ṁ / V.
    """
    g, c = plant.geometry, plant.conditions
    volume = g.dead_volume_m3 + g.area_m2 * 0.5 * g.stroke_m
    slopes = []
    for valve in (2 * chamber, 2 * chamber + 1):
        u0 = plant.valves[valve].u_crack_V
        q = true_valve_flow(plant, valve, np.array([u0, u0 + _SLOPE_SPAN_V]), np.full(2, plant.p_set))
        slopes.append(abs(float(q[1] - q[0])) / _SLOPE_SPAN_V)
    return R_AIR * c.temperature_K / volume * float(np.mean(slopes))


def gas_gain_range(plant: PlantConfig, fitted_valve: bool,
                   gas_index_range: Sequence[float] = GAS_INDEX_RANGE) -> tuple[float, float]:
    """Plant-gain factors (k_lo, k_hi) the chamber gas can give against the design model.

    With the plant's own valve law the design assumes the plant's polytropic index n, so
    k ∈ [n_lo/n, n_hi/n].  A fitted valve map holds the isothermal-equivalent flow n_bench·ṁ of the
    bench runs it came from, at an index between n_lo and n_hi that the bench does not tell, so
    k ∈ [n_lo/n_hi, n_hi/n_lo].
    """
    lo, hi = (float(v) for v in gas_index_range)
    if not (0 < lo <= hi):
        raise ValueError(f"gas_index_range must be two positive indices, low first, got {gas_index_range!r}")
    if fitted_valve:
        return lo / hi, hi / lo
    n = plant.conditions.polytropic_n
    return lo / n, hi / n


def _omega(model: DesignModel, points: int = 1500) -> np.ndarray:
    return np.geomspace(2.0 * math.pi * 0.05, 0.999 * math.pi / model.ts_s, points)


def hunting_check(model: DesignModel, spec: Any, plant: PlantConfig, *,
                  hysteresis_V: Sequence[float] | float | None = None,
                  gas_index_range: Sequence[float] = GAS_INDEX_RANGE, coulomb_N: float = 0.0) -> HuntingCheck:
    """Describing-function limit-cycle check of the controller ``spec`` on the sampled ``model``.

    Parameters
    ----------
    model : DesignModel
        The tuner's design model (sampled at T_s).
    spec : CascadeSpec
        The controller: its pressure gains and predictors and its position gains.
    plant : PlantConfig
        The plant the design model was built from: its polytropic index n and its valves (the slope
        that turns the band into a pressure amplitude, :func:`hold_slope`).  The chamber gain is
        scanned over :func:`gas_gain_range` (wider for a fitted valve map, whose bench index is
        unknown).
    hysteresis_V : float or (float, float), optional
        Valve hysteresis band h [V] the plant has, one for both chambers or one per chamber; None:
        unknown, the cycles are shown for :data:`DEFAULT_HYSTERESIS_V` as a sensitivity and do not
        make the verdict (they exist for any band with integral action on the chamber's integrator;
        the band sets their amplitude).
    gas_index_range : (float, float)
        Lowest and highest effective index of the gas [−] (isothermal 1.0 to adiabatic 1.4).
    coulomb_N : float
        Coulomb friction F_c [N] for the position loop's relay test; 0 skips it.
    """
    declared = hysteresis_V is not None
    h = DEFAULT_HYSTERESIS_V if hysteresis_V is None else hysteresis_V
    bands = (h, h) if np.isscalar(h) else tuple(h)  # type: ignore[arg-type]
    if len(bands) != 2 or not all(math.isfinite(float(b)) and float(b) > 0 for b in bands):
        raise ValueError(f"hysteresis_V must be one or two positive bands [V], got {hysteresis_V!r}")
    lo, hi = gas_gain_range(plant, model.timing[0].measured, gas_index_range)
    sl = sampled_loops(model, spec.pressure, spec.predictor)
    w = _omega(model)
    ts = model.ts_s

    pressure: list[PressureHunting] = []
    for i in (0, 1):
        def g_h(om: np.ndarray, i: int = i) -> np.ndarray:
            z = np.exp(1j * om * ts)
            c = sl.controllers[i](z)
            return c * sl.plants[i](z) / (1.0 + c * sl.compensators[i](z))

        stable = plant_gain_range(g_h(w))
        # The loop's signal at the valve is Ṗ [Pa/s]: the band in volts times the valve's slope.
        slope = hold_slope(plant, i)
        play = Backlash(float(bands[i]) * slope)
        results = []
        for k in sorted({lo, 1.0, hi}):
            if not stable[0] < k < stable[1]:
                continue  # the linear loop itself is unstable there: no cycle to balance
            r = find_limit_cycles(g_h, play, w, gain=k, label=f"pressure loop {i + 1}")
            # The chamber pressure's amplitude: the play's first harmonic through the sampled chamber.
            cycles = tuple(replace(c, amplitude=c.amplitude / slope,
                                   observed_amplitude=float(k * abs(sl.plants[i](np.exp(1j * c.omega_rad_s * ts)))
                                                            * abs(play.df_rho(c.rho)) * c.amplitude),
                                   observed_unit="Pa") for c in r.cycles)
            results.append(replace(r, cycles=cycles))
        pressure.append(PressureHunting(i + 1, (lo, hi), stable, float(bands[i]), declared, tuple(results)))

    position = None
    if coulomb_N > 0.0:
        Cx = spec.position.block().discrete(ts)
        num, den = _piston_receptance(model)

        def g_f(om: np.ndarray) -> np.ndarray:
            z = np.exp(1j * om * ts)
            s = 1j * om
            lx = Cx(z) * sl.position_plant(z)
            return s * np.polyval(num, s) / np.polyval(den, s) / (1.0 + lx)

        position = find_limit_cycles(g_f, Relay(coulomb_N), w, label="position loop, Coulomb friction")
    return HuntingCheck(tuple(pressure), position, float(coulomb_N))
