"""fit-stage: recovery of a known stage, its uncertainty, the identifiability error and the command line.

The truth is controlled two ways. The staged fit (the default) is checked on runs of the true
simulation plant (ISO 6358 valves, polytropic chambers, the 0.3 ms sensor lag, biases, noise:
:func:`pneuid.sim.simulator.simulate` with the free-run recipe of :mod:`pneuid.sim.excite`), with a
Bernstein valve model fitted to the plant's valves (:func:`pneuid.identify.synth.plant_valve_model`)
held. The joint fit is checked on runs made by its own model
(:func:`pneuid.identify.synth.simulate_stage_model_run`), so that a noise-free fit must give the
truth back.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig, load_plant
from pneuid.errors import IdentifiabilityError, InputError
from pneuid.identify.mechanics import CHAMBER_NAMES, StagedPlantKernel, measured_force, propagated_covariance
from pneuid.identify.stage import (GLOBAL_NAMES, _nrmse, fit_stage, prepare_segments, prepare_staged_segments,
                                   stage_kernel, valve_flow_error)
from pneuid.identify.synth import plant_valve_model, simulate_stage_model_run
from pneuid.sim.excite import ExcitedCascade, stage_excitation
from pneuid.sim.interface import CommandSequence
from pneuid.sim.simulator import simulate

DATA = Path(__file__).resolve().parents[1] / "datasets"
TRUTH = {"mass_kg": 10.0, "viscous_N_s_m": 20.0, "coulomb_N": 2.0, "polytropic_n": 1.2, "mode_Hz": 80.0,
         "mode_zeta": 0.02, "piston_fraction": 0.1, "bias1_Pa": 150.0, "bias2_Pa": -100.0}
# Start 10-30 % away from the truth, biases at zero.
START = PlantConfig().with_changes(geometry={"mass_kg": 12.0},
                                   structure={"viscous_N_s_m": 15.0, "mode_Hz": 72.0, "mode_zeta": 0.03,
                                              "piston_fraction": 0.13},
                                   conditions={"polytropic_n": 1.1}, sensors={"pressure_bias_Pa": (0.0, 0.0)})


@pytest.fixture(scope="module")
def valve():  # noqa: ANN201
    return plant_valve_model(PlantConfig())


@pytest.fixture(scope="module")
def bench_valve(valve):  # noqa: ANN001, ANN201
    # What fit-valve reports for these valves: its chambers have no sensor lag, so its delay carries
    # the sensor's 0.3 ms (bench_01: 8.27 ms for the plant's 8 ms), which the staged chambers take off.
    return dataclasses.replace(valve, transport_delay_s=valve.transport_delay_s
                               + PlantConfig().sensors.pressure_lag_s)


@pytest.fixture(scope="module")
def ext():  # noqa: ANN201
    # Two scans (two speeds: Coulomb against viscous) under a 5 → 150 Hz sweep (the mode): ≈2.6 s.
    return stage_excitation("train", stroke_m=0.04, speeds=(0.1, 0.25))


@pytest.fixture(scope="module")
def clean_run(valve, ext):  # noqa: ANN001, ANN201
    return simulate_stage_model_run(valve, TRUTH, ext, PlantConfig(), controller=ExcitedCascade())


@pytest.fixture(scope="module")
def clean_fit(clean_run, valve):  # noqa: ANN001, ANN201
    # The run from rest as one stretch (the default cuts it into 0.25 s segments: a slow test).
    return fit_stage([clean_run], valve, start=START, segment_s=None, method="joint")


@pytest.mark.slow
def test_joint_noise_free_recovers_every_parameter_to_1e3(clean_fit) -> None:  # noqa: ANN001
    for name in GLOBAL_NAMES:
        got, want = clean_fit.value(name), TRUTH[name]
        assert abs(got - want) <= 1e-3 * abs(want), (name, got, want)
    assert all(clean_fit.params[n].at_bound(1e-5) is None for n in GLOBAL_NAMES)
    assert max(max(v.values()) for v in clean_fit.nrmse.values()) < 1e-6


def test_result_object_and_plant_file_round_trip(staged_clean, tmp_path: Path) -> None:  # noqa: ANN001
    fit = staged_clean
    frame = fit.to_frame()
    assert list(frame.index[:len(GLOBAL_NAMES)]) == list(GLOBAL_NAMES)
    assert np.isfinite(frame.loc["mass_kg", "stderr"])
    d = fit.to_dict()
    assert d["parameters"]["mode_Hz"]["value"] == pytest.approx(80.0, rel=1e-3)
    assert d["stats"]["method"] == "staged"
    assert "mass_kg" in fit.report()
    # The verdict and what it rests on travel with the result (docs/design.md §5.6).
    assert d["adequate"] is fit.adequate and d["adequacy"]["residuals"][2]["output"] == "x"
    assert d["correlation"]["names"][0] == "mass_kg"
    # One block at the end; this fit (noise-free, 0.1 % NRMSE) is adequate.
    assert fit.report().rpartition("\n\n")[2].startswith("adequate = true") and fit.adequate
    path = fit.save(tmp_path / "plant.toml")
    text = path.read_text()
    assert f"# adequate = {'true' if fit.adequate else 'false'}" in text.splitlines()
    plant = load_plant(path)
    assert plant.geometry.mass_kg == pytest.approx(TRUTH["mass_kg"], rel=1e-3)
    assert plant.structure.viscous_N_s_m == pytest.approx(TRUTH["viscous_N_s_m"], rel=1e-3)
    assert plant.structure.mode_Hz == pytest.approx(TRUTH["mode_Hz"], rel=1e-3)
    assert plant.conditions.polytropic_n == pytest.approx(fit.value("polytropic_n"), rel=1e-12)
    assert plant.sensors.pressure_bias_Pa == pytest.approx((fit.value("bias1_Pa"), fit.value("bias2_Pa")))
    # The valves' timing is the valve model's: its delay less the sensor lag the plant simulates, and
    # each valve's fitted lag; the rest of the valves and the timing are the start plant's.
    assert plant.timing.valve_delay_s == pytest.approx(fit.valve.transport_delay_s - 3e-4, abs=1e-15)
    assert [v.lag_s for v in plant.valves] == [fit.value(n) for n in
                                               ("lag_u1_in_s", "lag_u1_out_s", "lag_u2_in_s", "lag_u2_out_s")]
    assert [dataclasses.replace(v, lag_s=0.0) for v in plant.valves] == [dataclasses.replace(v, lag_s=0.0)
                                                                         for v in START.valves]
    assert dataclasses.replace(plant.timing, valve_delay_s=0.0) == dataclasses.replace(START.timing, valve_delay_s=0.0)
    pngs = fit.plot(tmp_path / "plots")
    assert [p.name for p in pngs] == ["stage_run1.png", "residuals.png"] and pngs[0].stat().st_size > 10_000


def _loader_knows(table: str, content: dict) -> bool:
    """Whether this pneuid's plant loader reads ``[table]`` (the plant format gains it separately)."""
    from pneuid.config import plant_from_dict

    try:
        plant_from_dict({table: content}, "probe", warn=False)
    except InputError:
        return False
    return True


