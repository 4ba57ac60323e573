"""``pneuid tune``: tune the cascade on the design model and write the controller file.

    pneuid tune --valve valve.json [--plant plant.toml] [--spec spec.toml] [--preset case2]
                [--robust tol.toml [--corners all|N]] --out controller.toml

``--valve plant`` takes the valve delay and lags from the plant configuration and makes the
controller use the plant's own valve law (``valve_model = "plant"``); otherwise the fitted valve
model (``pneuid fit-valve``) is read with :func:`pneuid.identify.load_valve` and its transport delay
and lag enter the design model, and the controller file points at it
(:func:`pneuid.tuning.model.load_valve_timing`).

Exit status: 0 when every target is met and both loops are proven stable; 1 for bad input (one
line on stderr); 2 when a target cannot be met — the best compromise is then written only with
``--allow-infeasible``.

``--robust tol.toml`` is the spec's ``[robust] tolerances`` (a tolerance file of ``pneuid robustness``):
every target is then held on the corner plants of that set too, and the worst bandwidth maximised
(docs/design.md §9.7); ``--corners`` sets ``[robust] corners``.  With a fitted valve model its
standard errors add the ``fit_delay_s`` / ``fit_lag_s`` ranges (±k σ, ``[fit] sigmas`` of the
tolerance file), as in ``pneuid robustness``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from pneuid.cli.common import Progress, out_file_option, plant_option, reports_errors, valve_option

__all__ = ["EXIT_INFEASIBLE", "tune_command"]

EXIT_INFEASIBLE = 2
"""Exit status of a tuning whose targets cannot be met."""


@click.command("tune")
@valve_option("Fitted valve model (pneuid fit-valve), or 'plant' for the plant configuration's delays and valve law.")
@plant_option("Plant configuration TOML: geometry, mass, friction, mode, sensor lag, sample time (default: built-in).")
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False), default=None,
              help="Tuning spec TOML (targets; default: the preset).")
@click.option("--preset", "preset_name", type=click.Choice(["case1", "case2", "case3", "beyond"]), default=None,
              help="Preset (overrides the spec file's 'preset'; default case3).")
@out_file_option("Controller file to write (TOML).")
@click.option("--starts", type=click.IntRange(1, 64), default=None, help="Starting points of each NLP (overrides the spec's).")
@click.option("--robust", "robust_path", type=click.Path(dir_okay=False), default=None,
              help="Tolerance TOML (pneuid robustness format): hold every target on its corner plants too.")
@click.option("--corners", default=None, metavar="all|N",
              help="Corner plants of --robust (or of the spec's [robust]): 'all' or their number N.")
@click.option("--allow-infeasible", is_flag=True, help="Write the best compromise when a target cannot be met (exit status stays 2).")
@reports_errors
def tune_command(valve: str, plant_path: str | None, spec_path: str | None, preset_name: str | None, out_path: str,
                 starts: int | None, robust_path: str | None, corners: str | None, allow_infeasible: bool) -> None:
    """Tune pressure loops (PI, lead, notch, MSP K and ε) and the position loop for target margins on the sampled 1 kHz loop.

    Margins, bandwidths and the stability proof are those of the implemented loop (discrete blocks and
    predictor, ZOH plant with the delay in whole and fractional samples; docs/design.md §9.2).  Exit 2 and
    nothing written when a target is missed there, unless --allow-infeasible.
    """
    from dataclasses import replace

    from pneuid.config import load_plant
    from pneuid.io import check_outputs
    from pneuid.tuning.model import load_valve_timing
    from pneuid.tuning.spec import load_spec
    from pneuid.tuning.tuner import tune

    from pneuid.identify.verdict import warning

    note = warning([None if valve == "plant" else valve, plant_path])
    if note:
        click.echo(note, err=True)
    # Before the solves: the controller file must not replace an input, and its folder must take it.
    check_outputs([None if valve == "plant" else valve, plant_path, spec_path, robust_path], [out_path])
    plant = load_plant(plant_path)
    spec = load_spec(spec_path, preset_name)
    if starts is not None:
        spec = replace(spec, n_starts=starts)
    if robust_path is not None or corners is not None:
        spec = replace(spec, robust=_robust_option(spec.robust, robust_path, corners))
    timing, valve_model, vm = load_valve_timing(valve, plant)
    if vm is not None:
        # The controller file names its valve model relative to its own folder.
        valve_model = os.path.relpath(Path(valve_model).resolve(), Path(out_path).resolve().parent)
        ps = getattr(vm, "p_supply_Pa", None)
        if ps is not None and abs(ps - plant.p_supply) > 0.02 * plant.p_supply:
            click.echo(f"warning: the valve model was identified at {ps:.0f} Pa supply, the plant has "
                       f"{plant.p_supply:.0f} Pa", err=True)
    bar = Progress("tune", spec.pressure_starts + spec.position_starts)
    try:
        # Ctrl-C here leaves nothing written: an existing --out stays as it was.
        # robust: the fitted model itself (the same timing), so that its standard errors join the corners
        result = tune(plant, vm if (spec.robust is not None and vm is not None) else timing, spec, progress=bar,
                      valve_model=valve_model)
    finally:
        bar.close()
    click.echo(result.report())
    click.echo(_hunting_report(result, plant))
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


def _hunting_report(result: object, plant: object) -> str:
    """The describing-function limit-cycle check of the tuned loops (docs/design.md §9.9), as text."""
    from pneuid.tuning.hunting import hunting_check

    # The plant file's own effects, when it declares them: its valves' hysteresis per chamber, its seal friction.
    bands = tuple(max(v.hysteresis_V for v in plant.valves[2 * i:2 * i + 2]) for i in (0, 1))  # type: ignore[attr-defined]
    friction = plant.friction  # type: ignore[attr-defined]
    check = hunting_check(result.model, result.spec, plant,  # type: ignore[attr-defined]
                          hysteresis_V=bands if min(bands) > 0 else None,
                          coulomb_N=friction.coulomb_N if friction.enabled else 0.0)
    text = check.report()
    if check.hunts:
        text += ("\nwarning: the loops are predicted to hunt on a rig whose gas or valves do what this check "
                 "assumes; tune --robust with a [valve_gain] range designs the pressure loops for the gain range "
                 "(docs/design.md §9.9)")
    return text


def _robust_option(current: object, path: str | None, corners: str | None) -> object:
    """The spec's [robust] with --robust / --corners applied (the flags win)."""
    from dataclasses import replace

    from pneuid.errors import InputError
    from pneuid.tuning.spec import RobustSpec

    if path is None and current is None:
        raise InputError("--corners", None, "needs --robust (or a [robust] table in the spec)")
    rob = RobustSpec(tolerances=path) if path is not None else current
    if corners is not None:
        c = corners.strip()
        if c != "all" and not (c.isdigit() and 1 <= int(c) <= 32):
            raise InputError("--corners", None, f"must be 'all' or a whole number in 1..32, got {corners!r}")
        rob = replace(rob, corners=c if c == "all" else int(c))  # type: ignore[type-var]
    return rob
