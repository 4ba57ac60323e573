"""Tracking metrics of a simulated scan (Table III of the paper)."""

from __future__ import annotations

from typing import Any

import numpy as np

from pneuid.sim.simulator import SimResult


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
