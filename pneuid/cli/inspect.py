"""``pneuid inspect``: what a logged file holds and which command it is fit for."""

from __future__ import annotations

import click

from pneuid.cli.common import reports_errors


@click.command("inspect")
@click.argument("run", type=click.Path(dir_okay=False))
@click.option("--sidecar", "sidecar", type=click.Path(dir_okay=False), default=None,
              help="The run's sidecar TOML (default: the .toml of the same stem).")
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False), default=None,
              help="Folder for a plot of every channel (<stem>_channels.png).")
@reports_errors
def inspect_command(run: str, sidecar: str | None, plot_dir: str | None) -> None:
    """Show what a logged RUN holds (CSV, .mat, .tdms, .mf4) and which command it is fit for.

    Prints each channel (name in the file, unit, rate, range, NaNs, gaps, saturation, verdict), how the
    sidecar's channel map read it (docs/design.md §3.1), and whether the run serves fit-valve (blocked
    piston, each valve opened), fit-stage (motion from rest) and learn (reference and position).
    Exit status 1 with one line when the run cannot be used.
    """
    from pneuid.daq.inspect import inspect_run

    if plot_dir:
        from pneuid.io import check_writable

        check_writable(plot_dir)
    result = inspect_run(run, sidecar)
    click.echo(result.report())
    if plot_dir:
        click.echo(f"\nwrote {result.plot(plot_dir)}")
    if not result.usable:
        raise click.ClickException(str(result.error))
