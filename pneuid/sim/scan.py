"""The scan experiment of Fig. 14 / Table III: run it on the simulator and measure the tracking errors."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.sim.interface import Controller
from pneuid.sim.simulator import SimResult, simulate
from pneuid.trajectory import Trajectory, scan_trajectory


TIMERESP_INPUTS = ("x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3")
"""The trajectory signals a scan's :meth:`ScanResult.to_timeresp` gives as inputs."""
TIMERESP_OUTPUTS = ("x_m", "p1_Pa", "p2_Pa", "p1_ref_Pa", "p2_ref_Pa")
"""Measured signals and pressure references (where the controller logs them) given as outputs."""


@dataclass
class ScanResult:
    """A simulated scan: the run, its trajectory and the Table III metrics (docs/design.md §10.1).

    Attributes
    ----------
    sim : SimResult
        The run at the controller rate.
    trajectory : Trajectory
        The reference it followed.
    metrics : dict
        :func:`scan_metrics`: maximum and constant-velocity RMS errors [m, Pa], duration [s].
    """

    sim: SimResult
    trajectory: Trajectory
    metrics: dict[str, Any]

    def report(self) -> str:
        """The Table III metrics as lines (position error in µm, pressure errors in kPa)."""
        return format_metrics(self.metrics)

    def to_frame(self) -> pd.DataFrame:
        """The run's samples: ``time_s``, the trajectory, measured and true signals, commands and controller logs."""
        return self.sim.to_frame()

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: the metrics and how the run was made (seed, initial state, controller type)."""
        from pneuid.io import to_plain

        return to_plain({"format": "pneuid.scan", "metrics": self.metrics, "run": self.sim.meta,
                         "native": self.sim.native, "samples": len(self.sim.frame)})

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``scan.json`` (:meth:`to_dict`) and ``scan.csv`` (:meth:`to_frame`) into ``out_dir``, atomically.

        Returns
        -------
        dict
            ``{"json": path, "csv": path}``.
        """
        from pneuid.io import check_outputs, write_json, write_with

        out = Path(out_dir)
        paths = {"json": out / "scan.json", "csv": out / "scan.csv"}
        check_outputs([], paths.values())
        write_json(paths["json"], self.to_dict())
        write_with(paths["csv"], lambda fh: self.to_frame().to_csv(fh, index=False, float_format="%.12g"))
        return paths

    def plot(self, out_dir: str | Path, title: str = "scan") -> dict[str, Path]:
        """``scan.png``: reference and measured position, position error, pressure errors (like Fig. 14)."""
        from pneuid.report.plots import plot_scan

        return {"scan": plot_scan(self.sim.frame, Path(out_dir) / "scan.png", title)}

    def to_timeresp(self) -> Any:
        """The run as a ``control.TimeResponseData``: inputs :data:`TIMERESP_INPUTS`, outputs those of
        :data:`TIMERESP_OUTPUTS` the run has (labels are the column names, SI units)."""
        import control

        f = self.sim.frame
        ins = [c for c in TIMERESP_INPUTS if c in f]
        outs = [c for c in TIMERESP_OUTPUTS if c in f]
        return control.TimeResponseData(f["time_s"].to_numpy(), f[outs].to_numpy().T, inputs=f[ins].to_numpy().T,
                                        output_labels=outs, input_labels=ins, title="scan")


