"""``pneuid fit-valve``: fit the valve model NL (+ delay) to logged runs and write it as JSON."""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import fix_option, reports_errors


def _parse_degree(ctx: click.Context, param: click.Parameter, text: str) -> tuple[int, int]:
    """``--degree D[,M]`` → (D, M)."""
    parts = [p.strip() for p in text.replace("x", ",").split(",") if p.strip()]
    try:
        nums = [int(p) for p in parts]
    except ValueError:
        raise click.BadParameter(f"expected D or D,M (integers), got {text!r}") from None
    if len(nums) == 1:
        return nums[0], 3
    if len(nums) == 2:
        return nums[0], nums[1]
    raise click.BadParameter(f"expected D or D,M, got {text!r}")


@click.command("fit-valve")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="Valve model JSON to write (atomically).")
@click.option("--validate", "validate", multiple=True, type=click.Path(dir_okay=False),
              help="Held-out run to validate on (repeatable).")
@click.option("--degree", default="3,3", show_default=True, callback=_parse_degree,
              help="Polynomial degree in the command and the pressure: D,M (or D, keeping M = 3).")
@click.option("--pressure-variable", type=click.Choice(["sqrt_ratio", "pressure"]), default="sqrt_ratio",
              show_default=True, help="Pressure variable of the polynomial: σ = √(1 − P_down/P_up) with the flow ∝ "
              "P_up (ISO 6358 structure), or the chamber pressure itself.")
@click.option("--no-lag", is_flag=True, help="Fit a pure delay (no first-order valve lag); the delay absorbs the lag.")
@click.option("--max-delay-ms", type=click.FloatRange(0.5, 500.0), default=50.0, show_default=True,
              help="Largest valve delay searched [ms].")
@fix_option("Hold a parameter, e.g. --fix u1_in.u_sat=10 or --fix lag=0.002 (repeatable; SI units).")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for measured-vs-simulated pressure plots and the flow map.")
@click.option("-v", "--verbose", is_flag=True, help="One progress line per solver iteration on stderr.")
@reports_errors
def fit_valve_command(runs: tuple[str, ...], out_path: str, validate: tuple[str, ...], degree: tuple[int, int],
                      pressure_variable: str, no_lag: bool, max_delay_ms: float, fix: dict[str, float],
                      plot_dir: str | None, verbose: bool) -> None:
    """Fit the valve polynomial NL, cracking voltages and delay to logged RUNS (CSV + TOML sidecar).

    Prints the fit report (coefficients with standard errors, delay, cracking voltages, NRMSE per
    run, warnings, the residual analysis) and writes the valve model to --out; pneuid.load_valve reads
    it back. The output ends with the verdict: ``adequate = true``, or ``adequate = false`` with its
    reasons and what to try (the model is written all the same and carries the verdict;
    docs/design.md §5.6).
    """
    from pneuid.data import load_run, run_files, run_paths
    from pneuid.identify.fit import fit_valve
    from pneuid.io import check_outputs

    # Before any run is read or solved: --out (and the plots) never overwrite a run or its
    # sidecar, and the folders can take the files.
    plots: list[Path] = []
    if plot_dir:
        from pneuid.identify.plots import flow_map_path, pressure_plot_path, residuals_plot_path

        plots = [flow_map_path(plot_dir), residuals_plot_path(plot_dir),
                 *(pressure_plot_path(plot_dir, run_paths(p)[0].stem) for p in (*runs, *validate))]
    check_outputs(run_files((*runs, *validate)), [out_path, *plots], folders=[plot_dir] if plot_dir else [])
    fit_runs = [load_run(p) for p in runs]
    val_runs = [load_run(p) for p in validate]
    fit = fit_valve(fit_runs, validate=val_runs, degree=degree, lag=not no_lag, fix=fix,
                    pressure_variable=pressure_variable, max_delay_s=max_delay_ms * 1e-3,
                    progress=True if verbose else None)
    text = fit.report()
    # The verdict ends the output: the report's last block, after what was written.
    body, _, verdict = text.rpartition("\n\n")
    click.echo(body)
    fit.save(out_path)
    click.echo(f"\nwrote {out_path}")
    if plot_dir:
        from pneuid.identify.adequacy import plot_residual_tests
        from pneuid.identify.plots import plot_flow_map, plot_pressures, residuals_plot_path

        names = fit.stats["runs"] + fit.stats["validation_runs"]
        paths = plot_pressures(fit, fit_runs + val_runs, names, plot_dir)
        paths.append(plot_flow_map(fit.model, plot_dir))
        paths.append(plot_residual_tests(fit.adequacy.tests, residuals_plot_path(plot_dir), "valve fit"))
        click.echo("wrote " + ", ".join(str(p) for p in paths))
    click.echo("\n" + verdict)
