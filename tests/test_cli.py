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

    from pneuid.demo import summary_table as _summary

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


# ------------------------------------------------------------------ the package
ROOT = Path(__file__).resolve().parents[1]


def test_pneuid_help_imports_no_command_module_and_no_heavy_library() -> None:
    # `pneuid --help` lists every command from LAZY_COMMANDS alone: no command module, none of the
    # libraries they pull in, and little CPU (measured as the child's user + system time, not wall time).
    import resource
    import subprocess
    import sys

    code = ("import sys\nfrom pneuid.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('MODULES', *sorted(m for m in sys.modules if m.startswith('pneuid')))\n"
            "print('HEAVY', *[m for m in ('numpy', 'casadi', 'control', 'scipy', 'pandas', 'matplotlib', 'tqdm') "
            "if m in sys.modules])")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert r.returncode == 0, r.stderr
    lines = {ln.split(" ", 1)[0]: ln.split()[1:] for ln in r.stdout.splitlines() if ln.startswith(("MODULES", "HEAVY"))}
    assert lines["MODULES"] == ["pneuid", "pneuid.cli", "pneuid.cli.common", "pneuid.errors"]
    assert lines["HEAVY"] == []
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert cpu_s <= 0.5, f"pneuid --help took {cpu_s:.2f} s of CPU"


def test_every_command_is_in_the_lazy_table_and_its_module_is_in_the_cli_package() -> None:
    import click

    from pneuid.cli import LAZY_COMMANDS

    ctx = click.Context(main)
    for name, (module, attr, _) in LAZY_COMMANDS.items():
        assert module.startswith("pneuid.cli."), name
        assert (ROOT / "pneuid" / "cli" / f"{module.rsplit('.', 1)[1]}.py").is_file(), name
        assert isinstance(main.get_command(ctx, name), click.Command), name
    assert set(main.list_commands(ctx)) == set(LAZY_COMMANDS)


def test_no_library_module_imports_the_cli() -> None:
    from test_layers import _graph

    graph = _graph()
    assert "pneuid.cli" in graph and "pneuid.cli.tune" in graph
    importers = sorted(m for m, deps in graph.items()
                       if not (m == "pneuid.cli" or m.startswith("pneuid.cli."))
                       and any(d == "pneuid.cli" or d.startswith("pneuid.cli.") for d in deps))
    assert importers == []
    old_homes = {"pneuid.export_cli", "pneuid.learn_cli", "pneuid.robustness_cli", "pneuid.identify.cli",
                 "pneuid.tuning.cli", "pneuid.sim.freqresp_cli"}
    assert old_homes & set(graph) == set()


def _all_commands() -> list:
    import click

    from pneuid.cli import LAZY_COMMANDS

    out = []
    ctx = click.Context(main)
    for name in LAZY_COMMANDS:
        cmd = main.get_command(ctx, name)
        out += list(cmd.commands.values()) if isinstance(cmd, click.Group) else [cmd]
    return out


def test_the_shared_options_mean_the_same_in_every_command() -> None:
    import click

    seen: dict[str, int] = {}
    for cmd in _all_commands():
        for p in cmd.params:
            if p.name == "plant_path":
                assert p.opts == ["--plant"] and p.default is None and not p.required, cmd.name
                assert isinstance(p.type, click.Path) and not p.type.dir_okay, cmd.name
            elif p.name == "controller_path" and isinstance(p, click.Option):
                assert p.opts == ["--controller"] and isinstance(p.type, click.Path) and not p.type.dir_okay, cmd.name
            elif p.name == "out_dir":
                assert p.opts == ["--out"] and isinstance(p.type, click.Path) and not p.type.file_okay, cmd.name
            elif p.name == "no_compile":
                assert p.opts == ["--no-compile"] and p.is_flag, cmd.name
            else:
                continue
            seen[p.name] = seen.get(p.name, 0) + 1
    # --plant: simulate, tune, freqresp, export, learn, robustness, fit-stage; --controller: simulate, freqresp, learn,
    # robustness; --out FOLDER: those but tune, and demo, datasets generate; --no-compile: simulate, freqresp
    assert seen == {"plant_path": 7, "controller_path": 4, "out_dir": 7, "no_compile": 2}


def test_reports_errors_is_one_line_for_each_kind_of_failure() -> None:
    import click

    from pneuid.cli.common import reports_errors
    from pneuid.errors import EXIT_INTERRUPTED, InputError

    def command(exc: BaseException, **kw: object) -> click.Command:
        @click.command()
        @click.option("--out", "out_dir", default="target")
        @reports_errors(**kw)
        def cmd(out_dir: str) -> None:
            raise exc

        return cmd

    r = CliRunner().invoke(command(InputError("plant.toml", "geometry.mass_kg", "must be positive")), [])
    assert (r.exit_code, r.output) == (1, "Error: plant.toml: geometry.mass_kg: must be positive\n")
    r = CliRunner().invoke(command(PermissionError(13, "Permission denied", "/x/y.json")), [])
    assert (r.exit_code, r.output) == (1, "Error: /x/y.json: Permission denied\n")
    r = CliRunner().invoke(command(OSError(28, "No space left on device"), output="out_dir"), ["--out", "o"])
    assert (r.exit_code, r.output) == (1, "Error: o: No space left on device\n")
    r = CliRunner().invoke(command(KeyboardInterrupt()), [])
    assert (r.exit_code, r.output) == (EXIT_INTERRUPTED, "interrupted\n")
    r = CliRunner().invoke(command(ValueError("a bug")), [])
    assert r.exit_code == 1 and isinstance(r.exception, ValueError)  # a bug is not dressed up as bad input


def test_the_console_script_and_python_m_run_the_same_group() -> None:
    import importlib
    import subprocess
    import sys

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    target = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]["pneuid"]
    module, attr = target.split(":")
    assert getattr(importlib.import_module(module), attr) is main
    r = subprocess.run([sys.executable, "-m", "pneuid.cli", "--version"], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "pneuid, version 0.1.0", r.stderr
