"""Atomic writers (every file pneuid writes appears whole or not at all) and the checks that an output
never overwrites an input and that its folder can be written, run before any work starts."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from pneuid.errors import InputError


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
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, tmp):
            # a failed write (ENOSPC, EFBIG, EIO) names no file, a failed rename the temporary one:
            # the error names the file being written
            raise OSError(exc.errno, exc.strerror or os.strerror(exc.errno), str(path)) from None
        raise


def to_plain(obj: Any, *, drop_none: bool = False, nonfinite: str = "none") -> Any:
    """``obj`` as plain JSON types: dicts with str keys, lists, str, int, float, bool and None.

    The one cleaner every result's ``to_dict`` and every JSON or TOML writer uses.  numpy scalars and
    arrays become Python numbers and lists, tuples become lists, a ``Path`` its string, a complex
    number ``[re, im]``, a dataclass its fields.

    Parameters
    ----------
    obj : any
        A value built of dicts, sequences, numbers, strings, paths and dataclasses.
    drop_none : bool
        Leave out dict entries and list items that are None (TOML has no null).
    nonfinite : {"none", "keep", "drop"}
        What a nan or ±inf float becomes: None (strict JSON has no nan), itself, or (``"drop"``) a
        dict entry that is nan is left out like None while inf and list items stay as they are
        (the ``[achieved]`` tables of a controller file).

    Returns
    -------
    any
        The plain value.
    """
    import dataclasses
    import math

    def conv(v: Any) -> Any:
        if isinstance(v, np.ndarray):
            return [conv(x) for x in v.tolist()]
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, bool) or v is None or isinstance(v, (int, str)):
            return v
        if isinstance(v, float):
            return v if math.isfinite(v) or nonfinite != "none" else None
        if isinstance(v, complex):
            return [conv(v.real), conv(v.imag)]
        if isinstance(v, Path):
            return str(v)
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            v = {f.name: getattr(v, f.name) for f in dataclasses.fields(v)}
        if isinstance(v, Mapping):
            out = {}
            for k, x in v.items():
                if drop_none and _dropped(x, nonfinite):
                    continue
                out[str(k)] = conv(x)
            return out
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v if not (drop_none and x is None)]
        return v  # anything else (a set, an object) is left for the writer to refuse

    return conv(obj)


def _dropped(x: Any, nonfinite: str) -> bool:
    if x is None:
        return True
    return nonfinite == "drop" and isinstance(x, (float, np.floating)) and bool(np.isnan(x))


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
    from pneuid import checks
    from pneuid.errors import InputError

    bad = checks.json_nonfinite(data)
    if bad:  # json would say only "Out of range float values"
        raise InputError(path, bad, "is not finite (NaN or infinite), which JSON cannot store: the result of a "
                                    "computation that failed; nothing written")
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

    with atomic_open(path, "wb", encoding=None) as fh:
        tomli_w.dump(to_toml_plain(data), fh)
    return Path(path)


def to_toml_plain(data: Any) -> Any:
    """``data`` as TOML can hold it: :func:`to_plain` without None entries (TOML has no null), floats kept as they are."""
    return to_plain(data, drop_none=True, nonfinite="keep")


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a syntax error becomes an :class:`~pneuid.errors.InputError`."""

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


MIN_FREE_BYTES = 1.0e6
"""Free space every output folder must have before a command starts its work [bytes]."""


