"""Frequency- and time-domain analysis of loops with an exact time delay.

Nothing here approximates a delay.  Continuous delays stay e^{−τs} (the objects evaluate the exact
function at s = jω); discrete delays are z^{−N}.

Objects
-------
:class:`QuasiPolynomial`
    Δ(s) = Σ_j p_j(s) e^{−θ_j s}: the characteristic functions of delay loops.
:class:`DelayTF`
    N(s)/D(s) with quasi-polynomial N and D: transfer functions with exact delays, with +, −, ×, ÷ and
    ``feedback``.  No factor is ever cancelled, so the denominator of a closed loop built from a
    realisation is that realisation's characteristic function.
:class:`FrequencyFunction`
    Any callable s ↦ H(s) (continuous) or z ↦ H(z) (discrete, ``dt`` = T_s), with the same algebra.
:class:`DelayLoop`
    u = C(r − y − M u), y = P e^{−τs}(u + d): controller C, plant P with input delay τ (d enters
    before the delay), dead-time compensator M (:mod:`pneuid.control.predictors`).  Gives L, y/r,
    y/d, u/r, u/d, S, the characteristic quasi-polynomial Δ, and a :class:`DiscreteDelayLoop` at a
    controller rate.

Functions
---------
:func:`frequency_response`, :func:`margins`, :func:`phase_crossover_bandwidth`, :func:`bandwidth`,
:func:`is_stable`, :func:`step_response` (exact delay-differential simulation) and
:func:`step_metrics`.

Conventions follow python-control: ``omega`` in rad/s, ``timepts`` in s, phase in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import control
import numpy as np
import scipy.optimize

from pneuid.control.blocks import Block, DiscreteSS, delay_line, discretize, series, ss_matrices
from pneuid.control.predictors import DelayCompensator, DiscreteCompensator, NoPredictor, delay_samples
from pneuid.errors import SolverError
from pneuid.margins import Margins

__all__ = [
    "QuasiPolynomial",
    "DelayTF",
    "compensator_correction",
    "FrequencyFunction",
    "as_frequency_function",
    "DelayLoop",
    "DiscreteDelayLoop",
    "FrequencyResponse",
    "frequency_response",
    "Margins",
    "margins",
    "phase_crossover_bandwidth",
    "bandwidth",
    "StabilityResult",
    "is_stable",
    "count_rhp_zeros",
    "TimeResponse",
    "step_response",
    "StepMetrics",
    "step_metrics",
]

_DELAY_TOL = 1e-12  # [s] two delays closer than this are the same delay


# ====================================================================== quasi-polynomials
def _poly(c: Any) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(c, dtype=float)).ravel()
    arr = np.trim_zeros(arr, "f")
    return arr if arr.size else np.zeros(1)


def _polyadd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(len(a), len(b))
    return _poly(np.pad(a, (n - len(a), 0)) + np.pad(b, (n - len(b), 0)))


@dataclass(frozen=True, eq=False)
class QuasiPolynomial:
    """Δ(s) = Σ_j p_j(s) e^{−θ_j s}.

    Parameters
    ----------
    terms : sequence of (float, array_like)
        (θ_j, p_j) pairs: delay θ_j [s] ≥ 0 and polynomial coefficients p_j, highest power first.
        Terms with the same delay are merged, zero terms dropped.
    """

    terms: tuple[tuple[float, np.ndarray], ...]

    def __post_init__(self) -> None:
        merged: list[tuple[float, np.ndarray]] = []
        for theta, coeffs in self.terms:
            theta = float(theta)
            if not math.isfinite(theta) or theta < 0.0:
                raise ValueError(f"delays must be finite and non-negative, got {theta!r}")
            c = _poly(coeffs)
            if not np.all(np.isfinite(c)):
                raise ValueError("quasi-polynomial coefficients must be finite")
            for i, (t, p) in enumerate(merged):
                if abs(t - theta) <= _DELAY_TOL:
                    merged[i] = (t, _polyadd(p, c))
                    break
            else:
                merged.append((theta, c))
        merged = [(t, p) for t, p in merged if np.any(p)]
        merged.sort(key=lambda tp: tp[0])
        object.__setattr__(self, "terms", tuple(merged) or ((0.0, np.zeros(1)),))

    @classmethod
    def poly(cls, coeffs: Any, delay: float = 0.0) -> QuasiPolynomial:
        """p(s) e^{−θs} for coefficients ``coeffs`` (highest power first) and delay θ [s]."""
        return cls(((delay, coeffs),))

    # -------------------------------------------------------------- algebra
    def _coerce(self, other: Any) -> QuasiPolynomial:
        if isinstance(other, QuasiPolynomial):
            return other
        if np.isscalar(other) and np.isreal(other):
            return QuasiPolynomial.poly([float(other)])
        raise TypeError(f"cannot combine a QuasiPolynomial with {type(other).__name__}")

    def __add__(self, other: Any) -> QuasiPolynomial:
        other = self._coerce(other)
        return QuasiPolynomial(self.terms + other.terms)

    __radd__ = __add__

    def __neg__(self) -> QuasiPolynomial:
        return QuasiPolynomial(tuple((t, -p) for t, p in self.terms))

    def __sub__(self, other: Any) -> QuasiPolynomial:
        return self + (-self._coerce(other))

    def __rsub__(self, other: Any) -> QuasiPolynomial:
        return self._coerce(other) - self

    def __mul__(self, other: Any) -> QuasiPolynomial:
        other = self._coerce(other)
        return QuasiPolynomial(
            tuple((t1 + t2, np.polymul(p1, p2)) for t1, p1 in self.terms for t2, p2 in other.terms)
        )

    __rmul__ = __mul__

    # -------------------------------------------------------------- evaluation
    def __call__(self, s: Any) -> np.ndarray:
        """Δ(s) at complex ``s`` (array)."""
        s = np.asarray(s, dtype=complex)
        out = np.zeros(s.shape, dtype=complex)
        for theta, p in self.terms:
            val = np.polyval(p, s)
            out = out + (val if theta == 0.0 else val * np.exp(-theta * s))
        return out

    def scale(self, s: Any) -> np.ndarray:
        """Σ_j Σ_k |p_jk| |s|^k: the size of the terms at ``s``, to judge whether Δ(s) is "zero"."""
        r = np.abs(np.asarray(s, dtype=complex))
        out = np.zeros(r.shape)
        for theta, p in self.terms:
            out = out + np.polyval(np.abs(p), r) * (1.0 if theta == 0.0 else np.exp(-theta * np.real(s)))
        return out

    @property
    def delays(self) -> tuple[float, ...]:
        """The distinct delays θ_j [s]."""
        return tuple(t for t, _ in self.terms)

    @property
    def is_zero(self) -> bool:
        """True for the zero function."""
        return len(self.terms) == 1 and not np.any(self.terms[0][1])

    @property
    def degree(self) -> int:
        """Largest polynomial degree over the terms (−1 for the zero function)."""
        return -1 if self.is_zero else max(len(p) - 1 for _, p in self.terms)

    @property
    def is_polynomial(self) -> bool:
        """True if there is no delayed term."""
        return all(t == 0.0 for t, _ in self.terms)

    def principal(self) -> np.ndarray:
        """Coefficients of the delay-free term (zero if there is none)."""
        for t, p in self.terms:
            if t == 0.0:
                return p
        return np.zeros(1)

    @property
    def is_retarded(self) -> bool:
        """True if the delay-free term has a degree larger than every delayed term (retarded type)."""
        n = len(self.principal()) - 1
        if not np.any(self.principal()):
            return False
        return all(len(p) - 1 < n for t, p in self.terms if t > 0.0)

    def root_radius(self) -> float:
        """Bound R: every zero of a retarded Δ in the closed right half-plane satisfies |s| < R.

        Fujiwara's bound applied with |e^{−θs}| ≤ 1 for Re s ≥ 0: with a_n the leading delay-free
        coefficient and A_k = Σ_j |p_jk| (k < n), |Δ(s)| ≥ |a_n||s|^n − Σ_k A_k|s|^k > 0 whenever
        |s| ≥ 2 max_k (A_k/|a_n|)^{1/(n−k)}.
        """
        if not self.is_retarded:
            raise ValueError("root_radius() needs a retarded quasi-polynomial (delay-free leading term)")
        lead = self.principal()
        n = len(lead) - 1
        if n == 0:
            return 0.0
        A = np.zeros(n)
        for _, p in self.terms:
            low = np.abs(p[::-1])  # lowest power first
            m = min(len(low), n)
            A[:m] += low[:m]
        an = abs(lead[0])
        with np.errstate(divide="ignore"):
            ratios = [(A[k] / an) ** (1.0 / (n - k)) for k in range(n) if A[k] > 0.0]
        return 2.0 * max(ratios, default=0.0)

    def taylor(self, order: int) -> np.ndarray:
        """Taylor coefficients c_0 … c_order of Δ about s = 0 (lowest power first), computed exactly."""
        out = np.zeros(order + 1)
        for theta, p in self.terms:
            low = p[::-1]
            e = np.array([(-theta) ** m / math.factorial(m) for m in range(order + 1)])
            for i, c in enumerate(low[: order + 1]):
                out[i:] += c * e[: order + 1 - i]
        return out

    def __repr__(self) -> str:
        parts = [f"({np.array2string(p, precision=4)})" + (f"·e^(-{t:g}s)" if t else "") for t, p in self.terms]
        return "QuasiPolynomial(" + " + ".join(parts) + ")"


# ====================================================================== DelayTF
def _tf_polys(sys: control.TransferFunction) -> tuple[np.ndarray, np.ndarray]:
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ValueError("only single-input single-output systems are supported")
    return _poly(np.squeeze(sys.num[0][0])), _poly(np.squeeze(sys.den[0][0]))


@dataclass(frozen=True, eq=False)
class DelayTF:
    """Continuous transfer function N(s)/D(s) with quasi-polynomial N and D (exact delays).

    Parameters
    ----------
    num : QuasiPolynomial
        Numerator N(s).
    den : QuasiPolynomial
        Denominator D(s).

    Notes
    -----
    Build from python-control with :meth:`from_tf` and :meth:`delay`; combine with ``+ - * /`` and
    :meth:`feedback`.  Products and sums never cancel common factors.
    """

    num: QuasiPolynomial
    den: QuasiPolynomial

    def __post_init__(self) -> None:
        if self.den.is_zero:
            raise ValueError("the denominator of a DelayTF cannot be zero")

    dt = None  # continuous

    @classmethod
    def from_tf(cls, sys: control.TransferFunction | Block) -> DelayTF:
        """A continuous python-control transfer function (or a controller block) as a DelayTF."""
        if isinstance(sys, Block):
            sys = sys.tf()
        if isinstance(sys, control.StateSpace):
            sys = control.ss2tf(sys)
        if not isinstance(sys, control.TransferFunction) or sys.isdtime(strict=True):
            raise ValueError("DelayTF.from_tf needs a continuous python-control system")
        num, den = _tf_polys(sys)
        return cls(QuasiPolynomial.poly(num), QuasiPolynomial.poly(den))

    @classmethod
    def delay(cls, tau: float) -> DelayTF:
        """The exact delay e^{−τs}, τ [s]."""
        return cls(QuasiPolynomial.poly([1.0], tau), QuasiPolynomial.poly([1.0]))

    @classmethod
    def constant(cls, value: float) -> DelayTF:
        """A static gain."""
        return cls(QuasiPolynomial.poly([float(value)]), QuasiPolynomial.poly([1.0]))

    @staticmethod
    def _coerce(other: Any) -> DelayTF:
        if isinstance(other, DelayTF):
            return other
        if isinstance(other, (control.TransferFunction, control.StateSpace, Block)):
            return DelayTF.from_tf(other)
        if np.isscalar(other) and np.isreal(other):
            return DelayTF.constant(float(other))
        raise TypeError(f"cannot combine a DelayTF with {type(other).__name__}")

    def __add__(self, other: Any) -> DelayTF:
        o = self._coerce(other)
        return DelayTF(self.num * o.den + o.num * self.den, self.den * o.den)

    __radd__ = __add__

    def __neg__(self) -> DelayTF:
        return DelayTF(-self.num, self.den)

    def __sub__(self, other: Any) -> DelayTF:
        return self + (-self._coerce(other))

    def __rsub__(self, other: Any) -> DelayTF:
        return self._coerce(other) - self

    def __mul__(self, other: Any) -> DelayTF:
        o = self._coerce(other)
        return DelayTF(self.num * o.num, self.den * o.den)

    __rmul__ = __mul__

    def __truediv__(self, other: Any) -> DelayTF:
        o = self._coerce(other)
        return DelayTF(self.num * o.den, self.den * o.num)

    def __rtruediv__(self, other: Any) -> DelayTF:
        return self._coerce(other) / self

    def feedback(self, other: Any = 1.0, sign: int = -1) -> DelayTF:
        """Closed loop self/(1 − sign·other·self), as ``control.feedback``."""
        o = self._coerce(other)
        return DelayTF(self.num * o.den, self.den * o.den - sign * self.num * o.num)

    def __call__(self, s: Any) -> np.ndarray:
        """H(s) at complex ``s`` (array)."""
        s = np.asarray(s, dtype=complex)
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.num(s) / self.den(s)

    def frequency_response(self, omega: Any) -> np.ndarray:
        """H(jω) for ``omega`` [rad/s]."""
        return self(1j * np.asarray(omega, dtype=float))

    def dcgain(self) -> float:
        """H(0), as the exact limit s → 0 (L'Hôpital on the Taylor series); ±inf for a pole at 0."""
        order = max(self.num.degree, self.den.degree, 0) + 4
        a = self.num.taylor(order)
        b = self.den.taylor(order)
        tol = 1e-12
        ka = next((i for i, c in enumerate(a) if abs(c) > tol * np.max(np.abs(a), initial=1.0)), None)
        kb = next((i for i, c in enumerate(b) if abs(c) > tol * np.max(np.abs(b), initial=1.0)), None)
        if ka is None:
            return 0.0
        if kb is None or kb > ka:
            return math.copysign(math.inf, a[ka] * (b[kb] if kb is not None else 1.0))
        if ka > kb:
            return 0.0
        return float(a[ka] / b[kb])

    def characteristic_frequencies(self) -> list[float]:
        """Magnitudes of the polynomial roots and 1/θ of the delays [rad/s] (for default grids)."""
        out: list[float] = []
        for q in (self.num, self.den):
            for theta, p in q.terms:
                if theta > 0.0:
                    out.append(1.0 / theta)
                if len(p) > 1:
                    r = np.abs(np.roots(p))
                    out.extend(float(x) for x in r[(r > 1e-12) & np.isfinite(r)])
        return out


# ====================================================================== FrequencyFunction
@dataclass(frozen=True, eq=False)
class FrequencyFunction:
    """A transfer function known only through its values: s ↦ H(s) or z ↦ H(z).

    Parameters
    ----------
    fn : callable
        Vectorised map of complex arrays: H(s) for a continuous function (``dt`` None), H(z) for a
        discrete one.
    dt : float or None
        Sampling period T_s [s] of a discrete function; None for continuous.
    omega_limits : (float, float), optional
        Frequency range [rad/s] worth scanning (used when a caller gives none).
    label : str
        Name for plots and reports.
    """

    fn: Callable[[np.ndarray], np.ndarray]
    dt: float | None = None
    omega_limits: tuple[float, float] | None = None
    label: str = ""

    def __post_init__(self) -> None:
        if self.dt is not None and (not math.isfinite(self.dt) or self.dt <= 0.0):
            raise ValueError(f"dt must be None (continuous) or a positive period, got {self.dt!r}")

    def __call__(self, x: Any) -> np.ndarray:
        return np.asarray(self.fn(np.asarray(x, dtype=complex)), dtype=complex)

    def at_omega(self, omega: Any) -> np.ndarray:
        """H(jω) (continuous) or H(e^{jωT_s}) (discrete) for ``omega`` [rad/s]."""
        w = np.asarray(omega, dtype=float)
        return self(1j * w if self.dt is None else np.exp(1j * w * self.dt))

    def dcgain(self) -> complex:
        """H(0) (continuous) or H(1) (discrete).

        Evaluated directly; where that fails (a pole–zero cancellation at DC, e.g. the integrators of
        C and P inside y/r) the limit is taken numerically along the real axis from the right,
        f(δ) for δ = 1e-6·scale and δ/2 with Richardson extrapolation (error O(δ²)); a value that
        doubles when δ halves is a pole and gives inf.
        """
        x0 = 0.0 if self.dt is None else 1.0
        with np.errstate(all="ignore"):
            try:
                v = complex(self(np.array([x0]))[0])
                if np.isfinite(v):
                    return v
            except np.linalg.LinAlgError:
                pass
            scale = 1.0 if self.dt is not None else (self.omega_limits[0] if self.omega_limits else 1.0)
            d = 1e-6 * scale
            f1, f2 = (complex(self(np.array([x0 + h]))[0]) for h in (d, d / 2))
        if abs(f2) > 1.8 * abs(f1) and abs(f2) > 1e3:
            return complex(math.inf)
        return 2.0 * f2 - f1

    def _binary(self, other: Any, op: Callable[[Any, Any], Any], reflect: bool = False) -> FrequencyFunction:
        o = as_frequency_function(other, dt=self.dt) if not (np.isscalar(other) and np.isreal(other)) else other
        if isinstance(o, FrequencyFunction):
            if (o.dt is None) != (self.dt is None) or (o.dt and not math.isclose(o.dt, self.dt or 0.0)):
                raise ValueError("cannot combine continuous and discrete (or differently sampled) functions")

            def fn(x: np.ndarray) -> np.ndarray:
                a, b = self(x), o(x)
                return op(b, a) if reflect else op(a, b)

            lim = self.omega_limits or o.omega_limits
        else:
            c = float(o)

            def fn(x: np.ndarray) -> np.ndarray:
                return op(c, self(x)) if reflect else op(self(x), c)

            lim = self.omega_limits
        return FrequencyFunction(fn, self.dt, lim)

    def __add__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.add)

    def __radd__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.add, reflect=True)

    def __sub__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.subtract)

    def __rsub__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.subtract, reflect=True)

    def __mul__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.multiply)

    def __rmul__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.multiply, reflect=True)

    def __truediv__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.divide)

    def __rtruediv__(self, other: Any) -> FrequencyFunction:
        return self._binary(other, np.divide, reflect=True)

    def __neg__(self) -> FrequencyFunction:
        return FrequencyFunction(lambda x: -self(x), self.dt, self.omega_limits, self.label)

    def feedback(self, other: Any = 1.0, sign: int = -1) -> FrequencyFunction:
        """Closed loop self/(1 − sign·other·self)."""
        o = as_frequency_function(other, dt=self.dt)
        return FrequencyFunction(lambda x: self(x) / (1.0 - sign * o(x) * self(x)), self.dt, self.omega_limits)

    @classmethod
    def z_delay(cls, n: int, dt: float) -> FrequencyFunction:
        """Discrete delay z^{−n} at sampling period ``dt`` [s]."""
        if int(n) != n or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        return cls(lambda z: z ** (-int(n)), float(dt))

    @classmethod
    def delay(cls, tau: float) -> FrequencyFunction:
        """Continuous delay e^{−τs}, τ [s]."""
        tau = float(tau)
        return cls(lambda s: np.exp(-tau * s), None, (0.01 / tau, 100.0 / tau) if tau > 0 else None)


