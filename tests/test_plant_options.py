"""The plant file's options for the effects real rigs have (docs/design.md §4.7): each changes the
simulation the way its physics says, and with every option off the plant is byte-identical."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pneuid.config import PlantConfig, file_sha256, load_plant, plant_from_dict
from pneuid.errors import InputError
from pneuid.io import read_toml, write_toml
from pneuid.models.plant import STATE_NAMES, build_plant, state_names
from pneuid.sim.simulator import simulate, simulate_commands
from pneuid.sim.controllers import SimpleCascade
from pneuid.trajectory import scan_trajectory

QUIET = PlantConfig().with_changes(sensors={"pressure_noise_Pa": 0.0, "pressure_bias_Pa": (0.0, 0.0)})
RIGID = QUIET.with_changes(structure={"mode_enabled": False})

# sha256[:16] of serialize() of the default plant's functions before the options existed.
DEFAULT_HASHES = {
    ("rhs", False, False): "50955941ff89dd86", ("substep", False, False): "ad87abda939a9ca9",
    ("rhs", False, True): "2e9d30a64e77dbbe", ("substep", False, True): "ba85cdc6068c7d13",
    ("rhs", True, False): "6eda6079d585eff2", ("substep", True, False): "d01fb85952e98a76",
}


def _hash(f) -> str:  # noqa: ANN001
    return hashlib.sha256(f.serialize().encode()).hexdigest()[:16]


def test_every_option_off_is_byte_identical_to_the_plant_without_options() -> None:
    explicit_off = PlantConfig().with_changes(friction={"coulomb_N": 0.0}, heat={"h_W_m2_K": 0.0},
                                              supply={"volume_m3": 0.0})
    for cfg in (PlantConfig(), explicit_off):
        assert state_names(cfg) == STATE_NAMES
        for (name, blocked, runtime), digest in DEFAULT_HASHES.items():
            assert _hash(getattr(build_plant(cfg, blocked, runtime), name)) == digest, (name, blocked, runtime)
    assert "friction" not in PlantConfig().to_dict() and "hysteresis_V" not in PlantConfig().to_dict()["valves"][0]


def test_each_option_adds_only_its_own_states() -> None:
    cfg = QUIET.with_changes(friction={"coulomb_N": 5.0}, heat={"h_W_m2_K": 20.0}, supply={"volume_m3": 5e-4})
    cfg = _valves(cfg, 1, hysteresis_V=0.4, spool_Hz=150.0)
    assert state_names(cfg) == (*STATE_NAMES, "z", "T1", "T2", "ve2", "w2", "Ps")
    assert state_names(cfg.with_changes(friction={"model": "stribeck"}))[len(STATE_NAMES)] == "T1"  # static: no z
    model = build_plant(cfg)
    x0 = model.initial_state(3e5, 2e5, 0.01, (1.0, 2.0, 3.0, 4.0))
    assert model.n_state == x0.size == len(STATE_NAMES) + 6
    assert x0[model.index("T1")] == cfg.conditions.temperature_K and x0[model.index("w2")] == 2.0
    assert x0[model.index("Ps")] == cfg.p_supply


def _valves(cfg: PlantConfig, i: int, **changes: float) -> PlantConfig:
    import dataclasses

    valves = list(cfg.valves)
    valves[i] = dataclasses.replace(valves[i], **changes)
    return dataclasses.replace(cfg, valves=tuple(valves))


@pytest.mark.parametrize("model", ["lugre", pytest.param("stribeck", marks=pytest.mark.slow)])
def test_stiction_holds_below_breakaway_and_lets_go_above(model: str) -> None:
    # Closed valves, a pressure difference pushing with force F: without friction the piston runs
    # into the gas spring's balance (millimetres); the seal holds it below F_s (presliding only).
    fs = 13.0
    cfg = QUIET.with_changes(friction={"model": model, "coulomb_N": 10.0, "stiction_N": fs})

    def travel(c: PlantConfig, force: float) -> np.ndarray:
        dp = force / c.area
        r = simulate_commands(np.zeros((300, 4)), c, p0_Pa=(3e5 + dp / 2, 3e5 - dp / 2), noise=False, compiled=False)
        return r.frame["true_xp_m"].to_numpy()

    assert np.abs(travel(QUIET, 0.6 * fs)).max() > 2e-3
    held = travel(cfg, 0.6 * fs)
    assert np.abs(held).max() < 2.5e-4  # presliding (LuGre) or creep (static model), not sliding
    if model == "lugre":
        assert abs(held[-1] - held[-50]) < 1e-6  # and it has stopped
    else:  # the static model creeps at speeds of order v_ε·F/F_s
        assert abs(held[-1] - held[-50]) < 0.05 * 2e-3
    assert travel(cfg, 1.5 * fs).max() > 2e-3


def test_heat_exchange_gives_gamma_fast_and_isothermal_slow() -> None:
    cfg = RIGID.with_changes(heat={"h_W_m2_K": 20.0})
    model = build_plant(cfg)
    iT1, amp = model.index("T1"), 0.01
    x0 = model.initial_state(3e5, 3e5, 0.0)

    def n_eff(freq: float) -> float:
        # Chamber 1 compressed by a prescribed sinusoidal stroke; closed valves.
        w = 2 * np.pi * freq

        def f(t: float, y: np.ndarray) -> list[float]:
            x = x0.copy()
            x[0], x[iT1], x[2], x[3] = y[0], y[1], amp * np.sin(w * t), amp * w * np.cos(w * t)
            d = np.asarray(model.rhs(x, np.zeros(4))).ravel()
            return [d[0], d[iT1]]

        sol = solve_ivp(f, (0, 2 / freq), [3e5, 293.15], rtol=1e-6, atol=1e-4, dense_output=True,
                        max_step=1 / (40 * freq))
        t = np.linspace(1 / freq, 2 / freq, 200)  # the second cycle, past the start-up
        V = cfg.geometry.volumes(amp * np.sin(w * t))[0]
        return -np.polyfit(np.log(V), np.log(sol.sol(t)[0]), 1)[0]

    assert n_eff(20.0) == pytest.approx(1.4, abs=0.01)
    assert n_eff(0.01) == pytest.approx(1.0, abs=0.01)
    assert 1.05 < n_eff(0.5) < 1.35  # the transition


def test_hysteresis_is_a_dead_band_on_reversal() -> None:
    H = 0.8
    cfg = _valves(QUIET, 0, hysteresis_V=H)
    model = build_plant(cfg, blocked=True)
    x = model.initial_state(2e5, 2e5, 0.0, (0.0,) * 4)
    ie, iw = model.index("ue1"), model.index("w1")
    x = _run(model, x, [6.0, 0, 0, 0], 400)[:, -1]
    assert x[iw] == pytest.approx(6.0 - H / 2, abs=1e-12)  # rising: the output trails by H/2
    assert x[ie] == pytest.approx(6.0 - H / 2, abs=1e-6)  # and the valve lag has settled on it
    y = _run(model, x, [6.0 - 0.9 * H, 0, 0, 0], 400)
    assert np.all(y[iw] == x[iw]) and np.abs(y[ie] - x[ie]).max() < 1e-6  # reversed by less than H: nothing moves
    y = _run(model, x, [6.0 - 2 * H, 0, 0, 0], 400)[:, -1]
    assert y[ie] == pytest.approx(6.0 - 2 * H + H / 2, abs=1e-6)  # beyond the band it follows


def _run(model, x: np.ndarray, u: list[float], n: int) -> np.ndarray:  # noqa: ANN001
    """States after each of n sub-steps with the command u held, (n_state, n)."""
    return np.asarray(model.substep.mapaccum(n)(x, np.tile(np.reshape(u, (4, 1)), (1, n))))


def test_spool_is_a_second_order_response() -> None:
    f, zeta = 100.0, 0.3
    cfg = _valves(QUIET, 2, spool_Hz=f, spool_zeta=zeta)
    model = build_plant(cfg, blocked=True)
    ys = list(_run(model, model.initial_state(2e5, 2e5), [0, 0, 1.0, 0], 400)[model.index("ue3")])
    overshoot = max(ys) - 1.0
    assert overshoot == pytest.approx(math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=0.02)
    assert ys[-1] == pytest.approx(1.0, abs=1e-3)
    # the peak at t = π/ω_d
    t_peak = (int(np.argmax(ys)) + 1) * model.h
    assert t_peak == pytest.approx(math.pi / (2 * math.pi * f * math.sqrt(1 - zeta**2)), abs=2 * model.h)


def test_single_rod_balances_at_p1_a1_minus_p2_a2_equal_ambient_force() -> None:
    cfg = RIGID.with_changes(geometry={"rod_side": "chamber2", "rod_m": 0.010, "dead_volume2_m3": 4e-6})
    (A1, A2), pa = cfg.areas, cfg.p_ambient
    assert A1 == pytest.approx(math.pi / 4 * 0.02**2) and A2 == pytest.approx(cfg.area) and A1 > A2
    assert cfg.dead_volumes == (3e-6, 4e-6)
    p2 = 3e5
    p1 = (p2 * A2 + pa * (A1 - A2)) / A1  # the single rod's equilibrium
    r = simulate_commands(np.zeros((200, 4)), cfg, p0_Pa=(p1, p2), noise=False, compiled=False)
    assert np.abs(r.frame["true_xp_m"]).max() < 1e-9
    # equal pressures push towards chamber 2 by (P − P_a)(A1 − A2)
    model = build_plant(cfg)
    d = np.asarray(model.rhs(model.initial_state(p2, p2), np.zeros(4))).ravel()
    assert d[3] * cfg.geometry.mass_kg == pytest.approx((p2 - pa) * (A1 - A2), rel=1e-9)
    # and chamber 2's volume is its own dead volume plus A2 times its stroke
    assert cfg.geometry.volumes(0.0) == pytest.approx((3e-6 + A1 * 0.05, 4e-6 + A2 * 0.05))


def test_leakage_equalises_blocked_chambers_and_vents_to_ambient() -> None:
    u = np.zeros((300, 4))
    p0 = (4e5, 2e5)
    piston = QUIET.with_changes(leakage={"piston_kg_s_Pa": 2e-9})  # ~10 l/min ANR per bar: a worn seal
    f = simulate_commands(u, piston, blocked=True, p0_Pa=p0, noise=False, compiled=False).frame
    dp = (f["true_p1_Pa"] - f["true_p2_Pa"]).to_numpy()
    assert dp[-1] < 0.05 * dp[0] and np.all(np.diff(dp) < 0)
    # closed volumes of equal size: the mean pressure is kept (mass conserved)
    assert (f["true_p1_Pa"] + f["true_p2_Pa"]).iloc[-1] == pytest.approx(6e5, rel=1e-6)
    vent = QUIET.with_changes(leakage={"ambient_kg_s_Pa": 2e-9})
    f = simulate_commands(u, vent, blocked=True, p0_Pa=p0, noise=False, compiled=False).frame
    assert f["true_p1_Pa"].iloc[-1] - QUIET.p_ambient < 0.1 * (4e5 - QUIET.p_ambient)
    assert f["true_p2_Pa"].iloc[-1] < 2e5


def test_supply_droops_under_flow_and_recovers() -> None:
    cfg = QUIET.with_changes(supply={"volume_m3": 2e-4, "line_kg_s_Pa": 1e-7})  # line time constant 24 ms
    model = build_plant(cfg, blocked=True)
    i = model.index("Ps")
    fill = _run(model, model.initial_state(cfg.p_ambient, cfg.p_ambient), [10.0, 0, 0, 0], 800)  # 80 ms open
    rest = _run(model, fill[:, -1], [0.0] * 4, 1200)  # then closed
    assert fill[i].min() < cfg.p_supply - 5e3  # droops while the valve passes flow
    assert rest[i, -1] == pytest.approx(cfg.p_supply, abs=500.0)  # and recovers once it closes
    u = np.zeros((60, 4))
    u[:, 0] = 10.0
    stiff = simulate_commands(u, QUIET, blocked=True, p0_Pa=(1.2e5, 2e5), noise=False, compiled=False).frame
    droop = simulate_commands(u, cfg, blocked=True, p0_Pa=(1.2e5, 2e5), noise=False, compiled=False).frame
    assert droop["true_p1_Pa"].iloc[-1] < stiff["true_p1_Pa"].iloc[-1] - 1e3


def test_pressure_readings_are_quantised() -> None:
    q = 500.0
    cfg = PlantConfig().with_changes(sensors={"pressure_quantization_Pa": q})
    u = np.full((100, 4), 2.0)
    f = simulate_commands(u, cfg, blocked=True, noise=True, compiled=False).frame
    for col in ("p1_Pa", "p2_Pa"):
        k = f[col].to_numpy() / q
        assert np.allclose(k, np.round(k), atol=1e-9)
        assert len(np.unique(k)) > 1


def _all_options(tmp_path: Path) -> dict:
    from pneuid.identify.synth import plant_valve_model

    vm = plant_valve_model(QUIET)
    (tmp_path / "models").mkdir()
    vm.save(tmp_path / "models" / "valve.json")
    d = QUIET.to_dict()
    d["friction"] = {"model": "lugre", "coulomb_N": 8.0, "stiction_N": 11.0, "stribeck_velocity_m_s": 0.02,
                     "bristle_stiffness_N_m": 1.2e5, "bristle_damping_N_s_m": 600.0}
    d["heat"] = {"h_W_m2_K": 25.0}
    d["leakage"] = {"piston_kg_s_Pa": 1e-11, "ambient_kg_s_Pa": 1e-12}
    d["geometry"].update(rod_side="chamber2", dead_volume2_m3=4e-6)
    d["sensors"]["pressure_quantization_Pa"] = 100.0
    d["valves"][0].update(hysteresis_V=0.3)
    d["valve_model"] = {"file": "models/valve.json", "sha256": file_sha256(tmp_path / "models" / "valve.json")}
    return d


def test_a_plant_file_round_trips_with_every_option(tmp_path: Path) -> None:
    d = _all_options(tmp_path)
    write_toml(tmp_path / "plant.toml", d)
    cfg = load_plant(tmp_path / "plant.toml")
    assert cfg.friction.stiction_N == 11.0 and cfg.heat.h_W_m2_K == 25.0 and cfg.valves[0].hysteresis_V == 0.3
    assert cfg.valve_model is not None and cfg.valve_model.file == "models/valve.json"
    # the valve model's delay and lag replace the file's
    assert cfg.timing.valve_delay_s == cfg.valve_model.transport_delay_s == QUIET.timing.valve_delay_s
    assert [v.lag_s for v in cfg.valves] == [pytest.approx(np.mean([v.lag_s for v in QUIET.valves]))] * 4
    (tmp_path / "elsewhere").mkdir()
    cfg.save(tmp_path / "elsewhere" / "again.toml")
    assert read_toml(tmp_path / "elsewhere" / "again.toml")["valve_model"]["file"] == "../models/valve.json"
    assert load_plant(tmp_path / "elsewhere" / "again.toml") == cfg
    supply = PlantConfig().with_changes(supply={"volume_m3": 3e-4}, heat={"h_W_m2_K": 10.0, "gamma": 1.3})
    assert plant_from_dict(supply.to_dict()) == supply


def test_the_fitted_valve_model_drives_the_plant(tmp_path: Path) -> None:
    d = _all_options(tmp_path)
    d = {k: d[k] for k in ("conditions", "geometry", "structure", "valves", "sensors", "timing", "valve_model")}
    d["geometry"] = QUIET.to_dict()["geometry"]
    d["sensors"] = QUIET.to_dict()["sensors"]
    d["valves"] = QUIET.to_dict()["valves"]
    d["timing"]["valve_delay_s"] = 0.02  # what the file says; the valve model says 8 ms
    write_toml(tmp_path / "fitted.toml", d)
    cfg = load_plant(tmp_path / "fitted.toml")
    assert cfg.timing.valve_delay_s == pytest.approx(0.008)
    u = np.zeros((150, 4))
    u[:, 0], u[:, 3] = 7.0, 6.0
    iso = simulate_commands(u, QUIET, blocked=True, p0_Pa=(1.5e5, 4.5e5), noise=False, compiled=False).frame
    fit = simulate_commands(u, cfg, blocked=True, p0_Pa=(1.5e5, 4.5e5), noise=False, compiled=False).frame
    for col in ("true_p1_Pa", "true_p2_Pa"):
        a, b = iso[col].to_numpy(), fit[col].to_numpy()
        assert np.abs(b - a).max() < 0.03 * (a.max() - a.min())  # the maps are a close fit of the ISO valves
        assert not np.array_equal(a, b)  # and they, not the ISO valves, drive this plant
    # a valve gain (C_max scaled after reading, as robustness does) scales the fitted maps
    import dataclasses

    strong = dataclasses.replace(cfg, valves=tuple(dataclasses.replace(v, c_max_m3_s_Pa=1.2 * v.c_max_m3_s_Pa)
                                                   for v in cfg.valves))
    u1 = np.full(4, 6.0)
    p = (2.5e5, 2.5e5)
    m0 = build_plant(cfg, blocked=True)
    d0 = np.asarray(m0.rhs(m0.initial_state(*p, 0.0, u1), u1)).ravel()
    d1 = np.asarray(build_plant(strong, blocked=True).rhs(m0.initial_state(*p, 0.0, u1), u1)).ravel()
    assert d1[:2] == pytest.approx(1.2 * d0[:2], rel=1e-9)
    # a changed file is refused, naming it
    vj = tmp_path / "models" / "valve.json"
    vj.write_text(vj.read_text().replace('"park"', ' "park"', 1))
    with pytest.raises(InputError, match=r"fitted\.toml: valve_model\.sha256: .*valve\.json"):
        load_plant(tmp_path / "fitted.toml")


@pytest.mark.parametrize("section, changes, key", [
    ("friction", {"coulomb_N": 10.0, "stiction_N": 5.0}, "friction.stiction_N"),
    ("friction", {"coulomb_N": 10.0, "model": "dahl"}, "friction.model"),
    ("friction", {"stiction_N": 10.0}, "friction.coulomb_N"),
    ("friction", {"coulomb_N": 1.0, "bristle_stiffness_N_m": 1e6}, "friction.bristle_stiffness_N_m"),
    ("friction", {"coulomb_N": 1.0, "colomb_N": 2.0}, "friction.colomb_N"),
    ("heat", {"h_W_m2_K": -1.0}, "heat.h_W_m2_K"),
    ("leakage", {"piston_kg_s_Pa": -1e-10}, "leakage.piston_kg_s_Pa"),
    ("supply", {"volume_m3": 1e-9}, "supply.volume_m3"),
    ("geometry", {"rod_side": "left"}, "geometry.rod_side"),
    ("sensors", {"pressure_quantization_Pa": -5.0}, "sensors.pressure_quantization_Pa"),
    ("valves", {"spool_Hz": 1e4}, "valves[1].spool_Hz"),
    ("valves", {"hysteresis_V": "0.2"}, "valves[1].hysteresis_V"),
    ("valve_model", {"file": "missing.json", "sha256": "0" * 64}, "valve_model.file"),
])
def test_a_bad_option_is_one_error_naming_its_key(section: str, changes: dict, key: str) -> None:
    d = PlantConfig().to_dict()
    if section == "valves":
        d["valves"][1].update(changes)
    else:
        d.setdefault(section, {}).update(changes)
    with pytest.raises(InputError) as err:
        plant_from_dict(d, "rig.toml", warn=False)
    assert str(err.value).startswith(f"rig.toml: {key}: ") and "\n" not in str(err.value)


def test_the_run_time_plant_takes_the_options_as_constants() -> None:
    cfg = QUIET.with_changes(friction={"coulomb_N": 6.0, "stiction_N": 8.0}, heat={"h_W_m2_K": 30.0})
    traj = scan_trajectory(ts=cfg.timing.ts_s)
    ext = traj.to_frame()[list(SimpleCascade.ext_names)].to_numpy()[:300]
    kw = dict(x0_m=float(traj.position[0]), noise=False, compiled=False)
    a = simulate(SimpleCascade(), ext, cfg, **kw).frame
    b = simulate(SimpleCascade(), ext, cfg, max_delay_s=0.012, **kw).frame
    for col in ("true_p1_Pa", "true_xp_m"):
        np.testing.assert_allclose(b[col], a[col], rtol=1e-9, atol=1e-12)
    assert not np.allclose(a["true_xp_m"], simulate(SimpleCascade(), ext, QUIET, **kw).frame["true_xp_m"])
