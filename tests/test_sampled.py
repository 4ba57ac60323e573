"""The sampled design model: exact ZOH with a fractional delay, symbolic against numeric responses,
margins against python-control on the same discrete loop, and stability verdicts."""

from __future__ import annotations

import math

import casadi as ca
import control
import numpy as np
import pytest
import scipy.linalg

from pneuid import analysis as an
from pneuid.config import PlantConfig
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.tuning import sampled as S
from pneuid.tuning import verify
from pneuid.tuning.model import DesignModel, ValveTiming

TS = 1e-3
GAINS = (LoopGains(420.0, 17600.0, 34.0, 60.0, ((41.4, 2.0, 0.066),)),
         LoopGains(273.0, 12800.0, 11.0, 59.6, ((23.4, 3.5, 0.094),)))
PREDS = (PredictorSpec("msp", 0.3, 2 * math.pi, 0.010), PredictorSpec("msp", 0.4, 2 * math.pi, 0.010))
XGAINS = LoopGains(31900.0, 1.79e5, 29.4, 76.6)


@pytest.fixture(scope="module")
def model() -> DesignModel:
    """A fitted-valve-like timing: 8.27 ms transport (a fractional sample), 2.02 ms lag, measured."""
    return DesignModel.from_plant(PlantConfig(), ValveTiming(0.00827, 0.00202, measured=True))


def _brute_pulse(A: np.ndarray, B: np.ndarray, C: np.ndarray, delay: float, n: int, sub: int = 2000) -> np.ndarray:
    """Samples y[k] after a unit input held over [0, T_s), delayed by ``delay``, integrated on a fine ZOH grid."""
    h = TS / sub
    Ad = scipy.linalg.expm(A * h)
    Bd = np.linalg.solve(A, (Ad - np.eye(len(A))) @ B) if np.linalg.matrix_rank(A) == len(A) else None
    if Bd is None:  # singular A: the integral by the augmented exponential
        M = np.zeros((len(A) + 1, len(A) + 1))
        M[:-1, :-1], M[:-1, -1:] = A, B
        E = scipy.linalg.expm(M * h)
        Ad, Bd = E[:-1, :-1], E[:-1, -1:]
    on = int(round(delay / h))
    x = np.zeros((len(A), 1))
    y = []
    for k in range(n * sub):
        if k % sub == 0:
            y.append(float((C @ x)[0, 0]))
        x = Ad @ x + Bd * (1.0 if on <= k < on + sub else 0.0)
    return np.array(y)


@pytest.mark.parametrize("delay", [0.0, 0.003, 0.00797, 0.0052])
def test_zoh_with_fractional_delay_matches_fine_integration(delay: float) -> None:
    """The modified z-transform in state space against a 2000× finer ZOH integration (its own rounding
    of the delay to 0.5 µs is the tolerance's scale)."""
    A, B, C = S._lags_ss([0.00202, 0.0003])
    d = S.zoh_delayed(A, B, C, TS, [delay])
    n = 40
    impulse = np.zeros(n)
    impulse[0] = 1.0
    y = d.simulate(impulse).ravel()[:n]
    ref = _brute_pulse(A, B, C, delay, n)
    assert np.max(np.abs(y - ref)) < 2e-3 * np.max(np.abs(ref))
    assert d.n_states == 3 + int(math.floor(delay / TS + 1e-9)) + (1 if delay % TS > 1e-12 else 0)


def test_zoh_without_delay_is_python_controls_zoh() -> None:
    A, B, C = S._lags_ss([0.002])
    d = S.zoh_delayed(A, B, C, TS, [0.0])
    ref = control.c2d(control.ss(A, B, C, 0.0), TS, "zoh")
    w = np.geomspace(1.0, 3000.0, 50)
    np.testing.assert_allclose(d.frequency_response(w), ref(np.exp(1j * w * TS)).ravel(), rtol=1e-10)


