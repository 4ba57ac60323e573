"""Table II: position-loop gain and phase margins (with crossover frequencies) and bandwidth, cases 1–3.

Writes ``<out>/table2/table2_position.csv`` and ``table2_position.png`` (measured L_x of each case
on the nonlinear simulator) and ``<out>/REPORT.md``.
Run ``python studies/table2_position.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from _common import parse, tables  # noqa: E402
from pneuid.io import atomic_open  # noqa: E402
from pneuid.report.plots import save_figure  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(__doc__.splitlines()[0], argv)
    t = tables(args)["table2_position"]
    out = args.out / "table2"
    with atomic_open(out / "table2_position.csv") as fh:
        t.to_csv(fh, float_format="%.6g")
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for case in t.index:
        f = pd.read_csv(args.out / "paper" / f"freqresp_{case}" / "freqresp.csv")
        L = f["position_open_loop_re"].to_numpy() + 1j * f["position_open_loop_im"].to_numpy()
        ax[0].semilogx(f["f_hz"], 20 * np.log10(np.abs(L)), "o-", ms=3,
                       label=f"{case}: GM {t.loc[case, 'sim_gm_db']:.1f} dB, PM {t.loc[case, 'sim_pm_deg']:.0f}°")
        ax[1].semilogx(f["f_hz"], np.degrees(np.unwrap(np.angle(L))), "o-", ms=3)
    ax[0].axhline(0, color="k", lw=0.8, ls=":")
    ax[1].axhline(-180, color="k", lw=0.8, ls=":")
    ax[0].set_ylabel("|L_x| [dB]")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [Hz]")
    ax[0].legend()
    ax[0].set_title("Table II: position loop L_x measured on the nonlinear simulator")
    for a in ax:
        a.grid(True, alpha=0.3)
    save_figure(fig, out / "table2_position.png")
    print(t.to_string(float_format=lambda x: f"{x:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
