"""Speed of the closed-loop simulator: compiled mapaccum vs CasADi's VM vs a plain-Python step loop.

All variants run the same model (the plant equations come from one source, :func:`plant_rhs`,
with the CasADi or the plain-Python backend) and the same simple cascade, on the scan of docs/design.md §10.1
at 1 kHz control with 10 kHz RK4 sub-steps, noise off. The plain-Python loop is slow, so it runs a
shorter stretch and its time is scaled per sample; the ratios are per simulated second, measured in
one run. The plant options of docs/design.md §4.7 that cost most (seal friction, heat exchange) are
timed against the plant without them on the compiled simulator, interleaved, best of several
repeats. Usage: ``python benchmarks/bench_sim.py [--quick] [--options-only]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pneuid.config import PlantConfig
from pneuid.models.ops import PYTHON
from pneuid.models.plant import build_plant, plant_rhs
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
    i1, i2, ix = model.index("pm1"), model.index("pm2"), model.index("xt")
    for k in range(len(ext)):
        y = [xs[i1] + bias[0], xs[i2] + bias[1], q * np.floor(xs[ix] / q + 0.5)]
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
    assert len(xs) == model.n_state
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
    rows += run_options(repeat=3 if quick else 5)
    del nat, vm
    return rows


OPTION_VARIANTS = (
    ("plant options off", {}),
    ("seal friction (LuGre, F_c 10 N, F_s 13 N)", {"friction": {"coulomb_N": 10.0, "stiction_N": 13.0}}),
    ("heat exchange (h 20 W/(m2 K))", {"heat": {"h_W_m2_K": 20.0}}),
    ("seal friction + heat exchange", {"friction": {"coulomb_N": 10.0, "stiction_N": 13.0},
                                       "heat": {"h_W_m2_K": 20.0}}),
)
"""The option variants timed by :func:`run_options` (the first is the reference)."""


def run_options(repeat: int = 5, cycles: int = 3) -> list[dict]:
    """Compiled simulator time per simulated second with the costly plant options on, as ratios to off.

    Every variant is compiled first; then the variants are timed in turn, ``repeat`` rounds, and
    each keeps its best time, so a load change on the machine hits them alike.
    """
    base = PlantConfig()
    traj = scan_trajectory(cycles=cycles, ts=base.timing.ts_s)
    ext = traj.to_frame()[list(SimpleCascade.ext_names)].to_numpy()
    x0 = float(traj.position[0])
    ctrl = SimpleCascade()
    cfgs = [(label, base.with_changes(**changes)) for label, changes in OPTION_VARIANTS]
    for _, cfg in cfgs:
        simulate(ctrl, ext[:300], cfg, x0_m=x0, noise=False)  # compile and load
    best = {label: float("inf") for label, _ in cfgs}
    for _ in range(repeat):
        for label, cfg in cfgs:
            best[label] = min(best[label], _time(lambda c=cfg: simulate(ctrl, ext, c, x0_m=x0, noise=False)))
    ref = best[cfgs[0][0]]
    return [{"variant": label, "wall_s_per_sim_s": best[label] / traj.duration,
             "x_real_time": traj.duration / best[label], "ratio_vs_options_off": best[label] / ref}
            for label, _ in cfgs]


def _time(fn) -> float:  # noqa: ANN001
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--options-only", action="store_true", help="time only the plant options against off")
    args = ap.parse_args()
    rows = run_options(repeat=3 if args.quick else 5) if args.options_only else run(args.quick)
    print(f"{'variant':48s} {'wall s / sim s':>15s} {'× real time':>12s} {'× python':>10s} {'× options off':>14s}")
    for r in rows:
        if "value" in r:
            print(f"{r['variant']:48s} {r['value']:.3g}")
        else:
            py = f"{r['speedup_vs_python']:10.1f}" if "speedup_vs_python" in r else f"{'':10s}"
            off = f"{r['ratio_vs_options_off']:14.2f}" if "ratio_vs_options_off" in r else ""
            print(f"{r['variant']:48s} {r['wall_s_per_sim_s']:15.5f} {r['x_real_time']:12.1f} {py} {off}")


if __name__ == "__main__":
    main()
