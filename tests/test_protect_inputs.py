"""Outputs never overwrite inputs, and an unwritable output folder is found before any work (issue 11, item 2).

Every command is run with its work function replaced by a recorder: the check must refuse before the
recorder is called, with one line naming the output and the input, exit 1, and the input's bytes as
they were.  Tests run as root, so an unwritable folder is a path whose parent is a regular file.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest

from pneuid.errors import InputError
from pneuid.io import check_outputs, check_writable

from test_hardening import DATA, _invoke  # one CLI runner for the hardening tests


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Replace each command's work (fit, tune, scan, frequency response, export, dataset generation) by a recorder."""
    called: list[str] = []

    def recorder(name: str) -> Any:
        def fn(*args: Any, **kwargs: Any) -> Any:
            called.append(name)
            raise InputError(name, None, "work started (the output check should have refused first)")
        return fn

    import pneuid.export
    import pneuid.identify.fit
    import pneuid.sim.bench
    import pneuid.sim.freqresp
    import pneuid.sim.scan
    import pneuid.tuning.tuner

    monkeypatch.setattr(pneuid.identify.fit, "fit_valve", recorder("fit_valve"))
    monkeypatch.setattr(pneuid.tuning.tuner, "tune", recorder("tune"))
    monkeypatch.setattr(pneuid.sim.scan, "run_scan", recorder("run_scan"))
    monkeypatch.setattr(pneuid.sim.freqresp, "run_freqresp", recorder("run_freqresp"))
    monkeypatch.setattr(pneuid.export, "export_controller", recorder("export_controller"))
    monkeypatch.setattr(pneuid.sim.bench, "generate_datasets", recorder("generate_datasets"))
    return called


def _runs(tmp: Path) -> Path:
    for n in ("bench_01", "bench_02"):
        for ext in ("csv", "toml"):
            shutil.copy(DATA / f"{n}.{ext}", tmp / f"{n}.{ext}")
    shutil.copy(DATA / "true_plant.toml", tmp / "true_plant.toml")
    return tmp


def _controller(tmp: Path, valve_model: str = "plant") -> Path:
    from pneuid.control.cascade import conventional

    p = conventional().save(tmp / "ctl.toml")
    p.write_text(p.read_text().replace('valve_model = "plant"', f'valve_model = "{valve_model}"', 1))
    return p


def _refused(code: int, lines: list[str], out: Path, inp: Path, called: list[str]) -> None:
    assert code == 1, lines
    assert len(lines) == 1, lines
    assert str(out) in lines[0] and str(inp) in lines[0] and "same file" in lines[0], lines
    assert called == [], f"work started: {called}"


# ------------------------------------------------------------------ fit-valve
@pytest.mark.parametrize("how", ["csv", "sidecar", "hardlink_sidecar", "symlink_csv", "validate_sidecar"])
def test_fit_valve_refuses_an_output_that_is_an_input(tmp_path: Path, no_work: list[str], how: str) -> None:
    d = _runs(tmp_path)
    csv, toml, vtoml = d / "bench_01.csv", d / "bench_01.toml", d / "bench_02.toml"
    if how == "csv":
        out, inp = csv, csv
    elif how == "sidecar":
        out, inp = toml, toml
    elif how == "hardlink_sidecar":
        out, inp = d / "valve.json", toml
        os.link(toml, out)
    elif how == "symlink_csv":
        out, inp = d / "valve.json", csv
        out.symlink_to(csv)
    else:
        out, inp = vtoml, vtoml
    before = inp.read_bytes()
    code, lines = _invoke(["fit-valve", str(csv), "--validate", str(d / "bench_02.csv"), "--out", str(out)])
    _refused(code, lines, out, inp, no_work)
    assert inp.read_bytes() == before


def test_fit_valve_refuses_a_plot_that_is_an_input(tmp_path: Path, no_work: list[str]) -> None:
    d = _runs(tmp_path)
    plots = tmp_path / "plots"
    plots.mkdir()
    (plots / "pressure_bench_01.png").symlink_to(d / "bench_01.csv")
    before = (d / "bench_01.csv").read_bytes()
    code, lines = _invoke(["fit-valve", str(d / "bench_01.csv"), "--out", str(tmp_path / "v.json"),
                           "--plot", str(plots)])
    _refused(code, lines, plots / "pressure_bench_01.png", d / "bench_01.csv", no_work)
    assert (d / "bench_01.csv").read_bytes() == before


# ------------------------------------------------------------------ tune
@pytest.mark.parametrize("how", ["valve", "valve_hardlink", "valve_symlink", "plant", "spec"])
def test_tune_refuses_an_output_that_is_an_input(tmp_path: Path, no_work: list[str], how: str) -> None:
    valve = tmp_path / "valve.json"
    valve.write_bytes(b'{"not": "read before the check"}\n')
    plant = tmp_path / "plant.toml"
    shutil.copy(DATA / "true_plant.toml", plant)
    spec = tmp_path / "spec.toml"
    spec.write_text('preset = "case3"\n')
    args = ["tune", "--valve", str(valve), "--plant", str(plant), "--spec", str(spec)]
    if how == "valve":
        out, inp = valve, valve
    elif how == "valve_hardlink":
        out, inp = tmp_path / "c.toml", valve
        os.link(valve, out)
    elif how == "valve_symlink":
        out, inp = tmp_path / "c.toml", valve
        out.symlink_to(valve)
    else:
        out = inp = plant if how == "plant" else spec
    before = inp.read_bytes()
    code, lines = _invoke([*args, "--out", str(out)])
    _refused(code, lines, out, inp, no_work)
    assert inp.read_bytes() == before