def _limits_from(freqs: Sequence[float], dt: float | None) -> tuple[float, float] | None:
    f = [x for x in freqs if x > 0.0 and math.isfinite(x)]
    if not f:
        return None
    lo = 10.0 ** math.floor(math.log10(min(f) / 100.0))
    hi = 10.0 ** math.ceil(math.log10(max(f) * 100.0))
    if dt is not None:
        hi = math.pi / dt
        lo = min(lo, hi / 1e3)
    return lo, hi


def as_frequency_function(sys: Any, dt: float | None = None) -> FrequencyFunction:
    """Wrap ``sys`` as a :class:`FrequencyFunction`.

    Accepts a :class:`FrequencyFunction`, :class:`DelayTF`, python-control ``TransferFunction`` or
    ``StateSpace`` (continuous or discrete), :class:`~pneuid.control.blocks.DiscreteSS`,
    :class:`~pneuid.control.blocks.Block`, a compensator (continuous correction or discrete
    :class:`~pneuid.control.predictors.DiscreteCompensator`), or a number (with ``dt`` for its time base).
    """
    if isinstance(sys, FrequencyFunction):
        return sys
    if isinstance(sys, DelayTF):
        return FrequencyFunction(sys, None, _limits_from(sys.characteristic_frequencies(), None))
    if isinstance(sys, (Block, DelayCompensator)):
        return as_frequency_function(DelayTF.from_tf(sys) if isinstance(sys, Block) else compensator_correction(sys))
    if isinstance(sys, control.StateSpace):
        sys = control.ss2tf(sys)
    if isinstance(sys, control.TransferFunction):
        num, den = _tf_polys(sys)
        if sys.dt is True:
            raise ValueError("a discrete system with unspecified dt (True) has no frequency axis")
        sdt = float(sys.dt) if sys.isdtime(strict=True) else None
        roots = np.concatenate([np.roots(num), np.roots(den)])
        if sdt is None:
            freqs = [abs(x) for x in roots]
        else:  # the continuous frequency a discrete root stands for
            freqs = [abs(np.log(complex(x))) / sdt for x in roots if x != 0]
        return FrequencyFunction(
            lambda x: np.polyval(num, x) / np.polyval(den, x), sdt, _limits_from(freqs, sdt) or _default_range(sdt)
        )
    if isinstance(sys, (DiscreteSS, DiscreteCompensator)):
        return FrequencyFunction(sys, sys.ts, _default_range(sys.ts))
    if np.isscalar(sys) and np.isreal(sys):
        c = float(sys)
        return FrequencyFunction(lambda x: np.full(np.shape(x), c, dtype=complex), dt)
    raise TypeError(f"cannot evaluate a {type(sys).__name__} as a frequency function")


