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

from pneuid.identify.fit import FitProgress, ValveFit, fit_valve
from pneuid.identify.params import Parameter, Parameters
from pneuid.identify.valve_model import ValveCommands, ValveMap, ValveModel, load_valve

__all__ = [
    "FitProgress",
    "Parameter",
    "Parameters",
    "ValveCommands",
    "ValveFit",
    "ValveMap",
    "ValveModel",
    "fit_valve",
    "load_valve",
]
