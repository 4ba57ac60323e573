"""Valve identification (issue 3): model family, NL/NL⁻¹, JSON, and the fit on data of known truth.

The fits here run on short runs simulated by the identification model itself
(:func:`pneuid.identify.synth.simulate_model_run`), so the true parameters are known exactly;
the bundled bench logs (simulation plant, model mismatch) are in ``test_identify_bench.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from pneuid.config import PlantConfig
from pneuid.errors import IdentifiabilityError, InputError
from pneuid.identify import ValveModel, fit_valve, load_valve
from pneuid.identify import basis
from pneuid.identify.synth import excitation, perturbed, plant_valve_model, simulate_model_run

CFG = PlantConfig()
DT = 2.0e-4
SIGMA_RANGE = (0.0, 0.9)
"""Range of σ used by the true model and imposed on the fit, so the coefficients compare one to one."""


@pytest.fixture(scope="module")
def truth() -> ValveModel:
    """A realistic true model: the plant's valves, all increments off their bounds, a fractional delay."""
    base = plant_valve_model(CFG, (3, 3), x_range=SIGMA_RANGE)
    # 8.13 ms is 40.65 samples at 5 kHz: a delay between samples.
    return perturbed(base, seed=1, transport_delay_s=0.00813, lag_s=0.0021)


@pytest.fixture(scope="module")
def commands() -> np.ndarray:
    return excitation(1.6, DT, seed=3)


def _free_truth(model: ValveModel) -> dict[str, float]:
    out: dict[str, float] = {"delay": model.transport_delay_s, "lag": model.lag_s}
    d, m = model.degree
    for vm in model.valves:
        dl = basis.coefficients_to_increments(vm.coefficients).reshape(d, m + 1)
        for i in range(d):
            for k in range(1, m + 1):
                out[f"{vm.name}.d{i + 1}{k}"] = float(dl[i, k])
        out[f"{vm.name}.u_crack"] = vm.u_crack_V
        out[f"{vm.name}.u_sat"] = vm.u_sat_V
    return out


# --------------------------------------------------------------------------------------------------
# model family and the valve model object
# --------------------------------------------------------------------------------------------------
def test_map_is_zero_below_cracking_and_monotone_in_the_command(truth: ValveModel) -> None:
    rng = np.random.default_rng(0)
    u = np.sort(rng.uniform(-1.0, 11.0, 400))
    for j, vm in enumerate(truth.valves):
        for p in np.linspace(1.0e5, 5.2e5, 12):
            q = truth.valve_flow(j, u, np.full_like(u, p))
            sign = 1.0 if vm.supply else -1.0
            assert np.all(q[u <= vm.u_crack_V] == 0.0)
            # Monotone non-decreasing in the command at every pressure (by construction: δ ≥ 0).
            assert np.all(np.diff(sign * q) >= -1e-15)


def test_no_flow_without_pressure_difference(truth: ValveModel) -> None:
    # sqrt_ratio maps: a_i0 = 0, so the supply valve passes nothing at P = P_s, the exhaust at P = P_a.
    assert truth.valve_flow("u1_in", 10.0, truth.p_supply_Pa) == 0.0
    assert truth.valve_flow("u2_out", 10.0, truth.p_ambient_Pa) == 0.0


def test_mass_flow_is_vectorised_and_matches_casadi(truth: ValveModel) -> None:
    rng = np.random.default_rng(1)
    ui, uo = rng.uniform(0, 10, (2, 50))
    p = rng.uniform(1.1e5, 4.9e5, 50)
    for chamber in (1, 2):
        m = truth.mass_flow(chamber, ui, uo, p)
        assert m.shape == (50,)
        f = truth.mass_flow_function(chamber).map(50)
        np.testing.assert_allclose(np.asarray(f(ui, uo, p)).ravel(), m, rtol=1e-12, atol=1e-15)
    # Broadcasting: scalar commands against a pressure vector.
    assert truth.mass_flow(1, 5.0, 0.0, p).shape == (50,)


