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

Modules
-------
``excitation`` (the lines and the multisine), ``estimation`` (line spectra and their ratio),
``crossings`` (crossovers, bandwidths and margins of measured lines), ``result``
(:class:`MeasuredFRF`), ``plots`` (Bode figures) and ``experiment`` (:func:`measure_frequency_response`
and :func:`run_freqresp`, which saves and plots it). Every public name is importable from this package.
"""

from pneuid.sim.freqresp.crossings import (
    MeasuredBandwidths,
    MeasuredMargins,
    loop_margins,
    magnitude_crossover_hz,
    phase_crossover_hz,
)
from pneuid.sim.freqresp.estimation import line_spectra, ratio_estimate
from pneuid.sim.freqresp.excitation import PHASES, FreqRespArgumentError, multisine, multisine_lines, schroeder_phases
from pneuid.sim.freqresp.experiment import (
    FULL,
    METHODS,
    OUTPUT_FILES,
    QUICK,
    LinearModels,
    measure_frequency_response,
    run_freqresp,
)
from pneuid.sim.freqresp.plots import ModelMap, plot_bode, plot_position_loop, plot_pressure_loop
from pneuid.sim.freqresp.result import (
    CSV_NAME,
    FORMAT,
    JSON_NAME,
    RESPONSES,
    SATURATION_TOL_V,
    MeasuredFRF,
    saturation_warning,
)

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
