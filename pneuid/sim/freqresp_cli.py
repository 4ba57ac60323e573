"""``pneuid freqresp``: measure the closed pressure loop and the position loop on the nonlinear simulator.

Register it in the main group with ``main.add_command(freqresp_command)``.

The linear overlay: :func:`run_freqresp` takes ``linear_models``, a mapping from a response name
(``"pressure_loop"``, ``"position_open_loop"``, ``"position_closed_loop"``) to ``{label: callable}``
with callables ω [rad/s] ↦ complex response; the command gets it from :func:`pneuid.tuning.sampled.predicted_responses`
(the sampled design model the tuner worked on, and the continuous exact-delay model).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import click
import numpy as np

from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeController, CascadeSpec, controller_for
from pneuid.errors import InputError, PneuidError
from pneuid.sim.freqresp import MeasuredFRF, measure_frequency_response, plot_position_loop, plot_pressure_loop

LinearModels = Mapping[str, Mapping[str, Callable[[np.ndarray], np.ndarray]]]
"""Response name → {label → callable ω [rad/s] ↦ complex response}."""

QUICK = {"n_lines": 25, "periods": 3, "settle_s": 4.0}
"""Measurement settings of ``--quick`` (fewer lines, fewer periods, shorter settling)."""

FULL = {"n_lines": 50, "periods": 5, "settle_s": 5.0}
"""Measurement settings of a normal run."""

OUTPUT_FILES = ("freqresp.csv", "freqresp.json", "bode_pressure.png", "bode_position.png")
"""The files the command writes into its ``--out`` folder (checked against the inputs first)."""


def run_freqresp(
    spec: CascadeSpec,
    plant: PlantConfig,
    out_dir: str | Path,
    *,
    quick: bool = False,
    method: str = "multisine",
    amplitude_N: float = 2.0,
    seed: int = 0,
    compiled: bool = True,
    controller: CascadeController | None = None,
    linear_models: LinearModels | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[MeasuredFRF, dict[str, Path]]:
    """Measure, save ``freqresp.csv``/``freqresp.json`` and plot ``bode_pressure.png``/``bode_position.png``.

    Parameters
    ----------
    spec : CascadeSpec
        The controller.
    plant : PlantConfig
        The simulation plant.
    out_dir : str or Path
        Output folder (created).
    quick : bool
        :data:`QUICK` settings instead of :data:`FULL`.
    method : {"multisine", "stepped"}
    amplitude_N : float
        Peak excitation on the force command [N].
    seed : int
        Seed of the sensor noise.
    compiled : bool
        Natively compiled simulator.
    controller : CascadeController, optional
        Use this controller instead of building one from ``spec``.
    linear_models : LinearModels, optional
        Linear predictions to overlay (keys ``pressure_loop``, ``position_open_loop``,
        ``position_closed_loop``).
    progress : callable(done, total), optional

    Returns
    -------
    (MeasuredFRF, dict of the written paths)
    """
    ctrl = controller or controller_for(spec, plant)
    settings = QUICK if quick else FULL
    try:
        frf = measure_frequency_response(ctrl, plant, amplitude_N=amplitude_N, method=method, seed=seed,
                                         compiled=compiled, progress=progress, **settings)
    except FloatingPointError as exc:
        raise InputError(spec.name, None, f"the closed loop diverged on the simulator ({exc})") from None
    out = Path(out_dir)
    paths = dict(frf.save(out))
    models = linear_models or {}
    paths["bode_pressure"] = plot_pressure_loop(frf, out / "bode_pressure.png", models=models.get("pressure_loop"))
    paths["bode_position"] = plot_position_loop(frf, out / "bode_position.png", models=models.get("position_open_loop"),
                                                closed_loop_models=models.get("position_closed_loop"))
    return frf, paths


def _valve_timing(controller: CascadeController) -> Any:
    # A fitted valve model carries its own delay and lag; the plant's law uses the plant's.
    inv = controller.valve_inverse
    return None if inv is None or type(inv).__name__ == "PlantValveInverse" else inv


@click.command("freqresp")
@click.option("--controller", "controller_path", required=True, type=click.Path(dir_okay=False),
              help="Controller file (TOML) of the cascade to measure.")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Plant configuration TOML (default: the built-in plant of docs/design.md §4).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Folder for freqresp.csv, freqresp.json, bode_pressure.png and bode_position.png.")
@click.option("--quick", is_flag=True, help="Fewer lines and periods (a coarse look in a few seconds).")
@click.option("--method", type=click.Choice(["multisine", "stepped"]), default="multisine", show_default=True,
              help="One multisine run, or one sine run per line (slower cross-check).")
@click.option("--amplitude", "amplitude_N", type=click.FloatRange(min=0.0, min_open=True), default=2.0,
              show_default=True, help="Peak excitation on the force command [N] (2 N: 5–10 kPa per chamber).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option("--no-compile", is_flag=True, help="Use CasADi's virtual machine instead of compiled C.")
def freqresp_command(controller_path: str, plant_path: str | None, out_dir: str, quick: bool, method: str,
                     amplitude_N: float, seed: int, no_compile: bool) -> None:
    """Measure f̂/f_ref and the position loop L_x on the simulator; print bandwidths and margins."""
    from pneuid.config import load_plant
    from pneuid.control.cascade import load_controller
    from pneuid.tuning.model import DesignModel
    from pneuid.tuning.sampled import predicted_responses

    from pneuid.io import check_outputs, valve_model_file

    bar: Any = None
    try:
        spec = load_controller(controller_path)
        check_outputs([controller_path, plant_path, valve_model_file(spec.valve_model, controller_path)],
                      [Path(out_dir) / n for n in OUTPUT_FILES])
        plant = load_plant(plant_path)
        controller = controller_for(spec, plant, controller_path)
        try:
            from pneuid.cli import Progress

            bar = Progress("freqresp", 1)
        except ImportError:  # pragma: no cover - the main CLI is always there
            bar = None
        frf, paths = run_freqresp(spec, plant, out_dir, quick=quick, method=method, amplitude_N=amplitude_N,
                                  seed=seed, compiled=not no_compile, controller=controller,
                                  linear_models=predicted_responses(
                                      DesignModel.from_plant(plant, _valve_timing(controller)), spec),
                                  progress=bar)
    except PneuidError as err:
        raise click.ClickException(str(err)) from None
    except KeyboardInterrupt:
        from pneuid.cli import interrupted

        raise interrupted() from None
    finally:
        if bar is not None:
            bar.close()
    click.echo(frf.report())
    for w in frf.warnings:
        click.echo(f"Warning: {w}", err=True)
    for p in paths.values():
        click.echo(f"wrote {p}")
