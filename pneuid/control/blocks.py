"""Linear controller blocks: PI, phase lead, notch, high-pass filter, and their series product.

Every block has a continuous transfer function for analysis (:meth:`Block.tf`, a python-control
``TransferFunction``) and an exact discrete implementation at the controller rate
(:meth:`Block.discrete`, a :class:`DiscreteSS`).  A :class:`DiscreteSS` steps numpy arrays and CasADi
``SX``/``MX``/``DM`` symbols alike, so the simulator can build its whole closed loop as one
``casadi.Function`` and ``mapaccum`` over it.

Discretisation choices (each block's default, overridable with ``method=``):

* :class:`PI` and :class:`HPF` -- ``"zoh"``.  The integrator state and the first-order HPF state are
  then exact for a sample-held error signal, which is what a real-time loop applies; it is also the
  discretisation the modified Smith predictor uses (docs/design.md §7), so the integrators of the controller
  and the predictor see the same hold.  A ZOH integrator has no direct path from ``u[k]`` into its
  state output, so no algebraic loop is created.
* :class:`Lead` and :class:`Notch` -- ``"tustin"`` prewarped at the block's centre frequency.  The
  bilinear map carries the whole jω axis onto the unit circle without aliasing and the prewarping makes
  the centre frequency map exactly onto itself, so the notch keeps its centre and depth and the lead
  keeps its maximum phase, located at its centre, with unit gain there.  A ZOH equivalent would shift
  the notch and flatten its depth near the Nyquist frequency.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi
import control
import numpy as np
import scipy.linalg
import scipy.signal

__all__ = [
    "DiscreteSS",
    "is_casadi",
    "zoh_first_order",
    "ss_matrices",
    "delay_line",
    "series",
    "Block",
    "Gain",
    "PI",
    "Lead",
    "Notch",
    "HPF",
    "Series",
    "discretize",
    "CX",
    "pi_cx",
    "lead_cx",
    "notch_cx",
]

_CASADI_TYPES = (casadi.SX, casadi.MX, casadi.DM)
_METHODS = ("zoh", "tustin")


def is_casadi(*values: Any) -> bool:
    """True if any of ``values`` is a CasADi ``SX``, ``MX`` or ``DM``."""
    return any(isinstance(v, _CASADI_TYPES) for v in values)


def _as_matrix(value: Any, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def _check_ts(ts: float) -> float:
    ts = float(ts)
    if not math.isfinite(ts) or ts <= 0.0:
        raise ValueError(f"sampling period ts must be a positive number of seconds, got {ts!r}")
    return ts


@dataclass(frozen=True, eq=False)
class DiscreteSS:
    """Discrete state-space system x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k].

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (p, n)
        Output matrix.
    D : array_like, shape (p, m)
        Feedthrough matrix.
    ts : float
        Sampling period T_s [s].

    Notes
    -----
    :meth:`step` accepts numpy values and CasADi symbols.  With numpy, the state is a 1-D array of
    length ``n_states``; the input is a scalar (single-input systems) or a 1-D array of length
    ``n_inputs``; the output is a float for a single-output system driven by a scalar, else a 1-D
    array.  With CasADi (any argument an ``SX``/``MX``/``DM``), state, input and output are column
    vectors and the products are ``casadi.mtimes`` with sparsified constant matrices.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    ts: float

    def __post_init__(self) -> None:
        A = _as_matrix(self.A, "A") if np.size(self.A) else np.zeros((0, 0))
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {A.shape}")
        D = _as_matrix(self.D, "D")
        p, m = D.shape
        B = np.asarray(self.B, dtype=float).reshape(n, m) if n else np.zeros((0, m))
        C = np.asarray(self.C, dtype=float).reshape(p, n) if n else np.zeros((p, 0))
        for name, mat in (("B", B), ("C", C)):
            if not np.all(np.isfinite(mat)):
                raise ValueError(f"{name} must be finite")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)
        object.__setattr__(self, "D", D)
        object.__setattr__(self, "ts", _check_ts(self.ts))

    # ------------------------------------------------------------------ sizes
    @property
    def n_states(self) -> int:
        """Number of states n."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return self.D.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return self.D.shape[0]

    @property
    def strictly_proper(self) -> bool:
        """True if D = 0 (the output at step k does not depend on u[k])."""
        return not np.any(self.D)

    def x0(self) -> np.ndarray:
        """Zero initial state, shape (n_states,)."""
        return np.zeros(self.n_states)

    # ------------------------------------------------------------------ stepping
    @cached_property
    def _dm(self) -> tuple[casadi.DM, casadi.DM, casadi.DM, casadi.DM]:
        return tuple(casadi.sparsify(casadi.DM(m)) for m in (self.A, self.B, self.C, self.D))  # type: ignore[return-value]

    def step(self, x: Any, u: Any) -> tuple[Any, Any]:
        """Advance one sample.

        Parameters
        ----------
        x : numpy array (n_states,) or CasADi column (n_states, 1)
            State x[k].
        u : float, numpy array (n_inputs,) or CasADi column (n_inputs, 1)
            Input u[k].

        Returns
        -------
        x_next, y
            State x[k+1] and output y[k] = C x[k] + D u[k].
        """
        if is_casadi(x, u):
            A, B, C, D = self._dm
            x = casadi.DM(np.asarray(x, dtype=float).reshape(-1, 1)) if not is_casadi(x) else x
            return casadi.mtimes(A, x) + casadi.mtimes(B, u), casadi.mtimes(C, x) + casadi.mtimes(D, u)
        x = np.asarray(x, dtype=float).reshape(self.n_states)
        scalar = np.ndim(u) == 0
        uv = np.asarray(u, dtype=float).reshape(self.n_inputs)
        x_next = self.A @ x + self.B @ uv
        y = self.C @ x + self.D @ uv
        if scalar and self.n_outputs == 1:
            return x_next, float(y[0])
        return x_next, y

    def output(self, x: Any) -> Any:
        """Output C x[k] of a strictly proper system (no input needed); numpy or CasADi like :meth:`step`."""
        if not self.strictly_proper:
            raise ValueError("output(x) needs a strictly proper system (D = 0); use step(x, u)")
        if is_casadi(x):
            return casadi.mtimes(self._dm[2], x)
        y = self.C @ np.asarray(x, dtype=float).reshape(self.n_states)
        return float(y[0]) if self.n_outputs == 1 else y

    def simulate(self, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Response to an input sequence (numpy).

        Parameters
        ----------
        u : array_like, shape (n_steps,) or (n_steps, n_inputs)
            Input samples u[0], u[1], ...
        x0 : array_like, optional
            Initial state (zeros by default).

        Returns
        -------
        numpy.ndarray, shape (n_steps,) or (n_steps, n_outputs)
            Output samples; 1-D for a single-output system.
        """
        u = np.asarray(u, dtype=float)
        u2 = u.reshape(len(u), -1)
        if u2.shape[1] != self.n_inputs:
            raise ValueError(f"u must have {self.n_inputs} input column(s), got {u2.shape[1]}")
        x = self.x0() if x0 is None else np.asarray(x0, dtype=float).reshape(self.n_states)
        y = np.empty((len(u2), self.n_outputs))
        A, B, C, D = self.A, self.B, self.C, self.D
        for k, uk in enumerate(u2):
            y[k] = C @ x + D @ uk
            x = A @ x + B @ uk
        return y[:, 0] if self.n_outputs == 1 else y

    # ------------------------------------------------------------------ frequency domain
    def tf(self) -> control.TransferFunction:
        """Discrete transfer function (python-control, ``dt = ts``)."""
        return control.ss2tf(self.ss())

    def ss(self) -> control.StateSpace:
        """The same system as a python-control ``StateSpace`` (``dt = ts``)."""
        return control.ss(self.A, self.B, self.C, self.D, self.ts)

    def __call__(self, z: Any) -> np.ndarray:
        """Transfer function of a single-input single-output system at complex ``z`` (array)."""
        if self.n_inputs != 1 or self.n_outputs != 1:
            raise ValueError("evaluation at z is implemented for single-input single-output systems")
        z = np.asarray(z, dtype=complex)
        flat = z.reshape(-1)
        if self.n_states == 0:
            return np.full(z.shape, self.D[0, 0], dtype=complex)
        n = self.n_states
        b = self.B[:, 0]
        c = self.C[0]
        out = np.empty(flat.shape, dtype=complex)
        chunk = max(1, 2_000_000 // (n * n))
        for i in range(0, flat.size, chunk):
            zi = flat[i : i + chunk]
            M = zi[:, None, None] * np.eye(n) - self.A  # batched zI - A
            out[i : i + chunk] = np.linalg.solve(M, np.broadcast_to(b, (zi.size, n))[..., None])[..., 0] @ c
        out = out + self.D[0, 0]
        return out.reshape(z.shape)

    def frequency_response(self, omega: Any) -> np.ndarray:
        """Complex response at z = exp(jωT_s) for ``omega`` [rad/s] (single-input single-output)."""
        return self(np.exp(1j * np.asarray(omega, dtype=float) * self.ts))

    def dcgain(self) -> float:
        """Steady-state gain H(z = 1) of a single-input single-output system."""
        return float(np.real(self(1.0 + 0j)))

    # ------------------------------------------------------------------ composition
    def __matmul__(self, other: DiscreteSS) -> DiscreteSS:
        """Product ``self @ other``: ``other`` acts first, its output feeds ``self`` (as H_self·H_other)."""
        if not isinstance(other, DiscreteSS):
            return NotImplemented
        return series(other, self)


def series(*systems: DiscreteSS) -> DiscreteSS:
    """Series connection of discrete systems, signal flowing from the first to the last.

    The same order as ``control.series``: ``series(a, b)`` feeds the output of ``a`` into ``b`` and
    equals ``b @ a``.  All systems must share ``ts``.
    """
    if not systems:
        raise ValueError("series() needs at least one system")
    out = systems[0]
    for nxt in systems[1:]:
        if not math.isclose(out.ts, nxt.ts, rel_tol=1e-12):
            raise ValueError(f"cannot connect systems with ts {out.ts} and {nxt.ts}")
        if out.n_outputs != nxt.n_inputs:
            raise ValueError(f"{out.n_outputs} output(s) cannot feed {nxt.n_inputs} input(s)")
        n1, n2 = out.n_states, nxt.n_states
        A = np.block([[out.A, np.zeros((n1, n2))], [nxt.B @ out.C, nxt.A]])
        B = np.vstack([out.B, nxt.B @ out.D])
        C = np.hstack([nxt.D @ out.C, nxt.C])
        D = nxt.D @ out.D
        out = DiscreteSS(A, B, C, D, out.ts)
    return out


def delay_line(n: int, ts: float) -> DiscreteSS:
    """Pure delay z^{-n} as a shift register of n states (a unit gain for n = 0).

    Parameters
    ----------
    n : int
        Delay N [samples], ≥ 0.
    ts : float
        Sampling period T_s [s].
    """
    if int(n) != n or n < 0:
        raise ValueError(f"delay must be a non-negative integer number of samples, got {n!r}")
    n = int(n)
    if n == 0:
        return DiscreteSS(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), [[1.0]], ts)
    A = np.eye(n, k=-1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, n))
    C[0, -1] = 1.0
    return DiscreteSS(A, B, C, [[0.0]], ts)


