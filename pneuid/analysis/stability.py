"""Closed-loop stability of loops with an exact delay: the argument principle on Δ(s) or χ(z).

:func:`is_stable` gives a verdict with its evidence (:class:`StabilityResult`) for continuous and
sampled delay loops, delay transfer functions, quasi-polynomials and rational systems;
:func:`count_rhp_zeros` counts the right-half-plane zeros of a retarded quasi-polynomial.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from pneuid.analysis.frequency import DelayLoop, DiscreteDelayLoop
from pneuid.control.blocks import DiscreteSS
from pneuid.errors import SolverError
from pneuid.lti import DelayTF, QuasiPolynomial

__all__ = ["StabilityResult", "is_stable", "count_rhp_zeros"]


# ====================================================================== stability
@dataclass(frozen=True, eq=False)
class StabilityResult:
    """Closed-loop stability verdict and its evidence.

    Attributes
    ----------
    stable : bool
        True if every input–output map of the closed loop is stable: no characteristic root in the
        closed right half-plane (continuous) or on/outside the unit circle (discrete), except hidden
        imaginary-axis modes that cancel in every map (listed in ``hidden_modes``).
    n_unstable : int
        Roots counted in the open right half-plane (argument principle) or eigenvalues with |z| ≥ 1.
    method : str
        How the verdict was reached.
    winding : float or None
        Raw winding number of Δ along the contour (an integer up to round-off; its distance from
        the nearest integer measures the accuracy).
    radius : float or None
        Radius R [rad/s] of the D contour (every right-half-plane root has |s| < R); 1 for the unit
        circle of a discrete loop.
    marginal : bool
        True if a root lies on the imaginary axis (or the unit circle) and is not cancelled.
    hidden_modes : tuple of complex
        Imaginary-axis roots of Δ that every input–output map cancels (e.g. the integrator of a Smith
        predictor with P_n = 1/s, which only ever sees u(t) − u(t − τ_n)).
    spectral_abscissa : float or None
        Largest Re s (continuous, rational case) or largest |z| (discrete) of the roots, when computed.
    """

    stable: bool
    n_unstable: int
    method: str
    winding: float | None = None
    radius: float | None = None
    marginal: bool = False
    hidden_modes: tuple[complex, ...] = ()
    spectral_abscissa: float | None = None

    def __bool__(self) -> bool:
        return self.stable


class _OnContour(SolverError):
    """Δ vanishes on the contour (the phase cannot be resolved there)."""


def _refine_path(path: Callable[[np.ndarray], np.ndarray], f: Callable[[np.ndarray], np.ndarray], n0: int) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, n0)
    s = path(t)
    v = f(s)
    for _ in range(40):
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.abs(np.angle(v[1:] / v[:-1]))
        bad = (d > math.pi / 8) | ~np.isfinite(d)
        if not bad.any():
            return s, v
        if len(t) > 4_000_000:
            break
        tm = 0.5 * (t[:-1][bad] + t[1:][bad])
        order = np.argsort(np.concatenate([t, tm]), kind="stable")
        t = np.concatenate([t, tm])[order]
        s = path(t)
        v = np.concatenate([v, f(path(tm))])[order]
    raise _OnContour("argument principle: the contour could not be resolved (a root on the contour)")


def _derivative(q: QuasiPolynomial) -> QuasiPolynomial:
    """Δ'(s): d/ds [p(s) e^{−θs}] = (p'(s) − θ p(s)) e^{−θs}, term by term."""
    return QuasiPolynomial(tuple((theta, np.polyadd(np.polyder(p), -theta * p)) for theta, p in q.terms))


_MAX_CONTOUR_POINTS = 4_000_000
_PHASE_STEP = math.pi / 8  # largest phase change of Δ accepted between neighbouring samples
_LOG_STEP = math.pi / 4  # largest |Δ'/Δ| × step accepted at either end of a step


def _refine_contour(
    path: Callable[[np.ndarray], np.ndarray],
    dpath: Callable[[np.ndarray], np.ndarray],
    f: QuasiPolynomial,
    df: QuasiPolynomial,
    t: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Sample Δ along ``path`` (parameter ``t``, monotone) until every phase step is unambiguous.

    Sample values alone cannot tell a phase step φ from φ ± 2π: a root close to the path relative to
    the spacing turns the phase by about π between two samples, and several such roots (or one plus
    the smooth phase of the others) can add up to a full turn that looks like no change at all.  So
    besides the principal phase step Δφ_i (≤ π/8 required), each step is checked against the
    logarithmic derivative g = Δ'(s)/Δ(s) · ds/dt at its ends (Δ' is exact, term by term):

    * |t_{i+1} − t_i| · max(|g_i|, |g_{i+1}|) ≤ π/4: log Δ is locally nearly linear; a root at
      distance d from a sample makes |g| ≈ 1/d there, so this forces the spacing below the distance
      of every root from the path (the analytic form of "|Δ| small relative to its neighbours");
    * the measured complex step log(Δ_{i+1}/Δ_i) agrees with its trapezoidal estimate
      (t_{i+1} − t_i)(g_i + g_{i+1})/2 to within π/8 (a step that hides a 2π turn does not);
    * |Δ_i| is not below half of both neighbours (a dip between samples).

    Offending steps are halved until all pass.  Returns the samples s, the values Δ(s) and the
    total phase change (the sum of the principal steps).
    """
    t = np.asarray(t, dtype=float)
    s = path(t)
    v = f(s)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        g = df(s) / v * dpath(t)
    tiny = 1e-12 * max(float(np.max(np.abs(t))), abs(float(t[-1] - t[0])))
    for _ in range(60):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            inc = np.log(v[1:] / v[:-1])
            dt = np.diff(t)
            est = 0.5 * dt * (g[:-1] + g[1:])
            ag = np.abs(g)
            bad = ~np.isfinite(inc) | ~np.isfinite(est)
            bad |= np.abs(inc.imag) > _PHASE_STEP
            bad |= np.abs(dt) * np.maximum(ag[:-1], ag[1:]) > _LOG_STEP
            bad |= np.abs(inc - est) > _PHASE_STEP
            av = np.abs(v)
            dip = np.zeros(len(v), dtype=bool)
            dip[1:-1] = av[1:-1] < 0.5 * np.minimum(av[:-2], av[2:])
            bad |= dip[:-1] | dip[1:]
        if not bad.any():
            return s, v, float(np.sum(inc.imag))
        if len(t) > _MAX_CONTOUR_POINTS or np.any(np.abs(dt[bad]) <= tiny):
            break  # no resolution left: Δ vanishes on (or numerically at) the path
        tm = 0.5 * (t[:-1][bad] + t[1:][bad])
        sm = path(tm)
        vm = f(sm)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            gm = df(sm) / vm * dpath(tm)
        order = np.argsort(np.concatenate([t, tm]), kind="stable")
        if t[0] > t[-1]:  # keep a descending parameter descending
            order = order[::-1]
        t = np.concatenate([t, tm])[order]
        s = np.concatenate([s, sm])[order]
        v = np.concatenate([v, vm])[order]
        g = np.concatenate([g, gm])[order]
    raise _OnContour("argument principle: the contour could not be resolved (a root on the contour)")


