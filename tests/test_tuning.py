"""The tuner: targets reached and verified on the implemented sampled loops, multi-start, infeasibility, presets."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import control

from pneuid.config import PlantConfig
from pneuid.control.cascade import LoopGains, PredictorSpec, load_controller
from pneuid.tuning import nlp, position, pressure, tuner, verify
from pneuid.tuning.model import DesignModel
from pneuid.tuning.sampled import pressure_plant
from pneuid.tuning.spec import PositionTargets, preset

from conftest import N_STARTS as N


@pytest.fixture(scope="module")
def model() -> DesignModel:
    return DesignModel.from_plant(PlantConfig())


@pytest.fixture(scope="module")
def presets(tuned_presets: dict[str, tuner.TuneResult]) -> dict[str, tuner.TuneResult]:
    return tuned_presets


def _sampled_loop(model: DesignModel, i: int, g: LoopGains, p: PredictorSpec) -> control.StateSpace:
    """L_i = C_d (G_i + M_i) assembled by python-control from the discrete parts the simulator runs."""
    ts = model.ts_s
    G = pressure_plant(model.pressure[i], ts).ss.ss()
    return control.series(control.parallel(G, p.compensator().discrete(ts).ss().ss()), g.block().discrete(ts).ss())


def test_pm_target_reached_and_verified_on_the_sampled_loop(model: DesignModel) -> None:
    """PM is the active target (no GM target): the NLP meets it within 0.5° on the sampled loop, python-control
    agrees on the same discrete loop, and the continuous exact-delay model is close (a cross-check)."""
    t = replace(preset("case1").pressure, gain_margin_db=None)
    res, gains, preds = pressure.tune_pressure(model, t, n_starts=3)
    assert res.status == "ok" and res.starts_feasible >= 1
    for i in (0, 1):
        reached = res.reached[f"pressure{i + 1}"]
        L = _sampled_loop(model, i, gains[i], preds[i])
        _, pm, _, _, wgc, _ = control.stability_margins(L, method="frd")
        assert abs(pm - 35.0) < 0.5
        assert reached["phase_margin_deg"] == pytest.approx(pm, abs=1e-3)
        assert reached["gain_crossover_hz"] == pytest.approx(wgc / (2 * math.pi), rel=1e-4)
        assert reached["stable"] and np.all(np.abs(control.feedback(L, 1).poles()) < 1.0)
        cont = reached["continuous"]
        assert abs(cont["phase_margin_deg"] - pm) < 3.0
    assert res.reached["bandwidth_90_hz"] > 5.0


def test_multistart_beats_a_single_bad_start(model: DesignModel, presets: dict[str, tuner.TuneResult]) -> None:
    """The position loop has local optima: a start at a low crossover with little lead stops at one
    (a lead centred far below crossover, PM not active); the multi-start finds the better one."""
    r1 = presets["case1"]
    gains, preds = r1.spec.pressure, r1.spec.predictor
    t = preset("case1").position
    bad = position.PositionStart(wc=2 * math.pi * 1.0, ratio=4.5, lead_deg=30.0)
    single, _ = position.tune_position(model, t, gains, preds, starts=[bad])
    multi, _ = position.tune_position(model, t, gains, preds, n_starts=N)
    assert single.status == multi.status == "ok"
    assert multi.reached["gain_crossover_hz"] >= single.reached["gain_crossover_hz"] - 1e-9
    assert multi.reached["gain_crossover_hz"] > single.reached["gain_crossover_hz"] + 0.3
    scores = [h["gain_crossover_hz"] for h in multi.history if h.get("violation") == 0.0]
    assert multi.reached["gain_crossover_hz"] == pytest.approx(max(scores))


def test_impossible_target_is_reported_not_raised(model: DesignModel) -> None:
    t = replace(preset("case1").pressure, phase_margin_deg=89.0)
    res, gains, preds = pressure.tune_pressure(model, t, n_starts=2)
    assert res.status == "infeasible" and res.starts_feasible == 0
    assert any("phase margin" in u for u in res.unmet)
    # the compromise is the most phase margin a PI on an integrator with delay can have with the integral bound
    pm = res.reached["pressure1"]["phase_margin_deg"]
    assert 70.0 < pm < 90.0 - math.degrees(math.atan(1 / t.integral_ratio)) + 0.5
    assert res.reached["pressure1"]["stable"]


def test_elastic_resolve_that_meets_every_target_is_ok(model: DesignModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """No plain start comes back (forced here); the elastic re-solve meets every target, verified on the
    sampled loop: the stage is ok, not a compromise."""
    t = preset("case1").pressure
    real = pressure._multistart
    monkeypatch.setattr(pressure, "_multistart", lambda nlp, *a: ([], real(nlp, *a)[1]) if not nlp.elastic else real(nlp, *a))
    res, gains, preds = pressure.tune_pressure(model, t, n_starts=2)
    assert res.status == "ok" and res.unmet == [] and res.starts_feasible == 1
    for i in (1, 2):
        assert res.reached[f"pressure{i}"]["stable"]
        assert res.reached[f"pressure{i}"]["phase_margin_deg"] >= 35.0 - 0.5


def test_a_target_missed_on_the_sampled_loop_is_not_ok(model: DesignModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """The verification decides: when the implemented loop's gain margin falls short (here 1 dB taken off
    what the verification measures), the stage is infeasible and says which target, even though the
    NLP believed it met."""
    real = pressure.verify_pressure

    def short(*args: object, **kw: object) -> dict:
        out = real(*args, **kw)
        for i in (1, 2):
            out[f"pressure{i}"]["gain_margin_db"] -= 1.0
            out[f"pressure{i}"]["all_gain_margins_db"] = [g - 1.0 for g in out[f"pressure{i}"]["all_gain_margins_db"]]
        return out

    monkeypatch.setattr(pressure, "verify_pressure", short)
    res, _, _ = pressure.tune_pressure(model, preset("case1").pressure, n_starts=2)
    assert res.status == "infeasible"
    assert any("gain margin" in u for u in res.unmet), res.unmet


def test_infeasible_tune_result(model: DesignModel) -> None:
    spec = replace(preset("case1"), n_starts=2, position=PositionTargets(phase_margin_deg=170.0, gain_margin_db=9.6))
    res = tuner.tune(model, spec=spec)
    assert res.status == "infeasible" and not res.feasible
    assert res.position.status == "infeasible" and res.position.unmet
    assert res.spec.achieved["status"] == "infeasible"
    assert "NO" in res.report() and "not met" in res.report()


def test_presets_give_the_papers_ordering(presets: dict[str, tuner.TuneResult]) -> None:
    c1, c2, c3 = presets["case1"], presets["case2"], presets["case3"]
    for r in (c1, c2, c3):
        assert r.feasible, r.report()
        assert r.pressure.reached["stable"] and r.position.reached["stable"]
    # Table I: the predictor (and the higher gains it allows) raises the −90° bandwidth of f̂/f_ref
    bw = {k: r.pressure.reached["bandwidth_90_hz"] for k, r in presets.items()}
    assert bw["case2"] > 1.8 * bw["case1"]
    assert bw["case3"] == pytest.approx(bw["case2"])
    assert min(c2.pressure.reached[f"pressure{i}"]["phase_margin_deg"] for i in (1, 2)) >= 35.0 - 0.5
    # issue target: ≥ 31 Hz at PM ≥ 35° and GM ≥ 6 dB with the paper's K1 = 0.3, K2 = 0.4, ε = 2π, on the sampled loop
    assert bw["case2"] >= 31.0
    for i in (1, 2):
        assert c2.pressure.reached[f"pressure{i}"]["gain_margin_db"] >= 6.0 - 0.2
    # case 2 keeps case 1's position gains; on the faster inner loops they have larger margins (Table II)
    assert c2.spec.position == c1.spec.position and c2.position.status == "kept"
    assert c2.position.reached["gain_margin_db"] > c1.position.reached["gain_margin_db"] + 3.0
    assert c2.position.reached["phase_margin_deg"] >= c1.position.reached["phase_margin_deg"]
    # case 3 retunes the position loop: more bandwidth than both, at its (larger) margins
    for key in ("gain_crossover_hz", "bandwidth_3db_hz"):
        assert c3.position.reached[key] > c2.position.reached[key]
        assert c3.position.reached[key] > c1.position.reached[key]
    assert c3.position.reached["gain_margin_db"] >= 9.6 - 0.2 and c3.position.reached["phase_margin_deg"] >= 26.0 - 0.5
    assert c3.position.reached["bandwidth_3db_hz"] >= 11.0  # issue target
    assert c1.position.reached["gain_margin_db"] >= 7.0 - 0.2 and c1.position.reached["phase_margin_deg"] >= 22.0 - 0.5


def test_integral_objective_maximises_ki_at_the_same_margins(presets: dict[str, tuner.TuneResult]) -> None:
    """objective = "integral" (MIGO) gives a larger k_i than the crossover objective, margins held."""
    c3 = presets["case3"]
    t = replace(preset("case3").position, objective="integral")
    res, xg = position.tune_position(c3.model, t, c3.spec.pressure, c3.spec.predictor, n_starts=N)
    assert res.status == "ok" and res.targets["objective"] == "integral gain"
    assert xg.ki > 1.2 * c3.spec.position.ki
    assert res.reached["gain_margin_db"] >= 9.6 - 0.2 and res.reached["phase_margin_deg"] >= 26.0 - 0.5
    assert res.reached["stable"]
    assert max(h["ki_N_m_s"] for h in res.history if h.get("violation") == 0.0) == pytest.approx(xg.ki)


def test_controller_file_holds_gains_and_achieved(presets: dict[str, tuner.TuneResult], tmp_path: Path) -> None:
    r = presets["case3"]
    path = r.save(tmp_path / "c3.toml")
    back = load_controller(path)
    assert back.pressure == r.spec.pressure and back.position == r.spec.position
    assert back.predictor == r.spec.predictor and back.structure == "proposed" and back.ts_s == 1e-3
    a = back.achieved
    assert a["status"] == "ok" and a["preset"] == "case3"
    p1 = a["pressure"]["pressure1"]
    for key in ("phase_margin_deg", "gain_crossover_hz", "gain_margin_db", "phase_crossover_hz", "stable", "method"):
        assert key in p1
    assert a["pressure"]["bandwidth_90_hz"] > 20.0 and a["pressure"]["targets"]["phase_margin_deg"] == 35.0
    x = a["position"]
    for key in ("gain_margin_db", "phase_crossover_hz", "phase_margin_deg", "gain_crossover_hz", "bandwidth_3db_hz",
                "stable", "spectral_radius", "starts_tried", "starts_feasible", "solver_status"):
        assert key in x
    assert not list(tmp_path.glob(".*.tmp"))


def test_report_and_frame(presets: dict[str, tuner.TuneResult]) -> None:
    r = presets["case2"]
    text = r.report()
    assert "OK" in text and "kept" in text and "MSP" in text
    df = r.to_frame()
    assert {"loop", "quantity", "target", "reached", "unit", "met"} <= set(df.columns)
    pm = df[(df.loop == "pressure1") & (df.quantity == "phase margin")].iloc[0]
    assert pm.target == 35.0 and pm.met


def test_progress_is_reported(model: DesignModel) -> None:
    calls: list[tuple[int, int]] = []
    tuner.tune(model, spec=replace(preset("case1"), n_starts=1, position=replace(preset("case1").position, lead_max_deg=79.0)),
               progress=lambda d, n: calls.append((d, n)))
    assert calls and calls[-1] == (2, 2) and [d for d, _ in calls] == sorted(d for d, _ in calls)


@pytest.mark.slow
def test_altered_plant_still_verified_stable() -> None:
    """15 kg and 12 ms of valve delay: the pressure loops' gain-margin target is out of reach, and the
    report says so (naming the loop and the target) while both loops of the compromise are proven stable."""
    plant = PlantConfig().with_changes(geometry={"mass_kg": 15.0}, timing={"valve_delay_s": 0.012})
    r = tuner.tune(plant, None, replace(preset("case3"), n_starts=N))
    assert r.model.pressure[0].delay_s == pytest.approx(0.0125)
    assert not r.feasible
    assert len(r.pressure.unmet) == 1 and r.pressure.unmet[0].startswith("pressure1: gain margin "), r.pressure.unmet
    assert r.position.unmet == []
    assert r.pressure.reached["stable"] and r.position.reached["stable"]
    assert r.position.reached["gain_margin_db"] >= 9.6 - 0.2
    # the longer delay costs pressure bandwidth
    assert r.pressure.reached["bandwidth_90_hz"] < 25.0


def test_cascade_stability_verdict_where_analysis_aliases() -> None:
    """A cascade whose roots all lie in the left half-plane (Newton), which an earlier
    analysis.count_rhp_zeros miscounted; analysis and the independent count of the tests get it right
    on the continuous model, and the sampled cascade the tuner decides on is stable too.
    """
    from rhp_count import count_rhp_roots

    from pneuid.analysis import count_rhp_zeros
    from pneuid.control.cascade import LoopGains, PredictorSpec

    plant = PlantConfig().with_changes(geometry={"mass_kg": 15.0}, timing={"valve_delay_s": 0.012})
    dm = DesignModel.from_plant(plant)
    g = (LoopGains(108.3341650485622, 1395.4815957856347, 18.76538385756369, 60.0),
         LoopGains(102.06671399023728, 1250.5346461053064, 6.1562571275080815, 60.0))
    p = (PredictorSpec("msp", 0.3, 2 * math.pi, 0.01), PredictorSpec("msp", 0.4, 2 * math.pi, 0.01))
    xg = LoopGains(5490.404026443184, 30493.54992455134, 1.6634814877339363, 80.0)
    Tx = dm.position_closed_loop(xg, dm.pressure_loops(g, p))
    assert count_rhp_roots(Tx.den).count == 0
    assert count_rhp_zeros(Tx.den)[0] == 0
    # Newton from right-half-plane and near-axis starts ends in the left half-plane
    q = Tx.den
    for s0 in (1 + 508j, 50 + 300j, 5 + 50j, 0.5 + 2j):
        s = complex(s0)
        for _ in range(80):
            h = 1e-6
            d = (q(np.array([s + h]))[0] - q(np.array([s - h]))[0]) / (2 * h)
            s = s - q(np.array([s]))[0] / d
        assert s.real < 0.0
    assert verify.verify_position(dm, xg, g, p)["stable"]


@pytest.mark.slow
def test_result_does_not_depend_on_the_number_of_workers(model: DesignModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """Starts on one process or on forked workers: the same controller and the same report counts."""
    spec = replace(preset("case1"), n_starts=3)
    out = []
    for jobs in ("1", "2"):
        monkeypatch.setenv("PNEUID_JOBS", jobs)
        tuner.clear_cache()
        out.append(tuner.tune(model, spec=spec))
    assert out[0].spec == out[1].spec
    assert out[0].pressure.history == out[1].pressure.history and out[0].position.history == out[1].position.history


def _radical_inverse(i: int, base: int) -> float:
    f, r = 1.0, 0.0
    while i > 0:
        f /= base
        r += f * (i % base)
        i //= base
    return r


def test_starts_follow_the_unscrambled_halton_sequence() -> None:
    """Point 0 is the centre of the box, point i ≥ 1 the i-th Halton point (radical inverses in bases 2, 3, 5, ...)."""
    assert nlp._halton_point(0, 5) == [0.5] * 5
    for i in (1, 2, 7, 31):
        assert nlp._halton_point(i, 5) == [_radical_inverse(i, b) for b in (2, 3, 5, 7, 11)]


def test_stage_cache_is_bounded_and_hands_out_copies(monkeypatch: pytest.MonkeyPatch) -> None:
    """A hit returns a copy of what the miss computed; the least recently used entry goes first."""
    monkeypatch.setattr(tuner, "_CACHE_SIZE", 2)
    tuner.clear_cache()
    calls: list[str] = []

    def make(tag: str) -> object:
        calls.append(tag)
        return {"tag": tag}

    first, hit = tuner._cached(("a",), lambda: make("a"))
    assert not hit
    first["tag"] = "changed"
    again, hit = tuner._cached(("a",), lambda: make("a"))
    assert hit and again == {"tag": "a"}
    tuner._cached(("b",), lambda: make("b"))
    tuner._cached(("a",), lambda: make("a"))  # "a" used last: "b" is the oldest
    tuner._cached(("c",), lambda: make("c"))
    assert tuner._cached(("a",), lambda: make("a"))[1]
    assert not tuner._cached(("b",), lambda: make("b"))[1]
    assert calls == ["a", "b", "c", "b"]
    tuner.clear_cache()


@pytest.mark.slow
def test_free_predictor_pressure_stage_does_not_depend_on_the_number_of_workers(
        model: DesignModel, monkeypatch: pytest.MonkeyPatch) -> None:
    """The NLP with K and ε free (its own IPOPT options) on one process or two: the same gains and history."""
    t = preset("beyond").pressure
    out = []
    for jobs in ("1", "2"):
        monkeypatch.setenv("PNEUID_JOBS", jobs)
        res, gains, preds = pressure.tune_pressure(model, t, n_starts=2)
        out.append((gains, preds, res.history))
    assert out[0] == out[1]
    assert all(p.type == "msp" for p in out[0][1])
