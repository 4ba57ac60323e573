"""Robustness of case 3, beyond and a deliberately fragile design over one tolerance set.

Each controller runs :func:`pneuid.robustness.robustness` on the nominal plant, the corners and
seeded Monte Carlo plants of the tolerance set ``studies/robustness_cases.toml`` (docs/design.md
§9.2 for the margins, §10.1 for the scan). Case 3 and beyond are read from the table studies' run
(``<out>/paper/controller_<case>.toml``) when it is there, and tuned on the default plant
otherwise. The fragile design is case 3 with both pressure controllers' gains k_p, k_i scaled by
:data:`FRAGILE_GAIN`: it is still stable on the nominal plant, but with a gain margin of about
2 dB instead of 6 dB, which the set's valve-gain (±15 %, ±1.2 dB) and delay tolerances use up.

Writes ``<out>/robustness/robustness_cases.json`` and ``.csv`` (one row per controller: stable
fraction, margin and error distributions, the worst plants), ``robustness_cases.png`` and each
controller's full report in ``<out>/robustness/<case>/`` (``robustness.json``, the per-plant CSV,
the plots). Run ``python studies/robustness_cases.py [--quick] [--samples N] [--cases case3,beyond,fragile]
[--out DIR]``; quick mode evaluates a few Monte Carlo plants beside the corners and tunes with
fewer starts (for the tests).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from _common import OUT  # noqa: E402
from pneuid.io import atomic_open, write_json  # noqa: E402
from pneuid.report.plots import save_figure  # noqa: E402

TOLERANCES = Path(__file__).resolve().parent / "robustness_cases.toml"
"""The study's tolerance set."""
FRAGILE_GAIN = 1.6
"""Factor on case 3's pressure-loop gains k_p, k_i that makes the fragile design."""
SAMPLES, QUICK_SAMPLES = 200, 2
"""Monte Carlo plants per controller (beside the nominal plant and the corners)."""
N_STARTS_QUICK = 4
"""Starts per NLP when quick mode tunes a case itself."""
CASES = ("case3", "beyond", "fragile")


def parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="studies output folder (default: %(default)s)")
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_SAMPLES} Monte Carlo plants (seconds, for the tests)")
    ap.add_argument("--samples", type=int, default=None, help=f"Monte Carlo plants (default {SAMPLES})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: the usable cores)")
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of %(default)s")
    args = ap.parse_args(argv)
    args.cases = tuple(c.strip() for c in args.cases.split(",") if c.strip())
    unknown = [c for c in args.cases if c not in CASES]
    if unknown or not args.cases:
        ap.error(f"--cases: unknown {', '.join(unknown) or '(none given)'} (allowed: {', '.join(CASES)})")
    return args


def controllers(args: argparse.Namespace) -> dict[str, tuple[Any, Path | None, str]]:
    """``{case: (spec, controller file or None, where it came from)}`` for case 3, beyond and the fragile design."""
    from pneuid.config import PlantConfig
    from pneuid.control.cascade import load_controller
    from pneuid.tuning import tuner
    from pneuid.tuning.spec import preset

    out: dict[str, tuple[Any, Path | None, str]] = {}
    wanted = set(args.cases) | ({"case3"} if "fragile" in args.cases else set())
    for case in [c for c in ("case3", "beyond") if c in wanted]:
        path = args.out / "paper" / f"controller_{case}.toml"
        if path.is_file():
            out[case] = (load_controller(path), path, f"read from {path}")
        else:
            spec = preset(case)
            if args.quick:
                spec = dataclasses.replace(spec, n_starts=N_STARTS_QUICK)
            print(f"tuning {case} on the default plant …", file=sys.stderr)
            out[case] = (tuner.tune(PlantConfig(), None, spec).spec, None,
                         f"tuned on the default plant (preset {case}, {spec.pressure_starts} + {spec.position_starts} starts)")
    spec, path, _ = out["case3"]
    scaled = tuple(dataclasses.replace(g, kp=g.kp * FRAGILE_GAIN, ki=g.ki * FRAGILE_GAIN) for g in spec.pressure)
    fragile = dataclasses.replace(spec, name="fragile", pressure=scaled)
    out["fragile"] = (fragile, path, f"case 3 with its pressure-loop gains k_p, k_i × {FRAGILE_GAIN:g}")
    return {c: out[c] for c in args.cases}


