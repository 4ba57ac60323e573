"""Time responses of loops with an exact delay: delay-differential step response and step figures.

:func:`step_response` integrates the loop's retarded delay-differential equations exactly on a grid
that divides every delay; :func:`step_metrics` gives overshoot, rise and settling time.

Conventions follow python-control: ``timepts`` in s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import control
import numpy as np

from pneuid.control.predictors import delay_samples
from pneuid.lti import _DELAY_TOL

if TYPE_CHECKING:  # the loop is only called here; importing it would make time and frequency import each other
    from pneuid.analysis.frequency import DelayLoop

__all__ = ["TimeResponse", "step_response", "StepMetrics", "step_metrics"]


# ====================================================================== time responses
@dataclass(frozen=True, eq=False)
class TimeResponse:
    """Response of a loop to a step.

    Attributes
    ----------
    time : numpy.ndarray
        Time points t [s].
    y : numpy.ndarray
        Plant output y(t).
    u : numpy.ndarray
        Controller output u(t) (right limits at steps).
    input : str
        Which input stepped: "r" (reference) or "d" (input disturbance).
    method : str
        How the response was computed.
    h : float
        Integration or sampling step [s].
    diverged : bool
        True if the simulation stopped early because |y| exceeded its limit (remaining samples nan).
    """

    time: np.ndarray
    y: np.ndarray
    u: np.ndarray
    input: str
    method: str
    h: float
    diverged: bool = False


def step_response(
    loop: DelayLoop,
    timepts: float | Sequence[float] | np.ndarray,
    input: str = "r",
    amplitude: float = 1.0,
    h: float | None = None,
    steps_per_delay: int = 40,
    limit: float = 1e8,
) -> TimeResponse:
    """Step response of a continuous delay loop by exact-delay simulation of its delay-differential equations.

    Method: the loop's state X = (x_C, x_P, x_M) obeys the retarded DDE

        Ẋ = A_0 X + B_r r(t) + Σ_θ G_θ [K_u X(t − θ) + D_C r(t − θ)] + B_d d(t − τ),

    with u = K_u X + D_C r.  It is integrated with classical RK4 at a fixed step h that divides every
    delay (default h = τ/``steps_per_delay``), so delayed samples and the times where the steps
    propagate through the delays (t = 0, τ, 2τ, …) fall on grid points.  Delayed values at the RK4
    half steps come from cubic Hermite interpolation of the stored history using the one-sided
    derivatives at the interval ends; each step therefore integrates a smooth piece and the global
    error is O(h⁴) (the tests check it against the closed form y(t) = y_0(t − τ) of the Sec. III Smith
    loop).  Output at requested ``timepts`` between grid points uses the same Hermite interpolation.

    Parameters
    ----------
    loop : DelayLoop
        The loop.
    timepts : float or array_like
        A final time [s] (the response is returned on the integration grid 0, h, 2h, …), or
        increasing time points [s] at which to return it (as python-control's ``timepts``).
    input : {"r", "d"}
        Step the reference r or the input disturbance d (before the delay) at t = 0.
    amplitude : float
        Step height.
    h : float, optional
        Integration step [s]; must divide every delay.
    steps_per_delay : int
        Default h = τ / steps_per_delay (used when ``h`` is None and the loop has a delay).
    limit : float
        Stop (``diverged``) once |X| exceeds this.
    """
    if input not in ("r", "d"):
        raise ValueError("input must be 'r' or 'd'")
    pts = None if np.ndim(timepts) == 0 else np.asarray(timepts, dtype=float).ravel()
    if pts is not None and (not pts.size or pts[0] < 0.0 or np.any(np.diff(pts) < 0.0)):
        raise ValueError("timepts must be non-negative and increasing")
    t_end = float(timepts) if pts is None else float(pts[-1])
    if not math.isfinite(t_end) or t_end <= 0.0:
        raise ValueError("the final time must be positive")
    parts = loop.realisation()
    Ac, Bc, Cc, Dc_ = parts["C"]
    Ap, Bp, Cp, Dp = parts["P"]
    filt = parts["M"]
    Am, Bm, Cm = filt.A, filt.B, filt.C
    if np.any(Dp):
        raise ValueError("the plant must be strictly proper")
    Dc = float(Dc_[0, 0])
    nc, npl, nm = Ac.shape[0], Ap.shape[0], Am.shape[0]
    n = nc + npl + nm
    ic, ip, im = slice(0, nc), slice(nc, nc + npl), slice(nc + npl, n)
    # e = r - Cp xp - Cm xm ; u = Cc xc + Dc e = Ku X + Dc r
    Ku = np.zeros(n)
    Ku[ic] = Cc[0]
    Ku[ip] = -Dc * Cp[0]
    Ku[im] = -Dc * Cm[0]
    A0 = np.zeros((n, n))
    A0[ic, ic] = Ac
    A0[ic, ip] = -Bc @ Cp
    A0[ic, im] = -Bc @ Cm
    A0[ip, ip] = Ap
    A0[im, im] = Am
    Br = np.zeros(n)
    Br[ic] = Bc[:, 0]
    colP = np.zeros(n)
    colP[ip] = Bp[:, 0]
    colM = np.zeros(n)
    colM[im] = Bm[:, 0]
    delays: dict[float, np.ndarray] = {}

    def add(theta: float, col: np.ndarray) -> None:
        for t in delays:
            if abs(t - theta) <= _DELAY_TOL:
                delays[t] = delays[t] + col
                return
        delays[theta] = col.copy()

    for theta, col in [(loop.tau, colP)] + [(t, g * colM) for t, g in filt.taps]:
        if theta == 0.0:
            A0 += np.outer(col, Ku)
            Br += Dc * col
        else:
            add(theta, col)
    positive = list(delays)
    if h is None:
        h = min(positive) / steps_per_delay if positive else t_end / 4000.0
    h = float(h)
    lags = {t: delay_samples(t, h, "delay") for t in positive}
    lag_tau = delay_samples(loop.tau, h, "tau") if loop.tau > 0 else 0
    n_steps = int(math.ceil(t_end / h - 1e-9))
    ra = amplitude if input == "r" else 0.0
    da = amplitude if input == "d" else 0.0
    cols = [(delays[t], lags[t]) for t in positive]

    zero = np.zeros(n)
    X = np.zeros((n_steps + 1, n))
    dXp = np.zeros((n_steps + 1, n))  # right-limit derivative at t_k
    dXm = np.zeros((n_steps + 1, n))  # left-limit derivative at t_k

    def step_fn(q: int, side: int) -> float:
        """Unit step at t = q·h/2 (half-step units); side +1 right limit, -1 left limit."""
        return 1.0 if (q > 0 or (q == 0 and side > 0)) else 0.0

    def hist(k: int, half: bool) -> np.ndarray:
        """X at t_k (half=False) or at t_k + h/2 (half=True), zero before t = 0."""
        if not half:
            return X[k] if k > 0 else zero
        if k + 1 <= 0:
            return zero
        return 0.5 * (X[k] + X[k + 1]) + (h / 8.0) * (dXp[k] - dXm[k + 1])

    def f(qt: int, side: int, x: np.ndarray, k: int, half: bool) -> np.ndarray:
        out = A0 @ x + Br * (ra * step_fn(qt, side))
        for col, m in cols:
            xd = hist(k - m, half)
            out = out + col * (Ku @ xd + Dc * ra * step_fn(qt - 2 * m, side))
        if da and lag_tau:
            out = out + colP * (da * step_fn(qt - 2 * lag_tau, side))
        elif da:
            out = out + colP * (da * step_fn(qt, side))
        return out

    diverged = False
    last = n_steps + 1  # first invalid grid index
    for k in range(n_steps):
        x = X[k]
        q = 2 * k
        k1 = f(q, +1, x, k, False)
        dXp[k] = k1
        k2 = f(q + 1, +1, x + 0.5 * h * k1, k, True)
        k3 = f(q + 1, +1, x + 0.5 * h * k2, k, True)
        k4 = f(q + 2, -1, x + h * k3, k + 1, False)
        X[k + 1] = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        dXm[k + 1] = f(q + 2, -1, X[k + 1], k + 1, False)
        if not np.all(np.abs(X[k + 1]) < limit):
            diverged = True
            last = k + 1
            break
    Cy = np.concatenate([np.zeros(nc), Cp[0], np.zeros(nm)])
    if pts is None:
        t = np.arange(n_steps + 1) * h
        Xt = X
        valid = np.arange(n_steps + 1) < last
    else:  # cubic Hermite between the grid points, with the one-sided derivatives
        t = pts
        k = np.clip(np.floor(t / h).astype(int), 0, max(n_steps - 1, 0))
        th = (t / h - k)[:, None]
        Xt = (
            (2 * th**3 - 3 * th**2 + 1) * X[k]
            + (th**3 - 2 * th**2 + th) * h * dXp[k]
            + (-2 * th**3 + 3 * th**2) * X[k + 1]
            + (th**3 - th**2) * h * dXm[k + 1]
        )
        valid = k + 1 < last
    y = Xt @ Cy
    u = Xt @ Ku + Dc * ra * (t >= 0.0)
    y[~valid] = np.nan
    u[~valid] = np.nan
    return TimeResponse(t, y, u, input, f"RK4 on the delay-differential equations, h = {h:g} s, Hermite history", h, diverged)


@dataclass(frozen=True)
class StepMetrics:
    """Figures of a step response.

    Attributes
    ----------
    final_value : float
        Exact steady-state value y(∞) (from the DC gain) [-].
    peak : float
        max y [-] (min y if the final value is negative).
    peak_time_s : float
        Time of the peak [s].
    overshoot_pct : float or None
        100·(peak − y∞)/|y∞| clipped at 0 [%]; None if y∞ = 0.
    rise_time_s : float or None
        10 %–90 % rise time [s] between the first samples at those levels (python-control's
        definition); None if y∞ = 0 or not reached.
    settling_time_s : float or None
        Time after which |y − y∞| stays within ``band`` of the reference size (|y∞|, or the peak
        deviation when y∞ = 0) [s]; None if it has not settled within the horizon.
    """

    final_value: float
    peak: float
    peak_time_s: float
    overshoot_pct: float | None
    rise_time_s: float | None
    settling_time_s: float | None


def step_metrics(resp: TimeResponse, final_value: float, band: float = 0.02) -> StepMetrics:
    """Overshoot, rise and settling time of ``resp`` towards the exact ``final_value``.

    For y∞ ≠ 0 these are python-control's ``step_info`` figures with y∞ as its final output: rise
    time between the first samples at or beyond 10 % and 90 % of y∞, settling time at the sample
    after the last one outside ``band``·|y∞|.  ``step_info`` takes a zero final value for "not
    given" (and normalises by the last sample), so for a disturbance response that returns to
    y∞ = 0 the settling band here is ``band`` times the largest deviation |y − y∞|.
    """
    t, y = resp.time, resp.y
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    yf = float(final_value)
    sign = 1.0 if yf >= 0.0 else -1.0
    # the signed peak (step_info reports max |y|)
    i_pk = int(np.argmax(sign * y)) if yf != 0.0 else int(np.argmax(np.abs(y)))
    peak, t_pk = float(y[i_pk]), float(t[i_pk])
    over = rise = settle = None
    if yf != 0.0:
        if np.any(y / yf >= 0.9):  # step_info needs both rise levels reached
            info = control.step_info(y, t, yfinal=yf, SettlingTimeThreshold=band)
            over, rise, settle = info["Overshoot"], info["RiseTime"], info["SettlingTime"]
            settle = settle if math.isfinite(settle) else None
        else:  # never within 10 % of y∞: no overshoot, no rise, not settled
            over = 0.0
    elif len(t):
        dev = np.abs(y)
        ref = float(np.max(dev, initial=0.0))
        if ref > 0.0:
            outside = np.nonzero(dev > band * ref)[0]
            if not outside.size:
                settle = float(t[0])
            elif outside[-1] < len(t) - 1:
                settle = float(t[outside[-1] + 1])
    if resp.diverged:
        settle = None
    return StepMetrics(yf, peak, t_pk, over, rise, settle)
