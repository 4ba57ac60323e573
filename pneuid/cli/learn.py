"""``pneuid learn``: iterative learning of a feedforward table for the repeated scan."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from pneuid.cli.common import controller_option, out_dir_option, plant_option, reports_errors


@click.command("learn")
@controller_option("Controller file (TOML); a [learned] table it has is the first table.")
@plant_option("Plant configuration TOML of the simulator (default: the built-in plant).")
@click.option("--iterations", type=click.IntRange(1, 100), default=10, show_default=True,
              help="Largest number of learning updates.")
@out_dir_option("Folder for learn.json, feedforward.csv, controller_learned.toml and learn.png.")
@click.option("--from-log", "log_path", type=click.Path(dir_okay=False), default=None,
              help="A logged run (CSV with time_s, x_ref_m, x_m) of the controller: one update from it "
                   "instead of trials on the simulator.")
@click.option("--gain", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.5, show_default=True,
              help="Learning gain α of L = α/(P·S).")
@click.option("--q-cutoff-hz", type=click.FloatRange(0.0, min_open=True), default=15.0, show_default=True,
              help="Corner frequency of the zero-phase low-pass Q [Hz].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first trial's sensor noise.")
@reports_errors(output="out_dir")
def learn_command(controller_path: str, plant_path: str | None, iterations: int, out_dir: str,
                  log_path: str | None, gain: float, q_cutoff_hz: float, seed: int) -> None:
    """Learn a feedforward table for the repeated scan (ILC, f_{k+1} = Q(f_k + L e_k)).

    L is the inverse of the design model's process sensitivity (the valve delay as a preview), Q a
    zero-phase low-pass; |Q(1 − L·P·S)| < 1 is checked on the design model first. Learning stops when
    the error no longer falls and refuses to go on when it grows.
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import controller_for, fitted_valve_model, load_controller
    from pneuid.learn import LearnOptions, design_model, learn, learn_from_log, write_outputs
    from pneuid.sim.scan import run_scan

    from pneuid.identify.verdict import warning
    from pneuid.io import valve_model_file

    spec = load_controller(controller_path)
    note = warning([plant_path, valve_model_file(spec.valve_model, controller_path)])
    if note:
        click.echo(note, err=True)
    plant = load_plant(plant_path)
    ctrl = controller_for(spec, plant, controller_path)  # checks the sample time and the valve model
    model = design_model(spec, plant, fitted_valve_model(ctrl))
    opts = LearnOptions(gain=gain, q_cutoff_hz=q_cutoff_hz, iterations=iterations, seed=seed)
    if log_path is not None:
        result = learn_from_log(spec, log_path, model, opts)
    else:
        def trial(sp: Any, trial_seed: int) -> Any:
            return run_scan(controller_for(sp, plant, controller_path), plant, seed=trial_seed).sim.frame

        result = learn(spec, plant, trial, model, opts, progress=click.echo)
    paths = write_outputs(result, spec, out_dir, controller_path)
    click.echo(result.report())
    for p in paths.values():
        click.echo(f"wrote {p}")
    if result.status == "diverging":
        raise click.ClickException(f"{controller_path}: learning diverged (the error grew); kept the best table "
                                   f"in {Path(out_dir) / 'feedforward.csv'}")
