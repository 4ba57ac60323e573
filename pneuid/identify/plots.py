"""Plots of a valve fit: measured vs simulated pressure per run, and the fitted flow map (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pneuid.config import VALVE_NAMES


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    from pneuid.io import atomic_open

    with atomic_open(path, "wb", encoding=None) as fh:
        fig.savefig(fh, format="png", dpi=110)
    return path


def plot_pressures(fit: Any, runs: list[Any], names: list[str], out_dir: str | Path) -> list[Path]:
    """One PNG per run: measured and simulated P1, P2 and their difference (``pressure_<run>.png``)."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    written = []
    for run, name in zip(runs, names):
        df = fit.simulate(run, name)
        fig, axes = plt.subplots(2, 2, figsize=(12, 6), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
        t = df["time_s"].to_numpy()
        for c in (1, 2):
            ax, ax_e = axes[0, c - 1], axes[1, c - 1]
            meas = df[f"p{c}_Pa"].to_numpy() / 1e3
            sim = df[f"p{c}_sim_Pa"].to_numpy() / 1e3
            ax.plot(t, meas, lw=0.8, label="measured")
            ax.plot(t, sim, lw=0.8, label="simulated (fitted NL, delay, lag)")
            ax.set_title(f"{name}: chamber {c}")
            ax.set_ylabel("P [kPa abs]")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
            ax_e.plot(t, sim - meas, lw=0.6, color="C3")
            ax_e.set_ylabel("sim − meas [kPa]")
            ax_e.set_xlabel("t [s]")
            ax_e.grid(True, alpha=0.3)
        fig.tight_layout()
        written.append(_save(fig, pressure_plot_path(out_dir, name)))
        plt.close(fig)
    return written


def plot_flow_map(model: Any, out_dir: str | Path, n_pressures: int = 5, truth: Any = None) -> Path:
    """The fitted flow of each valve against its command at several chamber pressures (``flow_map.png``).

    ``truth``, a :class:`pneuid.config.PlantConfig`, adds the plant's true steady flow dashed.
    """
    from pneuid.models.plant import true_valve_flow

    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    u = np.linspace(0.0, 10.0, 201)
    for j, ax in enumerate(axes.ravel()):
        vm = model.valves[j]
        for p in np.linspace(vm.p_lo_Pa, vm.p_hi_Pa, n_pressures):
            line, = ax.plot(u, np.abs(model.valve_flow(j, u, np.full_like(u, p))) * 1e3, label=f"{p / 1e3:.0f} kPa")
            if truth is not None:
                ax.plot(u, np.abs(true_valve_flow(truth, j, u, p)) * 1e3, "--", color=line.get_color(), lw=0.8)
        ax.axvline(vm.u_crack_V, color="k", lw=0.6, ls=":")
        ax.axvline(vm.u_sat_V, color="k", lw=0.6, ls="--")
        ax.set_title(f"{VALVE_NAMES[j]} ({'supply' if vm.supply else 'exhaust'}): u_c {vm.u_crack_V:.2f} V, "
                     f"u_s {vm.u_sat_V:.2f} V")
        ax.set_xlabel("command [V]")
        ax.set_ylabel("|ṁ| [g/s] (isothermal equivalent)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, title="chamber pressure", title_fontsize=7)
    fig.suptitle(f"fitted valve map NL{' (true plant dashed)' if truth is not None else ''}; delay τ "
                 f"{model.transport_delay_s * 1e3:.2f} ms + lag {model.lag_s * 1e3:.2f} ms")
    fig.tight_layout()
    path = _save(fig, flow_map_path(out_dir))
    plt.close(fig)
    return path


def pressure_plot_path(out_dir: str | Path, name: str) -> Path:
    """Where :func:`plot_pressures` writes the plot of run ``name`` (``pressure_<name>.png``, the name made file-safe)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)
    return Path(out_dir) / f"pressure_{safe}.png"


def flow_map_path(out_dir: str | Path) -> Path:
    """Where :func:`plot_flow_map` writes the flow map."""
    return Path(out_dir) / "flow_map.png"


def residuals_plot_path(out_dir: str | Path) -> Path:
    """Where a fit's residual analysis is drawn (``residuals.png``)."""
    return Path(out_dir) / "residuals.png"
