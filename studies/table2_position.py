"""Table II: position-loop gain and phase margins (with crossover frequencies) and bandwidth, cases 1–3.

Writes ``<out>/table2/table2_position.csv`` and ``table2_position.png`` (measured L_x of each case
on the nonlinear simulator) and ``<out>/REPORT.md``.
Run ``python studies/table2_position.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from _common import bode_by_case, parse, tables
from pneuid.io import atomic_open


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(__doc__.splitlines()[0], argv)
    t = tables(args)["table2_position"]
    out = args.out / "table2"
    with atomic_open(out / "table2_position.csv") as fh:
        t.to_csv(fh, float_format="%.6g")
    labels = {case: f"{case}: GM {t.loc[case, 'sim_gm_db']:.1f} dB, PM {t.loc[case, 'sim_pm_deg']:.0f}°" for case in t.index}
    bode_by_case(args, labels, "position_open_loop", "|L_x| [dB]", "Table II: position loop L_x measured on the nonlinear simulator", 0.0, -180.0, out / "table2_position.png")
    print(t.to_string(float_format=lambda x: f"{x:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
