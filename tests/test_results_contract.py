"""The result contract (docs/design.md §12): every result type has ``report``, ``to_frame``,
``to_dict``, ``save`` and ``plot``, doing something real; responses convert to python-control;
one margins type for design and measurement (§8); a tuned result builds its controller itself."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import control
import numpy as np
import pandas as pd
import pytest
from numpy.testing import assert_allclose

import pneuid
from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeController, LoopGains, conventional, proposed, with_model_feedforward
from pneuid.errors import InputError
from pneuid.io import read_toml, to_plain

CFG = PlantConfig()
TS = CFG.timing.ts_s
PNG = b"\x89PNG\r\n\x1a\n"


def _json_round_trip(d: dict) -> dict:
    text = json.dumps(d, allow_nan=False)  # plain JSON types only: no numpy, no nan
    back = json.loads(text)
    assert back == d
    return back


def _pngs(paths: dict, out: Path, names: set[str]) -> None:
    assert set(paths) == names
    for p in paths.values():
        assert isinstance(p, Path) and p.parent == out
        assert p.read_bytes()[:8] == PNG


# ====================================================================== fixtures (cheap builds)
@pytest.fixture(scope="module")
def valve_fit(tmp_path_factory: pytest.TempPathFactory):
    """A valve fit on one short synthetic run, loaded from files (so the fit knows its inputs)."""
    from pneuid.identify.synth import excitation, plant_valve_model, simulate_model_run

    truth = plant_valve_model(CFG, (2, 2), x_range=(0.0, 0.9))
    run = simulate_model_run(truth, excitation(0.8, 2e-4, seed=3), 2e-4, p0=(CFG.p_ambient, CFG.p_ambient),
                             noise_Pa=200.0, seed=1)
    d = tmp_path_factory.mktemp("fit")
    pneuid.save_run(run, None, d / "run.csv")
    loaded = pneuid.load_run(d / "run.csv")
    return pneuid.fit_valve([loaded], degree=(2, 2), variable_range=(0.0, 0.9)), d


@pytest.fixture(scope="module")
def scan():
    from pneuid.trajectory import scan_trajectory

    traj = scan_trajectory(ts=TS, stroke_m=0.02, dwell_s=0.05)
    return pneuid.run_scan(CascadeController(conventional()), CFG, trajectory=traj)


@pytest.fixture(scope="module")
def frf():
    return pneuid.measure_frequency_response(CascadeController(conventional()), seed=0, n_lines=12, periods=2,
                                             settle_s=2.0)


@pytest.fixture(scope="module")
def learned():
    from pneuid.learn import LearnOptions, design_model, learn

    base = with_model_feedforward(proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                                           position=LoopGains(3000.0, 6000.0, 4.0, 40.0)), CFG)
    errors = iter([3e-5, 3e-5, 1e-5, 5e-6])  # the first table twice (the noise floor), then one trial per update
    t = np.arange(400) * TS

    def trial(spec, seed):  # type: ignore[no-untyped-def]
        x_ref = 0.01 * np.sin(2 * np.pi * 2.0 * t)
        return pd.DataFrame({"time_s": t, "x_ref_m": x_ref, "x_m": x_ref - next(errors) * np.sin(2 * np.pi * 5.0 * t)})

    return learn(base, CFG, trial, design_model(base, CFG), LearnOptions(iterations=2))


@pytest.fixture(scope="module")
def robust(tuned_presets: dict, tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("rob")
    tol = d / "tolerances.toml"
    tol.write_text("[mass_kg]\nrel = 0.1\n")
    from pneuid.robustness import robustness

    return robustness(tuned_presets["case1"].spec, CFG, tolerances=tol, samples=0, seed=0, jobs=1), tol


# ====================================================================== one cleaner
def test_to_plain_gives_plain_json_types() -> None:
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class P:
        a: float
        b: tuple

    raw = {"x": np.float64(1.5), "n": np.int64(3), "ok": np.bool_(True), "arr": np.array([1.0, np.nan]),
           "inf": math.inf, "path": Path("a/b"), "z": 1 + 2j, "p": P(2.0, (np.float32(0.5),)), 4: None}
    plain = to_plain(raw)
    assert plain == {"x": 1.5, "n": 3, "ok": True, "arr": [1.0, None], "inf": None, "path": "a/b", "z": [1.0, 2.0],
                     "p": {"a": 2.0, "b": [0.5]}, "4": None}
    assert type(plain["n"]) is int and type(plain["ok"]) is bool
    toml = to_plain(raw, drop_none=True, nonfinite="drop")
    assert "4" not in toml and toml["inf"] == math.inf and math.isnan(toml["arr"][1])
    assert "nan" not in to_plain({"nan": math.nan, "keep": [math.nan]}, drop_none=True, nonfinite="drop")


# ====================================================================== one margins type
def test_design_and_measured_margins_are_one_type_with_one_gain_margin() -> None:
    from pneuid.analysis import DelayTF, as_frequency_function, margins
    from pneuid.sim.freqresp import MeasuredMargins, loop_margins

    assert pneuid.Margins is MeasuredMargins is pneuid.analysis.Margins
    # PI · lead / (M s²) · e^{−sτ}: conditionally stable, −180° is crossed below the gain crossover
    # (|L| > 1, a gain-decrease bound) and above it (the gain margin); the lower crossing is the one
    # nearer 0 dB, which the rule "smallest |log GM| of all" would have reported.
    M, kp, ki, tau, fz, fp = 10.0, 3000.0, 20000.0, 0.005, 2.0, 8.0
    s = control.tf("s")
    rational = (kp + ki / s) * (1 + s / (2 * np.pi * fz)) / (1 + s / (2 * np.pi * fp)) / (M * s**2)
    L = DelayTF.from_tf(rational) * DelayTF.delay(tau)
    design = margins(L, omega_limits=(0.05, 2 * np.pi * 60.0))
    f = np.geomspace(0.01, 60.0, 2000)
    H = as_frequency_function(L)
    measured = loop_margins(f, H.at_omega(2 * np.pi * f))
    assert type(design) is type(measured) and design.source == "design" and measured.source == "measured"
    below = design.all_phase_crossovers_hz < design.gain_crossover_hz
    assert below.sum() == 1 and design.all_gain_margins_db[below][0] < 0
    assert abs(design.all_gain_margins_db[below][0]) < design.gain_margin_db  # nearer 0 dB, not chosen
    assert design.phase_crossover_hz > design.gain_crossover_hz
    assert_allclose(abs(H.at_omega(np.array([design.phase_crossover_omega]))), 10 ** (-design.gain_margin_db / 20))
    assert measured.phase_crossover_hz == pytest.approx(design.phase_crossover_hz, rel=1e-3)
    assert measured.gain_margin_db == pytest.approx(design.gain_margin_db, abs=0.02)
    assert measured.phase_margin_deg == pytest.approx(design.phase_margin_deg, abs=0.05)
    _json_round_trip(design.to_dict())
    assert f"{design.gain_margin_db:.2f} dB" in design.report()


def test_tuner_achieved_table_uses_the_margins_summary(tuned_presets: dict) -> None:
    from pneuid.analysis import FrequencyFunction, margins
    from pneuid.tuning.sampled import sampled_loops

    res = tuned_presets["case1"]
    sl = sampled_loops(res.model, res.spec.pressure, res.spec.predictor)
    cx = res.spec.position.block().discrete(TS)
    Lx = FrequencyFunction(lambda z: cx(z) * sl.position_plant(z), TS, (0.1, math.pi / TS), "L_x")
    m = margins(Lx, omega_limits=(0.1, math.pi / TS))
    reached = res.spec.achieved["position"]
    assert reached["gain_margin_db"] == pytest.approx(m.gain_margin_db, abs=1e-9)
    assert reached["phase_crossover_hz"] == pytest.approx(m.phase_crossover_hz, rel=1e-9)
    assert reached["phase_margin_deg"] == pytest.approx(m.phase_margin_deg, abs=1e-9)
    assert reached == {**reached, **{k: v for k, v in to_plain(m.summary(), drop_none=True, nonfinite="drop").items()}}
    # the design loop as python-control data is the same L_x
    f = np.geomspace(0.1, 490.0, 5)
    assert_allclose(res.to_frd("position_open_loop", f).frdata[0, 0], Lx.at_omega(2 * np.pi * f), rtol=1e-12)


# ====================================================================== ValveFit
def test_valve_fit_contract(valve_fit, tmp_path: Path) -> None:
    fit, d = valve_fit
    d_plain = _json_round_trip(fit.to_dict())
    assert d_plain["model"]["delay"]["transport_s"] == pytest.approx(fit.model.transport_delay_s)
    assert set(d_plain["nrmse"]) == set(fit.nrmse)
    frame = fit.to_frame()
    assert {"value", "stderr"} <= set(frame.columns) and "delay" in frame.index
    assert f"{fit.model.transport_delay_s * 1e3:.2f}" in fit.report()
    path = fit.save(tmp_path / "valve.json")
    assert pneuid.load_valve(path).transport_delay_s == pytest.approx(fit.model.transport_delay_s)
    for victim in ("run.csv", "run.toml"):  # never over the runs it was fitted to
        before = (d / victim).read_bytes()
        with pytest.raises(InputError, match="refusing to overwrite"):
            fit.save(d / victim)
        assert (d / victim).read_bytes() == before
    out = tmp_path / "plots"
    _pngs(fit.plot(out), out, {"flow_map", "pressure_run", "residuals"})


# ====================================================================== TuneResult / StageResult
def test_tune_result_contract(tuned_presets: dict, tmp_path: Path) -> None:
    res = tuned_presets["case1"]
    assert type(res) is pneuid.TuneResult and res.plant == CFG and res.valve is None
    d = _json_round_trip(res.to_dict())
    assert d["status"] == res.status and d["controller"]["pressure1"]["kp_1_s"] == pytest.approx(res.spec.pressure[0].kp)
    frame = res.to_frame()
    assert list(frame.columns) == ["loop", "quantity", "target", "reached", "unit", "met"]
    pm = frame[(frame.loop == "position") & (frame.quantity == "phase margin")]["reached"].iloc[0]
    assert pm == pytest.approx(res.position.reached["phase_margin_deg"])
    text = res.report()
    assert f"{pm:10.2f}".strip() in text and res.status.upper() in text
    path = res.save(tmp_path / "c.toml")
    assert read_toml(path)["controller"]["valve_model"] == "plant"
    assert pneuid.load_controller(path).pressure == res.spec.pressure
    out = tmp_path / "plots"
    _pngs(res.plot(out), out, {"loops"})
    # the controller runs on the simulator without a file
    assert isinstance(res.controller(), CascadeController)
    # a design loop's response as python-control data
    frd = res.to_frd("pressure1", np.array([1.0, 10.0]))
    assert isinstance(frd, control.FrequencyResponseData) and frd.dt == TS
    assert_allclose(frd.omega, 2 * np.pi * np.array([1.0, 10.0]))
    with pytest.raises(InputError, match="no design loop"):
        res.to_frd("nope")


def test_stage_result_contract(tuned_presets: dict, tmp_path: Path) -> None:
    st = tuned_presets["case1"].pressure
    d = _json_round_trip(st.to_dict())
    assert d["stage"] == "pressure" and len(d["history"]) == st.starts_tried
    frame = st.to_frame()
    assert len(frame) == st.starts_tried and {"start", "status", "violation"} <= set(frame.columns)
    assert f"starts {st.starts_feasible}/{st.starts_tried} feasible" in st.report()
    assert json.loads(st.save(tmp_path / "p.json").read_text())["status"] == st.status
    _pngs(st.plot(tmp_path), tmp_path, {"starts"})


def test_tuned_result_carries_its_valve_model(tuned_presets: dict, valve_fit, tmp_path: Path) -> None:
    from pneuid.tuning.result import UNSAVED_VALVE

    fit, _ = valve_fit
    res = tuned_presets["case1"].with_inputs(CFG, fit.model)
    assert res.valve is fit.model and res.spec.valve_model == UNSAVED_VALVE
    ctrl = res.controller()
    assert isinstance(ctrl, CascadeController)
    # a controller from spec alone cannot silently fall back to the plant's valve law
    with pytest.raises(InputError, match="valve model file not found"):
        pneuid.controller_for(res.spec, CFG)
    path = res.save(tmp_path / "tuned.toml")
    assert read_toml(path)["controller"]["valve_model"] == "tuned.valve.json"
    assert pneuid.load_valve(tmp_path / "tuned.valve.json").transport_delay_s == fit.model.transport_delay_s
    spec = pneuid.load_controller(path)
    assert spec.pressure == res.spec.pressure
    pneuid.controller_for(spec, CFG, path)
    # a controller named file is an input: never written over
    named = replace(tuned_presets["case1"], spec=replace(tuned_presets["case1"].spec, valve_model="v.json"))
    (tmp_path / "v.json").write_text("{}")
    with pytest.raises(InputError, match="refusing to overwrite"):
        named.save(tmp_path / "v.json")
    assert (tmp_path / "v.json").read_text() == "{}"


# ====================================================================== ScanResult
def test_scan_result_contract(scan, tmp_path: Path) -> None:
    d = _json_round_trip(scan.to_dict())
    assert d["metrics"]["max_position_error_m"] == pytest.approx(scan.metrics["max_position_error_m"])
    frame = scan.to_frame()
    assert {"time_s", "x_ref_m", "x_m", "p1_Pa", "p2_Pa"} <= set(frame.columns)
    assert f"{scan.metrics['max_position_error_m'] * 1e6:10.1f}" in scan.report()
    paths = scan.save(tmp_path)
    assert json.loads(paths["json"].read_text())["metrics"] == d["metrics"]
    assert_allclose(pd.read_csv(paths["csv"])["x_m"], frame["x_m"], rtol=1e-11)
    _pngs(scan.plot(tmp_path), tmp_path, {"scan"})
    resp = scan.to_timeresp()
    assert isinstance(resp, control.TimeResponseData)
    assert resp.output_labels[:3] == ["x_m", "p1_Pa", "p2_Pa"] and resp.input_labels[0] == "x_ref_m"
    assert_allclose(resp.time, frame["time_s"])
    assert_allclose(resp.outputs[0], frame["x_m"])
    assert_allclose(resp.inputs[0], frame["x_ref_m"])


# ====================================================================== MeasuredFRF
def test_measured_frf_contract(frf, tmp_path: Path) -> None:
    d = _json_round_trip(frf.to_dict())
    assert d["margins"] == frf.margins().to_dict() and len(d["f_hz"]) == len(frf.f_hz)
    assert_allclose(np.array(d["lines"]["pressure_loop"]["re"]) + 1j * np.array(d["lines"]["pressure_loop"]["im"]),
                    frf.pressure_loop)
    frame = frf.to_frame()
    assert {"f_hz", "pressure_loop_re", "position_open_loop_phase_deg"} <= set(frame.columns)
    m = frf.margins()
    assert f"{m.stability_margin:.3f}" in frf.report()
    paths = frf.save(tmp_path / "m")
    back = pneuid.MeasuredFRF.load(tmp_path / "m")
    assert_allclose(back.position_open_loop, frf.position_open_loop, rtol=1e-10)
    with pytest.raises(InputError, match="refusing to overwrite"):
        back.save(tmp_path / "m")  # the folder it was loaded from
    assert paths["json"].is_file()
    out = tmp_path / "plots"
    _pngs(frf.plot(out), out, {"pressure_loop", "position_loop"})
    for name in ("pressure_loop", "position_open_loop"):
        frd = frf.to_frd(name)
        assert isinstance(frd, control.FrequencyResponseData)
        assert_allclose(frd.omega, 2 * np.pi * frf.f_hz)
        assert_allclose(frd.frdata[0, 0], frf.response(name))


# ====================================================================== LearnResult
def test_learn_result_contract(learned, tmp_path: Path) -> None:
    d = _json_round_trip(learned.to_dict())
    assert d["status"] == learned.status and len(d["iterations"]) == len(learned.iterations)
    frame = learned.to_frame()
    assert list(frame["iteration"]) == [0, 1, 2] and "max_position_error_m" in frame
    first = learned.iterations[0]["max_position_error_m"] * 1e6
    assert f"{first:14.1f}" in learned.report()
    paths = learned.save(tmp_path)
    assert json.loads(paths["json"].read_text())["status"] == learned.status
    assert len(pd.read_csv(paths["csv"])) == len(learned.table)
    _pngs(learned.plot(tmp_path), tmp_path, {"learn"})
    resp = learned.to_timeresp()
    n = len(resp.time)
    assert resp.output_labels == ["first_error_m", "last_error_m"]
    assert_allclose(resp.outputs[0], learned.first_error[:n])
    assert_allclose(resp.outputs[1], learned.last_error[:n])


# ====================================================================== RobustnessResult
def test_robustness_result_contract(robust, tmp_path: Path) -> None:
    r, tol = robust
    d = _json_round_trip(r.to_dict())
    assert d["plants"]["total"] == len(r.rows) == 3  # nominal and two corners
    frame = r.to_frame()
    assert {"label", "stable", "min_phase_margin_deg", "mass_kg"} <= set(frame.columns)
    assert f"{r.stable_fraction * 100:.1f} %" in r.report()
    paths = r.save(tmp_path)
    assert json.loads(paths["json"].read_text())["stable_fraction"] == pytest.approx(r.stable_fraction)
    _pngs(r.plot(tmp_path), tmp_path, {"hist", "scatter"})
    # the tolerance file the study read is an input
    named = replace(r, options={**r.options, "tolerances": str(tmp_path / "robustness.json")})
    before = (tmp_path / "robustness.json").read_bytes()
    with pytest.raises(InputError, match="refusing to overwrite"):
        named.save(tmp_path)
    assert (tmp_path / "robustness.json").read_bytes() == before