def summary_row(case: str, source: str, r: Any) -> dict[str, Any]:
    """One CSV row: the stable fraction, distributions and worst plants of one controller's study."""
    d = r.to_dict()
    dist = d["distributions"]
    worst = d["worst"]

    def um(v: float | None) -> float:
        return np.nan if v is None else v * 1e6

    row = {"case": case, "source": source, "plants": d["plants"]["total"], "stable_fraction": d["stable_fraction"],
           "scan_ok_fraction": d["scan_ok_fraction"], "nominal_stable": d["nominal"]["stable"],
           "nominal_pm_deg": d["nominal"]["min_phase_margin_deg"], "nominal_gm_db": d["nominal"]["min_gain_margin_db"],
           "nominal_error_um": um(d["nominal"]["max_position_error_m"])}
    for key, short in (("min_phase_margin_deg", "pm_deg"), ("min_gain_margin_db", "gm_db")):
        for stat in ("min", "p05", "median"):
            row[f"{short}_{stat}"] = dist[key][stat]
    for stat in ("median", "p95", "max"):
        row[f"error_um_{stat}"] = um(dist["max_position_error_m"][stat])
    for what in ("by_error", "by_gain_margin"):
        w = worst[what]
        row[f"worst_{what}"] = w["label"]
        row[f"worst_{what}_stable"] = w["stable"]
        row[f"worst_{what}_error_um"] = um(w["max_position_error_m"])
        row[f"worst_{what}_gm_db"] = w["min_gain_margin_db"]
    return row


def plot(results: dict[str, Any], path: Path) -> Path:
    """Stable fraction, the margin and error distributions and each controller's worst plant."""
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.8))
    names = list(results)
    x = np.arange(len(names))
    frac = [results[c].stable_fraction * 100 for c in names]
    ax[0].bar(x, frac, color=["tab:red" if f < 100 else "tab:blue" for f in frac])
    for xi, f in zip(x, frac):
        ax[0].text(xi, f + 1, f"{f:.0f} %", ha="center")
    ax[0].set_xticks(x, names)
    ax[0].set_ylim(0, 110)
    ax[0].set_ylabel("stable plants [%]")
    ax[0].set_title("stable (sampled cascade)")
    for a, (key, label, scale) in zip(ax[1:], (("min_phase_margin_deg", "min phase margin [deg]", 1.0),
                                               ("min_gain_margin_db", "min |gain margin| [dB]", 1.0),
                                               ("max_position_error_m", "max position error [µm]", 1e6))):
        data = []
        for c in names:
            v = results[c].to_frame()[key].to_numpy(dtype=float) * scale
            data.append(v[np.isfinite(v)])
        a.boxplot(data, whis=(0, 100))  # whiskers at min and max: the worst plant is the whisker's end
        a.set_xticks(x + 1, names)
        for xi, c in enumerate(names, start=1):
            f = results[c].to_frame()
            bad = ~f["stable"].to_numpy(dtype=bool)
            v = f[key].to_numpy(dtype=float) * scale
            ok = np.isfinite(v)
            a.scatter(np.full(int(np.sum(bad & ok)), xi), v[bad & ok], marker="x", color="tab:red", s=18,
                      label="unstable plant" if xi == 1 else None)
        a.set_title(label)
        a.grid(True, axis="y", alpha=0.3)
    ax[3].set_yscale("log")
    worst = "; ".join(f"{c}: {results[c].worst()['by_gain_margin']['label']}" for c in names)
    fig.suptitle(f"worst plant by gain margin — {worst}", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def main(argv: Sequence[str] | None = None) -> int:
    from pneuid.config import PlantConfig
    from pneuid.robustness import robustness

    args = parse(argv)
    samples = args.samples if args.samples is not None else (QUICK_SAMPLES if args.quick else SAMPLES)
    out = args.out / "robustness"
    results, rows, cases = {}, [], {}
    for case, (spec, path, source) in controllers(args).items():
        print(f"robustness of {case} ({source}) …", file=sys.stderr)
        r = robustness(spec, PlantConfig(), controller_path=path, tolerances=TOLERANCES, samples=samples,
                       seed=args.seed, jobs=args.jobs)
        r.save(out / case)
        results[case] = r
        rows.append(summary_row(case, source, r))
        cases[case] = {"source": source, **r.to_dict()}
        print(r.report())
    table = pd.DataFrame(rows).set_index("case")
    with atomic_open(out / "robustness_cases.csv") as fh:
        table.to_csv(fh, float_format="%.6g")
    write_json(out / "robustness_cases.json",
               {"format": "pneuid.robustness_cases", "version": 1, "tolerances": TOLERANCES.name,
                "ranges": [dataclasses.asdict(r) for r in next(iter(results.values())).plants.ranges],
                "samples": samples, "seed": args.seed, "fragile_gain": FRAGILE_GAIN, "cases": cases})
    plot(results, out / "robustness_cases.png")
    print(table[["plants", "stable_fraction", "pm_deg_min", "gm_db_min", "error_um_median", "error_um_max",
                 "worst_by_gain_margin", "worst_by_error"]].to_string())
    return 0


if __name__ == "__main__":
    sys.exit(main())
