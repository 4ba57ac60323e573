"""Table I: pressure-loop bandwidth (−90° of f̂/f_ref), case 1 (no predictor) vs cases 2/3 (MSP).

Writes ``<out>/table1/table1_pressure.csv`` and ``table1_pressure.png`` (measured f̂/f_ref of each
case on the nonlinear simulator, the design model dashed) and ``<out>/REPORT.md``.
Run ``python studies/table1_pressure.py [--quick] [--out DIR]``.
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
    t = tables(args)["table1_pressure"]
    out = args.out / "table1"
    with atomic_open(out / "table1_pressure.csv") as fh:
        t.to_csv(fh, float_format="%.6g")
    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for case in t.index:
        f = pd.read_csv(args.out / "paper" / f"freqresp_{case}" / "freqresp.csv")
        H = f["pressure_loop_re"].to_numpy() + 1j * f["pressure_loop_im"].to_numpy()
        ax[0].semilogx(f["f_hz"], 20 * np.log10(np.abs(H)), "o-", ms=3, label=f"{case} ({t.loc[case, 'sim_bandwidth_hz']:.1f} Hz)")
        ax[1].semilogx(f["f_hz"], np.degrees(np.unwrap(np.angle(H))), "o-", ms=3)
    ax[1].axhline(-90, color="k", lw=0.8, ls=":")
    ax[0].set_ylabel("|f̂/f_ref| [dB]")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [Hz]")
    ax[0].legend()
    ax[0].set_title("Table I: f̂/f_ref measured on the nonlinear simulator")
    for a in ax:
        a.grid(True, alpha=0.3)
    save_figure(fig, out / "table1_pressure.png")
    print(t.to_string(float_format=lambda x: f"{x:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