def test_factored_plant_equals_its_state_space(model: DesignModel) -> None:
    w = np.geomspace(0.5, 0.999 * math.pi / TS, 200)
    for m in model.pressure:
        for G in (S.pressure_plant(m, TS), S.position_path(m, model.mech, TS)):
            np.testing.assert_allclose(G.frequency_response(w), G.ss.frequency_response(w), rtol=1e-8)


def _cx_fn(make: object) -> ca.Function:
    w = ca.SX.sym("w")
    v = make(w)  # type: ignore[operator]
    return ca.Function("f", [w], [v.re, v.im])


def _eval(f: ca.Function, w: np.ndarray) -> np.ndarray:
    out = np.array([complex(*(float(x) for x in f(wi))) for wi in w])
    return out


def test_symbolic_responses_equal_the_discrete_blocks(model: DesignModel) -> None:
    """What the NLP optimises (CasADi) is what the simulator runs (DiscreteSS of the blocks)."""
    w = np.geomspace(1.0, 0.99 * math.pi / TS, 60)
    z = np.exp(1j * w * TS)
    for g in GAINS + (XGAINS,):
        ref = g.block().discrete(TS)(z)
        np.testing.assert_allclose(_eval(_cx_fn(lambda v: S.gains_dcx(g, v, TS)), w), ref, rtol=1e-9)
    for p in PREDS + (PredictorSpec("smith", 1.0, 0.0, 0.010),):
        ref = p.compensator().discrete(TS)(z)
        np.testing.assert_allclose(_eval(_cx_fn(lambda v: S.predictor_dcx(p.type, v, TS, p.K, p.eps_rad_s, p.tau_n_s)), w),
                                   ref, rtol=1e-9, atol=1e-15)
    for m in model.pressure:
        G = S.pressure_plant(m, TS)
        np.testing.assert_allclose(_eval(_cx_fn(G.cx), w), G(z), rtol=1e-9)
    sl = S.sampled_loops(model, GAINS, PREDS)
    np.testing.assert_allclose(_eval(_cx_fn(lambda v: S.position_plant_dcx(model, GAINS, PREDS, v)), w),
                               sl.position_plant(z), rtol=1e-8)


def _control_loop(model: DesignModel, i: int) -> control.StateSpace:
    """L_i = C_d (G_i + M_i) assembled by python-control from the discrete parts."""
    Cd = GAINS[i].block().discrete(TS).ss()
    G = S.pressure_plant(model.pressure[i], TS).ss.ss()
    M = PREDS[i].compensator().discrete(TS).ss().ss()
    return control.series(control.parallel(G, M), Cd)


def test_sampled_margins_equal_python_control(model: DesignModel) -> None:
    """The tuner's verification against control.stability_margins on the same discrete loop.

    python-control's frequency-response method is the reference: its polynomial method ('best')
    reports crossings where |L| is far from 1 on this 20-state loop (root finding of a high-degree
    polynomial on the unit circle), which its own frequency response contradicts.
    """
    reached = verify.verify_pressure(model, GAINS, PREDS)
    for i in (0, 1):
        L = _control_loop(model, i)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L, method="frd")
        r = reached[f"pressure{i + 1}"]
        assert r["phase_margin_deg"] == pytest.approx(pm, abs=1e-3)
        assert r["gain_crossover_hz"] == pytest.approx(wgc / (2 * math.pi), rel=1e-4)
        assert r["gain_margin_db"] == pytest.approx(20 * math.log10(gm), abs=1e-3)
        assert r["phase_crossover_hz"] == pytest.approx(wpc / (2 * math.pi), rel=1e-4)
        # the closed loop of python-control has the same stability verdict as the spectral radius
        cl = control.feedback(L, 1)
        assert r["stable"] == bool(np.all(np.abs(cl.poles()) < 1.0))


