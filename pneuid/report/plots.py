"""Plots written as PNG files (matplotlib, no screen needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pneuid.io import atomic_open  # noqa: E402


def save_figure(fig: "plt.Figure", path: str | Path) -> Path:
    """Save ``fig`` as PNG atomically and close it."""
    with atomic_open(path, "wb", encoding=None) as fh:
        fig.savefig(fh, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_scan(frame, path: str | Path, title: str = "scan") -> Path:
    """Reference and measured position, position error and pressure errors of a scan (like Fig. 14)."""
    t = frame["time_s"]
    n = 4 if "p1_ref_Pa" in frame else 2
    fig, ax = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True)
    ax[0].plot(t, frame["x_ref_m"] * 1e3, label="reference")
    ax[0].plot(t, frame["x_m"] * 1e3, "--", label="measured")
    ax[0].set_ylabel("x [mm]")
    ax[0].legend(loc="upper right")
    ax[0].set_title(title)
    ax[1].plot(t, (frame["x_ref_m"] - frame["x_m"]) * 1e6)
    ax[1].set_ylabel("x error [µm]")
    if n == 4:
        for i, ch in ((2, 1), (3, 2)):
            ax[i].plot(t, (frame[f"p{ch}_ref_Pa"] - frame[f"p{ch}_Pa"]) / 1e3)
            ax[i].set_ylabel(f"P{ch} error [kPa]")
    ax[-1].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
    return save_figure(fig, path)
