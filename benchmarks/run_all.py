"""Every benchmark in one run: prints one table and writes ``benchmarks/RESULTS.md`` and ``results.json``.

Each row is a ratio measured within this one run (both sides timed on the same machine, minutes
apart at most), so the ratios, not the absolute seconds, are what carries over between machines.
Usage: ``python benchmarks/run_all.py [--quick] [--only SECTION ...]``; ``--only`` re-runs the named
sections and keeps the others from the last ``results.json`` (the header says which were re-run).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_analysis  # noqa: E402
import bench_fit  # noqa: E402
import bench_learn  # noqa: E402
import bench_load  # noqa: E402
import bench_robustness  # noqa: E402
import bench_sim  # noqa: E402
import bench_tune  # noqa: E402


def _table(rows: list[dict]) -> list[str]:
    if not rows:
        return ["(no rows)"]
    keys = list(dict.fromkeys(k for r in rows for k in r))

    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    out += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    return out


class _LoadRows:
    """bench_load's measurement as table rows (it returns one dict for both readers)."""

    @staticmethod
    def run(quick: bool) -> list[dict]:
        r = bench_load.run(rows=200_000 if quick else 2_000_000, repeat=1 if quick else 3)
        rows = [{"reader": k, "rows": r["rows"], "file_MB": r["file_MB"], "seconds": r[k]["seconds_best"],
                 "peak_rss_MB": r[k]["peak_rss_MB"]} for k in ("read_csv", "load_run")]
        rows[1]["time_ratio"] = r["time_ratio"]
        rows[1]["within_limits"] = r["ok"]
        return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller problems (a smoke run)")
    ap.add_argument("--only", nargs="+", metavar="SECTION", default=None,
                    help="re-run only these sections (e.g. tuner robustness); keep the rest from results.json")
    args = ap.parse_args()
    quick, only = args.quick, args.only
    sections = {}
    if only:
        sections = json.loads((HERE / "results.json").read_text())
    t0 = time.perf_counter()
    for name, mod, what in [
        ("simulator", bench_sim, "closed-loop scan at 1 kHz control, 10 kHz RK4: compiled mapaccum vs CasADi VM vs plain Python, and real time"),
        ("valve fit", bench_fit, "fit-valve (CasADi/IPOPT, exact Jacobian, Gauss-Newton) vs scipy least_squares (finite differences) and the linear least-squares floor, against the number of samples"),
        ("analysis", bench_analysis, "exact-delay margins (pneuid) vs python-control on the same discrete loop"),
        ("tuner", bench_tune, "wall time of `pneuid tune` per preset and of `pneuid demo`, each a fresh process on the "
                              "valve it fits from bench_01: this tree against the continuous-model tuner (commit "
                              f"{bench_tune.BASELINE}) checked out beside it, one after the other in this run"),
        ("large log", _LoadRows, "load_run against a plain pandas.read_csv of the same 2 000 000-row log (fresh "
                                 "processes; wall time and peak resident set); limits 3x the time and 500 MB"),
        ("learning", bench_learn, "wall time of one pneuid learn iteration (trial scan + ILC update) against one plain scan of the same controller"),
        ("robustness", bench_robustness, "pneuid robustness: wall time for 200 sampled plants (quick: 20), "
                                         "1 worker against the default number; target 200 plants ≤ 60 s on 2 cores"),
    ]:
        if only and name not in only:
            continue
        print(f"running {name} …", file=sys.stderr)
        sections[name] = {"what": what, "rows": mod.run(quick)}
    lines = ["# Benchmarks", "",
             f"`python benchmarks/run_all.py{' --quick' if quick else ''}` on {platform.machine()}, "
             f"{platform.python_version()}, {time.strftime('%Y-%m-%d')}; {time.perf_counter() - t0:.0f} s in all"
             + (f" (re-run: {', '.join(only)}; the other sections are from the previous full run)." if only else "."),
             ""]
    for name, s in sections.items():
        lines += [f"## {name}", "", s["what"], ""] + _table(s["rows"]) + [""]
    text = "\n".join(lines)
    print(text)
    (HERE / "RESULTS.md").write_text(text)
    (HERE / "results.json").write_text(json.dumps(sections, indent=2, default=float))


if __name__ == "__main__":
    main()
