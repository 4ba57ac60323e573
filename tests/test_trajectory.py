"""Tests of the snap-limited scan trajectory (docs/design.md §10.1)."""

from __future__ import annotations

import numpy as np
import pytest

from pneuid.trajectory import Trajectory, scan_trajectory, snap_profile

RTOL = 1e-9  # limits hold to rounding

# (stroke, speed, accel, jerk, snap): the paper's scan, plus cases where a limit cannot be reached
CASES = {
    "default": (0.06, 0.10, 1.5, 60.0, 3000.0),
    "jerk-unreachable": (0.06, 0.10, 1.5, 500.0, 3000.0),  # J^2 > A S: jerk limit lowered
    "accel-unreachable": (0.06, 0.02, 1.5, 60.0, 3000.0),  # V/A < A/J + J/S: acceleration lowered
    "accel-and-jerk-unreachable": (0.06, 0.001, 1.5, 60.0, 3000.0),
    "short-stroke": (0.004, 0.10, 1.5, 60.0, 3000.0),  # speed lowered
    "very-short-stroke": (1e-6, 0.10, 1.5, 60.0, 3000.0),
    "fast": (0.08, 0.5, 20.0, 2000.0, 2e5),
}


def make(case: str, ts: float = 1e-3, **kw: float) -> Trajectory:
    stroke, v, a, j, s = CASES[case]
    return scan_trajectory(stroke_m=stroke, speed_m_s=v, accel_m_s2=a, jerk_m_s3=j, snap_m_s4=s, ts=ts, **kw)


@pytest.mark.parametrize("case", CASES)
def test_limits_respected(case: str) -> None:
    stroke, v, a, j, s = CASES[case]
    ts = 1e-4
    tr = make(case, ts=ts)
    assert np.max(np.abs(tr.velocity)) <= v * (1 + RTOL)
    assert np.max(np.abs(tr.acceleration)) <= a * (1 + RTOL)
    assert np.max(np.abs(tr.jerk)) <= j * (1 + RTOL)
    assert tr.snap is not None
    assert np.max(np.abs(tr.snap)) <= s * (1 + RTOL)
    # jerk is piecewise linear with slopes in {-S, 0, S}: every difference quotient is an average slope
    assert np.max(np.abs(np.diff(tr.jerk))) / ts <= s * (1 + RTOL) + 1e-9 * j / ts
    assert np.all(np.abs(tr.position) <= stroke / 2 * (1 + RTOL))


@pytest.mark.parametrize("case", ["default", "jerk-unreachable", "short-stroke", "fast"])
def test_numerical_derivatives_match(case: str) -> None:
    """np.gradient of each signal matches the next derivative to the central-difference error bound.

    For a function whose third derivative is bounded by M, the central difference errs by at most
    h²/6·M (Taylor with integral remainder; it needs only f''' bounded, which holds here: x''' = j,
    v''' = s). Jerk is only Lipschitz (slope <= S), so for a' = j the error is at most S·h/2.
    At the array ends np.gradient is one-sided, but the trajectory is at rest there.
    """
    _, v, a, j, s = CASES[case]
    ts = 1e-3
    tr = make(case, ts=ts)
    jmax, smax = np.max(np.abs(tr.jerk)), np.max(np.abs(tr.snap))
    assert np.max(np.abs(np.gradient(tr.position, ts) - tr.velocity)) <= ts**2 / 6 * jmax * (1 + 1e-6) + 1e-12
    assert np.max(np.abs(np.gradient(tr.velocity, ts) - tr.acceleration)) <= ts**2 / 6 * smax * (1 + 1e-6) + 1e-9
    assert np.max(np.abs(np.gradient(tr.acceleration, ts) - tr.jerk)) <= ts / 2 * smax * (1 + 1e-6) + 1e-6
    # and the position is the integral of the velocity (trapezoid rule, error <= L·h²/12·max|a'|)
    x_int = tr.position[0] + np.concatenate([[0.0], np.cumsum((tr.velocity[1:] + tr.velocity[:-1]) / 2 * ts)])
    assert np.max(np.abs(x_int - tr.position)) <= tr.duration * ts**2 / 12 * jmax + 1e-12


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("cycles", [1, 3])
def test_ends_and_turning_points(case: str, cycles: int) -> None:
    stroke, *_ = CASES[case]
    tr = make(case, cycles=cycles, dwell_s=0.1)
    assert tr.timepts[0] == 0.0
    assert tr.position[0] == -stroke / 2
    assert tr.position[-1] == -stroke / 2  # exactly, not approximately
    for q in (tr.velocity, tr.acceleration, tr.jerk, tr.snap):
        assert q[0] == 0.0 and q[-1] == 0.0
    # each move ends exactly at its target; check in the dwell that follows it
    ends = [m.t0 + m.profile.duration_s for m in tr.moves]
    x, vel, acc, jer, _, _ = tr.evaluate(np.array(ends) + 0.05)
    targets = np.tile([stroke / 2, -stroke / 2], cycles)
    np.testing.assert_array_equal(x, targets)
    assert np.all(vel == 0) and np.all(acc == 0) and np.all(jer == 0)
    assert len(tr.moves) == 2 * cycles
    assert tr.duration >= tr.end_time_s and tr.duration < tr.end_time_s + 1e-3 + 1e-12


