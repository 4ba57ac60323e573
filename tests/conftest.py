"""Shared fixtures: the tuned presets are computed once per test run (tuning is deterministic)."""

from __future__ import annotations

from dataclasses import replace

import pytest

N_STARTS = 4
"""Starts per NLP in the tests (the presets use 8; on the plant law these cases find the same optimum with 4)."""


@pytest.fixture(scope="session")
def tuned_presets() -> dict:
    """case1, case2 and case3 tuned on the default plant with its own valve law (``valve_model = "plant"``)."""
    from pneuid.config import PlantConfig
    from pneuid.tuning import tuner
    from pneuid.tuning.spec import preset

    plant = PlantConfig()
    return {name: tuner.tune(plant, None, replace(preset(name), n_starts=N_STARTS)) for name in ("case1", "case3", "case2")}