def count_rhp_zeros(
    q: QuasiPolynomial, indent: Sequence[complex] = (), delta: float | None = None
) -> tuple[int, float, float, float]:
    """Number of zeros of a retarded quasi-polynomial in the open right half-plane, by the argument principle.

    The D contour is the half-disc of radius R = 1.1 × :meth:`QuasiPolynomial.root_radius` (no
    right-half-plane zero lies outside it), traversed counter-clockwise, with small semicircles of
    radius δ into the right half-plane around the imaginary-axis points ``indent`` (which are thus
    excluded).  Δ is entire, so the winding number of Δ(s) around 0 equals the number of enclosed
    zeros.

    The imaginary axis is sampled on the union of a uniform grid (spacing R/4096, and fine enough
    that every delay term e^{−θjω} turns by at most π/4 per step) and logarithmic grids (60 points
    per decade, from δ out to R) about s = 0 and about every indentation point, so that slow roots
    near the origin -- close to the axis relative to R/4096 but not relative to their own frequency --
    are resolved from the start.  Every contour piece is then refined adaptively
    (:func:`_refine_contour`): a step is halved while the phase of Δ changes by more than π/8 across
    it, while it is long compared with the distance to the nearest root as measured by Δ'/Δ, or
    while the measured step disagrees with the one predicted by Δ'/Δ (an aliased 2π turn).

    Returns
    -------
    count, winding, radius, min_relative_axis_value
        Zeros inside, the raw winding number, R, and min |Δ(jω)|/scale(jω) along the axis segments
        (tiny values flag a root on the axis).
    """
    if not q.is_retarded:
        raise ValueError(
            "the characteristic quasi-polynomial is not of retarded type (a delayed term of full degree);"
            " its root chains approach the imaginary axis and this test does not apply"
        )
    if q.degree == 0:
        return 0, 0.0, 0.0, 1.0
    R = max(1.1 * q.root_radius(), 1e-3)
    pts = sorted({complex(0.0, p.imag) for p in indent if abs(p.imag) < R}, key=lambda z: -z.imag)
    if delta is None:
        gaps = [abs(a - b) for a, b in zip(pts[:-1], pts[1:])]
        delta = min([1e-6 * R] + [0.1 * g for g in gaps] + [0.1 * (R - abs(p.imag)) for p in pts])
    dq = _derivative(q)
    theta = max(q.delays, default=0.0)

    # axis frequencies: uniform grid plus logarithmic grids about 0 and the indentation points
    n_lin = int(max(8193, math.ceil(2.0 * R * theta * 4.0 / math.pi) + 1))
    offsets = np.geomspace(delta, 2.0 * R, int(60 * math.log10(2.0 * R / delta)) + 2)
    grid = [np.linspace(-R, R, n_lin)]
    for c in {0.0, *(p.imag for p in pts)}:
        grid += [c + offsets, c - offsets, np.array([c])]
    omega = np.unique(np.concatenate(grid))[::-1]  # descending: the contour runs down the axis

    def axis_piece(sig: float, hi: float, lo: float) -> tuple[np.ndarray, np.ndarray, float]:
        inner = omega[(omega < hi) & (omega > lo)]
        t = np.concatenate([[hi], inner, [lo]])
        return _refine_contour(lambda t: sig + 1j * t, lambda t: np.full(t.shape, 1j), q, dq, t)

    def arc_piece(c: complex, r: float, a: float, b: float, n: int) -> float:
        _, _, phase = _refine_contour(
            lambda t: c + r * np.exp(1j * t), lambda t: 1j * r * np.exp(1j * t), q, dq, np.linspace(a, b, n)
        )
        return phase

    n_arc = int(max(4096, math.ceil(R * theta * 4.0) + 1))

    def wind(sig: float) -> tuple[float, float]:
        """Total phase change of Δ along the contour whose straight part is Re s = sig."""
        min_rel = math.inf
        # arc from sig - jR through R to sig + jR
        total = arc_piece(complex(sig, 0.0), R, -0.5 * math.pi, 0.5 * math.pi, n_arc)
        top = R
        for p in pts:
            s, v, phase = axis_piece(sig, top, p.imag + delta)
            total += phase
            min_rel = min(min_rel, float(np.min(np.abs(v) / np.maximum(q.scale(s), 1e-300))))
            total += arc_piece(p + sig, delta, 0.5 * math.pi, -0.5 * math.pi, 64)
            top = p.imag - delta
        s, v, phase = axis_piece(sig, top, -R)
        total += phase
        min_rel = min(min_rel, float(np.min(np.abs(v) / np.maximum(q.scale(s), 1e-300))))
        return total, min_rel

    try:
        total, min_rel = wind(0.0)
    except _OnContour:
        # a root sits on the imaginary axis: count the open right half-plane from Re s = 1e-7 R
        # and report the axis root through min_rel = 0
        total, _ = wind(1e-7 * R)
        min_rel = 0.0
    winding = total / (2.0 * math.pi)
    return int(round(winding)), winding, R, min_rel


