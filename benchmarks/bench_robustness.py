"""Time of ``pneuid robustness``: N sampled plants on 1 worker against the default number, in one run.

Each plant is the sampled-loop analysis (margins and stability of the three loops) and a scan on
the nonlinear simulator. The controller is case 3 tuned on the default plant with its own valve law;
the tolerance set is :data:`pneuid.robustness.DEFAULT_TOLERANCES`. The issue's target: 200 plants in
at most 60 s on 2 cores.

Rows: wall time and CPU time (user + sys of this process and its worker processes; the first row
includes the C compilation of the simulator when the compiled-model cache does not hold it yet)
per job count; the last row is the CPU time per plant of the earlier path (the tuner's whole
verification and the scan on CasADi's virtual machine with the plant's parameters as constants)
and of the current one on the same plants, taken in turn, and their ratio. On a shared machine the
CPU times and the ratio are the figures to compare; the wall times depend on the load.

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


def _per_plant(spec, plant, values_list) -> tuple[float, float]:  # noqa: ANN001
    """CPU seconds per plant of the earlier evaluation and of the current one, plant by plant in turn.

    Earlier: the tuner's whole verification and the scan on CasADi's virtual machine with the
    plant's parameters as constants. Current: :func:`pneuid.robustness.evaluate_plant` on the
    compiled run-time-parameter simulator. Taking them in turn gives both the same machine load.
    """
    from pneuid.robustness import _Context, _scan, evaluate_plant, perturbed_model, perturbed_plant
    from pneuid.tuning.verify import verify_position, verify_pressure

    max_delay = max(perturbed_plant(plant, v).timing.valve_delay_s for v in values_list)
    old, new = _Context(spec, None, plant, None, 0, None), _Context(spec, None, plant, None, 0, max_delay)
    _scan(old, plant), _scan(new, plant)  # builds the controller and both simulators outside the timing
    t_old = t_new = 0.0
    for values in values_list:
        t = _cpu()
        p = perturbed_plant(plant, values)
        model = perturbed_model(plant, None, values)
        verify_pressure(model, spec.pressure, spec.predictor)
        verify_position(model, spec.position, spec.pressure, spec.predictor)
        _scan(old, p)
        t_old += _cpu() - t
        t = _cpu()
        evaluate_plant(new, 0, "sample", "", values)
        t_new += _cpu() - t
    return t_old / len(values_list), t_new / len(values_list)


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
    k = 5 if quick else 20
    earlier, current = _per_plant(spec, plant, [v for _, _, v in result.plants.plants[:k]])
    rows.append({"plants": k, "jobs": 1, "path": "per plant: earlier / current", "cpu_s_earlier": earlier,
                 "cpu_s_current": current, "ratio_cpu": earlier / current})
    return rows


def _ranges(plant):  # noqa: ANN001, ANN202
    from pneuid.robustness import load_tolerances

    return load_tolerances(None, plant)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 plants instead of 200")
    for row in run(ap.parse_args().quick):
        print(row)
