"""Cost of one learning iteration of ``pneuid learn`` against one plain scan of the same controller.

A learning iteration (:func:`pneuid.learn.learn`) is one trial — the scan of docs/design.md §10.1
on the nonlinear simulator with the current feedforward table — plus the update
f_{k+1} = Q(f_k + L e_k) on the FFT grid. The scan is what the iteration must cost; everything
else (building the trial's controller, playing the table through the excitation input, the
update) should add little. Both sides run in this one process, after a warm-up that compiles the
simulator, on the same controller: a fixed proposed-structure cascade with the model feedforward
(no tuning, so the benchmark takes seconds). Usage: ``python benchmarks/bench_learn.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, LoopGains, controller_for, proposed, with_model_feedforward
from pneuid.learn import LearnOptions, convergence, design_model, ilc_update, learn
from pneuid.sim.scan import run_scan


def _spec(cfg: PlantConfig) -> CascadeSpec:
    """A stable proposed-structure cascade with the model feedforward (the gains of the learning tests)."""
    return with_model_feedforward(proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                                           position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((80.0, 20.0, 0.3),))), cfg)


def _best(fn: Callable[[], Any], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def run(quick: bool = False) -> list[dict]:
    """Rows: the plain scan, the learning iteration, the update alone, the one-off convergence check.

    Each row has ``wall_s`` and ``x_scan`` (its wall time over the plain scan's, in this one run);
    the scan's row also has ``sim_s``, the simulated time of one scan.
    """
    cfg = PlantConfig()
    spec = _spec(cfg)
    model = design_model(spec, cfg)
    iterations, repeat = (3, 2) if quick else (10, 5)
    opts = LearnOptions(iterations=iterations)

    def scan(sp: CascadeSpec = spec, seed: int = 0) -> Any:
        return run_scan(controller_for(sp, cfg), cfg, seed=seed)

    first = scan()  # warm-up: compiles (or loads the cached) simulator
    t_scan = _best(scan, repeat)

    def trial(sp: CascadeSpec, seed: int) -> Any:
        return scan(sp, seed).sim.frame

    # learning stops early once the error levels off: divide by the trials that actually ran
    t0 = time.perf_counter()
    res = learn(spec, cfg, trial, model, opts)
    t_learn = time.perf_counter() - t0
    trials = len(res.iterations)
    per_trial = t_learn / trials

    frame = first.sim.frame
    e = (frame["x_ref_m"] - frame["x_m"]).to_numpy()
    f0 = e * 0.0
    t_update = _best(lambda: ilc_update(f0, e, model, opts), max(repeat, 5))
    t_conv = _best(lambda: convergence(model, opts), repeat)
    rows = [
        {"step": "plain scan (run_scan, same controller)", "wall_s": t_scan, "x_scan": 1.0,
         "sim_s": float(first.metrics["duration_s"])},
        {"step": f"learning iteration (mean of {trials} trials, {res.status})", "wall_s": per_trial,
         "x_scan": per_trial / t_scan},
        {"step": "ILC update alone (FFT, L, Q)", "wall_s": t_update, "x_scan": t_update / t_scan},
        {"step": "convergence check |Q(1 - L·P·S)| (once per learn)", "wall_s": t_conv, "x_scan": t_conv / t_scan},
    ]
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer trials and repeats")
    rows = run(ap.parse_args().quick)
    print(f"{'step':60s} {'wall [s]':>10s} {'× scan':>8s}")
    for r in rows:
        print(f"{r['step']:60s} {r['wall_s']:10.4f} {r['x_scan']:8.3f}")


if __name__ == "__main__":
    main()
