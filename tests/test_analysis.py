"""Exact-delay analysis: closed forms, steady errors, margins, bandwidths, stability, time responses."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.special import lambertw

from pneuid.analysis import (
    DelayLoop,
    DelayTF,
    FrequencyFunction,
    QuasiPolynomial,
    bandwidth,
    count_rhp_zeros,
    frequency_response,
    is_stable,
    margins,
    phase_crossover_bandwidth,
    step_metrics,
    step_response,
)
from pneuid.control.blocks import PI, Lead
from pneuid.control.predictors import ModifiedSmithPredictor, SmithPredictor

TAU = 0.01
W20 = 2 * math.pi * 20
KP, KI = 2 * W20, W20**2
P = control.tf([1.0], [1.0, 0.0])
C = PI(KP, KI)


def msp_loop(K: float, eps: float) -> DelayLoop:
    return DelayLoop(C, P, TAU, ModifiedSmithPredictor(K, eps, TAU))


def smith_loop() -> DelayLoop:
    return DelayLoop(C, P, TAU, SmithPredictor(P, TAU))


# ---------------------------------------------------------------------- closed forms (docs/design.md §7)
@pytest.mark.parametrize(
    "K, eps", [(1.0, 2 * math.pi), (0.4, 2 * math.pi), (0.7, 10 * math.pi), (1.0, 0.0), (0.05, 2 * math.pi), (0.5, 40 * math.pi)]
)
def test_closed_loops_match_design_closed_forms(K, eps):
    loop = msp_loop(K, eps)
    omega = np.logspace(-2, 4, 500)
    # on the imaginary axis and at points off it (the forms are identities in s)
    s = np.concatenate([1j * omega, 3.0 + 1j * omega[::7], -2.0 + 5j + 0.0 * omega[::11]])
    e = np.exp(-TAU * s)
    delta = s**2 * (s + eps) + (KP * s + KI) * ((s + eps) * e + K * s * (1 - e))
    assert_allclose(loop.characteristic(s), delta, rtol=1e-10)
    assert_allclose(loop.y_r()(s), (KP * s + KI) * (s + eps) * e / delta, rtol=1e-9)
    assert_allclose(loop.y_d()(s), e * (s * (s + eps) + K * (KP * s + KI) * (1 - e)) / delta, rtol=1e-9)
    # and the generic loop algebra agrees: y/r = C P e / (1 + L)
    Cs, Ps = (KP * s + KI) / s, 1 / s
    L = Cs * (Ps * e + K * (1 - e) / (s + eps))
    assert_allclose(loop.loop_gain()(s), L, rtol=1e-9)
    assert_allclose(loop.y_r()(s), Cs * Ps * e / (1 + L), rtol=1e-8)


def test_smith_closed_loop_is_delay_free_design_times_delay():
    s = 1j * np.logspace(-1, 3.5, 300)
    T0 = (KP * s + KI) / (s**2 + KP * s + KI)
    assert_allclose(smith_loop().y_r()(s), T0 * np.exp(-TAU * s), rtol=1e-9)
    assert_allclose(msp_loop(1.0, 0.0).y_r()(s), T0 * np.exp(-TAU * s), rtol=1e-9)


# ---------------------------------------------------------------------- steady errors
def test_smith_keeps_tau_times_d_and_msp_none():
    assert_allclose(smith_loop().y_d().dcgain(), TAU, rtol=1e-10)
    for K, eps in [(1.0, 2 * math.pi), (0.4, 2 * math.pi), (1.0, 0.2 * math.pi)]:
        assert msp_loop(K, eps).y_d().dcgain() == 0.0
        assert msp_loop(K, eps).y_r().dcgain() == pytest.approx(1.0, rel=1e-12)
    # the simulations agree with the exact limits
    r = step_response(smith_loop(), 0.4, "d", steps_per_delay=10)
    assert_allclose(r.y[-1], TAU, rtol=1e-4)  # RK4 at h = τ/10
    r = step_response(msp_loop(1.0, 5 * 2 * math.pi), 1.5, "d", steps_per_delay=10)
    assert abs(r.y[-1]) < 1e-5 and np.max(r.y) > 0.01


def test_k1_eps_to_zero_recovers_smith():
    omega = np.logspace(0, 3, 200)
    ref = smith_loop().y_r().frequency_response(omega)
    gaps = [np.max(np.abs(msp_loop(1.0, e).y_r().frequency_response(omega) - ref)) for e in (1.0, 0.1, 0.01)]
    assert gaps[1] < 0.2 * gaps[0] and gaps[2] < 0.2 * gaps[1] and gaps[2] < 1e-3
    ys = step_response(smith_loop(), 0.2, steps_per_delay=10).y
    ym = step_response(msp_loop(1.0, 1e-3), 0.2, steps_per_delay=10).y
    assert np.max(np.abs(ys - ym)) < 1e-3


# ---------------------------------------------------------------------- time responses
def test_dde_simulation_matches_smith_closed_form_and_converges_at_fourth_order():
    def exact(t: np.ndarray) -> np.ndarray:
        tt = t - TAU
        return np.where(tt > 0, 1 - np.exp(-W20 * tt) + W20 * tt * np.exp(-W20 * tt), 0.0)

    errs = []
    for n in (10, 20):
        r = step_response(smith_loop(), 0.3, steps_per_delay=n)
        errs.append(np.max(np.abs(r.y - exact(r.time))))
    assert errs[1] < 1e-6
    assert errs[0] / errs[1] > 10  # about 16 for a fourth-order method
    m = step_metrics(r, 1.0)
    assert_allclose(m.overshoot_pct, 100 * math.exp(-2), rtol=1e-4)  # peak 1 + e^{-2} at t = τ + 2/ω
    assert_allclose(m.peak_time_s, TAU + 2 / W20, atol=r.h)
    # output at arbitrary time points (Hermite interpolation between the grid points)
    t = np.sort(np.random.default_rng(4).uniform(0.0, 0.3, 200))
    ri = step_response(smith_loop(), t, steps_per_delay=20)
    assert_allclose(ri.time, t)
    assert np.max(np.abs(ri.y - exact(t))) < 2e-6


@pytest.mark.parametrize("comp", [SmithPredictor(P, TAU), ModifiedSmithPredictor(0.7, 2 * math.pi, TAU)], ids=["smith", "msp"])
@pytest.mark.parametrize("inp", ["r", "d"])
def test_discrete_loops_converge_to_the_continuous_one(comp, inp):
    loop = DelayLoop(C, P, TAU, comp)
    cont = step_response(loop, 0.25, inp, h=TAU / 100)
    scale = np.max(np.abs(cont.y))
    errs = []
    for ts in (1e-3, 1e-4):
        disc = loop.discrete(ts).step_response(0.25, inp)
        errs.append(np.max(np.abs(disc.y - np.interp(disc.time, cont.time, cont.y))) / scale)
    assert errs[1] < errs[0]
    assert errs[0] < 0.1 and errs[1] < 0.01  # O(T): about 6e-2 at 1 kHz and 6e-3 at 10 kHz


# ---------------------------------------------------------------------- margins
RATIONAL_LOOPS = [
    control.tf([10.0], [1.0, 1.0, 0.0]) * control.tf([1.0], [0.1, 1.0]),
    control.tf([KP, KI], [1.0, 0.0, 0.0]) * control.tf([1.0], [1 / 300.0, 1.0]),
    Lead(15.0, 40.0).tf() * control.tf([2.0, 30.0], [1.0, 0.0]) * control.tf([50.0], [1.0, 3.0, 0.0]) * control.tf([1.0], [0.005, 1.0]),
    control.tf([4.0], [1.0, 2.0, 1.0]) * control.tf([1.0], [0.5, 1.0]),
]


@pytest.mark.parametrize("L", RATIONAL_LOOPS)
def test_margins_match_python_control_without_delay(L):
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    m = margins(L)
    # a crossover python-control does not find (nan) must not be found here either (nan == nan below)
    assert_allclose([m.gain_margin, m.phase_margin_deg, m.phase_crossover_omega, m.gain_crossover_omega],
                    [gm, pm, wpc, wgc], rtol=1e-6, equal_nan=True)


DISCRETE_LOOPS = [
    (DelayLoop(C, P, TAU), 1e-3),
    (DelayLoop(C, P, TAU), 5e-4),
    (msp_loop(0.5, 2 * math.pi), 1e-3),
    (msp_loop(0.5, 2 * math.pi), 5e-4),
    (DelayLoop(PI(0.8, 3.0), control.tf([40.0], [1.0, 2.0]), 0.003), 1e-3),
    (DelayLoop(PI(0.8, 3.0), control.tf([40.0], [1.0, 2.0]), 0.007), 1e-3),
]


@pytest.mark.filterwarnings("ignore::RuntimeWarning:scipy")  # inside control.stability_margins
@pytest.mark.parametrize("loop, ts", DISCRETE_LOOPS)
def test_margins_match_python_control_on_discrete_loops_with_z_delay(loop, ts):
    d = loop.discrete(ts)
    # minreal removes the cancelled z = 1 pole of the predictor, which otherwise trips the
    # polynomial root finding of control.stability_margins
    L_tf = d.loop_gain_tf().minreal(1e-7)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(L_tf, method="poly")
    m = margins(d)
    assert_allclose([m.gain_margin, m.phase_crossover_omega], [gm, wpc], rtol=1e-6)
    assert_allclose([m.phase_margin_deg, m.gain_crossover_omega], [pm, wgc], rtol=1e-6)
    # the FrequencyFunction and the python-control transfer function are the same L(z)
    z = np.exp(1j * np.linspace(0.05, 3.0, 50))
    assert_allclose(d.loop_gain()(z), np.squeeze(d.loop_gain_tf()(z)), rtol=1e-7)


@pytest.mark.parametrize("comp", [SmithPredictor(P, TAU), ModifiedSmithPredictor(0.7, 10 * math.pi, TAU)])
def test_discrete_margins_are_genuine_crossings(comp):
    # On these loops control.stability_margins (0.10.2, 'poly') also returns crossings that are not
    # there (e.g. a "phase crossover" near 1 rad/s where the phase is -179 deg).  Every crossing
    # it reports that is genuine on the exact L(z) must be among ours, and ours must all be genuine.
    d = DelayLoop(C, P, TAU, comp).discrete(1e-3)
    L = d.loop_gain()
    m = margins(d)
    gms, _, _, wpcs, wgcs, _ = control.stability_margins(d.loop_gain_tf(), method="poly", returnall=True)
    lv = L.at_omega(m.all_phase_crossovers)
    assert np.all(np.abs(lv.imag / lv) < 1e-9) and np.all(lv.real < 0)
    assert_allclose(np.abs(L.at_omega(m.all_gain_crossovers)), 1.0, rtol=1e-9)
    for w in wpcs:
        v = L.at_omega(w)
        if abs(v.imag / v) < 1e-6 and v.real < 0:
            assert np.min(np.abs(m.all_phase_crossovers - w)) < 1e-6 * w
    for w in wgcs:
        if w < math.pi / 1e-3 and abs(abs(L.at_omega(w)) - 1) < 1e-6:
            assert np.min(np.abs(m.all_gain_crossovers - w)) < 1e-6 * w


def test_margins_of_delayed_integrator_are_analytic():
    k = 40.0
    L = DelayTF.from_tf(control.tf([k], [1.0, 0.0])) * DelayTF.delay(TAU)
    m = margins(L)
    assert_allclose(m.gain_crossover_omega, k, rtol=1e-10)
    assert_allclose(m.phase_margin_deg, 90.0 - math.degrees(k * TAU), rtol=1e-10)
    assert_allclose(m.phase_crossover_omega, math.pi / (2 * TAU), rtol=1e-10)
    assert_allclose(m.gain_margin, math.pi / (2 * TAU * k), rtol=1e-10)
    # every further crossing at (4n+1)π/(2τ) is also found
    assert_allclose(m.all_phase_crossovers[:3], [(4 * n + 1) * math.pi / (2 * TAU) for n in range(3)], rtol=1e-10)


# ---------------------------------------------------------------------- bandwidths
@pytest.mark.parametrize("sys", [control.tf([KP, KI], [1.0, KP, KI]), control.tf([1.0], [0.02, 1.0]) * control.tf([3.0], [1 / 400.0, 1.0])])
def test_minus3db_bandwidth_matches_python_control(sys):
    assert_allclose(bandwidth(sys), control.bandwidth(sys), rtol=1e-7)


def test_minus90_bandwidth_is_exact():
    wn = 37.0
    assert_allclose(phase_crossover_bandwidth(control.tf([wn**2], [1.0, 0.6 * wn, wn**2])), wn, rtol=1e-10)
    # first-order lag with exact delay: atan(ω/a) + ωτ = π/2
    a = 60.0
    H = DelayTF.from_tf(control.tf([1.0], [1 / a, 1.0])) * DelayTF.delay(TAU)
    from scipy.optimize import brentq

    w = brentq(lambda x: math.atan(x / a) + x * TAU - math.pi / 2, 1.0, 1e3, xtol=1e-14)
    assert_allclose(phase_crossover_bandwidth(H), w, rtol=1e-10)


def test_discrete_bandwidths_against_dense_grid_and_pure_delay():
    ts, n = 1e-3, 7
    assert_allclose(phase_crossover_bandwidth(FrequencyFunction.z_delay(n, ts)), math.pi / (2 * n * ts), rtol=1e-10)
    yr = DelayLoop(C, P, TAU, ModifiedSmithPredictor(1.0, 2 * math.pi, TAU)).discrete(ts).y_r()
    omega = np.linspace(1.0, math.pi / ts, 400_001)
    fr = frequency_response(yr, omega)
    dc = abs(yr.dcgain())
    i = np.nonzero(fr.magnitude_db - 20 * np.log10(dc) < -3.0)[0][0]
    j = np.nonzero(fr.phase_deg < -90.0)[0][0]
    assert_allclose(bandwidth(yr), omega[i], atol=2 * (omega[1] - omega[0]))
    assert_allclose(phase_crossover_bandwidth(yr), omega[j], atol=2 * (omega[1] - omega[0]))
    # and close to the continuous loop at 10 kHz
    cont = DelayLoop(C, P, TAU, ModifiedSmithPredictor(1.0, 2 * math.pi, TAU)).y_r()
    fast = DelayLoop(C, P, TAU, ModifiedSmithPredictor(1.0, 2 * math.pi, TAU)).discrete(1e-4).y_r()
    assert_allclose(phase_crossover_bandwidth(fast), phase_crossover_bandwidth(cont), rtol=0.01)


def test_frequency_response_unwraps_the_delay_phase():
    omega = np.linspace(0.1, 3000.0, 20000)
    H = DelayTF.from_tf(control.tf([1.0], [1.0, 1.0])) * DelayTF.delay(TAU)
    fr = frequency_response(H, omega)
    assert_allclose(np.radians(fr.phase_deg), -omega * TAU - np.arctan(omega), atol=1e-9)
    assert_allclose(fr.magnitude, 1 / np.sqrt(1 + omega**2), rtol=1e-12)


# ---------------------------------------------------------------------- stability
def _pade_rhp_roots(loop: DelayLoop, order: int = 12) -> int:
    """Second method: replace e^{-τs} in Δ by a Padé approximant and count polynomial roots with Re > 0."""
    q = loop.characteristic
    assert set(round(t / TAU, 9) for t in q.delays) <= {0.0, 1.0}
    num, den = control.pade(TAU, order)
    poly = np.zeros(1)
    for theta, p in q.terms:
        term = np.polymul(p, den if theta == 0.0 else num)
        poly = np.polyadd(poly, term)
    roots = np.roots(poly)
    return int(np.sum(roots.real > 1e-6 * max(1.0, np.max(np.abs(roots)))))


STABILITY_CASES = [
    ("none 20 Hz", DelayLoop(C, P, TAU), False),
    ("none 3 Hz", DelayLoop(PI(2 * 2 * math.pi * 3, (2 * math.pi * 3) ** 2), P, TAU), True),
    ("msp K=1", msp_loop(1.0, 2 * math.pi), True),
    ("msp K=0.4", msp_loop(0.4, 2 * math.pi), True),
    ("msp K=0.2", msp_loop(0.2, 2 * math.pi), False),
    ("msp K=0.05", msp_loop(0.05, 2 * math.pi), False),
    ("msp eps=20x2pi", msp_loop(1.0, 40 * math.pi), True),
    ("msp K=0.5 eps=20x2pi", msp_loop(0.5, 40 * math.pi), False),
]


@pytest.mark.parametrize("name, loop, expected", STABILITY_CASES, ids=[c[0] for c in STABILITY_CASES])
def test_stability_verdict_cross_checked(name, loop, expected):
    res = is_stable(loop)
    assert res.stable is expected
    assert abs(res.winding - round(res.winding)) < 1e-6
    # second method 1: high-order Padé roots give the same right-half-plane count
    assert _pade_rhp_roots(loop) == res.n_unstable
    # second method 2: a long exact simulation decays (stable) or grows (unstable)
    r = step_response(loop, 1.5, "r", steps_per_delay=10)
    tail = np.abs(r.y[-200:] - 1.0) if not r.diverged else np.array([np.inf])
    if expected:
        assert np.max(tail) < 0.05
    else:
        assert r.diverged or np.max(np.abs(r.y[len(r.y) // 2 :])) > 10 * np.max(np.abs(r.y[: len(r.y) // 4]))
    # the discrete loop at 10 kHz agrees, judged by its own argument principle (unit circle)
    assert is_stable(loop.discrete(1e-4)).stable is expected


def test_smith_hidden_integrator_is_reported_not_counted():
    res = is_stable(smith_loop())
    assert res.stable and res.n_unstable == 0
    assert res.hidden_modes == (0j,)
    dres = is_stable(smith_loop().discrete(1e-3))
    assert dres.stable and dres.hidden_modes == ((1 + 0j),)


def test_quasi_polynomial_tools():
    q = QuasiPolynomial([(0.0, [1.0, 2.0, 5.0]), (TAU, [3.0, 1.0])])
    s = np.array([0.3 + 0.1j, 2.0, -1.0 + 4j])
    assert_allclose(q(s), s**2 + 2 * s + 5 + (3 * s + 1) * np.exp(-TAU * s), rtol=1e-14)
    # Taylor coefficients at 0 against the exact series of e^{-τs}
    c = q.taylor(3)
    assert_allclose(c, [5 + 1, 2 + 3 - TAU, 1 - 3 * TAU + TAU**2 / 2, 3 * TAU**2 / 2 - TAU**3 / 6], rtol=1e-12)
    # every right-half-plane root lies inside root_radius (check against the Padé roots of a loop)
    loop = msp_loop(0.05, 2 * math.pi)
    R = loop.characteristic.root_radius()
    num, den = control.pade(TAU, 12)
    terms = dict(loop.characteristic.terms)
    roots = np.roots(np.polyadd(np.polymul(terms[0.0], den), np.polymul(terms[TAU], num)))
    assert np.all(np.abs(roots[roots.real > 0]) < R)
    # a root on the imaginary axis is marginal, not stable
    marg = is_stable(QuasiPolynomial.poly([1.0, 0.0, 4.0]))
    assert not marg.stable and marg.marginal
    assert is_stable(control.tf([1.0], [1.0, 2.0, 1.0])).stable
    assert not is_stable(control.tf([1.0], [1.0, -1.0], 0.1)).stable


# lightly damped root pairs (ω0 [rad/s], ζ) multiplying s + b e^{−τs} with b = 2e4 (contour radius
# R ≈ 4.4e4, so a uniform R/4096 grid has steps of ≈ 10.7 rad/s across the axis)
NEAR_AXIS_CASES = [
    ([(1.0, 0.05)], 1.0),  # one pair inside the step that straddles s = 0
    ([(1.0, -0.02)], 1.0),  # the same pair just inside the right half-plane
    ([(1.0, 0.01)], 3.0),  # ... beside an unstable delay pair
    ([(0.5, 0.05), (2.0, 0.1)], 1.0),  # two slow pairs near s = 0 (as on the 15 kg / 12 ms cascade)
    ([(1000.0, 1e-4), (1001.0, 1e-4)], 1.0),  # two pairs within one step, far above the log grid's reach
    ([(1000.0, -1e-4), (1001.0, -1e-4)], 1.0),
]


@pytest.mark.parametrize(
    "pairs, btau", NEAR_AXIS_CASES, ids=["slow", "slow-rhp", "slow+delay-rhp", "two-slow", "two-close", "two-close-rhp"]
)
def test_count_resolves_roots_close_to_the_axis_under_a_large_radius(pairs, btau):
    """Regression: the count's axis grid (uniform, spacing ≈ R/4096) stepped over roots close to the axis.

    A root at distance d ≪ h from the axis turns the phase of Δ by ≈ π between the two samples
    around it; two such roots in the same step (a lightly damped pair -ζω0 ± jω0 with ω0 below the
    spacing, or two pairs at nearly the same frequency) make ≈ 2π, which is indistinguishable from no
    change, so the old count was off by one or two.
    """
    b = 2.0e4
    tau = btau / b
    E = QuasiPolynomial([(0.0, [1.0, 0.0]), (tau, [b])])  # s + b e^{-τs}
    q = E
    for w0, zeta in pairs:
        q = q * QuasiPolynomial.poly([1.0, 2.0 * zeta * w0, w0**2])
    # independent count: s + b e^{-τs} = 0 ⇔ (τs) e^{τs} = -bτ, so its roots are exactly
    # W_k(-bτ)/τ over the branches k of Lambert's W (Re → -∞ as |k| grows); the pairs are explicit
    lam = np.array([complex(lambertw(-btau, k)) for k in range(-100, 101)]) / tau
    assert np.all(np.abs(E(lam)) <= 1e-9 * E.scale(lam))
    n_delay = int(np.sum(lam.real > 0.0))
    assert n_delay == (0 if btau < math.pi / 2 else 2)  # Hayes: stable iff bτ < π/2 (next crossing 5π/2)
    expected = n_delay + sum(2 for _, zeta in pairs if zeta < 0.0)
    count, winding, R, min_rel = count_rhp_zeros(q)
    # each pair is either inside the step of a uniform R/4096 grid that straddles s = 0, or within
    # 1 % of that step from the axis
    h = R / 4096
    assert all(w0 < 0.5 * h or abs(zeta) * w0 < 0.01 * h for w0, zeta in pairs)
    assert count == expected
    assert abs(winding - expected) < 1e-6
    assert min_rel > 1e-9  # no root on the axis
    res = is_stable(q)
    assert res.stable is (expected == 0) and res.n_unstable == expected and not res.marginal


def test_neutral_loops_are_refused():
    with pytest.raises(ValueError, match="retarded"):
        is_stable(QuasiPolynomial([(0.0, [1.0, 1.0]), (TAU, [2.0, 0.0])]))


def test_delaytf_algebra_and_dcgain():
    G = DelayTF.from_tf(control.tf([2.0], [1.0, 3.0]))
    D = DelayTF.delay(TAU)
    s = np.array([1j, 10j, 0.5 + 2j])
    assert_allclose((G * D).feedback()(s), (2 / (s + 3) * np.exp(-TAU * s)) / (1 + 2 / (s + 3) * np.exp(-TAU * s)))
    assert_allclose((G + 1 - D / 2)(s), 2 / (s + 3) + 1 - np.exp(-TAU * s) / 2)
    assert_allclose((1 / G)(s), (s + 3) / 2)
    assert (G * D).feedback().dcgain() == pytest.approx(0.4, rel=1e-12)
    # (1 - e^{-τs})/s → τ at s = 0
    assert DelayTF((1 - QuasiPolynomial.poly([1.0], TAU)), QuasiPolynomial.poly([1.0, 0.0])).dcgain() == pytest.approx(TAU)
    assert DelayTF.from_tf(control.tf([1.0], [1.0, 0.0])).dcgain() == math.inf


def test_quasi_polynomial_derivative_matches_central_differences() -> None:
    from pneuid.analysis.stability import _derivative

    q = QuasiPolynomial(((0.0, [1.0, 2.0, 3.0]), (0.01, [5.0]), (0.02, [2.0, 1.0])))
    s = np.array([0.3 + 2.0j, -1.0 + 5.0j, 4.0 - 30.0j])
    h = 1e-6
    assert_allclose(_derivative(q)(s), (q(s + h) - q(s - h)) / (2.0 * h), rtol=1e-7)
    # a constant delayed term differentiates to −θ p e^{−θs} alone
    c = QuasiPolynomial.poly([5.0], 0.01)
    assert_allclose(_derivative(c)(s), -0.05 * np.exp(-0.01 * s), rtol=1e-12)


KNOWN_RHP = [
    (QuasiPolynomial.poly(np.poly([-1.0, -2.0, -3.0])), 0),
    (QuasiPolynomial.poly(np.real(np.poly([0.01 + 5j, 0.01 - 5j, -1.0]))), 2),
    (QuasiPolynomial.poly(np.poly([-1e-3, 1e-3, -2e3])), 1),  # slow roots near s = 0
    # s + a e^{−s}: stable iff a < π/2
    (QuasiPolynomial(((0.0, [1.0, 0.0]), (1.0, [1.5]))), 0),
    (QuasiPolynomial(((0.0, [1.0, 0.0]), (1.0, [1.6]))), 2),
]


@pytest.mark.parametrize(("q", "n"), KNOWN_RHP)
def test_count_rhp_zeros_agrees_with_an_independent_count(q: QuasiPolynomial, n: int) -> None:
    """The analysis count and the tests' own count (another contour sampling) both give the known number."""
    from rhp_count import count_rhp_roots

    assert count_rhp_zeros(q)[0] == n
    assert count_rhp_roots(q).count == n


