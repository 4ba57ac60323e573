"""``pneuid export``: write a controller file as coefficients (JSON) and C for a real-time target."""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import PLANT_HELP, out_dir_option, plant_option, reports_errors


@click.command("export")
@click.argument("controller_path", metavar="CONTROLLER.toml", type=click.Path(dir_okay=False))
@out_dir_option("Folder for controller.json, pneuid_controller.c/.h and README.md.")
@plant_option(PLANT_HELP.rstrip(".") + "; gives M, A, P_set, V0 and, for valve_model = \"plant\", the valve law.")
@click.option("--allow-unstable", is_flag=True,
              help="Export a controller that is unstable on its design model (refused otherwise, docs/design.md §9.8).")
@reports_errors(output="out_dir")
def export_command(controller_path: str, out_dir: str, plant_path: str | None, allow_unstable: bool) -> None:
    """Export the tuned discrete controller for a real-time target (JSON coefficients and C).

    Writes controller.json (second-order sections of each C_fb, predictor, feedforward gains,
    the constants of (7) and (8), the valve inverse), pneuid_controller.c/.h (the whole step,
    CasADi-generated, with the pneuid_ctrl_init / pneuid_ctrl_step wrapper) and README.md.
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import load_controller
    from pneuid.export import C_NAME, export_controller
    from pneuid.io import check_outputs, valve_model_file

    spec = load_controller(controller_path)
    check_outputs([controller_path, plant_path, valve_model_file(spec.valve_model, controller_path)],
                  [Path(out_dir) / n for n in ("controller.json", f"{C_NAME}.c", f"{C_NAME}.h", "README.md")])
    plant = load_plant(plant_path)
    from pneuid.tuning.check import verify_controller
    for line in verify_controller(spec, plant, controller_path, allow_unstable):  # before it ships
        click.echo(line, err=True)
    res = export_controller(spec, plant, out_dir, source=controller_path)
    click.echo(f"exported controller '{spec.name}' ({spec.structure}), T_s = {spec.ts_s} s, "
               f"{res.n_state} states")
    for path in res.files:
        click.echo(f"wrote {path}")
