"""Every public name of the package is one object of one type on every access."""

from __future__ import annotations

import importlib
import types

import pneuid


def test_each_public_name_stays_the_same_object_after_its_modules_are_imported() -> None:
    first = {name: getattr(pneuid, name) for name in pneuid.__all__ if name != "__version__"}
    # Importing the submodules that share a public function's name (pneuid.learn, pneuid.robustness)
    # must not replace the function by the module.
    for mod in ("pneuid.learn", "pneuid.robustness", "pneuid.identify.stage", "pneuid.tuning.tuner"):
        importlib.import_module(mod)
    for name, obj in first.items():
        again = getattr(pneuid, name)
        assert again is obj, name
        assert not isinstance(again, types.ModuleType), name
    assert callable(pneuid.learn) and callable(pneuid.robustness) and callable(pneuid.fit_stage)
    assert importlib.import_module("pneuid.learn").learn is pneuid.learn
