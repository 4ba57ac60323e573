"""Dead-time compensators: none, the Smith predictor (Fig. 5) and the modified Smith predictor (Fig. 6).

All compensators share one interface, :class:`DelayCompensator`.  A compensator adds a correction
w to the measured output before the controller sees it,

    y_fb = y + w,    w = M(s) u,

where u is the controller output (the plant input before the delay).  Every correction here is a
*tapped filter*: a strictly proper linear filter F(s) driven by a weighted sum of delayed copies of u,

    ẋ = A x + B v,   w = C x,   v(t) = Σ_j g_j u(t − θ_j),   M(s) = F(s) Σ_j g_j e^{−θ_j s}.

* :class:`NoPredictor`: M = 0.
* :class:`SmithPredictor`: F = P_n, taps (0, +1), (τ_n, −1): M = P_n(1 − e^{−τ_n s}).
* :class:`ModifiedSmithPredictor` (docs/design.md §7): F = K/(s + ε), same taps:
  M = K s/(s+ε) · (1/s)(1 − e^{−τ_n s}), i.e. ẇ = −εw + K(u(t) − u(t − τ_n)).

The discrete implementation (:class:`DiscreteCompensator`) is the ZOH-exact filter plus a shift
register of past u.  It filters the *held* u, so its continuous equivalent has the hold's T_s/2 delay
on every tap, like the plant path; :class:`HeldCompensator` adds it for analysis.  The register
is also why another dead-time compensator of the same form (a filtered Smith predictor, a different nominal
plant, several taps) only has to say what its filter and taps are.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi
import control
import numpy as np

from pneuid.control.blocks import Block, DiscreteSS, discretize, is_casadi, zoh_first_order


__all__ = [
    "TappedFilter",
    "DiscreteCompensator",
    "DelayCompensator",
    "NoPredictor",
    "SmithPredictor",
    "ModifiedSmithPredictor",
    "HeldCompensator",
    "delay_samples",
]


def _check_delay(tau: float, name: str = "tau_n") -> float:
    tau = float(tau)
    if not math.isfinite(tau) or tau < 0.0:
        raise ValueError(f"{name} must be a non-negative delay in seconds, got {tau!r}")
    return tau


def delay_samples(tau: float, ts: float, name: str = "tau_n") -> int:
    """Number of samples N = τ/T_s of a delay, which must be an integer to within 1e-6 of a sample.

    Parameters
    ----------
    tau : float
        Delay τ [s], ≥ 0.
    ts : float
        Sampling period T_s [s].
    name : str
        Name used in the error message.

    Raises
    ------
    ValueError
        If τ/T_s is not (close to) an integer.
    """
    tau = _check_delay(tau, name)
    ts = float(ts)
    if not math.isfinite(ts) or ts <= 0.0:
        raise ValueError(f"sampling period ts must be positive, got {ts!r}")
    n = tau / ts
    n_int = round(n)
    if abs(n - n_int) > 1e-6 * max(1.0, n):
        raise ValueError(
            f"{name} = {tau} s is not an integer number of samples at ts = {ts} s ({name}/ts = {n:.6g})"
        )
    return int(n_int)


@dataclass(frozen=True, eq=False)
class TappedFilter:
    """Continuous correction ẋ = A x + B v, w = C x, v(t) = Σ_j g_j u(t − θ_j).

    Parameters
    ----------
    A, B, C : numpy.ndarray
        Strictly proper single-input single-output filter F(s) = C (sI − A)⁻¹ B.
    taps : tuple of (float, float)
        (θ_j [s], g_j [-]) pairs: delays and weights of the copies of u that drive the filter.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    taps: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float).reshape(np.shape(self.A) if np.size(self.A) else (0, 0))
        n = A.shape[0]
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", np.asarray(self.B, dtype=float).reshape(n, 1))
        object.__setattr__(self, "C", np.asarray(self.C, dtype=float).reshape(1, n))
        taps = tuple((float(t), float(g)) for t, g in self.taps)
        if any(t < 0.0 or not math.isfinite(t) or not math.isfinite(g) for t, g in taps):
            raise ValueError("tap delays must be finite and non-negative, weights finite")
        object.__setattr__(self, "taps", taps)

    @property
    def n_states(self) -> int:
        """Number of filter states."""
        return self.A.shape[0]

    def filter_tf(self) -> control.TransferFunction:
        """F(s) as a python-control transfer function (zero if the filter has no states)."""
        if self.n_states == 0:
            return control.tf([0.0], [1.0])
        return control.ss2tf(control.ss(self.A, self.B, self.C, np.zeros((1, 1))))


