"""``pneuid export``: write a controller file as coefficients (JSON) and C for a real-time target."""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import PLANT_HELP, out_dir_option, plant_option, reports_errors


@click.command("export")
@click.argument("controller_path", metavar="CONTROLLER.toml", type=click.Path(dir_okay=False))
@out_dir_option("Folder for controller.json, pneuid_controller.c/.h, README.md, vectors.csv, main.c and the FMU.")
@plant_option(PLANT_HELP.rstrip(".") + "; gives M, A, P_set, V0 and, for valve_model = \"plant\", the valve law.")
@click.option("--no-vectors", is_flag=True, help="Skip vectors.csv and main.c (they need a scan on the simulator).")
@click.option("--no-fmu", is_flag=True, help="Skip the FMU (it compiles the step for this platform).")
@click.option("--allow-unstable", is_flag=True,
              help="Export a controller that is unstable on its design model (refused otherwise, docs/design.md §9.8).")
@reports_errors(output="out_dir")
def export_command(controller_path: str, out_dir: str, plant_path: str | None, no_vectors: bool,
                   no_fmu: bool, allow_unstable: bool) -> None:
    """Export the tuned discrete controller for a real-time target (JSON coefficients, C, FMU).

    Writes controller.json (second-order sections of each C_fb, predictor, feedforward gains,
    the constants of (7) and (8), the valve inverse), pneuid_controller.c/.h (the whole step,
    CasADi-generated, with the pneuid_ctrl_init / pneuid_ctrl_step wrapper), README.md, and what
    proves it on the target: vectors.csv (a scan's inputs and the Python controller's outputs),
    main.c (replays them against the C, exit 0 when bit for bit) and pneuid_controller.fmu
    (FMI 2.0 co-simulation).
    """
    from pneuid.config import load_plant
    from pneuid.control.cascade import load_controller
    from pneuid.export import EXPORT_FILES, check_export_folder, export_controller
    from pneuid.io import check_outputs, valve_model_file

    spec = load_controller(controller_path)
    check_outputs([controller_path, plant_path, valve_model_file(spec.valve_model, controller_path)],
                  [Path(out_dir) / n for n in EXPORT_FILES], space=5e6)
    check_export_folder(out_dir)  # a README.md (or any file) the user keeps there is not replaced
    plant = load_plant(plant_path)
    from pneuid.tuning.check import verify_controller
    for line in verify_controller(spec, plant, controller_path, allow_unstable):  # before it ships
        click.echo(line, err=True)
    # An unstable controller's scan diverges: no vectors to prove it by.
    res = export_controller(spec, plant, out_dir, source=controller_path, vectors=not no_vectors and not allow_unstable,
                            fmu=not no_fmu)
    click.echo(f"exported controller '{spec.name}' ({spec.structure}), T_s = {spec.ts_s} s, "
               f"{res.n_state} states")
    for path in res.files:
        click.echo(f"wrote {path}")
    for note in res.notes:
        click.echo(f"note: {note}")
