"""pneuid robustness: the plant set, a fragile and a robust controller, determinism, the CLI and its errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.robustness import load_tolerances, perturbed_plant, plant_set, robustness
from pneuid.tuning.model import DesignModel


def _tol(tmp_path: Path, text: str, name: str = "tol.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_plant_set_has_nominal_corners_and_seeded_samples(tmp_path: Path) -> None:
    tol = _tol(tmp_path, "[mass_kg]\nrel = 0.1\n[valve_delay_s]\nabs = [0.0, 0.002]\n")
    ranges = load_tolerances(tol, PlantConfig())
    assert [(r.name, r.low, r.high) for r in ranges] == [("mass_kg", pytest.approx(9.0), pytest.approx(11.0)),
                                                          ("valve_delay_s", 0.008, pytest.approx(0.010))]
    a, b, c = plant_set(ranges, 5, seed=3), plant_set(ranges, 5, seed=3), plant_set(ranges, 5, seed=4)
    assert a == b and a != c
    labels = [p[1] for p in a.plants]
    assert labels[:7] == ["nominal", "mass_kg low", "mass_kg high", "valve_delay_s low", "valve_delay_s high",
                          "all low", "all high"]
    assert len(labels) == 7 + 5
    for _, _, v in a.plants[7:]:
        assert 9.0 <= v["mass_kg"] <= 11.0 and 0.008 <= v["valve_delay_s"] <= 0.010
    p = perturbed_plant(PlantConfig(), {"valve_gain": 1.2, "supply_Pa": 550e3, "valve_delay_s": 0.009})
    assert p.valves[0].c_max_m3_s_Pa == pytest.approx(1.2 * PlantConfig().valves[0].c_max_m3_s_Pa)
    assert p.p_supply == pytest.approx(550e3) and p.timing.valve_delay_s == pytest.approx(0.009)


def test_a_fitted_valve_models_standard_errors_join_the_set(tmp_path: Path) -> None:
    ranges = load_tolerances(_tol(tmp_path, "[fit]\nsigmas = 3\n[mass_kg]\nrel = 0.1\n"), PlantConfig(),
                             {"delay": 2e-5, "lag": 3e-5})
    by = {r.name: r for r in ranges}
    assert by["fit_delay_s"].high == pytest.approx(6e-5) and by["fit_lag_s"].low == pytest.approx(-9e-5)


@pytest.mark.parametrize("text, where", [
    ("[mass_kg]\nrel = -0.1\n", "[mass_kg].rel"),
    ("[mass_kg]\nabs = [2.0, 1.0]\n", "[mass_kg].abs"),
    ("[mass]\nrel = 0.1\n", "[mass]"),
    ("[mass_kg]\nrel = 0.1\nabs = 1.0\n", "[mass_kg]"),
    ("[mass_kg]\nrelative = 0.1\n", "[mass_kg].relative"),
    ("[mass_kg]\nrel = 1.5\n", "[mass_kg].rel"),
    ("[fit]\nsigmas = -1\n", "[fit].sigmas"),
])
def test_bad_tolerance_files_are_one_input_error(tmp_path: Path, text: str, where: str) -> None:
    tol = _tol(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_tolerances(tol, PlantConfig())
    assert str(tol) in str(exc.value) and where in str(exc.value)


def test_a_fragile_controller_is_shown_failing(tuned_presets: dict, tmp_path: Path) -> None:
    # case3 is tuned to PM 35°, GM 6 dB on the 8 ms delay; 3 ms more delay takes its pressure loops past that.
    spec = tuned_presets["case3"].spec
    r = robustness(spec, PlantConfig(), tolerances=_tol(tmp_path, "[valve_delay_s]\nabs = [0.0, 0.003]\n"),
                   samples=2, seed=0, jobs=1)
    assert r.stable_fraction < 1.0
    assert r.rows[0]["label"] == "nominal" and r.rows[0]["stable"]
    high = next(row for row in r.rows if row["label"] == "valve_delay_s high")
    assert not high["stable"]
    worst = r.worst()
    assert not worst["by_gain_margin"]["stable"] and not worst["by_phase_margin"]["stable"]
    text = r.report()
    assert "UNSTABLE" in text and "valve_delay_s high" in text


def test_a_robust_controller_on_a_small_set_is_all_stable_and_deterministic(tuned_presets: dict,
                                                                           tmp_path: Path) -> None:
    spec = tuned_presets["case3"].spec
    tol = _tol(tmp_path, "[mass_kg]\nrel = 0.05\n[valve_gain]\nrel = 0.03\n")
    a = robustness(spec, PlantConfig(), tolerances=tol, samples=2, seed=5, jobs=1)
    assert a.stable_fraction == 1.0 and a.scan_ok_fraction == 1.0
    assert len(a.rows) == 1 + 4 + 2 + 2
    b = robustness(spec, PlantConfig(), tolerances=tol, samples=2, seed=5, jobs=2)  # worker processes
    pd.testing.assert_frame_equal(a.to_frame(), b.to_frame())
    assert a.to_dict() == b.to_dict()


def test_cli_writes_the_files_and_refuses_a_bad_tolerance_file(tuned_presets: dict, tmp_path: Path) -> None:
    ctl = tmp_path / "case3.toml"
    tuned_presets["case3"].save(ctl)
    tol = _tol(tmp_path, "[mode_Hz]\nrel = 0.05\n")
    out = tmp_path / "rob"
    r = CliRunner().invoke(main, ["robustness", "--controller", str(ctl), "--tolerances", str(tol),
                                  "--samples", "1", "--jobs", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "stable (sampled cascade): 100.0 %" in r.output
    for name in ("robustness.json", "robustness_plants.csv", "robustness_hist.png", "robustness_vs_parameters.png"):
        assert (out / name).stat().st_size > 0
    d = json.loads((out / "robustness.json").read_text())
    assert d["stable_fraction"] == 1.0 and d["plants"]["total"] == 4
    assert len(pd.read_csv(out / "robustness_plants.csv")) == 4
    bad = _tol(tmp_path, "[mode_Hz]\nrel = -0.05\n", "bad.toml")
    r = CliRunner().invoke(main, ["robustness", "--controller", str(ctl), "--tolerances", str(bad),
                                  "--out", str(tmp_path / "rob2")])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "bad.toml" in lines[0] and "[mode_Hz].rel" in lines[0] and "negative" in lines[0]


def _stage_fit_json(tmp_path: Path, parameters: dict, name: str = "stage.json") -> Path:
    path = tmp_path / name
    path.write_text(json.dumps({"format": "pneuid.stage_fit", "version": 1, "parameters": parameters}))
    return path


def test_a_stage_fit_file_gives_the_standard_errors_the_plant_set_can_use(tmp_path: Path) -> None:
    from pneuid.robustness import load_stage_stderr

    fit = _stage_fit_json(tmp_path, {
        "mass_kg": {"value": 9.95, "stderr": 0.05, "unit": "kg", "vary": True},
        "viscous_N_s_m": {"value": 19.3, "stderr": 0.16, "unit": "N·s/m", "vary": True},
        "mode_Hz": {"value": 80.0, "stderr": None, "unit": "Hz", "vary": False},  # held: no σ
        "mode_zeta": {"value": 0.021, "stderr": 0.0007, "unit": "", "vary": True},
        "piston_fraction": {"value": 0.1, "stderr": 0.003, "unit": "", "vary": True},  # not in the plant set
        "bias1_Pa": {"value": 150.0, "stderr": 60.0, "unit": "Pa", "vary": True},  # not in the plant set
    })
    assert load_stage_stderr(fit) == {"mass_kg": 0.05, "viscous_N_s_m": 0.16, "mode_zeta": 0.0007}
    with pytest.raises(InputError, match="not a fit-stage result"):
        load_stage_stderr(_tol(tmp_path, "{}", "other.json"))
    bad = _stage_fit_json(tmp_path, {"mass_kg": {"value": 10.0, "stderr": -1.0}}, "bad.json")
    with pytest.raises(InputError, match=r"parameters\.mass_kg\.stderr: must be a number"):
        load_stage_stderr(bad)


def test_cli_takes_a_stage_fit_into_the_plant_set(tuned_presets: dict, tmp_path: Path) -> None:
    ctl = tmp_path / "case3.toml"
    tuned_presets["case3"].save(ctl)
    tol = _tol(tmp_path, "[fit]\nsigmas = 2\n[mode_Hz]\nrel = 0.05\n")
    fit = _stage_fit_json(tmp_path, {"mass_kg": {"value": 10.0, "stderr": 0.25, "unit": "kg", "vary": True}})
    out = tmp_path / "rob"
    r = CliRunner().invoke(main, ["robustness", "--controller", str(ctl), "--tolerances", str(tol),
                                  "--stage-fit", str(fit), "--samples", "0", "--jobs", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    ranges = {d["name"]: d for d in json.loads((out / "robustness.json").read_text())["ranges"]}
    assert set(ranges) == {"mode_Hz", "mass_kg"}
    nominal = PlantConfig().geometry.mass_kg
    assert (ranges["mass_kg"]["low"], ranges["mass_kg"]["high"]) == (pytest.approx(nominal - 0.5),
                                                                     pytest.approx(nominal + 0.5))
    bad = _stage_fit_json(tmp_path, {"mass_kg": {"stderr": "x"}}, "bad.json")
    r = CliRunner().invoke(main, ["robustness", "--controller", str(ctl), "--stage-fit", str(bad),
                                  "--out", str(tmp_path / "rob2")])
    assert r.exit_code == 1
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and "bad.json" in lines[0] and "parameters.mass_kg.stderr" in lines[0]
    assert not (tmp_path / "rob2").exists()


PERTURBED = {"mass_kg": 11.3, "valve_delay_s": 0.0087, "supply_Pa": 480e3, "temperature_K": 301.0,
             "mode_Hz": 74.0, "valve_gain": 0.93, "fit_lag_s": 2e-4}


def _perturbed() -> PlantConfig:
    return perturbed_plant(PlantConfig(), PERTURBED)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_run_time_plant_simulator_matches_the_constant_plant_one(tuned_presets: dict, compiled: bool) -> None:
    from pneuid.control.cascade import controller_for
    from pneuid.sim.simulator import simulate
    from pneuid.trajectory import scan_trajectory

    plant = _perturbed()
    ctl = controller_for(tuned_presets["case3"].spec, PlantConfig())
    traj = scan_trajectory(cycles=1, ts=plant.timing.ts_s)
    kw = {"x0_m": float(traj.position[0]), "seed": 3}
    ref = simulate(ctl, traj.to_frame(), plant, compiled=False, **kw)
    run = simulate(ctl, traj.to_frame(), plant, compiled=compiled, max_delay_s=0.0112, **kw)
    # Same equations, parameters as inputs instead of folded constants: equal to rounding (each
    # column to 1e-9 of its own scale; the compiled code runs with -ffast-math).
    assert list(run.frame.columns) == list(ref.frame.columns)
    for col in ref.frame.columns:
        want = ref.frame[col].to_numpy()
        scale = max(float(np.max(np.abs(want))), 1e-12)
        np.testing.assert_allclose(run.frame[col].to_numpy(), want, rtol=0.0, atol=1e-9 * scale, err_msg=col)
    assert run.frame["x_m"].equals(ref.frame["x_m"])
    # Another plant on the same compiled function gives another run (the parameters do reach it).
    other = simulate(ctl, traj.to_frame(), PlantConfig(), compiled=compiled, max_delay_s=0.0112, **kw)
    assert not other.frame["true_p1_Pa"].equals(run.frame["true_p1_Pa"])
    with pytest.raises(ValueError, match="beyond"):
        simulate(ctl, traj.to_frame().iloc[:30], plant, compiled=compiled, max_delay_s=0.0079, **kw)


def test_the_margins_are_the_tuners_verification_numbers(tuned_presets: dict) -> None:
    from pneuid.robustness import perturbed_model, verify_margins
    from pneuid.tuning.verify import verify_position, verify_pressure

    spec = tuned_presets["case3"].spec
    model = perturbed_model(PlantConfig(), None, PERTURBED)
    got = verify_margins(model, spec)
    want = dict(verify_pressure(model, spec.pressure, spec.predictor))
    want["position"] = verify_position(model, spec.position, spec.pressure, spec.predictor)
    for loop in ("pressure1", "pressure2", "position"):
        for key in ("stable", "phase_margin_deg", "gain_margin_db", "spectral_radius"):
            assert got[loop][key] == want[loop][key], (loop, key)


def test_the_set_on_the_compiled_simulator_gives_the_constant_plant_rows(tuned_presets: dict, tmp_path: Path) -> None:
    from pneuid.robustness import _Context, evaluate_plant

    from pneuid.sim import simulator

    spec = tuned_presets["case3"].spec
    tol = _tol(tmp_path, "[valve_delay_s]\nabs = [-0.0005, 0.001]\n[mass_kg]\nrel = 0.1\n")
    before = set(simulator._RUNS)
    r = robustness(spec, PlantConfig(), tolerances=tol, samples=3, seed=1, jobs=1)
    # Plants with different delays and masses share the run-time simulator (a whole chunk and a tail).
    assert len([k for k in set(simulator._RUNS) - before if k[0].runtime]) <= 2
    assert len({row["valve_delay_s"] for row in r.rows}) >= 5
    ctx = _Context(spec, None, PlantConfig(), None, 1, None)  # no max delay: the constant plant on the VM
    for row, (kind, label, values) in list(zip(r.rows, r.plants.plants))[::2]:
        ref = evaluate_plant(ctx, row["index"], kind, label, values)
        assert set(ref) == set(row)
        for k, v in ref.items():
            if k.startswith(("max_", "rms_")):
                assert row[k] == pytest.approx(v, rel=1e-9), (label, k)
            else:
                assert row[k] == v, (label, k)


def test_a_stage_fits_standard_errors_join_or_widen_the_ranges(tmp_path: Path) -> None:
    tol = _tol(tmp_path, "[fit]\nsigmas = 2\n[mass_kg]\nrel = 0.1\n")
    ranges = load_tolerances(tol, PlantConfig(), stage_stderr={"mass_kg": 0.05, "mode_Hz": 1.5,
                                                               "viscous_N_s_m": 0.0})
    by = {r.name: r for r in ranges}
    assert set(by) == {"mass_kg", "mode_Hz"}  # a zero σ adds nothing
    assert (by["mass_kg"].low, by["mass_kg"].high) == (pytest.approx(8.9), pytest.approx(11.1))
    assert (by["mode_Hz"].low, by["mode_Hz"].high) == (pytest.approx(77.0), pytest.approx(83.0))
    assert "stage fit" in by["mode_Hz"].source and "stage fit" in by["mass_kg"].source
    friction = load_tolerances(None, PlantConfig(), stage_stderr={"viscous_N_s_m": 3.0})
    assert [(r.name, r.low, r.high) for r in friction][-1] == ("viscous_N_s_m", pytest.approx(14.0),
                                                               pytest.approx(26.0))
    assert perturbed_plant(PlantConfig(), {"viscous_N_s_m": 14.0}).structure.viscous_N_s_m == 14.0
    damping = load_tolerances(None, PlantConfig(), stage_stderr={"mode_zeta": 0.001})
    assert [(r.name, r.low, r.high) for r in damping][-1] == ("mode_zeta", pytest.approx(0.018), pytest.approx(0.022))
    soft = perturbed_plant(PlantConfig(), {"mode_zeta": 0.035})
    assert soft.structure.mode_zeta == 0.035
    assert DesignModel.from_plant(soft, None).mech.mode_zeta == 0.035  # the sampled-loop check sees it too
    with pytest.raises(InputError, match="must be positive"):
        load_tolerances(_tol(tmp_path, "[mode_zeta]\nabs = 0.03\n"), PlantConfig())
    with pytest.raises(InputError, match="unknown parameter"):
        load_tolerances(None, PlantConfig(), stage_stderr={"mass": 0.1})
    with pytest.raises(InputError, match="negative friction"):
        load_tolerances(None, PlantConfig(), stage_stderr={"viscous_N_s_m": 20.0})
    with pytest.raises(InputError, match="must be a number"):
        load_tolerances(None, PlantConfig(), stage_stderr={"mode_Hz": -1.0})


STUDIES = Path(__file__).resolve().parents[1] / "studies"


def _run_study(out: Path, *args: str) -> dict:
    import importlib
    import sys

    sys.path.insert(0, str(STUDIES))
    try:
        mod = importlib.import_module("robustness_cases")
        assert mod.main(["--quick", "--out", str(out), *args]) == 0
    finally:
        sys.path.remove(str(STUDIES))
    return json.loads((out / "robustness" / "robustness_cases.json").read_text())


def _check_fragile_fails(d: dict, table: pd.DataFrame) -> None:
    case3, fragile = d["cases"]["case3"], d["cases"]["fragile"]
    # Both stable on the nominal plant; the fragile design loses plants of the set that case 3 keeps.
    assert case3["nominal"]["stable"] and fragile["nominal"]["stable"]
    assert fragile["stable_fraction"] < case3["stable_fraction"] - 0.1
    assert set(case3["unstable"]) < set(fragile["unstable"])
    assert "valve_gain high" in fragile["unstable"] and "valve_gain high" not in case3["unstable"]
    assert not fragile["worst"]["by_gain_margin"]["stable"]
    assert table.loc["fragile", "nominal_gm_db"] < table.loc["case3", "nominal_gm_db"] - 2.0
    assert table.loc["fragile", "worst_by_gain_margin"] == fragile["worst"]["by_gain_margin"]["label"]


@pytest.mark.slow
def test_robustness_study_quick(tuned_presets: dict, tmp_path: Path) -> None:
    # The study reads case 3 from the table studies' folder when it is there: give it the session's.
    tuned_presets["case3"].save(tmp_path / "paper" / "controller_case3.toml")
    d = _run_study(tmp_path, "--cases", "case3,fragile")
    out = tmp_path / "robustness"
    table = pd.read_csv(out / "robustness_cases.csv", index_col="case")
    assert list(table.index) == ["case3", "fragile"] and list(d["cases"]) == ["case3", "fragile"]
    assert d["cases"]["case3"]["source"].startswith("read from")
    assert d["tolerances"] == "robustness_cases.toml" and {r["name"] for r in d["ranges"]} == {
        "valve_delay_s", "mass_kg", "supply_Pa", "temperature_K", "mode_Hz", "valve_gain"}
    n = 1 + 2 * 6 + 2 + 2  # nominal, corners, all low/high, quick mode's Monte Carlo plants
    assert (table["plants"] == n).all()
    _check_fragile_fails(d, table)
    assert (out / "robustness_cases.png").stat().st_size > 10_000
    for case in ("case3", "fragile"):
        assert len(pd.read_csv(out / case / "robustness_plants.csv")) == n


@pytest.mark.slow
def test_robustness_study_quick_with_beyond(tmp_path: Path) -> None:
    d = _run_study(tmp_path)
    table = pd.read_csv(tmp_path / "robustness" / "robustness_cases.csv", index_col="case")
    assert list(table.index) == ["case3", "beyond", "fragile"]
    assert d["cases"]["beyond"]["source"].startswith("tuned") and d["cases"]["beyond"]["nominal"]["stable"]
    _check_fragile_fails(d, table)
