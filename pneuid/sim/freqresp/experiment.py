"""Frequency responses of the closed loops measured on the nonlinear simulator (Fig. 12, Fig. 13).

The stage is held at the operating point (mid-stroke, x_ref = 0) by its own position loop, and a
small excitation r = ``f_exc_N`` is added to the force command at the output of the position
controller:

    f_ref = f_fb + M·a_ref + r,   f_fb = C_fb^x (x_ref − x_m),   a_ref = 0 here.

From the logged signals at the excited frequencies the following responses are formed (all
dimensionless but the last):

``pressure_loop``
    f̂/f_ref with f̂ = (P1,m − P2,m)·A from the *measured* pressures, eq. (10) of the paper; its
    −90° phase crossover is the paper's pressure bandwidth (Table I).
``position_open_loop``
    L_x = −F_fb/F_ref, the return ratio of the position loop broken at the force command (the
    injection point). Gain and phase margins come from it (Table II).
``position_closed_loop``
    T = −F_fb/R = L_x/(1 + L_x), the complementary sensitivity at the same point. For this
    single-input single-output loop T is also x_m/x_ref of the position loop *without* the
    trajectory feedforward (the feedforward M·a_ref and (9) act only on a moving reference); its
    −3 dB frequency is the position bandwidth.
``sensitivity``
    S = F_ref/R = 1/(1 + L_x).
``position_plant``
    G = X_m/F_ref [m/N], the plant the position controller sees (pressure loops and stage), so that
    L_x = C_fb^x·G.

Excitation
----------
``method="multisine"``: one period of N_p = 1/(Δf·T_s) samples holds lines k·Δf on a logarithmic
grid rounded to the DFT bins (odd k only by default, so that even-order distortions fall on
unexcited bins), equal amplitudes, Schroeder (or seeded random) phases refined by iterative
clipping to a low crest factor, scaled to the requested peak. The record is ``settle_s`` of
transient (discarded) and then ``periods`` whole periods. ``method="stepped"``: one run per line
with a single sine of the same peak at that line, the same record length and analysis; slower, a
cross-check.

Estimation
----------
Per period p and excited bin k the DFTs Y_p(k) of every signal are taken; the response between two
signals is the ratio of the period means Ȳ/Ū (the errors-in-variables estimator of a periodic
excitation: consistent with noise on both signals, unlike the mean of per-period ratios). Its
standard deviation is the first-order propagation of the between-period scatter,

    σ_H² = |H|² (σ_Y²/|Ȳ|² + σ_U²/|Ū|² − 2 Re(σ_YU/(Ȳ Ū*))),

with σ² the sample variances of the period means (so σ_H is the standard error of H; σ_H/|H| is
the standard deviation of ln|H| and, in rad, of the phase). Crossovers (−90° of f̂/f_ref, −3 dB of
T, the gain and phase crossovers of L_x) are found by linear interpolation in log-frequency of the
unwrapped phase [deg] and of the magnitude [dB] between neighbouring lines.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.io import to_plain
from pneuid.margins import Margins
from pneuid.sim.interface import Controller

if TYPE_CHECKING:
    from pneuid.control.cascade import CascadeSpec

__all__ = [
    "RESPONSES",
    "FreqRespArgumentError",
    "MeasuredFRF",
    "MeasuredMargins",
    "MeasuredBandwidths",
    "multisine_lines",
    "schroeder_phases",
    "multisine",
    "line_spectra",
    "ratio_estimate",
    "phase_crossover_hz",
    "magnitude_crossover_hz",
    "loop_margins",
    "measure_frequency_response",
    "plot_bode",
    "plot_pressure_loop",
    "plot_position_loop",
    "run_freqresp",
]

RESPONSES: dict[str, str] = {
    "pressure_loop": "f̂/f_ref, f̂ = (P1,m − P2,m)·A (10) [-]",
    "position_open_loop": "L_x = −F_fb/F_ref, position loop broken at the force command [-]",
    "position_closed_loop": "T = −F_fb/F_exc = L_x/(1 + L_x) (= x/x_ref without trajectory feedforward) [-]",
    "sensitivity": "S = F_ref/F_exc = 1/(1 + L_x) [-]",
    "position_plant": "G = X_m/F_ref, pressure loops and stage as seen by C_fb^x [m/N]",
}
"""The measured responses of :class:`MeasuredFRF` and what they are."""

METHODS = ("multisine", "stepped")
PHASES = ("schroeder", "random")
CSV_NAME = "freqresp.csv"
JSON_NAME = "freqresp.json"
FORMAT = "pneuid.freqresp"


class FreqRespArgumentError(InputError, ValueError):
    """An argument of the measurement is out of range (a :class:`ValueError` and a :class:`~pneuid.errors.InputError`)."""

    def __init__(self, name: str, problem: str) -> None:
        super().__init__("freqresp", name, problem)


# ============================================================================ excitation design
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


# ============================================================================ spectral estimation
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


# ============================================================================ crossings
def _unwrapped_deg(H: np.ndarray, low: float = -180.0) -> np.ndarray:
    """Phase [deg] unwrapped along the lines, the first value in (low, low + 360]."""
    ph = np.degrees(np.unwrap(np.angle(H)))
    if ph.size:
        ph = ph - 360.0 * np.ceil((ph[0] - low - 360.0) / 360.0)
    return ph


def _interp_at(logf: np.ndarray, y: np.ndarray, i: int, x: float) -> float:
    t = (x - logf[i]) / (logf[i + 1] - logf[i])
    return float(y[i] + t * (y[i + 1] - y[i]))


def _crossings(logf: np.ndarray, y: np.ndarray, level: float) -> list[tuple[int, float, int]]:
    """Crossings of ``level`` by y: (i, log10 f, direction ±1) between lines i and i + 1, linear in log f.

    A value exactly at the level counts once, as the right end of the segment before it (or at the
    first line).
    """
    out: list[tuple[int, float, int]] = []
    d = np.asarray(y, dtype=float) - level
    for i in range(len(d) - 1):
        a, b = d[i], d[i + 1]
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        if i == 0 and a == 0.0 and b != 0.0:
            out.append((0, float(logf[0]), 1 if b > 0 else -1))
        elif a * b < 0.0:
            out.append((i, float(logf[i] + a / (a - b) * (logf[i + 1] - logf[i])), 1 if b > 0 else -1))
        elif b == 0.0 and a != 0.0:
            out.append((i, float(logf[i + 1]), 1 if a < 0 else -1))
    return out


MeasuredMargins = Margins
"""The margins of a measured loop: :class:`pneuid.margins.Margins` (one type and one definition for design and measurement)."""


@dataclass(frozen=True)
class MeasuredBandwidths:
    """Bandwidths of the measured closed loops.

    Attributes
    ----------
    pressure_hz : float
        First −90° crossing of the unwrapped phase of f̂/f_ref [Hz] (the paper's pressure bandwidth,
        Table I); nan if the phase stays above −90° in the band or starts below it.
    position_hz : float
        First frequency where |T| falls below 1/√2 (−3 dB re the unit DC gain of the integrating
        loop) [Hz]; nan if it does not within the band or is below it at the lowest line.
    """

    pressure_hz: float
    position_hz: float

    def as_dict(self) -> dict[str, float | None]:
        return {"pressure_hz": _finite_or_none(self.pressure_hz), "position_hz": _finite_or_none(self.position_hz)}


def _finite_or_none(x: Any) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def phase_crossover_hz(f_hz: np.ndarray, H: np.ndarray, phase_deg: float = -90.0) -> float:
    """First downward crossing of ``phase_deg`` by the phase of measured H (unwrapped from its principal value at the lowest line) [Hz]."""
    logf = np.log10(f_hz)
    ph = _unwrapped_deg(H, -180.0)
    if ph.size < 2 or ph[0] <= phase_deg:
        return math.nan
    for _i, x, direction in _crossings(logf, ph, phase_deg):
        if direction < 0:
            return float(10.0 ** x)
    return math.nan


def magnitude_crossover_hz(f_hz: np.ndarray, H: np.ndarray, level_db: float = -3.0103) -> float:
    """First downward crossing of ``level_db`` by 20 log10 |H| (interpolated in log frequency) [Hz]."""
    logf = np.log10(f_hz)
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(np.abs(H))
    if db.size < 2 or db[0] <= level_db:
        return math.nan
    for _i, x, direction in _crossings(logf, db, level_db):
        if direction < 0:
            return float(10.0 ** x)
    return math.nan


def loop_margins(f_hz: np.ndarray, L: np.ndarray) -> MeasuredMargins:
    """Gain and phase margins of a loop gain L measured at ``f_hz`` (interpolated in log frequency).

    Phase crossovers are where the unwrapped phase passes an odd multiple of 180°; gain
    crossovers where |L| passes 0 dB. Between two lines phase [deg] and magnitude [dB] are linear in
    log10 f.  The reported margins follow the one definition of docs/design.md §8
    (:meth:`pneuid.margins.Margins.from_crossings`, as for a design loop).
    """
    f = np.asarray(f_hz, dtype=float)
    L = np.asarray(L, dtype=complex)
    logf = np.log10(f)
    ph = _unwrapped_deg(L, -360.0)
    with np.errstate(divide="ignore"):
        db = 20.0 * np.log10(np.abs(L))
    pcs: list[tuple[float, float]] = []
    if ph.size:
        levels = 180.0 + 360.0 * np.arange(math.floor((np.min(ph) - 180.0) / 360.0), math.ceil((np.max(ph) - 180.0) / 360.0) + 1)
        for level in levels:
            for i, x, _d in _crossings(logf, ph, float(level)):
                pcs.append((float(10.0 ** x), -_interp_at(logf, db, min(i, len(f) - 2), x)))
        pcs.sort()
    gcs: list[tuple[float, float]] = []
    for i, x, _d in _crossings(logf, db, 0.0):
        phase = _interp_at(logf, ph, i, x)
        gcs.append((float(10.0 ** x), float(np.remainder(phase, 360.0) - 180.0)))
    dist = np.abs(1.0 + L)
    k = int(np.argmin(dist)) if dist.size else 0
    return Margins.from_crossings([x for x, _ in pcs], [g for _, g in pcs], [x for x, _ in gcs], [p for _, p in gcs],
                                  stability_margin=float(dist[k]) if dist.size else math.nan,
                                  stability_margin_hz=float(f[k]) if dist.size else math.nan, source="measured")


# ============================================================================ the result
SATURATION_TOL_V = 1e-6
"""A command within this of its valve's saturation voltage [V] counts as saturated."""


