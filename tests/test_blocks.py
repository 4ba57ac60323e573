"""Controller blocks: continuous and discrete forms, notch and lead shapes, numpy/CasADi stepping."""

from __future__ import annotations

import math

import casadi
import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.control.blocks import (
    HPF,
    PI,
    DiscreteSS,
    Gain,
    Lead,
    Notch,
    Series,
    delay_line,
    discretize,
    series,
)

TS = 1e-3


def _tustin_warp(omega: np.ndarray, ts: float, f_warp_hz: float) -> np.ndarray:
    """Continuous frequency that the prewarped bilinear map sends to the discrete frequency omega."""
    w0 = 2 * math.pi * f_warp_hz
    alpha = w0 / math.tan(w0 * ts / 2)
    return alpha * np.tan(omega * ts / 2)


@pytest.mark.parametrize(
    "block",
    [Lead(30.0, 40.0), Notch(80.0, 20.0, 0.3), Series((Lead(25.0, 30.0), Notch(80.0, 15.0, 0.2)))],
    ids=["lead", "notch", "lead*notch"],
)
def test_tustin_blocks_are_exactly_the_warped_continuous_response(block):
    # Tustin with prewarping is exact on the warped frequency axis: H_d(e^{jωT}) = H(j ω'(ω)).
    omega = 2 * math.pi * np.linspace(0.5, 450.0, 200)
    d = block.discrete(TS)
    parts = block.blocks if isinstance(block, Series) else (block,)
    expected = np.ones_like(omega, dtype=complex)
    for b in parts:
        expected *= b.frequency_response(_tustin_warp(omega, TS, b.prewarp_hz()))
    assert_allclose(d.frequency_response(omega), expected, rtol=1e-9)


@pytest.mark.parametrize("block", [PI(251.3, 15791.0), HPF(2 * math.pi), Lead(30.0, 40.0), Notch(80.0, 20.0, 0.3)])
def test_discrete_matches_continuous_well_below_nyquist(block):
    # Below f_s/50 every discretisation must agree with the continuous block within a few percent
    # (ZOH: about ωT/2 of phase on the integrating part; Tustin: (ωT)^2/12 of frequency warping).
    omega = 2 * math.pi * np.logspace(-1, math.log10(20.0), 60)
    c = block.frequency_response(omega)
    d = block.discrete(TS).frequency_response(omega)
    assert np.max(np.abs(d - c) / np.abs(c)) < 0.07


def test_pi_zoh_is_kp_plus_ki_t_over_z_minus_1():
    kp, ki = 3.0, 50.0
    z = np.exp(1j * np.linspace(0.01, 3.0, 50))
    assert_allclose(PI(kp, ki).discrete(TS)(z), kp + ki * TS / (z - 1), rtol=1e-12)
    assert_allclose(PI(kp, ki).discrete(TS, "tustin")(z), kp + ki * TS / 2 * (z + 1) / (z - 1), rtol=1e-12)


def test_hpf_zoh_coefficients_and_unity_at_eps_zero():
    eps = 2 * math.pi * 5
    d = HPF(eps).discrete(TS)
    a = math.exp(-eps * TS)
    assert_allclose(d.A, [[a]], rtol=1e-15)
    assert_allclose(d.B, [[-math.expm1(-eps * TS) / eps]], rtol=1e-15)
    # ZOH equivalent of s/(s+ε): (z - 1)/(z - a)
    z = np.exp(1j * np.linspace(0.01, 3.0, 30))
    assert_allclose(d(z), (z - 1) / (z - a), rtol=1e-12)
    d0 = HPF(0.0).discrete(TS)
    assert_allclose(d0(z), np.ones_like(z), rtol=1e-15)
    assert d0.B[0, 0] == TS


@pytest.mark.parametrize("ts", [1e-3, 1e-4])
def test_notch_depth_and_centre(ts):
    f0, depth, zeta = 80.0, 20.0, 0.2
    n = Notch(f0, depth, zeta)
    w0 = 2 * math.pi * f0
    target = 10 ** (-depth / 20)
    assert_allclose(abs(n.frequency_response(w0)), target, rtol=1e-12)
    d = n.discrete(ts)
    assert_allclose(abs(d.frequency_response(w0)), target, rtol=1e-9)
    assert abs(np.angle(d.frequency_response(w0))) < 1e-9
    # the minimum of |N| sits at the centre (continuous and discrete)
    omega = w0 * np.linspace(0.9, 1.1, 20001)
    for resp in (n.frequency_response(omega), d.frequency_response(omega)):
        assert abs(omega[np.argmin(np.abs(resp))] / w0 - 1) < 2e-5
    # unit gain far from the notch
    assert_allclose(abs(d.frequency_response(2 * math.pi * 1.0)), 1.0, atol=1e-3)


