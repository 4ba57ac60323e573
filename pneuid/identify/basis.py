"""The valve polynomial NL and its inverse, written once for CasADi and numpy.

Model family (one map per valve)
--------------------------------
The flow magnitude q ≥ 0 [kg/s] through a valve is a tensor-product Bernstein polynomial of
degree d in the normalised command v and degree m in a normalised pressure variable w:

    v = clip((u − u_c)/(u_s − u_c), 0, 1),      w = clip((x − x_lo)/(x_hi − x_lo), 0, 1),
    q(u, P) = φ(P) · Σ_{i=0..d} Σ_{k=0..m} a_ik · B_i^d(v) · B_k^m(w),   B_i^d(v) = C(d, i) v^i (1 − v)^(d−i).

Two pressure variables x (``variable``):

- ``"sqrt_ratio"`` (default): the ISO 6358 structure ṁ = C(u)·ρ0·P_up·Φ(P_down/P_up). The
  variable is σ = √(1 − P_down/P_up) (P_up = P_s, P_down = P for a supply valve; P_up = P,
  P_down = P_a for an exhaust valve) and φ = P_up/P_ref. Φ has a square-root zero at equal
  pressures that no polynomial in P follows, but Φ is smooth in σ, so the polynomial in σ fits
  it far better at the same degree (a worst-case error more than an order of magnitude smaller). The
  range is [0, σ_hi] and a_i0 = 0: no flow without a pressure difference. Below 1 − r = 0.005
  (the ISO laminar region) σ is continued by a C¹ polynomial with a finite slope, which keeps
  the chamber ODE non-stiff at P → P_s.
- ``"pressure"``: x = P itself over the logged range, φ = 1: a plain polynomial in (u, P), the
  bipolynomial of Rao & Bone.

Inside the box [u_c, u_s] × [x_lo, x_hi] this is a polynomial in (u, x) (degree d in the command,
m in the pressure variable); outside, the command and the variable are clipped, so the flow is
zero below the cracking voltage u_c, constant above the saturation voltage u_s and continued as a
constant beyond the range of the data.

The coefficients are written as increments, a_0k = 0 and a_ik = Σ_{j≤i} δ_jk with δ_jk ≥ 0. This
parametrisation gives, by construction, every guarantee the controller needs:

- zero flow at and below cracking (a_0k = 0), q ≥ 0 everywhere;
- ∂q/∂v = d Σ_i Σ_k δ_(i+1)k B_i^(d−1)(v) B_k^m(w) ≥ 0: monotone non-decreasing in the command at
  every pressure, and strictly increasing on 0 < v < 1 unless the flow is identically zero at that
  pressure (all B_i^(d−1)(v) > 0 there), so NL⁻¹ is unique;
- the constraint is a simple bound δ ≥ 0 (no grid of monotonicity constraints), and q is linear
  in δ, so the equation-error first guess is a non-negative least-squares problem.

Every function below takes an ``ops`` namespace (:data:`pneuid.models.ops.NUMPY` or
:data:`~pneuid.models.ops.CASADI`) so the fit, the saved model and the controllers' CasADi
Functions evaluate the same formulas.
"""

from __future__ import annotations

from math import comb
from types import SimpleNamespace
from typing import Any

import numpy as np

from pneuid.models.ops import NUMPY


def bernstein(deg: int, x: Any) -> list[Any]:
    """Bernstein basis B_i^deg(x), i = 0..deg, as a list (x scalar, array or CasADi expression)."""
    if deg == 0:
        return [1.0 + 0.0 * x]
    y = 1.0 - x
    return [comb(deg, i) * x**i * y ** (deg - i) for i in range(deg + 1)]


def unit_interval(x: Any, lo: Any, hi: Any, ops: SimpleNamespace = NUMPY) -> Any:
    """(x − lo)/(hi − lo) clipped to [0, 1]."""
    return ops.fmin(ops.fmax((x - lo) / (hi - lo), 0.0), 1.0)


LAMINAR = 0.005
"""1 − P_down/P_up below which σ = √(1 − r) is continued by a C¹ polynomial (ISO 6358 laminar region)."""
VARIABLES = ("sqrt_ratio", "pressure")
"""The pressure variables of the polynomial (see the module docstring)."""


def soft_sqrt(x: Any, ops: SimpleNamespace = NUMPY) -> Any:
    """√x for x ≥ LAMINAR, x(3ε − x)/(2ε^1.5) below (C¹ at ε, zero at 0 with a finite slope), 0 for x ≤ 0."""
    e = LAMINAR
    x = ops.fmax(x, 0.0)
    return ops.where(x >= e, ops.sqrt(ops.fmax(x, e)), x * (3.0 * e - x) / (2.0 * e**1.5))


def pressure_feature(p: Any, supply: bool, variable: str, lo: Any, hi: Any, p_supply: Any, p_ambient: Any,
                     p_ref: Any, ops: SimpleNamespace = NUMPY) -> tuple[Any, Any]:
    """(φ, w): the flow factor and the normalised pressure variable of one valve at chamber pressure P.

    Parameters
    ----------
    p : scalar, array or CasADi expression
        Chamber pressure [Pa abs].
    supply : bool
        Supply valve (P_s → chamber) or exhaust valve (chamber → P_a).
    variable : str
        ``"sqrt_ratio"`` or ``"pressure"`` (see the module docstring).
    lo, hi : float
        Range of the variable (dimensionless σ, or Pa).
    p_supply, p_ambient, p_ref : float
        Supply and ambient pressure of the run, and the reference pressure of the coefficients [Pa].
    """
    if variable == "pressure":
        return 1.0 + 0.0 * p, unit_interval(p, lo, hi, ops)
    if variable != "sqrt_ratio":
        raise ValueError(f"unknown pressure variable {variable!r} (expected one of {VARIABLES})")
    if supply:
        up, down = p_supply + 0.0 * p, p
    else:
        up, down = ops.fmax(p, 1.0), p_ambient
    sigma = soft_sqrt(1.0 - down / up, ops)
    return up / p_ref, unit_interval(sigma, lo, hi, ops)