# ------------------------------------------------------------------ commands writing into a folder
def test_simulate_refuses_an_output_linked_to_the_plant(tmp_path: Path, no_work: list[str]) -> None:
    plant = tmp_path / "plant.toml"
    shutil.copy(DATA / "true_plant.toml", plant)
    out = tmp_path / "out"
    out.mkdir()
    (out / "timeseries.csv").symlink_to(plant)
    before = plant.read_bytes()
    code, lines = _invoke(["simulate", "--plant", str(plant), "--out", str(out)])
    _refused(code, lines, out / "timeseries.csv", plant, no_work)
    assert plant.read_bytes() == before


def test_freqresp_refuses_an_output_hard_linked_to_the_controller(tmp_path: Path, no_work: list[str]) -> None:
    ctl = _controller(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    os.link(ctl, out / "freqresp.json")
    before = ctl.read_bytes()
    code, lines = _invoke(["freqresp", "--controller", str(ctl), "--out", str(out)])
    _refused(code, lines, out / "freqresp.json", ctl, no_work)
    assert ctl.read_bytes() == before


def test_export_refuses_to_overwrite_the_valve_model_the_controller_names(tmp_path: Path, no_work: list[str]) -> None:
    # The controller points at "controller.json", which export writes into the same folder.
    ctl = _controller(tmp_path, valve_model="controller.json")
    valve = tmp_path / "controller.json"
    valve.write_bytes(b'{"a fitted valve model": true}\n')
    code, lines = _invoke(["export", str(ctl), "--out", str(tmp_path)])
    _refused(code, lines, tmp_path / "controller.json", tmp_path / "controller.json", no_work)
    assert valve.read_bytes() == b'{"a fitted valve model": true}\n'


def test_demo_refuses_an_output_linked_to_a_sidecar(tmp_path: Path, no_work: list[str]) -> None:
    (tmp_path / "data").mkdir()
    d = _runs(tmp_path / "data")
    out = tmp_path / "out"
    out.mkdir()
    (out / "valve.json").symlink_to(d / "bench_02.toml")
    before = (d / "bench_02.toml").read_bytes()
    code, lines = _invoke(["demo", "--data", str(d), "--out", str(out)])
    _refused(code, lines, out / "valve.json", d / "bench_02.toml", no_work)
    assert (d / "bench_02.toml").read_bytes() == before


# ------------------------------------------------------------------ unwritable output folders
@pytest.mark.parametrize("command", ["fit-valve", "fit-valve --plot", "tune", "simulate", "freqresp", "export", "demo",
                                     "datasets generate"])
def test_an_output_folder_that_cannot_be_written_is_refused_before_work(tmp_path: Path, no_work: list[str],
                                                                        command: str) -> None:
    d = _runs(tmp_path)
    blocker = tmp_path / "a_file"
    blocker.write_text("a regular file, so nothing can be created under it\n")
    bad = blocker / "sub"
    ctl = _controller(tmp_path)
    args = {
        "fit-valve": ["fit-valve", str(d / "bench_01.csv"), "--out", str(bad / "valve.json")],
        "fit-valve --plot": ["fit-valve", str(d / "bench_01.csv"), "--out", str(tmp_path / "v.json"), "--plot", str(bad)],
        "tune": ["tune", "--valve", "plant", "--out", str(bad / "c.toml")],
        "simulate": ["simulate", "--controller", str(ctl), "--out", str(bad)],
        "freqresp": ["freqresp", "--controller", str(ctl), "--out", str(bad)],
        "export": ["export", str(ctl), "--out", str(bad)],
        "demo": ["demo", "--data", str(d), "--out", str(bad)],
        "datasets generate": ["datasets", "generate", "--out", str(bad)],
    }[command]
    code, lines = _invoke(args)
    assert code == 1 and len(lines) == 1, lines
    assert str(bad) in lines[0] and "cannot be written" in lines[0], lines
    assert no_work == [], f"work started: {no_work}"
    assert blocker.read_text().startswith("a regular file")


# ------------------------------------------------------------------ the shared checks
def test_check_outputs_accepts_new_and_unrelated_files(tmp_path: Path) -> None:
    inp = tmp_path / "in.toml"
    inp.write_text("x = 1\n")
    other = tmp_path / "other.toml"
    other.write_text("x = 1\n")  # same bytes, another file: not the input
    check_outputs([inp, None], [tmp_path / "new" / "deeper" / "out.toml", other])
    assert not (tmp_path / "new").exists(), "the write test left a folder behind"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.toml", "other.toml"], "the write test left a file behind"


def test_check_outputs_refuses_an_existing_folder_as_output_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="existing folder"):
        check_outputs([], [tmp_path])


def test_check_writable_names_a_file_in_the_way(tmp_path: Path) -> None:
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(InputError, match="not a folder"):
        check_writable(f)
    with pytest.raises(InputError, match="cannot be written"):
        check_writable(f / "a" / "b")
