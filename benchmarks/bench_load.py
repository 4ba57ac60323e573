"""Speed and memory of the run loader on a large log: ``pneuid.data.load_run`` against a plain ``pandas.read_csv``.

The log is a blocked-piston valve-bench run of ``--rows`` samples (default 2 000 000, about 90 MB):
the commands and pressures of the bundled ``bench_01`` repeated, the time column a uniform 5 kHz
grid printed to µs, with a sidecar. Each measurement runs in a fresh Python process (so that one
does not inherit the other's heap) and reports its wall time and the process's peak resident set
(``VmHWM``, which counts pyarrow's and numpy's buffers, not only Python objects) together with
the resident set after the imports, before the file is touched. ``pandas.read_csv`` is timed with
its default C engine and no options: the reference the loader is held to (at most 3× its time,
at most 500 MB peak).

Usage: ``python benchmarks/bench_load.py [--rows N] [--repeat K] [--json PATH]``; or ``run(rows)``.
The numbers are written as JSON (default ``benchmarks/bench_load.json``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

_CHILD = r"""
import json, sys, time
kind, path = sys.argv[1], sys.argv[2]


def hwm_kib():
    # VmHWM is this process's own peak (a new address space at exec); ru_maxrss is not: Linux carries
    # it over from the parent, so a large parent (benchmarks/run_all.py) would set every child's figure
    with open("/proc/self/status") as fh:
        return next(int(ln.split()[1]) for ln in fh if ln.startswith("VmHWM:"))



import numpy, pandas
if kind == "load_run":
    import pyarrow, pyarrow.csv  # imported by load_run anyway: counted in the baseline of both
    from pneuid.data import load_run
base = hwm_kib()
t0 = time.perf_counter()
if kind == "read_csv":
    frame = pandas.read_csv(path)
else:
    frame = load_run(path).data
dt = time.perf_counter() - t0
peak = hwm_kib()
print(json.dumps({"seconds": dt, "peak_rss_MB": peak / 1024, "baseline_rss_MB": base / 1024,
                  "rows": int(len(frame)), "columns": list(frame.columns)}))
"""


def make_log(directory: Path, rows: int) -> Path:
    """Write the large run (CSV + sidecar) into ``directory``; return the CSV path."""
    src = ROOT / "datasets" / "bench_01.csv"
    lines = src.read_text().splitlines()[1:]
    cells = [ln.split(",", 1)[1] for ln in lines]  # everything but the time
    out = directory / "big_run.csv"
    with out.open("w") as fh:
        fh.write("time_s,u1_in_V,u1_out_V,u2_in_V,u2_out_V,p1_Pa,p2_Pa\n")
        chunk = 100_000
        for start in range(0, rows, chunk):
            stop = min(rows, start + chunk)
            fh.write("".join(f"{k * 2e-4:.6f},{cells[k % len(cells)]}\n" for k in range(start, stop)))
    (directory / "big_run.toml").write_text((ROOT / "datasets" / "bench_01.toml").read_text())
    return out


def _child(kind: str, path: Path) -> dict[str, Any]:
    env_path = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", _CHILD, kind, str(path)], capture_output=True, text=True,
                          env={**__import__("os").environ, "PYTHONPATH": env_path}, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run(rows: int = 2_000_000, repeat: int = 3) -> dict[str, Any]:
    """Measure both readers ``repeat`` times each (best time, largest peak) on a log of ``rows`` samples."""
    with tempfile.TemporaryDirectory() as d:
        path = make_log(Path(d), rows)
        size_MB = path.stat().st_size / 1e6
        res: dict[str, Any] = {"rows": rows, "file_MB": round(size_MB, 1)}
        for kind in ("read_csv", "load_run"):
            runs = [_child(kind, path) for _ in range(repeat)]
            res[kind] = {"seconds_best": min(r["seconds"] for r in runs),
                         "seconds_all": [round(r["seconds"], 3) for r in runs],
                         "peak_rss_MB": max(r["peak_rss_MB"] for r in runs),
                         "baseline_rss_MB": max(r["baseline_rss_MB"] for r in runs),
                         "rows": runs[0]["rows"]}
    res["time_ratio"] = res["load_run"]["seconds_best"] / res["read_csv"]["seconds_best"]
    res["limits"] = {"time_ratio_max": 3.0, "peak_rss_MB_max": 500.0}
    res["ok"] = bool(res["time_ratio"] <= 3.0 and res["load_run"]["peak_rss_MB"] <= 500.0)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=2_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", type=Path, default=HERE / "bench_load.json")
    a = ap.parse_args()
    res = run(a.rows, a.repeat)
    a.json.write_text(json.dumps(res, indent=2) + "\n")
    r, p = res["read_csv"], res["load_run"]
    print(f"{res['rows']} rows, {res['file_MB']} MB")
    print(f"pandas.read_csv : {r['seconds_best']:.2f} s, peak RSS {r['peak_rss_MB']:.0f} MB "
          f"(after imports {r['baseline_rss_MB']:.0f} MB)")
    print(f"pneuid load_run : {p['seconds_best']:.2f} s, peak RSS {p['peak_rss_MB']:.0f} MB "
          f"(after imports {p['baseline_rss_MB']:.0f} MB)")
    print(f"ratio {res['time_ratio']:.2f} (limit 3), {'ok' if res['ok'] else 'NOT ok'}; wrote {a.json}")


if __name__ == "__main__":
    main()