def test_plant_file_names_the_valve_model_and_the_coulomb_force(staged_clean, bench_valve, tmp_path: Path) -> None:  # noqa: ANN001
    import hashlib
    import tomllib

    fit = dataclasses.replace(staged_clean, params=staged_clean.params.copy())
    fit.params["coulomb_N"].value = 2.5  # as a rig with seal friction gives it
    (tmp_path / "models").mkdir()
    (tmp_path / "plants").mkdir()
    fit.valve_file = bench_valve.save(tmp_path / "models" / "valve.json")
    path = fit.save(tmp_path / "plants" / "plant.toml")
    data = tomllib.loads(path.read_text())
    assert data["friction"] == {"coulomb_N": 2.5}
    vm = data["valve_model"]
    assert vm["file"] == "../models/valve.json"
    assert (path.parent / vm["file"]).resolve() == fit.valve_file.resolve()
    assert vm["sha256"] == hashlib.sha256(fit.valve_file.read_bytes()).hexdigest()
    assert data["timing"]["valve_delay_s"] == pytest.approx(bench_valve.transport_delay_s - 3e-4, abs=1e-15)
    assert "not a key of the plant format" not in path.read_text()
    # Read back by the plant loader once it knows the tables.
    if _loader_knows("friction", data["friction"]) and _loader_knows("valve_model", vm):
        plant = load_plant(path)
        assert plant.geometry.mass_kg == pytest.approx(fit.value("mass_kg"))


def test_fix_takes_every_name_the_messages_suggest(valve) -> None:  # noqa: ANN001
    from pneuid.identify.stage import STAGED_FIXABLE

    assert {"bias_mean_Pa", "force_offset_N", "lag_u1_in_s"} <= set(STAGED_FIXABLE)
    # Accepted: the fit goes on to the runs (and refuses the blocked one).
    for name in ("bias_mean_Pa", "force_offset_N", "lag_u2_out_s", "bias1_Pa"):
        with pytest.raises(InputError, match="x_m: a blocked-piston run"):
            fit_stage([DATA / "bench_01.csv"], valve, fix={name: 0.0})
    with pytest.raises(InputError, match="bias_mean_Pa: a parameter of the staged fit"):
        fit_stage([DATA / "stage_01.csv"], valve, fix={"bias_mean_Pa": 0.0}, method="joint")


def test_mass_message_says_what_the_runs_show() -> None:
    from pneuid.data import load_run
    from pneuid.identify import stage

    try:
        stage._MOTION = stage._motion([load_run(DATA / "stage_01.csv")])
        with pytest.raises(IdentifiabilityError) as info:
            stage._raise_undetermined(["mass_kg", "bias_mean_Pa"])
    finally:
        stage._MOTION = None
    msg = str(info.value)
    assert "needs the stage accelerated" not in msg and "\n" not in msg
    assert "although the runs move (±32 mm, up to 0.28 m/s)" in msg and "stands still" in msg and " 3 % of" in msg
    assert "--fix NAME=VALUE" in msg
    # Without motion the old reason stands.
    with pytest.raises(IdentifiabilityError, match="a run without motion cannot give it"):
        stage._raise_undetermined(["mass_kg"])


