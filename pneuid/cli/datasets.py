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
@reports_errors
def datasets_generate_command(out_dir: str | None, seed: int) -> None:
    """Regenerate the bundled logs from the simulation plant (seeded, deterministic)."""
    from pneuid.io import check_writable
    from pneuid.sim.bench import default_dataset_dir, generate_datasets

    target = Path(out_dir) if out_dir else default_dataset_dir()
    check_writable(target)  # before the runs are simulated (it reads no file an output could replace)
    for path, n in generate_datasets(target, seed=seed):
        click.echo(f"wrote {path} ({n} samples)")
