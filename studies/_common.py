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
