"""Exceptions that the command line turns into one clear line and a non-zero exit."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


class PneuidError(Exception):
    """Base class of every error pneuid reports to a user without a traceback."""


class InputError(PneuidError):
    """A file or argument breaks its contract.

    Parameters
    ----------
    source : str or Path
        The file (or option) that is wrong.
    field : str or None
        Column, key, row or option inside ``source`` that is wrong.
    problem : str
        What is wrong, in a few words.
    """

    def __init__(self, source: str | Path, field: str | None, problem: str) -> None:
        self.source = str(source)
        self.field = field
        self.problem = problem
        where = f"{self.source}: {field}" if field else self.source
        super().__init__(f"{where}: {problem}")


class SolverError(PneuidError):
    """A numerical solver did not converge; the message says which and why."""


class IdentifiabilityError(PneuidError):
    """The data do not excite what a fit needs (the message names what is missing)."""


EXIT_INTERRUPTED = 130
"""Exit status of a command stopped by Ctrl-C (128 + SIGINT, as a shell reports it)."""


@contextmanager
def interruptible() -> Iterator[Callable[[], None]]:
    """Make a Ctrl-C inside a CasADi/IPOPT solve end the solve *and* raise :class:`KeyboardInterrupt`.

    CasADi (3.8) turns a SIGINT during ``nlpsol`` into a warning ("KeyboardInterruptException")
    and a normal return with ``return_status = "NonIpopt_Exception_Thrown"``, ``success = False``
    (measured by sending SIGINT to a process in a long solve, with SX expressions and with Python
    callbacks alike); that status is also what any other exception inside a callback gives, so the
    status alone cannot tell an interrupt.  Inside this block SIGINT is recorded before Python's own
    handler raises (which is what makes CasADi stop the solve); the function the block yields raises
    :class:`KeyboardInterrupt` if an interrupt was recorded, and so does leaving the block.

    CasADi writes its warning through ``sys.stderr``; inside the block that one warning is dropped,
    so that the command's "interrupted" stays the only line.  Outside the main thread signal
    handlers cannot be set; the block then changes nothing.

    Yields
    ------
    callable
        ``check()``: raise :class:`KeyboardInterrupt` now if SIGINT arrived in the block.
    """
    hit: list[int] = []

    def check() -> None:
        if hit:
            raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield check
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous == signal.SIG_IGN:  # whoever started us chose to ignore Ctrl-C: so do we
        yield check
        return

    def on_sigint(signum: int, frame: Any) -> None:
        hit.append(signum)
        # Raise as Python's default handler does: CasADi polls for it and stops the solve.
        if callable(previous) and previous is not on_sigint:
            previous(signum, frame)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    stderr = sys.stderr
    sys.stderr = _QuietInterrupt(stderr, hit)  # type: ignore[assignment]
    try:
        yield check
    finally:
        sys.stderr = stderr
        signal.signal(signal.SIGINT, previous)
        # An interrupt wins over whatever the solver made of it (a status, a RuntimeError).
        check()


class _QuietInterrupt:
    """``sys.stderr`` without the warning CasADi prints when a solve is interrupted.

    The interrupt is reported once, by the CLI.  CasADi's warning reads
    ``CasADi - <time> WARNING("KeyboardInterruptException") [...ipopt_nlp.cpp:132]``, or
    ``WARNING("")`` when the KeyboardInterrupt came from a Python signal handler; only CasADi
    warnings written after a SIGINT was recorded are dropped.
    """

    def __init__(self, stream: Any, hit: list[int]) -> None:
        self._stream, self._hit = stream, hit
        self._dropping = False

    def write(self, text: str) -> int:
        # CasADi writes the warning in pieces ("CasADi - ", "2026", "-", ..., "]\n"): drop up to the newline.
        if self._hit and not self._dropping and text.startswith("CasADi - "):
            self._dropping = True
        if self._dropping:
            head, newline, rest = text.partition("\n")
            if newline:
                self._dropping = False
                if rest:
                    self._stream.write(rest)
            return len(text)
        return self._stream.write(text)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)
