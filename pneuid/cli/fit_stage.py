"""``pneuid fit-stage``: identify the stage from free-piston runs and write a plant TOML.

Registered lazily by one entry of ``LAZY_COMMANDS`` in :mod:`pneuid.cli`; the fit itself is
:func:`pneuid.identify.stage.fit_stage`.
"""

from __future__ import annotations

import click

from pneuid.cli.common import Progress, fix_option, out_file_option, plant_option, reports_errors


@click.command("fit-stage")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--valve", "valve_path", required=True, type=click.Path(dir_okay=False),
              help="Valve model JSON (pneuid fit-valve), held fixed.")
@plant_option("Plant TOML with the start values; the fitted values are written into a copy of it "
              "(default: the built-in plant).")
@click.option("--validate", "validate", multiple=True, type=click.Path(dir_okay=False),
              help="Held-out free-piston run (repeatable): NRMSE only.")
@out_file_option("Plant TOML to write (atomically; never over an input).")
@fix_option("Hold a parameter, e.g. --fix coulomb_N=0 (repeatable; SI units).")
@click.option("--segment-s", type=click.FloatRange(0.0, 1e3), default=0.25, show_default=True,
              help="Cut each run into stretches of this length [s], each with its own initial state (0: whole "
                   "runs, from rest).")
@click.option("--method", type=click.Choice(["staged", "joint"]), default="staged", show_default=True,
              help="staged: the mechanics from the measured pressures, then n and the biases from the chambers "
                   "(the valve model's mismatch does not reach the mechanics); joint: one fit of the whole plant.")
@click.option("--sensor-lag-s", type=click.FloatRange(0.0, 0.1, max_open=True), default=None,
              help="Pressure-sensor lag the staged fit models [s] (default: the plant's sensors.pressure_lag_s).")
@click.option("--valve-lags/--no-valve-lags", default=True, show_default=True,
              help="Staged fit: fit each valve's own lag beside n and the biases (nuisance parameters, started "
                   "from the valve model's common lag); --no-valve-lags holds the common lag.")
@click.option("--valve-flow-error", type=click.FloatRange(0.0, 1.0), default=None,
              help="Staged fit: the valve maps' relative flow error (0.002 = 0.2 %), a systematic part of the "
                   "standard errors of n, the biases and the lags (default: from the valve JSON; 0: none).")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for measured-vs-simulated plots (stage_<run>.png).")
@click.option("--json", "json_path", type=click.Path(dir_okay=False), default=None,
              help="Also write the fit summary (parameters ± standard errors, NRMSE) as JSON.")
@reports_errors
def fit_stage_command(runs: tuple[str, ...], valve_path: str, plant_path: str | None, validate: tuple[str, ...],
                      out_path: str, fix: dict[str, float], segment_s: float, method: str,
                      sensor_lag_s: float | None, valve_lags: bool, valve_flow_error: float | None,
                      plot_dir: str | None, json_path: str | None) -> None:
    """Identify mass, friction, polytropic index, structural mode and sensor biases from free-piston RUNS.

    The valve model (--valve) is held fixed; by default (--method staged) it enters only the fit
    of the polytropic index and the biases, the mechanics being fitted to the measured pressures.
    Prints the fit report (values ± standard errors, those of n and the biases split into the
    statistical and the valve model's part, parameters at a bound flagged, NRMSE of the fitted
    and held-out runs, the residual analysis) and writes the plant TOML that `pneuid tune --plant` and
    `pneuid simulate --plant` read, with the valve model's delay and lags, [friction] and [valve_model].
    The output ends with the verdict: ``adequate = true``, or ``adequate = false`` with its reasons and
    what to try; the files are written all the same and carry it (docs/design.md §5.6).
    """
    import json
    from pathlib import Path

    from pneuid.config import load_plant
    from pneuid.data import load_run, run_files, run_paths
    from pneuid.identify.stage import fit_stage
    from pneuid.identify.valve_model import load_valve
    from pneuid.io import check_outputs, write_text

    outputs = [out_path] + ([json_path] if json_path else [])
    if plot_dir:
        for p in (*runs, *validate):
            stem = run_paths(p)[0].stem
            outputs.append(f"{plot_dir}/stage_{''.join(c if c.isalnum() or c in '-_' else '_' for c in stem)}.png")
        outputs.append(f"{plot_dir}/residuals.png")
    check_outputs([*run_files((*runs, *validate)), valve_path, plant_path], outputs,
                  folders=[plot_dir] if plot_dir else [])
    valve = load_valve(valve_path)
    start = load_plant(plant_path) if plant_path else None
    fit_runs = [load_run(p) for p in runs]
    val_runs = [load_run(p) for p in validate]
    bar = Progress("fit-stage", 0)
    try:
        fit = fit_stage(fit_runs, valve, start=start, validate=val_runs, fix=fix, segment_s=segment_s or None,
                        method=method, sensor_lag_s=sensor_lag_s, valve_lags=valve_lags, flow_error=valve_flow_error,
                        progress=lambda it, cost: bar(it, it))
    finally:
        bar.close()
    fit.valve_file = Path(valve_path)
    # The verdict ends the output: the report's last block, after what was written.
    body, _, verdict = fit.report().rpartition("\n\n")
    click.echo(body)
    fit.save(out_path)
    click.echo(f"\nwrote {out_path}")
    if json_path:
        write_text(json_path, json.dumps(fit.to_dict(), indent=2) + "\n")
        click.echo(f"wrote {json_path}")
    if plot_dir:
        click.echo("wrote " + ", ".join(str(p) for p in fit.plot(plot_dir)))
    click.echo("\n" + verdict)


__all__ = ["fit_stage_command"]
