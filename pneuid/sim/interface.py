"""What the simulator needs from a controller (:class:`~pneuid.control.interface.Controller`) and the open loop.

A controller is a discrete-time system at the sample rate T_s. Each sample it reads the
measurements y = (p1_m [Pa], p2_m [Pa], x_m [m]) and its exogenous inputs ``ext`` (references,
excitation), and returns the four valve commands u = (u1_in, u1_out, u2_in, u2_out) [V] and a
vector of logged signals. It is given to the simulator as one CasADi Function, so the whole closed
loop is a single symbolic graph that ``mapaccum`` runs over all samples.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from pneuid.config import PlantConfig
from pneuid.control.interface import Controller

__all__ = ["MEASUREMENT_NAMES", "Controller", "CommandSequence"]

MEASUREMENT_NAMES = ("p1_Pa", "p2_Pa", "x_m")


class CommandSequence(Controller):
    """Open loop: the valve commands are the exogenous inputs (valve-bench runs)."""

    ext_names = ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V")

    def n_state(self, ts: float) -> int:
        return 0

    def step_function(self, plant: PlantConfig) -> ca.Function:
        xc = ca.SX.sym("xc", 0)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", 4)
        theta = ca.SX.sym("theta", 0)
        return ca.Function("open_loop", [xc, y, ext, theta], [xc, ext, ca.SX(0, 1)])

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        return np.zeros(0)
