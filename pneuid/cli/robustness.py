"""``pneuid robustness``: corners and Monte Carlo of a controller over a set of plants.

Registered in :mod:`pneuid.cli` (``LAZY_COMMANDS``), which imports this module only when the command runs.
"""

from __future__ import annotations

import time
from pathlib import Path

import click

from pneuid.cli.common import Progress, load_user_trajectory, reports_errors, trajectory_option

OUTPUTS = ("robustness.json", "robustness_plants.csv", "robustness_hist.png", "robustness_vs_parameters.png")
"""The files ``--out`` receives."""


@click.command("robustness")
@click.option("--controller", "controller_path", type=click.Path(dir_okay=False), required=True,
              help="Controller file (TOML, as `pneuid tune` writes it).")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Nominal plant configuration TOML (default: the built-in plant).")
@click.option("--tolerances", "tol_path", type=click.Path(dir_okay=False), default=None,
              help="Tolerance TOML: [name] tables with rel or abs ranges (see pneuid.robustness); "
                   "default: the built-in tolerances.")
@click.option("--stage-fit", "stage_fit_path", type=click.Path(dir_okay=False), default=None,
              help="Stage fit JSON (`pneuid fit-stage --json`): its standard errors widen (or give) the "
                   "ranges of mass, viscous friction and mode frequency.")
@click.option("--samples", type=click.IntRange(0, 100_000), default=50, show_default=True,
              help="Monte Carlo plants (beside the nominal plant and the corners).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the draw and of the sensor noise.")
@click.option("--jobs", type=click.IntRange(1, 1024), default=None,
              help="Worker processes (default: $PNEUID_JOBS or the usable cores).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run the plants on a Dask cluster (dask.distributed scheduler address) instead of local processes.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Folder for robustness.json, robustness_plants.csv and the plots.")
@click.option("--allow-unstable", is_flag=True,
              help="Study a controller that is unstable on its design model (refused otherwise, docs/design.md §9.8).")
@trajectory_option()
@reports_errors
def robustness_command(controller_path: str, plant_path: str | None, tol_path: str | None,
                       stage_fit_path: str | None, samples: int, seed: int,
                       jobs: int | None, scheduler: str | None, out_dir: str, allow_unstable: bool,
                       trajectory_path: str | None) -> None:
    """Check a controller on the corners and Monte Carlo plants of a tolerance set (margins, stability, scan).

    For each plant: the sampled-loop margins and stability on its design model and a scan on the
    nonlinear simulator; prints the stable fraction, the distributions and the worst plants.
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import load_controller
    from pneuid.errors import InputError
    from pneuid.io import check_outputs, valve_model_file
    from pneuid.identify.verdict import warning
    from pneuid.robustness import load_stage_stderr, robustness

    spec = load_controller(controller_path)
    note = warning([valve_model_file(spec.valve_model, controller_path), plant_path, stage_fit_path])
    if note:  # an inadequate model: said before any work
        click.echo(note, err=True)
    check_outputs([controller_path, plant_path, tol_path, stage_fit_path, valve_model_file(spec.valve_model, controller_path),
                   trajectory_path], [Path(out_dir) / n for n in OUTPUTS])
    plant = load_plant(plant_path)
    trajectory = load_user_trajectory(trajectory_path, plant)
    from pneuid.tuning.check import verify_controller
    for line in verify_controller(spec, plant, controller_path, allow_unstable):  # before the study
        click.echo(line, err=True)
    stage_stderr = load_stage_stderr(stage_fit_path) if stage_fit_path else None
    executor = client = None
    if scheduler is not None:
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler", None, "needs dask.distributed (pip install 'pneuid[dask]')") from None
        try:
            client = Client(scheduler)
        except (OSError, ValueError) as exc:
            raise InputError("--scheduler", scheduler, f"cannot connect to the Dask scheduler ({exc})") from None
        executor = client.get_executor()
    bar = Progress("robustness", 1)
    t0 = time.perf_counter()
    try:
        result = robustness(spec, plant, controller_path=controller_path, tolerances=tol_path, samples=samples,
                            seed=seed, jobs=jobs, executor=executor, progress=bar,
                            stage_stderr=stage_stderr, trajectory=trajectory)
    finally:
        bar.close()
        if client is not None:
            client.close()
    wall = time.perf_counter() - t0
    click.echo(result.report())
    from pneuid.io import output_set

    with output_set(out_dir) as new:  # the four files together: a failure leaves the previous study's set
        staged = result.save(new.staging)
    paths = {k: new.final(p) for k, p in staged.items()}
    click.echo(f"{len(result.rows)} plants in {wall:.1f} s")
    click.echo("wrote " + ", ".join(str(p) for p in paths.values()))
