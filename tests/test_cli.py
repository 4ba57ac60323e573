"""The command line: help, the main job, and bad input ending in one clear line."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from pneuid.cli import main


def test_help_lists_commands() -> None:
    r = CliRunner().invoke(main, ["--help"])
    assert r.exit_code == 0
    assert "simulate" in r.output and "datasets" in r.output


def test_simulate_writes_metrics_series_and_plot(tmp_path: Path) -> None:
    out = tmp_path / "scan"
    r = CliRunner().invoke(main, ["simulate", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "max position error" in r.output
    m = json.loads((out / "scan_metrics.json").read_text())
    assert set(m) >= {"max_position_error_m", "max_pressure_error_Pa", "rms_position_error_cv_m"}
    assert len(m["max_pressure_error_Pa"]) == 2
    # The simple cascade follows the 60 mm scan to within a few mm (it has no predictor, no NL⁻¹).
    assert 0 < m["max_position_error_m"] < 5e-3
    assert (out / "scan.png").stat().st_size > 10_000
    assert (out / "timeseries.csv").read_text().startswith("time_s,")
    assert not list(out.glob(".*.tmp"))


def test_bad_plant_file_is_one_line_and_exit_1(tmp_path: Path) -> None:
    bad = tmp_path / "plant.toml"
    bad.write_text("[geometry]\nmass_kg = 0\n")
    out = tmp_path / "never"
    r = CliRunner().invoke(main, ["simulate", "--plant", str(bad), "--out", str(out)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "plant.toml" in lines[0] and "geometry.mass_kg" in lines[0]
    assert "Traceback" not in r.output
    assert not out.exists()


def test_unknown_option_is_a_usage_error() -> None:
    r = CliRunner().invoke(main, ["simulate", "--bogus"])
    assert r.exit_code == 2
    assert "No such option" in r.output


def test_datasets_generate_reproduces_bundled_logs(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["datasets", "generate", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    bundled = Path(__file__).resolve().parents[1] / "datasets"
    for name in ("bench_01", "bench_02", "step_01", "free_01"):
        for ext in ("csv", "toml"):
            assert (tmp_path / f"{name}.{ext}").read_bytes() == (bundled / f"{name}.{ext}").read_bytes(), name
    assert (tmp_path / "true_plant.toml").read_bytes() == (bundled / "true_plant.toml").read_bytes()


def test_simulate_with_a_controller_file(tmp_path: Path) -> None:
    from pneuid.control.cascade import LoopGains, proposed

    ctl = proposed(pressure=(LoopGains(150.0, 1500.0),) * 2, name="hand-set").save(tmp_path / "c.toml")
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["simulate", "--controller", str(ctl), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "hand-set (proposed)" in r.output
    m = json.loads((out / "scan_metrics.json").read_text())
    assert m["controller"] == "hand-set (proposed)" and 0 < m["max_position_error_m"] < 5e-3


def test_simulate_with_a_broken_controller_file(tmp_path: Path) -> None:
    bad = tmp_path / "c.toml"
    bad.write_text("[controller]\nstructure = 'proposed'\nts_s = 0.001\n")
    r = CliRunner().invoke(main, ["simulate", "--controller", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1
    assert r.output.strip().splitlines() == [f"Error: {bad}: position: missing table"]
    assert not (tmp_path / "o").exists()


def test_tune_then_simulate_with_a_fitted_valve_file_in_another_folder(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    # The controller names its valve model relative to its own folder, whatever the working directory.
    from pneuid.config import PlantConfig
    from pneuid.identify.synth import plant_valve_model

    plant_valve_model(PlantConfig()).save(tmp_path / "valve.json")
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["tune", "--valve", "valve.json", "--preset", "case1", "--starts", "2",
                                  "--out", "ctl/c1.toml"])
    assert r.exit_code == 0, r.output
    assert 'valve_model = "../valve.json"' in (tmp_path / "ctl" / "c1.toml").read_text()
    monkeypatch.chdir(tmp_path / "ctl")
    r = CliRunner().invoke(main, ["simulate", "--controller", "c1.toml"])
    assert r.exit_code == 0, r.output
    assert "max position error" in r.output


def test_importing_the_cli_loads_neither_casadi_nor_python_control() -> None:
    # `pneuid --help` must stay fast: the heavy libraries load only when a command runs.
    import subprocess
    import sys

    code = ("import sys, pneuid.cli; "
            "print(' '.join(m for m in ('casadi', 'control', 'scipy', 'pandas') if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == []
    r = subprocess.run([sys.executable, "-c", "import sys; from pneuid.cli import main; "
                        "main(['--help'], standalone_mode=False); "
                        "print('LOADED', 'casadi' in sys.modules, 'control' in sys.modules)"],
                       capture_output=True, text=True, timeout=60, cwd=Path(__file__).resolve().parents[1])
    assert r.returncode == 0 and "LOADED False False" in r.stdout


def test_lazy_commands_short_help_matches_their_docstrings() -> None:
    import click

    from pneuid.cli import LAZY_COMMANDS

    ctx = click.Context(main)
    for name, (_, _, text) in LAZY_COMMANDS.items():
        cmd = main.get_command(ctx, name)
        assert cmd is not None and cmd.name == name
        stub = click.Command(name, help=text)
        for limit in (45, 80, 300):
            assert stub.get_short_help_str(limit) == cmd.get_short_help_str(limit), name
    r = CliRunner().invoke(main, ["--help"])
    for name in (*LAZY_COMMANDS, "cache"):
        assert name in r.output


def test_demo_summary_prints_the_scan_only_rows(tmp_path: Path) -> None:
    """Table III has rows (beyond with other feedforwards) that Tables I and II do not."""
    import pandas as pd

    from pneuid.cli import _summary

    cases = ["case1", "beyond"]
    pd.DataFrame({"case": cases, "sim_bandwidth_hz": [12.0, 30.0]}).to_csv(tmp_path / "table1_pressure.csv", index=False)
    pd.DataFrame({"case": cases, "sim_bandwidth_hz": [10.0, 13.0]}).to_csv(tmp_path / "table2_position.csv", index=False)
    pd.DataFrame({"case": [*cases, "beyond_model_ff", "beyond_learned_ff"],
                  "paper_position_um": [507.7, None, None, None],
                  "sim_position_um": [700.0, 170.0, 15.0, 7.0]}).to_csv(tmp_path / "table3_scan.csv", index=False)
    text = _summary(tmp_path)
    assert "beyond_model_ff" in text and "15.0" in text and "beyond_learned_ff" in text and "7.0" in text


def test_simulate_out_writes_the_run_in_the_logged_run_contract(tmp_path: Path) -> None:
    import numpy as np
    import pandas as pd

    from pneuid.config import PlantConfig
    from pneuid.data import CSV_COLUMNS, load_run
    from pneuid.sim.controllers import SimpleCascade
    from pneuid.sim.scan import run_scan

    out = tmp_path / "scan"
    r = CliRunner().invoke(main, ["simulate", "--out", str(out), "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert "run.csv" in r.output and "run.toml" in r.output
    run = load_run(out / "run.csv")
    assert list(run.data.columns) == list(CSV_COLUMNS)  # x_m included: a free-piston run
    assert not run.blocked
    plant = PlantConfig()
    assert run.meta.p_supply_Pa == plant.p_supply and run.meta.area_m2 == plant.area
    assert run.meta.temperature_K == plant.conditions.temperature_K
    assert run.meta.notes["generated_by"] == "pneuid simulate" and run.meta.notes["seed"] == 3
    # The values are the simulator's measured signals, bit for bit (save_run writes round-trip reprs).
    frame = run_scan(SimpleCascade(), plant, seed=3).sim.frame
    pd.testing.assert_frame_equal(run.data, frame[list(CSV_COLUMNS)].reset_index(drop=True), check_exact=True)
    assert np.all(np.diff(run.time_s) > 0)


def test_simulate_out_refuses_to_overwrite_an_input_named_run_toml(tmp_path: Path) -> None:
    from pneuid.config import PlantConfig

    out = tmp_path / "o"
    out.mkdir()
    PlantConfig().save(out / "run.toml")
    r = CliRunner().invoke(main, ["simulate", "--plant", str(out / "run.toml"), "--out", str(out)])
    assert r.exit_code == 1
    assert "same file as the input" in r.output and len(r.output.strip().splitlines()) == 1
