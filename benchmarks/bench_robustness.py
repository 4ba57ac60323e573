"""Wall time of ``pneuid robustness``: N sampled plants on 1 worker against the default number, in one run.

Each plant is the sampled-loop analysis (margins and stability of the three loops) and a scan on
the nonlinear simulator. The controller is case 3 tuned on the default plant with its own valve law;
the tolerance set is :data:`pneuid.robustness.DEFAULT_TOLERANCES`. The issue's target: 200 plants in
at most 60 s on 2 cores.

Usage: ``python benchmarks/bench_robustness.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace


def _controller():  # noqa: ANN202
    from pneuid.config import PlantConfig
    from pneuid.tuning import tuner
    from pneuid.tuning.spec import preset

    return tuner.tune(PlantConfig(), None, replace(preset("case3"), n_starts=4)).spec


def run(quick: bool) -> list[dict]:
    """Rows: plants, jobs, wall time [s], plants per second, stable fraction."""
    from pneuid.config import PlantConfig
    from pneuid.robustness import default_jobs, plant_set, robustness

    spec = _controller()
    plant = PlantConfig()
    n_total = 20 if quick else 200
    # The nominal plant and the corners come first; the Monte Carlo count tops the set up to n_total.
    n_fixed = len(plant_set(_ranges(plant), 0).plants)
    samples = max(n_total - n_fixed, 0)
    rows = []
    for jobs in dict.fromkeys((1, default_jobs())):
        t = time.perf_counter()
        r = robustness(spec, plant, samples=samples, seed=0, jobs=jobs)
        wall = time.perf_counter() - t
        rows.append({"plants": len(r.rows), "jobs": jobs, "wall_s": wall, "plants_per_s": len(r.rows) / wall,
                     "stable_fraction": r.stable_fraction})
    if len(rows) == 2:
        rows[1]["speedup"] = rows[0]["wall_s"] / rows[1]["wall_s"]
    return rows


def _ranges(plant):  # noqa: ANN001, ANN202
    from pneuid.robustness import load_tolerances

    return load_tolerances(None, plant)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 plants instead of 200")
    for row in run(ap.parse_args().quick):
        print(row)
