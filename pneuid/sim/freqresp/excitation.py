"""Excitation design of the frequency-response measurement: odd log-spaced DFT lines and a low-crest multisine.

See :mod:`pneuid.sim.freqresp` for the experiment these signals drive.
"""

from __future__ import annotations

import math

import numpy as np

from pneuid.errors import InputError

__all__ = ["PHASES", "FreqRespArgumentError", "multisine_lines", "schroeder_phases", "multisine"]

PHASES = ("schroeder", "random")


class FreqRespArgumentError(InputError, ValueError):
    """An argument of the measurement is out of range (a :class:`ValueError` and a :class:`~pneuid.errors.InputError`)."""

    def __init__(self, name: str, problem: str) -> None:
        super().__init__("freqresp", name, problem)


def multisine_lines(f_min_hz: float, f_max_hz: float, n_lines: int, n_period: int, ts_s: float,
                    odd: bool = True) -> np.ndarray:
    """DFT bins k of a logarithmic line grid, f_k = k/(N_p·T_s).

    The lines are ``n_lines`` log-spaced frequencies from ``f_min_hz`` to ``f_max_hz`` rounded to the
    bins of a period of ``n_period`` samples (odd bins only with ``odd``); where rounding merges
    neighbours the grid is made denser until ``n_lines`` distinct bins are found or every allowed
    bin in the band is taken.

    Parameters
    ----------
    f_min_hz, f_max_hz : float
        Band [Hz]; lines lie in [f_min_hz, f_max_hz] (the first allowed bin at or above f_min_hz).
    n_lines : int
        Wanted number of lines (at least 1).
    n_period : int
        Samples per period N_p.
    ts_s : float
        Sample time T_s [s].
    odd : bool
        Only odd bins (odd multisine).

    Returns
    -------
    numpy.ndarray of int
        Increasing bins k (1 ≤ k < N_p/2): ``n_lines`` of them, occasionally one more where the
        rounding of the densified grid jumps, or every allowed bin if the band holds fewer.

    Raises
    ------
    FreqRespArgumentError
        If the band is empty on the grid or above the Nyquist frequency.
    """
    if not (math.isfinite(f_min_hz) and math.isfinite(f_max_hz) and 0.0 < f_min_hz < f_max_hz):
        raise FreqRespArgumentError("f_min_hz", f"needs 0 < f_min_hz < f_max_hz, got {f_min_hz}, {f_max_hz}")
    if f_max_hz >= 0.5 / ts_s:
        raise FreqRespArgumentError("f_max_hz", f"must lie below the Nyquist frequency {0.5 / ts_s:g} Hz")
    if int(n_lines) < 1:
        raise FreqRespArgumentError("n_lines", "must be at least 1")
    df = 1.0 / (n_period * ts_s)
    lo = int(math.ceil(f_min_hz / df - 1e-9))
    hi = int(math.floor(f_max_hz / df + 1e-9))
    if odd:
        lo += 1 - lo % 2
        hi -= 1 - hi % 2
    lo = max(lo, 1)
    hi = min(hi, (n_period - 1) // 2)
    if hi < lo:
        raise FreqRespArgumentError("f_min_hz", f"no {'odd ' if odd else ''}DFT line of {df:g} Hz spacing "
                                    f"lies in [{f_min_hz:g}, {f_max_hz:g}] Hz")
    allowed = np.arange(lo, hi + 1, 2 if odd else 1)
    if n_lines >= allowed.size:
        return allowed
    if n_lines == 1:
        return allowed[:1]
    k = allowed[:0]
    for m in range(n_lines, 50 * n_lines):
        target = np.logspace(math.log10(lo), math.log10(hi), m)
        idx = np.searchsorted(allowed, target)
        idx = np.clip(idx, 1, allowed.size - 1)
        nearer_left = np.abs(allowed[idx - 1] - target) <= np.abs(allowed[idx] - target)
        k = np.unique(np.where(nearer_left, allowed[idx - 1], allowed[idx]))
        if k.size >= n_lines:
            break
    return k.astype(int)


def schroeder_phases(n_lines: int) -> np.ndarray:
    """Schroeder phases φ_i = −π i(i − 1)/F [rad] of F equal-amplitude lines (i = 1 … F)."""
    i = np.arange(1, n_lines + 1, dtype=float)
    return -np.pi * i * (i - 1.0) / n_lines


def _period_signal(lines: np.ndarray, n_period: int, phases: np.ndarray, amps: np.ndarray | None = None) -> np.ndarray:
    X = np.zeros(n_period // 2 + 1, dtype=complex)
    X[lines] = (1.0 if amps is None else amps) * np.exp(1j * phases)
    return np.fft.irfft(X, n_period) * n_period / 2.0  # Σ cos(2π k n/N_p + φ_k)


def multisine(lines: np.ndarray, n_period: int, peak: float, *, phases: str | np.ndarray = "schroeder",
              seed: int = 0, crest_iterations: int = 200, clip_level: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """One period of an equal-amplitude multisine u[n] = a Σ_k cos(2π k n/N_p + φ_k).

    Parameters
    ----------
    lines : array of int
        Excited DFT bins k.
    n_period : int
        Samples per period N_p.
    peak : float
        max |u| of the result (same unit as the signal, here N).
    phases : "schroeder", "random" or array
        Initial phases: Schroeder's, uniformly random from ``seed``, or given [rad].
    seed : int
        Seed of the random phases.
    crest_iterations : int
        Iterations of crest-factor reduction by clipping (clip at ``clip_level``·peak, keep the
        phases of the excited lines, restore their amplitudes); 0 keeps the initial phases.
    clip_level : float
        Relative clip level of those iterations, in (0, 1).

    Returns
    -------
    u : numpy.ndarray, shape (N_p,)
        One period, scaled to ``peak``.
    phases : numpy.ndarray
        The final phases φ_k [rad].
    """
    lines = np.asarray(lines, dtype=int)
    if isinstance(phases, str):
        if phases == "schroeder":
            phi = schroeder_phases(lines.size)
        elif phases == "random":
            phi = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, lines.size)
        else:
            raise FreqRespArgumentError("phases", f"must be one of {', '.join(PHASES)}, got {phases!r}")
    else:
        phi = np.asarray(phases, dtype=float).ravel()
        if phi.size != lines.size:
            raise FreqRespArgumentError("phases", f"needs {lines.size} values, got {phi.size}")
    if not 0.0 < clip_level < 1.0:
        raise FreqRespArgumentError("clip_level", "must lie in (0, 1)")
    best_phi = phi
    u = _period_signal(lines, n_period, phi)
    best_peak = float(np.max(np.abs(u)))
    for _ in range(int(crest_iterations)):
        c = float(np.max(np.abs(u)))
        phi = np.angle(np.fft.rfft(np.clip(u, -clip_level * c, clip_level * c))[lines])
        u = _period_signal(lines, n_period, phi)
        p = float(np.max(np.abs(u)))
        if p < best_peak:
            best_peak, best_phi = p, phi
    u = _period_signal(lines, n_period, best_phi)
    return u * (peak / best_peak), best_phi
