"""Table III: maximum pressure (per chamber) and position errors of the scan, cases 1–3 (and beyond).

Beyond's row has the paper's feedforward (9) like cases 1–3; the rows ``beyond_model_ff`` and
``beyond_learned_ff`` after it have beyond's gains with the model feedforward and with a learned
table (:func:`pneuid.report.paper.reproduce_paper`). Writes ``<out>/table3/table3_scan.csv`` and
``table3_scan.png`` (the errors beside the paper's) and ``<out>/REPORT.md``.
Run ``python studies/table3_scan.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from _common import parse, tables  # noqa: E402
from pneuid.io import atomic_open  # noqa: E402
from pneuid.report.plots import save_figure  # noqa: E402


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(__doc__.splitlines()[0], argv)
    t = tables(args)["table3_scan"]
    out = args.out / "table3"
    with atomic_open(out / "table3_scan.csv") as fh:
        t.to_csv(fh, float_format="%.6g")
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.5))
    x = np.arange(len(t.index))
    for a, (paper, sim, label) in zip(ax, [("paper_p1_kpa", "sim_p1_kpa", "max P1 error [kPa]"),
                                           ("paper_p2_kpa", "sim_p2_kpa", "max P2 error [kPa]"),
                                           ("paper_position_um", "sim_position_um", "max position error [µm]")]):
        a.bar(x - 0.2, t[paper].fillna(0.0), 0.4, label="paper")
        a.bar(x + 0.2, t[sim], 0.4, label="pneuid (simulator)")
        a.set_xticks(x, t.index, rotation=30, ha="right")
        a.set_title(label)
        a.grid(True, axis="y", alpha=0.3)
        if "position" in sim:
            a.set_yscale("log")  # the feedforward rows are orders of magnitude below the others
    ax[0].legend()
    save_figure(fig, out / "table3_scan.png")
    print(t.to_string(float_format=lambda x: f"{x:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
