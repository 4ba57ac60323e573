"""Ctrl-C stops a command with exit status 130 and one line, and writes nothing (issue 11, item 4);
SIGTERM and SIGHUP inside a solve likewise, with 143 and 129 (issue 21).

CasADi 3.8 answers a SIGINT inside ``nlpsol`` with a normal return (``return_status =
"NonIpopt_Exception_Thrown"``) and a warning; without :func:`pneuid.errors.interruptible` the tuner
counts it as a failed start and goes on.  Each test starts the command in a subprocess through a
launcher that marks (a file per process) when the first IPOPT solve begins; the tuner's solves are
made long (a tolerance IPOPT cannot reach) so that the SIGINT lands inside IPOPT, not between solves.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

LAUNCHER = r"""
import os, signal, sys
from pathlib import Path
# Ctrl-C as a terminal delivers it: a test runner started in the background (``cmd &`` in a
# non-interactive shell) passes SIGINT on as ignored, and pneuid rightly keeps ignoring it then
signal.signal(signal.SIGINT, signal.default_int_handler)
marks = Path(os.environ["PNEUID_TEST_MARKS"])
def mark():
    (marks / str(os.getpid())).touch()
which = sys.argv[1]
if which == "tune":
    from pneuid.tuning import nlp
    # a tolerance IPOPT never reaches: every solve runs until max_cpu_time, so the SIGINT lands in IPOPT
    nlp.IPOPT_OPTIONS.update({"ipopt.tol": 1e-300, "ipopt.acceptable_iter": 0, "ipopt.max_iter": 10**6,
                              "ipopt.max_cpu_time": 60.0})
    solve = nlp._Problem.solve
    def marked(self, *a, **k):
        mark()
        return solve(self, *a, **k)
    nlp._Problem.solve = marked
else:
    from pneuid.identify import oe
    window = oe.solve_window
    def marked(*a, **k):
        mark()
        return window(*a, **k)
    oe.solve_window = marked
from pneuid.cli import main
sys.argv = ["pneuid", *sys.argv[2:]]
main()
"""


def _start(tmp: Path, which: str, args: list[str], jobs: int = 1) -> tuple[subprocess.Popen[str], Path]:
    marks = tmp / "marks"
    marks.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), PNEUID_JOBS=str(jobs), PNEUID_TEST_MARKS=str(marks))
    proc = subprocess.Popen([sys.executable, "-c", LAUNCHER, which, *args], cwd=tmp, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    return proc, marks


def _wait_for_solves(proc: subprocess.Popen[str], marks: Path, n: int = 1, timeout: float = 120.0) -> list[int]:
    t0 = time.monotonic()
    while len(list(marks.iterdir())) < n:
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the command ended before its solves started (status {proc.returncode}): {out}{err}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("the solves did not start")
        time.sleep(0.05)
    time.sleep(0.5)  # inside IPOPT by now
    return [int(p.name) for p in marks.iterdir()]


def _finish(proc: subprocess.Popen[str], timeout: float = 30.0) -> tuple[int, str, str, float]:
    t0 = time.monotonic()
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"still running {timeout:.0f} s after the interrupt")
    return proc.returncode, out, err, time.monotonic() - t0


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def _interrupted(code: int, out: str, err: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 130, (code, out, err)
    assert lines == ["interrupted"], err
    assert "wrote" not in out, out


@pytest.mark.parametrize("to", ["process", "group"])
def test_tune_interrupted_inside_ipopt(tmp_path: Path, to: str) -> None:
    out = tmp_path / "controller.toml"
    out.write_text("# the user's controller, must survive\n")
    before = out.read_bytes()
    proc, marks = _start(tmp_path, "tune", ["tune", "--valve", "plant", "--preset", "case3", "--starts", "2",
                                            "--out", str(out)])
    _wait_for_solves(proc, marks)
    (os.kill if to == "process" else os.killpg)(proc.pid, signal.SIGINT)
    code, so, se, _ = _finish(proc)
    _interrupted(code, so, se)
    assert out.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize("to", ["process", "group"])
def test_tune_interrupt_ends_the_forked_workers(tmp_path: Path, to: str) -> None:
    out = tmp_path / "controller.toml"
    out.write_text("# the user's controller, must survive\n")
    before = out.read_bytes()
    # 8 starts on 2 workers: waiting for the running and queued solves would take tens of seconds
    proc, marks = _start(tmp_path, "tune", ["tune", "--valve", "plant", "--preset", "case3", "--starts", "8",
                                            "--out", str(out)], jobs=2)
    workers = _wait_for_solves(proc, marks, n=2)
    assert proc.pid not in workers, "the solves should run on forked workers"
    (os.kill if to == "process" else os.killpg)(proc.pid, signal.SIGINT)
    code, so, se, took = _finish(proc)
    _interrupted(code, so, se)
    assert took < 8.0, f"{took:.1f} s: waited for the workers' solves"
    assert out.read_bytes() == before
    deadline = time.monotonic() + 5.0
    while any(_alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "orphaned worker processes"


@pytest.mark.slow
@pytest.mark.parametrize(("sig", "code", "line"), [(signal.SIGTERM, 143, "terminated"), (signal.SIGHUP, 129, "hangup")])
def test_tune_terminated_inside_ipopt(tmp_path: Path, sig: signal.Signals, code: int, line: str) -> None:
    # one process: CasADi turns the handler's KeyboardInterrupt into a failed solve, and the tuner
    # must still stop (issue 21: SIGTERM is what timeout, a CI cancel or the OOM killer send)
    out = tmp_path / "controller.toml"
    out.write_text("# the user's controller, must survive\n")
    before = out.read_bytes()
    proc, marks = _start(tmp_path, "tune", ["tune", "--valve", "plant", "--preset", "case3", "--starts", "2",
                                            "--out", str(out)])
    _wait_for_solves(proc, marks)
    os.kill(proc.pid, sig)
    rc, so, se, took = _finish(proc)
    assert rc == code, (rc, so, se)
    assert [ln for ln in se.splitlines() if ln.strip()] == [line], se
    assert "wrote" not in so and out.read_bytes() == before
    assert took < 5.0, f"{took:.1f} s to stop"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_fit_valve_interrupted_inside_ipopt(tmp_path: Path) -> None:
    for ext in ("csv", "toml"):
        shutil.copy(ROOT / "datasets" / f"bench_01.{ext}", tmp_path / f"bench_01.{ext}")
    out = tmp_path / "valve.json"
    out.write_text('{"the user": "valve model"}\n')
    before = out.read_bytes()
    proc, marks = _start(tmp_path, "fit", ["fit-valve", str(tmp_path / "bench_01.csv"), "--out", str(out)])
    _wait_for_solves(proc, marks)
    os.kill(proc.pid, signal.SIGINT)
    code, so, se, _ = _finish(proc)
    _interrupted(code, so, se)
    assert out.read_bytes() == before
