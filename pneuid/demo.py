"""``pneuid demo``: the whole pipeline on the bundled logs, from valve fit to proven controllers.

1. fit the valve model NL (+ delay, lag, NL⁻¹) to ``bench_01``, validated on the held-out ``bench_02``;
2. tune cases 1, 2, 3 of the paper and the beyond-the-paper configuration on the design model built
   from that fit, with NL⁻¹ of the fit in every controller;
3. prove each on the nonlinear simulator: the scan (Table III) and the frequency responses
   (Tables I, II); beyond's row keeps the paper's feedforward (9), and two more scan rows give
   beyond with the model feedforward ``tune`` writes for it and with a feedforward table learned
   on the simulator (``learn_beyond/``);
4. write the report (Markdown with the tables and the plots) and every intermediate file, and a
   ``manifest.json`` recording what produced the folder: versions, inputs with their SHA-256,
   options, solver statistics and wall times.
"""

from __future__ import annotations

import hashlib
import platform
import sys
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

from pneuid.config import PlantConfig
from pneuid.io import check_outputs, write_json, write_text
from pneuid.sim.bench import default_dataset_dir

FIT_RUNS = ("bench_01",)
VALIDATION_RUNS = ("bench_02",)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def demo_inputs(data: Path) -> list[Path]:
    """The files the demo reads from the dataset folder: each run's CSV and sidecar, the true plant."""
    return [data / f"{n}{ext}" for n in (*FIT_RUNS, *VALIDATION_RUNS) for ext in (".csv", ".toml")] + [
        data / "true_plant.toml"]


def demo_outputs(out: Path) -> list[Path]:
    """Every file the demo writes into ``out`` (see :func:`pneuid.report.paper.reproduce_paper`)."""
    from pneuid.report.paper import CASES

    files = ["valve.json", "valve_fit.txt", "flow_map.png", "REPORT.md", "manifest.json", "paper_tables.json",
             "table1_pressure.csv", "table2_position.csv", "table3_scan.csv"]
    for c in CASES:
        files += [f"controller_{c}.toml", f"scan_{c}.json", f"scan_{c}.png",
                  *(f"freqresp_{c}/{n}" for n in ("freqresp.csv", "freqresp.json", "bode_pressure.png",
                                                   "bode_position.png"))]
    return [out / f for f in files]


