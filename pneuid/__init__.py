"""pneuid: from logged data to a tuned, validated controller for a pneumatic scan stage.

The public functions follow the flow (each is imported on first use, so ``import pneuid`` stays
light): :func:`load_run` → :func:`fit_valve` / :func:`load_valve` → :func:`build_plant` →
:func:`tune` → :func:`simulate` / :func:`run_scan`.
"""

from __future__ import annotations

import sys
import types
from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "load_run": "pneuid.data",
    "save_run": "pneuid.data",
    "load_plant": "pneuid.config",
    "PlantConfig": "pneuid.config",
    "fit_valve": "pneuid.identify.fit",
    "load_valve": "pneuid.identify.valve_model",
    "fit_stage": "pneuid.identify.stage",
    "build_plant": "pneuid.models.plant",
    "tune": "pneuid.tuning.tuner",
    "load_controller": "pneuid.control.cascade",
    "controller_for": "pneuid.control.cascade",
    "simulate": "pneuid.sim.simulator",
    "run_scan": "pneuid.sim.scan",
    "measure_frequency_response": "pneuid.sim.freqresp",
    "scan_trajectory": "pneuid.trajectory",
    "learn": "pneuid.learn",
    "robustness": "pneuid.robustness",
    # result types
    "ValveFit": "pneuid.identify.fit",
    "StageFit": "pneuid.identify.stage",
    "TuneResult": "pneuid.tuning.result",
    "StageResult": "pneuid.tuning.result",
    "ScanResult": "pneuid.sim.scan",
    "MeasuredFRF": "pneuid.sim.freqresp",
    "LearnResult": "pneuid.learn",
    "RobustnessResult": "pneuid.robustness",
    "Margins": "pneuid.margins",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'pneuid' has no attribute {name!r}")


class _Package(types.ModuleType):
    """The package: a submodule named like a public function (``pneuid.learn``, ``pneuid.robustness``)
    does not replace the function when it is imported, so each public name is one object on every access."""

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _LAZY and isinstance(value, types.ModuleType):
            return  # the import system binds a submodule to its package; the module stays in sys.modules
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
