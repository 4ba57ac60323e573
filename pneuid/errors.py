"""Exceptions that the command line turns into one clear line and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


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
