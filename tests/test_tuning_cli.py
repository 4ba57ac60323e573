"""``pneuid tune``: the controller file, exit statuses, bad input in one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pneuid.cli.tune import tune_command
from pneuid.control.cascade import load_controller


def _run(*args: str) -> object:
    return CliRunner().invoke(tune_command, list(args))


def test_tune_writes_the_controller_file(tmp_path: Path) -> None:
    out = tmp_path / "controller.toml"
    r = _run("--valve", "plant", "--preset", "case1", "--starts", "2", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert "phase margin" in r.output and f"wrote {out}" in r.output
    c = load_controller(out)
    assert c.structure == "conventional" and c.valve_model == "plant" and c.name == "case1"
    assert c.achieved["status"] == "ok" and c.achieved["position"]["stable"]


def test_spec_file_and_infeasible_exit(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text('preset = "case1"\nn_starts = 2\n[pressure]\nphase_margin_deg = 89.0\n')
    out = tmp_path / "c.toml"
    r = _run("--valve", "plant", "--spec", str(spec), "--out", str(out))
    assert r.exit_code == 2
    assert "INFEASIBLE" in r.output and "targets not met" in r.output and "phase margin" in r.output
    assert not out.exists()
    r = _run("--valve", "plant", "--spec", str(spec), "--out", str(out), "--allow-infeasible")
    assert r.exit_code == 2 and out.exists()
    assert load_controller(out).achieved["status"] == "infeasible"


def test_bad_input_is_one_line_exit_1(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text("[pressure]\nphase_margin_deg = 'a lot'\n")
    r = _run("--valve", "plant", "--spec", str(spec), "--out", str(tmp_path / "c.toml"))
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "pressure.phase_margin_deg" in lines[0]
    r = _run("--valve", str(tmp_path / "missing.json"), "--out", str(tmp_path / "c.toml"))
    assert (r.exit_code, r.output) == (1, f"Error: {tmp_path / 'missing.json'}: file not found\n")
    plant = tmp_path / "plant.toml"
    plant.write_text("[geometry]\nmass_kg = -1\n")
    r = _run("--valve", "plant", "--plant", str(plant), "--out", str(tmp_path / "c.toml"))
    assert r.exit_code == 1 and "geometry.mass_kg" in r.output


def test_fitted_valve_model_sets_the_delay(tmp_path: Path) -> None:
    import pneuid.identify.valve_model as vm_mod

    d, m = 3, 1
    vm = vm_mod.model_from_increments(
        [np.full(d * (m + 1), 1e-4)] * 4, [1.5] * 4, [9.0] * 4, [(1.0e5, 5.0e5)] * 4, (d, m),
        transport_delay_s=0.007, lag_s=0.0015)
    path = vm.save(tmp_path / "valve.json")
    out = tmp_path / "c.toml"
    r = _run("--valve", str(path), "--preset", "case1", "--starts", "1", "--out", str(out))
    assert r.exit_code == 0, r.output
    assert f"wrote {out}" in r.output
    c = load_controller(out)
    assert (out.parent / c.valve_model).resolve() == path.resolve()  # relative to the controller file
    dm = c.achieved["design_model"]
    # transport 7 ms − the sensor lag 0.3 ms (the fit saw measured pressures) + Ts/2 of the hold
    assert dm["delay_s"][0] == pytest.approx(0.0072) and dm["valve_lag_s"][0] == pytest.approx(0.0015)


def test_load_valve_timing_from_the_plant_and_from_a_fitted_model(tmp_path: Path) -> None:
    from dataclasses import replace

    from pneuid.config import PlantConfig
    from pneuid.control.cascade import controller_for, conventional, fitted_valve_model
    from pneuid.errors import InputError
    from pneuid.identify.synth import plant_valve_model
    from pneuid.tuning.model import ValveTiming, load_valve_timing, valve_timing_from_plant

    plant = PlantConfig()
    assert load_valve_timing("plant", plant) == (valve_timing_from_plant(plant), "plant", None)
    path = tmp_path / "valve.json"
    plant_valve_model(plant).save(path)
    timing, name, vm = load_valve_timing(path, plant)
    assert name == str(path)
    # the transport delay, not the effective one, and marked as fitted to measured pressures
    assert timing == ValveTiming(vm.transport_delay_s, vm.lag_s, measured=True)
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(InputError) as err:
        load_valve_timing(bad, plant)
    assert str(err.value).startswith(f"{bad}: ")
    # the controller that inverts a fitted model hands it back; the plant's own law is not one
    assert fitted_valve_model(controller_for(conventional(), plant)) is None
    ctrl = controller_for(replace(conventional(), valve_model=str(path)), plant)
    fitted = fitted_valve_model(ctrl)
    assert fitted is ctrl.valve_inverse and fitted.transport_delay_s == vm.transport_delay_s