def saturation_warning(counts: Mapping[str, int], n_samples: int) -> str:
    """One warning line: which valve commands saturated in how many of ``n_samples`` analysed samples."""
    worst = sorted(((k, n) for n, k in counts.items() if k), reverse=True)
    which = ", ".join(f"{n} {100.0 * k / max(n_samples, 1):.2g} %" for k, n in worst)
    return (f"valve commands saturated during the excitation ({which} of {n_samples} analysed samples): "
            "the response measured is that of a saturating loop, not the linear one; lower the amplitude")


@dataclass(eq=False)
class MeasuredFRF:
    """Frequency responses measured on the simulator at the excited lines.

    Attributes
    ----------
    f_hz : numpy.ndarray
        Excited frequencies [Hz].
    pressure_loop, position_open_loop, position_closed_loop, sensitivity, position_plant : numpy.ndarray
        Complex responses at ``f_hz`` (see :data:`RESPONSES`).
    pressure_loop_std, position_open_loop_std, position_closed_loop_std, sensitivity_std, position_plant_std : numpy.ndarray
        Their standard errors (absolute, same unit; σ/|H| is the standard deviation of ln|H| and of
        the phase in rad).
    method : str
        "multisine" or "stepped".
    settings : dict
        How it was measured (lines, amplitude, periods, settling, resolution, seed, ...).
    meta : dict
        What was seen (pressure excursions [Pa], force command peak [N], controller, ...).
    spectra : dict, optional
        Per-period line spectra of the signals ``r``, ``f_ref``, ``f_hat``, ``f_fb``, ``x``
        (shape (P, n_lines) for multisine; not saved).
    source : Path, optional
        The folder :meth:`load` read it from (:meth:`save` refuses to write over those files).
    """

    f_hz: np.ndarray
    pressure_loop: np.ndarray
    pressure_loop_std: np.ndarray
    position_open_loop: np.ndarray
    position_open_loop_std: np.ndarray
    position_closed_loop: np.ndarray
    position_closed_loop_std: np.ndarray
    sensitivity: np.ndarray
    sensitivity_std: np.ndarray
    position_plant: np.ndarray
    position_plant_std: np.ndarray
    method: str = "multisine"
    settings: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    spectra: dict[str, np.ndarray] | None = field(default=None, repr=False)
    source: Path | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ views
    @property
    def omega(self) -> np.ndarray:
        """Excited frequencies ω = 2π f [rad/s]."""
        return 2.0 * np.pi * self.f_hz

    @property
    def frequency(self) -> np.ndarray:
        """Alias of :attr:`omega` (python-control naming)."""
        return self.omega

    def response(self, name: str) -> np.ndarray:
        """The complex response ``name`` (a key of :data:`RESPONSES`)."""
        if name not in RESPONSES:
            raise KeyError(f"unknown response {name!r} (one of {', '.join(RESPONSES)})")
        return getattr(self, name)

    def std(self, name: str) -> np.ndarray:
        """Standard error of the response ``name``."""
        self.response(name)
        return getattr(self, f"{name}_std")

    def magnitude_db(self, name: str) -> np.ndarray:
        """20 log10 |H| [dB] of the response ``name``."""
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.response(name)))

    def phase_deg(self, name: str) -> np.ndarray:
        """Unwrapped phase [deg]; the loop gain starts in (−360°, 0], the others in (−180°, 180]."""
        return _unwrapped_deg(self.response(name), -360.0 if name == "position_open_loop" else -180.0)

    def to_frd(self, name: str = "pressure_loop") -> Any:
        """The response ``name`` as a ``control.FrequencyResponseData`` (ω in rad/s)."""
        import control

        return control.frd(self.response(name), self.omega, name=name)

    # ------------------------------------------------------------------ figures of merit
    def bandwidths(self) -> MeasuredBandwidths:
        """The −90° phase crossover of f̂/f_ref and the −3 dB bandwidth of the closed position loop."""
        return MeasuredBandwidths(phase_crossover_hz(self.f_hz, self.pressure_loop, -90.0),
                                  magnitude_crossover_hz(self.f_hz, self.position_closed_loop, -20.0 * math.log10(math.sqrt(2.0))))

    def margins(self) -> MeasuredMargins:
        """Gain and phase margins of the position loop L_x (with their crossover frequencies)."""
        return loop_margins(self.f_hz, self.position_open_loop)

    def uncertainty(self, n_draws: int = 200, seed: int = 0) -> dict[str, float | None]:
        """Standard deviations of the bandwidths and margins by Monte Carlo over the line uncertainties.

        Each draw perturbs every line of every response by complex Gaussian noise of its standard
        error (independently) and recomputes :meth:`bandwidths` and :meth:`margins`. This is the
        noise (between-period) part only: the interpolation between lines and the dependence of a
        nonlinear plant on the excitation level are not in it.

        Returns
        -------
        dict
            ``pressure_hz``, ``position_hz``, ``gain_margin_db``, ``phase_crossover_hz``,
            ``phase_margin_deg``, ``gain_crossover_hz`` → standard deviation (None when not finite).
        """
        rng = np.random.default_rng(seed)
        names = ("pressure_loop", "position_open_loop", "position_closed_loop")
        keys = ("pressure_hz", "position_hz", "gain_margin_db", "phase_crossover_hz", "phase_margin_deg", "gain_crossover_hz")
        vals: dict[str, list[float]] = {k: [] for k in keys}
        if not all(np.all(np.isfinite(self.std(n))) for n in names):
            return {k: None for k in keys}
        for _ in range(int(n_draws)):
            pert = {}
            for n in names:
                s = self.std(n) / math.sqrt(2.0)
                pert[n] = self.response(n) + s * (rng.standard_normal(s.size) + 1j * rng.standard_normal(s.size))
            bw_p = phase_crossover_hz(self.f_hz, pert["pressure_loop"])
            bw_x = magnitude_crossover_hz(self.f_hz, pert["position_closed_loop"], -20.0 * math.log10(math.sqrt(2.0)))
            m = loop_margins(self.f_hz, pert["position_open_loop"])
            for k, v in zip(keys, (bw_p, bw_x, m.gain_margin_db, m.phase_crossover_hz, m.phase_margin_deg, m.gain_crossover_hz)):
                vals[k].append(v)
        out: dict[str, float | None] = {}
        for k, v in vals.items():
            a = np.asarray(v, dtype=float)
            a = a[np.isfinite(a)]
            out[k] = _finite_or_none(np.std(a, ddof=1)) if a.size > 2 else None
        return out

    # ------------------------------------------------------------------ output
    def to_frame(self) -> pd.DataFrame:
        """One row per line: ``f_hz``, ``omega_rad_s`` and per response ``<name>_re``, ``_im``,
        ``_mag_db``, ``_phase_deg`` (unwrapped), ``_std`` (standard error, absolute)."""
        cols: dict[str, Any] = {"f_hz": self.f_hz, "omega_rad_s": self.omega}
        for n in RESPONSES:
            H = self.response(n)
            cols[f"{n}_re"] = H.real
            cols[f"{n}_im"] = H.imag
            cols[f"{n}_mag_db"] = self.magnitude_db(n)
            cols[f"{n}_phase_deg"] = self.phase_deg(n)
            cols[f"{n}_std"] = self.std(n)
        return pd.DataFrame(cols)

    def summary(self) -> dict[str, Any]:
        """Bandwidths, margins, their Monte Carlo standard deviations, settings and meta (JSON-friendly)."""
        return {
            "format": FORMAT,
            "method": self.method,
            "responses": RESPONSES,
            "bandwidths": self.bandwidths().as_dict(),
            "margins": self.margins().as_dict(),
            "uncertainty": self.uncertainty(),
            "settings": to_plain(self.settings),
            "meta": to_plain(self.meta),
        }

    def save(self, directory: str | Path) -> dict[str, Path]:
        """Write ``freqresp.csv`` (:meth:`to_frame`) and ``freqresp.json`` (:meth:`summary`) atomically.

        Returns
        -------
        dict
            ``{"csv": path, "json": path}``.
        """
        from pneuid.io import atomic_open, check_outputs, write_json

        d = Path(directory)
        src = [] if self.source is None else [self.source / CSV_NAME, self.source / JSON_NAME]
        check_outputs(src, [d / CSV_NAME, d / JSON_NAME])
        csv_path = d / CSV_NAME
        with atomic_open(csv_path) as fh:
            self.to_frame().to_csv(fh, index=False, float_format="%.12g")
        json_path = write_json(d / JSON_NAME, self.summary())
        return {"csv": csv_path, "json": json_path}

    @classmethod
    def load(cls, directory: str | Path) -> MeasuredFRF:
        """Read back what :meth:`save` wrote (without the per-period spectra)."""
        d = Path(directory)
        csv_path, json_path = d / CSV_NAME, d / JSON_NAME
        for p in (csv_path, json_path):
            if not p.is_file():
                raise InputError(p, None, "file not found")
        try:
            frame = pd.read_csv(csv_path)
            info = json.loads(json_path.read_text())
        except (ValueError, OSError) as exc:
            raise InputError(d, None, f"cannot read the frequency response ({exc})") from None
        if info.get("format") != FORMAT:
            raise InputError(json_path, "format", f"expected {FORMAT!r}")
        kw: dict[str, Any] = {"f_hz": frame["f_hz"].to_numpy(float)}
        for n in RESPONSES:
            try:
                kw[n] = frame[f"{n}_re"].to_numpy(float) + 1j * frame[f"{n}_im"].to_numpy(float)
                kw[f"{n}_std"] = frame[f"{n}_std"].to_numpy(float)
            except KeyError as exc:
                raise InputError(csv_path, str(exc).strip("'"), "missing column") from None
        return cls(**kw, method=info.get("method", "multisine"), settings=info.get("settings", {}),
                   meta=info.get("meta", {}), source=d)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: :meth:`summary` (what ``freqresp.json`` holds) and the lines with each
        response as ``[re, im]`` pairs and its standard errors."""
        lines = {n: {"re": self.response(n).real, "im": self.response(n).imag, "std": self.std(n)} for n in RESPONSES}
        return to_plain({**self.summary(), "f_hz": self.f_hz, "lines": lines})

    def plot(self, out_dir: str | Path, pressure_models: ModelMap | None = None,
             position_models: ModelMap | None = None, closed_loop_models: ModelMap | None = None) -> dict[str, Path]:
        """``freqresp_pressure.png`` (Fig. 12) and ``freqresp_position.png`` (Fig. 13), by
        :func:`plot_pressure_loop` and :func:`plot_position_loop`; optional linear predictions of
        f̂/f_ref, L_x and T are overlaid."""
        d = Path(out_dir)
        return {"pressure_loop": plot_pressure_loop(self, d / "freqresp_pressure.png", models=pressure_models),
                "position_loop": plot_position_loop(self, d / "freqresp_position.png", models=position_models,
                                                    closed_loop_models=closed_loop_models)}

    def report(self) -> str:
        """Human-readable lines: how it was measured, bandwidths and margins (± one standard deviation)."""
        s, m, bw = self.settings, self.margins(), self.bandwidths()
        u = self.uncertainty()

        def val(x: float, unit: str, key: str, fmt: str = ".2f") -> str:
            if not math.isfinite(x):
                return "not found in the band"
            sd = u.get(key)
            return f"{x:{fmt}}{'' if sd is None else f' ± {sd:{fmt}}'} {unit}".rstrip()

        lines = [f"frequency response ({self.method}, {len(self.f_hz)} lines {self.f_hz[0]:.3g}–{self.f_hz[-1]:.3g} Hz, "
                 f"{s.get('periods', '?')} periods, excitation peak {s.get('amplitude_N', float('nan')):.3g} N)"]
        exc = self.meta.get("pressure_excursion_Pa")
        if exc:
            lines.append(f"pressure excursion ch1 / ch2    {exc[0] / 1e3:.2f} / {exc[1] / 1e3:.2f} kPa (max |P − mean|)")
        lines.append(f"pressure bandwidth (−90°)       {val(bw.pressure_hz, 'Hz', 'pressure_hz')}")
        lines.append(f"position bandwidth (−3 dB of T) {val(bw.position_hz, 'Hz', 'position_hz')}")
        gm = val(m.gain_margin_db, "dB", "gain_margin_db")
        lines.append(f"position gain margin            {gm}" + (f" at {m.phase_crossover_hz:.2f} Hz" if math.isfinite(m.phase_crossover_hz) else ""))
        pm = val(m.phase_margin_deg, "deg", "phase_margin_deg", ".1f")
        lines.append(f"position phase margin           {pm}" + (f" at {m.gain_crossover_hz:.2f} Hz" if math.isfinite(m.gain_crossover_hz) else ""))
        lines.append(f"stability margin min|1 + L_x|   {m.stability_margin:.3f} at {m.stability_margin_hz:.2f} Hz")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    @property
    def warnings(self) -> list[str]:
        """Warnings about the measurement itself (valve saturation during the excitation)."""
        return [str(w) for w in self.meta.get("warnings", [])]





# ============================================================================ measurement
def _check_controller(controller: Controller) -> None:
    if "f_exc_N" not in controller.ext_names:
        raise FreqRespArgumentError("controller", f"{type(controller).__name__} has no f_exc_N input to excite")
    if "f_ref_N" not in controller.log_names:
        raise FreqRespArgumentError("controller", f"{type(controller).__name__} does not log f_ref_N")


def _ext_frame(controller: Controller, f_exc: np.ndarray, x_op_m: float) -> pd.DataFrame:
    n = f_exc.size
    cols: dict[str, Any] = {name: np.zeros(n) for name in controller.ext_names}
    if "x_ref_m" in cols:
        cols["x_ref_m"] = np.full(n, float(x_op_m))
    cols["f_exc_N"] = f_exc
    return pd.DataFrame(cols)


def _signals(frame: pd.DataFrame, area: float) -> dict[str, np.ndarray]:
    f_exc = frame["f_exc_N"].to_numpy(float)
    f_ref = frame["f_ref_N"].to_numpy(float)
    return {
        "r": f_exc,
        "f_ref": f_ref,
        "f_hat": area * (frame["p1_Pa"].to_numpy(float) - frame["p2_Pa"].to_numpy(float)),
        # f_ref = f_fb + M·a_ref + f_exc with a_ref = 0 during the measurement
        "f_fb": f_ref - f_exc,
        "x": frame["x_m"].to_numpy(float),
    }


def _responses(sp: Mapping[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    neg_fb = -sp["f_fb"]
    return {
        "pressure_loop": ratio_estimate(sp["f_hat"], sp["f_ref"]),
        "position_open_loop": ratio_estimate(neg_fb, sp["f_ref"]),
        "position_closed_loop": ratio_estimate(neg_fb, sp["r"]),
        "sensitivity": ratio_estimate(sp["f_ref"], sp["r"]),
        "position_plant": ratio_estimate(sp["x"], sp["f_ref"]),
    }


def measure_frequency_response(
    controller: Controller,
    plant: PlantConfig | None = None,
    *,
    f_min_hz: float = 1.0,
    f_max_hz: float = 80.0,
    n_lines: int = 50,
    amplitude_N: float = 2.0,
    periods: int = 5,
    settle_s: float = 5.0,
    resolution_hz: float | None = None,
    odd: bool = True,
    phases: str = "schroeder",
    method: str = "multisine",
    x_op_m: float = 0.0,
    seed: int = 0,
    noise: bool = True,
    compiled: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> MeasuredFRF:
    """Measure f̂/f_ref and the position loop on the nonlinear simulator around the operating point.

    The stage starts at rest at ``x_op_m`` with both chambers at P_set and is held there by the
    position loop (x_ref = ``x_op_m``); the excitation enters as ``f_exc_N`` on the force command.

    Parameters
    ----------
    controller : Controller
        A controller with the exogenous input ``f_exc_N`` that logs ``f_ref_N`` (the total force
        command), e.g. :class:`pneuid.control.cascade.CascadeController`.
    plant : PlantConfig, optional
        Simulation plant (default: the built-in plant).
    f_min_hz, f_max_hz : float
        Band of the excited lines [Hz].
    n_lines : int
        Wanted number of lines, log-spaced (see :func:`multisine_lines`).
    amplitude_N : float
        Peak of the excitation f_exc [N] (multisine: the peak of the sum; stepped: of each sine).
        A pressure excursion per chamber of about |S|·amplitude/(2A) follows; the default 2 N aims at
        the 5–10 kPa of docs/design.md §10.2 (the run reports it in ``meta["pressure_excursion_Pa"]``).
    periods : int
        Periods P ≥ 2 analysed (and averaged) after settling.
    settle_s : float
        Transient discarded before the analysed periods [s] (per line with ``method="stepped"``).
        The default 5 s is meant to let the slowest transient of the default cascades (the position
        integrator taking up the pressure sensor bias from the start at rest) die out, so that the
        measured L_x/G reproduces the discrete C_fb^x (``tests/test_freqresp.py`` checks it without
        noise).
    resolution_hz : float, optional
        Line spacing Δf = 1/(N_p T_s) [Hz] (rounded to a whole number of samples per period);
        default f_min_hz/5.
    odd : bool
        Odd bins only (odd multisine).
    phases : {"schroeder", "random"}
        Initial phases of the multisine (random ones from ``seed``); both refined to a low crest factor.
    method : {"multisine", "stepped"}
        One multisine run, or one single-sine run per line (slower cross-check).
    x_op_m : float
        Operating point (position reference and initial position) [m]; 0 is mid-stroke.
    seed : int
        Seed of the sensor noise (stepped: ``seed + i`` for line i) and of random phases.
    noise : bool
        Sensor noise on.
    compiled : bool
        Use the natively compiled simulator when a C compiler is present.
    progress : callable(done, total), optional
        Progress in simulated samples.

    Returns
    -------
    MeasuredFRF

    Raises
    ------
    FreqRespArgumentError
        On an argument out of range (also a ValueError).
    FloatingPointError
        If the simulation diverges (an unstable loop).
    """
    from pneuid.sim.simulator import COMMAND_COLUMNS, U_MAX_V, simulate

    cfg = plant or PlantConfig()
    _check_controller(controller)
    if method not in METHODS:
        raise FreqRespArgumentError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(phases, str) and phases not in PHASES:
        raise FreqRespArgumentError("phases", f"must be one of {', '.join(PHASES)}, got {phases!r}")
    if not (math.isfinite(amplitude_N) and amplitude_N > 0):
        raise FreqRespArgumentError("amplitude_N", f"must be a positive number, got {amplitude_N}")
    if int(periods) != periods or periods < 2:
        raise FreqRespArgumentError("periods", f"must be a whole number ≥ 2 (the uncertainty needs two), got {periods}")
    if not (math.isfinite(settle_s) and settle_s >= 0):
        raise FreqRespArgumentError("settle_s", f"must not be negative, got {settle_s}")
    ts = cfg.timing.ts_s
    res = f_min_hz / 5.0 if resolution_hz is None else float(resolution_hz)
    if not (math.isfinite(res) and res > 0):
        raise FreqRespArgumentError("resolution_hz", f"must be positive, got {resolution_hz}")
    n_period = int(round(1.0 / (res * ts)))
    if n_period < 4:
        raise FreqRespArgumentError("resolution_hz", f"gives {n_period} samples per period; use a finer resolution")
    lines = multisine_lines(f_min_hz, f_max_hz, int(n_lines), n_period, ts, odd)
    n_settle = int(math.ceil(settle_s / ts - 1e-9))
    periods = int(periods)
    n_total = n_settle + periods * n_period
    area = cfg.area
    settings: dict[str, Any] = {
        "f_min_hz": f_min_hz, "f_max_hz": f_max_hz, "n_lines_requested": int(n_lines), "amplitude_N": amplitude_N,
        "periods": periods, "settle_s": n_settle * ts, "resolution_hz": 1.0 / (n_period * ts),
        "samples_per_period": n_period, "ts_s": ts, "odd": odd, "phases": phases if isinstance(phases, str) else "given",
        "x_op_m": x_op_m, "seed": seed, "noise": noise, "lines": lines.tolist(),
    }
    excursion = np.zeros(2)
    f_ref_peak = 0.0
    names = ("r", "f_ref", "f_hat", "f_fb", "x")
    # A valve commanded at or beyond its saturation voltage passes no more flow: the loop is no
    # longer the linear one whose response is being measured.
    u_sat = np.array([min(v.u_sat_V, U_MAX_V) for v in cfg.valves]) - SATURATION_TOL_V
    n_sat, n_seen = np.zeros(len(COMMAND_COLUMNS), dtype=int), 0

    def observe(frame: pd.DataFrame) -> None:
        nonlocal f_ref_peak, n_seen
        w = frame.iloc[n_settle:]
        for i, col in enumerate(("p1_Pa", "p2_Pa")):
            p = w[col].to_numpy(float)
            excursion[i] = max(excursion[i], float(np.max(np.abs(p - p.mean()))))
        f_ref_peak = max(f_ref_peak, float(np.max(np.abs(w["f_ref_N"].to_numpy(float)))))
        n_sat[:] += (w[list(COMMAND_COLUMNS)].to_numpy(float) >= u_sat).sum(axis=0)
        n_seen += len(w)

    if method == "multisine":
        u, phi = multisine(lines, n_period, amplitude_N, phases=phases, seed=seed)
        f_exc = np.tile(u, int(math.ceil(n_total / n_period)) + 1)[:n_total]
        sim = simulate(controller, _ext_frame(controller, f_exc, x_op_m), cfg, x0_m=x_op_m, seed=seed, noise=noise,
                       compiled=compiled, progress=progress)
        observe(sim.frame)
        sig = _signals(sim.frame, area)
        spectra = {n: line_spectra(sig[n], lines, n_period, periods, n_settle) for n in names}
        settings["crest_factor"] = float(np.max(np.abs(u)) / np.sqrt(np.mean(u**2)))
        settings["line_amplitude_N"] = float(np.abs(line_spectra(u, lines, n_period, 1)[0, 0]))
        native = sim.native
    else:
        spectra = {n: np.zeros((periods, lines.size), dtype=complex) for n in names}
        n_idx = np.arange(n_total)
        native = True
        for i, k in enumerate(lines):
            f_exc = amplitude_N * np.sin(2.0 * np.pi * k * n_idx / n_period)
            done = i * n_total

            def prog(d: int, t: int, done: int = done) -> None:
                if progress is not None:
                    progress(done + d, lines.size * n_total)

            sim = simulate(controller, _ext_frame(controller, f_exc, x_op_m), cfg, x0_m=x_op_m, seed=seed + i,
                           noise=noise, compiled=compiled, progress=prog)
            observe(sim.frame)
            native = native and sim.native
            sig = _signals(sim.frame, area)
            for n in names:
                spectra[n][:, i] = line_spectra(sig[n], [k], n_period, periods, n_settle)[:, 0]
        settings["line_amplitude_N"] = amplitude_N
    resp = _responses(spectra)
    meta = {
        "controller": getattr(getattr(controller, "spec", None), "name", type(controller).__name__),
        "pressure_excursion_Pa": excursion.tolist(),
        "f_ref_peak_N": f_ref_peak,
        "area_m2": area,
        "native": native,
        "saturation": {"samples": n_seen, "fraction": {c: float(k) / max(n_seen, 1) for c, k in zip(COMMAND_COLUMNS, n_sat)},
                       "threshold_V": (u_sat + SATURATION_TOL_V).tolist()},
        "warnings": [] if not n_sat.any() else [saturation_warning(dict(zip(COMMAND_COLUMNS, n_sat)), n_seen)],
    }
    kw = {}
    for n, (H, s) in resp.items():
        kw[n], kw[f"{n}_std"] = H, s
    return MeasuredFRF(f_hz=lines / (n_period * ts), **kw, method=method, settings=settings, meta=meta, spectra=spectra)


# ============================================================================ plots
ModelMap = Mapping[str, Callable[[np.ndarray], np.ndarray]]
"""Linear predictions to overlay: label → callable ω [rad/s] ↦ complex response."""


def plot_bode(f_hz: np.ndarray, measured: Mapping[str, tuple[np.ndarray, np.ndarray | None]], *,
              models: ModelMap | None = None, title: str = "", phase_low_deg: float | Mapping[str, float] = -180.0,
              phase_lines_deg: tuple[float, ...] = (), mag_lines_db: tuple[float, ...] = (),
              mag_unit: str = "dB", n_model_points: int = 400) -> Any:
    """Bode plot of measured responses (markers, ±2σ band) and linear predictions (lines).

    Parameters
    ----------
    f_hz : array
        Frequencies of the measured lines [Hz].
    measured : mapping label → (H, std)
        Complex responses at ``f_hz`` and their standard errors (or None).
    models : mapping label → callable, optional
        Linear predictions: ω [rad/s] ↦ complex H(jω) (or H(e^{jωT_s})), evaluated on a dense log
        grid over the measured band.
    title : str
    phase_low_deg : float or mapping label → float
        Each phase curve is unwrapped with its lowest-frequency value in (low, low + 360] [deg]; a
        mapping gives ``low`` per label of ``measured`` or ``models`` (−180 for labels not in it).
    phase_lines_deg, mag_lines_db : tuple of float
        Horizontal reference lines (e.g. −90°, −180°, 0 dB, −3 dB).
    mag_unit : str
        Label of the magnitude axis unit.
    n_model_points : int
        Points of the model curves.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.asarray(f_hz, dtype=float)

    def low(label: str) -> float:
        if isinstance(phase_low_deg, Mapping):
            return float(phase_low_deg.get(label, -180.0))
        return float(phase_low_deg)

    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ci = 0
    for label, (H, s) in measured.items():
        c = colors[ci % len(colors)]
        ci += 1
        H = np.asarray(H, dtype=complex)
        with np.errstate(divide="ignore"):
            db = 20.0 * np.log10(np.abs(H))
        ph = _unwrapped_deg(H, low(label))
        ax_m.semilogx(f, db, "o", ms=3.5, color=c, label=f"{label} (measured)")
        ax_p.semilogx(f, ph, "o", ms=3.5, color=c)
        if s is not None and np.all(np.isfinite(s)):
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = 2.0 * np.asarray(s) / np.abs(H)
            ax_m.fill_between(f, db - 20.0 / math.log(10.0) * rel, db + 20.0 / math.log(10.0) * rel, color=c, alpha=0.2, lw=0)
            ax_p.fill_between(f, ph - np.degrees(rel), ph + np.degrees(rel), color=c, alpha=0.2, lw=0)
    if models and f.size:
        fm = np.logspace(math.log10(f[0]), math.log10(f[-1]), n_model_points)
        for label, fn in models.items():
            c = colors[ci % len(colors)]
            ci += 1
            Hm = np.asarray(fn(2.0 * np.pi * fm), dtype=complex).ravel()
            with np.errstate(divide="ignore"):
                ax_m.semilogx(fm, 20.0 * np.log10(np.abs(Hm)), "-", color=c, label=label)
            ax_p.semilogx(fm, _unwrapped_deg(Hm, low(label)), "-", color=c)
    for y in mag_lines_db:
        ax_m.axhline(y, color="0.5", lw=0.8, ls=":")
    for y in phase_lines_deg:
        ax_p.axhline(y, color="0.5", lw=0.8, ls=":")
    ax_m.set_ylabel(f"magnitude [{mag_unit}]")
    ax_p.set_ylabel("phase [deg]")
    ax_p.set_xlabel("frequency [Hz]")
    if title:
        ax_m.set_title(title)
    ax_m.legend(loc="best", fontsize=8)
    for a in (ax_m, ax_p):
        a.grid(True, which="both", alpha=0.3)
    return fig


