"""Shared fixtures and the run's order.

The tuned presets are computed once per test run (tuning is deterministic). The default run uses
pytest-xdist (``pyproject.toml``): each worker has its own session, so an expensive session value
is computed by the first worker that asks for it and read back by the others from a file under the
run's temporary root (the parent of every worker's ``basetemp``), behind a file lock.
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

N_STARTS = 4
"""Starts per NLP in the tests (the presets use 8; on the plant law these cases find the same optimum with 4)."""

FIRST = ("test_studies_tables.py", "test_tuning.py", "test_properties.py", "test_interrupts.py",
         "test_robustness.py", "test_identify.py")
"""Modules that run first, costliest first: ``--dist loadscope`` hands out whole modules in
collection order (``--no-loadscope-reorder``), and a long module started last would leave the other
worker idle at the end."""


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Put the modules of :data:`FIRST` first, in that order."""
    rank = {name: i for i, name in enumerate(FIRST)}
    # sorted() is stable: the order inside a module, and of the modules not listed, is kept
    items[:] = sorted(items, key=lambda item: rank.get(item.path.name, len(FIRST)))


def shared(tmp_path_factory: pytest.TempPathFactory, name: str, make: Callable[[], Any]) -> Any:
    """``make()`` once per test run, also across pytest-xdist workers (the value must pickle).

    Without xdist the session is the run, and the value is simply made: ``basetemp``'s parent is
    then shared by every run, so a file there could outlive the code that made it.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return make()
    from filelock import FileLock

    from pneuid.io import atomic_open

    path = tmp_path_factory.getbasetemp().parent / f"shared_{name}.pickle"
    with FileLock(str(path) + ".lock"):
        if path.is_file():
            return pickle.loads(path.read_bytes())
        value = make()
        with atomic_open(path, "wb") as fh:
            pickle.dump(value, fh)
    return value


@pytest.fixture(scope="session")
def tuned_presets(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """case1, case2 and case3 tuned on the default plant with its own valve law (``valve_model = "plant"``)."""

    def make() -> dict:
        from pneuid.config import PlantConfig
        from pneuid.tuning import tuner
        from pneuid.tuning.spec import preset

        plant = PlantConfig()
        return {name: tuner.tune(plant, None, replace(preset(name), n_starts=N_STARTS))
                for name in ("case1", "case3", "case2")}

    return shared(tmp_path_factory, "tuned_presets", make)


@pytest.fixture(scope="session")
def bench_fit(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The valve fitted on ``datasets/bench_01`` with ``bench_02`` held out (a :class:`~pneuid.identify.ValveFit`)."""

    def make() -> Any:
        from pneuid.data import load_run
        from pneuid.identify import fit_valve

        data = Path(__file__).resolve().parents[1] / "datasets"
        return fit_valve([load_run(data / "bench_01.csv")], validate=[load_run(data / "bench_02.csv")])

    return shared(tmp_path_factory, "bench_fit", make)
