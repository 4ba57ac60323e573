"""Loops with an exact delay and their frequency-domain figures: responses, margins, bandwidths.

Objects
-------
:class:`DelayLoop`
    u = C(r − y − M u), y = P e^{−τs}(u + d): controller C, plant P with input delay τ (d enters
    before the delay), dead-time compensator M (:mod:`pneuid.control.predictors`).  Gives L, y/r,
    y/d, u/r, u/d, S, the characteristic quasi-polynomial Δ, and a :class:`DiscreteDelayLoop` at a
    controller rate.
:class:`DiscreteDelayLoop`
    The sampled loop at the controller rate, with its closed-loop state space.

Functions
---------
:func:`frequency_response`, :func:`margins`, :func:`phase_crossover_bandwidth` and :func:`bandwidth`.

Conventions follow python-control: ``omega`` in rad/s, phase in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import control
import numpy as np
import scipy.optimize

from pneuid.analysis.time import TimeResponse
from pneuid.control.blocks import Block, DiscreteSS, delay_line, discretize, series, ss_matrices
from pneuid.control.predictors import DelayCompensator, DiscreteCompensator, NoPredictor, delay_samples
from pneuid.lti import DelayTF, FrequencyFunction, QuasiPolynomial, _default_range, _tf_polys, as_frequency_function, compensator_correction
from pneuid.margins import Margins

__all__ = [
    "DelayLoop",
    "DiscreteDelayLoop",
    "FrequencyResponse",
    "frequency_response",
    "Margins",
    "margins",
    "phase_crossover_bandwidth",
    "bandwidth",
]


# ====================================================================== loops
def _compensator_parts(comp: DelayCompensator) -> tuple[QuasiPolynomial, QuasiPolynomial]:
    M = compensator_correction(comp)
    if not M.den.is_polynomial:
        raise ValueError("the compensator's filter denominator must be delay-free")
    return M.num, M.den


@dataclass(frozen=True, eq=False)
class DelayLoop:
    """Delay loop u = C(r − y − M u), y = P e^{−τs}(u + d).

    Parameters
    ----------
    C : Block or control.TransferFunction
        Feedback controller C(s), continuous.
    P : control.TransferFunction
        Delay-free plant P(s), continuous and strictly proper.
    tau : float
        Plant input delay τ [s]; the input disturbance d enters before it.
    compensator : DelayCompensator
        Dead-time compensator with correction M(s) (default: none).

    Notes
    -----
    With C = n_C/d_C, P = n_P/d_P and M = n_M/d_M (n_M a quasi-polynomial), the closed-loop maps share
    the characteristic quasi-polynomial of the realisation

        Δ = d_C d_P d_M + n_C n_P d_M e^{−τs} + n_C d_P n_M,

    and y/r = n_C n_P d_M e^{−τs}/Δ, y/d = n_P e^{−τs}(d_C d_M + n_C n_M)/Δ, u/r = n_C d_P d_M/Δ,
    u/d = −n_C n_P d_M e^{−τs}/Δ, S = 1/(1 + L) = d_C d_P d_M/Δ.  For P = 1/s, C = k_p + k_i/s and the
    modified Smith predictor these are docs/design.md §7's closed forms.
    """

    C: Block | control.TransferFunction
    P: control.TransferFunction
    tau: float
    compensator: DelayCompensator = field(default_factory=NoPredictor)

    def __post_init__(self) -> None:
        tau = float(self.tau)
        if not math.isfinite(tau) or tau < 0.0:
            raise ValueError(f"tau must be a non-negative delay in seconds, got {self.tau!r}")
        object.__setattr__(self, "tau", tau)
        if not isinstance(self.compensator, DelayCompensator):
            raise ValueError("compensator must be a DelayCompensator")
        nP, dP = self._plant
        if len(nP) >= len(dP):
            raise ValueError("the plant P must be strictly proper")
        self._controller  # validates C

    # -------------------------------------------------------------- parts
    @cached_property
    def _controller(self) -> tuple[np.ndarray, np.ndarray]:
        sys = self.C.tf() if isinstance(self.C, Block) else self.C
        if not isinstance(sys, control.TransferFunction) or sys.isdtime(strict=True):
            raise ValueError("C must be a Block or a continuous python-control TransferFunction")
        num, den = _tf_polys(sys)
        if len(num) > len(den):
            raise ValueError("the controller C must be proper")
        return num, den

    @cached_property
    def _plant(self) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(self.P, control.TransferFunction) or self.P.isdtime(strict=True):
            raise ValueError("P must be a continuous python-control TransferFunction")
        return _tf_polys(self.P)

    @cached_property
    def _parts(self) -> dict[str, QuasiPolynomial]:
        nC, dC = (QuasiPolynomial.poly(p) for p in self._controller)
        nP, dP = (QuasiPolynomial.poly(p) for p in self._plant)
        nM, dM = _compensator_parts(self.compensator)
        e = QuasiPolynomial.poly([1.0], self.tau)
        return {"nC": nC, "dC": dC, "nP": nP, "dP": dP, "nM": nM, "dM": dM, "e": e}

    @cached_property
    def characteristic(self) -> QuasiPolynomial:
        """Δ(s) = d_C d_P d_M + n_C n_P d_M e^{−τs} + n_C d_P n_M."""
        p = self._parts
        return p["dC"] * p["dP"] * p["dM"] + p["nC"] * p["nP"] * p["dM"] * p["e"] + p["nC"] * p["dP"] * p["nM"]

    def _over_delta(self, num: QuasiPolynomial) -> DelayTF:
        return DelayTF(num, self.characteristic)

    def loop_gain(self) -> DelayTF:
        """L(s) = C(s)(P(s)e^{−τs} + M(s))."""
        p = self._parts
        return DelayTF(
            p["nC"] * (p["nP"] * p["dM"] * p["e"] + p["dP"] * p["nM"]), p["dC"] * p["dP"] * p["dM"]
        )

    def y_r(self) -> DelayTF:
        """Reference to output y/r."""
        p = self._parts
        return self._over_delta(p["nC"] * p["nP"] * p["dM"] * p["e"])

    def y_d(self) -> DelayTF:
        """Input disturbance (before the delay) to output y/d."""
        p = self._parts
        return self._over_delta(p["nP"] * p["e"] * (p["dC"] * p["dM"] + p["nC"] * p["nM"]))

    def u_r(self) -> DelayTF:
        """Reference to controller output u/r."""
        p = self._parts
        return self._over_delta(p["nC"] * p["dP"] * p["dM"])

    def u_d(self) -> DelayTF:
        """Input disturbance to controller output u/d."""
        p = self._parts
        return self._over_delta(-(p["nC"] * p["nP"] * p["dM"] * p["e"]))

    def sensitivity(self) -> DelayTF:
        """S = 1/(1 + L)."""
        p = self._parts
        return self._over_delta(p["dC"] * p["dP"] * p["dM"])

    def maps(self) -> dict[str, DelayTF]:
        """All input–output maps: ``{"y/r", "y/d", "u/r", "u/d"}``."""
        return {"y/r": self.y_r(), "y/d": self.y_d(), "u/r": self.u_r(), "u/d": self.u_d()}

    def rational_axis_poles(self) -> list[complex]:
        """Roots of d_C d_P d_M on the imaginary axis (the Nyquist contour is indented around them)."""
        p = self._parts
        den = (p["dC"] * p["dP"] * p["dM"]).principal()
        if len(den) < 2:
            return []
        roots = np.roots(den)
        scale = max(1.0, float(np.max(np.abs(roots))))
        axis = [complex(0.0, float(np.imag(r))) for r in roots if abs(np.real(r)) <= 1e-9 * scale]
        uniq: list[complex] = []
        for r in axis:
            if all(abs(r - q) > 1e-9 * scale for q in uniq):
                uniq.append(r)
        return sorted(uniq, key=lambda z: z.imag)

    # -------------------------------------------------------------- realisation for simulation
    def realisation(self) -> dict[str, Any]:
        """State-space pieces of the loop for :func:`step_response`.

        Returns a dict with continuous (A, B, C, D) of C and P, and the compensator's
        :class:`~pneuid.control.predictors.TappedFilter`.
        """
        sysC = self.C.tf() if isinstance(self.C, Block) else self.C
        return {"C": ss_matrices(sysC), "P": ss_matrices(self.P), "M": self.compensator.continuous_filter()}

    # -------------------------------------------------------------- discrete
    def discrete(self, ts: float, method: str | None = None) -> DiscreteDelayLoop:
        """The same loop with a discrete controller and compensator at sampling period ``ts`` [s].

        The plant is its exact ZOH equivalent with the delay as N = τ/T_s samples (exact when
        the controller output is held); C is discretised with its block's default method (or
        ``method``; a plain transfer function defaults to ZOH); the compensator by its own
        :meth:`~pneuid.control.predictors.DelayCompensator.discrete`.
        """
        Cd = self.C.discrete(ts, method) if isinstance(self.C, Block) else discretize(self.C, ts, method or "zoh")
        Pd = discretize(self.P, ts, "zoh")
        return DiscreteDelayLoop(Cd, Pd, delay_samples(self.tau, ts, "tau"), self.compensator.discrete(ts))


@dataclass(frozen=True, eq=False)
class DiscreteDelayLoop:
    """Sampled loop u[k] = C_d(r[k] − y[k] − w[k]), y = P_d z^{−N}(u + d), w = M_d u.

    Parameters
    ----------
    C : DiscreteSS
        Discrete controller C_d.
    P : DiscreteSS
        Delay-free discrete plant P_d (strictly proper), e.g. the ZOH equivalent of P.
    n_delay : int
        Plant input delay N [samples]; d enters before it.
    compensator : DiscreteCompensator
        Discrete dead-time compensator (correction w[k] from its state).
    """

    C: DiscreteSS
    P: DiscreteSS
    n_delay: int
    compensator: DiscreteCompensator

    def __post_init__(self) -> None:
        ts = self.C.ts
        for name, part in (("P", self.P), ("compensator", self.compensator)):
            if not math.isclose(part.ts, ts, rel_tol=1e-12):
                raise ValueError(f"{name} is sampled at {part.ts} s, the controller at {ts} s")
        if not self.P.strictly_proper:
            raise ValueError("the discrete plant must be strictly proper")
        if int(self.n_delay) != self.n_delay or self.n_delay < 0:
            raise ValueError("n_delay must be a non-negative integer")
        object.__setattr__(self, "n_delay", int(self.n_delay))

    @property
    def ts(self) -> float:
        """Sampling period T_s [s]."""
        return self.C.ts

    @cached_property
    def plant(self) -> DiscreteSS:
        """P_d z^{−N} as one system (delay line, then P_d)."""
        return series(delay_line(self.n_delay, self.ts), self.P)

    @cached_property
    def closed_loop(self) -> DiscreteSS:
        """Closed loop with inputs (r, d) and outputs (y, u, w); states (x_C, x_P, x_M)."""
        c, p, m = self.C, self.plant, self.compensator.ss()
        nc, npl, nm = c.n_states, p.n_states, m.n_states
        Dc = c.D[0, 0]
        Ac, Bc, Cc = c.A, c.B, c.C
        Ap, Bp, Cp = p.A, p.B, p.C
        Am, Bm, Cm = m.A, m.B, m.C
        A = np.block(
            [
                [Ac, -Bc @ Cp, -Bc @ Cm],
                [Bp @ Cc, Ap - Dc * Bp @ Cp, -Dc * Bp @ Cm],
                [Bm @ Cc, -Dc * Bm @ Cp, Am - Dc * Bm @ Cm],
            ]
        )
        B = np.block([[Bc, np.zeros((nc, 1))], [Dc * Bp, Bp], [Dc * Bm, np.zeros((nm, 1))]])
        C = np.block(
            [
                [np.zeros((1, nc)), Cp, np.zeros((1, nm))],
                [Cc, -Dc * Cp, -Dc * Cm],
                [np.zeros((1, nc)), np.zeros((1, npl)), Cm],
            ]
        )
        D = np.array([[0.0, 0.0], [Dc, 0.0], [0.0, 0.0]])
        return DiscreteSS(A, B, C, D, self.ts)

    def loop_gain(self) -> FrequencyFunction:
        """L(z) = C_d(z)(P_d(z) z^{−N} + M_d(z))."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay
        return FrequencyFunction(lambda z: C(z) * (P(z) * z ** (-N) + M(z)), self.ts, _default_range(self.ts))

    def loop_gain_tf(self) -> control.TransferFunction:
        """L(z) as a python-control transfer function (for cross-checks)."""
        zN = control.tf([1.0], [1.0] + [0.0] * self.n_delay, self.ts)
        return self.C.tf() * (self.P.tf() * zN + self.compensator.ss().tf())

    def y_r(self) -> FrequencyFunction:
        """y/r = C P z^{−N} / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz = C(z), P(z) * z ** (-N)
            return c * pz / (1.0 + c * (pz + M(z)))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def y_d(self) -> FrequencyFunction:
        """y/d = P z^{−N}(1 + C M) / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz, mz = C(z), P(z) * z ** (-N), M(z)
            return pz * (1.0 + c * mz) / (1.0 + c * (pz + mz))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def u_r(self) -> FrequencyFunction:
        """u/r = C / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay
        return FrequencyFunction(
            lambda z: C(z) / (1.0 + C(z) * (P(z) * z ** (-N) + M(z))), self.ts, _default_range(self.ts)
        )

    def u_d(self) -> FrequencyFunction:
        """u/d = −C P z^{−N} / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz = C(z), P(z) * z ** (-N)
            return -c * pz / (1.0 + c * (pz + M(z)))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def step_response(self, timepts: float, input: str = "r", amplitude: float = 1.0) -> TimeResponse:
        """Response to a step of ``input`` ("r" or "d") at t = 0 up to the final time ``timepts`` [s], at the controller rate."""
        n = int(round(float(timepts) / self.ts)) + 1
        cols = {"r": 0, "d": 1}
        if input not in cols:
            raise ValueError("input must be 'r' or 'd'")
        uin = np.zeros((n, 2))
        uin[:, cols[input]] = amplitude
        out = self.closed_loop.simulate(uin)
        t = np.arange(n) * self.ts
        return TimeResponse(t, out[:, 0], out[:, 1], input, f"discrete loop at ts = {self.ts:g} s", self.ts)


