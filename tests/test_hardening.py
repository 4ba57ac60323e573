"""Bad input to every command: one clear line, a non-zero exit, no traceback, nothing half-written."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from click.testing import CliRunner

from pneuid.cli import main

DATA = Path(__file__).resolve().parents[1] / "datasets"


def _invoke(args: list[str]) -> tuple[int, list[str]]:
    r = CliRunner().invoke(main, args)
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert "Traceback" not in r.output, r.output
    return r.exit_code, lines


def _no_partial_files(folder: Path) -> None:
    assert not [p for p in folder.rglob("*") if p.name.endswith(".tmp")], "a temporary file was left behind"


def _run_copy(tmp: Path, name: str = "bench_02") -> Path:
    for ext in ("csv", "toml"):
        shutil.copy(DATA / f"{name}.{ext}", tmp / f"run.{ext}")
    return tmp / "run.csv"


def _edit_csv(path: Path, fn: Callable[[list[str]], list[str]]) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


# ------------------------------------------------------------------ broken runs for fit-valve
def _missing_column(p: Path) -> str:
    _edit_csv(p, lambda ls: [",".join(ln.split(",")[:-1]) for ln in ls])
    return "p2_Pa"


def _nan(p: Path) -> str:
    def f(ls: list[str]) -> list[str]:
        cells = ls[10].split(",")
        cells[5] = "nan"
        ls[10] = ",".join(cells)
        return ls
    _edit_csv(p, f)
    return "p1_Pa"


def _gauge(p: Path) -> str:
    def f(ls: list[str]) -> list[str]:
        out = [ls[0]]
        for ln in ls[1:]:
            c = ln.split(",")
            c[5] = repr(float(c[5]) - 101325.0)
            out.append(",".join(c))
        return out
    _edit_csv(p, f)
    return "gauge"


def _bar(p: Path) -> str:
    def f(ls: list[str]) -> list[str]:
        out = [ls[0]]
        for ln in ls[1:]:
            c = ln.split(",")
            c[6] = repr(float(c[6]) / 1e5)
            out.append(",".join(c))
        return out
    _edit_csv(p, f)
    return "bar"


def _nonuniform(p: Path) -> str:
    def f(ls: list[str]) -> list[str]:
        c = ls[100].split(",")
        c[0] = repr(float(c[0]) + 7e-5)
        ls[100] = ",".join(c)
        return ls
    _edit_csv(p, f)
    return "time_s"


def _contradictory(p: Path) -> str:
    t = p.with_suffix(".toml")
    t.write_text(t.read_text().replace("p_supply_Pa = 501325.0", "p_supply_Pa = 90000.0"))
    return "p_supply_Pa"


def _missing_sidecar(p: Path) -> str:
    p.with_suffix(".toml").unlink()
    return "run.toml"


@pytest.mark.parametrize("breaker", [_missing_column, _nan, _gauge, _bar, _nonuniform, _contradictory,
                                     _missing_sidecar], ids=lambda f: f.__name__.strip("_"))
def test_fit_valve_rejects_broken_runs(tmp_path: Path, breaker: Callable[[Path], str]) -> None:
    run = _run_copy(tmp_path)
    words = breaker(run)
    out = tmp_path / "valve.json"
    code, lines = _invoke(["fit-valve", str(run), "--out", str(out)])
    assert code == 1 and len(lines) == 1, lines
    assert words in lines[0] and "run." in lines[0]
    assert not out.exists()
    _no_partial_files(tmp_path)


def test_fit_valve_missing_file(tmp_path: Path) -> None:
    code, lines = _invoke(["fit-valve", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "v.json")])
    assert code == 1 and len(lines) == 1 and "nope" in lines[0]


def test_fit_valve_no_excitation(tmp_path: Path) -> None:
    # A run whose valves never open: nothing to identify; the message names a valve.
    run = _run_copy(tmp_path)

    def closed(ls: list[str]) -> list[str]:
        out = [ls[0]]
        for ln in ls[1:]:
            c = ln.split(",")
            c[1:5] = ["0.0"] * 4
            c[5], c[6] = "301325.0", "301325.0"
            out.append(",".join(c))
        return out
    _edit_csv(run, closed)
    out = tmp_path / "v.json"
    code, lines = _invoke(["fit-valve", str(run), "--out", str(out)])
    assert code == 1 and len(lines) == 1
    # every valve is shut; the first one is named
    assert lines[0].startswith("Error: valve u1_in: its command never varies"), lines[0]
    assert not out.exists()


# ------------------------------------------------------------------ tune
def test_tune_impossible_spec_is_reported_infeasible(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text('preset = "case1"\nn_starts = 2\n[pressure]\nphase_margin_deg = 89.0\ngain_margin_db = 40.0\n')
    out = tmp_path / "c.toml"
    code, lines = _invoke(["tune", "--valve", "plant", "--spec", str(spec), "--out", str(out)])
    assert code == 2  # targets not met (1 is bad input)
    assert lines[-1].startswith("Error: targets not met: pressure1: phase margin "), lines[-1]
    assert "< 89 deg" in lines[-1] and lines[-1].endswith("(nothing written; --allow-infeasible writes the best compromise)")
    assert not out.exists()
    _no_partial_files(tmp_path)


@pytest.mark.parametrize(("text", "words"), [
    ('preset = "case9"\n', "preset"),
    ('preset = "case1"\n[pressure]\nphase_margin_deg = "lots"\n', "phase_margin_deg"),
    ('preset = "case1"\n[pressur]\n', "pressur"),
])
def test_tune_bad_spec_file(tmp_path: Path, text: str, words: str) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    code, lines = _invoke(["tune", "--valve", "plant", "--spec", str(spec), "--out", str(tmp_path / "c.toml")])
    assert code == 1 and len(lines) == 1 and "spec.toml" in lines[0] and words in lines[0], lines
    assert not (tmp_path / "c.toml").exists()


def test_tune_missing_valve_file(tmp_path: Path) -> None:
    code, lines = _invoke(["tune", "--valve", str(tmp_path / "v.json"), "--out", str(tmp_path / "c.toml")])
    assert code == 1 and len(lines) == 1 and "v.json" in lines[0]


# ------------------------------------------------------------------ controller files
def _controller_without_gain(tmp: Path) -> Path:
    from pneuid.control.cascade import conventional

    p = conventional().save(tmp / "ctl.toml")
    p.write_text(p.read_text().replace("kp_1_s = 60.0\n", "", 1))
    return p


@pytest.mark.parametrize("command", ["simulate", "freqresp", "export"])
def test_controller_with_a_missing_gain(tmp_path: Path, command: str) -> None:
    ctl = _controller_without_gain(tmp_path)
    out = tmp_path / "out"
    args = [command, str(ctl), "--out", str(out)] if command == "export" else [command, "--controller", str(ctl), "--out", str(out)]
    code, lines = _invoke(args)
    assert code == 1 and len(lines) == 1, lines
    assert "ctl.toml" in lines[0] and "pressure1.kp_1_s" in lines[0] and "missing" in lines[0]
    assert not out.exists()  # refused while the controller file is read, before the output folder is made


@pytest.mark.parametrize("args", [["simulate", "--bogus"], ["tune", "--valve", "plant", "--out", "x.toml", "--nope"],
                                  ["freqresp", "--controller"], ["export"], ["demo", "--fast"], ["nonsense"]])
def test_unknown_options_and_commands_are_usage_errors(args: list[str]) -> None:
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 2
    assert "Traceback" not in r.output


def test_demo_with_a_missing_data_folder(tmp_path: Path) -> None:
    code, lines = _invoke(["demo", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")])
    assert code == 1 and len(lines) == 1 and "dataset folder not found" in lines[0]
