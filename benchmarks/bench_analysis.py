"""Exact-delay frequency analysis: pneuid.analysis against python-control on the same discrete loop.

The loop is the conventional pressure loop sampled at 1 kHz: a PI on the ZOH equivalent of 1/s with
the valve delay as z^−N (N = 10). python-control needs the delay as a polynomial of degree N in its
transfer function; pneuid keeps z^−N as a factor. Both compute the gain and phase margins; the table
gives the time of each and the largest difference in the margins (they must agree). The same is
repeated for longer delays (N = 10, 40, 160, i.e. a pressure loop at 1, 4 and 16 kHz) to show how each
grows. Usage: ``python benchmarks/bench_analysis.py [--quick]``.
"""

from __future__ import annotations

import argparse
import time
import warnings

import control
import numpy as np

from pneuid.analysis import DelayLoop, margins
from pneuid.control.blocks import PI


def _loops(rate_hz: float) -> tuple[object, control.TransferFunction]:
    ts = 1.0 / rate_hz
    loop = DelayLoop(PI(60.0, 600.0), control.tf([1.0], [1.0, 0.0]), 0.010).discrete(ts)
    L_pc = control.minreal(loop.loop_gain_tf(), verbose=False)
    return loop, L_pc


def _best(fn, repeat: int) -> float:  # noqa: ANN001
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def run(quick: bool = False) -> list[dict]:
    """One row per loop size: times of both, their ratio and the largest margin difference."""
    rows = []
    for rate in ([1000.0, 4000.0] if quick else [1000.0, 4000.0, 16000.0]):
        loop, L_pc = _loops(rate)
        ours = margins(loop)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, _sm, _wpc, _wgc, _wms = control.stability_margins(L_pc)
        repeat = 3 if quick else 5
        t_ours = _best(lambda: margins(loop), repeat)  # noqa: B023
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t_pc = _best(lambda: control.stability_margins(L_pc), repeat)  # noqa: B023
        rows.append({
            "rate_hz": rate, "delay_samples": loop.n_delay,
            "pneuid_s": t_ours, "python_control_s": t_pc, "ratio_pc_over_pneuid": t_pc / t_ours,
            "pm_deg": ours.phase_margin_deg, "pm_deg_python_control": float(pm),
            "gm": ours.gain_margin, "gm_python_control": float(gm),
            "max_rel_diff": max(abs(ours.phase_margin_deg - pm) / abs(pm), abs(ours.gain_margin - gm) / abs(gm)),
        })
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    rows = run(ap.parse_args().quick)
    print(f"{'rate':>7s} {'N':>4s} {'pneuid [ms]':>12s} {'python-control [ms]':>20s} {'ratio':>7s} {'PM [deg]':>9s} {'max rel diff':>13s}")
    for r in rows:
        print(f"{r['rate_hz']:7.0f} {r['delay_samples']:4d} {r['pneuid_s'] * 1e3:12.2f} {r['python_control_s'] * 1e3:20.2f} "
              f"{r['ratio_pc_over_pneuid']:7.2f} {r['pm_deg']:9.3f} {r['max_rel_diff']:13.2e}")


if __name__ == "__main__":
    main()
