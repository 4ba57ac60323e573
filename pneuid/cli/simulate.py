"""``pneuid simulate``: the scan on the nonlinear simulator and its tracking metrics (Table III)."""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import (
    Progress,
    controller_option,
    no_compile_option,
    out_dir_option,
    plant_option,
    load_user_trajectory,
    reports_errors,
    seed_option,
    trajectory_option,
)

OUTPUTS = ("timeseries.csv", "scan_metrics.json", "scan.png", "run.csv", "run.toml")
"""The files ``--out`` receives."""
SPACE_PER_CYCLE = 4e6
"""Free space asked of ``--out`` per scan cycle before the run [bytes] (a cycle's files take about 0.8 MB)."""


@click.command("simulate")
@controller_option("Controller file (TOML, as `pneuid tune` writes it); default: a simple PI + lead cascade.",
                   required=False)
@plant_option()
@out_dir_option("Folder for timeseries.csv, scan_metrics.json, scan.png and the run as a logged run "
                "(run.csv + run.toml, the contract of docs/design.md §3.1, with x_m).", required=False)
@click.option("--cycles", type=click.IntRange(1, 100), default=1, show_default=True,
              help="Back-and-forth scans of the default scan (a TOML trajectory sets its own).")
@trajectory_option()
@seed_option()
@no_compile_option()
@click.option("--allow-unstable", is_flag=True,
              help="Run a controller that is unstable on its design model (refused otherwise, docs/design.md §9.8).")
@reports_errors
def simulate_command(controller_path: str | None, plant_path: str | None, out_dir: str | None, cycles: int,
                     trajectory_path: str | None, seed: int, no_compile: bool, allow_unstable: bool) -> None:
    """Run the scan on the nonlinear simulator and print the tracking metrics (Table III)."""
    from pneuid.config import load_plant
    from pneuid.control.cascade import controller_for, load_controller
    from pneuid.data import save_run
    from pneuid.io import check_outputs, valve_model_file, write_json
    from pneuid.sim.controllers import SimpleCascade
    from pneuid.sim.scan import as_logged_run, run_scan
    from pneuid.tuning.check import verify_controller

    from pneuid.errors import InputError

    if trajectory_path is not None and cycles != 1:
        raise InputError("--cycles", None, "applies to the default scan only; a TOML trajectory sets its own cycles")
    spec = load_controller(controller_path) if controller_path else None
    if out_dir:
        check_outputs([controller_path, plant_path, trajectory_path,
                       valve_model_file(spec.valve_model, controller_path) if spec is not None else None],
                      [Path(out_dir) / n for n in OUTPUTS], space=SPACE_PER_CYCLE * cycles)
    plant = load_plant(plant_path)
    trajectory = load_user_trajectory(trajectory_path, plant)
    if spec is not None and controller_path:
        for line in verify_controller(spec, plant, controller_path, allow_unstable):  # before it runs
            click.echo(line, err=True)
        controller = controller_for(spec, plant, controller_path)
        label = f"{spec.name} ({spec.structure})"
    else:
        controller, label = SimpleCascade(), "simple PI + lead cascade"
    bar = Progress("simulate", 1)
    try:
        scan = run_scan(controller, plant, trajectory=trajectory, cycles=cycles, seed=seed, compiled=not no_compile,
                        progress=bar)
    finally:
        bar.close()
    traj, metrics = scan.trajectory, dict(scan.metrics, controller=label)
    click.echo(f"scan: {traj.duration:.2f} s, {traj.timepts.size} samples, controller: {label}")
    click.echo(scan.report())
    if out_dir:
        from pneuid.io import output_set
        from pneuid.report.plots import plot_scan

        out = Path(out_dir)
        # the five files together: a failure (a full disk) leaves the previous run's set as it was
        with output_set(out) as new:
            scan.sim.save(new.path("timeseries.csv"))
            write_json(new.path("scan_metrics.json"), metrics)
            plot_scan(scan.sim.frame, new.path("scan.png"), f"scan, {label}")
            save_run(as_logged_run(scan, label, seed), None, new.path("run.csv"))
        click.echo(f"wrote {out / 'timeseries.csv'}, {out / 'scan_metrics.json'}, {out / 'scan.png'}, "
                   f"{out / 'run.csv'}, {out / 'run.toml'}")
