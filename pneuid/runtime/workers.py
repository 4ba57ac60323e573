"""Worker processes that never outlive the command that started them.

Every process pneuid forks (the tuner's multistart pool and its background tuner, the robustness
pool) is made here, so that one policy holds for all of them:

- a worker runs in a process group of its own and ignores SIGINT: a Ctrl-C to the terminal's
  process group reaches only the command, which stops its workers itself (no worker prints a
  traceback);
- SIGTERM and SIGHUP have their default action in a worker (it ends at once, without a word);
- a worker ends when its parent does, however the parent ended (SIGKILL, the OOM killer): on Linux
  the kernel sends it SIGKILL (``prctl(PR_SET_PDEATHSIG)``); elsewhere a thread polls
  ``os.getppid()`` twice a second;
- :func:`stop_children` terminates every live worker, waits up to a timeout for it, then kills it;
  it runs on SIGTERM/SIGHUP (the handler :func:`signals_stop_workers` sets), when the command
  unwinds from an interrupt, and at exit (``atexit``).

The command line sets the handlers (:func:`signals_stop_workers`): SIGTERM and SIGHUP then stop the workers and unwind the
command like Ctrl-C (a :class:`KeyboardInterrupt`), and :func:`received_signal` tells which signal
it was, for the exit status 128 + signal.
"""

from __future__ import annotations

import atexit
import concurrent.futures
import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
import weakref
from collections.abc import Callable, Iterator
from typing import Any

from pneuid.errors import EXIT_INTERRUPTED

__all__ = ["ENDINGS", "can_fork", "claim_ending", "ending", "fork_pool", "received_signal", "signals_stop_workers", "start_process", "stop_children",
           "stop_pool", "stop_process"]

STOP_TIMEOUT_S = 1.0
"""How long a terminated worker is waited for before it is killed [s]."""

_POOLS: weakref.WeakSet[concurrent.futures.ProcessPoolExecutor] = weakref.WeakSet()
_PROCS: weakref.WeakSet[Any] = weakref.WeakSet()
_RECEIVED: list[int] = []
_STOPPING = threading.RLock()
_ENDED = threading.Lock()

ENDINGS = {signal.SIGINT: ("interrupted", EXIT_INTERRUPTED), signal.SIGTERM: ("terminated", 143), signal.SIGHUP: ("hangup", 129)}
"""Signal → (the command's one line, its exit status 128 + the signal)."""
UNWIND_TIMEOUT_S = 3.0
"""How long after a signal the command may take to unwind before the watchdog ends it [s]."""


def can_fork() -> bool:
    """True where worker processes are forked (POSIX)."""
    return "fork" in multiprocessing.get_all_start_methods()


def _die_with_parent(parent: int) -> None:
    """End this process when ``parent`` ends (called first thing in a forked worker)."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            _watch_parent(parent)
    else:  # pragma: no cover - no prctl: a thread watches the parent
        _watch_parent(parent)
    if os.getppid() != parent:  # the parent ended before the watch was set
        os._exit(1)


def _watch_parent(parent: int) -> None:
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="pneuid-parent-watch", daemon=True).start()


def _worker_init(parent: int, initializer: Callable[..., Any] | None = None, initargs: tuple[Any, ...] = ()) -> None:
    """A forked worker's set-up: its own process group, signals at their defaults, death with the parent."""
    with contextlib.suppress(ValueError):
        signal.set_wakeup_fd(-1)  # the parent's, copied by fork: a worker's signals are not the parent's
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the command stops its workers; no worker traceback
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)  # the parent's Python handlers are inherited by fork: undo them
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
    _die_with_parent(parent)
    _RECEIVED.clear()
    _POOLS.clear()  # the parent's, copied by fork: not this process's to stop
    _PROCS.clear()
    if initializer is not None:
        initializer(*initargs)


def fork_pool(jobs: int, initializer: Callable[..., Any] | None = None,
              initargs: tuple[Any, ...] = ()) -> concurrent.futures.ProcessPoolExecutor:
    """A process pool of ``jobs`` forked workers that end with this process (see the module's policy).

    Parameters
    ----------
    jobs : int
        Number of worker processes.
    initializer, initargs : optional
        Run in each worker after its set-up.
    """
    pool = concurrent.futures.ProcessPoolExecutor(
        jobs, mp_context=multiprocessing.get_context("fork"), initializer=_worker_init,
        initargs=(os.getpid(), initializer, initargs))
    _POOLS.add(pool)
    return pool


def _pool_processes(pool: concurrent.futures.ProcessPoolExecutor) -> list[Any]:
    return list((getattr(pool, "_processes", None) or {}).values())


def stop_pool(pool: concurrent.futures.ProcessPoolExecutor, timeout: float = STOP_TIMEOUT_S) -> None:
    """Stop ``pool`` now: terminate its workers (running tasks are abandoned), kill those that linger."""
    _POOLS.discard(pool)
    _end(_pool_processes(pool), timeout)
    with contextlib.suppress(Exception):
        pool.shutdown(wait=True, cancel_futures=True)


def _process_main(parent: int, target: Callable[..., Any], args: tuple[Any, ...]) -> None:
    _worker_init(parent)
    target(*args)


