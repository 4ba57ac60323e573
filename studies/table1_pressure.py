"""Table I: pressure-loop bandwidth (−90° of f̂/f_ref), case 1 (no predictor) vs cases 2/3 (MSP).

Writes ``<out>/table1/table1_pressure.csv`` and ``table1_pressure.png`` (measured f̂/f_ref of each
case on the nonlinear simulator, the design model dashed) and ``<out>/REPORT.md``.
Run ``python studies/table1_pressure.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from _common import bode_by_case, parse, tables
from pneuid.io import atomic_open


def main(argv: Sequence[str] | None = None) -> int:
    args = parse(__doc__.splitlines()[0], argv)
    t = tables(args)["table1_pressure"]
    out = args.out / "table1"
    with atomic_open(out / "table1_pressure.csv") as fh:
        t.to_csv(fh, float_format="%.6g")
    labels = {case: f"{case} ({t.loc[case, 'sim_bandwidth_hz']:.1f} Hz)" for case in t.index}
    bode_by_case(args, labels, "pressure_loop", "|f̂/f_ref| [dB]", "Table I: f̂/f_ref measured on the nonlinear simulator", None, -90.0, out / "table1_pressure.png")
    print(t.to_string(float_format=lambda x: f"{x:.2f}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