def _same_file(a: Path, b: Path) -> bool:
    """``a`` and ``b`` are one file: the same path, a hard link or a symlink to it (device and inode)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except (OSError, ValueError):  # a file that does not exist yet cannot be an input
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_writable(folder: str | Path) -> Path:
    """Make sure files can be written into ``folder`` before any work starts.

    The folder is created (with its parents) if missing, a temporary file is created in it, and both
    are removed again: a path under a regular file, a read-only file system or missing permissions are
    found now instead of after a fit or a tuning run has been done for nothing.

    Parameters
    ----------
    folder : str or Path
        The output folder (or the folder of an output file).

    Returns
    -------
    Path
        ``folder``.

    Raises
    ------
    InputError
        The folder cannot be created or written.
    """
    folder = Path(folder)
    # The folders made for the test are removed again: a command refused later (bad input) leaves none.
    made = [p for p in (folder, *folder.parents) if not p.exists()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".pneuid-write-test.", suffix=".tmp", dir=folder)
        os.close(fd)
        os.unlink(tmp)
        for p in made:  # deepest first
            p.rmdir()
    except OSError as exc:
        if isinstance(exc, FileExistsError) or (folder.exists() and not folder.is_dir()):
            why = "exists and is not a folder"
        elif isinstance(exc, NotADirectoryError):
            why = "a parent of it is a file, not a folder"
        else:
            why = exc.strerror or str(exc)
        raise InputError(folder, None, f"output folder cannot be written ({why})") from None
    return folder


def check_outputs(inputs: Iterable[str | Path | None], outputs: Iterable[str | Path],
                  folders: Iterable[str | Path] = (), space: float = MIN_FREE_BYTES) -> None:
    """Refuse outputs that would overwrite an input, and output folders that cannot be written.

    Called by every command before it reads its data or starts a solver, so that a user's file is
    never replaced by a result and no work is lost to a folder that cannot take the result.

    Parameters
    ----------
    inputs : iterable of path or None
        Every file the command reads (a run's CSV *and* its TOML sidecar, valve model, plant, spec,
        controller and the valve model it names); ``None`` entries are skipped.
    outputs : iterable of path
        Every file the command will write (for an ``--out`` folder: each file it writes there).
    folders : iterable of path
        Output folders to check even if no file in ``outputs`` lies in them (e.g. a plot folder).
    space : float
        Bytes the outputs need: each output folder's file system must have that much free
        (default :data:`MIN_FREE_BYTES`).

    Raises
    ------
    InputError
        An output is the same file as an input (same path, hard link or symlink; compared by
        device and inode, so also through a symlinked folder), an output is an existing folder, an
        output folder cannot be created or written, or has less than ``space`` free.  The file is
        not touched.
    """
    ins = [Path(p) for p in inputs if p is not None]
    outs = [Path(p) for p in outputs]
    for out in outs:
        for inp in ins:
            if _same_file(out, inp):
                what = "" if out == inp else " (a link to it)"
                raise InputError(out, None, f"output is the same file as the input {inp}{what}; "
                                            "refusing to overwrite it (choose another output path)")
        if out.is_dir():
            raise InputError(out, None, "output file is an existing folder")
    seen: set[Path] = set()
    for folder in [*[p.parent for p in outs], *map(Path, folders)]:
        if folder not in seen:
            seen.add(folder)
            check_writable(folder)
            if space > 0:
                check_free_space(folder, space)


class OutputError(InputError):
    """An output file cannot be written (no space, no permission, a read-only file system).

    The message names the file and the reason in one line: ``<file>: cannot be written (<reason>)``.
    """


def _why(exc: OSError) -> str:
    return exc.strerror or os.strerror(exc.errno) if exc.errno else str(exc)


class OutputSet:
    """Files written as one set into ``folder``: staged in a temporary folder, then moved into place together.

    Use :func:`output_set`; :meth:`path` gives the staged path of a file to write.
    """

    def __init__(self, folder: Path, staging: Path) -> None:
        self.folder, self.staging = folder, staging

    def path(self, name: str | Path) -> Path:
        """Where to write the set's file ``name`` (relative to the folder) now."""
        return self.staging / name

    def final(self, path: str | Path) -> Path:
        """The place in the folder of a staged ``path`` (other paths are returned as they are)."""
        p = Path(path)
        try:
            return self.folder / p.relative_to(self.staging)
        except ValueError:
            return p


@contextmanager
def output_set(folder: str | Path) -> Iterator[OutputSet]:
    """Write a set of outputs so that a failure leaves the previous set (or none), never a mixture.

    Every file of the set is written into a temporary folder inside ``folder`` (the same file system,
    so the final moves are renames); only when the block has written all of them are they moved
    into place, one ``os.replace`` each (a rename cannot run out of space).  If anything fails (a
    full disk, a permission, an interrupt) the temporary folder is removed and ``folder`` holds what
    it held before.  Files of ``folder`` that the set does not write are left alone.

    Raises
    ------
    OutputError
        A file could not be written; the message names it (its final path) and the reason.
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".pneuid-new-", dir=folder))
    except OSError as exc:
        raise OutputError(folder, None, f"output folder cannot be written ({_why(exc)})") from None
    out = OutputSet(folder, staging)
    try:
        try:
            yield out
            staged = sorted(p for p in staging.rglob("*") if p.is_file())
            for p in staged:
                out.final(p).parent.mkdir(parents=True, exist_ok=True)
            for p in staged:
                os.replace(p, out.final(p))
        except OSError as exc:
            where = out.final(exc.filename) if exc.filename else folder
            raise OutputError(where, None, f"cannot be written ({_why(exc)}); "
                                           f"the files in {folder} are as they were") from None
    finally:
        import shutil

        shutil.rmtree(staging, ignore_errors=True)


def check_free_space(folder: str | Path, need_bytes: float) -> None:
    """Refuse to start when the file system of ``folder`` has less than ``need_bytes`` free.

    Raises
    ------
    OutputError
        Too little space; the message names the folder, what is free and what the outputs need.
    """
    folder = Path(folder)
    probe = next((p for p in (folder, *folder.parents) if p.exists()), Path("."))
    try:
        st = os.statvfs(probe)
    except (OSError, AttributeError):  # no statvfs (Windows): the writes themselves will tell
        return
    free = st.f_bavail * st.f_frsize
    if free < need_bytes:
        raise OutputError(folder, None, f"only {free / 1e6:.1f} MB free on its file system, the outputs need "
                                        f"about {need_bytes / 1e6:.1f} MB")


def valve_model_file(valve_model: str, controller_path: str | Path | None) -> Path | None:
    """The valve model file a controller file names (``None`` for ``"plant"``), relative to its folder."""
    if valve_model == "plant":
        return None
    path = Path(valve_model)
    if not path.is_absolute() and controller_path is not None:
        path = Path(controller_path).parent / path
    return path
