"""A position design that holds over a payload range, and the on-line mass estimate (docs/design.md §9.7)."""

from __future__ import annotations

import math
from dataclasses import replace
from importlib import import_module
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from pneuid.config import PlantConfig
from pneuid.control.cascade import (
    MASS_ESTIMATE_STATES,
    CascadeController,
    FeedforwardSpec,
    MassEstimate,
    _mass_estimate_step,
    controller_from_dict,
    load_controller,
    proposed,
)
from pneuid.errors import InputError
from pneuid.tuning import tuner
from pneuid.tuning.spec import PAYLOAD_MAX_SENSITIVITY_DB, PRESETS, PayloadSpec, preset, spec_from_dict

TS = 1e-3


# ====================================================================== the spec's [plant] table
def test_payload_keys_are_read_with_their_defaults() -> None:
    spec = spec_from_dict({"preset": "beyond", "plant": {"payload_kg": [-3, 3]}}, "s.toml")
    assert spec.payload == PayloadSpec((-3.0, 3.0), PAYLOAD_MAX_SENSITIVITY_DB, False)
    spec = spec_from_dict({"preset": "beyond", "plant": {"payload_kg": [0, 2.5], "max_sensitivity_db": False,
                                                         "mass_estimate": True}}, "s.toml")
    assert spec.payload == PayloadSpec((0.0, 2.5), None, True)
    assert spec.payload.masses(10.0) == (10.0, 12.5)
    # without the table nothing changes: the presets have no payload range
    assert all(preset(p).payload is None for p in PRESETS)
    assert spec_from_dict({"preset": "beyond"}, "s.toml") == preset("beyond")


@pytest.mark.parametrize("plant, words", [
    ({}, "plant.payload_kg: is missing"),
    ({"payload_kg": [3, -3]}, "plant.payload_kg: low must be below high"),
    ({"payload_kg": [1, 1]}, "plant.payload_kg: low must be below high"),
    ({"payload_kg": 3}, "plant.payload_kg: must be [low, high]"),
    ({"payload_kg": [0, "x"]}, "plant.payload_kg[1]"),
    ({"payload_kg": [0, 3], "mass_estimate": 1}, "plant.mass_estimate: must be true or false"),
    ({"payload_kg": [0, 3], "max_sensitivity_db": -2}, "plant.max_sensitivity_db"),
    ({"payload_kg": [0, 3], "payload": 1}, "plant.payload"),
])
def test_bad_payload_tables_are_one_line(plant: dict, words: str) -> None:
    with pytest.raises(InputError) as exc:
        spec_from_dict({"preset": "beyond", "plant": plant}, "s.toml")
    msg = str(exc.value)
    assert "\n" not in msg and "s.toml" in msg and words in msg, msg


def test_payload_needs_a_tuned_position_loop() -> None:
    with pytest.raises(InputError, match="plant.payload_kg.*keep_from"):
        spec_from_dict({"preset": "case2", "plant": {"payload_kg": [0, 3]}}, "s.toml")


def test_payload_corners_and_their_refusals() -> None:
    plant = PlantConfig()
    corners = tuner.payload_corners(plant, None, PayloadSpec((-3.0, 3.0)))
    assert [lab for lab, _ in corners] == ["payload low (7 kg)", "payload high (13 kg)"]
    assert [cm.mech.mass_kg for _, cm in corners] == [7.0, 13.0]
    nominal = tuner.DesignModel.from_plant(plant)
    assert all(cm.pressure == nominal.pressure for _, cm in corners)  # a mass corner adds no pressure constraint
    with pytest.raises(InputError, match="plant.payload_kg.*-1 kg.*not positive"):
        tuner.payload_corners(plant, None, PayloadSpec((-11.0, 3.0)))
    # the estimate scales the model feedforward, which the paper's presets do not carry: refused before any work
    spec = replace(preset("case3"), payload=PayloadSpec((0.0, 3.0), mass_estimate=True))
    with pytest.raises(InputError, match="plant.mass_estimate"):
        tuner.tune(plant, None, spec)


def test_payload_bound_is_the_tighter_sensitivity_target() -> None:
    spec = replace(preset("beyond"), payload=PayloadSpec((0.0, 3.0), 8.0))
    assert tuner._with_payload_targets(spec).position.max_sensitivity_db == 8.0
    spec = replace(spec, position=replace(spec.position, max_sensitivity_db=6.0))
    assert tuner._with_payload_targets(spec).position.max_sensitivity_db == 6.0
    spec = replace(preset("beyond"), payload=PayloadSpec((0.0, 3.0), None))
    assert tuner._with_payload_targets(spec).position.max_sensitivity_db is None