def test_commands_invert_the_map_and_park_and_saturate(truth: ValveModel) -> None:
    p = np.linspace(1.5e5, 4.5e5, 31)
    for chamber in (1, 2):
        i, o = 2 * chamber - 2, 2 * chamber - 1
        qin = np.abs(truth.valve_flow(i, 10.0, p))
        qout = np.abs(truth.valve_flow(o, 10.0, p))
        for frac in (0.01, 0.3, 0.7, 0.99):
            res = truth.commands(chamber, frac * qin, p)
            assert not res.saturated.any()
            # Round trip through the model: exact to the unrolled solver's precision.
            np.testing.assert_allclose(truth.mass_flow(chamber, res.u_in, res.u_out, p), frac * qin, rtol=1e-9)
            np.testing.assert_allclose(res.u_out, truth.parked_command(o))
            u_in, u_out = truth.commands(chamber, -frac * qout, p)  # unpacks as (u_in, u_out)
            np.testing.assert_allclose(truth.mass_flow(chamber, u_in, u_out, p), -frac * qout, rtol=1e-9)
            np.testing.assert_allclose(u_in, truth.parked_command(i))
        # Zero flow parks both valves just below cracking; too much flow saturates.
        z = truth.commands(chamber, np.zeros_like(p), p)
        np.testing.assert_allclose(z.u_in, truth.valves[i].u_crack_V - 0.1)
        np.testing.assert_allclose(z.u_out, truth.valves[o].u_crack_V - 0.1)
        assert np.all(truth.mass_flow(chamber, z.u_in, z.u_out, p) == 0.0)
        big = truth.commands(chamber, 1.5 * qin, p)
        assert big.saturated.all()
        np.testing.assert_allclose(big.u_in, truth.valves[i].u_sat_V)


def test_commands_function_is_a_differentiable_casadi_graph(truth: ValveModel) -> None:
    f = truth.commands_function(1)
    assert f.name_in() == ["mdot", "p"] and f.name_out() == ["u_in", "u_out"]
    mdot, p = ca.SX.sym("mdot"), ca.SX.sym("p")
    u_in, _ = f(mdot, p)
    du = ca.Function("du", [mdot, p], [ca.jacobian(u_in, mdot)])
    q, pp = 0.6e-3, 3.0e5
    # dv/dṁ = 1/q'(u): compare with a central difference of the numpy inverse.
    h = 1e-8
    fd = (truth.commands(1, q + h, pp).u_in - truth.commands(1, q - h, pp).u_in) / (2 * h)
    assert float(du(q, pp)) == pytest.approx(float(fd), rel=1e-5)
    num = truth.commands(1, np.array([q, -q, 0.0]), np.full(3, pp))
    sym = [f(x, pp) for x in (q, -q, 0.0)]
    np.testing.assert_allclose([float(s[0]) for s in sym], num.u_in, rtol=1e-10)
    np.testing.assert_allclose([float(s[1]) for s in sym], num.u_out, rtol=1e-10)
    fs = truth.commands_function(2, with_saturation=True)
    assert float(fs(1.0, pp)[2]) == 1.0 and float(fs(1e-5, pp)[2]) == 0.0


def test_valve_model_json_round_trip(truth: ValveModel, tmp_path: Path) -> None:
    path = truth.save(tmp_path / "valve.json")
    back = load_valve(path)
    assert back == truth
    u = np.linspace(0, 10, 21)
    np.testing.assert_array_equal(back.mass_flow(2, u, u[::-1], np.full(21, 2.5e5)),
                                  truth.mass_flow(2, u, u[::-1], np.full(21, 2.5e5)))
    assert back.delay_s == pytest.approx(0.00813 + 0.0021)
    assert not list(tmp_path.glob(".*.tmp"))


def test_load_valve_rejects_broken_files(truth: ValveModel, tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_valve(bad)
    data = truth.to_dict()
    a = np.array(data["valves"][1]["coefficients_kg_s"])
    a[2, 1], a[3, 1] = a[3, 1], a[2, 1] * 0.5  # not monotone in the command any more
    data["valves"][1]["coefficients_kg_s"] = a.tolist()
    bad.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"valves\[1\].coefficients_kg_s.*monotone"):
        load_valve(bad)
    with pytest.raises(InputError, match="file not found"):
        load_valve(tmp_path / "missing.json")