def _default_range(dt: float | None) -> tuple[float, float]:
    return (1e-2, 1e4) if dt is None else (math.pi / dt / 1e5, math.pi / dt)


# ====================================================================== loops
def compensator_correction(comp: DelayCompensator) -> DelayTF:
    """The correction M(s) = F(s) Σ_j g_j e^{−θ_j s} of a dead-time compensator, with its exact delays."""
    tf = comp.continuous_filter()
    F = tf.filter_tf()
    num = np.atleast_1d(np.squeeze(F.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(F.den[0][0])).astype(float)
    terms = [(theta, g * num) for theta, g in tf.taps]
    return DelayTF(QuasiPolynomial(terms or [(0.0, [0.0])]), QuasiPolynomial([(0.0, den)]))


def _compensator_parts(comp: DelayCompensator) -> tuple[QuasiPolynomial, QuasiPolynomial]:
    M = compensator_correction(comp)
    if not M.den.is_polynomial:
        raise ValueError("the compensator's filter denominator must be delay-free")
    return M.num, M.den


@dataclass(frozen=True, eq=False)
class DelayLoop:
    """Delay loop u = C(r − y − M u), y = P e^{−τs}(u + d).

    Parameters
    ----------
    C : Block or control.TransferFunction
        Feedback controller C(s), continuous.
    P : control.TransferFunction
        Delay-free plant P(s), continuous and strictly proper.
    tau : float
        Plant input delay τ [s]; the input disturbance d enters before it.
    compensator : DelayCompensator
        Dead-time compensator with correction M(s) (default: none).

    Notes
    -----
    With C = n_C/d_C, P = n_P/d_P and M = n_M/d_M (n_M a quasi-polynomial), the closed-loop maps share
    the characteristic quasi-polynomial of the realisation

        Δ = d_C d_P d_M + n_C n_P d_M e^{−τs} + n_C d_P n_M,

    and y/r = n_C n_P d_M e^{−τs}/Δ, y/d = n_P e^{−τs}(d_C d_M + n_C n_M)/Δ, u/r = n_C d_P d_M/Δ,
    u/d = −n_C n_P d_M e^{−τs}/Δ, S = 1/(1 + L) = d_C d_P d_M/Δ.  For P = 1/s, C = k_p + k_i/s and the
    modified Smith predictor these are docs/design.md §7's closed forms.
    """

    C: Block | control.TransferFunction
    P: control.TransferFunction
    tau: float
    compensator: DelayCompensator = field(default_factory=NoPredictor)

    def __post_init__(self) -> None:
        tau = float(self.tau)
        if not math.isfinite(tau) or tau < 0.0:
            raise ValueError(f"tau must be a non-negative delay in seconds, got {self.tau!r}")
        object.__setattr__(self, "tau", tau)
        if not isinstance(self.compensator, DelayCompensator):
            raise ValueError("compensator must be a DelayCompensator")
        nP, dP = self._plant
        if len(nP) >= len(dP):
            raise ValueError("the plant P must be strictly proper")
        self._controller  # validates C

    # -------------------------------------------------------------- parts
    @cached_property
    def _controller(self) -> tuple[np.ndarray, np.ndarray]:
        sys = self.C.tf() if isinstance(self.C, Block) else self.C
        if not isinstance(sys, control.TransferFunction) or sys.isdtime(strict=True):
            raise ValueError("C must be a Block or a continuous python-control TransferFunction")
        num, den = _tf_polys(sys)
        if len(num) > len(den):
            raise ValueError("the controller C must be proper")
        return num, den

    @cached_property
    def _plant(self) -> tuple[np.ndarray, np.ndarray]:
        if not isinstance(self.P, control.TransferFunction) or self.P.isdtime(strict=True):
            raise ValueError("P must be a continuous python-control TransferFunction")
        return _tf_polys(self.P)

    @cached_property
    def _parts(self) -> dict[str, QuasiPolynomial]:
        nC, dC = (QuasiPolynomial.poly(p) for p in self._controller)
        nP, dP = (QuasiPolynomial.poly(p) for p in self._plant)
        nM, dM = _compensator_parts(self.compensator)
        e = QuasiPolynomial.poly([1.0], self.tau)
        return {"nC": nC, "dC": dC, "nP": nP, "dP": dP, "nM": nM, "dM": dM, "e": e}

    @cached_property
    def characteristic(self) -> QuasiPolynomial:
        """Δ(s) = d_C d_P d_M + n_C n_P d_M e^{−τs} + n_C d_P n_M."""
        p = self._parts
        return p["dC"] * p["dP"] * p["dM"] + p["nC"] * p["nP"] * p["dM"] * p["e"] + p["nC"] * p["dP"] * p["nM"]

    def _over_delta(self, num: QuasiPolynomial) -> DelayTF:
        return DelayTF(num, self.characteristic)

    def loop_gain(self) -> DelayTF:
        """L(s) = C(s)(P(s)e^{−τs} + M(s))."""
        p = self._parts
        return DelayTF(
            p["nC"] * (p["nP"] * p["dM"] * p["e"] + p["dP"] * p["nM"]), p["dC"] * p["dP"] * p["dM"]
        )

    def y_r(self) -> DelayTF:
        """Reference to output y/r."""
        p = self._parts
        return self._over_delta(p["nC"] * p["nP"] * p["dM"] * p["e"])

    def y_d(self) -> DelayTF:
        """Input disturbance (before the delay) to output y/d."""
        p = self._parts
        return self._over_delta(p["nP"] * p["e"] * (p["dC"] * p["dM"] + p["nC"] * p["nM"]))

    def u_r(self) -> DelayTF:
        """Reference to controller output u/r."""
        p = self._parts
        return self._over_delta(p["nC"] * p["dP"] * p["dM"])

    def u_d(self) -> DelayTF:
        """Input disturbance to controller output u/d."""
        p = self._parts
        return self._over_delta(-(p["nC"] * p["nP"] * p["dM"] * p["e"]))

    def sensitivity(self) -> DelayTF:
        """S = 1/(1 + L)."""
        p = self._parts
        return self._over_delta(p["dC"] * p["dP"] * p["dM"])

    def maps(self) -> dict[str, DelayTF]:
        """All input–output maps: ``{"y/r", "y/d", "u/r", "u/d"}``."""
        return {"y/r": self.y_r(), "y/d": self.y_d(), "u/r": self.u_r(), "u/d": self.u_d()}

    def rational_axis_poles(self) -> list[complex]:
        """Roots of d_C d_P d_M on the imaginary axis (the Nyquist contour is indented around them)."""
        p = self._parts
        den = (p["dC"] * p["dP"] * p["dM"]).principal()
        if len(den) < 2:
            return []
        roots = np.roots(den)
        scale = max(1.0, float(np.max(np.abs(roots))))
        axis = [complex(0.0, float(np.imag(r))) for r in roots if abs(np.real(r)) <= 1e-9 * scale]
        uniq: list[complex] = []
        for r in axis:
            if all(abs(r - q) > 1e-9 * scale for q in uniq):
                uniq.append(r)
        return sorted(uniq, key=lambda z: z.imag)

    # -------------------------------------------------------------- realisation for simulation
    def realisation(self) -> dict[str, Any]:
        """State-space pieces of the loop for :func:`step_response`.

        Returns a dict with continuous (A, B, C, D) of C and P, and the compensator's
        :class:`~pneuid.control.predictors.TappedFilter`.
        """
        sysC = self.C.tf() if isinstance(self.C, Block) else self.C
        return {"C": ss_matrices(sysC), "P": ss_matrices(self.P), "M": self.compensator.continuous_filter()}

    # -------------------------------------------------------------- discrete
    def discrete(self, ts: float, method: str | None = None) -> DiscreteDelayLoop:
        """The same loop with a discrete controller and compensator at sampling period ``ts`` [s].

        The plant is its exact ZOH equivalent with the delay as N = τ/T_s samples (exact when
        the controller output is held); C is discretised with its block's default method (or
        ``method``; a plain transfer function defaults to ZOH); the compensator by its own
        :meth:`~pneuid.control.predictors.DelayCompensator.discrete`.
        """
        Cd = self.C.discrete(ts, method) if isinstance(self.C, Block) else discretize(self.C, ts, method or "zoh")
        Pd = discretize(self.P, ts, "zoh")
        return DiscreteDelayLoop(Cd, Pd, delay_samples(self.tau, ts, "tau"), self.compensator.discrete(ts))


@dataclass(frozen=True, eq=False)
class DiscreteDelayLoop:
    """Sampled loop u[k] = C_d(r[k] − y[k] − w[k]), y = P_d z^{−N}(u + d), w = M_d u.

    Parameters
    ----------
    C : DiscreteSS
        Discrete controller C_d.
    P : DiscreteSS
        Delay-free discrete plant P_d (strictly proper), e.g. the ZOH equivalent of P.
    n_delay : int
        Plant input delay N [samples]; d enters before it.
    compensator : DiscreteCompensator
        Discrete dead-time compensator (correction w[k] from its state).
    """

    C: DiscreteSS
    P: DiscreteSS
    n_delay: int
    compensator: DiscreteCompensator

    def __post_init__(self) -> None:
        ts = self.C.ts
        for name, part in (("P", self.P), ("compensator", self.compensator)):
            if not math.isclose(part.ts, ts, rel_tol=1e-12):
                raise ValueError(f"{name} is sampled at {part.ts} s, the controller at {ts} s")
        if not self.P.strictly_proper:
            raise ValueError("the discrete plant must be strictly proper")
        if int(self.n_delay) != self.n_delay or self.n_delay < 0:
            raise ValueError("n_delay must be a non-negative integer")
        object.__setattr__(self, "n_delay", int(self.n_delay))

    @property
    def ts(self) -> float:
        """Sampling period T_s [s]."""
        return self.C.ts

    @cached_property
    def plant(self) -> DiscreteSS:
        """P_d z^{−N} as one system (delay line, then P_d)."""
        return series(delay_line(self.n_delay, self.ts), self.P)

    @cached_property
    def closed_loop(self) -> DiscreteSS:
        """Closed loop with inputs (r, d) and outputs (y, u, w); states (x_C, x_P, x_M)."""
        c, p, m = self.C, self.plant, self.compensator.ss()
        nc, npl, nm = c.n_states, p.n_states, m.n_states
        Dc = c.D[0, 0]
        Ac, Bc, Cc = c.A, c.B, c.C
        Ap, Bp, Cp = p.A, p.B, p.C
        Am, Bm, Cm = m.A, m.B, m.C
        A = np.block(
            [
                [Ac, -Bc @ Cp, -Bc @ Cm],
                [Bp @ Cc, Ap - Dc * Bp @ Cp, -Dc * Bp @ Cm],
                [Bm @ Cc, -Dc * Bm @ Cp, Am - Dc * Bm @ Cm],
            ]
        )
        B = np.block([[Bc, np.zeros((nc, 1))], [Dc * Bp, Bp], [Dc * Bm, np.zeros((nm, 1))]])
        C = np.block(
            [
                [np.zeros((1, nc)), Cp, np.zeros((1, nm))],
                [Cc, -Dc * Cp, -Dc * Cm],
                [np.zeros((1, nc)), np.zeros((1, npl)), Cm],
            ]
        )
        D = np.array([[0.0, 0.0], [Dc, 0.0], [0.0, 0.0]])
        return DiscreteSS(A, B, C, D, self.ts)

    def loop_gain(self) -> FrequencyFunction:
        """L(z) = C_d(z)(P_d(z) z^{−N} + M_d(z))."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay
        return FrequencyFunction(lambda z: C(z) * (P(z) * z ** (-N) + M(z)), self.ts, _default_range(self.ts))

    def loop_gain_tf(self) -> control.TransferFunction:
        """L(z) as a python-control transfer function (for cross-checks)."""
        zN = control.tf([1.0], [1.0] + [0.0] * self.n_delay, self.ts)
        return self.C.tf() * (self.P.tf() * zN + self.compensator.ss().tf())

    def y_r(self) -> FrequencyFunction:
        """y/r = C P z^{−N} / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz = C(z), P(z) * z ** (-N)
            return c * pz / (1.0 + c * (pz + M(z)))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def y_d(self) -> FrequencyFunction:
        """y/d = P z^{−N}(1 + C M) / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz, mz = C(z), P(z) * z ** (-N), M(z)
            return pz * (1.0 + c * mz) / (1.0 + c * (pz + mz))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def u_r(self) -> FrequencyFunction:
        """u/r = C / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay
        return FrequencyFunction(
            lambda z: C(z) / (1.0 + C(z) * (P(z) * z ** (-N) + M(z))), self.ts, _default_range(self.ts)
        )

    def u_d(self) -> FrequencyFunction:
        """u/d = −C P z^{−N} / (1 + L)."""
        C, P, M, N = self.C, self.P, self.compensator, self.n_delay

        def fn(z: np.ndarray) -> np.ndarray:
            c, pz = C(z), P(z) * z ** (-N)
            return -c * pz / (1.0 + c * (pz + M(z)))

        return FrequencyFunction(fn, self.ts, _default_range(self.ts))

    def step_response(self, timepts: float, input: str = "r", amplitude: float = 1.0) -> TimeResponse:
        """Response to a step of ``input`` ("r" or "d") at t = 0 up to the final time ``timepts`` [s], at the controller rate."""
        n = int(round(float(timepts) / self.ts)) + 1
        cols = {"r": 0, "d": 1}
        if input not in cols:
            raise ValueError("input must be 'r' or 'd'")
        uin = np.zeros((n, 2))
        uin[:, cols[input]] = amplitude
        out = self.closed_loop.simulate(uin)
        t = np.arange(n) * self.ts
        return TimeResponse(t, out[:, 0], out[:, 1], input, f"discrete loop at ts = {self.ts:g} s", self.ts)


# ====================================================================== frequency response
@dataclass(frozen=True, eq=False)
class FrequencyResponse:
    """Frequency response on a grid.

    Attributes
    ----------
    omega : numpy.ndarray
        Frequencies ω [rad/s].
    response : numpy.ndarray
        Complex response H(jω) or H(e^{jωT_s}).
    magnitude : numpy.ndarray
        |H| [-].
    phase_deg : numpy.ndarray
        Phase [deg], unwrapped along ``omega`` from the principal value at ``omega[0]``.
    """

    omega: np.ndarray
    response: np.ndarray
    magnitude: np.ndarray
    phase_deg: np.ndarray

    @property
    def magnitude_db(self) -> np.ndarray:
        """20 log10 |H| [dB]."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(self.magnitude)

    @property
    def frequency_hz(self) -> np.ndarray:
        """ω/2π [Hz]."""
        return self.omega / (2.0 * math.pi)


def frequency_response(sys: Any, omega: Any) -> FrequencyResponse:
    """Frequency response of ``sys`` at ``omega`` [rad/s] with the exact delay.

    Parameters
    ----------
    sys : DelayTF, FrequencyFunction, control.LTI, DiscreteSS, Block, ...
        Anything :func:`as_frequency_function` accepts.
    omega : array_like
        Increasing frequencies [rad/s]; they must be dense enough that the phase changes by less than
        180° between neighbours, or the unwrapping is wrong.
    """
    H = as_frequency_function(sys)
    w = np.asarray(omega, dtype=float).ravel()
    if w.size and (np.any(w < 0) or np.any(np.diff(w) <= 0)):
        raise ValueError("omega must be non-negative and strictly increasing")
    r = H.at_omega(w)
    return FrequencyResponse(w, r, np.abs(r), np.degrees(np.unwrap(np.angle(r))))


def _scan(
    H: FrequencyFunction,
    omega_limits: tuple[float, float] | None,
    n_per_decade: int = 100,
    max_phase_step: float = 0.15,
    max_log_step: float = 0.06,
    max_points: int = 400_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense log grid, refined until neighbours differ by < ``max_phase_step`` rad and < ``max_log_step`` in ln|H|."""
    lo, hi = omega_limits or H.omega_limits or _default_range(H.dt)
    if H.dt is not None:
        hi = min(hi, math.pi / H.dt)
    if not 0.0 < lo < hi:
        raise ValueError(f"omega_limits must satisfy 0 < low < high, got {(lo, hi)}")
    n = max(16, int(math.ceil(n_per_decade * math.log10(hi / lo))) + 1)
    w = np.logspace(math.log10(lo), math.log10(hi), n)
    r = H.at_omega(w)
    for _ in range(30):
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = r[1:] / r[:-1]
            bad = (np.abs(np.angle(ratio)) > max_phase_step) | (np.abs(np.log(np.abs(ratio))) > max_log_step)
        bad |= ~np.isfinite(ratio)
        bad &= w[1:] / w[:-1] > 1.0 + 1e-9
        if not bad.any() or len(w) > max_points:
            break
        wm = np.sqrt(w[:-1][bad] * w[1:][bad])
        rm = H.at_omega(wm)
        order = np.argsort(np.concatenate([w, wm]), kind="stable")
        w = np.concatenate([w, wm])[order]
        r = np.concatenate([r, rm])[order]
    return w, r


# ====================================================================== margins
# Margins (one type for the design and the measured loop, docs/design.md §8) is pneuid.margins.Margins.


def _finite_or_none(x: float | None) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _loop_function(loop: Any) -> FrequencyFunction:
    if isinstance(loop, (DelayLoop, DiscreteDelayLoop)):
        return as_frequency_function(loop.loop_gain())
    return as_frequency_function(loop)


def margins(
    loop: Any, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> Margins:
    """Gain, phase and stability margins of a loop gain, with the exact delay.

    Every crossing is located on a dense logarithmic grid (refined where the response changes quickly),
    then refined with ``scipy.optimize.brentq`` on the exact function: phase crossovers as zeros of
    Im L/|L| where Re L < 0, gain crossovers as zeros of ln|L|.  The reported margins follow the one
    definition of docs/design.md §8 (:meth:`pneuid.margins.Margins.from_crossings`, shared with the
    measured loop): PM the smallest in magnitude, GM the gain-increase margin above that gain
    crossover; all crossings are kept in the ``all_*`` fields.

    Parameters
    ----------
    loop : DelayLoop, DiscreteDelayLoop, DelayTF, FrequencyFunction, control.LTI, ...
        Loop gain L (a loop object gives its :meth:`loop_gain`).  Discrete loops are scanned up to
        the Nyquist frequency π/T_s.
    omega_limits : (float, float), optional
        Range [rad/s] to search (default: from the system's poles, zeros and delays).
    n_per_decade : int
        Initial grid density.
    """
    H = _loop_function(loop)
    w, r = _scan(H, omega_limits, n_per_decade)

    def at(x: float) -> complex:
        return complex(H.at_omega(np.array([x]))[0])

    def im_over_abs(x: float) -> float:
        c = at(x)
        return c.imag / abs(c)

    def log_abs(x: float) -> float:
        return math.log(abs(at(x)))

    # phase crossovers: Im L / |L| = 0 with Re L < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.imag(r) / np.abs(r)
    wpc: list[float] = []
    for i in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) <= 0)[0]:
        if not (np.isfinite(g[i]) and np.isfinite(g[i + 1])):
            continue
        if g[i] == 0.0:
            x = w[i]
        elif g[i + 1] == 0.0:
            continue
        else:
            x = scipy.optimize.brentq(im_over_abs, w[i], w[i + 1], xtol=1e-14, rtol=1e-13)
        if at(x).real < 0.0:
            wpc.append(float(x))
    wpc_arr = np.unique(np.array(wpc))
    gms = np.array([1.0 / abs(at(x)) for x in wpc_arr])

    with np.errstate(divide="ignore"):
        lm = np.log(np.abs(r))
    wgc: list[float] = []
    for i in np.nonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) <= 0)[0]:
        if not (np.isfinite(lm[i]) and np.isfinite(lm[i + 1])) or lm[i + 1] == 0.0:
            continue
        x = w[i] if lm[i] == 0.0 else scipy.optimize.brentq(log_abs, w[i], w[i + 1], xtol=1e-14, rtol=1e-13)
        wgc.append(float(x))
    wgc_arr = np.unique(np.array(wgc))
    pms = np.array([np.remainder(math.degrees(np.angle(at(x))), 360.0) - 180.0 for x in wgc_arr])

    dist = np.abs(1.0 + r)
    k = int(np.argmin(dist))
    a, b = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    if b > a:
        res = scipy.optimize.minimize_scalar(lambda v: abs(1.0 + at(v)), bounds=(a, b), method="bounded")
        wms, sm = (float(res.x), float(res.fun)) if res.fun < dist[k] else (float(w[k]), float(dist[k]))
    else:
        wms, sm = float(w[k]), float(dist[k])

    gms_db = [20.0 * math.log10(g) if g > 0 and math.isfinite(g) else math.inf for g in gms]  # as before, to the bit
    return Margins.from_crossings(wpc_arr / (2.0 * math.pi), gms_db, wgc_arr / (2.0 * math.pi), pms, stability_margin=sm,
                                  stability_margin_hz=wms / (2.0 * math.pi), source="design",
                                  omega_limits=(float(w[0]), float(w[-1])))