# ====================================================================== frequency response
@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """Frequency response on a grid.

    Attributes
    ----------
    omega : numpy.ndarray
        Frequencies ω [rad/s].
    response : numpy.ndarray
        Complex response H(jω) or H(e^{jωT_s}).
    magnitude : numpy.ndarray
        |H| [-].
    phase_deg : numpy.ndarray
        Phase [deg], unwrapped along ``omega`` from the principal value at ``omega[0]``.
    """

    omega: np.ndarray
    response: np.ndarray
    magnitude: np.ndarray
    phase_deg: np.ndarray

    @property
    def magnitude_db(self) -> np.ndarray:
        """20 log10 |H| [dB]."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(self.magnitude)

    @property
    def frequency_hz(self) -> np.ndarray:
        """ω/2π [Hz]."""
        return self.omega / (2.0 * math.pi)


def frequency_response(sys: Any, omega: Any) -> FrequencyResponse:
    """Frequency response of ``sys`` at ``omega`` [rad/s] with the exact delay.

    Parameters
    ----------
    sys : DelayTF, FrequencyFunction, control.LTI, DiscreteSS, Block, ...
        Anything :func:`as_frequency_function` accepts.
    omega : array_like
        Increasing frequencies [rad/s]; they must be dense enough that the phase changes by less than
        180° between neighbours, or the unwrapping is wrong.
    """
    H = as_frequency_function(sys)
    w = np.asarray(omega, dtype=float).ravel()
    if w.size and (np.any(w < 0) or np.any(np.diff(w) <= 0)):
        raise ValueError("omega must be non-negative and strictly increasing")
    r = H.at_omega(w)
    return FrequencyResponse(w, r, np.abs(r), np.degrees(np.unwrap(np.angle(r))))


def _scan(
    H: FrequencyFunction,
    omega_limits: tuple[float, float] | None,
    n_per_decade: int = 100,
    max_phase_step: float = 0.15,
    max_log_step: float = 0.06,
    max_points: int = 400_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense log grid, refined until neighbours differ by < ``max_phase_step`` rad and < ``max_log_step`` in ln|H|."""
    lo, hi = omega_limits or H.omega_limits or _default_range(H.dt)
    if H.dt is not None:
        hi = min(hi, math.pi / H.dt)
    if not 0.0 < lo < hi:
        raise ValueError(f"omega_limits must satisfy 0 < low < high, got {(lo, hi)}")
    n = max(16, int(math.ceil(n_per_decade * math.log10(hi / lo))) + 1)
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    r = H.at_omega(w)
    for _ in range(30):
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = r[1:] / r[:-1]
            bad = (np.abs(np.angle(ratio)) > max_phase_step) | (np.abs(np.log(np.abs(ratio))) > max_log_step)
        bad |= ~np.isfinite(ratio)
        bad &= w[1:] / w[:-1] > 1.0 + 1e-9
        if not bad.any() or len(w) > max_points:
            break
        wm = np.sqrt(w[:-1][bad] * w[1:][bad])
        rm = H.at_omega(wm)
        order = np.argsort(np.concatenate([w, wm]), kind="stable")
        w = np.concatenate([w, wm])[order]
        r = np.concatenate([r, rm])[order]
    return w, r


