"""``pneuid tune``: the controller file, exit statuses, bad input in one line."""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pneuid.control.cascade import load_controller
from pneuid.cli.tune import tune_command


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
    assert r.exit_code == 1 and ("not found" in r.output or "load_valve" in r.output)
    plant = tmp_path / "plant.toml"
    plant.write_text("[geometry]\nmass_kg = -1\n")
    r = _run("--valve", "plant", "--plant", str(plant), "--out", str(tmp_path / "c.toml"))
    assert r.exit_code == 1 and "geometry.mass_kg" in r.output


def test_fitted_valve_model_sets_the_delay(tmp_path: Path) -> None:
    vm_mod = importlib.import_module("pneuid.identify.valve_model")
    if not hasattr(vm_mod, "model_from_increments") or not hasattr(vm_mod, "load_valve"):
        pytest.skip("pneuid.identify does not provide a valve model yet")
    d, m = 3, 1
    vm = vm_mod.model_from_increments(
        [np.full(d * (m + 1), 1e-4)] * 4, [1.5] * 4, [9.0] * 4, [(1.0e5, 5.0e5)] * 4, (d, m),
        transport_delay_s=0.007, lag_s=0.0015)
    path = vm.save(tmp_path / "valve.json")
    out = tmp_path / "c.toml"
    r = _run("--valve", str(path), "--preset", "case1", "--starts", "1", "--out", str(out), "--allow-infeasible")
    assert r.exit_code in (0, 2), r.output
    c = load_controller(out)
    assert (out.parent / c.valve_model).resolve() == path.resolve()  # relative to the controller file
    dm = c.achieved["design_model"]
    # transport 7 ms − the sensor lag 0.3 ms (the fit saw measured pressures) + Ts/2 of the hold
    assert dm["delay_s"][0] == pytest.approx(0.0072) and dm["valve_lag_s"][0] == pytest.approx(0.0015)
