"""``pneuid freqresp``: measure the closed pressure loop and the position loop on the nonlinear simulator.

The measurement and its files are :func:`pneuid.sim.freqresp.run_freqresp`; the linear overlay is
:func:`pneuid.tuning.sampled.predicted_responses` (the sampled design model the tuner worked on, and
the continuous exact-delay model).
"""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import (
    Progress,
    controller_option,
    no_compile_option,
    out_dir_option,
    plant_option,
    quick_option,
    reports_errors,
    seed_option,
)


@click.command("freqresp")
@controller_option("Controller file (TOML) of the cascade to measure.")
@plant_option()
@out_dir_option("Folder for freqresp.csv, freqresp.json, bode_pressure.png and bode_position.png.")
@quick_option("Fewer lines and periods (a coarse look in a few seconds).")
@click.option("--method", type=click.Choice(["multisine", "stepped"]), default="multisine", show_default=True,
              help="One multisine run, or one sine run per line (slower cross-check).")
@click.option("--amplitude", "amplitude_N", type=click.FloatRange(min=0.0, min_open=True), default=2.0,
              show_default=True, help="Peak excitation on the force command [N] (2 N: 5–10 kPa per chamber).")
@click.option("--trajectory", "trajectory_path", type=click.Path(dir_okay=False), default=None,
              help="The user's trajectory (CSV time_s, x_ref_m or a TOML profile, docs/design.md §10.4): "
                   "the stage is measured where it starts (default mid-stroke).")
@seed_option()
@no_compile_option()
@reports_errors
def freqresp_command(controller_path: str, plant_path: str | None, out_dir: str, quick: bool, method: str,
                     amplitude_N: float, trajectory_path: str | None, seed: int, no_compile: bool) -> None:
    """Measure f̂/f_ref and the position loop L_x on the simulator; print bandwidths and margins."""
    from pneuid.config import load_plant
    from pneuid.control.cascade import controller_for, fitted_valve_model, load_controller
    from pneuid.io import check_outputs, valve_model_file
    from pneuid.sim import freqresp
    from pneuid.tuning.model import DesignModel
    from pneuid.tuning.sampled import predicted_responses

    spec = load_controller(controller_path)
    check_outputs([controller_path, plant_path, valve_model_file(spec.valve_model, controller_path), trajectory_path],
                  [Path(out_dir) / n for n in freqresp.OUTPUT_FILES])
    plant = load_plant(plant_path)
    x_op = 0.0
    if trajectory_path is not None:
        from pneuid.trajectory import check_trajectory, load_trajectory

        x_op = float(check_trajectory(load_trajectory(trajectory_path, plant.timing.ts_s), plant,
                                      trajectory_path).position[0])
        click.echo(f"operating point: x = {x_op * 1e3:.2f} mm (where {trajectory_path} starts)")
    controller = controller_for(spec, plant, controller_path)
    models = predicted_responses(DesignModel.from_plant(plant, fitted_valve_model(controller)), spec)
    from pneuid.io import output_set

    bar = Progress("freqresp", 1)
    try:
        # the measurement's files together: a failure leaves the previous set in --out as it was
        with output_set(out_dir) as new:
            frf, staged = freqresp.run_freqresp(spec, plant, new.staging, quick=quick, method=method,
                                                amplitude_N=amplitude_N, seed=seed, compiled=not no_compile,
                                                controller=controller, linear_models=models, progress=bar,
                                                x_op_m=x_op)
        paths = {k: new.final(p) for k, p in staged.items()}
    finally:
        bar.close()
    click.echo(frf.report())
    for w in frf.warnings:
        click.echo(f"Warning: {w}", err=True)
    for p in paths.values():
        click.echo(f"wrote {p}")
