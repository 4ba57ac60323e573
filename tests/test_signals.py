"""SIGTERM, SIGHUP, SIGINT and SIGKILL end a command's worker processes with it (issue 21, item 2).

Each test starts a command in a session of its own (a small command through pneuid's command line
that starts workers as ``tune`` does; the real ``robustness`` and ``tune``, slow), waits until its workers run (read from /proc:
every descendant of the command), sends the signal to the command's PID (or its process group) and
checks that every descendant is gone within 2 s, that the command ended with 128 + the signal and
one line on stderr, and that nothing was written.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists() or not hasattr(os, "fork"),
                                reason="needs /proc and fork")

TUNE_LAUNCHER = r"""
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # as a terminal delivers it (see test_interrupts)
from pneuid.tuning import nlp
# a tolerance IPOPT never reaches: every solve runs until max_cpu_time, so the signal lands in a solve
nlp.IPOPT_OPTIONS.update({"ipopt.tol": 1e-300, "ipopt.acceptable_iter": 0, "ipopt.max_iter": 10**6,
                          "ipopt.max_cpu_time": 60.0})
from pneuid.cli import main
sys.argv = ["pneuid", *sys.argv[1:]]
main()
"""

CLI_LAUNCHER = r"""
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
from pneuid.cli import main
sys.argv = ["pneuid", *sys.argv[1:]]
main()
"""


SPIN_LAUNCHER = r"""
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
import click
from pneuid.cli import main
from pneuid.cli.common import reports_errors
from pneuid.runtime.workers import fork_pool, start_process


def spin(seconds):
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:  # busy, like a solve
        pass
    return seconds


@main.command("spin")
@reports_errors
def spin_command():
    # the tuner's shapes: a process beside the command, and a pool of forked workers
    start_process(spin, (600.0,))
    pool = fork_pool(2)
    futures = [pool.submit(spin, 600.0) for _ in range(4)]
    print("started", flush=True)
    futures[0].result()


main(["spin"])
"""
"""A command through pneuid's command line (its handlers and error policy) that starts workers as ``tune``
does, with nothing else to import: the policy tested in a second rather than after a real tune's set-up."""


ENDINGS = {signal.SIGTERM: (143, "terminated"), signal.SIGHUP: (129, "hangup"), signal.SIGINT: (130, "interrupted")}


def _stat(pid: int) -> tuple[str, int] | None:
    try:
        tail = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return None
    return tail[0], int(tail[1])  # state, parent


def _alive(pid: int) -> bool:
    st = _stat(pid)
    return st is not None and st[0] not in ("Z", "X")


def _python(pid: int) -> bool:
    try:
        return os.path.realpath(f"/proc/{pid}/exe") == os.path.realpath(sys.executable)
    except OSError:
        return False


def _descendants(pid: int) -> set[int]:
    """The live Python processes below ``pid`` (a compiler it runs meanwhile is not a worker)."""
    parents: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            st = _stat(int(p.name))
            if st is not None and st[0] not in ("Z", "X"):
                parents[int(p.name)] = st[1]
    out: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, par in parents.items() if par in frontier} - out
        out |= frontier
    return {p for p in out if _python(p)}


def _start(tmp: Path, launcher: str, args: list[str], jobs: int) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PNEUID_JOBS=str(jobs))
    return subprocess.Popen([sys.executable, "-c", launcher, *args], cwd=tmp, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            preexec_fn=_default_signals)


def _default_signals() -> None:
    """The command starts with the default actions, as from a terminal: a test run under ``nohup``
    (SIGHUP ignored, which the command keeps ignoring on purpose) would not test the SIGHUP path."""
    for sig in (signal.SIGHUP, signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_DFL)


def _wait_for_workers(proc: subprocess.Popen[str], n: int, timeout: float = 90.0) -> set[int]:
    t0 = time.monotonic()
    while True:
        kids = _descendants(proc.pid)
        if len(kids) >= n:
            time.sleep(0.5)  # into the workers' tasks
            return _descendants(proc.pid)
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the command ended before its workers started (status {proc.returncode}): {out}{err}")
        if time.monotonic() - t0 > timeout:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail("the workers did not start")
        time.sleep(0.05)


def _gone_within(pids: set[int], seconds: float) -> list[int]:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not any(_alive(p) for p in pids):
            return []
        time.sleep(0.02)
    return [p for p in pids if _alive(p)]


def _kill_leftovers(pids: set[int]) -> None:
    for p in pids:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _spin(tmp: Path) -> tuple[subprocess.Popen[str], set[int]]:
    proc = _start(tmp, SPIN_LAUNCHER, [], jobs=2)
    return proc, _wait_for_workers(proc, 3, timeout=30.0)


