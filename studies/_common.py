"""What the table studies share: the options and the one run of all cases they read."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from pneuid.report.paper import ensure_paper_run

OUT = Path(__file__).resolve().parent / "out"


def parse(description: str, argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--out", type=Path, default=OUT, help="studies output folder (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help="coarser frequency responses (seconds, for the tests)")
    ap.add_argument("--seed", type=int, default=0)
    return ap.parse_args(argv)


def tables(args: argparse.Namespace) -> dict[str, pd.DataFrame]:
    """Tune and prove cases 1–3 and beyond once (``<out>/paper``), then reuse; REPORT.md beside it."""
    t = ensure_paper_run(args.out / "paper", quick=args.quick, seed=args.seed,
                         progress=lambda s: print(s, file=sys.stderr))
    report = args.out / "paper" / "REPORT.md"
    if report.is_file():
        (args.out / "REPORT.md").write_text(report.read_text())
    return t


def bode_by_case(args: argparse.Namespace, labels: dict[str, str], response: str, ylabel: str, title: str,
                 mag_ref_db: float | None, phase_ref_deg: float, path: Path) -> Path:
    """Bode plot of one measured response (a ``freqresp.csv`` column pair) for each case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pneuid.report.plots import save_figure

    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for case, label in labels.items():
        f = pd.read_csv(args.out / "paper" / f"freqresp_{case}" / "freqresp.csv")
        H = f[f"{response}_re"].to_numpy() + 1j * f[f"{response}_im"].to_numpy()
        ax[0].semilogx(f["f_hz"], 20 * np.log10(np.abs(H)), "o-", ms=3, label=label)
        ax[1].semilogx(f["f_hz"], np.degrees(np.unwrap(np.angle(H))), "o-", ms=3)
    if mag_ref_db is not None:
        ax[0].axhline(mag_ref_db, color="k", lw=0.8, ls=":")
    ax[1].axhline(phase_ref_deg, color="k", lw=0.8, ls=":")
    ax[0].set_ylabel(ylabel)
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [Hz]")
    ax[0].legend()
    ax[0].set_title(title)
    for a in ax:
        a.grid(True, alpha=0.3)
    return save_figure(fig, path)
