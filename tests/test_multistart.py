"""The tuner's multistart machinery: identical chambers as one problem, work beside a stage."""

from __future__ import annotations

import os
import time
from types import SimpleNamespace

import numpy as np
import pytest

from pneuid.config import PlantConfig
from pneuid.tuning import pressure as P
from pneuid.tuning.model import DesignModel
from pneuid.tuning.nlp import _in_background, _map_starts
from pneuid.tuning.spec import preset

# What a fitted valve model gives the design model: one delay and one lag for both chambers.
FITTED = SimpleNamespace(delay_s=0.0085, lag_s=0.002)


@pytest.fixture(scope="module")
def same() -> DesignModel:
    return DesignModel.from_plant(PlantConfig(), FITTED)


def test_identical_chambers_are_one_problem(same: DesignModel) -> None:
    assert same.pressure[0] == same.pressure[1]
    nlp = P._PressureNLP(same, preset("beyond").pressure)  # K and ε free: the same targets for both
    assert nlp.sym and "lkp0" in nlp.v.names and "lkp1" not in nlp.v.names
    x = nlp.v.vector({})
    (g1, g2), (m1, m2) = nlp.decode(x)
    assert g1 == g2 and m1 == m2


def test_chambers_that_differ_keep_their_own_variables(same: DesignModel) -> None:
    # case 3's MSP gains differ (K1 = 0.3, K2 = 0.4): two problems even on identical chambers
    assert not P._PressureNLP(same, preset("case3").pressure).sym
    # the plant's own valve law has a lag per valve: the chambers' models differ
    plant_law = DesignModel.from_plant(PlantConfig(), None)
    assert plant_law.pressure[0] != plant_law.pressure[1]
    nlp = P._PressureNLP(plant_law, preset("case1").pressure)
    assert not nlp.sym and {"lkp0", "lkp1"} <= set(nlp.v.names)


def test_background_task_gives_its_result_and_its_exception() -> None:
    assert _in_background(lambda: {"k": np.arange(3)}).result()["k"].tolist() == [0, 1, 2]
    job = _in_background(lambda: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        job.result()
    with pytest.raises(RuntimeError, match="taken once"):
        job.result()


def test_background_task_runs_in_another_process_and_is_cancelled() -> None:
    if len(os.sched_getaffinity(0)) < 2 or os.environ.get("PNEUID_JOBS", "").strip() == "1":
        pytest.skip("one usable core: the task runs in the caller")  # what test_background_inline checks
    job = _in_background(lambda: time.sleep(60))
    assert job.proc is not None and job.proc.is_alive()
    t0 = time.perf_counter()
    job.cancel()
    assert job.proc is None and time.perf_counter() - t0 < 5.0


def _sleep_in_workers(folder: str) -> None:
    def task(i: int) -> None:
        with open(os.path.join(folder, f"{i}.pid"), "w") as f:
            f.write(str(os.getpid()))
        time.sleep(60)

    _map_starts(task, 2, None)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) is not running
    with open(f"/proc/{pid}/stat") as f:
        return f.read().split(") ", 1)[1][0] != "Z"


def test_cancel_stops_the_tasks_own_workers(tmp_path) -> None:  # noqa: ANN001
    if len(os.sched_getaffinity(0)) < 2 or os.environ.get("PNEUID_JOBS", "").strip() == "1":
        pytest.skip("one usable core: the task runs in the caller")
    job = _in_background(lambda: _sleep_in_workers(str(tmp_path)))
    deadline = time.perf_counter() + 20.0
    while len(list(tmp_path.glob("*.pid"))) < 2 and time.perf_counter() < deadline:
        time.sleep(0.05)
    pids = [int(f.read_text()) for f in tmp_path.glob("*.pid")]
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    job.cancel()
    deadline = time.perf_counter() + 10.0
    while any(_alive(p) for p in pids) and time.perf_counter() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


def test_background_inline_with_one_job(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PNEUID_JOBS", "1")
    job = _in_background(os.getpid)
    assert job.proc is None and job.result() == os.getpid()
    job.cancel()  # nothing to stop
