"""Compile CasADi Functions to native code, cached on disk by the hash of the generated C.

A run of the closed loop is one ``casadi.Function`` (the step ``mapaccum``-ed over a chunk of
samples). Generated C compiled with the system C compiler runs it several times faster than
CasADi's virtual machine; without a compiler the virtual machine is used and the result is the
same to rounding.

The cache (:func:`cache_dir`) holds one entry per generated source: the library ``NAME_KEY.so``
and its sidecar ``NAME_KEY.json`` (size and SHA-256 of the library), written after the library
and each moved into place atomically, under a lock file when the platform has one. An entry whose
sidecar is missing, does not match the library, or whose library does not load is rebuilt. The
cache keeps the :func:`max_entries` most recently used entries; :func:`clear_cache` empties it
(``pneuid cache clear``).  A manifest (``.pneuid-manifest``) names every entry pneuid made, written
before the entry's files appear: eviction, ``cache clear`` and ``cache info`` see only those, so a
cache folder shared with other files (``$PNEUID_CACHE``) loses none of them.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import casadi as ca

try:  # POSIX: processes that share the cache take turns at building and evicting
    import fcntl
except ImportError:  # pragma: no cover - Windows: atomic renames alone keep entries whole
    fcntl = None  # type: ignore[assignment]

_FLAGS = ("-O2", "-ffast-math", "-fPIC")
# Compiled with -ffast-math but linked without it: linking with it would pull in crtfastmath,
# which switches the whole process to flush-subnormals-to-zero when the library loads.
_LINK = ("-shared",)
_LOCK = threading.Lock()
_LOADED: dict[str, ca.Function] = {}

MAX_ENTRIES = 64
"""Default bound on the number of cached libraries (``$PNEUID_CACHE_MAX_ENTRIES`` overrides it)."""
SIDECAR_FORMAT = "pneuid.compiled"
"""Value of the ``format`` key of a sidecar."""
MANIFEST_FORMAT = "pneuid.cache-manifest"
"""Value of the ``format`` key of the cache's manifest."""
_MANIFEST = ".pneuid-manifest"
_BUILD_PREFIX = ".build-"
_BUILD_FILES = frozenset({"f.c", "f.o", "f.so", "f.json"})
_LOCK_NAME = ".lock"


