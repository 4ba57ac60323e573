"""Linear time-invariant functions with exact delays: the layer below everything else in pneuid.

Nothing here approximates a delay: continuous delays stay e^{−τs} (the objects evaluate the exact
function at s = jω), discrete delays are z^{−N}.  This module imports nothing from pneuid; the
controller blocks and dead-time compensators of :mod:`pneuid.control` are recognised by the
interface they share (a block gives its continuous transfer function by ``tf()``, a compensator its
correction by ``continuous_filter()``, a discrete system is callable on z and has a period ``ts``).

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

Functions
---------
:func:`as_frequency_function` (anything above, python-control systems, blocks, compensators and
numbers as a :class:`FrequencyFunction`) and :func:`compensator_correction` (a compensator's
correction M(s) as a :class:`DelayTF`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

__all__ = [
    "QuasiPolynomial",
    "DelayTF",
    "FrequencyFunction",
    "as_frequency_function",
    "compensator_correction",
]

_DELAY_TOL = 1e-12  # [s] two delays closer than this are the same delay


# ====================================================================== quasi-polynomials
def _poly(c: Any) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(c, dtype=float)).ravel()
    arr = np.trim_zeros(arr, "f")
    return arr if arr.size else np.zeros(1)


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
                    merged[i] = (t, _poly(np.polyadd(p, c)))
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
def _is_block(sys: Any) -> bool:
    """A continuous controller block (:class:`pneuid.control.blocks.Block`): it gives its transfer function by ``tf()``."""
    return not isinstance(sys, control.LTI) and not _is_discrete(sys) and callable(getattr(sys, "tf", None))


def _is_discrete(sys: Any) -> bool:
    """A discrete system evaluated at z (:class:`~pneuid.control.blocks.DiscreteSS`, a discrete compensator)."""
    return not isinstance(sys, control.LTI) and callable(sys) and getattr(sys, "ts", None) is not None


def _is_compensator(sys: Any) -> bool:
    """A continuous dead-time compensator (:class:`~pneuid.control.predictors.DelayCompensator`)."""
    return callable(getattr(sys, "continuous_filter", None))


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
    def from_tf(cls, sys: Any) -> DelayTF:
        """A continuous python-control transfer function (or a controller block) as a DelayTF."""
        if _is_block(sys):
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
        if isinstance(other, (control.TransferFunction, control.StateSpace)) or _is_block(other):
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
    if _is_compensator(sys):
        return as_frequency_function(compensator_correction(sys))
    if _is_block(sys):
        return as_frequency_function(DelayTF.from_tf(sys))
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
    if _is_discrete(sys):
        return FrequencyFunction(sys, sys.ts, _default_range(sys.ts))
    if np.isscalar(sys) and np.isreal(sys):
        c = float(sys)
        return FrequencyFunction(lambda x: np.full(np.shape(x), c, dtype=complex), dt)
    raise TypeError(f"cannot evaluate a {type(sys).__name__} as a frequency function")


def _default_range(dt: float | None) -> tuple[float, float]:
    return (1e-2, 1e4) if dt is None else (math.pi / dt / 1e5, math.pi / dt)


# ====================================================================== compensators
def compensator_correction(comp: Any) -> DelayTF:
    """The correction M(s) = F(s) Σ_j g_j e^{−θ_j s} of a dead-time compensator, with its exact delays."""
    tf = comp.continuous_filter()
    F = tf.filter_tf()
    num = np.atleast_1d(np.squeeze(F.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(F.den[0][0])).astype(float)
    terms = [(theta, g * num) for theta, g in tf.taps]
    return DelayTF(QuasiPolynomial(terms or [(0.0, [0.0])]), QuasiPolynomial([(0.0, den)]))

