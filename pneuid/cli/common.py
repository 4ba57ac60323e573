"""What every ``pneuid`` command shares: one error policy, the progress bar, the options they have in common.

The error policy (:func:`reports_errors`): a :class:`~pneuid.errors.PneuidError` (bad input, a solver
that did not converge) is one line ``Error: <file>: <field>: <problem>`` on stderr and exit status 1;
a file that cannot be written is one line naming it and exit status 1; Ctrl-C is ``interrupted`` and
exit status 130, SIGTERM ``terminated`` and 143, SIGHUP ``hangup`` and 129, each after every worker
process has been stopped (:mod:`pneuid.runtime.workers`).  This module imports only click,
:mod:`pneuid.errors` and (standard library only) :mod:`pneuid.runtime.workers`, so that
``pneuid --help`` stays fast.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Callable
from typing import Any, TypeVar, overload

import click

from pneuid.errors import PneuidError

F = TypeVar("F", bound=Callable[..., Any])

PLANT_HELP = "Plant configuration TOML (default: the built-in plant of docs/design.md §4)."
"""The help of ``--plant`` where a command says nothing more about the plant file."""


def interrupted() -> click.exceptions.Exit:
    """Stop the workers, print the one line of an interrupt and return the exit to raise.

    Ctrl-C is ``interrupted`` and status 130, SIGTERM ``terminated`` and 143, SIGHUP ``hangup`` and
    129 (:data:`pneuid.runtime.workers.ENDINGS`): 128 + the signal, as a shell reports a command a
    signal ended.  Click's own answer to a KeyboardInterrupt is "Aborted!" and status 1, which a
    script cannot tell from bad input.
    """
    import time

    from pneuid.runtime.workers import claim_ending, ending, received_signal, stop_children

    stop_children()
    line, code = ending(received_signal())
    if not claim_ending():  # the watchdog is printing the line and ending the process
        time.sleep(5.0)
    click.echo(line, err=True)
    return click.exceptions.Exit(code)


@overload
def reports_errors(fn: F) -> F: ...


@overload
def reports_errors(fn: None = None, *, output: str | None = None) -> Callable[[F], F]: ...


def reports_errors(fn: Callable[..., Any] | None = None, *, output: str | None = None) -> Any:
    """The error policy of a command: input errors and unwritable files in one line, Ctrl-C as exit 130.

    Parameters
    ----------
    fn : callable
        The command's function (``@reports_errors``).
    output : str, optional
        Name of the command's parameter that holds its output path; an :class:`OSError` that names
        no file is reported against it (``@reports_errors(output="out_dir")``).
    """

    def decorate(f: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(f)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return f(*args, **kwargs)
            except PneuidError as exc:
                raise click.ClickException(str(exc)) from None
            except KeyboardInterrupt:
                raise interrupted() from None
            except OSError as exc:  # an output that cannot be written (inputs are checked as PneuidError)
                where = exc.filename or (kwargs.get(output) if output else None)
                text = str(exc.strerror or exc)
                raise click.ClickException(f"{where}: {text}" if where else text) from None

        return wrapper

    return decorate(fn) if fn is not None else decorate


class Progress:
    """A tqdm bar on stderr, silent when stderr is not a terminal unless forced.

    Parameters
    ----------
    desc : str
        The bar's label (the command's name).
    total : int
        Steps expected; the library's ``progress(done, total)`` callback may change it.
    enabled : bool, optional
        Force the bar on or off; default: on when stderr is a terminal.
    """

    def __init__(self, desc: str, total: int, enabled: bool | None = None) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="", leave=False, file=sys.stderr,
                        disable=(not sys.stderr.isatty()) if enabled is None else not enabled)

    def __call__(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


# ---------------------------------------------------------------- shared options
# Each option is declared once (name, destination, type, default); a command whose help says more
# about its file passes its own help text.

def plant_option(help: str = PLANT_HELP) -> Callable[[F], F]:
    """``--plant PLANT.toml`` → ``plant_path`` (default None: the built-in plant)."""
    return click.option("--plant", "plant_path", type=click.Path(dir_okay=False), default=None, help=help)


def controller_option(help: str, *, required: bool = True) -> Callable[[F], F]:
    """``--controller CONTROLLER.toml`` → ``controller_path``."""
    return click.option("--controller", "controller_path", type=click.Path(dir_okay=False), required=required,
                        default=None, help=help)


def valve_option(help: str) -> Callable[[F], F]:
    """``--valve VALVE.json|plant`` → ``valve``."""
    return click.option("--valve", "valve", required=True, metavar="VALVE.json|plant", help=help)


def out_dir_option(help: str, *, required: bool = True, default: str | None = None) -> Callable[[F], F]:
    """``--out FOLDER`` → ``out_dir``."""
    return click.option("--out", "out_dir", type=click.Path(file_okay=False), required=required and default is None,
                        default=default, show_default=default is not None, help=help)


def out_file_option(help: str) -> Callable[[F], F]:
    """``--out FILE`` (required) → ``out_path``."""
    return click.option("--out", "out_path", type=click.Path(dir_okay=False), required=True, help=help)


def parse_fix(ctx: click.Context, param: click.Parameter, items: tuple[str, ...]) -> dict[str, float]:
    """``--fix NAME=VALUE`` (repeatable) → {name: value}."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise click.BadParameter(f"expected NAME=VALUE, got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise click.BadParameter(f"{name.strip()}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise click.BadParameter(f"{name.strip()}: must be finite")
        out[name.strip()] = v
    return out


def fix_option(help: str) -> Callable[[F], F]:
    """``--fix NAME=VALUE`` (repeatable) → ``fix``: {name: value}, each value a finite number."""
    return click.option("--fix", "fix", multiple=True, metavar="NAME=VALUE", callback=parse_fix, help=help)


def seed_option(help: str | None = "Seed of the sensor noise.", default: int = 0) -> Callable[[F], F]:
    """``--seed N`` → ``seed``."""
    return click.option("--seed", type=int, default=default, show_default=True, help=help)


def quick_option(help: str) -> Callable[[F], F]:
    """``--quick`` → ``quick``."""
    return click.option("--quick", is_flag=True, help=help)


def no_compile_option() -> Callable[[F], F]:
    """``--no-compile`` → ``no_compile``."""
    return click.option("--no-compile", is_flag=True, help="Use CasADi's virtual machine instead of compiled C.")


TRAJECTORY_HELP = ("The user's trajectory: a CSV time_s, x_ref_m or a TOML profile with a list of moves "
                   "(docs/design.md §10.4); checked against the stroke and the actuator before any work.")


def trajectory_option(help: str = TRAJECTORY_HELP) -> Callable[[F], F]:
    """``--trajectory FILE`` (``trajectory_path``)."""
    return click.option("--trajectory", "trajectory_path", type=click.Path(dir_okay=False), default=None, help=help)


def load_user_trajectory(path: str | None, plant: Any) -> Any:
    """The checked :class:`~pneuid.trajectory.Trajectory` of ``--trajectory`` at the plant's T_s, or None.

    A resampling warning is printed as one ``warning:`` line.
    """
    if path is None:
        return None
    import warnings

    from pneuid.trajectory import TrajectoryWarning, check_trajectory, load_trajectory

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", TrajectoryWarning)
        traj = load_trajectory(path, plant.timing.ts_s)
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    return check_trajectory(traj, plant, path)


def jobs_option() -> Callable[[F], F]:
    """``--jobs N`` → ``jobs`` (default None: $PNEUID_JOBS or the usable cores)."""
    return click.option("--jobs", type=click.IntRange(1, 1024), default=None,
                        help="Worker processes (default: $PNEUID_JOBS or the usable cores).")
