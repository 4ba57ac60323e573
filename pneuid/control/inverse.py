"""Inverse valve models NL⁻¹: wanted mass flow and chamber pressure → the two valve commands.

The cascade needs, per chamber, a CasADi Function ``(mdot_ref [kg/s], p [Pa]) -> (u_in [V], u_out [V])``
(supply valve for ṁ > 0, exhaust valve for ṁ < 0, the other parked at its cracking voltage, so it
opens without dead time in the next sample). Two providers:

- :class:`PlantValveInverse`: the simulation plant's own ISO 6358 law (an idealisation: perfect
  knowledge of the valves; used before a fitted model exists and as a reference);
- the identified valve model of :mod:`pneuid.identify` (``pneuid fit-valve``), adapted by
  :func:`as_valve_inverse`.

Flows are isothermal-equivalent (the flow the isothermal chamber equation (5) needs for the
observed Ṗ), which is what (8) computes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca

from pneuid.config import PlantConfig
from pneuid.models.ops import CASADI
from pneuid.models.plant import valve_mass_flow


@runtime_checkable
class ValveInverse(Protocol):
    """Anything that gives the per-chamber NL⁻¹ as a CasADi Function."""

    def commands_function(self, chamber: int) -> ca.Function:
        """``(mdot, p) -> (u_in, u_out)`` for chamber 1 or 2."""
        ...


@dataclass(frozen=True)
class PlantValveInverse:
    """NL⁻¹ of the simulation plant's valves, by bisection unrolled in the CasADi graph.

    Parameters
    ----------
    plant : PlantConfig
        The plant whose valve law is inverted.
    iterations : int
        Bisection steps; the command resolution is (u_sat − u_crack)/2^iterations.
    """

    plant: PlantConfig
    iterations: int = 18

    def _flow(self, valve: int, u: Any, p: Any) -> Any:
        cfg = self.plant
        v, T, lam = cfg.valves[valve], cfg.conditions.temperature_K, cfg.timing.laminar_ratio
        n = cfg.conditions.polytropic_n
        if valve in (0, 2):
            return n * valve_mass_flow(v, u, cfg.p_supply, p, T, lam, CASADI)
        return n * valve_mass_flow(v, u, p, cfg.p_ambient, T, lam, CASADI)

    def _solve(self, valve: int, q: Any, p: Any) -> Any:
        v = self.plant.valves[valve]
        lo, hi = ca.SX(v.u_crack_V), ca.SX(v.u_sat_V)
        for _ in range(self.iterations):
            mid = 0.5 * (lo + hi)
            below = self._flow(valve, mid, p) < q
            lo = ca.if_else(below, mid, lo)
            hi = ca.if_else(below, hi, mid)
        u = 0.5 * (lo + hi)
        # Past the saturation voltage the flow no longer grows: ask for more and get 10 V.
        return ca.if_else(q >= self._flow(valve, v.u_sat_V, p), 10.0, ca.if_else(q <= 0, v.u_crack_V, u))

    def commands_function(self, chamber: int) -> ca.Function:
        if chamber not in (1, 2):
            raise ValueError("chamber must be 1 or 2")
        i_in, i_out = 2 * (chamber - 1), 2 * (chamber - 1) + 1
        mdot = ca.SX.sym("mdot")
        p = ca.SX.sym("p")
        u_in = ca.if_else(mdot > 0, self._solve(i_in, mdot, p), self.plant.valves[i_in].u_crack_V)
        u_out = ca.if_else(mdot < 0, self._solve(i_out, -mdot, p), self.plant.valves[i_out].u_crack_V)
        return ca.Function(f"nl_inv_plant_{chamber}", [mdot, p], [u_in, u_out], ["mdot", "p"], ["u_in", "u_out"])


def as_valve_inverse(model: Any) -> ValveInverse:
    """Adapt a valve model to :class:`ValveInverse` (it must offer ``commands_function(chamber)``)."""
    if isinstance(model, ValveInverse):
        return model
    raise TypeError(f"{type(model).__name__} does not provide commands_function(chamber)")