# --------------------------------------------------------------------------------------------------
# the fit, on data from the identification model itself
# --------------------------------------------------------------------------------------------------
def test_noiseless_fit_recovers_every_parameter(truth: ValveModel, commands: np.ndarray) -> None:
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient))
    fit = fit_valve([run], degree=(3, 3), variable_range=SIGMA_RANGE)
    # Acceptance: coefficients and delay back to 1e-4 relative. Gauss–Newton on a zero-residual
    # problem converges quadratically, so it does far better (1e-7 or so); 1e-4 leaves room for
    # another machine's rounding.
    for name, value in _free_truth(truth).items():
        assert fit.params[name].value == pytest.approx(value, rel=1e-4), name
    assert fit.model.transport_delay_s == pytest.approx(0.00813, rel=1e-4)
    assert fit.stats["residual_std_Pa"] < 1e-2
    assert all(v["all"] < 1e-6 for v in fit.nrmse.values())


def test_noisy_fit_is_within_its_standard_errors(truth: ValveModel, commands: np.ndarray) -> None:
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient), noise_Pa=200.0, seed=7)
    fit = fit_valve([run], degree=(3, 3), variable_range=SIGMA_RANGE)
    z = np.array([(fit.params[n].value - v) / fit.params[n].stderr for n, v in _free_truth(truth).items()])
    assert np.all(np.isfinite(z))
    # 40 parameters with Gaussian errors: |z| < 4 for all of them (P ≈ 0.997), and an RMS z near 1
    # shows the standard errors are neither optimistic nor inflated (seeded, so deterministic;
    # six seeds gave RMS z 0.68–1.12).
    assert np.max(np.abs(z)) < 4.0
    assert 0.5 < math.sqrt(np.mean(z**2)) < 1.5
    # The residual is the sensor noise.
    assert fit.stats["residual_std_Pa"] == pytest.approx(200.0, rel=0.05)


def test_several_runs_with_their_own_conditions(truth: ValveModel) -> None:
    # A 5 kHz run and a 2.5 kHz run with another dead volume and temperature; one set of
    # parameters must explain both (each simulated with its own geometry and R·T).
    u1 = excitation(1.6, DT, seed=3)
    u2 = excitation(1.6, 2 * DT, seed=0)
    r1 = simulate_model_run(truth, u1, DT, p0=(CFG.p_ambient, 3.0e5))
    r2 = simulate_model_run(truth, u2, 2 * DT, p0=(2.0e5, CFG.p_ambient), dead_volume_m3=5.0e-6, temperature_K=300.0)
    fit = fit_valve([r1, r2], degree=(3, 3), variable_range=SIGMA_RANGE)
    for name, value in _free_truth(truth).items():
        assert fit.params[name].value == pytest.approx(value, rel=1e-4), name
    assert set(fit.nrmse) == {"run1", "run2"}


@pytest.mark.slow
def test_free_piston_run_uses_the_measured_position(truth: ValveModel, commands: np.ndarray) -> None:
    t = np.arange(commands.shape[0]) * DT
    x = 0.02 * np.sin(2 * np.pi * 1.5 * t)  # the piston moves ±20 mm: V and V̇ change
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient), x_m=x)
    assert not run.blocked
    fit = fit_valve([run], degree=(3, 3), variable_range=SIGMA_RANGE)
    # V̇ comes from a smoothed derivative of the measured position in the fit and from the exact
    # derivative in the data: a small mismatch, so 1e-3 here instead of 1e-4.
    assert fit.model.transport_delay_s == pytest.approx(truth.transport_delay_s, rel=1e-3)
    u = np.linspace(0, 10, 41)
    for j in range(4):
        for p in (1.5e5, 3.0e5, 4.5e5):
            err = np.abs(fit.model.valve_flow(j, u, p) - truth.valve_flow(j, u, p)).max()
            assert err < 1e-3 * np.abs(truth.valve_flow(j, 10.0, p)) + 1e-9, (j, p)