_ZERO_REL = 1e-9


def is_stable(sys: Any) -> StabilityResult:
    """Closed-loop stability verdict with evidence.

    * :class:`DelayLoop` -- argument principle on the characteristic quasi-polynomial Δ(s) of the
      realisation (docs/design.md §7's Δ for the modified Smith predictor) along a right-half-plane D contour
      large enough to hold every root (:func:`count_rhp_zeros`).  Δ is entire, so no open-loop pole
      count is needed and integrators are harmless; the contour is indented around the imaginary-axis
      roots of the rational denominators d_C d_P d_M, and a root of Δ found there counts as a hidden
      mode if every input–output map cancels it, else as marginal (unstable).  This is chosen over a
      Nyquist plot of L because L's open-loop poles on the axis (plant and PI integrators) and the
      cancelled predictor integrator would otherwise need separate bookkeeping.
    * :class:`DelayTF` -- the same test on its denominator (no indentation).
    * :class:`QuasiPolynomial` -- the same test on the function itself.
    * :class:`DiscreteDelayLoop` -- argument principle on the unit circle for the closed-loop
      characteristic polynomial χ(z) = det(zI − A_cl) = d_C d_P d_F z^{N + N_b} (1 + L(z)) (z^{−N} is
      finite-dimensional, so this is exact; χ is evaluated factor by factor, never expanded), with
      outward indentations around unit-circle roots of d_C d_P d_F; a root there (found by the winding
      around a small circle about it) is a hidden mode if y/r, y/d, u/r and u/d all stay bounded
      near it, else marginal.
    * python-control LTI / :class:`DiscreteSS` -- poles.
    """
    if isinstance(sys, DelayLoop):
        q = sys.characteristic
        axis = sys.rational_axis_poles()
        count, winding, R, min_rel = count_rhp_zeros(q, axis)
        hidden: list[complex] = []
        marginal = min_rel < _ZERO_REL
        maps = sys.maps()
        for p in axis:
            if abs(complex(q(np.array([p]))[0])) <= _ZERO_REL * float(q.scale(np.array([p]))[0]):
                cancelled = all(
                    abs(complex(m.num(np.array([p]))[0])) <= _ZERO_REL * float(m.num.scale(np.array([p]))[0]) + 1e-300
                    for m in maps.values()
                )
                if cancelled:
                    hidden.append(p)
                else:
                    marginal = True
        return StabilityResult(
            count == 0 and not marginal,
            count,
            "argument principle on the characteristic quasi-polynomial (D contour)",
            winding,
            R,
            marginal,
            tuple(hidden),
        )
    if isinstance(sys, (DelayTF, QuasiPolynomial)):
        q = sys.den if isinstance(sys, DelayTF) else sys
        count, winding, R, min_rel = count_rhp_zeros(q)
        marginal = min_rel < _ZERO_REL
        return StabilityResult(
            count == 0 and not marginal, count, "argument principle on the denominator (D contour)", winding, R, marginal
        )
    if isinstance(sys, DiscreteDelayLoop):
        return _discrete_loop_stability(sys)
    if isinstance(sys, DiscreteSS):
        ev = np.linalg.eigvals(sys.A) if sys.n_states else np.zeros(0)
        rho = float(np.max(np.abs(ev), initial=0.0))
        n_out = int(np.sum(np.abs(ev) >= 1.0))
        return StabilityResult(
            n_out == 0, n_out, "eigenvalues of the discrete closed-loop state matrix", spectral_abscissa=rho,
            marginal=bool(np.any(np.isclose(np.abs(ev), 1.0, rtol=0, atol=1e-12))),
        )
    if isinstance(sys, (control.TransferFunction, control.StateSpace)):
        poles = np.atleast_1d(sys.poles())
        if not sys.isdtime(strict=True):
            n_out = int(np.sum(np.real(poles) >= 0.0))
            abscissa = float(np.max(np.real(poles), initial=-math.inf))
        else:
            n_out = int(np.sum(np.abs(poles) >= 1.0))
            abscissa = float(np.max(np.abs(poles), initial=0.0))
        return StabilityResult(n_out == 0, n_out, "poles of the rational system", spectral_abscissa=abscissa)
    raise TypeError(f"cannot judge the stability of a {type(sys).__name__}")