@dataclass(frozen=True, eq=False)
class DiscreteCompensator:
    """Discrete correction: x_f[k+1] = A_f x_f[k] + B_f v[k], w[k] = C_f x_f[k], v[k] = Σ_j g_j u[k − n_j].

    The state is ``[x_f, u[k−1], u[k−2], ..., u[k−N]]``: the filter state followed by a shift register
    of the last N = max n_j controller outputs (the ring buffer, as a plain vector so that it works
    symbolically).  w[k] depends only on the state, so y_fb[k] = y[k] + w[k] is available before u[k]
    is computed: no algebraic loop.

    Parameters
    ----------
    filter : DiscreteSS
        Strictly proper single-input single-output filter (ZOH-exact discretisation of F).
    taps : tuple of (int, float)
        (n_j [samples], g_j [-]) pairs.
    """

    filter: DiscreteSS
    taps: tuple[tuple[int, float], ...]

    def __post_init__(self) -> None:
        f = self.filter
        if f.n_inputs != 1 or f.n_outputs != 1 or not f.strictly_proper:
            raise ValueError("the compensator filter must be single-input single-output and strictly proper")
        taps = tuple((int(n), float(g)) for n, g in self.taps)
        if any(n < 0 for n, _ in taps):
            raise ValueError("tap delays must be non-negative numbers of samples")
        object.__setattr__(self, "taps", taps)

    @property
    def ts(self) -> float:
        """Sampling period T_s [s]."""
        return self.filter.ts

    @property
    def buffer_length(self) -> int:
        """Length N of the buffer of past u (N_n = τ_n/T_s for the Smith predictors)."""
        return max((n for n, _ in self.taps), default=0)

    @property
    def n_states(self) -> int:
        """Filter states plus buffer length."""
        return self.filter.n_states + self.buffer_length

    def x0(self) -> np.ndarray:
        """Zero initial state (filter at rest, empty buffer), shape (n_states,)."""
        return np.zeros(self.n_states)

    def output(self, state: Any) -> Any:
        """Correction w[k] from the state alone (numpy float or CasADi (1, 1))."""
        return self.filter.output(state[: self.filter.n_states])

    def step(self, state: Any, u: Any) -> tuple[Any, Any]:
        """Advance one sample.

        Parameters
        ----------
        state : numpy array (n_states,) or CasADi column (n_states, 1)
            Compensator state at step k.
        u : float or CasADi scalar
            Controller output u[k].

        Returns
        -------
        state_next, w
            State at k+1 and correction w[k] (which does not depend on ``u``).
        """
        nf, nb = self.filter.n_states, self.buffer_length
        if is_casadi(state, u):
            if not is_casadi(state):
                state = casadi.DM(np.asarray(state, dtype=float).reshape(-1, 1))
            xf = state[:nf, 0] if nf else casadi.DM(0, 1)
            buf = state[nf:, 0] if nb else casadi.DM(0, 1)
            v = 0
            for n, g in self.taps:
                v = v + g * (u if n == 0 else buf[n - 1])
            xf_next, w = self.filter.step(xf, v)
            buf_next = casadi.vertcat(u, buf[: nb - 1]) if nb else buf
            return casadi.vertcat(xf_next, buf_next), w
        state = np.asarray(state, dtype=float).reshape(self.n_states)
        u = float(u)
        xf, buf = state[:nf], state[nf:]
        v = sum(g * (u if n == 0 else buf[n - 1]) for n, g in self.taps)
        xf_next, w = self.filter.step(xf, float(v))
        buf_next = np.concatenate(([u], buf[: nb - 1])) if nb else buf
        return np.concatenate((xf_next, buf_next)), w

    def ss(self) -> DiscreteSS:
        """The whole compensator (filter and shift register) as one linear system u → w."""
        f = self.filter
        nf, nb = f.n_states, self.buffer_length
        n = nf + nb
        A = np.zeros((n, n))
        B = np.zeros((n, 1))
        A[:nf, :nf] = f.A
        g0 = sum(g for k, g in self.taps if k == 0)
        B[:nf, 0] = f.B[:, 0] * g0
        for k, g in self.taps:
            if k:
                A[:nf, nf + k - 1] += f.B[:, 0] * g
        if nb:
            B[nf, 0] = 1.0
            A[nf + 1 :, nf : n - 1] = np.eye(nb - 1)
        C = np.hstack([f.C, np.zeros((1, nb))])
        return DiscreteSS(A, B, C, np.zeros((1, 1)), f.ts)

    def __call__(self, z: Any) -> np.ndarray:
        """Correction M_d(z) = F_d(z) Σ_j g_j z^{−n_j} at complex ``z`` (array)."""
        z = np.asarray(z, dtype=complex)
        taps = sum(g * z ** (-n) for n, g in self.taps) if self.taps else np.zeros(z.shape, complex)
        return self.filter(z) * taps

    def frequency_response(self, omega: Any) -> np.ndarray:
        """M_d(e^{jωT_s}) for ``omega`` [rad/s]."""
        return self(np.exp(1j * np.asarray(omega, dtype=float) * self.ts))