def plot_pressure_loop(frf: MeasuredFRF, path: str | Path | None = None, models: ModelMap | None = None,
                       title: str | None = None) -> Any:
    """Bode plot of the measured f̂/f_ref (Fig. 12) with its −90° bandwidth and optional linear predictions.

    Returns the saved path if ``path`` is given (the figure is closed), else the figure.
    """
    bw = frf.bandwidths().pressure_hz
    head = title or f"pressure loop f̂/f_ref ({frf.meta.get('controller', '')})"
    if math.isfinite(bw):
        head += f" — −90° at {bw:.1f} Hz"
    fig = plot_bode(frf.f_hz, {"f̂/f_ref": (frf.pressure_loop, frf.pressure_loop_std)}, models=models, title=head,
                    phase_lines_deg=(-90.0,), mag_lines_db=(0.0,))
    if math.isfinite(bw):
        for a in fig.axes:
            a.axvline(bw, color="0.3", lw=0.8, ls="--")
    return _finish(fig, path)


def plot_position_loop(frf: MeasuredFRF, path: str | Path | None = None, models: ModelMap | None = None,
                       closed_loop_models: ModelMap | None = None, title: str | None = None) -> Any:
    """Bode plot of the measured L_x and T (Fig. 13) with the margins and optional linear predictions.

    ``models`` overlay L_x, ``closed_loop_models`` overlay T. Returns the saved path if ``path`` is
    given (the figure is closed), else the figure.
    """
    m = frf.margins()
    bw = frf.bandwidths().position_hz
    head = title or f"position loop ({frf.meta.get('controller', '')})"
    parts = []
    if math.isfinite(m.gain_margin_db):
        parts.append(f"GM {m.gain_margin_db:.1f} dB ({m.phase_crossover_hz:.1f} Hz)")
    if math.isfinite(m.phase_margin_deg):
        parts.append(f"PM {m.phase_margin_deg:.0f}° ({m.gain_crossover_hz:.1f} Hz)")
    if math.isfinite(bw):
        parts.append(f"BW {bw:.1f} Hz")
    if parts:
        head += "\n" + ", ".join(parts)
    all_models: dict[str, Callable[[np.ndarray], np.ndarray]] = {}
    lows = {"L_x": -360.0}
    for lab, fn in (models or {}).items():
        all_models[f"L_x {lab}"] = fn
        lows[f"L_x {lab}"] = -360.0
    for lab, fn in (closed_loop_models or {}).items():
        all_models[f"T {lab}"] = fn
    fig = plot_bode(frf.f_hz, {"L_x": (frf.position_open_loop, frf.position_open_loop_std),
                               "T": (frf.position_closed_loop, frf.position_closed_loop_std)},
                    models=all_models, title=head, phase_low_deg=lows, phase_lines_deg=(-180.0,),
                    mag_lines_db=(0.0, -3.0))
    for x, ls in ((m.gain_crossover_hz, "--"), (m.phase_crossover_hz, "-.")):
        if math.isfinite(x):
            for a in fig.axes:
                a.axvline(x, color="0.3", lw=0.8, ls=ls)
    return _finish(fig, path)


