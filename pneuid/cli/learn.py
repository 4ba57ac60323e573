"""``pneuid learn``: iterative learning of a feedforward table for the repeated scan."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from pneuid.cli.common import (
    controller_option,
    load_user_trajectory,
    out_dir_option,
    plant_option,
    reports_errors,
    trajectory_option,
)

OUTPUTS = ("learn.json", "feedforward.csv", "controller_learned.toml", "learn.png")
"""The files ``--out`` receives."""
OUTPUT_SPACE = 20e6
"""Free space asked of ``--out`` before the trials [bytes] (the four files take well under 5 MB)."""


@click.command("learn")
@controller_option("Controller file (TOML); a [learned] table it has is the first table. With --state: "
                   "needed on the first call only (the state remembers it).", required=False)
@plant_option("Plant configuration TOML of the simulator (default: the built-in plant).")
@click.option("--iterations", type=click.IntRange(1, 100), default=10, show_default=True,
              help="Largest number of learning updates.")
@out_dir_option("Folder for learn.json, feedforward.csv, controller_learned.toml and learn.png "
                "(not with --state: the state folder receives them).", required=False)
@click.option("--from-log", "log_path", type=click.Path(dir_okay=False), default=None,
              help="A logged run (CSV with time_s, x_ref_m, x_m) of the controller: one update from it "
                   "instead of trials on the simulator.")
@click.option("--state", "state_dir", type=click.Path(file_okay=False), default=None,
              help="With --from-log: a folder keeping the learning between logged trials (history, tables, "
                   "noise floor, verdict; docs/design.md §10.3). Each call takes one log and writes the "
                   "controller the next trial runs (controller_learned.toml) there.")
@click.option("--gain", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.5, show_default=True,
              help="Learning gain α of L = α/(P·S).")
@click.option("--q-cutoff-hz", type=click.FloatRange(0.0, min_open=True), default=15.0, show_default=True,
              help="Corner frequency of the zero-phase low-pass Q [Hz].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first trial's sensor noise.")
@trajectory_option("The repeated trajectory of the simulated trials (CSV time_s, x_ref_m or a TOML profile, "
                   "docs/design.md §10.4; default the scan of §10.1); a log brings its own reference.")
@reports_errors(output="out_dir")
def learn_command(controller_path: str | None, plant_path: str | None, iterations: int, out_dir: str | None,
                  log_path: str | None, state_dir: str | None, gain: float, q_cutoff_hz: float, seed: int,
                  trajectory_path: str | None) -> None:
    """Learn a feedforward table for the repeated scan (ILC, f_{k+1} = Q(f_k + L e_k)).

    L is the inverse of the design model's process sensitivity (the valve delay as a preview), Q a
    zero-phase low-pass; |Q(1 − L·P·S)| < 1 is checked on the design model first. The first table
    runs twice, which measures the noise floor; learning is converged when the error stays within
    the floor's band (or stops falling), and diverging only when it grows beyond that band.
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import controller_for, fitted_valve_model, load_controller
    from pneuid.errors import InputError
    from pneuid.identify.verdict import warning
    from pneuid.io import check_outputs, output_set, valve_model_file
    from pneuid.learn import LearnOptions, design_model, learn, learn_from_log, learn_from_log_state, read_state
    from pneuid.learn import write_outputs
    from pneuid.sim.scan import run_scan

    if state_dir is not None:
        if log_path is None:
            raise InputError("--state", None, "needs --from-log (one logged trial per call)")
        if out_dir is not None:
            raise InputError("--out", None, "is not used with --state (the state folder receives the outputs)")
        state = read_state(state_dir)
        if state is not None:
            controller_path = controller_path or state["controller"]
            plant_path = plant_path or state["plant"]
    if controller_path is None:
        raise InputError("--controller", None, "is required" + (" (the state folder has none yet)" if state_dir else ""))
    if out_dir is None and state_dir is None:
        raise InputError("--out", None, "is required")
    if trajectory_path is not None and log_path is not None:
        raise InputError("--trajectory", None, "is for simulated trials; a log (--from-log) brings its own reference")
    plant = load_plant(plant_path)
    trajectory = load_user_trajectory(trajectory_path, plant)
    spec = load_controller(controller_path)
    note = warning([plant_path, valve_model_file(spec.valve_model, controller_path)])
    if note:  # an inadequate model: said before any work
        click.echo(note, err=True)
    # Before the trials: no output may replace an input (a second round in place, or through a
    # symlink), and --out must take the files.
    learned_csv = Path(controller_path).parent / spec.learned.file if spec.learned is not None else None
    target = Path(state_dir) if state_dir is not None else Path(out_dir)
    check_outputs([controller_path, plant_path, log_path, learned_csv, trajectory_path,
                   valve_model_file(spec.valve_model, controller_path)],
                  [target / n for n in OUTPUTS], space=OUTPUT_SPACE)
    ctrl = controller_for(spec, plant, controller_path)  # checks the sample time and the valve model
    model = design_model(spec, plant, fitted_valve_model(ctrl))
    opts = LearnOptions(gain=gain, q_cutoff_hz=q_cutoff_hz, iterations=iterations, seed=seed)
    if state_dir is not None:
        result, paths = learn_from_log_state(spec, str(log_path), model, opts, state_dir, controller_path, plant_path)
    else:
        if log_path is not None:
            result = learn_from_log(spec, log_path, model, opts)
        else:
            def trial(sp: Any, trial_seed: int) -> Any:
                return run_scan(controller_for(sp, plant, controller_path), plant, seed=trial_seed,
                                trajectory=trajectory).sim.frame

            result = learn(spec, plant, trial, model, opts, progress=click.echo)
        with output_set(out_dir) as outs:  # the four files together, or the previous ones untouched
            staged = write_outputs(result, spec, outs.staging, controller_path)
        paths = {k: outs.final(p) for k, p in staged.items()}
    click.echo(result.report())
    for p in paths.values():
        click.echo(f"wrote {p}")
    if result.status == "diverging":
        where = Path(state_dir or out_dir or ".") / "feedforward.csv"
        raise click.ClickException(f"{controller_path}: learning diverged (the error grew beyond the noise floor's "
                                   f"band); kept the best table in {where}")
