"""The tuner's linear design model: hand-computed values, and the CasADi expressions against analysis."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from pneuid import analysis as an
from pneuid.config import PlantConfig
from pneuid.control.blocks import CX, Lead, Notch, lead_cx, notch_cx
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.tuning.model import (
    DesignModel,
    MechanicalModel,
    PressureModel,
    ValveTiming,
    as_valve_timing,
    gains_cx,
    mech_cx,
    position_plant_cx,
    predictor_cx,
    pressure_loop_cx,
    pressure_plant_cx,
    valve_timing_from_plant,
)

W = 2 * math.pi * np.array([0.3, 2.0, 9.4, 31.0, 80.0, 210.0])


def _num(z: CX) -> complex:
    return complex(float(z.re), float(z.im))


def test_pressure_model_from_default_plant() -> None:
    dm = DesignModel.from_plant(PlantConfig())
    # 8 ms valve delay + Ts/2 = 0.5 ms of ZOH; lag = mean of the chamber's two valves; sensor lag 0.3 ms
    assert dm.pressure[0].delay_s == pytest.approx(0.0085)
    assert dm.pressure[0].valve_lag_s == pytest.approx(0.5 * (0.0020 + 0.0021))
    assert dm.pressure[1].valve_lag_s == pytest.approx(0.5 * (0.0019 + 0.0020))
    assert dm.pressure[0].sensor_lag_s == pytest.approx(3e-4)
    assert dm.ts_s == 1e-3 and dm.mech.mass_kg == 10.0 and dm.mech.mode_enabled


def test_pressure_plant_against_hand_formula() -> None:
    m = PressureModel(0.0085, 0.002, 0.0003)
    for w in W:
        s = 1j * w
        hand = np.exp(-0.0085 * s) / (s * (1 + 0.002 * s) * (1 + 0.0003 * s))
        assert _num(pressure_plant_cx(m, float(w))) == pytest.approx(hand, rel=1e-12)
        assert complex(m.plant_delaytf().frequency_response(np.array([w]))[0]) == pytest.approx(hand, rel=1e-12)


def test_msp_loop_against_hand_formula_and_analysis() -> None:
    m = PressureModel(0.0085, 0.002, 0.0003)
    g = LoopGains(150.0, 4000.0, 20.0, 40.0)
    p = PredictorSpec("msp", 0.3, 2 * math.pi, 0.010)
    loop = m.loop(g, p)
    lead = Lead(20.0, 40.0)
    for w in W:
        s = 1j * w
        C = (150.0 + 4000.0 / s) * complex(lead.frequency_response(np.array([w]))[0])
        P = np.exp(-0.0085 * s) / (s * (1 + 0.002 * s) * (1 + 0.0003 * s))
        M = 0.3 * (1 - np.exp(-0.010 * s)) / (s + 2 * math.pi)
        L_hand = C * (P + M)
        T_hand = C * P / (1 + L_hand)
        cx = pressure_loop_cx(m, gains_cx(g, float(w)), predictor_cx("msp", float(w), 0.3, 2 * math.pi, 0.010), float(w))
        assert _num(cx["L"]) == pytest.approx(L_hand, rel=1e-10)
        assert _num(cx["T"]) == pytest.approx(T_hand, rel=1e-10)
        assert _num(cx["S"]) == pytest.approx(1 / (1 + L_hand), rel=1e-10)
        assert complex(loop.loop_gain().frequency_response(np.array([w]))[0]) == pytest.approx(L_hand, rel=1e-9)
        assert complex(loop.y_r().frequency_response(np.array([w]))[0]) == pytest.approx(T_hand, rel=1e-9)


def test_held_predictor_matches_hand_formula_and_the_sampled_loop() -> None:
    """The discrete MSP filters the held u, so its continuous equivalent carries the hold's T_s/2.

    Against the exact sampled loop (ZOH plant, 8-sample delay, Tustin controller, ZOH-exact MSP)
    the continuous loop with the held correction is within 0.6 dB / 3° up to 60 Hz; without the
    hold on the correction it is off by more than 1.5 dB and by more than 6° somewhere in 30–50 Hz
    (the pressure loop's phase crossover), which is what made the sampled gain margin fall short of
    the design.
    """
    ts = 1e-3
    m = PressureModel(0.0085, 0.002, 0.0003, hold_s=0.5 * ts)
    g = LoopGains(400.0, 17000.0, 34.0, 60.0, ((41.0, 2.0, 0.1),))
    p = PredictorSpec("msp", 0.3, 2 * math.pi, 0.010)
    held = m.loop(g, p)
    bare = PressureModel(0.0085, 0.002, 0.0003).loop(g, p)
    for w in W:
        s = 1j * w
        M = 0.3 * (1 - np.exp(-0.010 * s)) / (s + 2 * math.pi) * np.exp(-0.5 * ts * s)
        P = np.exp(-0.0085 * s) / (s * (1 + 0.002 * s) * (1 + 0.0003 * s))
        C = _num(gains_cx(g, float(w)))
        cx = pressure_loop_cx(m, gains_cx(g, float(w)), predictor_cx("msp", float(w), 0.3, 2 * math.pi, 0.010), float(w))
        assert _num(cx["L"]) == pytest.approx(C * (P + M), rel=1e-10)
        assert complex(held.loop_gain().frequency_response(np.array([w]))[0]) == pytest.approx(C * (P + M), rel=1e-9)
    sampled = an.DelayLoop(g.block(), m.plant_tf(), 0.008, p.compensator()).discrete(ts)
    w = 2 * math.pi * np.linspace(5.0, 60.0, 56)
    Ld = sampled.loop_gain().at_omega(w)

    def worst(loop: an.DelayLoop) -> tuple[float, float]:
        Lc = loop.loop_gain().frequency_response(w)
        return float(np.max(np.abs(20 * np.log10(np.abs(Lc / Ld))))), float(np.max(np.abs(np.degrees(np.angle(Lc / Ld)))))

    db_h, deg_h = worst(held)
    db_b, deg_b = worst(bare)
    assert db_h < 0.6 and deg_h < 3.0
    assert db_b > 1.5
    assert deg_b > 6.0


def test_design_closed_form_of_the_msp_loop() -> None:
    """docs/design.md §7: P = e^{−τs}/s, PI, MSP: y/r = (k_p s + k_i)(s + ε)e^{−τs}/Δ."""
    tau, kp, ki, K, eps = 0.01, 2 * 2 * math.pi * 20, (2 * math.pi * 20) ** 2, 0.3, 2 * math.pi
    m = PressureModel(tau)
    for w in W:
        s = 1j * w
        e = np.exp(-tau * s)
        delta = s * s * (s + eps) + (kp * s + ki) * ((s + eps) * e + K * s * (1 - e))
        hand = (kp * s + ki) * (s + eps) * e / delta
        T = pressure_loop_cx(m, gains_cx(LoopGains(kp, ki), float(w)), predictor_cx("msp", float(w), K, eps, tau), float(w))["T"]
        assert _num(T) == pytest.approx(hand, rel=1e-10)


def test_smith_predictor_correction() -> None:
    for w in W:
        s = 1j * w
        assert _num(predictor_cx("smith", float(w), tau_n=0.01)) == pytest.approx((1 - np.exp(-0.01 * s)) / s, rel=1e-12)
    assert predictor_cx("none", 1.0) is None


def test_lead_and_notch_match_the_blocks() -> None:
    for f, ph in ((5.0, 30.0), (30.0, 60.0), (2.0, 80.0)):
        b = Lead(f, ph)
        for w in W:
            assert _num(lead_cx(f, math.radians(ph), float(w))) == pytest.approx(
                complex(b.frequency_response(np.array([w]))[0]), rel=1e-12)
    n = Notch(80.0, 20.0, 0.3)
    for w in W:
        assert _num(notch_cx(80.0, 20.0, 0.3, float(w))) == pytest.approx(
            complex(n.frequency_response(np.array([w]))[0]), rel=1e-12, abs=1e-14)


def test_two_mass_mechanics_against_the_equations_of_motion() -> None:
    """x_table/F from the two-mass equations solved at each s, and the rigid limit."""
    M, b, fm, z, phi = 10.0, 20.0, 80.0, 0.02, 0.1
    mech = MechanicalModel(M, b, True, fm, z, phi)
    mp, mt = M * phi, M * (1 - phi)
    mu = mp * mt / M
    k = mu * (2 * math.pi * fm) ** 2
    c = 2 * z * mu * 2 * math.pi * fm
    for w in W:
        s = 1j * w
        A = np.array([[mp * s * s + (b + c) * s + k, -(c * s + k)], [-(c * s + k), mt * s * s + c * s + k]])
        xp, xt = np.linalg.solve(A, np.array([1.0, 0.0]))
        assert _num(mech_cx(mech, float(w))) == pytest.approx(xt, rel=1e-9)
        assert complex(an.DelayTF.from_tf(mech.tf()).frequency_response(np.array([w]))[0]) == pytest.approx(xt, rel=1e-9)
    rigid = MechanicalModel(M, b, False)
    for w in W:
        s = 1j * w
        assert _num(mech_cx(rigid, float(w))) == pytest.approx(1 / (M * s * s + b * s), rel=1e-12)
    # well below the mode the two-mass stage is the rigid one
    assert _num(mech_cx(mech, 2 * math.pi * 1.0)) == pytest.approx(_num(mech_cx(rigid, 2 * math.pi * 1.0)), rel=2e-3)


def test_position_plant_symbolic_equals_numeric() -> None:
    dm = DesignModel.from_plant(PlantConfig())
    g = (LoopGains(120.0, 3000.0, 25.0, 50.0), LoopGains(110.0, 2800.0, 20.0, 45.0))
    p = (PredictorSpec("msp", 0.3, 2 * math.pi, 0.01), PredictorSpec("msp", 0.4, 2 * math.pi, 0.01))
    loops = dm.pressure_loops(g, p)
    F = dm.force_response(loops)
    Gx = dm.position_plant(loops)
    for w in W:
        s = 1j * w
        T1 = complex(loops[0].y_r().frequency_response(np.array([w]))[0])
        T2 = complex(loops[1].y_r().frequency_response(np.array([w]))[0])
        assert complex(F.frequency_response(np.array([w]))[0]) == pytest.approx((T1 + T2) / 2, rel=1e-9)
        G = complex(an.DelayTF.from_tf(dm.mech.tf()).frequency_response(np.array([w]))[0])
        hand = (T1 + T2) / 2 * (1 + dm.sensor_lag_s * s) * G
        assert complex(Gx.frequency_response(np.array([w]))[0]) == pytest.approx(hand, rel=1e-8)
        assert _num(position_plant_cx(dm, g, p, float(w))) == pytest.approx(hand, rel=1e-8)


def test_casadi_expressions_are_differentiable_in_the_design_variables() -> None:
    """The same functions build CasADi graphs; values and a finite-difference derivative agree."""
    m = PressureModel(0.0085, 0.002, 0.0003)
    x = ca.SX.sym("x", 3)  # kp, ki, K
    w = 2 * math.pi * 20.0
    L = pressure_loop_cx(m, gains_cx(LoopGains(1.0, 1.0), w) * 0.0 + CX(x[0], -x[1] / w),
                         predictor_cx("msp", w, x[2], 2 * math.pi, 0.01), w)["L"]
    f = ca.Function("f", [x], [L.re, L.im, ca.jacobian(L.abs2(), x)])
    x0 = np.array([150.0, 4000.0, 0.3])
    re, im, jac = f(x0)
    num = pressure_loop_cx(m, CX(150.0, -4000.0 / w), predictor_cx("msp", w, 0.3, 2 * math.pi, 0.01), w)["L"]
    assert complex(float(re), float(im)) == pytest.approx(_num(num), rel=1e-12)
    h = 1e-6
    for k in range(3):
        xp, xm = x0.copy(), x0.copy()
        xp[k] += h * x0[k]
        xm[k] -= h * x0[k]
        fd = (float(f(xp)[0]) ** 2 + float(f(xp)[1]) ** 2 - float(f(xm)[0]) ** 2 - float(f(xm)[1]) ** 2) / (2 * h * x0[k])
        assert float(jac[k]) == pytest.approx(fd, rel=1e-5)


def test_valve_timing_sources() -> None:
    t1, t2 = valve_timing_from_plant(PlantConfig())
    assert t1.delay_s == 0.008 and t1.lag_s == pytest.approx(0.00205)

    class Fitted:  # the fitted valve model's attribute names; delay_s there is transport + lag
        transport_delay_s = 0.0075
        lag_s = 0.0025
        delay_s = 0.010

    assert as_valve_timing(Fitted()) == ValveTiming(0.0075, 0.0025, measured=True)
    # a fitted delay already holds the sensor lag (0.3 ms): it is not counted twice
    dm_fit = DesignModel.from_plant(PlantConfig(), Fitted())
    assert dm_fit.pressure[0].delay_s == pytest.approx(0.0075 - 0.0003 + 0.0005)
    assert dm_fit.pressure[0].sensor_lag_s == pytest.approx(0.0003)

    class Plain:
        delay_s = 0.009

    assert as_valve_timing(Plain()) == ValveTiming(0.009, 0.0)
    with pytest.raises(ValueError):
        ValveTiming(-0.001)
    with pytest.raises(TypeError):
        as_valve_timing(object())
    dm = DesignModel.from_plant(PlantConfig(), (ValveTiming(0.006, 0.001), ValveTiming(0.007, 0.0)))
    assert dm.pressure[0].delay_s == pytest.approx(0.0065) and dm.pressure[1].valve_lag_s == 0.0