@pytest.mark.slow
def test_validation_run_is_reported(truth: ValveModel, commands: np.ndarray) -> None:
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient), noise_Pa=200.0, seed=1)
    held = simulate_model_run(truth, excitation(0.8, DT, seed=9), DT, p0=(3e5, 3e5), noise_Pa=200.0, seed=2)
    fit = fit_valve([run], validate=[held], degree=(3, 3))
    assert list(fit.validation) == ["run2"]
    # Held-out NRMSE of a correct model: the 200 Pa noise over a range of ~400 kPa (0.05 %), plus
    # the parameter error; 0.5 % would already be a visible misfit.
    assert fit.validation["run2"]["all"] < 0.005
    text = fit.report()
    assert "[held out]" in text and "effective τ + T" in text


@pytest.mark.slow
def test_progress_callback_and_silent_ipopt(truth: ValveModel, commands: np.ndarray,
                                            capfd: pytest.CaptureFixture[str]) -> None:
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient), noise_Pa=200.0)
    events: list = []
    fit_valve([run], degree=(3, 3), progress=events.append)
    out, err = capfd.readouterr()
    assert "Ipopt" not in out + err and "EXIT" not in out + err  # the IPOPT banner is silenced
    stages = [e.stage for e in events]
    assert stages[0] == "equation-error" and stages[-1] == "done" and "output-error" in stages
    assert all(e.iteration >= 1 for e in events if e.stage == "output-error")


# --------------------------------------------------------------------------------------------------
# what the fit refuses
# --------------------------------------------------------------------------------------------------
def test_a_valve_that_is_never_driven_is_named(truth: ValveModel, commands: np.ndarray) -> None:
    u = commands.copy()
    u[:, 3] = 0.0  # u2_out never opens
    run = simulate_model_run(truth, u, DT, p0=(CFG.p_ambient, CFG.p_ambient))
    with pytest.raises(IdentifiabilityError, match="valve u2_out: its command never varies"):
        fit_valve([run])


@pytest.mark.slow
def test_a_valve_seen_at_one_level_only_is_named(truth: ValveModel, commands: np.ndarray) -> None:
    u = commands.copy()
    u[:, 0] = np.where(u[:, 0] > 0, 6.0, 0.0)  # u1_in only ever at 6 V
    run = simulate_model_run(truth, u, DT, p0=(CFG.p_ambient, CFG.p_ambient))
    with pytest.raises(IdentifiabilityError, match=r"valve u1_in: while open its command only covers .*bands"):
        fit_valve([run])


def test_a_valve_at_one_pressure_only_is_named(commands: np.ndarray) -> None:
    # Chamber 1's supply and exhaust valve always open together at equal levels: with two alike
    # valves that holds the chamber at their balance pressure, whatever the level.
    like = plant_valve_model(CFG, (3, 3), x_range=SIGMA_RANGE)
    n = commands.shape[0]
    u = commands.copy()
    lv = np.repeat(np.random.default_rng(0).permutation(np.linspace(2.0, 9.5, 8)), n // 8 + 1)[:n]
    u[:, 0] = lv
    u[:, 1] = lv
    run = simulate_model_run(like, u, DT, p0=(3.7e5, CFG.p_ambient))
    with pytest.raises(IdentifiabilityError, match=r"valve u1_in: while it is open the chamber pressure only spans"):
        fit_valve([run])


def test_bad_arguments_are_input_errors(truth: ValveModel, commands: np.ndarray) -> None:
    run = simulate_model_run(truth, commands, DT, p0=(CFG.p_ambient, CFG.p_ambient))
    with pytest.raises(InputError, match="degree"):
        fit_valve([run], degree=(0, 2))
    with pytest.raises(InputError, match="unknown parameter"):
        fit_valve([run], fix={"u9_in.u_crack": 1.0})
    with pytest.raises(InputError, match="no runs"):
        fit_valve([])
    short = simulate_model_run(truth, commands[:60], DT)
    with pytest.raises(InputError, match="samples"):
        fit_valve([short])
