"""Spectral estimation of the frequency-response measurement: line spectra per period and the ratio of their means."""

from __future__ import annotations

import numpy as np

from pneuid.sim.freqresp.excitation import FreqRespArgumentError

__all__ = ["line_spectra", "ratio_estimate"]


def line_spectra(signal: np.ndarray, lines: np.ndarray, n_period: int, periods: int, start: int = 0) -> np.ndarray:
    """DFT at ``lines`` of each of ``periods`` consecutive records of ``n_period`` samples.

    Parameters
    ----------
    signal : array_like, shape (N,)
        Samples; records start at ``start`` (the settling samples before it are discarded).
    lines : array of int
        DFT bins k.
    n_period, periods, start : int
        Record length N_p, number of records P, first sample.

    Returns
    -------
    numpy.ndarray, shape (P, n_lines), complex
        Complex amplitudes: a cosine A cos(2π k n/N_p + φ) gives A e^{jφ} (for a record starting
        at n = 0).
    """
    x = np.asarray(signal, dtype=float).ravel()
    stop = start + periods * n_period
    if start < 0 or stop > x.size:
        raise FreqRespArgumentError("periods", f"the record needs {stop} samples, the signal has {x.size}")
    rec = x[start:stop].reshape(periods, n_period)
    return np.fft.rfft(rec, axis=1)[:, np.asarray(lines, dtype=int)] * (2.0 / n_period)


def ratio_estimate(Y: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """H = Ȳ/Ū from per-period spectra, with its first-order standard error.

    Parameters
    ----------
    Y, U : array_like, shape (P, n_lines), complex
        Spectra of output and input per period (P ≥ 1).

    Returns
    -------
    H : numpy.ndarray, complex
        Ratio of the period means.
    std : numpy.ndarray, float
        Standard error of H (absolute, same unit as H); nan with a single period.
    """
    Y = np.atleast_2d(np.asarray(Y, dtype=complex))
    U = np.atleast_2d(np.asarray(U, dtype=complex))
    if Y.shape != U.shape:
        raise ValueError(f"Y and U must have the same shape, got {Y.shape} and {U.shape}")
    P = Y.shape[0]
    Ym, Um = Y.mean(axis=0), U.mean(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        H = Ym / Um
        if P < 2:
            return H, np.full(H.shape, np.nan)
        dY, dU = Y - Ym, U - Um
        n = P * (P - 1.0)
        vY = np.sum(np.abs(dY) ** 2, axis=0) / n
        vU = np.sum(np.abs(dU) ** 2, axis=0) / n
        cYU = np.sum(dY * np.conj(dU), axis=0) / n
        rel = vY / np.abs(Ym) ** 2 + vU / np.abs(Um) ** 2 - 2.0 * np.real(cYU / (Ym * np.conj(Um)))
        std = np.abs(H) * np.sqrt(np.maximum(rel, 0.0))
    return H, std
