"""Scan trajectory for the validation runs (docs/design.md §10.1): snap-limited back-and-forth moves with dwells.

Each point-to-point move has a piecewise-constant snap (4th-order profile). It is built exactly, as the
step of the move distance filtered by four moving averages of widths ``T1 >= T2 >= T3 >= T4``
(Biagiotti & Melchiorri's FIR construction)::

    x = D · H * b(T1) * b(T2) * b(T3) * b(T4),      b(T) = box of width T and area 1

with ``T1 = D/V``, ``T2 = V/A``, ``T3 = A/J``, ``T4 = J/S``. When the widths satisfy
``T3 >= T4``, ``T2 >= T3 + T4`` and ``T1 >= T2 + T3 + T4`` the snap pulses never overlap, so the peak
velocity, acceleration, jerk and snap are exactly V, A, J and S and the move has a constant-velocity part
of length ``T1 - (T2 + T3 + T4)``. When a limit cannot be reached (jerk before acceleration, acceleration
before velocity, or a stroke too short for the speed) the next-higher limit is lowered until the
conditions hold, so the limits are always respected and the move always ends exactly at its target
with zero velocity, acceleration and jerk.

The profile is evaluated analytically: the acceleration phase as a sum of truncated powers, the
constant-velocity phase as a straight line, and the deceleration phase by the profile's point symmetry
``x(t) = D − x(T − t)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from pneuid.config import PlantConfig

__all__ = ["SnapProfile", "Trajectory", "TrajectoryWarning", "scan_trajectory", "snap_profile",
           "trajectory_from_samples", "moves_trajectory", "load_trajectory", "check_trajectory"]


def _positive(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _accel_widths(v: float, a: float, j: float, s: float) -> tuple[float, float, float]:
    """Widths (T2, T3, T4) that reach velocity ``v`` within limits a, j, s with T3 >= T4, T2 >= T3 + T4."""
    j1 = min(j, math.sqrt(a * s))  # jerk reachable before the acceleration limit?
    a1 = a
    if v / a < a / j1 + j1 / s:  # acceleration not reachable before the velocity
        # keep the jerk limit: v/a1 = a1/j + j/s  ->  a1^2 + (j^2/s) a1 - v j = 0 (stable root)
        q = j * j / s
        a1 = 2.0 * v * j / (q + math.sqrt(q * q + 4.0 * v * j))
        if a1 * s >= j * j:
            j1 = j
        else:  # neither acceleration nor jerk reachable: T2 = 2 T3, T3 = T4 = sqrt(a1/s)
            a1 = (v * math.sqrt(s) / 2.0) ** (2.0 / 3.0)
            j1 = math.sqrt(a1 * s)
    return v / a1, a1 / j1, j1 / s


@dataclass(frozen=True)
class SnapProfile:
    """One snap-limited rest-to-rest move from 0 to ``distance_m`` (> 0).

    Attributes
    ----------
    distance_m : float
        Move length D, m.
    widths_s : tuple of float
        Filter widths (T1, T2, T3, T4), s.
    peak_velocity_m_s, peak_accel_m_s2, peak_jerk_m_s3, peak_snap_m_s4 : float
        The values the profile reaches (never above the limits it was built with).
    """

    distance_m: float
    widths_s: tuple[float, float, float, float]
    peak_velocity_m_s: float
    peak_accel_m_s2: float
    peak_jerk_m_s3: float
    peak_snap_m_s4: float

    @property
    def accel_time_s(self) -> float:
        """Duration of the acceleration (and of the deceleration) phase, s."""
        _, t2, t3, t4 = self.widths_s
        return t2 + t3 + t4

    @property
    def duration_s(self) -> float:
        """Total move time, s."""
        return self.widths_s[0] + self.accel_time_s

    @property
    def cruise_time_s(self) -> float:
        """Duration of the constant-velocity phase, s (0 when the speed limit is not reached)."""
        return self.widths_s[0] - self.accel_time_s

    def _accel_phase(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        _, t2, t3, t4 = self.widths_s
        h = self.peak_snap_m_s4
        x, v, a, j, s = (np.zeros_like(t) for _ in range(5))
        for tau, sign in ((0.0, 1.0), (t3, -1.0), (t2, -1.0), (t2 + t3, 1.0)):
            for start, edge in ((tau, 1.0), (tau + t4, -1.0)):
                d = np.maximum(t - start, 0.0)
                c = sign * edge * h
                s += c * (t >= start)
                j += c * d
                a += c * d * d / 2.0
                v += c * d**3 / 6.0
                x += c * d**4 / 24.0
        return x, v, a, j, s

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, ...]:
        """Position, velocity, acceleration, jerk, snap and a cruise flag at times ``t`` (s from move start).

        Returns
        -------
        x, v, a, j, s : ndarray
            m, m/s, m/s², m/s³, m/s⁴. Before the move everything is 0; after it x = D and the rest 0.
        cruise : ndarray of bool
            True in the constant-velocity phase (there v equals the peak velocity and a = j = s = 0
            exactly).
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        ta, total = self.accel_time_s, self.duration_s
        vp, dist = self.peak_velocity_m_s, self.distance_m
        x, v, a, j, s = (np.zeros_like(t) for _ in range(5))
        x[t >= total] = dist
        acc = (t > 0) & (t < ta)
        cruise = (t >= ta) & (t <= total - ta)
        dec = (t > total - ta) & (t < total)
        if acc.any():
            for out, val in zip((x, v, a, j, s), self._accel_phase(t[acc])):
                out[acc] = val
        x[cruise] = vp * (t[cruise] - ta / 2.0)
        v[cruise] = vp
        if dec.any():
            xm, vm, am, jm, sm = self._accel_phase(total - t[dec])
            x[dec], v[dec], a[dec], j[dec], s[dec] = dist - xm, vm, -am, jm, -sm
        return x, v, a, j, s, cruise