def ss_matrices(sys: control.TransferFunction) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Controllable-canonical (A, B, C, D) of a proper single-input single-output transfer function."""
    num = np.atleast_1d(np.squeeze(sys.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(sys.den[0][0])).astype(float)
    if len(np.trim_zeros(den, "f")) < len(np.trim_zeros(num, "f")):
        raise ValueError("transfer function must be proper")
    if len(np.trim_zeros(den, "f")) == 1:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[num[-1] / den[-1]]])
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return A, B, C, D


def discretize(
    sys: control.TransferFunction | tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    ts: float,
    method: str = "zoh",
    prewarp_hz: float | None = None,
) -> DiscreteSS:
    """Exact discretisation of a continuous single-input single-output system.

    Parameters
    ----------
    sys : control.TransferFunction or tuple (A, B, C, D)
        Continuous system.
    ts : float
        Sampling period T_s [s].
    method : {"zoh", "tustin"}
        ``"zoh"``: zero-order-hold equivalent (matrix exponential of the augmented system, exact for a
        piecewise-constant input).  ``"tustin"``: bilinear map s = α(z−1)/(z+1), α = 2/T_s, or, with
        ``prewarp_hz`` = f_w, α = ω_w / tan(ω_w T_s / 2) so that H_d(e^{jω_w T_s}) = H(jω_w) exactly.
    prewarp_hz : float, optional
        Prewarping frequency f_w [Hz] for ``"tustin"``; must lie below the Nyquist frequency.

    Returns
    -------
    DiscreteSS
    """
    ts = _check_ts(ts)
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
    if isinstance(sys, control.TransferFunction):
        if sys.isdtime(strict=True):
            raise ValueError("discretize() needs a continuous-time transfer function")
        A, B, C, D = ss_matrices(sys)
    else:
        A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in sys)
        if A.size == 0:
            A = np.zeros((0, 0))
    n = A.shape[0]
    if n == 0:
        return DiscreteSS(A, np.zeros((0, D.shape[1])), np.zeros((D.shape[0], 0)), D, ts)
    if method == "zoh":
        m = B.shape[1]
        M = np.zeros((n + m, n + m))
        M[:n, :n] = A * ts
        M[:n, n:] = B * ts
        E = scipy.linalg.expm(M)
        return DiscreteSS(E[:n, :n], E[:n, n:], C, D, ts)
    if prewarp_hz is None:
        alpha = 2.0 / ts
    else:
        w = 2.0 * math.pi * float(prewarp_hz)
        if not 0.0 < w * ts < math.pi:
            raise ValueError(f"prewarp frequency {prewarp_hz} Hz must lie in (0, Nyquist = {0.5 / ts} Hz)")
        alpha = w / math.tan(w * ts / 2.0)
    Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((A, B, C, D), 2.0 / alpha, method="bilinear")
    return DiscreteSS(Ad, Bd, Cd, Dd, ts)


# ====================================================================== blocks
class Block(ABC):
    """A linear single-input single-output controller block.

    Subclasses give the continuous transfer function (:meth:`tf`) and their default discretisation
    method; :meth:`discrete` then realises it.  ``a * b`` builds a :class:`Series`.
    """

    default_method: str = "zoh"

    @abstractmethod
    def tf(self) -> control.TransferFunction:
        """Continuous transfer function (python-control)."""

    def prewarp_hz(self) -> float | None:
        """Frequency [Hz] that the Tustin map keeps exact (None: plain Tustin)."""
        return None

    def discrete(self, ts: float, method: str | None = None) -> DiscreteSS:
        """Discrete implementation at sampling period ``ts`` [s].

        Parameters
        ----------
        ts : float
            Sampling period T_s [s].
        method : {"zoh", "tustin"}, optional
            Override the block's default discretisation (see the module notes).  ``"tustin"`` is
            prewarped at the block's centre frequency where it has one.
        """
        method = self.default_method if method is None else method
        return discretize(self.tf(), ts, method, self.prewarp_hz() if method == "tustin" else None)

    def __call__(self, s: Any) -> np.ndarray:
        """Continuous transfer function at complex ``s`` (array)."""
        sys = self.tf()
        num = np.squeeze(sys.num[0][0])
        den = np.squeeze(sys.den[0][0])
        s = np.asarray(s, dtype=complex)
        return np.polyval(num, s) / np.polyval(den, s)

    def frequency_response(self, omega: Any) -> np.ndarray:
        """Complex continuous response at s = jω for ``omega`` [rad/s]."""
        return self(1j * np.asarray(omega, dtype=float))

    def __mul__(self, other: Block) -> Series:
        if not isinstance(other, Block):
            return NotImplemented
        left = self.blocks if isinstance(self, Series) else (self,)
        right = other.blocks if isinstance(other, Series) else (other,)
        return Series(left + right)


def _positive(value: float, name: str, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0.0 or (value == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return value


@dataclass(frozen=True)
class Gain(Block):
    """Static gain.

    Parameters
    ----------
    k : float
        Gain k [output unit / input unit].
    """

    k: float

    def __post_init__(self) -> None:
        if not math.isfinite(float(self.k)):
            raise ValueError(f"gain k must be finite, got {self.k!r}")

    def tf(self) -> control.TransferFunction:
        return control.tf([float(self.k)], [1.0])


@dataclass(frozen=True)
class PI(Block):
    """Proportional-integral controller C(s) = k_p + k_i / s.

    Parameters
    ----------
    kp : float
        Proportional gain k_p [output unit / input unit].
    ki : float
        Integral gain k_i [output unit / (input unit · s)].

    Notes
    -----
    Default discretisation ``"zoh"``: x[k+1] = x[k] + T_s e[k], u[k] = k_i x[k] + k_p e[k].
    """

    kp: float
    ki: float

    default_method = "zoh"  # exact integral of the held error, the same hold as the predictor's integrator

    def __post_init__(self) -> None:
        for name in ("kp", "ki"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"{name} must be finite")

    def tf(self) -> control.TransferFunction:
        return control.tf([float(self.kp), float(self.ki)], [1.0, 0.0])

    def discrete(self, ts: float, method: str | None = None) -> DiscreteSS:
        ts = _check_ts(ts)
        method = self.default_method if method is None else method
        if method == "zoh":
            return DiscreteSS([[1.0]], [[ts]], [[self.ki]], [[self.kp]], ts)
        if method == "tustin":  # trapezoidal integral; no centre frequency to prewarp
            return DiscreteSS([[1.0]], [[ts]], [[self.ki]], [[self.kp + self.ki * ts / 2.0]], ts)
        raise ValueError(f"method must be one of {_METHODS}, got {method!r}")


@dataclass(frozen=True)
class Lead(Block):
    """Phase lead (or lag) with unit gain at its centre frequency.

    C(s) = (1/√α) · (1 + s/ω_z) / (1 + s/ω_p),  ω_z = ω_c/√α,  ω_p = ω_c·√α,
    α = (1 + sin φ_m)/(1 − sin φ_m),  ω_c = 2π f_c.

    The phase is largest (φ_m) at ω_c, where |C(jω_c)| = 1; the gain is 1/√α at DC and √α at high
    frequency.  A negative φ_m gives the mirror-image lag.

    Parameters
    ----------
    f_hz : float
        Centre frequency f_c [Hz] (geometric mean of zero and pole).
    phase_deg : float
        Maximum phase lead φ_m [deg], in (−90, 90).

    Notes
    -----
    Default discretisation ``"tustin"`` prewarped at f_c: keeps φ_m, its location and the unit gain.
    Build one from a zero and a pole with :meth:`from_zero_pole`.
    """

    f_hz: float
    phase_deg: float

    default_method = "tustin"  # prewarped at f_c: keeps the maximum phase, its frequency and the unit gain

    def __post_init__(self) -> None:
        _positive(self.f_hz, "f_hz")
        if not -90.0 < float(self.phase_deg) < 90.0:
            raise ValueError(f"phase_deg must lie in (-90, 90) degrees, got {self.phase_deg!r}")

    @classmethod
    def from_zero_pole(cls, zero_hz: float, pole_hz: float) -> Lead:
        """Lead with zero at ``zero_hz`` [Hz] and pole at ``pole_hz`` [Hz] (normalised to unit centre gain)."""
        z = _positive(zero_hz, "zero_hz")
        p = _positive(pole_hz, "pole_hz")
        alpha = p / z
        phase = math.degrees(math.asin((alpha - 1.0) / (alpha + 1.0)))
        return cls(math.sqrt(z * p), phase)

    @property
    def alpha(self) -> float:
        """Pole/zero ratio α = ω_p/ω_z [-]."""
        s = math.sin(math.radians(self.phase_deg))
        return (1.0 + s) / (1.0 - s)

    @property
    def zero_hz(self) -> float:
        """Zero frequency f_c/√α [Hz]."""
        return self.f_hz / math.sqrt(self.alpha)

    @property
    def pole_hz(self) -> float:
        """Pole frequency f_c·√α [Hz]."""
        return self.f_hz * math.sqrt(self.alpha)

    def tf(self) -> control.TransferFunction:
        wz = 2.0 * math.pi * self.zero_hz
        wp = 2.0 * math.pi * self.pole_hz
        g = 1.0 / math.sqrt(self.alpha)
        return control.tf([g / wz, g], [1.0 / wp, 1.0])

    def prewarp_hz(self) -> float | None:
        return float(self.f_hz)


@dataclass(frozen=True)
class Notch(Block):
    """Notch filter N(s) = (s² + 2ζ_z ω_0 s + ω_0²) / (s² + 2ζ ω_0 s + ω_0²),  ζ_z = ζ · 10^(−depth/20).

    Unit gain at DC and at high frequency, |N(jω_0)| = ζ_z/ζ = 10^(−depth/20), phase zero at ω_0.

    Parameters
    ----------
    f_hz : float
        Centre frequency f_0 = ω_0/2π [Hz].
    depth_db : float
        Attenuation at the centre [dB], ≥ 0 (20 means |N(jω_0)| = 0.1).
    zeta : float
        Pole damping ζ [-], which sets the width: the −3 dB band of a deep notch is about 2ζ f_0 wide.

    Notes
    -----
    Default discretisation ``"tustin"`` prewarped at f_0: the discrete notch keeps its centre and
    depth exactly.
    """

    f_hz: float
    depth_db: float
    zeta: float = 0.3

    default_method = "tustin"  # prewarped at f_0: a notch must keep its centre frequency and depth

    def __post_init__(self) -> None:
        _positive(self.f_hz, "f_hz")
        _positive(self.depth_db, "depth_db", allow_zero=True)
        _positive(self.zeta, "zeta")

    def tf(self) -> control.TransferFunction:
        w0 = 2.0 * math.pi * self.f_hz
        zz = self.zeta * 10.0 ** (-self.depth_db / 20.0)
        return control.tf([1.0, 2.0 * zz * w0, w0 * w0], [1.0, 2.0 * self.zeta * w0, w0 * w0])

    def prewarp_hz(self) -> float | None:
        return float(self.f_hz)


@dataclass(frozen=True)
class HPF(Block):
    """High-pass filter H(s) = s / (s + ε) (the modified Smith predictor's HPF).

    Parameters
    ----------
    eps : float
        Cut-off ε [rad/s], ≥ 0 (ε = 0 gives H = 1).

    Notes
    -----
    Default discretisation ``"zoh"`` (exact): a = e^{−εT_s}, b = −expm1(−εT_s)/ε (b = T_s at ε = 0),
    x[k+1] = a x[k] + b u[k], y[k] = u[k] − ε x[k].
    """

    eps: float

    def __post_init__(self) -> None:
        _positive(self.eps, "eps", allow_zero=True)

    def tf(self) -> control.TransferFunction:
        return control.tf([1.0, 0.0], [1.0, float(self.eps)])

    def discrete(self, ts: float, method: str | None = None) -> DiscreteSS:
        ts = _check_ts(ts)
        method = self.default_method if method is None else method
        if method != "zoh":
            return super().discrete(ts, method)
        a, b = zoh_first_order(self.eps, ts)
        return DiscreteSS([[a]], [[b]], [[-self.eps]], [[1.0]], ts)


def zoh_first_order(eps: float, ts: float) -> tuple[float, float]:
    """ZOH-exact coefficients of ẋ = −εx + u: a = e^{−εT_s}, b = −expm1(−εT_s)/ε (b = T_s at ε = 0).

    Parameters
    ----------
    eps : float
        Pole ε [rad/s], ≥ 0.
    ts : float
        Sampling period T_s [s].
    """
    eps = _positive(eps, "eps", allow_zero=True)
    ts = _check_ts(ts)
    a = math.exp(-eps * ts)
    b = ts if eps == 0.0 else -math.expm1(-eps * ts) / eps
    return a, b


@dataclass(frozen=True)
class Series(Block):
    """Series product of blocks, e.g. ``Series((PI(kp, ki), Lead(30, 40), Notch(80, 20, 0.3)))``.

    Parameters
    ----------
    blocks : tuple of Block
        The blocks; the signal flows from ``blocks[0]`` to ``blocks[-1]``.

    Notes
    -----
    :meth:`discrete` discretises each block with its own default method (or the one given) and
    connects the results, so a notch inside a series still keeps its centre frequency.
    """

    blocks: tuple[Block, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        blocks = tuple(self.blocks)
        if not blocks or not all(isinstance(b, Block) for b in blocks):
            raise ValueError("Series needs one or more Block instances")
        object.__setattr__(self, "blocks", blocks)

    def tf(self) -> control.TransferFunction:
        out = self.blocks[0].tf()
        for b in self.blocks[1:]:
            out = out * b.tf()
        return out

    def discrete(self, ts: float, method: str | None = None) -> DiscreteSS:
        return series(*(b.discrete(ts, method) for b in self.blocks))


# ====================================================================== jω forms for the optimiser
# The tuner's NLPs need the blocks' responses at jω with symbolic parameters, in forms that stay smooth
# over the parameters' ranges; they are written here beside the blocks they stand for, and the tests
# check that each equals its block's transfer function.
class CX:
    """A complex number as a (re, im) pair of CasADi expressions (or floats).

    Supports +, −, ×, ÷ with another CX or a real, :meth:`conj`, :meth:`abs2`.
    """

    __slots__ = ("re", "im")

    def __init__(self, re: Any, im: Any = 0.0) -> None:
        self.re = re
        self.im = im

    @staticmethod
    def _c(o: Any) -> CX:
        return o if isinstance(o, CX) else CX(o, 0.0)

    def __add__(self, o: Any) -> CX:
        o = self._c(o)
        return CX(self.re + o.re, self.im + o.im)

    __radd__ = __add__

    def __sub__(self, o: Any) -> CX:
        o = self._c(o)
        return CX(self.re - o.re, self.im - o.im)

    def __rsub__(self, o: Any) -> CX:
        return self._c(o) - self

    def __neg__(self) -> CX:
        return CX(-self.re, -self.im)

    def __mul__(self, o: Any) -> CX:
        if not isinstance(o, CX):
            return CX(self.re * o, self.im * o)
        return CX(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> CX:
        if not isinstance(o, CX):
            return CX(self.re / o, self.im / o)
        d = o.re * o.re + o.im * o.im
        return CX((self.re * o.re + self.im * o.im) / d, (self.im * o.re - self.re * o.im) / d)

    def __rtruediv__(self, o: Any) -> CX:
        return self._c(o) / self

    def conj(self) -> CX:
        """Complex conjugate."""
        return CX(self.re, -self.im)

    def abs2(self) -> Any:
        """|z|²."""
        return self.re * self.re + self.im * self.im

    @staticmethod
    def expj(phi: Any) -> CX:
        """e^{jφ} = cos φ + j sin φ (exact)."""
        return CX(casadi.cos(phi), casadi.sin(phi))

    def to_complex(self) -> complex:
        """Numeric value (for floats / DM)."""
        return complex(float(self.re), float(self.im))


def pi_cx(kp: Any, ki: Any, w: Any) -> CX:
    """PI: k_p + k_i/(jω) = k_p − j k_i/ω."""
    return CX(kp, -ki / w)


def lead_cx(f_hz: Any, phase_rad: Any, w: Any) -> CX:
    """Unit-centre-gain lead (1/√α)(1 + jω/ω_z)/(1 + jω/ω_p), ω_z = ω_c/√α, ω_p = ω_c√α (as :class:`~pneuid.control.blocks.Lead`).

    Written with √α = √((1 + sin φ)/(1 − sin φ)) = (1 + sin φ)/cos φ so that it stays smooth in φ.
    """
    wc = 2.0 * math.pi * f_hz
    sq = (1.0 + casadi.sin(phase_rad)) / casadi.cos(phase_rad)  # √α
    x = w / wc
    return CX(1.0, x * sq) / CX(sq, x)  # (1 + jx√α)/(√α(1 + jx/√α)) = (1 + jx√α)/(√α + jx)


def notch_cx(f_hz: Any, depth_db: Any, zeta: Any, w: Any) -> CX:
    """Notch (s² + 2ζ_z ω_0 s + ω_0²)/(s² + 2ζ ω_0 s + ω_0²), ζ_z = ζ·10^(−depth/20) (as :class:`~pneuid.control.blocks.Notch`)."""
    w0 = 2.0 * math.pi * f_hz
    zz = zeta * casadi.exp(-depth_db * (math.log(10.0) / 20.0))
    re = w0 * w0 - w * w
    return CX(re, 2.0 * zz * w0 * w) / CX(re, 2.0 * zeta * w0 * w)
