"""Closed-loop simulator mechanics: chunking, progress, inputs, the run contract of its logs."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.data import validate_frame
from pneuid.sim.controllers import SimpleCascade
from pneuid.sim.scan import run_scan
from pneuid.sim.simulator import CHUNK, simulate, simulate_commands
from pneuid.trajectory import scan_trajectory


def _commands(n: int) -> np.ndarray:
    u = np.zeros((n, 4))
    u[n // 3:, 0] = 6.0
    u[2 * n // 3:, 3] = 4.0
    return u


@pytest.mark.parametrize("n", [1, CHUNK - 1, CHUNK, CHUNK + 1, 2 * CHUNK + 17])
def test_chunking_does_not_change_the_result(n: int) -> None:
    # A run of n samples equals the first n samples of a longer run with the same inputs.
    u = _commands(3 * CHUNK)
    u[n:] = 0.0
    full = simulate_commands(u, blocked=True, noise=False).frame
    part = simulate_commands(u[:n], blocked=True, noise=False).frame
    assert len(part) == n
    assert_allclose(part["true_p1_Pa"], full["true_p1_Pa"].iloc[:n], rtol=0, atol=1e-9)


def test_progress_is_reported_per_chunk() -> None:
    calls: list[tuple[int, int]] = []
    simulate_commands(_commands(2 * CHUNK + 5), blocked=True, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(CHUNK, 2 * CHUNK + 5), (2 * CHUNK, 2 * CHUNK + 5), (2 * CHUNK + 5, 2 * CHUNK + 5)]


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="shape"):
        simulate_commands(np.zeros((10, 3)))
    u = _commands(10)
    u[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        simulate_commands(u)


def test_logs_follow_the_run_contract() -> None:
    r = simulate_commands(_commands(600), blocked=True)
    run = r.to_run()
    validate_frame(run.data, run.meta, "simulated run")
    assert run.blocked and run.meta.x_blocked_m == 0.0


def test_commands_are_clipped_to_the_valve_range() -> None:
    u = _commands(300) * 3.0 - 5.0
    r = simulate_commands(u, blocked=True)
    cols = ["u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"]
    assert r.frame[cols].to_numpy().min() >= 0.0 and r.frame[cols].to_numpy().max() <= 10.0


def test_closed_loop_scan_tracks_and_is_seeded() -> None:
    cfg = PlantConfig()
    traj = scan_trajectory(ts=cfg.timing.ts_s)
    a = run_scan(SimpleCascade(), cfg, trajectory=traj, seed=1)
    b = run_scan(SimpleCascade(), cfg, trajectory=traj, seed=1)
    assert a.metrics == b.metrics
    # The stage really moves through the 60 mm scan and comes back.
    x = a.sim.frame["true_xt_m"].to_numpy()
    assert x.max() > 0.028 and x.min() < -0.028
    assert a.metrics["max_position_error_m"] < 5e-3
    # The pressure references follow the force split (7).
    f = a.sim.frame
    assert_allclose(f["p1_ref_Pa"] - cfg.p_set, cfg.p_set - f["p2_ref_Pa"], rtol=1e-9)
    assert_allclose((f["p1_ref_Pa"] - f["p2_ref_Pa"]) * cfg.area, f["f_ref_N"], rtol=1e-9, atol=1e-9)


def test_native_simulator_leaves_the_process_floating_point_state_alone() -> None:
    # A library linked with -ffast-math would set flush-to-zero for the whole process.
    simulate_commands(_commands(300), blocked=True)
    tiny = np.nextafter(0.0, 1.0)
    assert tiny > 0.0 and tiny * 0.5 == 0.0 and np.float64(5e-324) > 0.0
    assert np.finfo(float).smallest_subnormal > 0.0
    assert float(np.array([2.2250738585072014e-308])[0] / 4.0) > 0.0