def snap_profile(distance_m: float, speed_m_s: float, accel_m_s2: float, jerk_m_s3: float,
                 snap_m_s4: float) -> SnapProfile:
    """Build a snap-limited rest-to-rest move.

    Parameters
    ----------
    distance_m : float
        Move length, m (> 0).
    speed_m_s, accel_m_s2, jerk_m_s3, snap_m_s4 : float
        Limits on |v| (m/s), |a| (m/s²), |j| (m/s³) and |s| (m/s⁴); all > 0.

    Returns
    -------
    SnapProfile
        The move; the speed is lowered when the distance is too short to reach it (and acceleration
        or jerk when they cannot be reached), so all limits hold.

    Raises
    ------
    ValueError
        For a non-positive or non-finite argument.
    """
    dist = _positive("distance_m", distance_m)
    vmax = _positive("speed_m_s", speed_m_s)
    amax = _positive("accel_m_s2", accel_m_s2)
    jmax = _positive("jerk_m_s3", jerk_m_s3)
    smax = _positive("snap_m_s4", snap_m_s4)

    def accel_time(v: float) -> float:
        return sum(_accel_widths(v, amax, jmax, smax))

    v = vmax
    if dist / v < accel_time(v):  # too short to reach the speed: largest v with D/v >= accel_time(v)
        lo, hi = 0.0, vmax
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if dist / mid >= accel_time(mid):
                lo = mid
            else:
                hi = mid
        v = lo
    t2, t3, t4 = _accel_widths(v, amax, jmax, smax)
    t1 = max(dist / v, t2 + t3 + t4)
    a = v / t2
    j = a / t3
    s = j / t4
    return SnapProfile(dist, (t1, t2, t3, t4), v, a, j, s)


