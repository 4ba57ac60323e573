"""``pneuid cache``: the compiled-simulator cache."""

from __future__ import annotations

import click

from pneuid.cli.common import reports_errors


@click.group("cache")
def cache_group() -> None:
    """The compiled-simulator cache ($PNEUID_CACHE or ~/.cache/pneuid)."""


@cache_group.command("clear")
@reports_errors
def cache_clear_command() -> None:
    """Remove pneuid's compiled libraries from the cache (rebuilt when next needed); other files there stay."""
    from pneuid.runtime.compile import cache_dir, clear_cache

    try:
        n = clear_cache()
    except OSError as exc:
        raise click.ClickException(f"{cache_dir()}: cannot clear the cache: {exc.strerror or exc}") from None
    click.echo(f"removed {n} compiled librar{'y' if n == 1 else 'ies'} from {cache_dir()}")


@cache_group.command("info")
@reports_errors
def cache_info_command() -> None:
    """Print the cache folder, the number of pneuid's entries, their size and the bound on their number."""
    from pneuid.runtime.compile import cache_dir, cache_entries, max_entries

    libs = cache_entries()
    size = sum(p.stat().st_size for p in libs)
    click.echo(f"{cache_dir()}: {len(libs)} compiled libraries, {size / 1e6:.1f} MB (keeps at most {max_entries()})")
