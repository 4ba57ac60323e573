"""Wall time of ``pneuid tune`` per preset and of ``pneuid demo``: this tree against a baseline commit, in one run.

Each side runs as a user would, in a fresh process (``python -m pneuid.cli``), on the valve model
it fits itself from ``datasets/bench_01.csv``.  The baseline is checked out from git into a
temporary work tree (default: the commit before the sampled-loop tuner, the tuner the speed target
is measured against); both sides use the same interpreter and packages, one after the other.

Usage: ``python benchmarks/bench_tune.py [--quick] [--baseline REV] [--no-baseline] [--no-demo]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINE = "6ff4202"
"""The last commit of the continuous-model tuner."""
PRESETS = ("case1", "case2", "case3", "beyond")


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _run(tree: Path, args: list[str], cwd: Path) -> tuple[float, int, str, float]:
    """Wall time, exit code, output and CPU time (user + sys of the process and its workers) of one CLI call."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    c = _cpu_children()
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pneuid.cli", *args], cwd=cwd, env=env, capture_output=True, text=True)
    return time.perf_counter() - t, p.returncode, p.stdout + p.stderr, _cpu_children() - c


def _stage_times(out: str) -> dict[str, float]:
    """The stages' own wall times from tune's report ("  pressure: ok; …; 9.7 s"), where it gives them."""
    times: dict[str, float] = {}
    for ln in out.splitlines():
        head, _, rest = ln.strip().partition(":")
        if head in ("pressure", "position") and rest.rstrip().endswith(" s"):
            try:
                times[f"{head}_s"] = float(rest.rsplit(";", 1)[-1].strip()[:-2])
            except ValueError:
                pass
    return times


def _side(tree: Path, work: Path, presets: tuple[str, ...], demo: bool) -> dict[str, dict]:
    work.mkdir(parents=True, exist_ok=True)
    data = ROOT / "datasets"
    wall, code, out, _cpu = _run(tree, ["fit-valve", str(data / "bench_01.csv"), "--out", str(work / "valve.json")],
                                 work)
    if code != 0:
        raise RuntimeError(f"fit-valve failed in {tree}:\n{out}")
    rows: dict[str, dict] = {}
    for p in presets:
        wall, code, out, cpu = _run(tree, ["tune", "--valve", str(work / "valve.json"), "--preset", p,
                                           "--out", str(work / f"{p}.toml")], work)
        status = next((ln.split(":")[1].split("[")[0].strip() for ln in out.splitlines() if ln.startswith("tune ")), "?")
        rows[p] = {"wall_s": wall, "cpu_s": cpu, "exit": code, "status": status, **_stage_times(out)}
    if demo:
        wall, code, out, cpu = _run(tree, ["demo", "--out", str(work / "demo")], ROOT)
        rows["demo"] = {"wall_s": wall, "cpu_s": cpu, "exit": code, "status": "ok" if code == 0 else "failed"}
    return rows


def run(quick: bool = False, baseline: str | None = BASELINE, demo: bool = True) -> list[dict]:
    """One row per preset (and the demo): wall time of this tree, of the baseline, and their ratio."""
    presets = ("case1", "case2") if quick else PRESETS
    with tempfile.TemporaryDirectory(prefix="pneuid-bench-tune-") as tmp:
        tmpd = Path(tmp)
        new = _side(ROOT, tmpd / "new", presets, demo and not quick)
        old: dict[str, dict] = {}
        if baseline:
            base = tmpd / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), baseline],
                           check=True, capture_output=True)
            try:
                old = _side(base, tmpd / "old", presets, demo and not quick)
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], capture_output=True)
    rows = []
    for key, r in new.items():
        row = {"what": "demo" if key == "demo" else f"tune --preset {key}", "wall_s": r["wall_s"],
               "cpu_s": r["cpu_s"], "pressure_s": r.get("pressure_s"), "position_s": r.get("position_s"),
               "status": r["status"], "exit": r["exit"]}
        if key in old:
            row.update({"baseline_wall_s": old[key]["wall_s"], "baseline_cpu_s": old[key]["cpu_s"],
                        "baseline_status": old[key]["status"], "speed_up": old[key]["wall_s"] / r["wall_s"],
                        "cpu_ratio": old[key]["cpu_s"] / r["cpu_s"]})
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--baseline", default=BASELINE)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-demo", action="store_true")
    a = ap.parse_args()
    rows = run(a.quick, None if a.no_baseline else a.baseline, not a.no_demo)
    for r in rows:
        print(r)


if __name__ == "__main__":
    main()