def test_independent_count_agrees_on_msp_loops() -> None:
    """Both counts on the characteristic quasi-polynomial of MSP loops, stable and not."""
    from rhp_count import count_rhp_roots

    P = control.tf([1.0], [1.0, 0.0])
    for kp, want in ((20.0, 0), (400.0, 2)):
        loop = DelayLoop(PI(kp, 0.1 * kp), P, 0.01, ModifiedSmithPredictor(K=0.3, eps=2 * math.pi, tau_n=0.01))
        q = loop.characteristic
        ours = count_rhp_roots(q, indent_zero=True)
        assert ours.count == want
        assert count_rhp_zeros(q, loop.rational_axis_poles())[0] == want
        assert is_stable(loop).stable == (want == 0)


def test_step_metrics_of_known_responses() -> None:
    from pneuid.analysis import TimeResponse

    h = 1e-3
    t = np.arange(0.0, 8.0, h)
    first = 1.0 - np.exp(-t)  # y∞ = 1, no overshoot
    m = step_metrics(TimeResponse(t, first, first, "r", "test", h), 1.0)
    t10, t90 = t[np.argmax(first >= 0.1)], t[np.argmax(first >= 0.9)]
    assert m.rise_time_s == pytest.approx(t90 - t10, abs=1e-12)
    assert m.rise_time_s == pytest.approx(math.log(9.0), abs=h)
    assert m.overshoot_pct == 0.0
    assert m.settling_time_s == pytest.approx(-math.log(0.02), abs=h)
    # a negative step with 10 % overshoot: y = −(1 + 0.1 sin) shape, overshoot measured away from zero
    wave = -(1.0 - np.exp(-2.0 * t) * np.cos(4.0 * t))
    mw = step_metrics(TimeResponse(t, wave, wave, "r", "test", h), -1.0)
    assert mw.peak == pytest.approx(np.min(wave))
    assert mw.overshoot_pct == pytest.approx(100.0 * (-np.min(wave) - 1.0), rel=1e-12)
    # never within 10 % of y∞: no rise time, not settled
    low = 0.5 * first
    ml = step_metrics(TimeResponse(t, low, low, "r", "test", h), 1.0)
    assert ml.rise_time_s is None and ml.settling_time_s is None and ml.overshoot_pct == 0.0
    # a disturbance response back to y∞ = 0: the band is 2 % of the largest deviation
    bump = t * np.exp(-t)
    md = step_metrics(TimeResponse(t, bump, bump, "d", "test", h), 0.0)
    assert md.peak == pytest.approx(math.exp(-1.0), rel=1e-6)
    assert md.overshoot_pct is None and md.rise_time_s is None
    last_out = t[np.nonzero(bump > 0.02 * np.max(bump))[0][-1]]
    assert md.settling_time_s == pytest.approx(last_out + h, abs=1e-12)
