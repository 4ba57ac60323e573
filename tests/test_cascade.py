"""The Fig. 10 / Fig. 11 cascade: controller files, the valve inverse, and closed-loop scans."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.control.cascade import (
    CascadeController,
    CascadeSpec,
    LoopGains,
    PredictorSpec,
    conventional,
    load_controller,
    proposed,
)
from pneuid.control.inverse import PlantValveInverse
from pneuid.errors import InputError
from pneuid.models.plant import true_valve_flow
from pneuid.sim.scan import run_scan

CFG = PlantConfig()


def test_controller_file_round_trip(tmp_path: Path) -> None:
    spec = proposed(
        K=(0.3, 0.4),
        position=LoopGains(4000.0, 8000.0, 5.0, 35.0, ((80.0, 20.0, 0.3),)),
        pressure=(LoopGains(150.0, 1500.0, 30.0, 20.0), LoopGains(140.0, 1400.0)),
        achieved={"note": "hand-set"},
    )
    p = spec.save(tmp_path / "c.toml")
    back = load_controller(p)
    assert back == spec
    assert back.key() == spec.key()


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d["position"].pop("kp_N_m"), "position.kp_N_m", "missing"),
        (lambda d: d["pressure2"].update(ki_1_s2="high"), "pressure2.ki_1_s2", "finite number"),
        (lambda d: d["pressure1"].update(kp_1_s=-3.0), "pressure1.kp_1_s", "positive"),
        (lambda d: d["controller"].update(structure="smith"), "controller.structure", "must be one of"),
        (lambda d: d["pressure1"]["predictor"].update(type="msp", K=0.3, eps_rad_s=6.28, tau_n_s=0.01),
         "pressure1.predictor.type", "no predictor"),
        (lambda d: d["position"].update(gain=1.0), "position.gain", "unknown key"),
        (lambda d: d.pop("pressure2"), "pressure2", "missing table"),
        (lambda d: d["position"].update(notches=[{"f_hz": 80.0, "depth_db": -3.0}]),
         "position.notches[0].depth_db", "negative"),
    ],
)
def test_bad_controller_files_get_one_clear_line(tmp_path: Path, edit, field: str, words: str) -> None:  # noqa: ANN001
    import tomli_w

    d = conventional().to_dict()
    edit(d)
    p = tmp_path / "ctl.toml"
    p.write_bytes(tomli_w.dumps(d).encode())
    with pytest.raises(InputError) as exc:
        load_controller(p)
    msg = str(exc.value)
    assert "ctl.toml" in msg and field in msg and words in msg and "\n" not in msg


def test_msp_predictor_delay_must_be_whole_samples(tmp_path: Path) -> None:
    d = proposed(tau_n_s=0.0105).to_dict()
    p = tmp_path / "c.toml"
    import tomli_w

    p.write_bytes(tomli_w.dumps(d).encode())
    with pytest.raises(InputError, match="whole number of samples"):
        load_controller(p)


def test_plant_valve_inverse_round_trips_the_plant_law() -> None:
    inv = PlantValveInverse(CFG)
    for chamber in (1, 2):
        f = inv.commands_function(chamber)
        i_in, i_out = 2 * (chamber - 1), 2 * (chamber - 1) + 1
        for mdot in (-8e-4, -2e-4, -1e-5, 1e-5, 2e-4, 8e-4):
            for p in (1.6e5, 3.0e5, 4.4e5):
                u_in, u_out = (float(v) for v in f(mdot, p))
                q = true_valve_flow(CFG, i_in, u_in, p) + true_valve_flow(CFG, i_out, u_out, p)
                active = i_in if mdot > 0 else i_out
                q_max = abs(true_valve_flow(CFG, active, 10.0, p))
                if abs(mdot) < q_max:
                    assert q == pytest.approx(mdot, rel=1e-3, abs=1e-8)
                else:  # beyond what the valve gives: fully open, the most it can do
                    assert max(u_in, u_out) == 10.0 and abs(q) == pytest.approx(q_max)
        # No flow asked: both valves parked at their cracking voltage.
        u_in, u_out = (float(v) for v in f(0.0, 3e5))
        assert (u_in, u_out) == (CFG.valves[i_in].u_crack_V, CFG.valves[i_out].u_crack_V)
        # More than the valve can give: saturated at full command.
        assert float(f(1.0, 3e5)[0]) == 10.0


@pytest.mark.parametrize("spec", [conventional(), proposed(pressure=(LoopGains(150.0, 1500.0),) * 2)],
                         ids=["fig10", "fig11"])
def test_closed_loop_scan_runs_with_both_cascades(spec: CascadeSpec) -> None:
    scan = run_scan(CascadeController(spec), CFG)
    f = scan.sim.frame
    assert scan.metrics["max_position_error_m"] < 5e-3
    assert max(scan.metrics["max_pressure_error_Pa"]) < 30e3
    # (7): the pressure references split the force command.
    assert_allclose((f["p1_ref_Pa"] - f["p2_ref_Pa"]) * CFG.area, f["f_ref_N"], rtol=1e-9, atol=1e-9)
    # The predictor correction is live in the proposed structure and absent in the conventional one.
    if spec.structure == "proposed":
        assert np.any(np.abs(f["w1_Pa"]) > 1.0)
    else:
        assert np.all(f["w1_Pa"] == 0.0)


def test_predictor_correction_matches_its_state_equation() -> None:
    spec = proposed(K=(0.5, 0.5), pressure=(LoopGains(150.0, 1500.0),) * 2)
    f = run_scan(CascadeController(spec), CFG).sim.frame
    ts = CFG.timing.ts_s
    a = math.exp(-spec.predictor[0].eps_rad_s * ts)
    b = -math.expm1(-spec.predictor[0].eps_rad_s * ts) / spec.predictor[0].eps_rad_s
    n = round(spec.predictor[0].tau_n_s / ts)
    u = f["pdot1_cmd_Pa_s"].to_numpy()
    w = f["w1_Pa"].to_numpy()
    u_old = np.concatenate([np.zeros(n), u[:-n]])
    w_pred = a * w[:-1] + 0.5 * b * (u[:-1] - u_old[:-1])
    assert_allclose(w[1:], w_pred, rtol=1e-9, atol=1e-6)


def test_sample_time_mismatch_is_refused() -> None:
    spec = conventional(ts_s=5e-4)
    with pytest.raises(ValueError, match="sample time"):
        CascadeController(spec).step_function(CFG)


def test_conventional_structure_refuses_a_predictor() -> None:
    with pytest.raises(ValueError, match="no predictor"):
        CascadeSpec(structure="conventional", predictor=(PredictorSpec("msp", 0.3, 6.28, 0.01),) * 2)


def test_proposed_pressure_loop_is_faster_at_a_similar_phase_margin() -> None:
    # Hand-set gains on the linear design model with the exact delay: the modified Smith predictor
    # (K = 0.3, ε = 2π rad/s, τ_n = 10 ms) lets k_p rise from 60 to 100 1/s at the same ≈43° margin.
    import pneuid.analysis as an
    from pneuid.tuning.model import DesignModel

    model = DesignModel.from_plant(CFG)
    conv = model.pressure[0].loop(LoopGains(60.0, 600.0), PredictorSpec())
    prop = model.pressure[0].loop(LoopGains(100.0, 1000.0), PredictorSpec("msp", 0.3, 2 * math.pi, 0.010))
    pm_c, pm_p = an.margins(conv).phase_margin_deg, an.margins(prop).phase_margin_deg
    bw_c = an.phase_crossover_bandwidth(conv.y_r()) / (2 * math.pi)
    bw_p = an.phase_crossover_bandwidth(prop.y_r()) / (2 * math.pi)
    assert abs(pm_c - pm_p) < 1.0
    assert an.is_stable(conv).stable and an.is_stable(prop).stable
    assert bw_p > 1.2 * bw_c  # measured: 14.8 Hz against 11.8 Hz


def test_controller_for_refuses_another_sample_time_with_one_line() -> None:
    from pneuid.control.cascade import controller_for

    with pytest.raises(InputError, match=r"ctl.toml: controller.ts_s: 0.0005 s differs"):
        controller_for(conventional(ts_s=5e-4), CFG, "ctl.toml")
