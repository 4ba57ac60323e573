"""Model feedforward with delay preview: terms against hand computation, the controller file, the
simulator's previewed inputs, old files unchanged, and the exported C against Python."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.control.cascade import (
    PREVIEW_COLUMNS,
    TRAJECTORY_COLUMNS,
    CascadeController,
    FeedforwardSpec,
    LoopGains,
    controller_for,
    controller_from_dict,
    load_controller,
    model_feedforward,
    proposed,
    with_model_feedforward,
)
from pneuid.errors import InputError
from pneuid.sim.scan import run_scan
from pneuid.trajectory import scan_trajectory

CFG = PlantConfig()
TS = CFG.timing.ts_s
A, PSET = CFG.geometry.area_m2, CFG.p_set
FF = FeedforwardSpec(terms=("inertia", "viscous", "coulomb", "air_spring"), preview_s=0.011, mass_kg=12.0,
                     viscous_N_s_m=25.0, coulomb_N=3.0, coulomb_velocity_m_s=2e-3, polytropic_n=1.2)
BASE = proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((80.0, 20.0, 0.3),)))


def _hand(ff: FeedforwardSpec, now: tuple[float, ...], pre: tuple[float, ...]) -> tuple[float, list[float]]:
    """f_ff(r(t)) and Ṗ_i,ff written out term by term."""
    def f(x: float, v: float, a: float, j: float) -> tuple[float, float]:
        th = np.tanh(v / ff.coulomb_velocity_m_s)
        return (ff.mass_kg * a + ff.viscous_N_s_m * v + ff.coulomb_N * th,
                ff.mass_kg * j + ff.viscous_N_s_m * a + ff.coulomb_N * (1 - th**2) * a / ff.coulomb_velocity_m_s)

    f_now, _ = f(*now)
    f_pre, fd_pre = f(*pre)
    half = CFG.geometry.stroke_m / 2
    V0 = CFG.geometry.dead_volume_m3
    out = []
    for s in (1.0, -1.0):
        v_pre = V0 + A * (half + s * pre[0])
        v_now = V0 + A * (half + s * now[0])
        need = ff.polytropic_n * (PSET + s * f_pre / (2 * A)) * s * A * pre[1] / v_pre
        given = (PSET + s * f_now / (2 * A)) * s * A * now[1] / v_now
        out.append(s * fd_pre / (2 * A) + need - given)
    return f_now, out


def test_force_terms_against_hand_computation() -> None:
    v, a, j = 0.08, 1.2, -40.0
    f, fd = FF.force(0.0, v, a, j)
    th = np.tanh(v / 2e-3)
    assert f == pytest.approx(12.0 * a + 25.0 * v + 3.0 * th, rel=1e-14)
    assert fd == pytest.approx(12.0 * j + 25.0 * a + 3.0 * (1 - th * th) * a / 2e-3, rel=1e-14)
    only_m = replace(FF, terms=("inertia",))
    assert only_m.force(0.0, v, a, j) == pytest.approx((12.0 * a, 12.0 * j))


def test_one_controller_step_gives_the_hand_computed_feedforward() -> None:
    """At rest in the states, with x_m = x_ref and P_m = P_ref, the feedback is zero: the logs are the feedforward."""
    spec = replace(BASE, model_feedforward=FF)
    ctrl = controller_for(spec, CFG)
    assert ctrl.ext_names == (*TRAJECTORY_COLUMNS, "f_exc_N", *PREVIEW_COLUMNS)
    now, pre = (0.004, 0.07, 1.1, 35.0), (0.0048, 0.081, 0.9, -20.0)
    f_now, pdot = _hand(FF, now, pre)
    y = np.array([PSET + f_now / (2 * A), PSET - f_now / (2 * A), now[0]])
    x0 = ctrl.initial_state(CFG, y)
    x0[-2] = now[0] - now[1] * TS  # the previous encoder reading, so v_est is finite and known
    ext = np.array([*now, 0.0, *pre])
    _, _, log = ctrl.step_function(CFG)(x0, y, ext, ctrl.parameters(CFG))
    log = dict(zip(ctrl.log_names, np.asarray(log).ravel()))
    assert log["f_ref_N"] == pytest.approx(f_now, rel=1e-12)
    assert log["p1_ref_Pa"] == pytest.approx(y[0], rel=1e-14)
    assert log["pdot1_cmd_Pa_s"] == pytest.approx(pdot[0], rel=1e-9)
    assert log["pdot2_cmd_Pa_s"] == pytest.approx(pdot[1], rel=1e-9)


def test_preview_columns_are_the_trajectory_shifted_by_the_preview() -> None:
    ctrl = CascadeController(replace(BASE, model_feedforward=FF))
    traj = scan_trajectory(ts=TS)
    frame = ctrl.complete_ext(traj.to_frame(), CFG)
    n = 11
    for src, dst in zip(TRAJECTORY_COLUMNS, PREVIEW_COLUMNS):
        assert_allclose(frame[dst].to_numpy()[:-n], frame[src].to_numpy()[n:], rtol=0, atol=0)
        assert np.all(frame[dst].to_numpy()[-n:] == frame[src].to_numpy()[-1])
    given = traj.to_frame().assign(**{c: 1.0 for c in PREVIEW_COLUMNS})
    assert ctrl.complete_ext(given, CFG) is given  # a caller's own preview is kept


def test_controller_file_round_trip_and_old_files_unchanged(tmp_path: Path) -> None:
    spec = replace(BASE, model_feedforward=FF)
    path = spec.save(tmp_path / "ff.toml")
    back = load_controller(path)
    assert back == spec and back.key() == spec.key()
    old = BASE.save(tmp_path / "old.toml")
    assert "[feedforward]" not in old.read_text()
    loaded = load_controller(old)
    assert loaded.model_feedforward is None and loaded == BASE
    c_old, c_ff = controller_for(loaded, CFG), controller_for(spec, CFG)
    assert c_old.ext_names == (*TRAJECTORY_COLUMNS, "f_exc_N")
    assert "model_feedforward" not in c_old._structure(CFG)
    assert c_old.structure_key(CFG) != c_ff.structure_key(CFG)
    # θ of an old file is exactly the layout it always had (no model slots).
    assert not any(name.startswith("model_ff") for name, _ in c_old._theta(CFG).slots)


def test_paper_terms_without_preview_reproduce_the_paper_feedforward() -> None:
    """terms = inertia with the plant's M and no preview is (9) with M·a_ref: the same scan."""
    traj = scan_trajectory(ts=TS, stroke_m=0.02, dwell_s=0.05)
    paper = run_scan(controller_for(BASE, CFG), CFG, trajectory=traj).sim.frame
    ff = FeedforwardSpec(terms=("inertia",), preview_s=0.0, mass_kg=CFG.geometry.mass_kg)
    model = run_scan(controller_for(replace(BASE, model_feedforward=ff), CFG), CFG, trajectory=traj).sim.frame
    assert_allclose(model["x_m"], paper["x_m"], rtol=0, atol=1e-9)
    assert_allclose(model["u1_in_V"], paper["u1_in_V"], rtol=0, atol=1e-6)