class DelayCompensator(ABC):
    """Interface of a dead-time compensator y_fb = y + M(s) u.

    Subclasses say what their :class:`TappedFilter` is; the base class derives the continuous
    correction with the exact delay (:meth:`correction`), the discrete implementation
    (:meth:`discrete`) and the closed loops (:meth:`closed_loop`).
    """

    structure: ClassVar[str] = "custom"
    #: Predictor delay τ_n [s] (0 when there is none); a field or property of each subclass.
    tau_n: float

    @abstractmethod
    def continuous_filter(self) -> TappedFilter:
        """Continuous realisation of the correction."""

    # -------------------------------------------------------------- continuous
    def __call__(self, s: Any) -> np.ndarray:
        """M(s) = F(s) Σ_j g_j e^{−θ_j s} at complex ``s`` (array), with the exact delays.

        As a delay transfer function for analysis: :func:`pneuid.analysis.compensator_correction`.
        """
        tf = self.continuous_filter()
        s = np.asarray(s, dtype=complex)
        taps = sum((g * np.exp(-theta * s) for theta, g in tf.taps), np.zeros(s.shape, dtype=complex))
        if tf.n_states == 0:
            return np.zeros(s.shape, dtype=complex)
        F = tf.filter_tf()
        num = np.atleast_1d(np.squeeze(F.num[0][0])).astype(float)
        den = np.atleast_1d(np.squeeze(F.den[0][0])).astype(float)
        return np.polyval(num, s) / np.polyval(den, s) * taps

    def frequency_response(self, omega: Any) -> np.ndarray:
        """M(jω) for ``omega`` [rad/s]."""
        return self(1j * np.asarray(omega, dtype=float))

    # -------------------------------------------------------------- discrete
    def buffer_length(self, ts: float) -> int:
        """Length of the buffer of past u at sampling period ``ts`` [s] (N_n = τ_n/T_s)."""
        taps = self.continuous_filter().taps
        return max((delay_samples(t, ts) for t, _ in taps), default=0)

    def discrete(self, ts: float) -> DiscreteCompensator:
        """ZOH-exact discrete implementation at sampling period ``ts`` [s].

        Raises
        ------
        ValueError
            If a delay is not an integer number of samples.
        """
        tf = self.continuous_filter()
        taps = tuple((delay_samples(t, ts), g) for t, g in tf.taps)
        if tf.n_states == 0:
            filt = DiscreteSS(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[0.0]], ts)
        else:
            filt = discretize((tf.A, tf.B, tf.C, np.zeros((1, 1))), ts, "zoh")
        return DiscreteCompensator(filt, taps)


@dataclass(frozen=True)
class NoPredictor(DelayCompensator):
    """No compensation: y_fb = y."""

    structure: ClassVar[str] = "none"

    @property
    def tau_n(self) -> float:  # type: ignore[override]
        return 0.0

    def continuous_filter(self) -> TappedFilter:
        return TappedFilter(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), ())


