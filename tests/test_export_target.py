"""What proves an export on a target: vectors.csv, main.c (bit for bit) and the FMU (fmpy)."""

from __future__ import annotations

import subprocess
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from pneuid.config import PlantConfig
from pneuid.control.cascade import FeedforwardSpec, LearnedFeedforward, LoopGains, proposed
from pneuid.export import export_controller
from pneuid.export_target import compile_replay
from pneuid.runtime.compile import compiler

CFG = PlantConfig()
TS = CFG.timing.ts_s
BASE = proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((80.0, 20.0, 0.3),)))


def _cc() -> str:
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler ($CC, cc, gcc or clang) on PATH: cannot build main.c or the FMU")
    return cc


def _replay(out: Path, tmp: Path) -> subprocess.CompletedProcess:
    exe = compile_replay(out, _cc(), tmp)
    return subprocess.run([str(exe), str(out / "vectors.csv")], capture_output=True, text=True, timeout=120)


def _fmu_matches(res, tmp: Path) -> float:  # noqa: ANN001
    fmpy = pytest.importorskip("fmpy", reason="fmpy (the test extra) checks the FMU")
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(res.fmu_path)) == []
    md = fmpy.read_model_description(str(res.fmu_path))
    assert md.coSimulation.modelIdentifier == "pneuid_controller"
    assert float(md.defaultExperiment.stepSize) == pytest.approx(TS)
    vec = np.genfromtxt(res.vectors_path, delimiter=",", names=True)
    names = list(vec.dtype.names)
    ins = [n for n in names if n.startswith(("y", "ext"))]
    outs = [n for n in names if n.startswith(("u", "log"))]
    n = len(vec)
    sig = np.zeros(n, dtype=[("time", float)] + [(v.name, float) for v in md.modelVariables if v.causality == "input"])
    sig["time"] = np.arange(n) * TS
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    for col, name in zip(ins, inputs):
        sig[name] = vec[col]
    out_names = [v.name for v in md.modelVariables if v.causality == "output"]
    r = fmpy.simulate_fmu(str(res.fmu_path), start_time=0.0, stop_time=(n - 1) * TS, step_size=TS,
                          output_interval=TS, input=sig, output=out_names, fmi_type="CoSimulation")
    # A sampled controller: the outputs recorded after the step from t_k are the sample's outputs.
    got = np.column_stack([r[o] for o in out_names])[1:]
    want = np.column_stack([vec[o] for o in outs])[: len(got)]
    assert got.shape == (n - 1, len(outs))
    scale = np.maximum(np.abs(want), 1e-300)
    return float(np.max(np.abs(got - want) / scale))


def test_export_writes_vectors_main_and_fmu_that_match_bit_for_bit(tmp_path: Path) -> None:
    res = export_controller(BASE, CFG, tmp_path / "export")
    names = {p.name for p in res.files}
    assert {"vectors.csv", "main.c", "pneuid_controller.fmu"} <= names
    run = _replay(res.out_dir, tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "bit for bit" in run.stdout
    assert _fmu_matches(res, tmp_path) <= 1e-9
    with zipfile.ZipFile(res.fmu_path) as z:
        listed = set(z.namelist())
    assert "modelDescription.xml" in listed and any(p.startswith("binaries/") for p in listed)
    assert "sources/fmi2_pneuid_controller.c" in listed

    # The replay is a check that can fail: one logged value off by one part in 1e12 is reported.
    lines = res.vectors_path.read_text().splitlines()
    cells = lines[500].split(",")  # sample 499 (the header is line 0)
    cells[-1] = repr(float(cells[-1]) * (1 + 1e-12) + 1e-300)
    lines[500] = ",".join(cells)
    res.vectors_path.write_text("\n".join(lines) + "\n")
    run = _replay(res.out_dir, tmp_path)
    assert run.returncode == 1 and "largest difference" in run.stdout and "sample 499" in run.stdout


@pytest.mark.slow
def test_model_feedforward_and_learned_table_match_bit_for_bit(tmp_path: Path) -> None:
    ff = FeedforwardSpec(terms=("inertia", "viscous", "coulomb", "air_spring"), preview_s=0.01, mass_kg=10.0,
                         viscous_N_s_m=20.0, coulomb_N=2.0, polytropic_n=1.2)
    table = LearnedFeedforward("ff.csv", tuple(0.5 * np.sin(np.arange(1500) * 2e-3)))
    for i, spec in enumerate((replace(BASE, model_feedforward=ff), replace(BASE, model_feedforward=ff, learned=table))):
        res = export_controller(spec, CFG, tmp_path / f"export{i}")
        run = _replay(res.out_dir, tmp_path)
        assert run.returncode == 0 and "bit for bit" in run.stdout, run.stdout
        assert _fmu_matches(res, tmp_path) <= 1e-9


def test_no_compiler_writes_the_vectors_and_says_why_there_is_no_fmu(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import pneuid.export as export

    monkeypatch.setattr(export, "compiler", lambda: None)
    res = export_controller(BASE, CFG, tmp_path / "export", vectors=False)
    assert res.fmu_path is None and res.vectors_path is None
    assert any("no C compiler" in n for n in res.notes)