def test_model_feedforward_with_preview_cuts_the_scan_error() -> None:
    plain = run_scan(controller_for(BASE, CFG), CFG).metrics["max_position_error_m"]
    spec = with_model_feedforward(BASE, CFG)
    assert abs(spec.model_feedforward.preview_s - CFG.total_delay_s - TS / 2) <= TS / 2 + 1e-12
    ff = run_scan(controller_for(spec, CFG), CFG).metrics["max_position_error_m"]
    assert ff < 0.5 * plain


def test_builder_reads_plant_and_valve_delay() -> None:
    class Valve:
        delay_s = 0.0143

    ff = model_feedforward(CFG.with_changes(structure={"viscous_N_s_m": 0.0}), Valve())
    assert ff.terms == ("inertia", "air_spring")
    assert ff.preview_s == pytest.approx(0.015)  # τ + T + T_s/2 = 14.8 ms → 15 samples
    assert ff.mass_kg == CFG.geometry.mass_kg and ff.polytropic_n == CFG.conditions.polytropic_n
    assert model_feedforward(CFG).viscous_N_s_m == CFG.structure.viscous_N_s_m


@pytest.mark.parametrize(
    ("table", "key", "words"),
    [
        ({"terms": ["inertia", "spring"]}, "feedforward.terms", "unknown term"),
        ({"terms": "inertia"}, "feedforward.terms", "must be a list"),
        ({"terms": ["inertia", "inertia"]}, "feedforward.terms", "twice"),
        ({"preview_s": 0.0105}, "feedforward.preview_s", "whole number of samples"),
        ({"preview_s": 11.0}, "feedforward.preview_s", "ms meant"),
        ({"preview_s": -0.001}, "feedforward.preview_s", "negative"),
        ({"mass_kg": True}, "feedforward.mass_kg", "finite number"),
        ({"terms": ["inertia"]}, "feedforward.mass_kg", "missing"),
        ({"polytropic_n": 1.7}, "feedforward.polytropic_n", "[1, 1.4]"),
        ({"gain": 1.0}, "feedforward.gain", "unknown key"),
        ("on", "feedforward", "must be a table"),
    ],
)
def test_bad_feedforward_table_is_one_input_error(table: object, key: str, words: str) -> None:
    data = BASE.to_dict()
    if isinstance(table, dict) and "mass_kg" not in table and key != "feedforward.mass_kg":
        table = {"mass_kg": 10.0, **table}
    data["feedforward"] = table
    with pytest.raises(InputError) as err:
        controller_from_dict(data, "ctl.toml")
    assert err.value.field == key and words in err.value.problem, str(err.value)


