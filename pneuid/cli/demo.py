"""``pneuid demo``: the whole pipeline on the bundled runs, into one report."""

from __future__ import annotations

import click

from pneuid.cli.common import out_dir_option, quick_option, reports_errors, seed_option


@click.command("demo")
@out_dir_option("Folder for the report and every intermediate file.", default="out/demo")
@click.option("--data", "data_dir", type=click.Path(file_okay=False), default=None,
              help="Folder of the logged runs (default: the bundled datasets/).")
@quick_option("Coarser frequency responses (faster).")
@click.option("--trajectory", "trajectory_path", type=click.Path(dir_okay=False), default=None,
              help="The user's trajectory (CSV time_s, x_ref_m or a TOML profile, docs/design.md §10.4) "
                   "for every scan and for learning (default: the scan of §10.1).")
@seed_option()
@reports_errors
def demo_command(out_dir: str, data_dir: str | None, quick: bool, trajectory_path: str | None, seed: int) -> None:
    """Fit the valves, tune cases 1–3 and beyond, prove them on the simulator, write the report."""
    from pneuid.demo import run_demo, summary_table

    m = run_demo(out_dir, data_dir=data_dir, quick=quick, seed=seed, say=lambda s: click.echo(s, err=True),
                 trajectory=trajectory_path)
    click.echo(summary_table(out_dir))
    click.echo(f"wrote {out_dir}/REPORT.md and {len(m['outputs'])} files in {m['wall_time']['total_s']:.0f} s")