@dataclass(frozen=True, eq=False)
class SmithPredictor(DelayCompensator):
    """Smith predictor (Fig. 5): y_fb = y + P_n(s)(1 − e^{−τ_n s}) u.

    Parameters
    ----------
    P_n : control.TransferFunction
        Nominal delay-free plant P_n(s), continuous and strictly proper.
    tau_n : float
        Predictor delay τ_n [s].
    """

    P_n: control.TransferFunction
    tau_n: float

    structure: ClassVar[str] = "smith"

    def __post_init__(self) -> None:
        P = self.P_n
        if not isinstance(P, control.TransferFunction) or P.isdtime(strict=True):
            raise ValueError("P_n must be a continuous python-control TransferFunction")
        if P.ninputs != 1 or P.noutputs != 1:
            raise ValueError("P_n must be single-input single-output")
        num = np.trim_zeros(np.atleast_1d(np.squeeze(P.num[0][0])), "f")
        den = np.trim_zeros(np.atleast_1d(np.squeeze(P.den[0][0])), "f")
        if len(num) >= len(den):
            raise ValueError("P_n must be strictly proper (its correction would otherwise need u[k] itself)")
        object.__setattr__(self, "tau_n", _check_delay(self.tau_n))

    def continuous_filter(self) -> TappedFilter:
        ss = control.ss(self.P_n)
        return TappedFilter(ss.A, ss.B, ss.C, ((0.0, 1.0), (self.tau_n, -1.0)))


@dataclass(frozen=True)
class ModifiedSmithPredictor(DelayCompensator):
    """Modified Smith predictor for P_n = 1/s (Fig. 6 as read by docs/design.md §7).

    y_fb = y + K · s/(s+ε) · (1/s)(1 − e^{−τ_n s}) u, realised as ẇ = −εw + K(u(t) − u(t − τ_n)),
    y_fb = y + w.  Discrete (ZOH-exact): w[k+1] = a w[k] + K b (u[k] − u[k−N_n]), a = e^{−εT_s},
    b = −expm1(−εT_s)/ε (b = T_s at ε = 0), N_n = τ_n/T_s.

    Parameters
    ----------
    K : float
        Predictor gain K [-].
    eps : float
        HPF cut-off ε [rad/s], ≥ 0 (K = 1, ε = 0 is the Smith predictor with P_n = 1/s).
    tau_n : float
        Predictor delay τ_n [s].
    """

    K: float
    eps: float
    tau_n: float

    structure: ClassVar[str] = "msp"

    def __post_init__(self) -> None:
        if not math.isfinite(float(self.K)):
            raise ValueError(f"K must be finite, got {self.K!r}")
        if not math.isfinite(float(self.eps)) or float(self.eps) < 0.0:
            raise ValueError(f"eps must be a non-negative cut-off in rad/s, got {self.eps!r}")
        _check_delay(self.tau_n)
        for name in ("K", "eps", "tau_n"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def continuous_filter(self) -> TappedFilter:
        return TappedFilter([[-self.eps]], [[self.K]], [[1.0]], ((0.0, 1.0), (self.tau_n, -1.0)))

    def discrete(self, ts: float) -> DiscreteCompensator:
        n = delay_samples(self.tau_n, ts)
        a, b = zoh_first_order(self.eps, ts)
        filt = DiscreteSS([[a]], [[self.K * b]], [[1.0]], [[0.0]], ts)
        return DiscreteCompensator(filt, ((0, 1.0), (n, -1.0)))


@dataclass(frozen=True)
class HeldCompensator(DelayCompensator):
    """A compensator as the sampled controller runs it: the same correction behind a hold delay.

    The discrete correction is the ZOH-exact filter of the held controller output, so in
    continuous analysis it sees the hold's delay θ_h (≈ T_s/2) as the plant path does:
    M_h(s) = M(s) e^{−θ_h s}.  Leaving θ_h off the predictor path while the plant has it makes
    the continuous loop gain wrong by several dB and degrees near the pressure loop's phase
    crossover (measured against the sampled loop at T_s = 1 ms).  The discrete implementation is
    the inner compensator's.

    Parameters
    ----------
    inner : DelayCompensator
        The compensator.
    hold_s : float
        Hold delay θ_h [s], ≥ 0.
    """

    inner: DelayCompensator
    hold_s: float

    def __post_init__(self) -> None:
        if not isinstance(self.inner, DelayCompensator):
            raise ValueError("inner must be a DelayCompensator")
        object.__setattr__(self, "hold_s", _check_delay(self.hold_s, "hold_s"))

    @property
    def structure(self) -> str:  # type: ignore[override]
        return self.inner.structure

    @property
    def tau_n(self) -> float:  # type: ignore[override]
        return self.inner.tau_n

    def continuous_filter(self) -> TappedFilter:
        f = self.inner.continuous_filter()
        return TappedFilter(f.A, f.B, f.C, tuple((t + self.hold_s, g) for t, g in f.taps))

    def buffer_length(self, ts: float) -> int:
        return self.inner.buffer_length(ts)

    def discrete(self, ts: float) -> DiscreteCompensator:
        return self.inner.discrete(ts)