# ====================================================================== bandwidths
def _dcgain(sys: Any, H: FrequencyFunction) -> float:
    if isinstance(sys, DelayTF):
        return sys.dcgain()
    if isinstance(sys, (control.TransferFunction, control.StateSpace)):
        return float(np.real(control.dcgain(sys)))
    if isinstance(sys, DiscreteSS):
        return sys.dcgain()
    return float(np.real(H.dcgain()))


def phase_crossover_bandwidth(
    sys: Any, phase_deg: float = -90.0, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> float:
    """First frequency [rad/s] where the unwrapped phase of ``sys`` crosses ``phase_deg`` (the −90° bandwidth).

    The phase is unwrapped along a refined grid starting from the principal value at the lowest
    frequency, then the crossing is refined with brentq.  Returns nan if the phase does not cross
    within the range.
    """
    H = as_frequency_function(sys)
    w, r = _scan(H, omega_limits, n_per_decade)
    ph = np.unwrap(np.angle(r)) - math.radians(phase_deg)
    idx = np.nonzero(np.sign(ph[:-1]) * np.sign(ph[1:]) <= 0)[0]
    if not idx.size:
        return math.nan
    i = int(idx[0])
    if ph[i] == 0.0:
        return float(w[i])
    base, r0 = ph[i], r[i]

    def f(v: float) -> float:
        return float(base + np.angle(H.at_omega(np.array([v]))[0] / r0))

    return float(scipy.optimize.brentq(f, w[i], w[i + 1], xtol=1e-14, rtol=1e-13))


def bandwidth(
    sys: Any, dbdrop: float = -3.0, omega_limits: tuple[float, float] | None = None, n_per_decade: int = 100
) -> float:
    """First frequency [rad/s] where |H| falls ``dbdrop`` dB below the DC gain |H(0)| (the −3 dB bandwidth).

    Works for continuous systems with exact delays and for discrete systems (scanned up to π/T_s).
    Returns nan if the gain never drops that far within the range.

    Raises
    ------
    ValueError
        If the DC gain is zero or infinite.
    """
    if dbdrop >= 0.0:
        raise ValueError("dbdrop must be negative")
    H = as_frequency_function(sys)
    dc = abs(_dcgain(sys, H))
    if not math.isfinite(dc) or dc == 0.0:
        raise ValueError(f"bandwidth needs a finite non-zero DC gain, got {dc}")
    w, r = _scan(H, omega_limits, n_per_decade)
    with np.errstate(divide="ignore"):
        f = 20.0 * np.log10(np.abs(r) / dc) - dbdrop
    below = np.nonzero(f < 0.0)[0]
    if not below.size:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(w[0])
    return float(
        scipy.optimize.brentq(
            lambda v: 20.0 * math.log10(abs(H.at_omega(np.array([v]))[0]) / dc) - dbdrop, w[i - 1], w[i], xtol=1e-14, rtol=1e-13
        )
    )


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
    terms = []
    for theta, p in q.terms:
        dp = p[:-1] * np.arange(len(p) - 1, 0, -1, dtype=float)
        terms.append((theta, _polyadd(_poly(dp), -theta * p)))
    return QuasiPolynomial(tuple(terms))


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


# ====================================================================== time responses
@dataclass(frozen=True, eq=False)
class TimeResponse:
    """Response of a loop to a step.

    Attributes
    ----------
    time : numpy.ndarray
        Time points t [s].
    y : numpy.ndarray
        Plant output y(t).
    u : numpy.ndarray
        Controller output u(t) (right limits at steps).
    input : str
        Which input stepped: "r" (reference) or "d" (input disturbance).
    method : str
        How the response was computed.
    h : float
        Integration or sampling step [s].
    diverged : bool
        True if the simulation stopped early because |y| exceeded its limit (remaining samples nan).
    """

    time: np.ndarray
    y: np.ndarray
    u: np.ndarray
    input: str
    method: str
    h: float
    diverged: bool = False


def step_response(
    loop: DelayLoop,
    timepts: float | Sequence[float] | np.ndarray,
    input: str = "r",
    amplitude: float = 1.0,
    h: float | None = None,
    steps_per_delay: int = 40,
    limit: float = 1e8,
) -> TimeResponse:
    """Step response of a continuous delay loop by exact-delay simulation of its delay-differential equations.

    Method: the loop's state X = (x_C, x_P, x_M) obeys the retarded DDE

        Ẋ = A_0 X + B_r r(t) + Σ_θ G_θ [K_u X(t − θ) + D_C r(t − θ)] + B_d d(t − τ),

    with u = K_u X + D_C r.  It is integrated with classical RK4 at a fixed step h that divides every
    delay (default h = τ/``steps_per_delay``), so delayed samples and the times where the steps
    propagate through the delays (t = 0, τ, 2τ, …) fall on grid points.  Delayed values at the RK4
    half steps come from cubic Hermite interpolation of the stored history using the one-sided
    derivatives at the interval ends; each step therefore integrates a smooth piece and the global
    error is O(h⁴).  On the Sec. III Smith loop (closed form y(t) = y_0(t − τ), checked by the tests)
    the largest error on a unit step is 1.0e-5 at τ/h = 10, 5.8e-7 at τ/h = 20 and 3.5e-8 at
    τ/h = 40.  Output at requested ``timepts`` between grid points uses the same Hermite
    interpolation.

    Parameters
    ----------
    loop : DelayLoop
        The loop.
    timepts : float or array_like
        A final time [s] (the response is returned on the integration grid 0, h, 2h, …), or
        increasing time points [s] at which to return it (as python-control's ``timepts``).
    input : {"r", "d"}
        Step the reference r or the input disturbance d (before the delay) at t = 0.
    amplitude : float
        Step height.
    h : float, optional
        Integration step [s]; must divide every delay.
    steps_per_delay : int
        Default h = τ / steps_per_delay (used when ``h`` is None and the loop has a delay).
    limit : float
        Stop (``diverged``) once |X| exceeds this.
    """
    if input not in ("r", "d"):
        raise ValueError("input must be 'r' or 'd'")
    pts = None if np.ndim(timepts) == 0 else np.asarray(timepts, dtype=float).ravel()
    if pts is not None and (not pts.size or pts[0] < 0.0 or np.any(np.diff(pts) < 0.0)):
        raise ValueError("timepts must be non-negative and increasing")
    t_end = float(timepts) if pts is None else float(pts[-1])
    if not math.isfinite(t_end) or t_end <= 0.0:
        raise ValueError("the final time must be positive")
    parts = loop.realisation()
    Ac, Bc, Cc, Dc_ = parts["C"]
    Ap, Bp, Cp, Dp = parts["P"]
    filt = parts["M"]
    Am, Bm, Cm = filt.A, filt.B, filt.C
    if np.any(Dp):
        raise ValueError("the plant must be strictly proper")
    Dc = float(Dc_[0, 0])
    nc, npl, nm = Ac.shape[0], Ap.shape[0], Am.shape[0]
    n = nc + npl + nm
    ic, ip, im = slice(0, nc), slice(nc, nc + npl), slice(nc + npl, n)
    # e = r - Cp xp - Cm xm ; u = Cc xc + Dc e = Ku X + Dc r
    Ku = np.zeros(n)
    Ku[ic] = Cc[0]
    Ku[ip] = -Dc * Cp[0]
    Ku[im] = -Dc * Cm[0]
    A0 = np.zeros((n, n))
    A0[ic, ic] = Ac
    A0[ic, ip] = -Bc @ Cp
    A0[ic, im] = -Bc @ Cm
    A0[ip, ip] = Ap
    A0[im, im] = Am
    Br = np.zeros(n)
    Br[ic] = Bc[:, 0]
    colP = np.zeros(n)
    colP[ip] = Bp[:, 0]
    colM = np.zeros(n)
    colM[im] = Bm[:, 0]
    delays: dict[float, np.ndarray] = {}

    def add(theta: float, col: np.ndarray) -> None:
        for t in delays:
            if abs(t - theta) <= _DELAY_TOL:
                delays[t] = delays[t] + col
                return
        delays[theta] = col.copy()

    for theta, col in [(loop.tau, colP)] + [(t, g * colM) for t, g in filt.taps]:
        if theta == 0.0:
            A0 += np.outer(col, Ku)
            Br += Dc * col
        else:
            add(theta, col)
    positive = list(delays)
    if h is None:
        h = min(positive) / steps_per_delay if positive else t_end / 4000.0
    h = float(h)
    lags = {t: delay_samples(t, h, "delay") for t in positive}
    lag_tau = delay_samples(loop.tau, h, "tau") if loop.tau > 0 else 0
    n_steps = int(math.ceil(t_end / h - 1e-9))
    ra = amplitude if input == "r" else 0.0
    da = amplitude if input == "d" else 0.0
    cols = [(delays[t], lags[t]) for t in positive]

    zero = np.zeros(n)
    X = np.zeros((n_steps + 1, n))
    dXp = np.zeros((n_steps + 1, n))  # right-limit derivative at t_k
    dXm = np.zeros((n_steps + 1, n))  # left-limit derivative at t_k

    def step_fn(q: int, side: int) -> float:
        """Unit step at t = q·h/2 (half-step units); side +1 right limit, -1 left limit."""
        return 1.0 if (q > 0 or (q == 0 and side > 0)) else 0.0

    def hist(k: int, half: bool) -> np.ndarray:
        """X at t_k (half=False) or at t_k + h/2 (half=True), zero before t = 0."""
        if not half:
            return X[k] if k > 0 else zero
        if k + 1 <= 0:
            return zero
        return 0.5 * (X[k] + X[k + 1]) + (h / 8.0) * (dXp[k] - dXm[k + 1])

    def f(qt: int, side: int, x: np.ndarray, k: int, half: bool) -> np.ndarray:
        out = A0 @ x + Br * (ra * step_fn(qt, side))
        for col, m in cols:
            xd = hist(k - m, half)
            out = out + col * (Ku @ xd + Dc * ra * step_fn(qt - 2 * m, side))
        if da and lag_tau:
            out = out + colP * (da * step_fn(qt - 2 * lag_tau, side))
        elif da:
            out = out + colP * (da * step_fn(qt, side))
        return out

    diverged = False
    last = n_steps + 1  # first invalid grid index
    for k in range(n_steps):
        x = X[k]
        q = 2 * k
        k1 = f(q, +1, x, k, False)
        dXp[k] = k1
        k2 = f(q + 1, +1, x + 0.5 * h * k1, k, True)
        k3 = f(q + 1, +1, x + 0.5 * h * k2, k, True)
        k4 = f(q + 2, -1, x + h * k3, k + 1, False)
        X[k + 1] = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        dXm[k + 1] = f(q + 2, -1, X[k + 1], k + 1, False)
        if not np.all(np.abs(X[k + 1]) < limit):
            diverged = True
            last = k + 1
            break
    Cy = np.concatenate([np.zeros(nc), Cp[0], np.zeros(nm)])
    if pts is None:
        t = np.arange(n_steps + 1) * h
        Xt = X
        valid = np.arange(n_steps + 1) < last
    else:  # cubic Hermite between the grid points, with the one-sided derivatives
        t = pts
        k = np.clip(np.floor(t / h).astype(int), 0, max(n_steps - 1, 0))
        th = (t / h - k)[:, None]
        Xt = (
            (2 * th**3 - 3 * th**2 + 1) * X[k]
            + (th**3 - 2 * th**2 + th) * h * dXp[k]
            + (-2 * th**3 + 3 * th**2) * X[k + 1]
            + (th**3 - th**2) * h * dXm[k + 1]
        )
        valid = k + 1 < last
    y = Xt @ Cy
    u = Xt @ Ku + Dc * ra * (t >= 0.0)
    y[~valid] = np.nan
    u[~valid] = np.nan
    return TimeResponse(t, y, u, input, f"RK4 on the delay-differential equations, h = {h:g} s, Hermite history", h, diverged)


@dataclass(frozen=True)
class StepMetrics:
    """Figures of a step response.

    Attributes
    ----------
    final_value : float
        Exact steady-state value y(∞) (from the DC gain) [-].
    peak : float
        max y [-] (min y if the final value is negative).
    peak_time_s : float
        Time of the peak [s].
    overshoot_pct : float or None
        100·(peak − y∞)/|y∞| clipped at 0 [%]; None if y∞ = 0.
    rise_time_s : float or None
        10 %–90 % rise time [s]; None if y∞ = 0 or not reached.
    settling_time_s : float or None
        Time after which |y − y∞| stays within ``band`` of the reference size (|y∞|, or the peak
        deviation when y∞ = 0) [s]; None if it has not settled within the horizon.
    """

    final_value: float
    peak: float
    peak_time_s: float
    overshoot_pct: float | None
    rise_time_s: float | None
    settling_time_s: float | None


def step_metrics(resp: TimeResponse, final_value: float, band: float = 0.02) -> StepMetrics:
    """Overshoot, rise and settling time of ``resp`` towards the exact ``final_value``.

    For a disturbance response that returns to y∞ = 0 the settling band is ``band`` times the
    largest deviation |y − y∞|.
    """
    t, y = resp.time, resp.y
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    yf = float(final_value)
    sign = 1.0 if yf >= 0.0 else -1.0
    i_pk = int(np.argmax(sign * y)) if yf != 0.0 else int(np.argmax(np.abs(y)))
    peak, t_pk = float(y[i_pk]), float(t[i_pk])
    over = None if yf == 0.0 else max(0.0, 100.0 * (peak - yf) / abs(yf) * sign)
    rise = None
    if yf != 0.0:
        z = y / yf

        def first(level: float) -> float | None:
            idx = np.nonzero(z >= level)[0]
            if not idx.size:
                return None
            j = int(idx[0])
            if j == 0:
                return float(t[0])
            return float(t[j - 1] + (level - z[j - 1]) * (t[j] - t[j - 1]) / (z[j] - z[j - 1]))

        a, b = first(0.1), first(0.9)
        rise = None if a is None or b is None else b - a
    dev = np.abs(y - yf)
    ref = abs(yf) if yf != 0.0 else float(np.max(dev, initial=0.0))
    settle = None
    if resp.diverged or not len(t):
        settle = None
    elif ref > 0.0:
        outside = np.nonzero(dev > band * ref)[0]
        if not outside.size:
            settle = float(t[0])
        elif outside[-1] < len(t) - 1:
            settle = float(t[outside[-1] + 1])
    return StepMetrics(yf, peak, t_pk, over, rise, settle)