def start_process(target: Callable[..., Any], args: tuple[Any, ...] = ()) -> Any:
    """Start ``target(*args)`` in a forked process that ends with this one (see the module's policy)."""
    ctx = multiprocessing.get_context("fork")
    proc = ctx.Process(target=_process_main, args=(os.getpid(), target, args), daemon=False)
    proc.start()
    _PROCS.add(proc)
    return proc


def stop_process(proc: Any, timeout: float = STOP_TIMEOUT_S) -> None:
    """Terminate ``proc`` if it still runs, wait up to ``timeout`` for it, then kill it."""
    _PROCS.discard(proc)
    _end([proc], timeout)


def _end(procs: list[Any], timeout: float) -> None:
    """SIGTERM each live process, wait for all up to ``timeout`` in total, SIGKILL the rest, reap them."""
    live = []
    for p in procs:
        with contextlib.suppress(Exception):
            if p.is_alive():
                p.terminate()
                live.append(p)
    deadline = time.monotonic() + timeout
    for p in live:
        with contextlib.suppress(Exception):
            p.join(max(0.0, deadline - time.monotonic()))
    for p in live:
        with contextlib.suppress(Exception):
            if p.is_alive():
                p.kill()
                p.join(timeout)


def stop_children(timeout: float = STOP_TIMEOUT_S) -> None:
    """Stop every live worker this process started (pools and single processes)."""
    if not _STOPPING.acquire(timeout=4 * timeout + 1.0):  # another thread is stopping them
        return
    try:
        procs = [p for pool in list(_POOLS) for p in _pool_processes(pool)] + list(_PROCS)
        _end(procs, timeout)
    finally:
        _STOPPING.release()


def received_signal() -> int | None:
    """The termination signal (SIGTERM, SIGHUP) that unwound this process, or None (Ctrl-C or none)."""
    return _RECEIVED[0] if _RECEIVED else None


def ending(signum: int | None) -> tuple[str, int]:
    """The one line and the exit status of a command a signal ended (None: Ctrl-C)."""
    return ENDINGS.get(signum or signal.SIGINT, ENDINGS[signal.SIGINT])


def claim_ending() -> bool:
    """True once: whoever gets it (the unwinding command or the watchdog) prints the line and exits."""
    return _ENDED.acquire(blocking=False)


def _on_signal(signum: int, frame: Any) -> None:
    if not _RECEIVED:
        _RECEIVED.append(signum)
    stop_children()
    # Inside a CasADi solve the KeyboardInterrupt raised here is turned into a failed solve; the
    # SIGINT handler of pneuid.errors.interruptible (when one is set) records it, so that the solve's
    # caller raises it again.
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler) and handler is not signal.default_int_handler:
        handler(signal.SIGINT, frame)
    raise KeyboardInterrupt


def _watchdog(read_fd: int, done: threading.Event) -> None:
    """Act on a signal at once, even while the main thread is inside C code (a CasADi build, IPOPT).

    Python runs signal handlers in the main thread only, between bytecodes; CasADi releases the GIL
    while it works, so this thread, woken by the signal's byte on the wakeup fd, stops the workers
    within a second and, if the command has not unwound :data:`UNWIND_TIMEOUT_S` later, prints the
    line and exits with 128 + the signal.
    """
    while True:
        try:
            data = os.read(read_fd, 64)
        except OSError:
            return
        if not data or done.is_set():
            return
        sigs = [b for b in data if b in ENDINGS]
        if not sigs:
            continue
        if sigs[0] != signal.SIGINT and not _RECEIVED:
            _RECEIVED.append(sigs[0])
        stop_children()
        if done.wait(UNWIND_TIMEOUT_S):
            return
        if claim_ending():
            line, code = ending(received_signal())
            with contextlib.suppress(OSError):
                os.write(2, (line + "\n").encode())
            os._exit(code)
        return


@contextlib.contextmanager
def signals_stop_workers() -> Iterator[None]:
    """Within the block, SIGINT, SIGTERM and SIGHUP stop the workers at once; SIGTERM and SIGHUP unwind like Ctrl-C.

    Main thread only (elsewhere the block changes nothing).  A signal the process was started with
    ignored (``nohup`` ignores SIGHUP) stays ignored; the previous handlers and wakeup fd are
    restored when the block ends.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _RECEIVED.clear()  # a new command (the same process may run several, as tests do)
    if _ENDED.locked():
        _ENDED.release()
    previous = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(sig) != signal.SIG_IGN:
            previous[sig] = signal.signal(sig, _on_signal)
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    done = threading.Event()
    try:
        old_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # pragma: no cover - not the main thread of the main interpreter
        old_fd = None
    watch = threading.Thread(target=_watchdog, args=(read_fd, done), name="pneuid-signal-watch", daemon=True)
    watch.start()
    try:
        yield
    finally:
        done.set()
        if old_fd is not None:
            signal.set_wakeup_fd(old_fd)
        with contextlib.suppress(OSError):
            os.write(write_fd, b"\0")  # wakes the watchdog, which sees ``done`` and returns
        watch.join(1.0)
        for fd in (read_fd, write_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


atexit.register(stop_children)
