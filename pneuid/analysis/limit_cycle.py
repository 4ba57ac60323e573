"""Limit cycles of a loop with one nonlinearity, by the describing function (harmonic balance).

A loop of a linear part G and a memoryless-or-hysteretic nonlinearity ψ in negative feedback,
u = −G·ψ(u), oscillates with u ≈ A sin ωt when the first harmonic balances,

    1 + N(A) · k G(jω) = 0,

with N(A) the describing function of ψ (its first harmonic per unit input amplitude) and k a gain
factor on the linear part (the range of plant gain the loop must survive, e.g. the chambers between
isothermal and adiabatic).  Every nonlinearity here has an N that depends on A only through a
scale-free ratio ρ (backlash: ρ = b/A; relay: ρ = 4F/(πA)), so the balance is a crossing of two
curves in the complex plane: −1/(k G(jω)) over ω and N(ρ) over ρ.  Crossings are found on dense
polylines and refined by Newton's method on (log ω, ρ).

A crossing is a *sustained* (stable) cycle when a slightly larger amplitude makes the
quasi-linear loop decay (Loeb's criterion): with F(A, s) = 1 + N(A) k G(s) and ∂F/∂s = −j ∂F/∂ω on
the imaginary axis, the real part of the characteristic root moves by Δσ/ΔA = Im(F_A / F_ω), so the
cycle is stable when Im(F_A / F_ω) < 0 (docs/design.md §9.9).

The describing functions are the textbook ones (Gelb & Vander Velde), checked against the first
Fourier harmonic of the operator itself (:func:`describing_function_numeric`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Backlash",
    "Relay",
    "describing_function_numeric",
    "LimitCycle",
    "LimitCycleResult",
    "find_limit_cycles",
]


# ====================================================================== nonlinearities
@dataclass(frozen=True)
class Backlash:
    """A play (backlash) operator of total width ``band``: the output follows the input once the
    input has moved ``band``/2 past it, and holds otherwise — a valve's hysteresis on its command.

    Parameters
    ----------
    band : float
        Total width 2b of the play, in the input's unit (e.g. the hysteresis band of a valve's
        command expressed in the loop's signal).
    """

    band: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.band) and self.band > 0.0):
            raise ValueError(f"backlash band must be a positive number, got {self.band!r}")

    name = "backlash"

    def rho_range(self) -> tuple[float, float]:
        """Range of ρ = b/A for which a cycle exists (A > b)."""
        return 1e-6, 1.0 - 1e-6

    def df_rho(self, rho: Any) -> np.ndarray:
        """N as a function of ρ = b/A ∈ (0, 1), b = band/2."""
        r = np.asarray(rho, dtype=float)
        a = 1.0 - 2.0 * r
        re = (0.5 * np.pi + np.arcsin(a) + 2.0 * a * np.sqrt(np.clip(r * (1.0 - r), 0.0, None))) / np.pi
        im = -(4.0 * r / np.pi) * (1.0 - r)
        return re + 1j * im

    def amplitude(self, rho: float) -> float:
        """Input amplitude A for ρ."""
        return 0.5 * self.band / rho

    def rho(self, amplitude: float) -> float:
        """ρ for input amplitude A."""
        return 0.5 * self.band / amplitude

    def describing_function(self, amplitude: Any) -> np.ndarray:
        """N(A) [−] for input amplitudes A (0 for A ≤ b: the output does not move)."""
        A = np.atleast_1d(np.asarray(amplitude, dtype=float))
        out = np.zeros(A.shape, dtype=complex)
        ok = A > 0.5 * self.band
        out[ok] = self.df_rho(0.5 * self.band / A[ok])
        return out

    def apply(self, u: np.ndarray, y0: float = 0.0) -> np.ndarray:
        """The operator on a sampled input (for checks and simulation)."""
        b = 0.5 * self.band
        y = np.empty_like(np.asarray(u, dtype=float))
        cur = y0
        for k, v in enumerate(np.asarray(u, dtype=float)):
            cur = min(max(cur, v - b), v + b)
            y[k] = cur
        return y


@dataclass(frozen=True)
class Relay:
    """An ideal relay of level F: ψ(u) = F·sign(u) — Coulomb friction F_c acting on velocity.

    Parameters
    ----------
    level : float
        F, in the output's unit (e.g. the Coulomb force F_c [N]).
    """

    level: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.level) and self.level > 0.0):
            raise ValueError(f"relay level must be a positive number, got {self.level!r}")

    name = "relay"

    def rho_range(self) -> tuple[float, float]:
        """Range of ρ = 4F/(πA) scanned (any positive value is possible)."""
        return 1e-6, 1e6

    def df_rho(self, rho: Any) -> np.ndarray:
        """N = ρ (real)."""
        return np.asarray(rho, dtype=float) + 0j

    def amplitude(self, rho: float) -> float:
        """Input amplitude A for ρ."""
        return 4.0 * self.level / (math.pi * rho)

    def rho(self, amplitude: float) -> float:
        """ρ for input amplitude A."""
        return 4.0 * self.level / (math.pi * amplitude)

    def describing_function(self, amplitude: Any) -> np.ndarray:
        """N(A) = 4F/(πA)."""
        A = np.atleast_1d(np.asarray(amplitude, dtype=float))
        return (4.0 * self.level / (np.pi * A)) + 0j

    def apply(self, u: np.ndarray, y0: float = 0.0) -> np.ndarray:
        """The operator on a sampled input."""
        return self.level * np.sign(np.asarray(u, dtype=float))


def describing_function_numeric(nonlinearity: Any, amplitude: float, samples: int = 4096) -> complex:
    """First harmonic of ``nonlinearity.apply`` driven by A sin θ, per unit A (two periods, the second kept).

    Parameters
    ----------
    nonlinearity : Backlash or Relay
        Any object with ``apply(u)``.
    amplitude : float
        A, in the input's unit.
    samples : int
        Samples per period.
    """
    th = np.linspace(0.0, 4.0 * np.pi, 2 * samples, endpoint=False)
    y = nonlinearity.apply(amplitude * np.sin(th))[samples:]
    t = th[samples:]
    b1 = 2.0 * np.mean(y * np.sin(t))
    a1 = 2.0 * np.mean(y * np.cos(t))
    return complex(b1, a1) / amplitude


# ====================================================================== harmonic balance
@dataclass(frozen=True)
class LimitCycle:
    """One predicted oscillation.

    Attributes
    ----------
    omega_rad_s : float
        ω [rad/s].
    amplitude : float
        A: amplitude of the nonlinearity's input, in its unit.
    rho : float
        The scale-free ratio of the describing function at A.
    stable : bool
        Loeb's criterion: True for a sustained cycle, False for an unstable one (a threshold: below
        it oscillations decay, above it they grow to a larger cycle or diverge).
    gain_at_nonlinearity : complex
        G(jω) at the cycle (output of the nonlinearity to its input, times k).
    observed_amplitude : float or None
        Amplitude of a signal the caller observes at the cycle (e.g. the chamber pressure [Pa]),
        when it was computed.
    observed_unit : str
        Unit of ``observed_amplitude``.
    """

    omega_rad_s: float
    amplitude: float
    rho: float
    stable: bool
    gain_at_nonlinearity: complex
    observed_amplitude: float | None = None
    observed_unit: str = ""

    @property
    def frequency_Hz(self) -> float:
        """ω/2π [Hz]."""
        return self.omega_rad_s / (2.0 * math.pi)

    def to_dict(self) -> dict[str, Any]:
        """Plain values."""
        d: dict[str, Any] = {"frequency_Hz": self.frequency_Hz, "amplitude": self.amplitude, "rho": self.rho,
                             "stable": self.stable}
        if self.observed_amplitude is not None:
            d["observed_amplitude"] = self.observed_amplitude
            d["observed_unit"] = self.observed_unit
        return d


@dataclass(frozen=True)
class LimitCycleResult:
    """Result of :func:`find_limit_cycles`.

    Attributes
    ----------
    label : str
        The loop and nonlinearity it describes.
    nonlinearity : str
        ``"backlash"`` or ``"relay"``.
    gain : float
        The factor k on the linear part.
    cycles : tuple of LimitCycle
        Every crossing found, lowest frequency first.
    clearance : float
        Smallest distance between the two loci (−1/(kG) and N), normalised by |N| there: 0 when
        they cross, small when a little more gain or phase lag would make them cross.
    omega : numpy.ndarray
        The frequency grid scanned [rad/s].
    """

    label: str
    nonlinearity: str
    gain: float
    cycles: tuple[LimitCycle, ...]
    clearance: float
    omega: np.ndarray = field(repr=False)

    @property
    def sustained(self) -> tuple[LimitCycle, ...]:
        """The stable (self-sustained) cycles."""
        return tuple(c for c in self.cycles if c.stable)

    @property
    def hunts(self) -> bool:
        """True when the loop is predicted to sustain an oscillation."""
        return bool(self.sustained)

    def report(self) -> str:
        """One line per cycle, or the clearance when there is none."""
        head = f"{self.label} ({self.nonlinearity}, gain ×{self.gain:g})"
        if not self.cycles:
            return f"{head}: no limit cycle predicted (clearance {self.clearance:.2f})"
        lines = [f"{head}: {len(self.sustained)} sustained limit cycle(s) predicted"]
        for c in self.cycles:
            kind = "sustained" if c.stable else "unstable (a threshold)"
            obs = "" if c.observed_amplitude is None else f", {c.observed_amplitude:.4g} {c.observed_unit}"
            lines.append(f"  {c.frequency_Hz:7.2f} Hz, input amplitude {c.amplitude:.4g}{obs}: {kind}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """Plain values (JSON)."""
        return {"label": self.label, "nonlinearity": self.nonlinearity, "gain": self.gain,
                "hunts": self.hunts, "clearance": self.clearance,
                "cycles": [c.to_dict() for c in self.cycles]}


def _segment_crossings(p: np.ndarray, q: np.ndarray) -> list[tuple[int, int, float, float]]:
    """Crossings of polylines p and q (complex): (i, j, s, t) with p_i + s(p_{i+1} − p_i) = q_j + t(…)."""
    pa, d1 = p[:-1, None], (p[1:] - p[:-1])[:, None]
    qa, d2 = q[None, :-1], (q[1:] - q[:-1])[None, :]
    den = d1.real * d2.imag - d1.imag * d2.real
    w = qa - pa
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w.real * d2.imag - w.imag * d2.real) / den
        t = (w.real * d1.imag - w.imag * d1.real) / den
    hit = np.isfinite(s) & (s >= 0) & (s < 1) & (t >= 0) & (t < 1)
    return [(int(i), int(j), float(s[i, j]), float(t[i, j])) for i, j in zip(*np.nonzero(hit))]


def find_limit_cycles(G: Callable[[np.ndarray], np.ndarray], nonlinearity: Any, omega: Any, *,
                      gain: float = 1.0, label: str = "loop", rho_points: int = 200) -> LimitCycleResult:
    """Limit cycles of 1 + N(A)·k·G(jω) = 0.

    Parameters
    ----------
    G : callable
        ω [rad/s] ↦ G(jω), the linear part from the nonlinearity's output to its input with the
        feedback sign taken out (u = −G ψ(u)); for a sampled loop, G(e^{jωT_s}).
    nonlinearity : Backlash or Relay
        ψ.
    omega : array_like
        Increasing frequencies [rad/s] to scan (dense enough to resolve G's phase).
    gain : float
        k, a factor on G.
    label : str
        Name in reports.
    rho_points : int
        Points of the describing function's locus.
    """
    w = np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size < 3 or np.any(np.diff(w) <= 0) or w[0] <= 0:
        raise ValueError("omega must be an increasing array of at least 3 positive frequencies")
    if not (math.isfinite(gain) and gain > 0):
        raise ValueError(f"gain must be a positive number, got {gain!r}")
    Gw = gain * np.asarray(G(w), dtype=complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = -1.0 / Gw
    lo, hi = nonlinearity.rho_range()
    rho = np.geomspace(lo, hi, rho_points) if hi / lo > 1e3 else np.linspace(lo, hi, rho_points)
    N = nonlinearity.df_rho(rho)

    finite = np.isfinite(z)
    cycles: list[LimitCycle] = []
    if np.count_nonzero(finite) >= 2:
        zi = np.where(finite, z, np.nan + 0j)
        for i, j, s, t in _segment_crossings(zi, N):
            lw0 = math.log(w[i]) + s * (math.log(w[i + 1]) - math.log(w[i]))
            r0 = rho[j] + t * (rho[j + 1] - rho[j])
            sol = _refine(G, nonlinearity, gain, lw0, r0, lo, hi)
            if sol is None:
                continue
            lw, r = sol
            om = math.exp(lw)
            if any(abs(c.omega_rad_s - om) <= 1e-6 * om for c in cycles):
                continue
            cycles.append(LimitCycle(om, nonlinearity.amplitude(r), r,
                                     _loeb_stable(G, nonlinearity, gain, om, r),
                                     complex(gain * G(np.array([om]))[0])))
    cycles.sort(key=lambda c: c.omega_rad_s)
    # Clearance: smallest |z − N| / |N| over both loci (0 when they cross).
    if cycles:
        clearance = 0.0
    else:
        zf = z[finite]
        if zf.size == 0:
            clearance = math.inf
        else:
            d = np.abs(zf[:, None] - N[None, :]) / np.maximum(np.abs(N[None, :]), 1e-12)
            clearance = float(np.min(d))
    return LimitCycleResult(label, nonlinearity.name, float(gain), tuple(cycles), clearance, w)


def _balance(G: Callable[[np.ndarray], np.ndarray], nl: Any, gain: float, lw: float, r: float) -> complex:
    return complex(1.0 + nl.df_rho(np.array([r]))[0] * gain * G(np.array([math.exp(lw)]))[0])


def _refine(G: Callable[[np.ndarray], np.ndarray], nl: Any, gain: float, lw: float, r: float,
            lo: float, hi: float) -> tuple[float, float] | None:
    """Newton on (log ω, ρ) for F = 0 from a polyline crossing; None when it does not converge."""
    for _ in range(50):
        f = _balance(G, nl, gain, lw, r)
        if abs(f) < 1e-10:
            return lw, r
        hw, hr = 1e-6, 1e-6 * max(r, 1e-6)
        fw = (_balance(G, nl, gain, lw + hw, r) - f) / hw
        fr = (_balance(G, nl, gain, lw, r + hr) - f) / hr
        J = np.array([[fw.real, fr.real], [fw.imag, fr.imag]])
        try:
            dlw, dr = np.linalg.solve(J, [-f.real, -f.imag])
        except np.linalg.LinAlgError:
            return None
        step = 1.0
        while step > 1e-4:  # keep ρ inside its range
            rn = r + step * dr
            if lo <= rn <= hi:
                break
            step *= 0.5
        lw, r = lw + step * dlw, r + step * dr
    return (lw, r) if abs(_balance(G, nl, gain, lw, r)) < 1e-7 else None


def _loeb_stable(G: Callable[[np.ndarray], np.ndarray], nl: Any, gain: float, omega: float, r: float) -> bool:
    """Loeb's criterion: Im(F_A / F_ω) < 0 means a larger amplitude decays (a sustained cycle)."""
    A = nl.amplitude(r)
    hA, hw = 1e-6 * A, 1e-6 * omega

    def F(a: float, om: float) -> complex:
        n = nl.df_rho(np.array([nl.rho(a)]))[0]
        return complex(1.0 + n * gain * G(np.array([om]))[0])

    FA = (F(A + hA, omega) - F(A - hA, omega)) / (2 * hA)
    Fw = (F(A, omega + hw) - F(A, omega - hw)) / (2 * hw)
    return bool((FA / Fw).imag < 0.0)
