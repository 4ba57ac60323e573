"""Atomic writers: every file pneuid writes appears whole or not at all."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np


@contextmanager
def atomic_open(path: str | Path, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; rename it onto ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a finished file gets the usual mode
    binary = "b" in mode
    try:
        with os.fdopen(fd, mode, encoding=None if binary else encoding) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON, atomically. numpy values become plain numbers."""
    with atomic_open(path) as fh:
        json.dump(data, fh, indent=2, default=_json_default, allow_nan=False)
        fh.write("\n")
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` atomically."""
    with atomic_open(path) as fh:
        fh.write(text)
    return Path(path)


def write_toml(path: str | Path, data: dict[str, Any]) -> Path:
    """Write a nested dict as TOML, atomically."""
    import tomli_w

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, (list, tuple, np.ndarray)):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            return v.item()
        return v

    with atomic_open(path, "wb", encoding=None) as fh:
        tomli_w.dump(clean(data), fh)
    return Path(path)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error becomes an :class:`~pneuid.errors.InputError`."""
    from pneuid.errors import InputError

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, None, f"not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:  # tomllib decodes the bytes itself; TOML must be UTF-8
        raise InputError(path, None, f"not valid TOML (not UTF-8 text at byte {exc.start})") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot be read ({exc.strerror or exc})") from None


def write_with(path: str | Path, writer: Callable[[IO[Any]], None], binary: bool = False) -> Path:
    """Call ``writer(fh)`` on a temporary file and rename it onto ``path`` when it returns."""
    with atomic_open(path, "wb" if binary else "w", encoding=None if binary else "utf-8") as fh:
        writer(fh)
    return Path(path)
