"""Identification of the valve model NL (+ delay and lag) from logged runs (``pneuid fit-valve``).

- :func:`fit_valve` fits the valve polynomial NL of all four valves, their cracking and saturation
  voltages, the valve delay τ and lag T to logged runs (equation-error first guess, output-error
  refinement with CasADi + IPOPT, standard errors, NRMSE) and returns a :class:`ValveFit`.
- :class:`ValveModel` is the result the controllers use: ``mass_flow`` (NL), ``commands``
  (NL⁻¹), and the same as ``casadi.Function`` objects; :func:`load_valve` reads a saved one.

The model family and its guarantees (zero flow below cracking, monotone in the command, unique
inverse) are described in :mod:`pneuid.identify.basis`; the simulated chamber model in
:mod:`pneuid.identify.chamber`.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

# Imported on first use: the valve-model reader (which tune and simulate need) does not pull in the
# fit's pandas and scipy.stats.
_LAZY = {
    "FitProgress": "pneuid.identify.fit",
    "ValveFit": "pneuid.identify.fit",
    "fit_valve": "pneuid.identify.fit",
    "Parameter": "pneuid.identify.params",
    "Parameters": "pneuid.identify.params",
    "ValveCommands": "pneuid.identify.valve_model",
    "ValveMap": "pneuid.identify.valve_model",
    "ValveModel": "pneuid.identify.valve_model",
    "load_valve": "pneuid.identify.valve_model",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'pneuid.identify' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
