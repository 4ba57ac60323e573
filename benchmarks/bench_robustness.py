"""Time of ``pneuid robustness``: N sampled plants on 1 worker against the default number, in one run.

Each plant is the sampled-loop analysis (margins and stability of the three loops) and a scan on
the nonlinear simulator. The controller is case 3 tuned on the default plant with its own valve law;
the tolerance set is :data:`pneuid.robustness.DEFAULT_TOLERANCES`. The issue's target: 200 plants in
at most 60 s on 2 cores.

Rows: wall time and CPU time (user + sys of this process and its worker processes) per job count;
the last row is the earlier per-plant path on a few plants of the same set, in the same run (the
tuner's whole verification and the scan on CasADi's virtual machine with the plant's parameters as
constants), and ``ratio_cpu`` says how many times more CPU time a plant took on it. On a shared
machine the CPU times and the ratio are the figures to compare; the wall times depend on the load.

Usage: ``python benchmarks/bench_robustness.py [--quick]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from dataclasses import replace


def _controller():  # noqa: ANN202
    from pneuid.config import PlantConfig
    from pneuid.tuning import tuner
    from pneuid.tuning.spec import preset

    return tuner.tune(PlantConfig(), None, replace(preset("case3"), n_starts=4)).spec


def _cpu() -> float:
    """User + sys CPU seconds of this process and its reaped children."""
    own, kids = os.times(), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.user + own.system + kids.ru_utime + kids.ru_stime


def _earlier_path(spec, plant, values_list) -> float:  # noqa: ANN001
    """CPU seconds per plant of the earlier evaluation: full tuner verification and a VM scan."""
    from pneuid.robustness import _Context, _model, _scan, perturbed_plant
    from pneuid.tuning.tuner import verify_position, verify_pressure

    ctx = _Context(spec, None, plant, None, 0, None)
    _scan(ctx, plant)  # builds the controller and the VM function outside the timing
    t = _cpu()
    for values in values_list:
        p = perturbed_plant(plant, values)
        model = _model(p, None, values.get("valve_gain", 1.0))
        verify_pressure(model, spec.pressure, spec.predictor)
        verify_position(model, spec.position, spec.pressure, spec.predictor)
        _scan(ctx, p)
    return (_cpu() - t) / len(values_list)


def run(quick: bool) -> list[dict]:
    """Rows: plants, jobs, wall time [s], CPU time [s], plants per second, stable fraction."""
    from pneuid.config import PlantConfig
    from pneuid.robustness import default_jobs, plant_set, robustness

    spec = _controller()
    plant = PlantConfig()
    n_total = 20 if quick else 200
    # The nominal plant and the corners come first; the Monte Carlo count tops the set up to n_total.
    n_fixed = len(plant_set(_ranges(plant), 0).plants)
    samples = max(n_total - n_fixed, 0)
    rows = []
    result = None
    for jobs in dict.fromkeys((1, default_jobs())):
        c, t = _cpu(), time.perf_counter()
        result = robustness(spec, plant, samples=samples, seed=0, jobs=jobs)
        wall, cpu = time.perf_counter() - t, _cpu() - c
        rows.append({"plants": len(result.rows), "jobs": jobs, "wall_s": wall, "cpu_s": cpu,
                     "plants_per_s": len(result.rows) / wall, "stable_fraction": result.stable_fraction})
    if len(rows) == 2:
        rows[1]["speedup"] = rows[0]["wall_s"] / rows[1]["wall_s"]
    k = 5 if quick else 10
    per_plant = rows[0]["cpu_s"] / rows[0]["plants"]
    earlier = _earlier_path(spec, plant, [v for _, _, v in result.plants.plants[:k]])
    rows.append({"plants": k, "jobs": 1, "path": "earlier (full verification, VM scan)",
                 "cpu_s_per_plant": earlier, "ratio_cpu": earlier / per_plant})
    return rows


def _ranges(plant):  # noqa: ANN001, ANN202
    from pneuid.robustness import load_tolerances

    return load_tolerances(None, plant)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 plants instead of 200")
    for row in run(ap.parse_args().quick):
        print(row)
