"""fit-stage: recovery of a known stage, its uncertainty, the identifiability error and the command line.

The truth is controlled: runs made in closed loop by fit-stage's own model
(:func:`pneuid.identify.synth.simulate_stage_model_run`) with a valve model fitted to the
simulation plant's valves (:func:`pneuid.identify.synth.plant_valve_model`), which the fit then
holds; so the model structure matches the generator and a noise-free fit must give the truth back.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig, load_plant
from pneuid.errors import IdentifiabilityError, InputError
from pneuid.identify.stage import GLOBAL_NAMES, fit_stage
from pneuid.identify.synth import plant_valve_model, simulate_stage_model_run
from pneuid.sim.excite import ExcitedCascade, stage_excitation
from pneuid.sim.interface import CommandSequence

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
def ext():  # noqa: ANN201
    # Two scans (two speeds: Coulomb against viscous) under a 5 → 150 Hz sweep (the mode): ≈2.6 s.
    return stage_excitation("train", stroke_m=0.04, speeds=(0.1, 0.25))


@pytest.fixture(scope="module")
def clean_run(valve, ext):  # noqa: ANN001, ANN201
    return simulate_stage_model_run(valve, TRUTH, ext, PlantConfig(), controller=ExcitedCascade())


@pytest.fixture(scope="module")
def clean_fit(clean_run, valve):  # noqa: ANN001, ANN201
    # The run from rest as one stretch (the default cuts it into 0.25 s segments: a slow test).
    return fit_stage([clean_run], valve, start=START, segment_s=None)


def test_noise_free_recovers_every_parameter_to_1e3(clean_fit) -> None:  # noqa: ANN001
    for name in GLOBAL_NAMES:
        got, want = clean_fit.value(name), TRUTH[name]
        assert abs(got - want) <= 1e-3 * abs(want), (name, got, want)
    assert all(clean_fit.params[n].at_bound(1e-5) is None for n in GLOBAL_NAMES)
    assert max(max(v.values()) for v in clean_fit.nrmse.values()) < 1e-6


def test_result_object_and_plant_file_round_trip(clean_fit, tmp_path: Path) -> None:  # noqa: ANN001
    frame = clean_fit.to_frame()
    assert list(frame.index[:len(GLOBAL_NAMES)]) == list(GLOBAL_NAMES)
    assert np.isfinite(frame.loc["mass_kg", "stderr"])
    d = clean_fit.to_dict()
    assert d["parameters"]["mode_Hz"]["value"] == pytest.approx(80.0, rel=1e-3)
    assert "mass_kg" in clean_fit.report()
    path = clean_fit.save(tmp_path / "plant.toml")
    plant = load_plant(path)
    assert plant.geometry.mass_kg == pytest.approx(TRUTH["mass_kg"], rel=1e-3)
    assert plant.structure.viscous_N_s_m == pytest.approx(TRUTH["viscous_N_s_m"], rel=1e-3)
    assert plant.structure.mode_Hz == pytest.approx(TRUTH["mode_Hz"], rel=1e-3)
    assert plant.structure.mode_zeta == pytest.approx(TRUTH["mode_zeta"], rel=1e-3)
    assert plant.structure.piston_fraction == pytest.approx(TRUTH["piston_fraction"], rel=1e-3)
    assert plant.conditions.polytropic_n == pytest.approx(TRUTH["polytropic_n"], rel=1e-3)
    assert plant.sensors.pressure_bias_Pa[0] == pytest.approx(150.0, rel=1e-3)
    # What was not fitted is the start plant's.
    assert plant.valves == START.valves and plant.timing == START.timing
    pngs = clean_fit.plot(tmp_path / "plots")
    assert [p.name for p in pngs] == ["stage_run1.png"] and pngs[0].stat().st_size > 10_000


def _z_scores(valve, ext, seeds) -> np.ndarray:  # noqa: ANN001
    z = []
    for seed in seeds:
        run = simulate_stage_model_run(valve, TRUTH, ext, PlantConfig(), noise_Pa=200.0, noise_m=1e-7, seed=seed,
                                       controller=ExcitedCascade())
        fit = fit_stage([run], valve, start=START, segment_s=None)
        for n in GLOBAL_NAMES:
            p = fit.params[n]
            assert p.stderr is not None and math.isfinite(p.stderr) and p.stderr > 0, n
            z.append((p.value - TRUTH[n]) / p.stderr)
    return np.asarray(z)


@pytest.mark.slow
def test_noise_free_segmented_fit_recovers_every_parameter(clean_run, valve) -> None:  # noqa: ANN001
    fit = fit_stage([clean_run], valve, start=START)
    assert fit.stats["segments"] == 10
    for name in GLOBAL_NAMES:
        assert abs(fit.value(name) - TRUTH[name]) <= 1e-3 * abs(TRUTH[name]), name


def test_with_noise_the_errors_match_the_reported_uncertainty(valve, ext) -> None:  # noqa: ANN001
    # One seed, nine parameters: if the standard errors are right the rms z-score is √(χ²₉/9),
    # inside [0.35, 1.7] with 99.5 % probability (the reported error is the larger of the white
    # and batch-means estimates, so it leans low rather than high).
    z = _z_scores(valve, ext, [11])
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.35 <= rms <= 1.7, (rms, z)
    assert np.max(np.abs(z)) < 4.0, z


@pytest.mark.slow
def test_with_noise_rms_z_score_over_seeds_is_near_one(valve, ext) -> None:  # noqa: ANN001
    # 4 seeds × 9 parameters: √(χ²₃₆/36) lies in [0.7, 1.3] with 99 % probability.
    z = _z_scores(valve, ext, [1, 2, 3, 4])
    rms = float(np.sqrt(np.mean(z**2)))
    assert 0.6 <= rms <= 1.4, (rms, z)


def test_a_run_without_motion_cannot_give_the_mass(valve) -> None:  # noqa: ANN001
    # Every valve closed for 1 s: the pressures hold and the stage stays where it is.
    closed = pd.DataFrame(np.zeros((1000, 4)), columns=list(CommandSequence.ext_names))
    run = simulate_stage_model_run(valve, TRUTH, closed, PlantConfig(), controller=CommandSequence(), x0_m=0.01)
    assert np.ptp(run.data["x_m"].to_numpy()) < 1e-9
    with pytest.raises(IdentifiabilityError) as info:
        fit_stage([run], valve, start=START, segment_s=None)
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
                                  "--plot", str(tmp_path / "plots"), "--json", str(tmp_path / "stage.json"),
                                  "--fix", "mode_Hz=80", "--fix", "mode_zeta=0.02", "--fix", "piston_fraction=0.1"])
    assert r.exit_code == 0, r.output
    assert "[held out]" in r.output
    plant = load_plant(out)
    truth = load_plant(DATA / "true_plant.toml")
    # The fitted Bernstein valve is not the plant's ISO 6358 valve: the mismatch costs about 1 %
    # in the mass and friction and a few tenths of a per cent in n (stated in docs/design.md §5.5).
    assert plant.geometry.mass_kg == pytest.approx(truth.geometry.mass_kg, rel=0.02)
    assert plant.structure.viscous_N_s_m == pytest.approx(truth.structure.viscous_N_s_m, rel=0.05)
    assert plant.conditions.polytropic_n == pytest.approx(truth.conditions.polytropic_n, rel=0.01)
    assert (tmp_path / "plots" / "stage_stage_01.png").exists()
    assert (tmp_path / "plots" / "stage_stage_02.png").exists()
