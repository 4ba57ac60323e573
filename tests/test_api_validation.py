"""The Python API validates like the command line (pneuid.checks): wrong types, NaN and a failed fit's model
raise InputError with one line naming the argument; a diverged simulation is an error; save() names the
non-finite field."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import pneuid
from pneuid import checks
from pneuid.config import PlantConfig
from pneuid.errors import InputError, SolverError
from pneuid.identify.synth import plant_valve_model

DATASETS = Path(__file__).resolve().parents[1] / "datasets"


def nan_model():
    m = plant_valve_model(PlantConfig())
    v0 = m.valves[0]
    c = np.array(v0.coefficients, dtype=float)
    c.flat[0] = math.nan
    return dataclasses.replace(m, valves=(dataclasses.replace(v0, coefficients=c), *m.valves[1:]))


@pytest.mark.parametrize("call, source", [
    (lambda: pneuid.tune("plant.toml"), "plant"),
    (lambda: pneuid.tune(PlantConfig(), spec=3), "spec"),
    (lambda: pneuid.run_scan("controller.toml"), "controller"),
    (lambda: pneuid.simulate("controller", np.zeros((3, 4))), "controller"),
    (lambda: pneuid.load_run(["bench_01.csv"]), "path"),
    (lambda: pneuid.load_valve({"valves": []}), "path"),
    (lambda: pneuid.load_controller(3.0), "path"),
    (lambda: pneuid.fit_valve([[DATASETS / "bench_01.csv"]]), "runs"),
    (lambda: pneuid.fit_stage([DATASETS / "stage_01.csv"], 3.0), "valve"),
    (lambda: pneuid.fit_stage([DATASETS / "stage_01.csv"], DATASETS / "x.json", start="plant.toml"), "start"),
    (lambda: pneuid.controller_for("controller.toml", PlantConfig()), "spec"),
    (lambda: pneuid.robustness(None, plant="plant.toml"), "plant"),
    (lambda: pneuid.learn("spec", PlantConfig(), lambda s, k: None, None), "spec"),
    (lambda: pneuid.measure_frequency_response(PlantConfig()), "controller"),
])
def test_a_wrong_type_is_one_line_naming_the_argument(call, source: str) -> None:
    with pytest.raises(InputError) as err:
        call()
    assert isinstance(err.value, (ValueError, TypeError))  # as Python code expects of a bad argument
    assert err.value.source == source and "expected" in err.value.problem and "\n" not in str(err.value)


def test_export_refuses_a_wrong_type(tmp_path: Path) -> None:
    from pneuid.export import export_controller

    with pytest.raises(InputError, match="^spec: expected a CascadeSpec, got str"):
        export_controller("controller.toml", PlantConfig(), tmp_path)


def test_a_failed_fits_valve_model_does_not_pass_tune() -> None:
    with pytest.raises(InputError) as err:
        pneuid.tune(PlantConfig(), nan_model())
    assert err.value.field == "valves[0].coefficients_kg_s" and "not finite" in err.value.problem
    with pytest.raises(InputError, match="valve_timing.delay_s: must be finite"):
        pneuid.tune(PlantConfig(), type("T", (), {"delay_s": math.nan, "lag_s": 0.002})())


def test_nan_arguments_are_refused() -> None:
    from pneuid.sim.interface import CommandSequence

    with pytest.raises(InputError, match="^x0_m: must be finite"):
        pneuid.simulate(CommandSequence(), np.zeros((3, 4)), x0_m=math.nan)
    with pytest.raises(InputError, match="^p0_Pa: must be finite"):
        pneuid.simulate(CommandSequence(), np.zeros((3, 4)), p0_Pa=(3e5, math.inf))
    with pytest.raises(InputError, match="^valve model: valves\\[0\\].coefficients_kg_s"):
        checks.valve_model(nan_model())
    checks.valve_model(plant_valve_model(PlantConfig()))  # a good model passes


def test_a_diverged_simulation_is_an_error() -> None:
    plant = PlantConfig()
    t = np.arange(50) * 1e-3
    ok = {"time_s": t, "true_p1_Pa": np.full(50, 3e5), "true_p2_Pa": np.full(50, 3e5), "true_xp_m": np.zeros(50)}
    checks.simulation_state(ok, plant)
    checks.simulation_state(dict(ok, true_p1_Pa=np.full(50, 7.6e5)), plant)  # a free piston compresses above supply
    bad = dict(ok, true_p2_Pa=np.linspace(3e5, 1.86e6, 50))
    with pytest.raises(SolverError, match="diverged: p2_Pa reached") as err:
        checks.simulation_state(bad, plant)
    assert isinstance(err.value, FloatingPointError)  # what robustness and freqresp catch as "diverged"
    bad = dict(ok, true_xp_m=np.r_[np.zeros(49), math.nan])
    with pytest.raises(SolverError, match="diverged: xp_m reached nan"):
        checks.simulation_state(bad, plant)


def test_save_of_a_non_finite_value_names_the_field(tmp_path: Path) -> None:
    from pneuid.io import write_json

    with pytest.raises(InputError) as err:
        write_json(tmp_path / "r.json", {"model": {"valves": [{"c": [1.0, math.nan]}]}, "ok": 1})
    assert err.value.field == "model.valves[0].c[1]" and "not finite" in err.value.problem
    assert not (tmp_path / "r.json").exists()
    write_json(tmp_path / "r.json", {"a": [1.0, 2.0], "b": np.arange(3.0)})


def test_nan_trajectory_limits_are_refused() -> None:
    with pytest.raises(InputError, match="^speed_m_s: must be finite, got nan$"):
        pneuid.scan_trajectory(speed_m_s=math.nan)
    with pytest.raises(InputError, match="^stroke_m: expected a number, got str"):
        pneuid.scan_trajectory(stroke_m="60 mm")


def test_a_failed_fits_valve_model_does_not_pass_fit_stage() -> None:
    with pytest.raises(InputError) as err:
        pneuid.fit_stage([DATASETS / "stage_01.csv"], nan_model())
    assert err.value.source == "valve" and err.value.field == "valves[0].coefficients_kg_s"


def test_valve_timing_takes_what_the_tuner_reads() -> None:
    class Delay:
        delay_s = 0.01  # lag_s is optional to the tuner

    checks.valve_timing(Delay())
    checks.valve_timing([Delay(), Delay()])
    with pytest.raises(InputError, match=r"^valve_timing\[1\]: expected a valve model or an object with delay_s"):
        checks.valve_timing([Delay(), 0.01])