def tail_sums(b: list[Any]) -> list[Any]:
    """C_i = Σ_{j≥i} b_j for i = 1..len(b)−1 (the basis of the increments δ_i)."""
    out: list[Any] = []
    acc = 0.0 * b[0]
    for j in range(len(b) - 1, 0, -1):
        acc = acc + b[j]
        out.append(acc)
    return out[::-1]


def flow_from_increments(delta: Any, v: Any, w: Any, d: int, m: int) -> Any:
    """q = Σ_{i=1..d} Σ_k δ_ik · C_i(v) · B_k^m(w), δ flattened row-major (i = 1..d, k = 0..m).

    Parameters
    ----------
    delta : sequence of d·(m+1) values or expressions
        Increments δ_ik ≥ 0 [kg/s].
    v, w : scalar, array or CasADi expression
        Normalised command and pressure (see :func:`unit_interval`).
    """
    cv = tail_sums(bernstein(d, v))
    bw = bernstein(m, w)
    q = 0.0
    for i in range(d):
        for k in range(m + 1):
            q = q + delta[i * (m + 1) + k] * cv[i] * bw[k]
    return q


def increments_to_coefficients(delta: np.ndarray, d: int, m: int) -> np.ndarray:
    """Bernstein coefficients a (d+1, m+1) [kg/s] from the increments δ (d·(m+1),): a_0k = 0, a_ik = Σ_{j≤i} δ_jk."""
    dd = np.asarray(delta, dtype=float).reshape(d, m + 1)
    return np.vstack([np.zeros((1, m + 1)), np.cumsum(dd, axis=0)])


def coefficients_to_increments(a: np.ndarray) -> np.ndarray:
    """Inverse of :func:`increments_to_coefficients` (flattened row-major)."""
    a = np.asarray(a, dtype=float)
    return np.diff(a, axis=0).ravel()


def increment_columns(v: np.ndarray, w: np.ndarray, d: int, m: int) -> np.ndarray:
    """Design matrix X (N, d·(m+1)) with q = X @ δ (numpy; the equation-error regression)."""
    cv = tail_sums(bernstein(d, np.asarray(v, dtype=float)))
    bw = bernstein(m, np.asarray(w, dtype=float))
    cols = [cv[i] * bw[k] for i in range(d) for k in range(m + 1)]
    return np.stack(np.broadcast_arrays(*cols), axis=-1)


def command_coefficients(a: Any, w: Any, d: int, m: int) -> list[Any]:
    """Univariate Bernstein coefficients b_i(w) = Σ_k a_ik B_k^m(w) of q at one pressure, i = 0..d.

    ``a`` is indexable as ``a[i][k]`` (numeric array or nested lists of expressions).
    """
    bw = bernstein(m, w)
    out = []
    for i in range(d + 1):
        s = 0.0
        for k in range(m + 1):
            s = s + a[i][k] * bw[k]
        out.append(s)
    return out


def bernstein_eval(b: list[Any], v: Any) -> Any:
    """Σ_i b_i B_i^d(v) with d = len(b) − 1."""
    basis = bernstein(len(b) - 1, v)
    return sum((bi * Bi for bi, Bi in zip(b, basis)), 0.0 * v)


def bernstein_slope(b: list[Any], v: Any) -> Any:
    """d/dv Σ_i b_i B_i^d(v) = d Σ_i (b_(i+1) − b_i) B_i^(d−1)(v)."""
    d = len(b) - 1
    basis = bernstein(d - 1, v)
    return d * sum(((b[i + 1] - b[i]) * basis[i] for i in range(d)), 0.0 * v)


def invert_unit(b: list[Any], target: Any, ops: SimpleNamespace = NUMPY, bisections: int = 16,
                newton: int = 3) -> Any:
    """Solve Σ_i b_i B_i(v) = target for v ∈ [0, 1], b non-decreasing with b_0 = 0.

    A fixed number of bisection steps (the bracket shrinks to 2^−bisections) followed by Newton
    steps kept inside the final bracket: no data-dependent loop, so the same code unrolls into a
    CasADi graph. Monotonicity makes the root unique; the final Newton steps give the correct
    derivative dv/dtarget = 1/q'(v) for a controller or tuner that differentiates through NL⁻¹.
    The caller handles target ≤ 0 (parked) and target ≥ b_d (saturated); inside, v is clipped
    to [0, 1].
    """
    lo = 0.0 * target
    hi = lo + 1.0
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        below = bernstein_eval(b, mid) < target
        lo = ops.where(below, mid, lo)
        hi = ops.where(below, hi, mid)
    v = 0.5 * (lo + hi)
    # Floor on the slope only guards a flat start (b_1 = 0); the bracket bounds the step anyway.
    tiny = 1e-12 * ops.fmax(b[-1], 1e-300)
    for _ in range(newton):
        step = (bernstein_eval(b, v) - target) / ops.fmax(bernstein_slope(b, v), tiny)
        v = ops.fmin(ops.fmax(v - step, lo), hi)
    return v
