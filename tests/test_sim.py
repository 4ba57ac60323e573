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


def test_simple_cascade_is_the_blocks_pi_and_lead() -> None:
    """The controller's step reproduces the blocks' discrete PI and lead: f_ref, pressure references, commands."""
    import math

    from pneuid.control.blocks import PI, Lead, discretize

    cfg = PlantConfig()
    ts = cfg.timing.ts_s
    ctrl = SimpleCascade()
    step, theta = ctrl.step_function(cfg), ctrl.parameters(cfg)
    rng = np.random.default_rng(5)
    n = 400
    ext = np.column_stack([rng.normal(0.0, 1e-3, n), np.zeros(n), rng.normal(0.0, 1.0, n), np.zeros(n)])
    y = np.column_stack([cfg.p_set + rng.normal(0.0, 5e3, n), cfg.p_set + rng.normal(0.0, 5e3, n), rng.normal(0.0, 1e-3, n)])
    xc = ctrl.initial_state(cfg, y[0])
    logs, cmds = [], []
    for k in range(n):
        xn, u, lg = step(xc, y[k], ext[k], theta)
        xc = np.asarray(xn).ravel()
        cmds.append(np.asarray(u).ravel())
        logs.append(np.asarray(lg).ravel())
    logs, cmds = np.array(logs), np.array(cmds)
    # the reference blocks, built here from their definitions: a unit-DC-gain lead (Tustin) and ZOH PIs
    e_x = ext[:, 0] - y[:, 2]
    a = ctrl.lead_ratio
    lead = Lead(ctrl.lead_hz, math.degrees(math.asin((a - 1) / (a + 1))))
    assert lead.alpha == pytest.approx(a, rel=1e-12)
    lead_d = discretize(lead.tf() * math.sqrt(a), ts, "tustin")
    assert lead_d.dcgain() == pytest.approx(1.0, rel=1e-12)
    f_ref = (ctrl.kp_x * lead_d.simulate(e_x).ravel() + PI(0.0, ctrl.ki_x).discrete(ts).simulate(e_x).ravel()
             + cfg.geometry.mass_kg * ext[:, 2])
    assert_allclose(logs[:, 0], f_ref, rtol=1e-12, atol=1e-9)
    assert_allclose(logs[:, 1] - logs[:, 2], f_ref / cfg.area, rtol=1e-12)
    # chamber 1: v = PI(e_1) (no clamp reached here); supply valve when v > 0, exhaust when v < 0
    v1 = PI(ctrl.kp_p, ctrl.ki_p).discrete(ts).simulate(logs[:, 1] - y[:, 0]).ravel()
    assert np.max(np.abs(ctrl.ki_p * np.cumsum(logs[:, 1] - y[:, 0]) * ts)) < 10.0
    assert_allclose(cmds[:, 0], np.where(v1 > 0, ctrl.u_bias_V + v1, 0.0), rtol=1e-12, atol=1e-12)
    assert_allclose(cmds[:, 1], np.where(v1 < 0, ctrl.u_bias_V - v1, 0.0), rtol=1e-12, atol=1e-12)


def test_simple_cascade_clamps_the_pressure_integral_at_the_command_range() -> None:
    cfg = PlantConfig()
    ctrl = SimpleCascade()
    step, theta = ctrl.step_function(cfg), ctrl.parameters(cfg)
    xc = ctrl.initial_state(cfg, np.zeros(3))
    # chamber 1 far below its reference for long enough that k_i ∫e alone would pass 10 V many times over
    y = np.array([cfg.p_set - 1e5, cfg.p_set, 0.0])
    ext = np.zeros(4)
    for _ in range(int(50.0 / (ctrl.ki_p * 1e5 * cfg.timing.ts_s))):
        xn, u, lg = step(xc, y, ext, theta)
        xc = np.asarray(xn).ravel()
    e1 = float(np.asarray(lg).ravel()[1]) - y[0]
    v1 = float(np.asarray(u).ravel()[0]) - ctrl.u_bias_V
    assert v1 - ctrl.kp_p * e1 == pytest.approx(10.0, rel=1e-12)
