"""Simple controllers that exercise the closed loop before the tuned cascade exists.

:class:`SimpleCascade` is a plain pneumatic servo: position PI + phase lead with acceleration
feedforward → force split (7) → one pressure PI per chamber whose output drives the supply valve
(positive) or the exhaust valve (negative), offset by a nominal cracking voltage. It has no
predictor, no inverse valve model and no jerk feedforward; the cascade of Fig. 10/11 replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from pneuid.config import PlantConfig
from pneuid.sim.interface import Controller

TRAJECTORY_COLUMNS = ("x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3")


@dataclass(frozen=True)
class SimpleCascade(Controller):
    """Position PI + lead over per-chamber pressure PIs (discretised by Tustin at T_s).

    Parameters
    ----------
    kp_x : float
        Position proportional gain [N/m].
    ki_x : float
        Position integral gain [N/(m·s)].
    lead_hz : float
        Centre frequency of the position lead [Hz].
    lead_ratio : float
        Pole/zero ratio of the lead (max phase asin((r − 1)/(r + 1))); unit gain at DC.
    kp_p : float
        Pressure proportional gain [V/Pa].
    ki_p : float
        Pressure integral gain [V/(Pa·s)].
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

    def n_state(self, ts: float) -> int:
        return 4  # position integrator, lead state, two pressure integrators

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        ts = plant.timing.ts_s
        wc = 2 * math.pi * self.lead_hz
        wz, wp = wc / math.sqrt(self.lead_ratio), wc * math.sqrt(self.lead_ratio)
        # Tustin of (1 + s/wz)/(1 + s/wp): y[k] = b0 e[k] + b1 e[k-1] - a1 y[k-1]
        c = 2.0 / ts
        den = 1 + c / wp
        b0, b1, a1 = (1 + c / wz) / den, (1 - c / wz) / den, (1 - c / wp) / den
        m_ff = plant.geometry.mass_kg if self.feedforward else 0.0
        return np.array([self.kp_x, self.ki_x * ts, b0, b1, a1, self.kp_p, self.ki_p * ts,
                         self.u_bias_V, m_ff, plant.p_set, plant.area])

    def step_function(self, plant: PlantConfig) -> ca.Function:
        xc = ca.SX.sym("xc", 4)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", 4)
        th = ca.SX.sym("theta", 11)
        kp, ki_t, b0, b1, a1, kpp, kip_t, ub, m_ff, pset, area = ca.vertsplit(th)
        ix, lead_s, ip1, ip2 = ca.vertsplit(xc)
        e = ext[0] - y[2]
        # Lead in direct form II transposed: one state.
        lead = b0 * e + lead_s
        lead_next = b1 * e - a1 * lead
        f_ref = kp * lead + ix + m_ff * ext[2]
        ix_next = ix + ki_t * e
        p1_ref = pset + f_ref / (2 * area)
        p2_ref = pset - f_ref / (2 * area)
        e1, e2 = p1_ref - y[0], p2_ref - y[1]
        # Integrators clamped to the command range (simple anti-windup).
        ip1_next = ca.fmin(ca.fmax(ip1 + kip_t * e1, -10.0), 10.0)
        ip2_next = ca.fmin(ca.fmax(ip2 + kip_t * e2, -10.0), 10.0)
        v1, v2 = kpp * e1 + ip1, kpp * e2 + ip2
        u = ca.vertcat(ca.if_else(v1 > 0, ub + v1, 0.0), ca.if_else(v1 < 0, ub - v1, 0.0),
                       ca.if_else(v2 > 0, ub + v2, 0.0), ca.if_else(v2 < 0, ub - v2, 0.0))
        return ca.Function("simple_cascade", [xc, y, ext, th],
                           [ca.vertcat(ix_next, lead_next, ip1_next, ip2_next), u,
                            ca.vertcat(f_ref, p1_ref, p2_ref)])

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        return np.zeros(4)