def _finish(fig: Any, path: str | Path | None) -> Any:
    if path is None:
        return fig
    from pneuid.report.plots import save_figure

    return save_figure(fig, path)


# ====================================================================== the experiment with its files
LinearModels = Mapping[str, ModelMap]
"""Response name (``pressure_loop``, ``position_open_loop``, ``position_closed_loop``) → {label → callable ω [rad/s] ↦ complex response}."""

QUICK = {"n_lines": 25, "periods": 3, "settle_s": 4.0}
"""Measurement settings of a quick run (fewer lines, fewer periods, shorter settling)."""

FULL = {"n_lines": 50, "periods": 5, "settle_s": 5.0}
"""Measurement settings of a normal run."""

OUTPUT_FILES = (CSV_NAME, JSON_NAME, "bode_pressure.png", "bode_position.png")
"""The files :func:`run_freqresp` writes into its output folder."""


def run_freqresp(
    spec: CascadeSpec,
    plant: PlantConfig,
    out_dir: str | Path,
    *,
    quick: bool = False,
    method: str = "multisine",
    amplitude_N: float = 2.0,
    seed: int = 0,
    compiled: bool = True,
    controller: Controller | None = None,
    linear_models: LinearModels | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[MeasuredFRF, dict[str, Path]]:
    """Measure, save ``freqresp.csv``/``freqresp.json`` and plot ``bode_pressure.png``/``bode_position.png``.

    Parameters
    ----------
    spec : CascadeSpec
        The controller.
    plant : PlantConfig
        The simulation plant.
    out_dir : str or Path
        Output folder (created).
    quick : bool
        :data:`QUICK` settings instead of :data:`FULL`.
    method : {"multisine", "stepped"}
    amplitude_N : float
        Peak excitation on the force command [N].
    seed : int
        Seed of the sensor noise.
    compiled : bool
        Natively compiled simulator.
    controller : CascadeController, optional
        Use this controller instead of building one from ``spec``.
    linear_models : LinearModels, optional
        Linear predictions to overlay (keys ``pressure_loop``, ``position_open_loop``,
        ``position_closed_loop``), e.g. :func:`pneuid.tuning.sampled.predicted_responses`.
    progress : callable(done, total), optional

    Returns
    -------
    (MeasuredFRF, dict of the written paths)

    Raises
    ------
    InputError
        The closed loop diverged on the simulator.
    """
    if controller is None:
        from pneuid.control.cascade import controller_for

        controller = controller_for(spec, plant)
    settings = QUICK if quick else FULL
    try:
        frf = measure_frequency_response(controller, plant, amplitude_N=amplitude_N, method=method, seed=seed,
                                         compiled=compiled, progress=progress, **settings)
    except FloatingPointError as exc:
        raise InputError(spec.name, None, f"the closed loop diverged on the simulator ({exc})") from None
    out = Path(out_dir)
    paths = dict(frf.save(out))
    models = linear_models or {}
    paths["bode_pressure"] = plot_pressure_loop(frf, out / "bode_pressure.png", models=models.get("pressure_loop"))
    paths["bode_position"] = plot_position_loop(frf, out / "bode_position.png", models=models.get("position_open_loop"),
                                                closed_loop_models=models.get("position_closed_loop"))
    return frf, paths
