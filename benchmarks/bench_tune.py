"""Wall time of the tuner per preset (CasADi/IPOPT NLPs with multi-start and the exact-delay verification).

Usage: ``python benchmarks/bench_tune.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time

from pneuid.config import PlantConfig
from pneuid.tuning import tune
from pneuid.tuning.tuner import clear_cache


def run(quick: bool = False) -> list[dict]:
    """One row per preset: wall time, status, starts tried and the pressure/position bandwidths reached."""
    rows = []
    for preset in (("case1", "case2") if quick else ("case1", "case2", "case3", "beyond")):
        clear_cache()  # the tuner reuses identical stages; time each preset from cold
        t = time.perf_counter()
        r = tune(PlantConfig(), None, preset)
        wall = time.perf_counter() - t
        rows.append({"preset": preset, "wall_s": wall, "status": r.status,
                     "starts": r.pressure.starts_tried + r.position.starts_tried,
                     "pressure_bw_hz": r.pressure.reached.get("bandwidth_90_hz"),
                     "position_bw_hz": r.position.reached.get("bandwidth_3db_hz")})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    rows = run(ap.parse_args().quick)
    print(f"{'preset':8s} {'wall [s]':>9s} {'status':>11s} {'starts':>7s} {'p BW [Hz]':>10s} {'x BW [Hz]':>10s}")
    for r in rows:
        print(f"{r['preset']:8s} {r['wall_s']:9.2f} {r['status']:>11s} {r['starts']:7d} {r['pressure_bw_hz']:10.2f} "
              f"{r['position_bw_hz']:10.2f}")


if __name__ == "__main__":
    main()