# ====================================================================== the controller file and the estimator
def _ff_spec(est: MassEstimate | None) -> FeedforwardSpec:
    return FeedforwardSpec(preview_s=0.011, mass_kg=10.0, viscous_N_s_m=20.0, polytropic_n=1.2, mass_estimate=est)


def test_mass_estimate_is_off_by_default_and_round_trips(tmp_path: Path) -> None:
    off = replace(proposed(), model_feedforward=_ff_spec(None))
    assert "mass_estimate" not in off.to_dict()["feedforward"]
    on = replace(off, model_feedforward=_ff_spec(MassEstimate((7.0, 13.0))))
    path = on.save(tmp_path / "c.toml")
    assert load_controller(path).model_feedforward == on.model_feedforward
    plant = PlantConfig()
    c_off, c_on = CascadeController(off), CascadeController(on)
    assert c_on.n_state(TS) == c_off.n_state(TS) + MASS_ESTIMATE_STATES
    assert c_on.structure_key(plant) != c_off.structure_key(plant)
    assert c_on.log_names[-1] == "mass_est_kg" and "mass_est_kg" not in c_off.log_names
    x0 = c_on.initial_state(plant, np.array([3e5, 2e5, 0.01]))
    assert x0[-2] == 10.0 and x0[-1] == MassEstimate.p_max_s4_m2  # M̂ starts at the feedforward's mass


@pytest.mark.parametrize("table, words", [
    ({}, "feedforward.mass_estimate.bounds_kg: is missing"),
    ({"bounds_kg": [11, 13]}, "does not hold feedforward.mass_kg"),
    ({"bounds_kg": [7, 13], "forgetting": 1.5}, "feedforward.mass_estimate.forgetting"),
    ({"bounds_kg": [7, 13], "filter_hz": 400.0}, "feedforward.mass_estimate.filter_hz"),
    ({"bounds_kg": [7, 13], "gain": 1.0}, "feedforward.mass_estimate.gain"),
])
def test_bad_mass_estimate_tables_are_one_line(table: dict, words: str) -> None:
    data = replace(proposed(), model_feedforward=_ff_spec(None)).to_dict()
    data["feedforward"]["mass_estimate"] = table
    with pytest.raises(InputError) as exc:
        controller_from_dict(data, "c.toml")
    assert "\n" not in str(exc.value) and words in str(exc.value), str(exc.value)


def test_mass_estimate_needs_the_inertia_term() -> None:
    data = replace(proposed(), model_feedforward=_ff_spec(None)).to_dict()
    data["feedforward"].update(terms=["viscous"], mass_estimate={"bounds_kg": [7, 13]})
    with pytest.raises(InputError, match="inertia"):
        controller_from_dict(data, "c.toml")