def run_scan(controller: Controller, plant: PlantConfig | None = None, *, trajectory: Trajectory | None = None,
             cycles: int = 1, seed: int = 0, compiled: bool = True,
             progress: Callable[[int, int], None] | None = None) -> ScanResult:
    """Simulate the scan of docs/design.md §10.1 (or ``trajectory``) with ``controller`` from rest at its start.

    Parameters
    ----------
    controller : Controller
        Reads the trajectory columns ``x_ref_m, v_ref_m_s, a_ref_m_s2, j_ref_m_s3``.
    plant : PlantConfig, optional
    trajectory : Trajectory, optional
        Default: :func:`pneuid.trajectory.scan_trajectory` at the plant's sample time.
    cycles, seed, compiled, progress
        As in :func:`pneuid.sim.simulator.simulate`.
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.controller(controller)
    checks.instance(plant, (PlantConfig, type(None)), "plant"), checks.instance(trajectory, (Trajectory, type(None)), "trajectory")
    if hasattr(getattr(controller, "valve_inverse", None), "transport_delay_s"):
        checks.valve_model(controller.valve_inverse, "controller valve model")
    cfg = plant or PlantConfig()
    traj = trajectory or scan_trajectory(cycles=cycles, ts=cfg.timing.ts_s)
    sim = simulate(controller, traj.to_frame(), cfg, x0_m=float(traj.position[0]), seed=seed,
                   compiled=compiled, progress=progress)
    return ScanResult(sim, traj, scan_metrics(sim, traj.constant_velocity_mask))


def scan_metrics(result: SimResult, constant_velocity: np.ndarray | None = None) -> dict[str, Any]:
    """Maximum and RMS tracking errors of a scan.

    Parameters
    ----------
    result : SimResult
        A closed-loop run whose frame has ``x_ref_m`` and, when the controller logs them,
        ``p1_ref_Pa``/``p2_ref_Pa``.
    constant_velocity : bool array, optional
        Samples of the constant-velocity part of the scan, where the RMS errors are taken.

    Returns
    -------
    dict
        ``max_position_error_m`` (measured encoder vs reference), ``max_pressure_error_Pa``
        [ch1, ch2] (measured vs reference), ``rms_position_error_cv_m`` and
        ``rms_pressure_error_cv_Pa`` over the constant-velocity part (None without a mask).
    """
    f = result.frame
    ex = (f["x_ref_m"] - f["x_m"]).to_numpy()
    out: dict[str, Any] = {"max_position_error_m": float(np.max(np.abs(ex)))}
    if "p1_ref_Pa" in f:
        e1 = (f["p1_ref_Pa"] - f["p1_Pa"]).to_numpy()
        e2 = (f["p2_ref_Pa"] - f["p2_Pa"]).to_numpy()
        out["max_pressure_error_Pa"] = [float(np.max(np.abs(e1))), float(np.max(np.abs(e2)))]
    else:
        e1 = e2 = None
        out["max_pressure_error_Pa"] = None
    if constant_velocity is not None and np.any(constant_velocity):
        m = np.asarray(constant_velocity, dtype=bool)[: len(ex)]
        out["rms_position_error_cv_m"] = float(np.sqrt(np.mean(ex[m] ** 2)))
        out["rms_pressure_error_cv_Pa"] = (
            None if e1 is None else [float(np.sqrt(np.mean(e1[m] ** 2))), float(np.sqrt(np.mean(e2[m] ** 2)))])
    else:
        out["rms_position_error_cv_m"] = None
        out["rms_pressure_error_cv_Pa"] = None
    out["duration_s"] = float(f["time_s"].iloc[-1])
    return out


def format_metrics(m: dict[str, Any]) -> str:
    """Human-readable lines of :func:`scan_metrics`."""
    lines = [f"max position error      {m['max_position_error_m'] * 1e6:10.1f} µm"]
    if m.get("max_pressure_error_Pa"):
        p1, p2 = m["max_pressure_error_Pa"]
        lines.append(f"max pressure error ch1  {p1 / 1e3:10.2f} kPa")
        lines.append(f"max pressure error ch2  {p2 / 1e3:10.2f} kPa")
    if m.get("rms_position_error_cv_m") is not None:
        lines.append(f"rms position error (cv) {m['rms_position_error_cv_m'] * 1e6:10.1f} µm")
    return "\n".join(lines)


def as_logged_run(scan: ScanResult, label: str, seed: int) -> Any:
    """The scan's measured signals as a :class:`pneuid.data.Run` (the logged-run contract, docs/design.md §3.1).

    So that a simulated free-piston run feeds every identification command as a real log would; its
    notes say where it came from.

    Parameters
    ----------
    scan : ScanResult
    label : str
        The controller that ran the scan (written to the notes).
    seed : int
        Seed of the sensor noise (written to the notes).
    """
    import dataclasses

    run = scan.sim.to_run()
    notes = {"generated_by": "pneuid simulate", "controller": label, "seed": seed,
             "native_simulator": bool(scan.sim.native)}
    return dataclasses.replace(run, meta=dataclasses.replace(run.meta, notes=notes))