def test_gain_margin_is_where_the_loop_goes_unstable(model: DesignModel) -> None:
    """Scaling C_fb^P by the verified GM ± 0.05 dB moves the closed-loop spectral radius across 1, and
    scaling C_fb^x by the position GM does the same for the whole cascade."""
    reached = verify.verify_pressure(model, GAINS, PREDS)
    for i in (0, 1):
        gm = reached[f"pressure{i + 1}"]["gain_margin_db"]
        for dg, stable in ((gm - 0.05, True), (gm + 0.05, False)):
            k = 10 ** (dg / 20)
            g = list(GAINS)
            g[i] = LoopGains(GAINS[i].kp * k, GAINS[i].ki * k, GAINS[i].lead_f_hz, GAINS[i].lead_phase_deg, GAINS[i].notches)
            rho = S.spectral_radius(S.sampled_loops(model, g, PREDS).pressure_state_matrix(i))
            assert (rho < 1.0) == stable, (i, dg, rho)
    x = verify.verify_position(model, XGAINS, GAINS, PREDS)
    assert x["stable"]
    for dg, stable in ((x["gain_margin_db"] - 0.05, True), (x["gain_margin_db"] + 0.05, False)):
        k = 10 ** (dg / 20)
        xg = LoopGains(XGAINS.kp * k, XGAINS.ki * k, XGAINS.lead_f_hz, XGAINS.lead_phase_deg)
        rho = S.spectral_radius(S.cascade_state_matrix(model, xg, GAINS, PREDS))
        assert (rho < 1.0) == stable, (dg, rho)


def test_cascade_matrix_sees_an_unstable_inner_loop(model: DesignModel) -> None:
    reached = verify.verify_pressure(model, GAINS, PREDS)
    k = 10 ** ((reached["pressure1"]["gain_margin_db"] + 1.0) / 20)
    g = (LoopGains(GAINS[0].kp * k, GAINS[0].ki * k, GAINS[0].lead_f_hz, GAINS[0].lead_phase_deg, GAINS[0].notches),
         GAINS[1])
    assert not verify.verify_pressure(model, g, PREDS)["pressure1"]["stable"]
    assert not verify.verify_position(model, XGAINS, g, PREDS)["stable"]


def test_spectral_radius_agrees_with_the_argument_principle_for_whole_sample_delays() -> None:
    """With the plant law's 8 ms delay (whole samples), pneuid.analysis counts the unit-circle
    roots of the same loop by the argument principle: both verdicts agree across a gain sweep."""
    dm = DesignModel.from_plant(PlantConfig())
    m = dm.pressure[0]
    n = round((m.delay_s - m.hold_s) / TS)
    for k in (0.5, 1.0, 1.5, 2.0, 2.5):
        g = LoopGains(GAINS[0].kp * k, GAINS[0].ki * k, GAINS[0].lead_f_hz, GAINS[0].lead_phase_deg, GAINS[0].notches)
        lp = an.DelayLoop(g.block(), m.plant_tf(), n * TS, PREDS[0].compensator()).discrete(TS)
        sl = S.sampled_loops(dm, (g, g), PREDS)
        assert an.is_stable(lp).stable == (S.spectral_radius(sl.pressure_state_matrix(0)) < 1.0)


def test_sampled_paths_approach_the_continuous_model_at_low_frequency(model: DesignModel) -> None:
    """Far below the Nyquist frequency the ZOH-sampled plant is the continuous one with the hold's T_s/2 delay."""
    w = np.array([3.0, 10.0, 30.0])
    for m in model.pressure:
        D = m.delay_s - m.hold_s
        cont = m.plant_delaytf().frequency_response(w) * np.exp(1j * w * m.hold_s)  # P with the delay D alone
        zoh = np.exp(-1j * w * TS / 2) * np.sinc(w * TS / (2 * math.pi))
        np.testing.assert_allclose(S.pressure_plant(m, TS).frequency_response(w), cont * zoh, rtol=3e-3)
        mech = control.tf(*model.mech.coefficients()) * control.tf([1.0], [m.valve_lag_s, 1.0, 0.0])
        H = mech(1j * w) * np.exp(-1j * w * D) * zoh
        np.testing.assert_allclose(S.position_path(m, model.mech, TS).frequency_response(w), H, rtol=3e-3)
