"""Dead-time compensators: continuous corrections, discrete implementations, interchangeability."""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi
import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.analysis import DelayLoop, is_stable
from pneuid.control.blocks import PI
from pneuid.control.predictors import (
    DelayCompensator,
    ModifiedSmithPredictor,
    NoPredictor,
    SmithPredictor,
    TappedFilter,
    delay_samples,
)

TAU = 0.01
INTEGRATOR = control.tf([1.0], [1.0, 0.0])
OMEGA = np.logspace(-1, 3.5, 300)


def test_corrections_match_their_definitions():
    s = 1j * OMEGA
    K, eps = 0.7, 2 * math.pi
    msp = ModifiedSmithPredictor(K, eps, TAU)
    assert_allclose(msp.frequency_response(OMEGA), K * s / (s + eps) / s * (1 - np.exp(-TAU * s)), rtol=1e-12)
    Pn = control.tf([3.0], [0.1, 1.0])
    smith = SmithPredictor(Pn, TAU)
    assert_allclose(smith.frequency_response(OMEGA), 3.0 / (0.1 * s + 1) * (1 - np.exp(-TAU * s)), rtol=1e-12)
    assert_allclose(NoPredictor().frequency_response(OMEGA), 0.0)


def test_msp_with_k1_eps0_is_the_smith_predictor_and_tends_to_it():
    smith = SmithPredictor(INTEGRATOR, TAU)
    assert_allclose(
        ModifiedSmithPredictor(1.0, 0.0, TAU).frequency_response(OMEGA), smith.frequency_response(OMEGA), rtol=1e-12
    )
    # M_msp - M_smith = -ε(1 - e^{-τs})/(s(s+ε)): at every fixed frequency the gap shrinks like ε
    omega = OMEGA[OMEGA >= 10.0]
    errs = [
        np.max(np.abs(ModifiedSmithPredictor(1.0, e, TAU).frequency_response(omega) - smith.frequency_response(omega)))
        for e in (1.0, 0.1, 0.01)
    ]
    assert errs[1] < 0.11 * errs[0] and errs[2] < 0.11 * errs[1] and errs[2] < 1e-5


@pytest.mark.parametrize("eps", [0.0, 2 * math.pi, 40.0])
def test_msp_discrete_is_zoh_exact(eps):
    ts, K = 1e-3, 0.4
    d = ModifiedSmithPredictor(K, eps, TAU).discrete(ts)
    a = math.exp(-eps * ts)
    b = ts if eps == 0 else -math.expm1(-eps * ts) / eps
    assert d.buffer_length == 10
    assert_allclose(d.filter.A, [[a]], rtol=1e-15)
    assert_allclose(d.filter.B, [[K * b]], rtol=1e-15)
    # the generic ZOH path (used by any other tapped-filter compensator) gives the same numbers
    generic = DelayCompensator.discrete(ModifiedSmithPredictor(K, eps, TAU), ts)
    assert_allclose(generic.filter.A, d.filter.A, rtol=1e-12)
    assert_allclose(generic.filter.B, d.filter.B, rtol=1e-12)
    # w[k+1] = a w[k] + K b (u[k] - u[k-N]) by stepping
    u = np.random.default_rng(1).standard_normal(40)
    x = d.x0()
    w_ref = 0.0
    for k, uk in enumerate(u):
        x, w = d.step(x, uk)
        assert_allclose(w, w_ref, atol=1e-14)
        w_ref = a * w_ref + K * b * (uk - (u[k - 10] if k >= 10 else 0.0))


def test_discrete_compensator_state_space_and_frequency_response_agree():
    d = SmithPredictor(control.tf([2.0], [0.05, 1.0]), TAU).discrete(1e-3)
    z = np.exp(1j * np.linspace(0.01, 3.1, 100))
    assert_allclose(d.ss()(z), d(z), rtol=1e-9, atol=1e-12)
    u = np.random.default_rng(2).standard_normal(60)
    x = d.x0()
    w = []
    for uk in u:
        x, wk = d.step(x, uk)
        w.append(wk)
    assert_allclose(d.ss().simulate(u), w, rtol=1e-12, atol=1e-14)
    # the discrete correction tends to the continuous one at low frequency
    omega = np.logspace(-1, 1.5, 30)
    cont = SmithPredictor(control.tf([2.0], [0.05, 1.0]), TAU).frequency_response(omega)
    assert np.max(np.abs(d.frequency_response(omega) - cont) / np.abs(cont)) < 0.03


@pytest.mark.parametrize("sym", [casadi.SX, casadi.MX])
def test_compensator_step_numpy_and_casadi_agree(sym):
    d = ModifiedSmithPredictor(0.5, 2 * math.pi, TAU).discrete(1e-3)
    u = np.random.default_rng(3).standard_normal(100)
    x = d.x0()
    w_np = []
    for uk in u:
        x, wk = d.step(x, uk)
        w_np.append(wk)
    xs, us = sym.sym("x", d.n_states), sym.sym("u")
    xn, ws = d.step(xs, us)
    assert casadi.depends_on(ws, us) is False
    F = casadi.Function("f", [xs, us], [xn, ws]).mapaccum("F", len(u))
    _, W = F(d.x0(), casadi.DM(u).T)
    assert_allclose(np.asarray(W).ravel(), w_np, rtol=1e-12, atol=1e-14)
    assert_allclose(float(d.output(x)), d.step(x, 0.0)[1])


def test_delay_must_be_an_integer_number_of_samples():
    assert delay_samples(0.01, 1e-3) == 10
    assert delay_samples(0.01, 1e-4) == 100
    with pytest.raises(ValueError, match="not an integer"):
        ModifiedSmithPredictor(1.0, 1.0, 0.0105).discrete(1e-3)
    with pytest.raises(ValueError):
        SmithPredictor(INTEGRATOR, 0.0015).discrete(1e-3)
    with pytest.raises(ValueError):
        ModifiedSmithPredictor(1.0, -1.0, TAU)
    with pytest.raises(ValueError):
        SmithPredictor(control.tf([1.0, 1.0], [1.0, 2.0]), TAU)  # not strictly proper


def test_no_predictor_discrete_is_zero():
    d = NoPredictor().discrete(1e-3)
    assert d.n_states == 0 and d.buffer_length == 0
    x, w = d.step(d.x0(), 3.0)
    assert w == 0.0 and x.shape == (0,)


@dataclass(frozen=True)
class FilteredSmith(DelayCompensator):
    """A different dead-time compensator written in a few lines: P_n = 1/s followed by a lag 1/(T_f s + 1)."""

    tau_n: float
    t_f: float

    structure = "filtered-smith"

    def continuous_filter(self) -> TappedFilter:
        ss = control.ss(control.tf([1.0], [self.t_f, 1.0, 0.0]))
        return TappedFilter(ss.A, ss.B, ss.C, ((0.0, 1.0), (self.tau_n, -1.0)))


def test_another_compensator_sits_beside_the_smith_predictors():
    comp = FilteredSmith(TAU, 1e-3)
    s = 1j * OMEGA
    assert_allclose(comp.frequency_response(OMEGA), (1 - np.exp(-TAU * s)) / (s * (1e-3 * s + 1)), rtol=1e-10)
    w = 2 * math.pi * 20
    loop = DelayLoop(PI(2 * w, w * w), INTEGRATOR, TAU, comp)
    assert isinstance(loop, DelayLoop)
    assert is_stable(loop).stable
    d = comp.discrete(1e-3)
    assert d.buffer_length == 10 and d.n_states == 12
    assert is_stable(loop.discrete(1e-3)).stable
