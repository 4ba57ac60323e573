"""The user's trajectory: CSV samples or a TOML profile, checked before any work."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.trajectory import (
    TrajectoryWarning,
    check_trajectory,
    load_trajectory,
    scan_trajectory,
    trajectory_from_samples,
)

TS = 1e-3


def _csv(path: Path, t: np.ndarray, x: np.ndarray) -> Path:
    path.write_text("time_s,x_ref_m\n" + "".join(f"{a:.9g},{b:.12g}\n" for a, b in zip(t, x)), encoding="utf-8")
    return path


def test_sampled_reference_gets_the_profiles_derivatives() -> None:
    ref = scan_trajectory(ts=TS)
    got = trajectory_from_samples(ref.timepts, ref.position, TS)
    # Savitzky–Golay of order 5 over 21 ms: exact on each quartic piece, smoothed across the snap's steps.
    for name, rel in (("velocity", 1e-4), ("acceleration", 5e-3), ("jerk", 0.05)):
        a, b = getattr(ref, name), getattr(got, name)
        assert np.max(np.abs(a - b)) <= rel * np.max(np.abs(a)), name
    both = ref.constant_velocity_mask & got.constant_velocity_mask
    assert both.sum() >= 0.98 * ref.constant_velocity_mask.sum()


def test_csv_on_the_controller_step_loads_as_is(tmp_path: Path) -> None:
    ref = scan_trajectory(ts=TS)
    traj = load_trajectory(_csv(tmp_path / "t.csv", ref.timepts, ref.position), TS)
    assert_allclose(traj.position, ref.position, atol=1e-12)
    assert_allclose(traj.timepts, ref.timepts)


def test_csv_on_another_step_is_resampled_with_a_warning(tmp_path: Path) -> None:
    ref = scan_trajectory(ts=2e-3)
    with pytest.warns(TrajectoryWarning, match="resampled"):
        traj = load_trajectory(_csv(tmp_path / "t.csv", ref.timepts, ref.position), TS)
    assert_allclose(np.diff(traj.timepts), TS)
    assert traj.timepts[-1] == pytest.approx(ref.timepts[-1])


def test_toml_profile_is_the_scan_it_names(tmp_path: Path) -> None:
    p = tmp_path / "fast.toml"
    p.write_text("stroke_m = 0.03\nspeed_m_s = 0.2\ndwell_s = 0.1\ncycles = 2\n", encoding="utf-8")
    got = load_trajectory(p, TS)
    ref = scan_trajectory(stroke_m=0.03, speed_m_s=0.2, dwell_s=0.1, cycles=2, ts=TS)
    assert_allclose(got.position, ref.position)
    assert_allclose(got.velocity, ref.velocity)


def test_toml_moves_make_a_raster(tmp_path: Path) -> None:
    p = tmp_path / "raster.toml"
    p.write_text("start_m = -0.02\n[[moves]]\nto_m = 0.02\n[[moves]]\nto_m = 0.01\ndwell_s = 0.5\n"
                 "[[moves]]\nto_m = -0.02\nspeed_m_s = 0.05\n", encoding="utf-8")
    traj = load_trajectory(p, TS)
    for target in (0.02, 0.01, -0.02):
        assert np.any(np.abs(traj.position - target) < 1e-12)
    assert traj.position[0] == -0.02 and traj.position[-1] == pytest.approx(-0.02)
    assert np.max(np.abs(traj.velocity)) <= 0.1 + 1e-12


@pytest.mark.parametrize(("text", "key"), [
    ("stroke_m = 0.03\nspeed = 0.2\n", "speed"),
    ("[[moves]]\nspeed_m_s = 0.1\n", "moves[0].to_m"),
    ("stroke_m = -0.03\n", "stroke_m"),
])
def test_bad_toml_is_one_line(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(InputError, match=key.replace("[", r"\[").replace("]", r"\]")) as err:
        load_trajectory(p, TS)
    assert "\n" not in str(err.value)


def test_bad_csv_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "t.csv"
    p.write_text("time_s,x\n0,0\n", encoding="utf-8")
    with pytest.raises(InputError, match="x_ref_m.*missing"):
        load_trajectory(p, TS)
    _csv(p, np.array([0.0, 0.001, 0.001, 0.002]), np.zeros(4))
    with pytest.raises(InputError, match="time_s.*increase"):
        load_trajectory(p, TS)


def test_a_reference_outside_the_stroke_is_refused_with_its_time() -> None:
    traj = scan_trajectory(stroke_m=0.095, ts=TS)  # the default stroke is 0.1 m: 5 % margin each end
    with pytest.raises(InputError, match=r"x_ref_m.*t = .* s.*beyond ±45.00 mm"):
        check_trajectory(traj, PlantConfig(), "scan.toml")


def test_a_reference_the_actuator_cannot_push_is_refused() -> None:
    traj = scan_trajectory(stroke_m=0.06, speed_m_s=0.5, accel_m_s2=40.0, jerk_m_s3=4000.0, snap_m_s4=4e5, ts=TS)
    with pytest.raises(InputError, match=r"a_ref_m_s2.*needs .* N.*at most .* N"):
        check_trajectory(traj, PlantConfig(), "scan.toml")


def test_the_default_scan_passes() -> None:
    traj = scan_trajectory(ts=TS)
    assert check_trajectory(traj, PlantConfig()) is traj