# ====================================================================== margins
# Margins (one type for the design and the measured loop, docs/design.md §8) is pneuid.margins.Margins.


def _loop_function(loop: Any) -> FrequencyFunction:
    if isinstance(loop, (DelayLoop, DiscreteDelayLoop)):
        return as_frequency_function(loop.loop_gain())
    return as_frequency_function(loop)


def margins(
    loop: Any, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> Margins:
    """Gain, phase and stability margins of a loop gain, with the exact delay.

    Every crossing is located on a dense logarithmic grid (refined where the response changes quickly),
    then refined with ``scipy.optimize.brentq`` on the exact function: phase crossovers as zeros of
    Im L/|L| where Re L < 0, gain crossovers as zeros of ln|L|.  The reported margins follow the one
    definition of docs/design.md §8 (:meth:`pneuid.margins.Margins.from_crossings`, shared with the
    measured loop): PM the smallest in magnitude, GM the gain-increase margin above that gain
    crossover; all crossings are kept in the ``all_*`` fields.

    Parameters
    ----------
    loop : DelayLoop, DiscreteDelayLoop, DelayTF, FrequencyFunction, control.LTI, ...
        Loop gain L (a loop object gives its :meth:`loop_gain`).  Discrete loops are scanned up to
        the Nyquist frequency π/T_s.
    omega_limits : (float, float), optional
        Range [rad/s] to search (default: from the system's poles, zeros and delays).
    n_per_decade : int
        Initial grid density.
    """
    H = _loop_function(loop)
    w, r = _scan(H, omega_limits, n_per_decade)

    def at(x: float) -> complex:
        return complex(H.at_omega(np.array([x]))[0])

    def im_over_abs(x: float) -> float:
        c = at(x)
        return c.imag / abs(c)

    def log_abs(x: float) -> float:
        return math.log(abs(at(x)))

    # phase crossovers: Im L / |L| = 0 with Re L < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.imag(r) / np.abs(r)
    wpc: list[float] = []
    for i in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) <= 0)[0]:
        if not (np.isfinite(g[i]) and np.isfinite(g[i + 1])):
            continue
        if g[i] == 0.0:
            x = w[i]
        elif g[i + 1] == 0.0:
            continue
        else:
            x = scipy.optimize.brentq(im_over_abs, w[i], w[i + 1], xtol=1e-14, rtol=1e-13)
        if at(x).real < 0.0:
            wpc.append(float(x))
    wpc_arr = np.unique(np.array(wpc))
    gms = np.array([1.0 / abs(at(x)) for x in wpc_arr])

    with np.errstate(divide="ignore"):
        lm = np.log(np.abs(r))
    wgc: list[float] = []
    for i in np.nonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) <= 0)[0]:
        if not (np.isfinite(lm[i]) and np.isfinite(lm[i + 1])) or lm[i + 1] == 0.0:
            continue
        x = w[i] if lm[i] == 0.0 else scipy.optimize.brentq(log_abs, w[i], w[i + 1], xtol=1e-14, rtol=1e-13)
        wgc.append(float(x))
    wgc_arr = np.unique(np.array(wgc))
    pms = np.array([np.remainder(math.degrees(np.angle(at(x))), 360.0) - 180.0 for x in wgc_arr])

    dist = np.abs(1.0 + r)
    k = int(np.argmin(dist))
    a, b = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    if b > a:
        res = scipy.optimize.minimize_scalar(lambda v: abs(1.0 + at(v)), bounds=(a, b), method="bounded")
        wms, sm = (float(res.x), float(res.fun)) if res.fun < dist[k] else (float(w[k]), float(dist[k]))
    else:
        wms, sm = float(w[k]), float(dist[k])

    gms_db = [20.0 * math.log10(g) if g > 0 and math.isfinite(g) else math.inf for g in gms]  # as before, to the bit
    return Margins.from_crossings(wpc_arr / (2.0 * math.pi), gms_db, wgc_arr / (2.0 * math.pi), pms, stability_margin=sm,
                                  stability_margin_hz=wms / (2.0 * math.pi), source="design",
                                  omega_limits=(float(w[0]), float(w[-1])))


