"""What a controller gives the simulator: the contract between :mod:`pneuid.control` and :mod:`pneuid.sim`.

A controller is a discrete-time system at the sample rate T_s. Each sample it reads the
measurements y = (p1_m [Pa], p2_m [Pa], x_m [m]) and its exogenous inputs ``ext`` (references,
excitation), and returns the four valve commands u = (u1_in, u1_out, u2_in, u2_out) [V] and a
vector of logged signals. It is given to the simulator as one CasADi Function, so the whole closed
loop is a single symbolic graph that ``mapaccum`` runs over all samples.  The contract lives in the
control layer so that controllers do not import the simulator.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import casadi as ca
import numpy as np

from pneuid.config import PlantConfig

__all__ = ["Controller"]


class Controller(ABC):
    """Base class of everything the simulator can close the loop with.

    Subclasses set :attr:`ext_names` (the per-sample inputs they read, in order) and
    :attr:`log_names` (the signals they log), and implement :meth:`step_function`,
    :meth:`initial_state` and :meth:`parameters`.
    """

    ext_names: tuple[str, ...] = ()
    ext_defaults: dict[str, float] = {}  # noqa: RUF012  (read-only class constant)
    """Exogenous inputs that may be left out of a DataFrame (filled with this value)."""
    log_names: tuple[str, ...] = ()

    @property
    def n_ext(self) -> int:
        return len(self.ext_names)

    @abstractmethod
    def n_state(self, ts: float) -> int:
        """Length of the controller's state vector at sample time ``ts``."""

    @abstractmethod
    def step_function(self, plant: PlantConfig) -> ca.Function:
        """``step(xc, y[3], ext[n_ext], theta) -> (xc_next, u[4], log[n_log])``.

        ``theta`` carries the numeric parameters (gains), so one compiled simulator serves every
        controller of the same structure.
        """

    @abstractmethod
    def parameters(self, plant: PlantConfig) -> np.ndarray:
        """Numeric value of ``theta`` for :meth:`step_function`."""

    @abstractmethod
    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        """Controller state at the first sample, given the first measurement ``y0``."""

    def complete_ext(self, frame: Any, plant: PlantConfig) -> Any:
        """Add the exogenous inputs the controller derives from the given ones (default: none).

        Parameters
        ----------
        frame : pandas.DataFrame
            The exogenous inputs per sample, as given to the simulator.
        plant : PlantConfig

        Returns
        -------
        pandas.DataFrame
            ``frame`` itself or a copy with the derived columns added.
        """
        return frame

    def step_plant(self, plant: PlantConfig) -> PlantConfig:
        """The plant whose numbers :meth:`step_function` builds into the graph, when it runs on ``plant``.

        ``plant`` itself by default. A simulator whose plant parameters are run-time inputs keys its
        compiled function on this, so a controller that knows only one plant may share one function
        across many plants.
        """
        return plant

    def structure_key(self, plant: PlantConfig) -> str:
        """A string that changes whenever the compiled structure changes (names the Function)."""
        return f"{type(self).__name__}_{self.n_state(plant.timing.ts_s)}"
