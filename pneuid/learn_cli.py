"""``pneuid learn``: iterative learning of a feedforward table for the repeated scan.

Registered in :mod:`pneuid.cli` (``LAZY_COMMANDS``), which imports this module only when the command runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from pneuid.errors import InputError, PneuidError


def _read_log(path: str, ts: float) -> Any:
    import numpy as np
    import pandas as pd

    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot be read as CSV ({exc})") from None
    for col in ("time_s", "x_ref_m", "x_m"):
        if col not in frame.columns:
            raise InputError(path, col, "missing column (a logged scan needs time_s, the reference x_ref_m and x_m)")
    t = pd.to_numeric(frame["time_s"], errors="coerce").to_numpy(dtype=float)
    if len(t) < 2 or not np.all(np.isfinite(t)):
        raise InputError(path, "time_s", "needs at least two finite samples")
    if np.max(np.abs(np.diff(t) - ts)) > 1e-6 * ts + 1e-9:
        raise InputError(path, "time_s", f"must step uniformly by the controller's ts_s = {ts} s")
    return frame


@click.command("learn")
@click.option("--controller", "controller_path", type=click.Path(dir_okay=False), required=True,
              help="Controller file (TOML); a [learned] table it has is the first table.")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Plant configuration TOML of the simulator (default: the built-in plant).")
@click.option("--iterations", type=click.IntRange(1, 100), default=10, show_default=True,
              help="Largest number of learning updates.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Folder for learn.json, feedforward.csv, controller_learned.toml and learn.png.")
@click.option("--from-log", "log_path", type=click.Path(dir_okay=False), default=None,
              help="A logged run (CSV with time_s, x_ref_m, x_m) of the controller: one update from it "
                   "instead of trials on the simulator.")
@click.option("--gain", type=click.FloatRange(0.0, 1.0, min_open=True), default=0.5, show_default=True,
              help="Learning gain α of L = α/(P·S).")
@click.option("--q-cutoff-hz", type=click.FloatRange(0.0, min_open=True), default=15.0, show_default=True,
              help="Corner frequency of the zero-phase low-pass Q [Hz].")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the first trial's sensor noise.")
def learn_command(controller_path: str, plant_path: str | None, iterations: int, out_dir: str,
                  log_path: str | None, gain: float, q_cutoff_hz: float, seed: int) -> None:
    """Learn a feedforward table for the repeated scan (ILC, f_{k+1} = Q(f_k + L e_k)).

    L is the inverse of the design model's process sensitivity (the valve delay as a preview), Q a
    zero-phase low-pass; |Q(1 − L·P·S)| < 1 is checked on the design model first. Learning stops when
    the error no longer falls and refuses to go on when it grows.
    """
    try:
        _learn(controller_path, plant_path, iterations, out_dir, log_path, gain, q_cutoff_hz, seed)
    except PneuidError as err:
        raise click.ClickException(str(err)) from None
    except OSError as err:
        raise click.ClickException(f"{err.filename or out_dir}: {err.strerror or err}") from None


def _learn(controller_path: str, plant_path: str | None, iterations: int, out_dir: str, log_path: str | None,
           gain: float, q_cutoff_hz: float, seed: int) -> None:
    import numpy as np

    from pneuid.config import load_plant
    from pneuid.control.cascade import controller_for, load_controller
    from pneuid.learn import (
        LearnOptions,
        LearnResult,
        convergence,
        design_model,
        learn,
        update_from_log,
        write_outputs,
    )
    from pneuid.sim.scan import run_scan

    plant = load_plant(plant_path)
    spec = load_controller(controller_path)
    ctrl = controller_for(spec, plant, controller_path)  # checks the sample time and the valve model
    valve = ctrl.valve_inverse if hasattr(ctrl.valve_inverse, "transport_delay_s") else None
    model = design_model(spec, plant, valve)
    opts = LearnOptions(gain=gain, q_cutoff_hz=q_cutoff_hz, iterations=iterations, seed=seed)
    if log_path is not None:
        frame = _read_log(log_path, spec.ts_s)
        conv = convergence(model, opts)
        f0 = np.zeros(len(frame)) if spec.learned is None else spec.learned.array(len(frame))
        table = update_from_log(frame, f0, model, opts, log_path)
        e = frame["x_ref_m"].to_numpy(dtype=float) - frame["x_m"].to_numpy(dtype=float)
        rec = {"iteration": 0, "max_position_error_m": float(np.max(np.abs(e))),
               "rms_position_error_m": float(np.sqrt(np.mean(e * e))), "converged": False}
        result = LearnResult([rec], table, "updated from log", conv, e, e, frame["time_s"].to_numpy(dtype=float),
                             opts, {"from_log": str(log_path)})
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
