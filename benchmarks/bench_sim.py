"""Speed of the closed-loop simulator: compiled mapaccum vs CasADi's VM vs a plain-Python step loop.

All variants run the same model (the plant equations come from one source, :func:`plant_rhs`,
with the CasADi or the plain-Python backend) and the same simple cascade, on the scan of docs/design.md §10.1
at 1 kHz control with 10 kHz RK4 sub-steps, noise off. The plain-Python loop is slow, so it runs a
shorter stretch and its time is scaled per sample; the ratios are per simulated second, measured in
one run. Usage: ``python benchmarks/bench_sim.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pneuid.config import PlantConfig
from pneuid.models.ops import PYTHON
from pneuid.models.plant import N_STATE, build_plant, plant_rhs
from pneuid.sim.controllers import SimpleCascade
from pneuid.sim.simulator import delay_split, measure, simulate  # noqa: F401  (measure: same sensor model)
from pneuid.trajectory import scan_trajectory


def python_loop(cfg: PlantConfig, ctrl: SimpleCascade, ext: np.ndarray, x0: float) -> np.ndarray:
    """The closed loop stepped in plain Python: plant by the PYTHON backend, controller by its Function."""
    model = build_plant(cfg)
    ts, n_sub = cfg.timing.ts_s, cfg.timing.substeps
    h = ts / n_sub
    n_full, frac = delay_split(cfg)
    step = ctrl.step_function(cfg)
    theta = ctrl.parameters(cfg)
    xs = list(model.initial_state(cfg.p_set, cfg.p_set, x0))
    xc = np.zeros(ctrl.n_state(ts))
    hist = [[0.0] * 4 for _ in range(n_full + 1)]
    q = cfg.sensors.encoder_resolution_m
    bias = cfg.sensors.pressure_bias_Pa
    f = lambda x, u: plant_rhs(cfg, x, u, PYTHON)  # noqa: E731
    out = np.zeros((len(ext), 3))
    for k in range(len(ext)):
        y = [xs[10] + bias[0], xs[11] + bias[1], q * np.floor(xs[4] / q + 0.5)]
        out[k] = y
        xc_n, u, _ = step(xc, y, ext[k], theta)
        xc = np.asarray(xc_n).ravel()
        u = [min(max(float(v), 0.0), 10.0) for v in np.asarray(u).ravel()]
        hist.append(u)
        newer, older = hist[-1 - n_full], hist[-2 - n_full]
        for j in range(n_sub):
            ud = newer if j >= frac else older
            k1 = f(xs, ud)
            k2 = f([a + h / 2 * b for a, b in zip(xs, k1)], ud)
            k3 = f([a + h / 2 * b for a, b in zip(xs, k2)], ud)
            k4 = f([a + h * b for a, b in zip(xs, k3)], ud)
            xs = [a + h / 6 * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(xs, k1, k2, k3, k4)]
        hist.pop(0)
    assert len(xs) == N_STATE
    return out


def run(quick: bool = False) -> list[dict]:
    """Measure and return one row per variant (seconds per simulated second, ratio to real time)."""
    cfg = PlantConfig()
    traj = scan_trajectory(ts=cfg.timing.ts_s)
    ext = traj.to_frame()[list(SimpleCascade.ext_names)].to_numpy()
    x0 = float(traj.position[0])
    ctrl = SimpleCascade()
    sim_s = traj.duration
    rows = []

    def timed(label: str, fn, seconds: float, repeat: int = 3) -> float:  # noqa: ANN001
        fn()  # warm-up (compiles and caches)
        best = min(_time(fn) for _ in range(repeat))
        per = best / seconds
        rows.append({"variant": label, "wall_s_per_sim_s": per, "x_real_time": 1.0 / per})
        return per

    nat = timed("compiled mapaccum (C, -O2 -ffast-math)",
                lambda: simulate(ctrl, ext, cfg, x0_m=x0, noise=False), sim_s)
    vm = timed("CasADi VM mapaccum", lambda: simulate(ctrl, ext, cfg, x0_m=x0, noise=False, compiled=False), sim_s)
    n_py = 100 if quick else 400
    py = timed(f"plain-Python step loop ({n_py} samples)", lambda: python_loop(cfg, ctrl, ext[:n_py], x0),
               n_py * cfg.timing.ts_s, repeat=1)
    # Same model: the loops agree on the first samples (noise off).
    ref = simulate(ctrl, ext[:n_py], cfg, x0_m=x0, noise=False).frame[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
    dev = float(np.max(np.abs(python_loop(cfg, ctrl, ext[:n_py], x0)[:, :2] - ref[:, :2])))
    for r in rows:
        r["speedup_vs_python"] = py / r["wall_s_per_sim_s"]
    rows.append({"variant": "check: max |p| difference python vs compiled [Pa]", "value": dev})
    del nat, vm
    return rows


def _time(fn) -> float:  # noqa: ANN001
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    rows = run(ap.parse_args().quick)
    print(f"{'variant':48s} {'wall s / sim s':>15s} {'× real time':>12s} {'× python':>10s}")
    for r in rows:
        if "value" in r:
            print(f"{r['variant']:48s} {r['value']:.3g}")
        else:
            print(f"{r['variant']:48s} {r['wall_s_per_sim_s']:15.5f} {r['x_real_time']:12.1f} {r['speedup_vs_python']:10.1f}")


if __name__ == "__main__":
    main()