def test_a_lag_shorter_than_half_a_substep_is_taken_as_a_pure_delay(valve) -> None:  # noqa: ANN001
    from pneuid.data import load_run
    from pneuid.identify.stage import _usable_lag

    run = load_run(DATA / "stage_01.csv")
    tiny = dataclasses.replace(valve, transport_delay_s=0.0102, lag_s=2.9e-5)
    got, note = _usable_lag(tiny, [run], 4)
    assert got.lag_s == 0.0 and got.transport_delay_s == pytest.approx(0.0102 + 2.9e-5, abs=1e-15)
    assert "shorter than half a model sub-step (0.125 ms)" in note and "pure delay of 10.229 ms" in note
    same, none = _usable_lag(valve, [run], 4)
    assert same is valve and none is None


@pytest.mark.slow
def test_fit_stage_with_a_tiny_valve_lag_ends_without_overflow(valve, clean_true_run) -> None:  # noqa: ANN001
    import warnings

    tiny = dataclasses.replace(valve, transport_delay_s=valve.transport_delay_s + 3e-4 + 2.0e-3 - 2.9e-5,
                               lag_s=2.9e-5)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        fit = fit_stage([clean_true_run], tiny, start=START, segment_s=None)
    assert "shorter than half a model sub-step" in fit.warnings[0]
    assert fit.value("mass_kg") == pytest.approx(TRUTH["mass_kg"], rel=2e-2)


def _z_scores(valve, ext, seeds) -> np.ndarray:  # noqa: ANN001
    z = []
    for seed in seeds:
        run = simulate_stage_model_run(valve, TRUTH, ext, PlantConfig(), noise_Pa=200.0, noise_m=1e-7, seed=seed,
                                       controller=ExcitedCascade())
        fit = fit_stage([run], valve, start=START, segment_s=None, method="joint")
        for n in GLOBAL_NAMES:
            p = fit.params[n]
            assert p.stderr is not None and math.isfinite(p.stderr) and p.stderr > 0, n
            z.append((p.value - TRUTH[n]) / p.stderr)
    return np.asarray(z)


@pytest.mark.slow
def test_joint_noise_free_segmented_fit_recovers_every_parameter(clean_run, valve) -> None:  # noqa: ANN001
    fit = fit_stage([clean_run], valve, start=START, method="joint")
    assert fit.stats["segments"] == 10
    for name in GLOBAL_NAMES:
        assert abs(fit.value(name) - TRUTH[name]) <= 1e-3 * abs(TRUTH[name]), name


@pytest.mark.slow
def test_joint_with_noise_the_errors_match_the_reported_uncertainty(valve, ext) -> None:  # noqa: ANN001
    # One seed, nine parameters: if the standard errors are right the rms z-score is √(χ²₉/9),
    # inside [0.35, 1.7] with 99.5 % probability (the reported error is the larger of the white
    # and batch-means estimates, so it leans low rather than high).
    z = _z_scores(valve, ext, [11])
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.35 <= rms <= 1.7, (rms, z)
    assert np.max(np.abs(z)) < 4.0, z


@pytest.mark.slow
def test_joint_with_noise_rms_z_score_over_seeds_is_near_one(valve, ext) -> None:  # noqa: ANN001
    # 4 seeds × 9 parameters: √(χ²₃₆/36) lies in [0.7, 1.3] with 99 % probability.
    z = _z_scores(valve, ext, [1, 2, 3, 4])
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.6 <= rms <= 1.4, (rms, z)


@pytest.mark.slow
def test_joint_run_without_motion_cannot_give_the_mass(valve) -> None:  # noqa: ANN001
    # Every valve closed for 1 s: the pressures hold and the stage stays where it is.
    closed = pd.DataFrame(np.zeros((1000, 4)), columns=list(CommandSequence.ext_names))
    run = simulate_stage_model_run(valve, TRUTH, closed, PlantConfig(), controller=CommandSequence(), x0_m=0.01)
    assert np.ptp(run.data["x_m"].to_numpy()) < 1e-9
    with pytest.raises(IdentifiabilityError) as info:
        fit_stage([run], valve, start=START, segment_s=None, method="joint")
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("the data cannot determine mass_kg, viscous_N_s_m, coulomb_N, polytropic_n, mode_Hz")
    assert "a run without motion cannot give it" in msg


def test_blocked_run_and_unknown_fix_are_input_errors(valve, clean_run) -> None:  # noqa: ANN001
    with pytest.raises(InputError, match="x_m: a blocked-piston run"):
        fit_stage([DATA / "bench_01.csv"], valve)
    with pytest.raises(InputError, match="not a fit-stage parameter"):
        fit_stage([clean_run], valve, fix={"mass": 10.0})


def test_cli_bad_input_is_one_line(tmp_path: Path, valve) -> None:  # noqa: ANN001
    vpath = valve.save(tmp_path / "valve.json")
    r = CliRunner().invoke(main, ["fit-stage", str(DATA / "bench_01.csv"), "--valve", str(vpath),
                                  "--out", str(tmp_path / "plant.toml")])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bench_01.csv: x_m: a blocked-piston run" in lines[0]
    # Never over an input.
    r = CliRunner().invoke(main, ["fit-stage", str(DATA / "stage_01.csv"), "--valve", str(vpath),
                                  "--out", str(vpath)])
    assert r.exit_code != 0 and not (tmp_path / "plant.toml").exists()
    assert vpath.read_text().startswith("{")