def test_feedforward_false_with_a_table_is_refused() -> None:
    data = replace(BASE, model_feedforward=FF).to_dict()
    data["controller"]["feedforward"] = False
    with pytest.raises(InputError, match="controller.feedforward"):
        controller_from_dict(data, "ctl.toml")


def test_simulate_cli_bad_table_is_one_line(tmp_path: Path) -> None:
    from pneuid.cli import main

    path = replace(BASE, model_feedforward=FF).save(tmp_path / "ctl.toml")
    path.write_text(path.read_text().replace("preview_s = 0.011", "preview_s = 0.0115"))
    r = CliRunner().invoke(main, ["simulate", "--controller", str(path)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "ctl.toml" in lines[0] and "feedforward.preview_s" in lines[0], r.output
    assert "Traceback" not in r.output


def test_exported_c_matches_python_with_the_model_feedforward(tmp_path: Path) -> None:
    from test_export import _c_replay, _compare, _python_replay

    from pneuid.export import export_controller

    spec = replace(BASE, model_feedforward=FF)
    ctrl = controller_for(spec, CFG)
    f = run_scan(ctrl, CFG).sim.frame
    y = f[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
    ext = ctrl.complete_ext(f.assign(f_exc_N=0.0), CFG)[list(ctrl.ext_names)].to_numpy()
    res = export_controller(spec, CFG, tmp_path / "export", vectors=False, fmu=False)
    d = json.loads(res.json_path.read_text())
    assert d["feedforward"]["model"] == "model" and d["feedforward"]["preview_samples"] == 11
    assert d["signals"]["ext"] == list(ctrl.ext_names)
    assert "x_ref_pre" in res.h_path.read_text() and "*_pre" in res.readme_path.read_text()
    u_py, log_py = _python_replay(spec, y, ext)
    u_c, log_c = _c_replay(res.out_dir, tmp_path, y, ext)
    _compare(u_c, log_c, u_py, log_py)
    assert np.ptp(u_c, axis=0).min() > 0.5
    assert np.ptp(log_py[:, ctrl.log_names.index("pdot1_cmd_Pa_s")]) > 0
