"""Compile CasADi Functions to native code, cached on disk by the hash of the generated C.

A run of the closed loop is one ``casadi.Function`` (the step ``mapaccum``-ed over a chunk of
samples). Generated C compiled with the system C compiler runs it several times faster than
CasADi's virtual machine; without a compiler the virtual machine is used and the result is the
same to rounding.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path

import casadi as ca

_FLAGS = ("-O2", "-ffast-math", "-fPIC")
# Compiled with -ffast-math but linked without it: linking with it would pull in crtfastmath,
# which switches the whole process to flush-subnormals-to-zero when the library loads.
_LINK = ("-shared",)
_LOCK = threading.Lock()
_LOADED: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Folder of compiled models: ``$PNEUID_CACHE`` or ``~/.cache/pneuid``."""
    root = os.environ.get("PNEUID_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "pneuid"


def compiler() -> str | None:
    """The C compiler to use (``$CC``, then cc/gcc/clang), or None when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def compile_function(fun: ca.Function, enabled: bool = True) -> tuple[ca.Function, bool]:
    """Return ``(native_fun, True)`` for a compiled copy of ``fun``, or ``(fun, False)``.

    Falls back to ``fun`` itself when ``enabled`` is False, no compiler is found or compilation
    fails; the second element says which happened.
    """
    cc = compiler()
    if not enabled or cc is None:
        return fun, False
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            src_name = fun.generate(f"{fun.name()}.c", {"with_header": False})
            src = Path(tmp, src_name).read_text()
        finally:
            os.chdir(cwd)
    key = hashlib.sha256("\n".join([src, cc, *_FLAGS, *_LINK, platform.machine(), ca.__version__]).encode()).hexdigest()[:20]
    with _LOCK:
        if key in _LOADED:
            return _LOADED[key], True
        d = cache_dir()
        lib = d / f"{fun.name()}_{key}.so"
        if not lib.exists():
            try:
                d.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=d) as build:
                    c_file = Path(build, "f.c")
                    c_file.write_text(src)
                    obj, out = Path(build, "f.o"), Path(build, "f.so")
                    subprocess.run([cc, *_FLAGS, "-c", str(c_file), "-o", str(obj)], check=True,
                                   capture_output=True, timeout=300)
                    subprocess.run([cc, *_LINK, str(obj), "-o", str(out), "-lm"], check=True,
                                   capture_output=True, timeout=300)
                    os.replace(out, lib)  # atomic: a concurrent reader never sees half a library
            except (OSError, subprocess.SubprocessError):
                return fun, False
        native = ca.external(fun.name(), str(lib))
        _LOADED[key] = native
        return native, True
