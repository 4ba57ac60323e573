"""Bode plots of measured responses with optional linear predictions (Fig. 12, Fig. 13)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pneuid.sim.freqresp.crossings import _unwrapped_deg

if TYPE_CHECKING:
    from pneuid.sim.freqresp.result import MeasuredFRF

__all__ = ["ModelMap", "plot_bode", "plot_pressure_loop", "plot_position_loop"]


ModelMap = Mapping[str, Callable[[np.ndarray], np.ndarray]]
"""Linear predictions to overlay: label → callable ω [rad/s] ↦ complex response."""


def plot_bode(f_hz: np.ndarray, measured: Mapping[str, tuple[np.ndarray, np.ndarray | None]], *,
              models: ModelMap | None = None, title: str = "", phase_low_deg: float | Mapping[str, float] = -180.0,
              phase_lines_deg: tuple[float, ...] = (), mag_lines_db: tuple[float, ...] = (),
              mag_unit: str = "dB", n_model_points: int = 400) -> Any:
    """Bode plot of measured responses (markers, ±2σ band) and linear predictions (lines).

    Parameters
    ----------
    f_hz : array
        Frequencies of the measured lines [Hz].
    measured : mapping label → (H, std)
        Complex responses at ``f_hz`` and their standard errors (or None).
    models : mapping label → callable, optional
        Linear predictions: ω [rad/s] ↦ complex H(jω) (or H(e^{jωT_s})), evaluated on a dense log
        grid over the measured band.
    title : str
    phase_low_deg : float or mapping label → float
        Each phase curve is unwrapped with its lowest-frequency value in (low, low + 360] [deg]; a
        mapping gives ``low`` per label of ``measured`` or ``models`` (−180 for labels not in it).
    phase_lines_deg, mag_lines_db : tuple of float
        Horizontal reference lines (e.g. −90°, −180°, 0 dB, −3 dB).
    mag_unit : str
        Label of the magnitude axis unit.
    n_model_points : int
        Points of the model curves.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.asarray(f_hz, dtype=float)

    def low(label: str) -> float:
        if isinstance(phase_low_deg, Mapping):
            return float(phase_low_deg.get(label, -180.0))
        return float(phase_low_deg)

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ci = 0
    for label, (H, s) in measured.items():
        c = colors[ci % len(colors)]
        ci += 1
        H = np.asarray(H, dtype=complex)
        with np.errstate(divide="ignore"):
            db = 20.0 * np.log10(np.abs(H))
        ph = _unwrapped_deg(H, low(label))
        ax_m.semilogx(f, db, "o", ms=3.5, color=c, label=f"{label} (measured)")
        ax_p.semilogx(f, ph, "o", ms=3.5, color=c)
        if s is not None and np.all(np.isfinite(s)):
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = 2.0 * np.asarray(s) / np.abs(H)
            ax_m.fill_between(f, db - 20.0 / math.log(10.0) * rel, db + 20.0 / math.log(10.0) * rel, color=c, alpha=0.2, lw=0)
            ax_p.fill_between(f, ph - np.degrees(rel), ph + np.degrees(rel), color=c, alpha=0.2, lw=0)
    if models and f.size:
        fm = np.logspace(math.log10(f[0]), math.log10(f[-1]), n_model_points)
        for label, fn in models.items():
            c = colors[ci % len(colors)]
            ci += 1
            Hm = np.asarray(fn(2.0 * np.pi * fm), dtype=complex).ravel()
            with np.errstate(divide="ignore"):
                ax_m.semilogx(fm, 20.0 * np.log10(np.abs(Hm)), "-", color=c, label=label)
            ax_p.semilogx(fm, _unwrapped_deg(Hm, low(label)), "-", color=c)
    for y in mag_lines_db:
        ax_m.axhline(y, color="0.5", lw=0.8, ls=":")
    for y in phase_lines_deg:
        ax_p.axhline(y, color="0.5", lw=0.8, ls=":")
    ax_m.set_ylabel(f"magnitude [{mag_unit}]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    if title:
        ax_m.set_title(title)
    ax_m.legend(loc="best", fontsize=8)
    for a in (ax_m, ax_p):
        a.grid(True, which="both", alpha=0.3)
    return fig


def plot_pressure_loop(frf: MeasuredFRF, path: str | Path | None = None, models: ModelMap | None = None,
                       title: str | None = None) -> Any:
    """Bode plot of the measured f̂/f_ref (Fig. 12) with its −90° bandwidth and optional linear predictions.

    Returns the saved path if ``path`` is given (the figure is closed), else the figure.
    """
    bw = frf.bandwidths().pressure_hz
    head = title or f"pressure loop f̂/f_ref ({frf.meta.get('controller', '')})"
    if math.isfinite(bw):
        head += f" — −90° at {bw:.1f} Hz"
    fig = plot_bode(frf.f_hz, {"f̂/f_ref": (frf.pressure_loop, frf.pressure_loop_std)}, models=models, title=head,
                    phase_lines_deg=(-90.0,), mag_lines_db=(0.0,))
    if math.isfinite(bw):
        for a in fig.axes:
            a.axvline(bw, color="0.3", lw=0.8, ls="--")
    return _finish(fig, path)


def plot_position_loop(frf: MeasuredFRF, path: str | Path | None = None, models: ModelMap | None = None,
                       closed_loop_models: ModelMap | None = None, title: str | None = None) -> Any:
    """Bode plot of the measured L_x and T (Fig. 13) with the margins and optional linear predictions.

    ``models`` overlay L_x, ``closed_loop_models`` overlay T. Returns the saved path if ``path`` is
    given (the figure is closed), else the figure.
    """
    m = frf.margins()
    bw = frf.bandwidths().position_hz
    head = title or f"position loop ({frf.meta.get('controller', '')})"
    parts = []
    if math.isfinite(m.gain_margin_db):
        parts.append(f"GM {m.gain_margin_db:.1f} dB ({m.phase_crossover_hz:.1f} Hz)")
    if math.isfinite(m.phase_margin_deg):
        parts.append(f"PM {m.phase_margin_deg:.0f}° ({m.gain_crossover_hz:.1f} Hz)")
    if math.isfinite(bw):
        parts.append(f"BW {bw:.1f} Hz")
    if parts:
        head += "\n" + ", ".join(parts)
    all_models: dict[str, Callable[[np.ndarray], np.ndarray]] = {}
    lows = {"L_x": -360.0}
    for lab, fn in (models or {}).items():
        all_models[f"L_x {lab}"] = fn
        lows[f"L_x {lab}"] = -360.0
    for lab, fn in (closed_loop_models or {}).items():
        all_models[f"T {lab}"] = fn
    fig = plot_bode(frf.f_hz, {"L_x": (frf.position_open_loop, frf.position_open_loop_std),
                               "T": (frf.position_closed_loop, frf.position_closed_loop_std)},
                    models=all_models, title=head, phase_low_deg=lows, phase_lines_deg=(-180.0,),
                    mag_lines_db=(0.0, -3.0))
    for x, ls in ((m.gain_crossover_hz, "--"), (m.phase_crossover_hz, "-.")):
        if math.isfinite(x):
            for a in fig.axes:
                a.axvline(x, color="0.3", lw=0.8, ls=ls)
    return _finish(fig, path)


def _finish(fig: Any, path: str | Path | None) -> Any:
    if path is None:
        return fig
    from pneuid.report.plots import save_figure

    return save_figure(fig, path)
