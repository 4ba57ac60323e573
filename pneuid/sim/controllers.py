"""Simple controllers that exercise the closed loop before the tuned cascade exists.

:class:`SimpleCascade` is a plain pneumatic servo: position PI + phase lead with acceleration
feedforward → force split (7) → one pressure PI per chamber whose output drives the supply valve
(positive) or the exhaust valve (negative), offset by a nominal cracking voltage. It has no
predictor, no inverse valve model and no jerk feedforward; the cascade of Fig. 10/11 replaces it.
Its PI and lead are those of :mod:`pneuid.control.blocks`, discretised there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from pneuid.config import PlantConfig
from pneuid.control.blocks import PI, DiscreteSS, Lead, discretize
from pneuid.sim.interface import Controller

TRAJECTORY_COLUMNS = ("x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3")


@dataclass(frozen=True)
class SimpleCascade(Controller):
    """Position PI + lead over per-chamber pressure PIs, built from :mod:`pneuid.control.blocks`.

    Position: f_ref = k_p,x · L(e_x) + k_i,x ∫e_x + M·a_ref, with the lead L of unit DC gain
    (the :class:`~pneuid.control.blocks.Lead` of centre ``lead_hz`` and pole/zero ratio
    ``lead_ratio``, times √α) discretised by plain Tustin at T_s.  Pressure: one
    :class:`~pneuid.control.blocks.PI` per chamber in its default discretisation (ZOH: the exact
    integral of the held error), its integral term clamped to the command range ±10 V (a simple
    anti-windup); the output drives the supply valve (positive) or the exhaust valve (negative).

    Parameters
    ----------
    kp_x : float
        Position proportional gain k_p,x [N/m].
    ki_x : float
        Position integral gain k_i,x [N/(m·s)].
    lead_hz : float
        Centre frequency f_c of the position lead [Hz].
    lead_ratio : float
        Pole/zero ratio α of the lead (max phase asin((α − 1)/(α + 1))); unit gain at DC.
    kp_p : float
        Pressure proportional gain k_p,P [V/Pa].
    ki_p : float
        Pressure integral gain k_i,P [V/(Pa·s)].
    u_bias_V : float
        Command offset added to the active valve (nominal cracking voltage) [V].
    feedforward : bool
        Add M·a_ref to the force command.
    """

    kp_x: float = 3000.0
    ki_x: float = 6000.0
    lead_hz: float = 4.0
    lead_ratio: float = 8.0
    kp_p: float = 1.2e-4
    ki_p: float = 1.0e-3
    u_bias_V: float = 1.5
    feedforward: bool = True

    ext_names = TRAJECTORY_COLUMNS
    log_names = ("f_ref_N", "p1_ref_Pa", "p2_ref_Pa")

    _U_MAX_V = 10.0  # the integral terms stay within the valves' command range

    def n_state(self, ts: float) -> int:
        return 4  # position integrator, lead state, two pressure integrators

    def blocks(self, ts: float) -> dict[str, DiscreteSS]:
        """The discrete blocks at sampling period ``ts`` [s]: ``lead``, ``position_integral``, ``pressure``."""
        a = float(self.lead_ratio)
        lead = Lead(self.lead_hz, math.degrees(math.asin((a - 1.0) / (a + 1.0))))
        return {
            # unit DC gain, and Tustin without prewarping (the lead's default prewarps at f_c)
            "lead": discretize(lead.tf() * math.sqrt(lead.alpha), ts, "tustin"),
            "position_integral": PI(0.0, self.ki_x).discrete(ts),
            "pressure": PI(self.kp_p, self.ki_p).discrete(ts),
        }

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        b = self.blocks(plant.timing.ts_s)
        mats = [m.ravel() for name in ("lead", "position_integral", "pressure")
                for m in (b[name].A, b[name].B, b[name].C, b[name].D)]
        m_ff = plant.geometry.mass_kg if self.feedforward else 0.0
        # the pressure integrator's state is ∫e; its term k_i ∫e is clamped, so the state is clamped at U/k_i
        x_max = self._U_MAX_V / abs(self.ki_p) if self.ki_p else math.inf
        return np.concatenate(mats + [np.array([self.kp_x, self.u_bias_V, m_ff, plant.p_set, plant.area, x_max])])

    def step_function(self, plant: PlantConfig) -> ca.Function:
        xc = ca.SX.sym("xc", 4)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", 4)
        th = ca.SX.sym("theta", 18)
        return ca.Function("simple_cascade", [xc, y, ext, th], list(self.step_expressions(xc, y, ext, th)))

    def step_expressions(self, xc: ca.SX, y: ca.SX, ext: ca.SX, th: ca.SX,
                         dither: ca.SX | float = 0.0) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Next state, valve commands and log of one step; ``dither`` [V] is added to chamber 1's
        pressure-loop output and subtracted from chamber 2's, before the split onto the valves."""
        lead, pos_int, pres = (tuple(th[4 * i + j] for j in range(4)) for i in range(3))
        kp, ub, m_ff, pset, area, x_max = ca.vertsplit(th[12:])
        ix, lead_s, ip1, ip2 = ca.vertsplit(xc)

        def ss(m: tuple[ca.SX, ...], x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
            return m[0] * x + m[1] * u, m[2] * x + m[3] * u  # one-state blocks: x' = A x + B u, y = C x + D u

        e = ext[0] - y[2]
        lead_next, lead_out = ss(lead, lead_s, e)
        ix_next, i_out = ss(pos_int, ix, e)
        f_ref = kp * lead_out + i_out + m_ff * ext[2]
        p1_ref = pset + f_ref / (2 * area)
        p2_ref = pset - f_ref / (2 * area)
        e1, e2 = p1_ref - y[0], p2_ref - y[1]
        ip1_next, v1 = ss(pres, ip1, e1)
        ip2_next, v2 = ss(pres, ip2, e2)
        v1, v2 = v1 + dither, v2 - dither
        ip1_next = ca.fmin(ca.fmax(ip1_next, -x_max), x_max)
        ip2_next = ca.fmin(ca.fmax(ip2_next, -x_max), x_max)
        u = ca.vertcat(ca.if_else(v1 > 0, ub + v1, 0.0), ca.if_else(v1 < 0, ub - v1, 0.0),
                       ca.if_else(v2 > 0, ub + v2, 0.0), ca.if_else(v2 < 0, ub - v2, 0.0))
        return ca.vertcat(ix_next, lead_next, ip1_next, ip2_next), u, ca.vertcat(f_ref, p1_ref, p2_ref)

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        return np.zeros(4)
