"""``pneuid export``: write a controller file as coefficients (JSON) and C for a real-time target.

Registered in :mod:`pneuid.cli` (``LAZY_COMMANDS``), which imports this module only when the command runs.
"""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.errors import PneuidError


@click.command("export")
@click.argument("controller_path", metavar="CONTROLLER.toml", type=click.Path(dir_okay=False))
@click.option("--out", "out_dir", type=click.Path(file_okay=False), required=True,
              help="Folder for controller.json, pneuid_controller.c/.h and README.md.")
@click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None,
              help="Plant configuration TOML (default: the built-in plant of docs/design.md §4); gives M, A, "
                   "P_set, V0 and, for valve_model = \"plant\", the valve law.")
def export_command(controller_path: str, out_dir: str, plant_path: str | None) -> None:
    """Export the tuned discrete controller for a real-time target (JSON coefficients and C).

    Writes controller.json (second-order sections of each C_fb, predictor, feedforward gains,
    the constants of (7) and (8), the valve inverse), pneuid_controller.c/.h (the whole step,
    CasADi-generated, with the pneuid_ctrl_init / pneuid_ctrl_step wrapper) and README.md.
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import load_controller
    from pneuid.export import C_NAME, export_controller
    from pneuid.io import check_outputs, valve_model_file

    try:
        spec = load_controller(controller_path)
        check_outputs([controller_path, plant_path, valve_model_file(spec.valve_model, controller_path)],
                      [Path(out_dir) / n for n in ("controller.json", f"{C_NAME}.c", f"{C_NAME}.h", "README.md")])
        plant = load_plant(plant_path)
        from pneuid.tuning.check import unstable_loops

        for msg in unstable_loops(spec, plant, controller_path):  # a hand-edited file: say so before it ships
            click.echo(f"warning: {controller_path}: {msg}", err=True)
        res = export_controller(spec, plant, out_dir, source=controller_path)
    except PneuidError as err:
        raise click.ClickException(str(err)) from None
    except KeyboardInterrupt:
        from pneuid.cli import interrupted

        raise interrupted() from None
    except OSError as err:  # the target folder cannot be written
        raise click.ClickException(f"{err.filename or out_dir}: {err.strerror or err}") from None
    click.echo(f"exported controller '{spec.name}' ({spec.structure}), T_s = {spec.ts_s} s, "
               f"{res.n_state} states")
    for path in res.files:
        click.echo(f"wrote {path}")