def test_continuity_at_the_end_of_a_move() -> None:
    """Approaching the end the profile converges to the target like (T - t)^4 (no jump)."""
    prof = snap_profile(0.06, 0.1, 1.5, 60.0, 3000.0)
    eps = np.array([1e-3, 1e-4, 1e-5])
    x, v, a, j, s, _ = prof.evaluate(prof.duration_s - eps)
    assert np.all(np.abs(x - 0.06) <= 3000.0 * eps**4 / 24 * (1 + 1e-6) + 1e-15)
    assert np.all(np.abs(j) <= 3000.0 * eps * (1 + 1e-6) + 1e-12)


def test_constant_velocity_part() -> None:
    tr = make("default")
    m = tr.constant_velocity_mask
    assert m.dtype == bool and m.any()
    np.testing.assert_allclose(np.abs(tr.velocity[m]), 0.10, rtol=1e-9, atol=0)
    assert np.all(tr.acceleration[m] == 0) and np.all(tr.jerk[m] == 0)
    # both directions, in the middle of the stroke
    assert (tr.velocity[m] > 0).any() and (tr.velocity[m] < 0).any()
    assert np.min(np.abs(tr.position[m])) < 1e-3
    # cruise lasts T1 - (T2 + T3 + T4) = 0.6 - (0.0667 + 0.025 + 0.02) s per move
    prof = tr.moves[0].profile
    assert prof.cruise_time_s == pytest.approx(0.6 - (0.1 / 1.5 + 1.5 / 60 + 60 / 3000))
    assert abs(m.sum() * 1e-3 - 2 * prof.cruise_time_s) <= 2 * 1e-3
    # outside the mask the speed is below the scan speed or the stage accelerates
    off = ~m
    assert np.all((np.abs(tr.velocity[off]) < 0.10 * (1 - 1e-9)) | (tr.acceleration[off] != 0))


def test_short_stroke_lowers_speed_and_keeps_end_point() -> None:
    stroke = 0.004
    tr = make("short-stroke")
    prof = tr.moves[0].profile
    assert prof.peak_velocity_m_s < 0.10
    assert prof.cruise_time_s >= 0 and prof.cruise_time_s < 1e-9
    assert np.max(np.abs(tr.velocity)) == pytest.approx(prof.peak_velocity_m_s, rel=1e-3)
    assert not tr.constant_velocity_mask.any()
    assert np.max(tr.position) == stroke / 2 and tr.position[-1] == -stroke / 2
    # the lowered speed is the largest for which the move still fits: a little more does not
    longer = snap_profile(stroke, prof.peak_velocity_m_s * (1 + 1e-6), 1.5, 60.0, 3000.0)
    assert longer.peak_velocity_m_s == pytest.approx(prof.peak_velocity_m_s, rel=1e-12)


def test_start_position_adds_a_positioning_move() -> None:
    tr = scan_trajectory(start_m=0.0, dwell_s=0.1)
    assert tr.position[0] == 0.0 and tr.position[-1] == -0.03
    assert len(tr.moves) == 3
    first = tr.moves[0]
    x, *_ = tr.evaluate(first.t0 + first.profile.duration_s + 0.01)
    assert x[0] == -0.03
    assert np.max(np.abs(tr.velocity)) <= 0.10 * (1 + RTOL)


def test_to_frame_and_duration() -> None:
    tr = scan_trajectory(ts=2e-3)
    df = tr.to_frame()
    assert list(df.columns) == ["time_s", "x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3"]
    assert len(df) == tr.timepts.size
    np.testing.assert_array_equal(df["j_ref_m_s3"].to_numpy(), tr.jerk)
    np.testing.assert_allclose(np.diff(tr.timepts), 2e-3, rtol=1e-12)
    assert tr.duration == pytest.approx(tr.timepts[-1])
    # default: dwell + 2 (move + dwell), move = T1 + T2 + T3 + T4
    move = 0.6 + 0.1 / 1.5 + 1.5 / 60 + 60 / 3000
    assert tr.end_time_s == pytest.approx(0.2 + 2 * (move + 0.2))
    with pytest.raises(ValueError):
        tr.position[0] = 1.0  # read-only


def test_evaluate_matches_samples() -> None:
    tr = scan_trajectory()
    x, v, a, j, s, m = tr.evaluate(tr.timepts)
    for got, want in ((x, tr.position), (v, tr.velocity), (a, tr.acceleration), (j, tr.jerk), (m, tr.constant_velocity_mask)):
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"stroke_m": 0.0}, "stroke_m"),
        ({"stroke_m": -0.06}, "stroke_m"),
        ({"speed_m_s": 0.0}, "speed_m_s"),
        ({"accel_m_s2": -1.0}, "accel_m_s2"),
        ({"jerk_m_s3": 0.0}, "jerk_m_s3"),
        ({"snap_m_s4": float("nan")}, "snap_m_s4"),
        ({"snap_m_s4": float("inf")}, "snap_m_s4"),
        ({"ts": 0.0}, "ts"),
        ({"dwell_s": -0.1}, "dwell_s"),
        ({"cycles": 0}, "cycles"),
        ({"cycles": 1.5}, "cycles"),
        ({"start_m": float("nan")}, "start_m"),
        ({"speed_m_s": "fast"}, "speed_m_s"),
    ],
)
def test_bad_arguments(kwargs: dict, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        scan_trajectory(**kwargs)


def test_bad_profile_distance() -> None:
    with pytest.raises(ValueError, match="distance_m"):
        snap_profile(0.0, 0.1, 1.5, 60.0, 3000.0)