@pytest.mark.parametrize("phase", [20.0, 45.0, 60.0])
def test_lead_maximum_phase_at_its_centre_with_unit_gain(phase):
    fc = 30.0
    lead = Lead(fc, phase)
    wc = 2 * math.pi * fc
    for resp in (lead.frequency_response, lead.discrete(TS).frequency_response):
        assert_allclose(np.degrees(np.angle(resp(wc))), phase, rtol=1e-9)
        assert_allclose(abs(resp(wc)), 1.0, rtol=1e-9)
        omega = wc * np.logspace(-0.3, 0.3, 6001)
        ph = np.angle(resp(omega))
        assert abs(omega[np.argmax(ph)] / wc - 1) < 1e-3
    lz = Lead.from_zero_pole(lead.zero_hz, lead.pole_hz)
    assert_allclose([lz.f_hz, lz.phase_deg], [fc, phase], rtol=1e-12)


def test_series_tf_and_composition_orders():
    blocks = (PI(2.0, 30.0), Lead(20.0, 35.0), Notch(60.0, 12.0, 0.25))
    s = Series(blocks)
    omega = np.logspace(0, 3, 40)
    prod = np.prod([b.frequency_response(omega) for b in blocks], axis=0)
    assert_allclose(s.frequency_response(omega), prod, rtol=1e-10)
    assert isinstance(blocks[0] * blocks[1] * blocks[2], Series)
    d = [b.discrete(TS) for b in blocks]
    z = np.exp(1j * omega * TS)
    assert_allclose(s.discrete(TS)(z), d[0](z) * d[1](z) * d[2](z), rtol=1e-10)
    assert_allclose((d[2] @ d[1] @ d[0])(z), series(*d)(z), rtol=1e-10)
    # the discrete transfer function agrees with the state-space evaluation
    tf = s.discrete(TS).tf()
    assert tf.dt == TS
    assert_allclose(np.squeeze(tf(z)), s.discrete(TS)(z), rtol=1e-8)


def test_delay_line_and_gain():
    z = np.exp(1j * np.linspace(0.1, 3.0, 20))
    assert_allclose(delay_line(7, TS)(z), z**-7, rtol=1e-12)
    assert_allclose(delay_line(0, TS)(z), 1.0)
    assert_allclose(Gain(2.5).discrete(TS)(z), 2.5)


def _random_input(n: int) -> np.ndarray:
    return np.random.default_rng(0).standard_normal(n)


@pytest.mark.parametrize("sym", [casadi.SX, casadi.MX])
def test_casadi_and_numpy_step_agree(sym):
    sys = Series((PI(2.0, 30.0), Lead(20.0, 35.0), Notch(60.0, 12.0, 0.25), HPF(3.0))).discrete(TS)
    u = _random_input(200)
    # numpy loop
    x = sys.x0()
    y_np = []
    for uk in u:
        x, yk = sys.step(x, uk)
        y_np.append(yk)
    # CasADi: one step as a Function, then mapaccum over the whole sequence
    xs = sym.sym("x", sys.n_states)
    us = sym.sym("u")
    xn, ys = sys.step(xs, us)
    f = casadi.Function("f", [xs, us], [xn, ys])
    F = f.mapaccum("F", len(u))
    _, Y = F(sys.x0(), casadi.DM(u).T)
    assert_allclose(np.asarray(Y).ravel(), y_np, rtol=1e-12, atol=1e-12)
    assert_allclose(sys.simulate(u), y_np, rtol=1e-12, atol=1e-12)


def test_zero_state_system_steps_symbolically():
    g = Gain(3.0).discrete(TS)
    assert g.n_states == 0
    us = casadi.SX.sym("u")
    x, y = g.step(g.x0(), us)
    assert x.shape == (0, 1)
    assert float(casadi.Function("g", [us], [y])(2.0)) == 6.0
    _, yn = g.step(g.x0(), 2.0)
    assert yn == 6.0


@pytest.mark.parametrize(
    "make",
    [
        lambda: Notch(0.0, 10.0),
        lambda: Notch(50.0, -3.0),
        lambda: Lead(10.0, 95.0),
        lambda: HPF(-1.0),
        lambda: PI(math.nan, 1.0),
        lambda: Series(()),
        lambda: PI(1.0, 1.0).discrete(0.0),
        lambda: Notch(600.0, 10.0).discrete(1e-3),  # centre above Nyquist: cannot prewarp
        lambda: discretize(control.tf([1.0], [1.0, 1.0], 0.1), 0.1),
        lambda: DiscreteSS([[1.0, 0.0]], [[1.0]], [[1.0]], [[0.0]], 0.1),
    ],
)
def test_bad_arguments_raise_value_error(make):
    with pytest.raises(ValueError):
        make()