def _estimate_run(est: MassEstimate, m_true: float, noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    """M̂ along a known stage M ẍ + c ẋ = f driven by a smooth back-and-forth force (the estimator's own step)."""
    c = 20.0
    mats = [ca.DM(m) for m in est.filter(TS)]
    scal = [est.forgetting, est.bounds_kg[0], est.bounds_kg[1], est.min_accel_m_s2, est.p_max_s4_m2]
    xe, fh, xm = ca.SX.sym("xe", MASS_ESTIMATE_STATES), ca.SX.sym("f"), ca.SX.sym("x")
    nxt, m_hat = _mass_estimate_step((*mats, [ca.SX(s) for s in scal]), xe, fh, xm, [10.0, c, 0.0, 1e-3])
    step = ca.Function("est", [xe, fh, xm], [nxt, m_hat])
    rng = np.random.default_rng(seed)
    t = np.arange(0, 1.0, TS)
    f = 15.0 * np.sin(2 * np.pi * 2.0 * t) * np.minimum(t / 0.05, 1.0)
    x = v = 0.0
    state = np.r_[np.zeros(4), 10.0, est.p_max_s4_m2]
    out = []
    for fk in f:
        state, mk = step(state, fk, x + noise_m * rng.standard_normal())
        out.append(float(mk))
        for _ in range(10):  # the stage between samples, explicit Euler at T_s/10
            a = (fk - c * v) / m_true
            x, v = x + v * TS / 10, v + a * TS / 10
    return np.array(out)


def test_mass_estimate_recovers_a_known_mass_and_keeps_its_bounds() -> None:
    est = MassEstimate((5.0, 20.0))
    for m_true in (7.0, 13.0):
        m_hat = _estimate_run(est, m_true)
        assert abs(m_hat[-1] - m_true) < 0.01 * m_true, (m_true, m_hat[-1])
        assert abs(m_hat[200] - m_true) < 0.03 * m_true  # within 0.2 s of a 2 Hz excitation
    # 1 µm encoder noise (about the bench encoder's): still within 2 %
    assert abs(_estimate_run(est, 13.0, noise_m=1e-6)[-1] - 13.0) < 0.26
    # a truth outside the bounds is held at the nearest bound, never beyond
    m_hat = _estimate_run(MassEstimate((8.0, 11.0)), 13.0)
    assert m_hat.max() <= 11.0 and m_hat[-1] == 11.0


# ====================================================================== slow: the tuner and the nonlinear simulator
def _scan_error(spec_path: Path, values: dict[str, float]) -> float:
    """Max position error [m] of the default scan on the plant ``values`` perturbs (the controller knows the nominal
    plant only)."""
    rb = import_module("pneuid.robustness")  # the module (pneuid.robustness the name is the function)
    from pneuid.control.cascade import controller_for
    from pneuid.sim.scan import scan_metrics
    from pneuid.sim.simulator import simulate
    from pneuid.trajectory import scan_trajectory

    plant = PlantConfig()
    ctrl = rb.NominalController(controller_for(load_controller(spec_path), plant, spec_path), plant)
    traj = scan_trajectory(cycles=1, ts=plant.timing.ts_s)
    sim = simulate(ctrl, traj.to_frame(), rb.perturbed_plant(plant, values), x0_m=float(traj.position[0]), seed=0)
    return float(scan_metrics(sim, traj.constant_velocity_mask)["max_position_error_m"])


@pytest.mark.slow
def test_payload_robust_beyond_holds_its_margins_and_tracks_on_the_mass_corners(bench_fit, tmp_path: Path) -> None:
    from pneuid.tuning import verify
    from pneuid.tuning.result import DB_TOL, PM_TOL_DEG

    plant = PlantConfig()
    payload = PayloadSpec((-3.0, 3.0), PAYLOAD_MAX_SENSITIVITY_DB, mass_estimate=True)
    res = tuner.tune(plant, bench_fit.model, replace(preset("beyond"), payload=payload), valve_model="valve.json")
    assert res.status == "ok", res.report()
    assert "payload -3 .. +3 kg: moving mass 7 .. 13 kg" in res.report()
    xt = res.tune_spec.position
    assert xt.max_sensitivity_db == PAYLOAD_MAX_SENSITIVITY_DB
    s = res.spec
    for lab, cm in tuner.payload_corners(plant, bench_fit.model, payload):
        r = verify.verify_position(cm, s.position, s.pressure, s.predictor)
        assert r["stable"], lab
        assert r["phase_margin_deg"] >= xt.phase_margin_deg - PM_TOL_DEG, lab
        assert r["gain_margin_db"] >= xt.gain_margin_db - DB_TOL, lab
        assert r["max_sensitivity_db"] <= PAYLOAD_MAX_SENSITIVITY_DB + DB_TOL, lab
    assert s.model_feedforward.mass_kg == plant.geometry.mass_kg  # the feedforward keeps the nominal mass
    assert s.model_feedforward.mass_estimate == MassEstimate((7.0, 13.0))
    bench_fit.model.save(tmp_path / "valve.json")
    path = s.save(tmp_path / "beyond_payload.toml")
    assert _scan_error(path, {}) <= 20e-6
    for m in (7.0, 13.0):
        assert _scan_error(path, {"mass_kg": m}) <= 100e-6, m


@pytest.mark.slow
def test_exported_c_runs_the_mass_estimate_as_python_does(tmp_path: Path) -> None:
    import test_export as te

    from pneuid.export import export_controller
    from pneuid.control.cascade import controller_for
    from pneuid.sim.scan import run_scan

    spec = replace(proposed(), model_feedforward=_ff_spec(MassEstimate((7.0, 13.0))))
    ctrl = controller_for(spec, te.CFG)
    f = run_scan(ctrl, te.CFG).sim.frame
    y = f[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
    ext = np.column_stack([f[c].to_numpy() for c in ctrl.ext_names])
    res = export_controller(spec, te.CFG, tmp_path / "export")
    u_py, log_py = te._python_replay(spec, y, ext)
    u_c, log_c = te._c_replay(res.out_dir, tmp_path, y, ext)
    te._compare(u_c, log_c, u_py, log_py)
    assert np.ptp(log_py[:, -1]) > 0.1  # M̂ moved during the scan (the estimate ran, in both)
    assert math.isfinite(log_c[-1, -1])
