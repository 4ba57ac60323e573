"""A second, independent count of right-half-plane zeros of a characteristic quasi-polynomial.

The stability verdicts of :mod:`pneuid.analysis` rest on the argument principle applied to the
characteristic function Δ(s) = Σ_j p_j(s) e^{−θ_j s} of the exact-delay loop
(:func:`pneuid.analysis.count_rhp_zeros`).  That count is only as good as the sampling of the
contour: samples whose phase difference is more than π apart alias, and a refinement that only
splits steps of more than π/8 cannot see it.  A root close to the imaginary axis *relative to the
sample spacing* (the slow closed-loop roots of a position loop near s = 0, with a uniform axis grid
of spacing R/4096) makes exactly that happen: an earlier analysis count miscounted such a cascade,
and analysis now refines its contour with the logarithmic derivative Δ'/Δ.  This count, sampled
another way and with the plain phase-step refinement only, is kept in the tests as a cross-check of
analysis' (the tuner itself decides stability by the spectral radius of the sampled loop).

This module samples the contour so that no root can hide between samples:

* along the imaginary axis, the union of a logarithmic grid (60 points per decade from 1e−6 rad/s,
  so a root at distance d from the axis near frequency ω is resolved down to d ≈ 0.01 ω) and a
  uniform grid fine enough that every delay term e^{−θ_j jω} turns by at most π/4 per step;
* along the arc |s| = R (R = 1.1 × Fujiwara's root bound, so no right-half-plane zero lies
  outside), a uniform grid in angle with the same π/4 rule near the axis;
* then steps whose phase change exceeds π/8 are split (up to 4 million points).

Δ has real coefficients, so the lower half of the axis mirrors the upper half.  A zero exactly at
s = 0 (the hidden integrator mode of a Smith predictor with P_n = 1/s) is excluded by a small
right-half-plane indentation when asked for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pneuid.lti import QuasiPolynomial
from pneuid.errors import SolverError

__all__ = ["RHPCount", "count_rhp_roots"]

_MAX_POINTS = 4_000_000
_ZERO_REL = 1e-9


@dataclass(frozen=True)
class RHPCount:
    """Result of :func:`count_rhp_roots`.

    Attributes
    ----------
    count : int
        Zeros in the open right half-plane (inside the contour).
    winding : float
        Raw winding number (an integer up to round-off).
    radius : float
        Contour radius R [rad/s].
    min_relative_axis_value : float
        min |Δ(jω)| / scale(jω) along the axis (tiny: a zero on the axis).
    points : int
        Samples used.
    """

    count: int
    winding: float
    radius: float
    min_relative_axis_value: float
    points: int

    @property
    def marginal(self) -> bool:
        """A zero on (or numerically at) the imaginary axis."""
        return self.min_relative_axis_value < _ZERO_REL

    @property
    def stable(self) -> bool:
        """No zero in the closed right half-plane (apart from an indented one at s = 0)."""
        return self.count == 0 and not self.marginal


def _refine(path: Callable[[np.ndarray], np.ndarray], f: QuasiPolynomial, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = path(t)
    v = f(s)
    for _ in range(60):
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.abs(np.angle(v[1:] / v[:-1]))
        bad = (d > math.pi / 8) | ~np.isfinite(d)
        if not bad.any():
            return s, v
        if len(t) > _MAX_POINTS:
            break
        tm = 0.5 * (t[:-1][bad] + t[1:][bad])
        order = np.argsort(np.concatenate([t, tm]), kind="stable")
        t = np.concatenate([t, tm])[order]
        s = path(t)
        v = np.concatenate([v, f(path(tm))])[order]
    raise SolverError("stability count: the contour could not be resolved (a zero on the contour?)")


def _winding(v: np.ndarray) -> float:
    return float(np.sum(np.angle(v[1:] / v[:-1])))


def count_rhp_roots(q: QuasiPolynomial, indent_zero: bool = False) -> RHPCount:
    """Zeros of a retarded quasi-polynomial in the open right half-plane, by the argument principle.

    Parameters
    ----------
    q : QuasiPolynomial
        Δ(s) with real coefficients, of retarded type (delay-free leading term).
    indent_zero : bool
        Go round s = 0 on a small right-half-plane semicircle (a zero there is then not counted).

    Raises
    ------
    ValueError
        For a quasi-polynomial that is not retarded.
    SolverError
        If the contour cannot be resolved.
    """
    if not q.is_retarded:
        raise ValueError("the characteristic quasi-polynomial is not of retarded type")
    if q.degree == 0:
        return RHPCount(0, 0.0, 0.0, 1.0, 0)
    R = max(1.1 * q.root_radius(), 1.0)
    theta = max(q.delays, default=0.0)
    eps = 1e-6
    # upper imaginary axis, from +jR down to +j·eps
    n_lin = int(max(4096, math.ceil(R * theta * 4.0 / math.pi) + 1))
    w = np.unique(np.concatenate([np.geomspace(eps, R, int(60 * math.log10(R / eps)) + 2), np.linspace(eps, R, n_lin)]))
    t_axis = (np.log(w) - math.log(eps)) / (math.log(R) - math.log(eps))  # parameter: log ω for refinement

    def axis(t: np.ndarray) -> np.ndarray:
        return 1j * np.exp(math.log(eps) + (math.log(R) - math.log(eps)) * (1.0 - t))

    s_ax, v_ax = _refine(axis, q, np.sort(1.0 - t_axis))
    min_rel = float(np.min(np.abs(v_ax) / np.maximum(q.scale(s_ax), 1e-300)))
    upper = _winding(v_ax)  # +jR → +j·eps
    # through (or round) the origin: +j·eps → −j·eps
    if indent_zero:
        _, v0 = _refine(lambda t: eps * np.exp(1j * math.pi * (0.5 - t)), q, np.linspace(0.0, 1.0, 65))
    else:
        _, v0 = _refine(lambda t: 1j * eps * (1.0 - 2.0 * t), q, np.linspace(0.0, 1.0, 65))
        min_rel = min(min_rel, float(np.min(np.abs(v0) / np.maximum(q.scale(1j * eps * (1 - 2 * np.linspace(0, 1, 65))), 1e-300))))
    middle = _winding(v0)
    # the arc −jR → R → +jR
    n_arc = int(max(4096, math.ceil(R * theta * 4.0) + 1))
    _, v_arc = _refine(lambda t: R * np.exp(1j * math.pi * (t - 0.5)), q, np.linspace(0.0, 1.0, n_arc))
    arc = _winding(v_arc)
    # lower axis −j·eps → −jR mirrors the upper one (real coefficients): the same phase change
    total = arc + 2.0 * upper + middle
    winding = total / (2.0 * math.pi)
    return RHPCount(int(round(winding)), winding, float(R), min_rel, len(v_ax) + len(v0) + len(v_arc))