def cache_dir() -> Path:
    """Folder of compiled models: ``$PNEUID_CACHE`` or ``~/.cache/pneuid``."""
    root = os.environ.get("PNEUID_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "pneuid"


def max_entries() -> int:
    """Most libraries the cache keeps: ``$PNEUID_CACHE_MAX_ENTRIES`` (≥ 1) or :data:`MAX_ENTRIES`."""
    raw = os.environ.get("PNEUID_CACHE_MAX_ENTRIES", "")
    try:
        return max(1, int(raw)) if raw else MAX_ENTRIES
    except ValueError:
        return MAX_ENTRIES


def compiler() -> str | None:
    """The C compiler to use (``$CC``, then cc/gcc/clang), or None when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar(lib: Path) -> Path:
    return lib.with_suffix(".json")


def entry_is_valid(lib: Path) -> bool:
    """True if ``lib`` and its sidecar exist and the sidecar's size and SHA-256 match the library."""
    try:
        meta = json.loads(_sidecar(lib).read_text())
        return (isinstance(meta, dict) and meta.get("format") == SIDECAR_FORMAT
                and meta.get("size") == lib.stat().st_size and meta.get("sha256") == _sha256(lib))
    except (OSError, ValueError):
        return False


@contextlib.contextmanager
def _cache_lock(d: Path) -> Iterator[None]:
    if fcntl is None:  # pragma: no cover
        yield
        return
    with open(d / _LOCK_NAME, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _read_manifest(d: Path) -> list[str]:
    """The names of the libraries pneuid put in ``d`` (its manifest); [] when there is none or it is unreadable."""
    try:
        meta = json.loads((d / _MANIFEST).read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(meta, dict) or meta.get("format") != MANIFEST_FORMAT or not isinstance(meta.get("entries"), list):
        return []
    return [n for n in meta["entries"] if isinstance(n, str) and n.endswith(".so") and os.sep not in n]


def _write_manifest(d: Path, names: list[str]) -> None:
    """Replace the manifest atomically (under the cache lock); no entries: no manifest."""
    path = d / _MANIFEST
    if not names:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return
    fd, tmp = tempfile.mkstemp(prefix=f"{_MANIFEST}.", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump({"format": MANIFEST_FORMAT, "entries": sorted(set(names))}, fh, indent=1)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _owned(d: Path) -> list[Path]:
    """The libraries in ``d`` that are pneuid's: named in the manifest, or vouched for by a pneuid sidecar
    (an entry an earlier pneuid wrote before the manifest).  Any other file is the user's and is never
    counted, evicted or removed."""
    names = set(_read_manifest(d))
    libs = [d / n for n in sorted(names)]
    for lib in sorted(d.glob("*.so")):
        if lib.name not in names and entry_is_valid(lib):
            libs.append(lib)
    return libs


def _remove_entry(lib: Path) -> None:
    # Sidecar first: a library without one is never trusted, so a crash in between is harmless.
    for p in (_sidecar(lib), lib):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()


def _forget(d: Path, libs: list[Path]) -> None:
    """Drop ``libs`` (removed) from the manifest."""
    gone = {lib.name for lib in libs}
    names = _read_manifest(d)
    if gone & set(names):
        _write_manifest(d, [n for n in names if n not in gone])


def _build(d: Path, src: str, cc: str, lib: Path) -> None:
    """Compile ``src`` into ``lib`` and write its sidecar, each by temporary file and rename.

    The manifest names the entry before its files appear, and an interrupt (Ctrl-C, the SIGTERM the
    command line turns into one) while they are moved into place removes them again: no half-built
    entry stays behind, and nothing pneuid wrote is left unlisted.
    """
    with tempfile.TemporaryDirectory(dir=d, prefix=_BUILD_PREFIX) as build:
        c_file = Path(build, "f.c")
        c_file.write_text(src)
        obj, out = Path(build, "f.o"), Path(build, "f.so")
        subprocess.run([cc, *_FLAGS, "-c", str(c_file), "-o", str(obj)], check=True,
                       capture_output=True, timeout=300)
        subprocess.run([cc, *_LINK, str(obj), "-o", str(out), "-lm"], check=True,
                       capture_output=True, timeout=300)
        meta = {"format": SIDECAR_FORMAT, "size": out.stat().st_size, "sha256": _sha256(out),
                "compiler": cc, "casadi": ca.__version__}
        side = Path(build, "f.json")
        side.write_text(json.dumps(meta))
        _write_manifest(d, [*_read_manifest(d), lib.name])  # claimed before it appears
        try:
            os.replace(out, lib)  # atomic: a concurrent reader never sees half a library
            os.replace(side, _sidecar(lib))  # after the library: the sidecar vouches for a whole one
        except BaseException:
            _remove_entry(lib)
            _forget(d, [lib])
            raise


def _evict(d: Path, keep: Path) -> None:
    """Drop the least recently used of pneuid's entries beyond :func:`max_entries` (never ``keep``)."""
    libs = []
    for lib in _owned(d):
        try:
            libs.append((_sidecar(lib).stat().st_mtime if _sidecar(lib).exists() else lib.stat().st_mtime, lib))
        except FileNotFoundError:
            continue
    libs.sort(reverse=True)
    dropped = [lib for _, lib in libs[max_entries():] if lib != keep]
    for lib in dropped:
        _remove_entry(lib)
    _forget(d, dropped)


def cache_entries(directory: str | Path | None = None) -> list[Path]:
    """pneuid's cached libraries (see :func:`clear_cache`), newest first."""
    d = Path(directory) if directory is not None else cache_dir()
    if not d.is_dir():
        return []
    return sorted((p for p in _owned(d) if p.is_file()), key=lambda p: p.stat().st_mtime, reverse=True)


def _own_build_folder(p: Path) -> bool:
    """A left-over build folder of :func:`_build` (only the files it makes)."""
    try:
        return p.is_dir() and not p.is_symlink() and {c.name for c in p.iterdir()} <= _BUILD_FILES
    except OSError:
        return False


def clear_cache(directory: str | Path | None = None) -> int:
    """Remove pneuid's cached libraries, their sidecars and left-over build folders; return how many entries went.

    Only what pneuid wrote is removed: the libraries its manifest names (or a pneuid sidecar vouches
    for), their ``*.json`` sidecars and its own ``.build-*`` folders; a ``$PNEUID_CACHE`` that points at
    a shared folder loses nothing else, not even a ``*.so`` of its own.
    """
    d = Path(directory) if directory is not None else cache_dir()
    with _LOCK:
        _LOADED.clear()
        if not d.is_dir():
            return 0
        with _cache_lock(d):
            n = 0
            for lib in _owned(d):
                n += lib.is_file()
                _remove_entry(lib)
            _write_manifest(d, [])
            for build in d.glob(f"{_BUILD_PREFIX}*"):
                if _own_build_folder(build):
                    shutil.rmtree(build, ignore_errors=True)
        return n


def _load(name: str, lib: Path) -> ca.Function | None:
    try:
        return ca.external(name, str(lib))
    except RuntimeError:  # a library that passed its check but does not load: treat as corrupt
        return None


def compile_function(fun: ca.Function, enabled: bool = True) -> tuple[ca.Function, bool]:
    """Return ``(native_fun, True)`` for a compiled copy of ``fun``, or ``(fun, False)``.

    Falls back to ``fun`` itself when ``enabled`` is False, no compiler is found or compilation
    fails; the second element says which happened. A corrupt or partial cache entry is rebuilt.
    """
    cc = compiler()
    if not enabled or cc is None:
        return fun, False
    # generated into its own folder, not the working directory (which is process-wide state)
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(f"{fun.name()}.c", {"with_header": False})
        gen.add(fun)
        src = Path(gen.generate(tmp + os.sep)).read_text()
    key = hashlib.sha256("\n".join([src, cc, *_FLAGS, *_LINK, platform.machine(), ca.__version__]).encode()).hexdigest()[:20]
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key], True
        d = cache_dir()
        lib = d / f"{fun.name()}_{key}.so"
        try:
            d.mkdir(parents=True, exist_ok=True)
            with _cache_lock(d):
                native = _load(fun.name(), lib) if entry_is_valid(lib) else None
                if native is None:
                    if lib.exists() or _sidecar(lib).exists():
                        print(f"pneuid: rebuilding {lib.name} (its cache entry was partial, corrupt or "
                              "from an older pneuid)", file=sys.stderr)
                    _remove_entry(lib)
                    _build(d, src, cc, lib)
                    native = _load(fun.name(), lib)
                    if native is None:
                        _remove_entry(lib)
                        _forget(d, [lib])
                        return fun, False
                    _evict(d, keep=lib)
                else:
                    os.utime(_sidecar(lib))  # most recently used: the last to be evicted
        except (OSError, subprocess.SubprocessError):
            return fun, False
        _LOADED[key] = native
        return native, True