@dataclass(frozen=True)
class _Move:
    t0: float
    x0: float
    direction: float
    profile: SnapProfile
    scan: bool


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled reference trajectory (SI units).

    Attributes
    ----------
    timepts : ndarray
        Sample times, s, uniform step from 0.
    position, velocity, acceleration, jerk : ndarray
        Reference x (m), v (m/s), a (m/s²), j (m/s³) at ``timepts``.
    constant_velocity_mask : ndarray of bool
        True where |v| equals the scan speed (within 1e-9 relative) and a = 0: the constant-velocity
        phases of the moves that reach the scan speed (for RMS metrics).
    snap : ndarray or None
        Reference snap, m/s⁴ (piecewise constant).
    speed_m_s : float
        The scan speed asked for, m/s.
    moves : tuple
        The move schedule, so that :meth:`evaluate` can sample the same trajectory anywhere.
    """

    timepts: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    constant_velocity_mask: np.ndarray
    snap: np.ndarray | None = None
    speed_m_s: float = float("nan")
    moves: tuple[_Move, ...] = field(default=(), repr=False)
    end_time_s: float = float("nan")
    start_m: float = 0.0

    @property
    def duration(self) -> float:
        """Time from the first to the last sample, s."""
        return float(self.timepts[-1] - self.timepts[0])

    def to_frame(self) -> pd.DataFrame:
        """The reference as a table: ``time_s, x_ref_m, v_ref_m_s, a_ref_m_s2, j_ref_m_s3``."""
        return pd.DataFrame(
            {
                "time_s": self.timepts,
                "x_ref_m": self.position,
                "v_ref_m_s": self.velocity,
                "a_ref_m_s2": self.acceleration,
                "j_ref_m_s3": self.jerk,
            }
        )

    def evaluate(self, t: np.ndarray | float) -> tuple[np.ndarray, ...]:
        """Sample the trajectory at arbitrary times ``t`` (s).

        Returns
        -------
        x, v, a, j, s : ndarray
            Position (m), velocity (m/s), acceleration (m/s²), jerk (m/s³), snap (m/s⁴).
        cruise : ndarray of bool
            The constant-velocity mask at ``t``.
        """
        return _evaluate(self.moves, self.start_m, np.atleast_1d(np.asarray(t, dtype=float)), self.speed_m_s)


def _evaluate(moves: tuple[_Move, ...], start: float, t: np.ndarray, speed: float) -> tuple[np.ndarray, ...]:
    x = np.full_like(t, start)
    v, a, j, s = (np.zeros_like(t) for _ in range(4))
    mask = np.zeros(t.shape, dtype=bool)
    for m in moves:
        end = m.t0 + m.profile.duration_s
        x[t >= end] = m.x0 + m.direction * m.profile.distance_m
        inside = (t > m.t0) & (t < end)
        if not inside.any():
            continue
        xm, vm, am, jm, sm, cm = m.profile.evaluate(t[inside] - m.t0)
        x[inside] = m.x0 + m.direction * xm
        v[inside], a[inside], j[inside], s[inside] = (m.direction * q for q in (vm, am, jm, sm))
        if abs(m.profile.peak_velocity_m_s - speed) <= 1e-9 * speed:
            mask[inside] = cm
    return x, v, a, j, s, mask


def scan_trajectory(
    stroke_m: float = 0.06,
    speed_m_s: float = 0.10,
    accel_m_s2: float = 1.5,
    jerk_m_s3: float = 60.0,
    snap_m_s4: float = 3000.0,
    dwell_s: float = 0.2,
    cycles: int = 1,
    ts: float = 1e-3,
    start_m: float | None = None,
) -> Trajectory:
    """Back-and-forth scan: dwell, (−L/2 → +L/2, dwell, +L/2 → −L/2, dwell) × ``cycles``.

    Parameters
    ----------
    stroke_m : float
        Scan length L, m; the scan runs between −L/2 and +L/2.
    speed_m_s, accel_m_s2, jerk_m_s3, snap_m_s4 : float
        Limits on |v|, |a|, |j|, |s| (SI). The scan speed is reached in the middle of each move when
        the stroke allows; otherwise the peak speed is lowered.
    dwell_s : float
        Rest time at the start and after every move, s (>= 0).
    cycles : int
        Number of back-and-forth cycles (>= 1).
    ts : float
        Sampling step, s.
    start_m : float or None
        Where the stage starts, m. ``None`` starts at −L/2; otherwise the trajectory dwells at
        ``start_m`` and then makes a positioning move (same limits) to −L/2 before the scan.

    Returns
    -------
    Trajectory
        Sampled at ``k·ts`` from 0 up to the first sample at or after the end of the last dwell.

    Raises
    ------
    ValueError
        For a non-positive limit, stroke or step, a negative dwell, ``cycles < 1`` or a non-finite
        ``start_m``.
    """
    from pneuid import checks  # the API refuses what the command line refuses
    for _n, _v in (("stroke_m", stroke_m), ("speed_m_s", speed_m_s), ("accel_m_s2", accel_m_s2), ("jerk_m_s3", jerk_m_s3), ("snap_m_s4", snap_m_s4), ("dwell_s", dwell_s), ("ts", ts), ("start_m", start_m)):
        checks.finite(_v, _n)
    stroke = _positive("stroke_m", stroke_m)
    speed = _positive("speed_m_s", speed_m_s)
    limits = (speed, _positive("accel_m_s2", accel_m_s2), _positive("jerk_m_s3", jerk_m_s3),
              _positive("snap_m_s4", snap_m_s4))
    step = _positive("ts", ts)
    dwell = float(dwell_s)
    if not (math.isfinite(dwell) and dwell >= 0):
        raise ValueError(f"dwell_s must be a finite number >= 0, got {dwell_s!r}")
    if isinstance(cycles, bool) or int(cycles) != cycles or cycles < 1:
        raise ValueError(f"cycles must be an integer >= 1, got {cycles!r}")
    lo, hi = -stroke / 2.0, stroke / 2.0
    x0 = lo if start_m is None else float(start_m)
    if not math.isfinite(x0):
        raise ValueError(f"start_m must be finite, got {start_m!r}")

    scan = snap_profile(stroke, *limits)
    moves: list[_Move] = []
    t = dwell
    if x0 != lo:
        approach = snap_profile(abs(lo - x0), *limits)
        moves.append(_Move(t, x0, math.copysign(1.0, lo - x0), approach, scan=False))
        t += approach.duration_s + dwell
    for _ in range(int(cycles)):
        for start, direction in ((lo, 1.0), (hi, -1.0)):
            moves.append(_Move(t, start, direction, scan, scan=True))
            t += scan.duration_s + dwell
    n = int(math.ceil(t / step))
    timepts = np.arange(n + 1, dtype=float) * step
    x, v, a, j, s, mask = _evaluate(tuple(moves), x0, timepts, speed)
    arrays = [x, v, a, j, s, mask, timepts]
    for arr in arrays:
        arr.setflags(write=False)
    return Trajectory(timepts, x, v, a, j, mask, snap=s, speed_m_s=speed, moves=tuple(moves),
                      end_time_s=t, start_m=x0)


# ====================================================================== the user's trajectory
DERIVATIVE_WINDOW_S = 0.021
"""Window of the Savitzky–Golay differentiator of a sampled reference [s] (docs/design.md §10.4)."""
DERIVATIVE_ORDER = 5
"""Polynomial order of that differentiator (exact for a snap-limited profile's quartic pieces)."""
STROKE_MARGIN = 0.05
"""Part of the stroke kept free at each end: the reference stays within ±(½ − margin)·stroke."""


class TrajectoryWarning(UserWarning):
    """A trajectory was changed to be usable (resampled onto the controller's step)."""


def trajectory_from_samples(timepts: np.ndarray, position: np.ndarray, ts: float) -> Trajectory:
    """A reference given as samples, on the controller's step T_s, with its derivatives.

    Velocity, acceleration, jerk and snap are the derivatives of a Savitzky–Golay fit (order
    :data:`DERIVATIVE_ORDER`, window :data:`DERIVATIVE_WINDOW_S`, zero phase, the ends fitted by a
    polynomial of the same order) — a smoothing differentiator with no delay, so the feedforward and
    the learned table see the reference's own timing.

    Parameters
    ----------
    timepts : array_like
        Sample times [s], increasing; resampled (linear) onto k·ts when not already on it.
    position : array_like
        x_ref [m].
    ts : float
        T_s [s].
    """
    from scipy.signal import savgol_filter

    step = _positive("ts", ts)
    t = np.asarray(timepts, dtype=float)
    x = np.asarray(position, dtype=float)
    if t.ndim != 1 or t.shape != x.shape or t.size < 2:
        raise ValueError("timepts and position must be 1-D arrays of the same length (at least 2)")
    t = t - t[0]
    n = int(round(t[-1] / step))
    grid = np.arange(n + 1, dtype=float) * step
    if t.size != grid.size or np.max(np.abs(t - grid)) > 1e-6 * step:
        x = np.interp(grid, t, x)
    window = max(DERIVATIVE_ORDER + 2, int(round(DERIVATIVE_WINDOW_S / step)) | 1)
    if grid.size < window:
        raise ValueError(f"a sampled trajectory needs at least {window} samples ({window * step:g} s)")
    d = [savgol_filter(x, window, DERIVATIVE_ORDER, deriv=k, delta=step, mode="interp") for k in range(1, 5)]
    v, a, j, s = d
    vmax = float(np.max(np.abs(v)))
    mask = (np.abs(np.abs(v) - vmax) <= 1e-3 * vmax) & (np.abs(a) <= 1e-3 * max(float(np.max(np.abs(a))), 1e-12)) \
        if vmax > 0 else np.zeros(grid.shape, dtype=bool)
    arrays = [grid, x, v, a, j, s, mask]
    for arr in arrays:
        arr.setflags(write=False)
    return Trajectory(grid, x, v, a, j, mask, snap=s, speed_m_s=vmax, moves=(), end_time_s=float(grid[-1]),
                      start_m=float(x[0]))


def moves_trajectory(moves: list[dict[str, float]], *, start_m: float, speed_m_s: float, accel_m_s2: float,
                     jerk_m_s3: float, snap_m_s4: float, dwell_s: float, ts: float) -> Trajectory:
    """A sequence of snap-limited point-to-point moves (a raster, a step-and-settle sequence).

    Parameters
    ----------
    moves : list of dict
        Each ``{"to_m": x}`` with optional own ``speed_m_s``, ``accel_m_s2``, ``jerk_m_s3``,
        ``snap_m_s4`` and ``dwell_s`` (the rest after it); the defaults are the keyword arguments.
    start_m : float
        Where the stage rests at t = 0 [m].
    speed_m_s, accel_m_s2, jerk_m_s3, snap_m_s4, dwell_s, ts
        Default limits, the rest before the first move and after each one, and the step (SI).
    """
    step = _positive("ts", ts)
    x = float(start_m)
    t = float(dwell_s)
    built: list[_Move] = []
    for m in moves:
        target = float(m["to_m"])
        limits = [_positive(k, m.get(k, dflt)) for k, dflt in (("speed_m_s", speed_m_s), ("accel_m_s2", accel_m_s2),
                                                              ("jerk_m_s3", jerk_m_s3), ("snap_m_s4", snap_m_s4))]
        rest = float(m.get("dwell_s", dwell_s))
        if target != x:
            prof = snap_profile(abs(target - x), *limits)
            built.append(_Move(t, x, math.copysign(1.0, target - x), prof, scan=True))
            t += prof.duration_s
        t += rest
        x = target
    n = int(math.ceil(t / step))
    timepts = np.arange(n + 1, dtype=float) * step
    speed = max((mv.profile.peak_velocity_m_s for mv in built), default=float(speed_m_s))
    xs, v, a, j, s, mask = _evaluate(tuple(built), float(start_m), timepts, speed)
    for arr in (xs, v, a, j, s, mask, timepts):
        arr.setflags(write=False)
    return Trajectory(timepts, xs, v, a, j, mask, snap=s, speed_m_s=speed, moves=tuple(built), end_time_s=t,
                      start_m=float(start_m))


_PROFILE_KEYS = {"stroke_m", "speed_m_s", "accel_m_s2", "jerk_m_s3", "snap_m_s4", "dwell_s", "cycles", "start_m",
                 "moves"}
_MOVE_KEYS = {"to_m", "speed_m_s", "accel_m_s2", "jerk_m_s3", "snap_m_s4", "dwell_s"}


def load_trajectory(path: str | Path, ts: float) -> Trajectory:
    """Read the user's trajectory: a CSV ``time_s, x_ref_m`` or a TOML of the snap-limited profile.

    The TOML takes the keys of :func:`scan_trajectory` (``stroke_m``, ``speed_m_s``, ``accel_m_s2``,
    ``jerk_m_s3``, ``snap_m_s4``, ``dwell_s``, ``cycles``, ``start_m``), or a list ``[[moves]]`` of
    ``to_m`` with optional limits and ``dwell_s`` of their own (a raster, a step-and-settle sequence;
    then ``start_m`` is where the stage rests first, default 0).  A CSV whose step is not ``ts`` is
    resampled onto it with a :class:`TrajectoryWarning`.

    Raises
    ------
    InputError
        One line naming the file, the key or column and the problem.
    """
    import warnings

    from pneuid.errors import InputError
    from pneuid.io import read_toml

    p = Path(path)
    if not p.is_file():
        raise InputError(p, None, "file not found")
    if p.suffix.lower() == ".toml":
        data = read_toml(p)
        unknown = sorted(set(data) - _PROFILE_KEYS)
        if unknown:
            raise InputError(p, unknown[0], f"not a trajectory key (one of {', '.join(sorted(_PROFILE_KEYS))})")
        try:
            if "moves" in data:
                moves = data["moves"]
                if not isinstance(moves, list) or not moves or not all(isinstance(m, dict) for m in moves):
                    raise InputError(p, "moves", "must be a list of tables ([[moves]] with to_m)")
                for i, m in enumerate(moves):
                    bad = sorted(set(m) - _MOVE_KEYS)
                    if bad or "to_m" not in m:
                        key = f"moves[{i}].{bad[0] if bad else 'to_m'}"
                        raise InputError(p, key, "not a move key" if bad else "missing: the move's target [m]")
                kw = {k: float(data.get(k, dflt)) for k, dflt in (("speed_m_s", 0.10), ("accel_m_s2", 1.5),
                                                                   ("jerk_m_s3", 60.0), ("snap_m_s4", 3000.0),
                                                                   ("dwell_s", 0.2))}
                return moves_trajectory(moves, start_m=float(data.get("start_m", 0.0)), ts=ts, **kw)
            return scan_trajectory(ts=ts, **{k: v for k, v in data.items() if k != "moves"})
        except (TypeError, ValueError) as exc:
            raise InputError(p, None, str(exc)) from None
    if p.suffix.lower() != ".csv":
        raise InputError(p, None, "a trajectory is a .csv (time_s, x_ref_m) or a .toml profile")
    try:
        frame = pd.read_csv(p)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        raise InputError(p, None, f"cannot be read as CSV ({exc})") from None
    for col in ("time_s", "x_ref_m"):
        if col not in frame.columns:
            raise InputError(p, col, f"missing column (found: {', '.join(map(str, frame.columns))})")
    t = pd.to_numeric(frame["time_s"], errors="coerce").to_numpy(dtype=float)
    x = pd.to_numeric(frame["x_ref_m"], errors="coerce").to_numpy(dtype=float)
    for col, arr in (("time_s", t), ("x_ref_m", x)):
        bad = np.nonzero(~np.isfinite(arr))[0]
        if bad.size:
            raise InputError(p, col, f"row {int(bad[0]) + 2}: not a finite number")
    dt = np.diff(t)
    if t.size < 2 or np.any(dt <= 0):
        row = int(np.nonzero(dt <= 0)[0][0]) + 3 if t.size >= 2 else 2
        raise InputError(p, "time_s", f"must increase (row {row})")
    if np.max(np.abs(dt - ts)) > 1e-6 * ts:
        warnings.warn(f"{p}: time step {np.median(dt):g} s resampled onto the controller's {ts:g} s",
                      TrajectoryWarning, stacklevel=2)
    try:
        return trajectory_from_samples(t, x, ts)
    except ValueError as exc:
        raise InputError(p, "x_ref_m", str(exc)) from None


def check_trajectory(traj: Trajectory, plant: PlantConfig, source: str | Path = "trajectory") -> Trajectory:
    """Refuse a reference the stage cannot follow; return it unchanged.

    Inside the stroke with :data:`STROKE_MARGIN` at each end, finite derivatives, and the force it
    needs, M·a + c·v (+ F_c·sign v when the plant has seal friction), within what the actuator can
    give: (P_s − P_a)·A_1 towards +x and (P_s − P_a)·A_2 towards −x, one chamber at supply and the
    other at ambient.

    Raises
    ------
    InputError
        One line naming the source, the time and the limit.
    """
    from pneuid.errors import InputError

    g = plant.geometry
    limit = (0.5 - STROKE_MARGIN) * g.stroke_m
    for name, arr in (("x_ref_m", traj.position), ("v_ref_m_s", traj.velocity), ("a_ref_m_s2", traj.acceleration),
                      ("j_ref_m_s3", traj.jerk)):
        bad = np.nonzero(~np.isfinite(arr))[0]
        if bad.size:
            raise InputError(source, name, f"not finite at t = {traj.timepts[bad[0]]:.4f} s")
    out = np.nonzero(np.abs(traj.position) > limit)[0]
    if out.size:
        k = int(out[0])
        raise InputError(source, "x_ref_m", f"at t = {traj.timepts[k]:.4f} s the reference is "
                         f"{traj.position[k] * 1e3:.2f} mm, beyond ±{limit * 1e3:.2f} mm (the stroke "
                         f"{g.stroke_m * 1e3:.1f} mm less {STROKE_MARGIN:.0%} at each end)")
    # Signed force the reference asks for; chamber 1 pushes towards +x on A1, chamber 2 towards −x on A2.
    fc = plant.friction.coulomb_N if plant.friction.enabled else 0.0
    need = g.mass_kg * traj.acceleration + plant.structure.viscous_N_s_m * traj.velocity + fc * np.sign(traj.velocity)
    a1, a2 = plant.areas
    dp = plant.p_supply - plant.p_ambient
    avail = np.where(need >= 0.0, dp * a1, dp * a2)
    over = np.nonzero(np.abs(need) > avail)[0]
    if over.size:
        k = int(over[np.argmax(np.abs(need[over]) - avail[over])])
        raise InputError(source, "a_ref_m_s2", f"at t = {traj.timepts[k]:.4f} s it needs {abs(need[k]):.1f} N "
                         f"(M·a + friction), the actuator gives at most {avail[k]:.1f} N ((P_s − P_a)·A)")
    return traj