def versions() -> dict[str, str]:
    """Versions of Python and of the packages pneuid's numbers depend on."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("pneuid", "casadi", "numpy", "scipy", "control", "pandas", "matplotlib"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[name] = "not installed"
    return out


def run_demo(out_dir: str | Path, *, data_dir: str | Path | None = None, quick: bool = False, seed: int = 0,
             say: Callable[[str], None] | None = None, trajectory: str | Path | None = None) -> dict[str, Any]:
    """Run the pipeline into ``out_dir``; returns the manifest.

    Parameters
    ----------
    out_dir : path
        Receives ``valve.json``, ``controller_<case>.toml``, the metrics, plots, ``REPORT.md`` and
        ``manifest.json``.
    data_dir : path, optional
        Folder of the logged runs (default: the bundled ``datasets/``).
    quick : bool
        Coarser frequency responses.
    seed : int
        Sensor-noise seed of the simulations.
    say : callable(str), optional
        Progress messages.
    trajectory : path, optional
        The user's trajectory (CSV or TOML, docs/design.md §10.4) for every scan and for learning;
        checked against the plant before the fit.
    """
    from pneuid.config import load_plant
    from pneuid.data import load_run
    from pneuid.errors import InputError
    from pneuid.identify.fit import fit_valve
    from pneuid.identify.plots import plot_flow_map
    from pneuid.report.paper import reproduce_paper

    tell = say or (lambda s: None)
    out = Path(out_dir)
    data = Path(data_dir) if data_dir else default_dataset_dir()
    if not data.is_dir():
        raise InputError(data, None, "dataset folder not found (run `pneuid datasets generate --out DIR`)")
    # Before the fit: no output replaces a logged run, its sidecar or the true plant, and every
    # output folder can be written.
    check_outputs([*demo_inputs(data), trajectory], demo_outputs(out))
    traj = None
    if trajectory is not None:
        from pneuid.trajectory import check_trajectory, load_trajectory

        ts = PlantConfig().timing.ts_s
        traj = check_trajectory(load_trajectory(trajectory, ts), PlantConfig(), trajectory)
    t_all = time.perf_counter()
    walls: dict[str, float] = {}

    t0 = time.perf_counter()
    tell(f"[1/3] fitting the valve model to {', '.join(FIT_RUNS)} (held out: {', '.join(VALIDATION_RUNS)})")
    fit_runs = [load_run(data / f"{n}.csv") for n in FIT_RUNS]
    val_runs = [load_run(data / f"{n}.csv") for n in VALIDATION_RUNS]
    fit = fit_valve(fit_runs, validate=val_runs)
    valve_path = fit.model.save(out / "valve.json")
    write_text(out / "valve_fit.txt", fit.report() + "\n")
    truth = data / "true_plant.toml"
    true_plant = load_plant(truth) if truth.is_file() else None
    plot_flow_map(fit.model, out, truth=true_plant)
    walls["fit_valve_s"] = time.perf_counter() - t0
    tell(f"      delay {fit.model.delay_s * 1e3:.2f} ms (transport {fit.model.transport_delay_s * 1e3:.2f} ms + "
         f"lag {fit.model.lag_s * 1e3:.2f} ms); NRMSE held-out "
         + ", ".join(f"{k} {v['all'] * 100:.2f} %" for k, v in fit.validation.items()))

    t0 = time.perf_counter()
    tell("[2/3] tuning cases 1–3 and beyond, proving each on the nonlinear simulator")
    plant = PlantConfig()
    res = reproduce_paper(plant, fit.model, out_dir=out, valve_path=valve_path.name, quick=quick, seed=seed,
                          progress=lambda s: tell(f"      {s}"), trajectory=traj)
    walls["tune_and_validate_s"] = time.perf_counter() - t0

    tell("[3/3] writing the report")
    report = (out / "REPORT.md").read_text()
    head = ["# pneuid demo", "",
            f"Valve model fitted to {', '.join(FIT_RUNS)} and validated on {', '.join(VALIDATION_RUNS)} "
            f"(`valve.json`, `valve_fit.txt`): delay {fit.model.delay_s * 1e3:.2f} ms; NRMSE "
            + ", ".join(f"{k} {v['all'] * 100:.2f} %" for k, v in {**fit.nrmse, **fit.validation}.items()) + ".", "",
            "![flow map](flow_map.png)", ""]
    figs = []
    for c in res.cases:
        figs += [f"### {c.name}", "", f"![scan {c.name}](scan_{c.name}.png)",
                 f"![pressure loop {c.name}](freqresp_{c.name}/bode_pressure.png)",
                 f"![position loop {c.name}](freqresp_{c.name}/bode_position.png)", ""]
    for v in res.variants:
        figs += [f"### {v.label}", "", f"![scan {v.label}](scan_{v.name}.png)"]
        if v.learn is not None:
            figs.append(f"![learning {v.label}]({v.controller_path.parent.name}/learn.png)")
        figs.append("")
    write_text(out / "REPORT.md", "\n".join(head) + report.split("\n", 1)[1] + "\n## Plots\n\n" + "\n".join(figs))
    walls["total_s"] = time.perf_counter() - t_all
    inputs = {p.name: _sha256(p) for n in (*FIT_RUNS, *VALIDATION_RUNS) for p in (data / f"{n}.csv", data / f"{n}.toml")}
    manifest = {
        "command": "pneuid demo", "argv": sys.argv[1:], "versions": versions(),
        "inputs": {"data_dir": str(data), "sha256": inputs},
        "options": {"quick": quick, "seed": seed, "fit_runs": list(FIT_RUNS), "validation_runs": list(VALIDATION_RUNS)},
        "solver": {"fit_valve": fit.stats,
                   "tune": {c.name: {"status": c.tune.status, "wall_time_s": c.tune.wall_time_s,
                                     "pressure": {"status": c.tune.pressure.status, "starts": c.tune.pressure.starts_tried,
                                                  "feasible": c.tune.pressure.starts_feasible},
                                     "position": {"status": c.tune.position.status, "starts": c.tune.position.starts_tried,
                                                  "feasible": c.tune.position.starts_feasible}} for c in res.cases},
                   "learn": {v.name: {"status": v.learn.status, "updates": len(v.learn.iterations) - 1,
                                      "convergence_peak": v.learn.convergence.peak()}
                             for v in res.variants if v.learn is not None}},
        "wall_time": walls,
        "outputs": sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != "manifest.json"),
    }
    write_json(out / "manifest.json", manifest)
    return manifest


def summary_table(out_dir: str | Path) -> str:
    """The demo's summary: per case the simulated pressure and position bandwidths [Hz] and the
    largest position error of the scan [µm] beside the paper's, read from the tables in ``out_dir``."""
    import pandas as pd

    out = Path(out_dir)
    t3 = pd.read_csv(out / "table3_scan.csv", index_col="case")
    t1 = pd.read_csv(out / "table1_pressure.csv", index_col="case")
    t2 = pd.read_csv(out / "table2_position.csv", index_col="case")
    lines = ["case     pressure BW [Hz]  position BW [Hz]  max position error [µm]   (paper)"]
    for c in t3.index:
        paper = t3.loc[c, "paper_position_um"]
        if c not in t1.index:  # a scan-only row (beyond's gains with another feedforward)
            lines.append(f"{c:<43} {t3.loc[c, 'sim_position_um']:24.1f}")
            continue
        lines.append(f"{c:<8} {t1.loc[c, 'sim_bandwidth_hz']:16.1f} {t2.loc[c, 'sim_bandwidth_hz']:17.1f} "
                     f"{t3.loc[c, 'sim_position_um']:24.1f}   ({'–' if pd.isna(paper) else f'{paper:.1f}'})")
    return "\n".join(lines)
