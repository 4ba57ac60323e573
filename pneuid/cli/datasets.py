"""``pneuid datasets``: the bundled logged runs."""

from __future__ import annotations

from pathlib import Path

import click

from pneuid.cli.common import out_dir_option, reports_errors, seed_option


@click.group("datasets")
def datasets_group() -> None:
    """The bundled logged runs."""


@datasets_group.command("generate")
@out_dir_option("Target folder (default: the repository's datasets/).", required=False)
@seed_option(help=None, default=2026)
@click.option("--force", is_flag=True, help="Replace runs of the same names in the folder that this command did not write.")
@reports_errors
def datasets_generate_command(out_dir: str | None, seed: int, force: bool) -> None:
    """Regenerate the bundled logs from the simulation plant (seeded, deterministic).

    A folder holding a file of one of the runs' names that this command did not write (a user's own
    bench_01.csv) is refused before anything is simulated, unless --force.
    """
    from pneuid.io import check_free_space, check_writable
    from pneuid.sim.bench import default_dataset_dir, generate_datasets

    target = Path(out_dir) if out_dir else default_dataset_dir()
    check_writable(target)  # before the runs are simulated (it reads no file an output could replace)
    check_free_space(target, 10e6)  # the set takes about 2.5 MB, staged beside the previous one
    for path, n in generate_datasets(target, seed=seed, force=force):
        click.echo(f"wrote {path} ({n} samples)")
