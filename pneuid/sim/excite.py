"""Free-piston excitation for ``pneuid fit-stage`` (docs/design.md §5.5): a simple cascade with a
push-pull dither on the valve commands, and the reference and dither of a free run that makes the
stage parameters identifiable."""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.sim.controllers import TRAJECTORY_COLUMNS, SimpleCascade


@dataclass(frozen=True)
class ExcitedCascade(SimpleCascade):
    """:class:`~pneuid.sim.controllers.SimpleCascade` with a push-pull dither on the valve commands.

    The ext input ``dither_V`` [V] is added to chamber 1's pressure-loop output and subtracted
    from chamber 2's (before the split onto the supply and exhaust valves), so it drives the piston
    force at frequencies the position loop does not reach: the structural mode.
    """

    ext_names = (*TRAJECTORY_COLUMNS, "dither_V")
    ext_defaults = {"dither_V": 0.0}  # noqa: RUF012  (read-only class constant)

    def step_function(self, plant: PlantConfig) -> ca.Function:
        xc = ca.SX.sym("xc", 4)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", len(self.ext_names))
        th = ca.SX.sym("theta", self.parameters(plant).size)
        out = self.step_expressions(xc, y, ext[:len(TRAJECTORY_COLUMNS)], th, dither=ext[-1])
        return ca.Function("excited_cascade", [xc, y, ext, th], list(out))


def stage_excitation(kind: str = "train", seed: int = 0, ts: float = 1.0e-3, *, amplitude_V: float = 1.5,
                     speeds: tuple[float, ...] | None = None, stroke_m: float | None = None) -> pd.DataFrame:
    """Reference and dither of a free run that makes the stage parameters identifiable (docs/design.md §5.5).

    ``"train"``: back-and-forth scans of ±30 mm at 0.05, 0.12 and 0.25 m/s (friction at several
    speeds, accelerations for the mass, volume changes for the index) under a push-pull dither
    sweeping 5 → 150 Hz (the structural mode). ``"validate"``: scans of ±20 mm at 0.08 and
    0.18 m/s under a seeded random-phase multisine of 5–150 Hz. The dither's peak is
    ``amplitude_V``; ``speeds`` [m/s] and ``stroke_m`` (L, the scan runs over ±L/2) override the kind's.

    Parameters
    ----------
    kind : str
        ``"train"`` or ``"validate"``.
    seed : int
        Seed of the multisine phases.
    ts : float
        Sample time [s].
    amplitude_V : float
        Peak of the dither [V].
    speeds : tuple of float, optional
        Scan speeds [m/s], one back-and-forth scan each.
    stroke_m : float, optional
        Scan length L [m].

    Returns
    -------
    pandas.DataFrame
        Columns ``x_ref_m``, ``v_ref_m_s``, ``a_ref_m_s2``, ``j_ref_m_s3``, ``dither_V``.
    """
    from pneuid.trajectory import scan_trajectory

    if kind == "train":
        stroke, scan_speeds = 0.06, (0.05, 0.12, 0.25)
    elif kind == "validate":
        stroke, scan_speeds = 0.04, (0.08, 0.18)
    else:
        raise ValueError(f"kind must be 'train' or 'validate', got {kind!r}")
    stroke = stroke if stroke_m is None else stroke_m
    scan_speeds = scan_speeds if speeds is None else tuple(speeds)
    parts = [scan_trajectory(stroke_m=stroke, speed_m_s=v, accel_m_s2=3.0, dwell_s=0.15, ts=ts).to_frame()
             for v in scan_speeds]
    # Each scan starts and ends at rest at −L/2: drop the repeated first sample of the later ones.
    frame = pd.concat([parts[0]] + [p.iloc[1:] for p in parts[1:]], ignore_index=True)
    frame = frame[list(TRAJECTORY_COLUMNS)]
    n = len(frame)
    t = np.arange(n) * ts
    if kind == "train":
        f0, f1 = 5.0, 150.0
        T = t[-1]
        # Exponential sweep: equal time per octave, so the mode sees as much as the low band.
        phase = 2 * np.pi * f0 * T / np.log(f1 / f0) * (np.exp(t / T * np.log(f1 / f0)) - 1.0)
        d = amplitude_V * np.sin(phase)
    else:
        rng = np.random.default_rng(seed)
        freqs = np.geomspace(5.0, 150.0, 12)
        d = sum(np.sin(2 * np.pi * f * t + ph) for f, ph in zip(freqs, rng.uniform(0, 2 * np.pi, freqs.size)))
        d = amplitude_V * d / np.max(np.abs(d))
    frame["dither_V"] = d
    return frame