@pytest.mark.parametrize(("sig", "to"), [(signal.SIGTERM, "process"), (signal.SIGHUP, "process"),
                                         (signal.SIGINT, "group"), (signal.SIGTERM, "group")])
def test_workers_end_within_a_second_of_a_signal_to_the_command(tmp_path: Path, sig: signal.Signals,
                                                                 to: str) -> None:
    proc, workers = _spin(tmp_path)
    (os.kill if to == "process" else os.killpg)(proc.pid, sig)
    left = _gone_within(workers, 2.0)
    _kill_leftovers(workers)
    try:
        _, se = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the command did not end")
    assert not left, f"workers {left} still alive 2 s after {sig.name}"
    code, line = ENDINGS[sig]
    assert proc.returncode == code, (proc.returncode, se)
    assert [ln for ln in se.splitlines() if ln.strip()] == [line], se


def _killed(proc: subprocess.Popen[str], workers: set[int]) -> list[int]:
    """SIGKILL the command; the workers left 2 s later (then killed, so that none outlives the test)."""
    try:
        os.kill(proc.pid, signal.SIGKILL)  # no handler runs: the workers must notice by themselves
        proc.wait(timeout=10)  # not communicate(): a worker left behind would hold its pipes open
        return _gone_within(workers, 2.0)
    finally:
        _kill_leftovers(workers)
        proc.communicate(timeout=10)


def test_workers_end_when_the_command_is_killed(tmp_path: Path) -> None:
    proc, workers = _spin(tmp_path)
    left = _killed(proc, workers)
    assert not left, f"workers {left} outlived the killed command"


def _controller(tmp: Path) -> Path:
    from pneuid.control.cascade import proposed

    return proposed().save(tmp / "controller.toml")


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "to"), [(signal.SIGTERM, "process"), (signal.SIGHUP, "process"),
                                         (signal.SIGINT, "group")])
def test_robustness_workers_end_within_a_second_of_the_signal(tmp_path: Path, sig: signal.Signals, to: str) -> None:
    out = tmp_path / "rob"
    proc = _start(tmp_path, CLI_LAUNCHER, ["robustness", "--controller", str(_controller(tmp_path)),
                                           "--samples", "400", "--jobs", "2", "--out", str(out)], jobs=2)
    workers = _wait_for_workers(proc, 2)
    (os.kill if to == "process" else os.killpg)(proc.pid, sig)
    t0 = time.monotonic()
    left = _gone_within(workers, 2.0)
    took = time.monotonic() - t0
    _kill_leftovers(workers)
    try:
        so, se = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the command did not end")
    assert not left, f"workers {left} still alive 2 s after {sig.name}"
    code, line = ENDINGS[sig]
    assert proc.returncode == code, (proc.returncode, se)
    assert [ln for ln in se.splitlines() if ln.strip()] == [line], se  # one line, no worker traceback
    assert "wrote" not in so and not out.exists()
    assert took < 2.0


@pytest.mark.slow
def test_robustness_workers_end_when_the_command_is_killed(tmp_path: Path) -> None:
    proc = _start(tmp_path, CLI_LAUNCHER, ["robustness", "--controller", str(_controller(tmp_path)),
                                           "--samples", "400", "--jobs", "2", "--out", str(tmp_path / "rob")], jobs=2)
    workers = _wait_for_workers(proc, 2)
    left = _killed(proc, workers)
    assert not left, f"workers {left} outlived the killed command"


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_tune_background_tuner_and_pools_end_with_the_command(tmp_path: Path, sig: signal.Signals) -> None:
    # case2 tunes case1 (whose position gains it keeps) in a background process beside its own
    # pressure stage; each of the two runs its starts on a forked pool
    out = tmp_path / "controller.toml"
    out.write_text("# the user's controller, must survive\n")
    before = out.read_bytes()
    proc = _start(tmp_path, TUNE_LAUNCHER, ["tune", "--valve", "plant", "--preset", "case2", "--starts", "4",
                                            "--out", str(out)], jobs=2)
    workers = _wait_for_workers(proc, 3)  # the background tuner and at least two pool workers
    if sig == signal.SIGKILL:
        left = _killed(proc, workers)
        assert not left, f"workers {left} outlived the killed command"
        assert out.read_bytes() == before
        return
    os.kill(proc.pid, sig)
    left = _gone_within(workers, 2.0)
    _kill_leftovers(workers)
    try:
        so, se = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the command did not end")
    assert not left, f"workers {left} still alive 2 s after {sig.name}"
    if sig == signal.SIGTERM:
        assert proc.returncode == 143, (proc.returncode, se)
        assert [ln for ln in se.splitlines() if ln.strip()] == ["terminated"], se
    assert out.read_bytes() == before