@pytest.mark.slow
def test_cli_end_to_end_on_bundled_data(tmp_path: Path) -> None:
    """fit-valve → fit-stage → the plant file, read by load_plant, on the bundled logs alone."""
    valve = tmp_path / "valve.json"
    r = CliRunner().invoke(main, ["fit-valve", str(DATA / "bench_01.csv"), "--out", str(valve)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "plant.toml"
    r = CliRunner().invoke(main, ["fit-stage", str(DATA / "stage_01.csv"), "--valve", str(valve),
                                  "--validate", str(DATA / "stage_02.csv"), "--out", str(out),
                                  "--plot", str(tmp_path / "plots"), "--json", str(tmp_path / "stage.json")])
    assert r.exit_code == 0, r.output
    assert "[held out]" in r.output
    # The verdict ends the output; the bundled runs give an adequate model (docs/design.md §5.6).
    assert r.output.rstrip().rpartition("\n\n")[2].startswith("adequate = true")
    assert (tmp_path / "plots" / "residuals.png").stat().st_size > 10_000
    import tomllib

    from pneuid.config import plant_from_dict

    data = tomllib.loads(out.read_text())
    assert data["valve_model"]["file"] == "valve.json" and len(data["valve_model"]["sha256"]) == 64
    assert "# adequate = true" in out.read_text().splitlines()
    # Read by the plant loader once it knows [valve_model] (and [friction]); until then without them.
    known = all(_loader_knows(t, data[t]) for t in ("valve_model", "friction") if t in data)
    plant = load_plant(out) if known else plant_from_dict(
        {k: v for k, v in data.items() if k not in ("valve_model", "friction")}, str(out))
    truth = load_plant(DATA / "true_plant.toml")
    # The valves' timing is the valve model's (fit-valve's 8.27 ms less the 0.3 ms sensor lag).
    assert plant.timing.valve_delay_s == pytest.approx(truth.timing.valve_delay_s, abs=1e-4)
    fitted = json.loads((tmp_path / "stage.json").read_text())["parameters"]
    # The staged fit (the default) keeps the valve model out of the mechanics: the mass, the
    # friction and the structural mode lie within three reported standard errors of the truth.
    want = {"mass_kg": truth.geometry.mass_kg, "viscous_N_s_m": truth.structure.viscous_N_s_m,
            "mode_Hz": truth.structure.mode_Hz, "mode_zeta": truth.structure.mode_zeta,
            "piston_fraction": truth.structure.piston_fraction}
    for name, value in want.items():
        p = fitted[name]
        assert p["at_bound"] is None and p["stderr"] > 0, name
        assert abs(p["value"] - value) <= 3.0 * p["stderr"], (name, p, value)
    assert plant.structure.mode_Hz == pytest.approx(fitted["mode_Hz"]["value"])
    # n comes from the chambers, where the Bernstein valve model meets the ISO 6358 valves: it is
    # off by about a tenth of a per cent, more than its standard error (docs/design.md §5.5).
    assert plant.conditions.polytropic_n == pytest.approx(truth.conditions.polytropic_n, rel=3e-3)
    # The biases: their difference from the mechanics, their mean from the chambers beside each
    # valve's own lag; both within three standard errors of the truth.
    for name, value in zip(("bias1_Pa", "bias2_Pa"), truth.sensors.pressure_bias_Pa):
        p = fitted[name]
        assert abs(p["value"] - value) <= 3.0 * p["stderr"], (name, p, value)
    assert (tmp_path / "plots" / "stage_stage_01.png").exists()
    assert (tmp_path / "plots" / "stage_stage_02.png").exists()
    # n's standard error has a valve-model part (from fit-valve's standard errors of the maps) beside
    # the statistical one, and covers n's error.
    n = fitted["polytropic_n"]
    assert n["stderr"] == pytest.approx(math.hypot(n["stderr_statistical"], n["stderr_valve_model"]))
    assert n["stderr_valve_model"] > n["stderr_statistical"] > 0
    assert abs(n["value"] - truth.conditions.polytropic_n) <= n["stderr"]
    assert "fit-valve's standard errors of the map's increments" in r.output
    # The held-out run simulated by the staged model (each valve's lag, the sensor lag) whole from
    # rest: p1, p2 within 0.5 % of their range (the joint model with the mean lag gave 0.62, 0.65 %).
    held = json.loads((tmp_path / "stage.json").read_text())["validation_nrmse"]["stage_02"]
    assert held["p1"] < 5e-3 and held["p2"] < 5e-3 and held["x"] < 1e-2, held


# --------------------------------------------------------------------------------------------------
# The staged fit (the default) on runs of the true simulation plant
AREA = PlantConfig().area
MECH_TRUTH = {"mass_kg": 10.0, "viscous_N_s_m": 20.0, "mode_Hz": 80.0, "mode_zeta": 0.02, "piston_fraction": 0.1,
              "force_offset_N": -AREA * (150.0 - (-100.0))}
"""The true plant's mechanics (datasets/true_plant.toml, PlantConfig's defaults) and the force offset
−A(β1 − β2) its sensor biases make."""


def _true_run(ext: pd.DataFrame, *, noise: bool, seed: int = 0, resolution_m: float | None = None):  # noqa: ANN202
    plant = PlantConfig() if resolution_m is None else \
        PlantConfig().with_changes(sensors={"encoder_resolution_m": resolution_m})
    res = simulate(ExcitedCascade(), ext, plant, seed=seed, noise=noise, x0_m=float(ext["x_ref_m"].iloc[0]))
    return res.to_run()


@pytest.fixture(scope="module")
def clean_true_run(ext):  # noqa: ANN001, ANN201
    # Noise-free: no pressure noise and an encoder fine enough (0.1 nm) that its quantisation does not
    # limit the mode's damping (the bundled 0.1 µm one leaves ζ_m a standard error of 0.4 %).
    return _true_run(ext, noise=False, resolution_m=1e-10)


@pytest.fixture(scope="module")
def staged_clean(bench_valve, clean_true_run):  # noqa: ANN001, ANN201
    return fit_stage([clean_true_run], bench_valve, start=START, segment_s=None)


@pytest.fixture(scope="module")
def accurate_valve():  # noqa: ANN201
    # A degree-(5, 5) map of the plant's valves (its delay as fit-valve reports it, as bench_valve):
    # its flow error against the ISO 6358 law is 0.11–0.21 % rms of the flow, as the degree-3 map's
    # 0.23–0.26 %, but shaped so that n sees far less of it (docs/design.md §5.5).
    v = plant_valve_model(PlantConfig(), (5, 5))
    return dataclasses.replace(v, transport_delay_s=v.transport_delay_s + PlantConfig().sensors.pressure_lag_s)


@pytest.fixture(scope="module")
def staged_accurate(accurate_valve, clean_true_run):  # noqa: ANN001, ANN201
    return fit_stage([clean_true_run], accurate_valve, start=START, segment_s=None)


def test_staged_noise_free_true_plant_recovers_every_parameter_to_1e3(staged_accurate, tmp_path: Path) -> None:  # noqa: ANN001
    # The target, fit-stage given an accurate valve model: n's error is the valve map's
    # (with the plant's own ISO 6358 law in the chambers it is 2e-6), so this checks fit-stage
    # itself; the degree-3 map's share is the next test's.
    fit = staged_accurate
    assert fit.stats["method"] == "staged" and fit.stats["sensor_lag_s"] == pytest.approx(3e-4)
    for name, want in MECH_TRUTH.items():
        got = fit.value(name)
        assert abs(got - want) <= 1e-3 * abs(want), (name, got, want)
    # The plant has no Coulomb friction: the fit ends on its zero bound (flagged, no standard error).
    assert fit.value("coulomb_N") < 1e-3
    assert fit.params["coulomb_N"].at_bound(1e-5) == "min"
    n_err = abs(fit.value("polytropic_n") - 1.2) / 1.2
    assert n_err <= 1e-3, n_err
    # Each valve's own lag, fitted beside n and β̄, recovers the plant's (2.0, 2.1, 1.9, 2.0 ms; the
    # valve model's one lag 2.0 ms); the two that differ from the common one come out nearer their own.
    plant_lags = [v.lag_s for v in PlantConfig().valves]
    for name, want in zip(("lag_u1_in_s", "lag_u1_out_s", "lag_u2_in_s", "lag_u2_out_s"), plant_lags):
        got = fit.value(name)
        assert abs(got - want) <= 0.02 * want, (name, got, want)
    for name, want in (("lag_u1_out_s", plant_lags[1]), ("lag_u2_in_s", plant_lags[2])):
        assert abs(fit.value(name) - want) < abs(fit.valve.lag_s - want), name
    # β1 − β2 is the mechanics' F_0, exact; the map's error moves both biases together.
    assert fit.value("bias1_Pa") - fit.value("bias2_Pa") == pytest.approx(250.0, rel=1e-3)
    assert -fit.value("force_offset_N") / AREA == pytest.approx(250.0, rel=1e-3)
    assert abs(fit.value("bias_mean_Pa") - 25.0) <= 400.0
    # The report and the plant file carry the staged result.
    text = fit.report()
    assert "model (staged)" in text and "force offset F_0" in text
    plant = load_plant(fit.save(tmp_path / "plant.toml"))
    assert plant.structure.mode_zeta == pytest.approx(0.02, rel=1e-3)
    assert plant.structure.piston_fraction == pytest.approx(0.1, rel=1e-3)
    assert plant.conditions.polytropic_n == pytest.approx(1.2, rel=1e-3)


def test_staged_noise_free_degree_3_valve_n_error_is_the_valve_models(staged_clean) -> None:  # noqa: ANN001
    # The degree-3 map (the fixture the other staged tests hold): the mechanics do not see it, and
    # n's error (2e-3) is what the map's flow error predicts, the valve-model part of its standard
    # error: each map's relative flow error (recorded by plant_valve_model) as a gain on that
    # valve, through n's sensitivity to the four gains.
    fit = staged_clean
    for name, want in MECH_TRUTH.items():
        assert abs(fit.value(name) - want) <= 1e-4 * abs(want), (name, fit.value(name), want)
    assert fit.stats["valve_flow_error"]["source"] == "the valve model's recorded flow error"
    assert fit.stats["valve_flow_error"]["per_valve"] == pytest.approx(fit.valve.fit["flow_error_rel"])
    parts = fit.stats["stderr_parts"]["polytropic_n"]
    err = fit.value("polytropic_n") - 1.2
    # Of the size of the valve model's part (measured: the error is 0.96 of it).
    assert 0.5 * parts["valve_model"] <= abs(err) <= 1.25 * parts["valve_model"], (err, parts)
    assert parts["valve_model"] > 3.0 * parts["statistical"], parts
    # The reported standard error is the root sum square of the two parts, for every chamber parameter.
    for name in ("polytropic_n", "bias_mean_Pa", "bias1_Pa", "bias2_Pa", "lag_u1_in_s", "lag_u2_out_s"):
        p, sp = fit.params[name], fit.stats["stderr_parts"][name]
        assert p.stderr == pytest.approx(math.hypot(sp["statistical"], sp["valve_model"]), rel=1e-9), name
    # The biases share β̄'s valve part (their difference is the mechanics'): within two of its errors.
    for name, want in zip(("bias1_Pa", "bias2_Pa"), (150.0, -100.0)):
        assert abs(fit.value(name) - want) <= 2.0 * fit.params[name].stderr, name
        assert fit.stats["stderr_parts"][name]["valve_model"] == pytest.approx(
            fit.stats["stderr_parts"]["bias_mean_Pa"]["valve_model"], rel=1e-9)
    # The mechanics' standard errors carry no valve part.
    assert "mass_kg" not in fit.stats["stderr_parts"]
    d = fit.to_dict()["parameters"]
    assert d["polytropic_n"]["stderr_valve_model"] == pytest.approx(parts["valve_model"])
    assert d["polytropic_n"]["stderr_statistical"] == pytest.approx(parts["statistical"])
    assert "stderr_valve_model" not in d["mass_kg"]
    text = fit.report()
    assert "statistical valve model" in " ".join(text.split()) and "as an unknown gain on that valve" in text


def _staged_fits(valve, ext, seeds) -> list:  # noqa: ANN001
    return [fit_stage([_true_run(ext, noise=True, seed=seed)], valve, start=START, segment_s=None) for seed in seeds]


def _mech_z(fits) -> np.ndarray:  # noqa: ANN001
    z = []
    for fit in fits:
        for n, want in MECH_TRUTH.items():
            p = fit.params[n]
            assert p.stderr is not None and math.isfinite(p.stderr) and p.stderr > 0, n
            z.append((p.value - want) / p.stderr)
    return np.asarray(z)


@pytest.mark.slow
def test_staged_with_noise_the_errors_match_the_reported_uncertainty(bench_valve, ext) -> None:  # noqa: ANN001
    # One seed, six parameters (M, b, f_m, ζ_m, φ, F_0): with right standard errors the rms z-score
    # is √(χ²₆/6), inside [0.3, 1.8] with 99.5 % probability.
    fits = _staged_fits(bench_valve, ext, [11])
    z = _mech_z(fits)
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.3 <= rms <= 1.8, (rms, z)
    assert np.max(np.abs(z)) < 4.0, z
    # n: its error is the valve map's bias, which the valve-model part of its standard error stands
    # for (the next tests); within two standard errors.
    p = fits[0].params["polytropic_n"]
    assert abs(p.value - 1.2) <= 2.0 * p.stderr, (p.value, p.stderr)


@pytest.fixture(scope="module")
def staged_noisy(bench_valve, ext):  # noqa: ANN001, ANN201
    return _staged_fits(bench_valve, ext, [1, 2, 3, 4])


@pytest.mark.slow
def test_staged_with_noise_rms_z_score_over_seeds_is_near_one(staged_noisy) -> None:  # noqa: ANN001
    # 4 seeds × 6 parameters: √(χ²₂₄/24) lies in [0.64, 1.38] with 99 % probability.
    z = _mech_z(staged_noisy)
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.64 <= rms <= 1.38, (rms, z)


@pytest.mark.slow
def test_staged_with_noise_n_z_score_counts_the_valve_model(staged_noisy) -> None:  # noqa: ANN001
    # n's error over the seeds is mostly the valve map's bias, the same in every seed: the rms z is
    # not √(χ²₄/4) but the bias over its valve-model standard error, so [0.5, 1.5] says that part
    # has the error's size (at most twice it, and covering it to 1.5 standard errors).
    z = np.array([(f.value("polytropic_n") - 1.2) / f.params["polytropic_n"].stderr for f in staged_noisy])
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.5 <= rms <= 1.5, (rms, z)


@pytest.mark.slow
def test_staged_flow_gain_sensitivity_is_the_refit_shift(bench_valve, clean_true_run, staged_clean) -> None:  # noqa: ANN001
    # The valve-model part rests on ∂θ/∂g_j from the Jacobian: fitting again with one map's flow
    # 0.2 % larger and smaller (u2_out, the valve n is most sensitive to) moves n and β̄ by that
    # much. The refits' central slope is 5-8 % below the Jacobian's: a refit also redoes the force
    # correction between samples with the changed map, which the sensitivity holds.
    moved = {}
    for g in (1.002, 0.998):
        maps = list(bench_valve.valves)
        maps[3] = dataclasses.replace(maps[3], coefficients=maps[3].coefficients * g)
        moved[g] = fit_stage([clean_true_run], dataclasses.replace(bench_valve, valves=tuple(maps)), start=START,
                             segment_s=None)
    for name in ("polytropic_n", "bias_mean_Pa"):
        k = staged_clean.stats["flow_gain_sensitivity"][name][3]
        slope = (moved[1.002].value(name) - moved[0.998].value(name)) / 0.004
        assert slope == pytest.approx(k, rel=0.15), (name, slope, k)


def test_staged_plant_model_tracks_the_true_plant_better_than_the_joint_model(bench_valve, clean_true_run,
                                                                             staged_clean) -> None:  # noqa: ANN001
    # The staged fit's NRMSE (fitted and held-out runs) simulates its own model: each valve's lag and
    # the sensor lag, the stage driven by the chambers' force. With the true plant's parameters it
    # follows a noise-free true-plant run from rest closer than the joint model (one lag, no sensor
    # lag, the valve model's delay) does.
    assert isinstance(staged_clean._kern, StagedPlantKernel)
    truth = {**MECH_TRUTH, **dict(zip(CHAMBER_NAMES, (1.2, 25.0, *(v.lag_s for v in PlantConfig().valves)))),
             "coulomb_N": 0.0, "bias1_Pa": 150.0, "bias2_Pa": -100.0}
    seg = prepare_staged_segments(clean_true_run, "run", bench_valve, 4, None, 3e-4)[0]
    kern = staged_clean._kern
    p0 = seg.meas[0, :2] - np.array([150.0, -100.0]) + seg.sensor_offset
    init = [p0[0], p0[1], seg.x0, 0.0, 0.0, 0.0]
    staged = _nrmse(kern.run(seg, np.array([truth[n] for n in kern.global_names] + init))[0], seg.meas)
    jseg = prepare_segments(clean_true_run, "run", bench_valve, 4, None)[0]
    joint = _nrmse(stage_kernel(bench_valve, 4).run(jseg, np.array([truth[n] for n in GLOBAL_NAMES] + init),
                                                    False)[0], jseg.meas)
    for k in ("p1", "p2", "x"):
        assert staged[k] < 0.7 * joint[k], (k, staged, joint)
    # The fitted run's NRMSE is that model's, with the fitted parameters.
    assert max(staged_clean.nrmse["run1"].values()) < 2e-3, staged_clean.nrmse


def test_valve_flow_error_sources(valve) -> None:  # noqa: ANN001
    # plant_valve_model records each map's error against the plant's law, RMS(q_map − q)/RMS(q).
    sig, source = valve_flow_error(valve)
    assert source == "the valve model's recorded flow error"
    np.testing.assert_allclose(sig, valve.fit["flow_error_rel"])
    assert np.all((sig > 1e-3) & (sig < 5e-3)), sig
    # fit-valve's record: the increments' standard errors, combined per valve as a gain's,
    # (Σ (δ/σ)²)^(−1/2); an increment without a standard error (held) does not count.
    pars = {"u1_in.d11": {"value": 2.0, "stderr": 0.02}, "u1_in.d12": {"value": 1.0, "stderr": 0.01},
            "u1_in.d10": {"value": 0.0, "stderr": None}}
    for name in ("u1_out", "u2_in", "u2_out"):
        pars[f"{name}.d21"] = {"value": 1.0, "stderr": 0.005}
    sig, source = valve_flow_error(valve.with_fit({"parameters": pars}))
    assert source.startswith("fit-valve")
    np.testing.assert_allclose(sig, [1.0 / math.sqrt(2 * 100.0**2), 0.005, 0.005, 0.005])
    # Nothing to go by: no valve-model part.
    assert valve_flow_error(valve.with_fit({})) is None
    with pytest.raises(InputError, match="fit.flow_error_rel: must be 4 numbers"):
        valve_flow_error(valve.with_fit({"flow_error_rel": [0.001, -0.002, 0.001, 0.001]}))


def test_staged_flow_error_argument_is_checked(valve, clean_run) -> None:  # noqa: ANN001
    with pytest.raises(InputError, match="one relative flow error ≥ 0, or four"):
        fit_stage([clean_run], valve, flow_error=[0.001, 0.002])
    with pytest.raises(InputError, match="one relative flow error ≥ 0, or four"):
        fit_stage([clean_run], valve, flow_error=-0.01)


def test_measured_force_undoes_the_sensor_lag() -> None:
    # A pressure difference sin(ωt) seen through the first-order lag τ: the reconstruction
    # S + τS′ gives the force back at the half-sub-step times.
    tau, w, dt = 3e-4, 2 * np.pi * 80.0, 1e-3
    t = np.arange(400) * dt
    phase = np.arctan(w * tau)
    lagged = np.sin(w * t - phase) / np.hypot(1.0, w * tau)
    force, _ = measured_force(t, 2e5 + 1e3 * lagged, np.full_like(t, 2e5), 1.0, tau, 4)
    tt = t[:, None] + np.arange(9)[None, :] / 8 * dt
    inner = slice(20, -20)  # away from the spline's end conditions
    err = force[inner] - 1e3 * np.sin(w * tt[inner])
    assert np.max(np.abs(err)) < 0.01 * 1e3
    ignored, _ = measured_force(t, 2e5 + 1e3 * lagged, np.full_like(t, 2e5), 1.0, 0.0, 4)
    assert np.max(np.abs(ignored[inner] - 1e3 * np.sin(w * tt[inner]))) > 10 * np.max(np.abs(err))


def test_propagated_covariance_is_the_first_order_shift_of_the_free_parameters() -> None:
    # Residuals r = y − J_f θ_f − J_h θ_h: a held θ_h off by δ moves the least-squares θ_f by K δ.
    rng = np.random.default_rng(0)
    Jf, Jh = rng.normal(size=(50, 2)), rng.normal(size=(50, 1))
    y = rng.normal(size=50)
    ls = lambda th_h: np.linalg.lstsq(Jf, y - Jh[:, 0] * th_h, rcond=None)[0]  # noqa: E731
    K = (ls(1.0) - ls(0.0))[:, None]
    cov = propagated_covariance(Jf, Jh, np.array([[4.0]]))
    np.testing.assert_allclose(cov, 4.0 * K @ K.T, rtol=1e-10)


def test_staged_run_without_motion_names_what_it_cannot_determine(valve) -> None:  # noqa: ANN001
    closed = pd.DataFrame(np.zeros((1000, 4)), columns=list(CommandSequence.ext_names))
    run = simulate_stage_model_run(valve, TRUTH, closed, PlantConfig(), controller=CommandSequence(), x0_m=0.01)
    with pytest.raises(IdentifiabilityError) as info:
        fit_stage([run], valve, start=START, segment_s=None)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("the data cannot determine mass_kg, viscous_N_s_m")
    assert "polytropic_n" in msg and "a run without motion cannot give it" in msg


@pytest.mark.slow
def test_staged_one_bias_held_and_the_common_lag(bench_valve, ext) -> None:  # noqa: ANN001
    # β1 held: β2 follows from the mechanics' F_0 (β1 − β2 = −F_0/A), so the chambers fit no bias;
    # --no-valve-lags holds the valve model's one lag for the four valves.
    run = _true_run(ext, noise=False, resolution_m=1e-10)
    fit = fit_stage([run], bench_valve, start=START, segment_s=None, fix={"bias1_Pa": 150.0}, valve_lags=False)
    assert fit.value("bias1_Pa") == 150.0 and not fit.params["bias1_Pa"].vary
    assert not fit.params["bias_mean_Pa"].vary
    assert fit.value("bias2_Pa") == pytest.approx(150.0 + fit.value("force_offset_N") / AREA, abs=1e-9)
    assert fit.value("bias2_Pa") == pytest.approx(-100.0, abs=0.25)
    assert fit.params["bias2_Pa"].stderr == pytest.approx(fit.params["force_offset_N"].stderr / AREA, rel=1e-6)
    for name in ("lag_u1_in_s", "lag_u1_out_s", "lag_u2_in_s", "lag_u2_out_s"):
        assert fit.value(name) == bench_valve.lag_s and not fit.params[name].vary, name
    assert fit.stats["valve_lags"] is False
    assert "valve lags T_j" not in fit.report()


def test_what_the_data_cannot_determine_is_held_at_the_start_plants_value(valve, monkeypatch) -> None:  # noqa: ANN001
    from pneuid.data import load_run
    from pneuid.errors import IdentifiabilityError as IdError
    from pneuid.identify import stage

    calls: list[dict] = []

    def fake_fit(runs, names, validate, valve, start, fix, *rest):  # noqa: ANN001, ANN002, ANN202
        calls.append(dict(fix))
        if len(calls) == 1:
            stage._raise_undetermined(["coulomb_N", "bias_mean_Pa"])
        if len(calls) == 2:
            # Holding those, the data cannot give a segment's initial state either: that stays an error.
            err = IdError("the data cannot determine the initial state of 1 run segment(s)")
            err.undetermined = ["p0.run#3.v"]
            raise err
        raise AssertionError("not reached")

    monkeypatch.setattr(stage, "_fit_stage", fake_fit)
    run = load_run(DATA / "stage_01.csv")
    with pytest.raises(IdError, match="initial state"):
        fit_stage([run], valve, start=START)
    # The second attempt held the two at the start plant's values (no Coulomb force in the plant format).
    assert calls[0] == {} and calls[1] == {"coulomb_N": 0.0, "bias_mean_Pa": 0.0}

    fitted = []

    def fake_fit2(runs, names, validate, valve, start, fix, *rest):  # noqa: ANN001, ANN002, ANN202
        if not fix:
            stage._raise_undetermined(["mode_zeta"])
        fitted.append(dict(fix))
        return stage.StageFit(stage.Parameters(), start, valve, {}, {}, {"runs": []}, [])

    monkeypatch.setattr(stage, "_fit_stage", fake_fit2)
    monkeypatch.setattr(stage, "stage_adequacy", lambda fit, held=(): ("verdict", tuple(held)))
    fit = fit_stage([run], valve, start=START)
    assert fitted == [{"mode_zeta": START.structure.mode_zeta}]
    assert fit.stats["held"] == ["mode_zeta"] and fit.adequacy == ("verdict", ("mode_zeta",))
    assert fit.warnings[0].startswith("held at the start plant's values (the data cannot determine them): mode_zeta = 0.03")