# ====================================================================== bandwidths
def _dcgain(sys: Any, H: FrequencyFunction) -> float:
    if isinstance(sys, DelayTF):
        return sys.dcgain()
    if isinstance(sys, (control.TransferFunction, control.StateSpace)):
        return float(np.real(control.dcgain(sys)))
    if isinstance(sys, DiscreteSS):
        return sys.dcgain()
    return float(np.real(H.dcgain()))


def phase_crossover_bandwidth(
    sys: Any, phase_deg: float = -90.0, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> float:
    """First frequency [rad/s] where the unwrapped phase of ``sys`` crosses ``phase_deg`` (the −90° bandwidth).

    The phase is unwrapped along a refined grid starting from the principal value at the lowest
    frequency, then the crossing is refined with brentq.  Returns nan if the phase does not cross
    within the range.
    """
    H = as_frequency_function(sys)
    w, r = _scan(H, omega_limits, n_per_decade)
    ph = np.unwrap(np.angle(r)) - math.radians(phase_deg)
    idx = np.nonzero(np.sign(ph[:-1]) * np.sign(ph[1:]) <= 0)[0]
    if not idx.size:
        return math.nan
    i = int(idx[0])
    if ph[i] == 0.0:
        return float(w[i])
    base, r0 = ph[i], r[i]

    def f(v: float) -> float:
        return float(base + np.angle(H.at_omega(np.array([v]))[0] / r0))

    return float(scipy.optimize.brentq(f, w[i], w[i + 1], xtol=1e-14, rtol=1e-13))


def bandwidth(
    sys: Any, dbdrop: float = -3.0, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> float:
    """First frequency [rad/s] where |H| falls ``dbdrop`` dB below the DC gain |H(0)| (the −3 dB bandwidth).

    Works for continuous systems with exact delays and for discrete systems (scanned up to π/T_s).
    Returns nan if the gain never drops that far within the range.

    Raises
    ------
    ValueError
        If the DC gain is zero or infinite.
    """
    if dbdrop >= 0.0:
        raise ValueError("dbdrop must be negative")
    H = as_frequency_function(sys)
    dc = abs(_dcgain(sys, H))
    if not math.isfinite(dc) or dc == 0.0:
        raise ValueError(f"bandwidth needs a finite non-zero DC gain, got {dc}")
    w, r = _scan(H, omega_limits, n_per_decade)
    with np.errstate(divide="ignore"):
        f = 20.0 * np.log10(np.abs(r) / dc) - dbdrop
    below = np.nonzero(f < 0.0)[0]
    if not below.size:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(w[0])
    return float(
        scipy.optimize.brentq(
            lambda v: 20.0 * math.log10(abs(H.at_omega(np.array([v]))[0]) / dc) - dbdrop, w[i - 1], w[i], xtol=1e-14, rtol=1e-13
        )
    )


