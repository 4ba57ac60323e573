"""Physics of the simulation plant (docs/design.md §4) and the simulator's mechanics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.models.ops import CASADI, NUMPY, PYTHON
from pneuid.models.plant import build_plant, plant_rhs, true_valve_flow
from pneuid.sim.bench import bench_plant, step_01_commands
from pneuid.sim.simulator import delay_split, simulate_commands

CFG = PlantConfig()
QUIET = CFG.with_changes(sensors={"pressure_noise_Pa": 0.0, "pressure_bias_Pa": (0.0, 0.0)})


def test_closed_valves_hold_pressure() -> None:
    r = simulate_commands(np.zeros((500, 4)), QUIET, blocked=True, p0_Pa=(350e3, 250e3), noise=False)
    assert_allclose(r.frame["true_p1_Pa"], 350e3, rtol=1e-12)
    assert_allclose(r.frame["true_p2_Pa"], 250e3, rtol=1e-12)


def test_supply_fills_to_supply_and_exhaust_vents_to_ambient_never_beyond() -> None:
    u = np.zeros((1500, 4))
    u[:, 0] = 10.0  # chamber 1 supply fully open
    u[:, 3] = 10.0  # chamber 2 exhaust fully open
    r = simulate_commands(u, QUIET, blocked=True, p0_Pa=(CFG.p_ambient, CFG.p_supply), noise=False)
    p1, p2 = r.frame["true_p1_Pa"].to_numpy(), r.frame["true_p2_Pa"].to_numpy()
    assert p1[-1] == pytest.approx(CFG.p_supply, rel=1e-4)
    assert p2[-1] == pytest.approx(CFG.p_ambient, rel=1e-4)
    # Never beyond, not even by an integration overshoot.
    assert p1.max() <= CFG.p_supply * (1 + 1e-9)
    assert p2.min() >= CFG.p_ambient * (1 - 1e-9)
    assert np.all(np.diff(p1) >= -1e-6) and np.all(np.diff(p2) <= 1e-6)


def test_no_flow_below_cracking_and_monotone_in_command() -> None:
    u = np.linspace(0.0, 10.0, 201)
    for valve in range(4):
        v = CFG.valves[valve]
        q = np.abs(true_valve_flow(CFG, valve, u, 3.0e5))
        assert np.all(q[u <= v.u_crack_V] == 0.0)
        assert np.all(np.diff(q) >= 0.0)
        assert q[-1] > 0


def test_force_and_volume_rate_signs_match_eqs_5_and_6() -> None:
    model = build_plant(QUIET.with_changes(structure={"mode_enabled": False}))
    x = model.initial_state(320e3, 300e3, 0.0)
    x[3] = 0.05  # moving in +x
    dx = np.array(plant_rhs(model.cfg, x, [0.0] * 4, NUMPY), dtype=float)
    g, n = model.cfg.geometry, model.cfg.conditions.polytropic_n
    V1, V2 = g.volumes(0.0)
    A = g.area_m2
    # (6): f = (P1 − P2)A − friction = M ẍ
    assert dx[3] == pytest.approx(((320e3 - 300e3) * A - model.cfg.structure.viscous_N_s_m * 0.05) / g.mass_kg)
    # (5) with closed valves: Ṗ1 = −n P1 V̇1 / V1 with V̇1 = +A v (chamber 1 grows with x).
    assert dx[0] == pytest.approx(-n * 320e3 * A * 0.05 / V1)
    assert dx[1] == pytest.approx(+n * 300e3 * A * 0.05 / V2)
    assert dx[0] < 0 < dx[1]


def test_backends_agree() -> None:
    rng = np.random.default_rng(1)
    model = build_plant(CFG)
    for _ in range(5):
        x = model.initial_state(*rng.uniform(1.1e5, 4.9e5, 2), rng.uniform(-0.04, 0.04))
        x[3], x[5] = rng.normal(0, 0.1, 2)
        x[6:10] = rng.uniform(0, 10, 4)
        u = list(rng.uniform(0, 10, 4))
        d_np = np.array(plant_rhs(CFG, x, u, NUMPY), dtype=float)
        d_py = np.array(plant_rhs(CFG, list(x), u, PYTHON), dtype=float)
        d_ca = np.array(model.rhs(x, u)).ravel()
        assert_allclose(d_py, d_np, rtol=1e-12, atol=1e-9)
        assert_allclose(d_ca, d_np, rtol=1e-12, atol=1e-9)
    assert CASADI.name == "casadi"


def test_step_response_shows_configured_delay() -> None:
    cfg = bench_plant(QUIET)
    ts = cfg.timing.ts_s
    r = simulate_commands(step_01_commands(), cfg, blocked=True, p0_Pa=(cfg.p_set,) * 2, noise=False)
    t, p = r.frame["time_s"].to_numpy(), r.frame["p1_Pa"].to_numpy()
    t_step = 0.05
    # Dead time read off the log: extrapolate the early rise (a line through 15–25 ms after the
    # step) back to the initial pressure. For a delay τ_d followed by a lag τ_l the ramp's
    # asymptote crosses the start at τ_d + τ_l (+ the sensor lag).
    w = (t > t_step + 0.015) & (t < t_step + 0.025)
    slope, icpt = np.polyfit(t[w], p[w], 1)
    t0 = (p[0] - icpt) / slope
    expected = cfg.timing.valve_delay_s + cfg.valves[0].lag_s + cfg.sensors.pressure_lag_s
    assert abs((t0 - t_step) - expected) < 1e-3
    # And the log is flat before the delay has passed.
    assert np.ptp(p[(t > t_step) & (t < t_step + cfg.timing.valve_delay_s - ts)]) < 1e-6


def test_delay_is_resolved_to_a_substep() -> None:
    cfg = CFG.with_changes(timing={"valve_delay_s": 0.0083})
    assert delay_split(cfg) == (8, 3)


@pytest.mark.parametrize("x0", [0.0, 0.02])
def test_air_spring_resonance_matches_linearisation(x0: float) -> None:
    cfg = QUIET.with_changes(structure={"mode_enabled": False, "viscous_N_s_m": 0.0})
    n = 4000
    # Valves closed; a 2 kPa imbalance at x0 starts a small oscillation about the equilibrium.
    r = simulate_commands(np.zeros((n, 4)), cfg, p0_Pa=(cfg.p_set + 2000.0, cfg.p_set), x0_m=x0, noise=False)
    t, x = r.frame["time_s"].to_numpy(), r.frame["true_xp_m"].to_numpy()
    xc = x - x.mean()
    up = np.where((xc[:-1] < 0) & (xc[1:] >= 0))[0]
    # Sub-sample zero crossings by linear interpolation, frequency from the mean period.
    tz = t[up] - xc[up] * (t[up + 1] - t[up]) / (xc[up + 1] - xc[up])
    f_sim = 1.0 / np.mean(np.diff(tz))
    g = cfg.geometry
    V1, V2 = g.volumes(x.mean())
    f_lin = math.sqrt(cfg.conditions.polytropic_n * cfg.p_set * g.area_m2**2 * (1 / V1 + 1 / V2) / g.mass_kg) / (2 * math.pi)
    assert len(tz) >= 5
    assert f_sim == pytest.approx(f_lin, rel=0.05)


def test_simulation_is_deterministic_and_native_matches_vm() -> None:
    u = np.zeros((800, 4))
    u[100:, 0] = 5.0
    u[400:, 1] = 7.0
    a = simulate_commands(u, CFG, blocked=True, seed=7)
    b = simulate_commands(u, CFG, blocked=True, seed=7)
    c = simulate_commands(u, CFG, blocked=True, seed=7, compiled=False)
    assert a.frame.equals(b.frame)
    # -ffast-math may reorder sums: equal to rounding, not bit for bit.
    assert_allclose(a.frame["true_p1_Pa"], c.frame["true_p1_Pa"], rtol=1e-9)
    d = simulate_commands(u, CFG, blocked=True, seed=8)
    assert not a.frame["p1_Pa"].equals(d.frame["p1_Pa"])


def test_sensor_noise_has_configured_rms() -> None:
    r = simulate_commands(np.zeros((4000, 4)), CFG, blocked=True, seed=3)
    err = r.frame["p1_Pa"] - r.frame["true_p1_Pa"] - CFG.sensors.pressure_bias_Pa[0]
    assert err.std() == pytest.approx(CFG.sensors.pressure_noise_Pa, rel=0.05)
    assert err.mean() == pytest.approx(0.0, abs=4 * CFG.sensors.pressure_noise_Pa / math.sqrt(4000))
