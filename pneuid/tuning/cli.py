"""``pneuid tune``: tune the cascade on the design model and write the controller file.

Register it on the main group with ``main.add_command(tune_command)``.

    pneuid tune --valve valve.json [--plant plant.toml] [--spec spec.toml] [--preset case2] --out controller.toml

``--valve plant`` takes the valve delay and lags from the plant configuration and makes the
controller use the plant's own valve law (``valve_model = "plant"``); otherwise the fitted valve
model (``pneuid fit-valve``) is read with :func:`pneuid.identify.load_valve` and its transport delay
and lag enter the design model, and the controller file points at it.

Exit status: 0 when every target is met and both loops are proven stable; 1 for bad input (one
line on stderr); 2 when a target cannot be met — the best compromise is then written only with
``--allow-infeasible``.
"""

from __future__ import annotations

import sys
import os
from pathlib import Path
from typing import Any

import click

from pneuid.errors import InputError, PneuidError

__all__ = ["tune_command", "load_valve_timing"]

EXIT_INFEASIBLE = 2


def load_valve_timing(valve: str, plant: Any) -> tuple[Any, str, Any]:
    """(valve timing for the design model, ``valve_model`` for the controller file, the loaded model or None).

    Parameters
    ----------
    valve : str
        "plant" or the path of a fitted valve model (JSON).
    plant : PlantConfig
    """
    from pneuid.tuning.model import as_valve_timing, valve_timing_from_plant

    if valve == "plant":
        return valve_timing_from_plant(plant), "plant", None
    from pneuid.identify.valve_model import load_valve

    path = Path(valve)
    vm = load_valve(path)
    try:
        timing = as_valve_timing(vm)
    except (TypeError, ValueError) as exc:
        raise InputError(path, "delay", f"no usable delay in the valve model ({exc})") from None
    return timing, str(path), vm


@click.command("tune")
@click.option("--valve", "valve", required=True, metavar="VALVE.json|plant",
              help="Fitted valve model (pneuid fit-valve), or 'plant' for the plant configuration's delays and valve law.")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Plant configuration TOML: geometry, mass, friction, mode, sensor lag, sample time (default: built-in).")
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False), default=None,
              help="Tuning spec TOML (targets; default: the preset).")
@click.option("--preset", "preset_name", type=click.Choice(["case1", "case2", "case3", "beyond"]), default=None,
              help="Preset (overrides the spec file's 'preset'; default case3).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help="Controller file to write (TOML).")
@click.option("--starts", type=click.IntRange(1, 64), default=None, help="Starting points per NLP (overrides the spec).")
@click.option("--allow-infeasible", is_flag=True, help="Write the best compromise when a target cannot be met (exit status stays 2).")
def tune_command(valve: str, plant_path: str | None, spec_path: str | None, preset_name: str | None, out_path: str,
                 starts: int | None, allow_infeasible: bool) -> None:
    """Tune pressure loops (PI, lead, notch, MSP K and ε) and the position loop for target margins on the sampled 1 kHz loop.

    Margins, bandwidths and the stability proof are those of the implemented loop (discrete blocks and
    predictor, ZOH plant with the delay in whole and fractional samples; docs/design.md §9.2).  Exit 2 and
    nothing written when a target is missed there, unless --allow-infeasible.
    """
    from dataclasses import replace

    from pneuid.config import load_plant
    from pneuid.io import check_outputs
    from pneuid.tuning.spec import load_spec
    from pneuid.tuning.tuner import tune

    try:
        # Before the solves: the controller file must not replace an input, and its folder must take it.
        check_outputs([None if valve == "plant" else valve, plant_path, spec_path], [out_path])
        plant = load_plant(plant_path)
        spec = load_spec(spec_path, preset_name)
        if starts is not None:
            spec = replace(spec, n_starts=starts)
        timing, valve_model, vm = load_valve_timing(valve, plant)
        if vm is not None:
            # The controller file names its valve model relative to its own folder.
            valve_model = os.path.relpath(Path(valve_model).resolve(), Path(out_path).resolve().parent)
            ps = getattr(vm, "p_supply_Pa", None)
            if ps is not None and abs(ps - plant.p_supply) > 0.02 * plant.p_supply:
                click.echo(f"warning: the valve model was identified at {ps:.0f} Pa supply, the plant has "
                           f"{plant.p_supply:.0f} Pa", err=True)
        bar = _progress(2 * spec.n_starts)
        try:
            result = tune(plant, timing, spec, progress=bar, valve_model=valve_model)
        finally:
            if bar is not None:
                bar.close()
    except PneuidError as err:
        raise click.ClickException(str(err)) from None
    except KeyboardInterrupt:
        # Nothing written: an existing --out stays as it was.
        from pneuid.cli import interrupted

        raise interrupted() from None
    click.echo(result.report())
    if result.feasible or allow_infeasible:
        try:
            path = result.save(out_path)
        except OSError as err:
            raise click.ClickException(f"{out_path}: cannot write ({err})") from None
        click.echo(f"wrote {path}" + ("" if result.feasible else " (best compromise: targets not met)"))
    if not result.feasible:
        unmet = result.pressure.unmet + result.position.unmet
        why = "; ".join(unmet) if unmet else "a loop is not proven stable"
        hint = "" if allow_infeasible else " (nothing written; --allow-infeasible writes the best compromise)"
        click.echo(f"Error: targets not met: {why}{hint}", err=True)
        sys.exit(EXIT_INFEASIBLE)


def _progress(total: int) -> Any:
    try:
        from pneuid.cli import Progress
    except ImportError:  # pragma: no cover - the main CLI is always there
        return None
    return Progress("tune", total)