def _unit_circle_roots(A: np.ndarray) -> list[complex]:
    if A.shape[0] == 0:
        return []
    ev = np.linalg.eigvals(A)
    return [complex(np.exp(1j * np.angle(e))) for e in ev if abs(abs(e) - 1.0) <= 1e-9]


def _discrete_loop_stability(loop: DiscreteDelayLoop) -> StabilityResult:
    C, P, comp = loop.C, loop.P, loop.compensator
    F = comp.filter
    polys = [np.poly(X.A) if X.n_states else np.ones(1) for X in (C, P, F)]
    shift = loop.n_delay + comp.buffer_length
    n_total = C.n_states + P.n_states + F.n_states + shift
    Lfun = loop.loop_gain()

    def g(z: np.ndarray) -> np.ndarray:  # χ(z) / z^{N + N_b}
        out = 1.0 + Lfun(z)
        for p in polys:
            out = out * np.polyval(p, z)
        return out

    pts: list[complex] = []
    for X in (C, P, F):
        for r in _unit_circle_roots(X.A):
            if all(abs(r - q) > 1e-9 for q in pts):
                pts.append(r)
    pts.sort(key=lambda z: np.angle(z) % (2.0 * math.pi))
    delta = 1e-6
    total = 0.0
    if not pts:
        _, v = _refine_path(lambda t: np.exp(2j * math.pi * t), g, 8 * max(512, 16 * n_total))
        total += float(np.sum(np.angle(v[1:] / v[:-1])))
    else:
        alpha = 2.0 * math.asin(delta / 2.0)
        phis = [np.angle(p) % (2.0 * math.pi) for p in pts]
        for i, (p, phi) in enumerate(zip(pts, phis)):
            # outward semicircle around p, from angle phi - alpha to phi + alpha on the circle
            z0, z1 = np.exp(1j * (phi - alpha)), np.exp(1j * (phi + alpha))
            psi0 = np.angle(z0 - p)
            psi1 = np.angle(z1 - p)
            if psi1 < psi0:
                psi1 += 2.0 * math.pi
            _, v = _refine_path(lambda t, p=p, a=psi0, b=psi1: p + delta * np.exp(1j * (a + (b - a) * t)), g, 64)
            total += float(np.sum(np.angle(v[1:] / v[:-1])))
            nxt = phis[(i + 1) % len(phis)] + (2.0 * math.pi if i + 1 == len(phis) else 0.0)
            a, b = phi + alpha, nxt - alpha
            n0 = max(64, int(8 * max(512, 16 * n_total) * (b - a) / (2.0 * math.pi)))
            _, v = _refine_path(lambda t, a=a, b=b: np.exp(1j * (a + (b - a) * t)), g, n0)
            total += float(np.sum(np.angle(v[1:] / v[:-1])))
    winding = total / (2.0 * math.pi) + shift
    inside = int(round(winding))
    n_unstable = n_total - inside
    # a root of χ exactly at an indentation point p (inside the contour, so counted as stable) is
    # found by the winding of χ around a small full circle about p; it is hidden if every
    # input-output map stays bounded as z -> p (the maps cancel it), else it is a marginal pole.
    maps = (loop.y_r(), loop.y_d(), loop.u_r(), loop.u_d())
    ring = np.exp(2j * math.pi * np.linspace(0.0, 1.0, 257))
    hidden: list[complex] = []
    marginal = False
    for p in pts:
        _, v = _refine_path(lambda t, p=p: p + delta * np.exp(2j * math.pi * t), g, 64)
        if round(float(np.sum(np.angle(v[1:] / v[:-1]))) / (2.0 * math.pi)) <= 0:
            continue
        near = [np.max(np.abs(m(p + 1e-2 * delta * ring))) for m in maps]
        far = [np.max(np.abs(m(p + delta * ring))) for m in maps]
        if all(a <= 10.0 * b for a, b in zip(near, far)):
            hidden.append(p)
        else:
            marginal = True
    return StabilityResult(
        n_unstable == 0 and not marginal,
        n_unstable,
        "argument principle on the unit circle for det(zI - A_cl)",
        winding,
        1.0,
        marginal,
        tuple(hidden),
    )


