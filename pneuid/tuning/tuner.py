"""``tune``: gains of the cascade by nonlinear programming on the loop that runs (docs/design.md §9).

The inner loops first, then the outer loop.  Every frequency response the NLP constrains and every
number the verification reports is of the *implemented sampled loop* (:mod:`pneuid.tuning.sampled`):
the discrete controller blocks and predictor as the simulator and ``pneuid export`` run them, and
the plant through a zero-order hold with its delay in whole and fractional samples, evaluated at
z = e^{jωT_s} up to the Nyquist frequency.  The continuous exact-delay model
(:mod:`pneuid.tuning.model`) stays for the Sec. III study and as a cross-check in ``[achieved]``.

1. **Pressure loops** (both chambers in one NLP).  Decision variables, scaled to O(1) (logarithms
   of gains and frequencies, phases in radians): per chamber k_p, the PI zero ω_i = k_i/k_p,
   optionally a lead (centre, phase ≤ ``lead_max_deg``) and a notch (centre, depth, width), the
   predictor's K and ε unless the spec fixes them, and a gain-crossover frequency ω_c; shared, the
   −90° bandwidth ω_90 of f̂/f_ref.  Objective: maximise ln ω_90.  Constraints, per chamber:

   * gain crossover: |L(ω_c)|² = 1;
   * phase margin: Re L(ω_c) ≥ −cos PM.  On the unit circle this is exactly "∠L is at least PM
     away from −180°", written without atan2 (no branch cut, smooth);
   * a single crossover: |L| ≤ 1 on points log-spaced from 1.15·ω_c to the top of the grid (they
     move with ω_c and never pass the Nyquist frequency, above which the sampled response folds);
   * integral action: ω_i ≥ ω_c / integral_ratio (see :mod:`pneuid.tuning.spec`);
   * the lead's pole f_c·√α below half the Nyquist frequency;
   * sensitivity peak: |1 + L(ω_k)|² ≥ 1/M_s² on a fixed log grid ω_k (:data:`GRID_PER_DECADE`
     per decade up to :data:`NYQUIST_FRACTION` of the Nyquist frequency), which also keeps other
     near-crossings away from −1;
   * gain margin: L(ω_k) stays out of the flat ellipse whose real axis is the segment
     [−1, −1/GM] (height 0.3 × width: a disc would be more conservative), on the same grid;

   and for f̂/f_ref = (T_1 + T_2)/2: Re F(ω_90) = 0 with Im F(ω_90) < 0, and on c_j ∈ [0.02,
   0.99]: Re F(ω_90 c_j) ≥ 0 (ω_90 is the *first* −90° crossing), |F(ω_90 c_j)|² ≥ 1/2 (still
   in the pass band: otherwise a closed-loop resonance, not the bandwidth, sets the −90° point),
   and the same two conditions for each T_i (no chamber is sacrificed to the average); optionally
   |F(ω_k)| ≤ the peak bound.

2. **Position loop**, on the closed inner loops just designed (G_x at the fixed grid frequencies
   is computed once, numerically): k_p, ω_i, lead (centre, phase), optionally a notch whose centre,
   depth and width are all variables, a crossover ω_c.  Objective: maximise the gain crossover
   ω_c (``objective = "crossover"``, the default), the closed-loop −3 dB bandwidth ω_b of x/x_ref
   (``"bandwidth"``: then |x/x_ref(ω_b)|² = 1/2 and ≥ 1/2 below) or the integral gain k_i
   (``"integral"``, the MIGO rule: least integrated error to a load disturbance).  The crossover is the default
   because the −3 dB frequency of a loop with a small gain margin jumps to the phase crossover
   (|x/x_ref| = 1/(GM − 1) there stays above −3 dB for GM < 7.7 dB), which an optimiser exploits.
   Constraints: crossover, PM, single crossover, integral action, lead pole as above; GM ellipse, M_s and
   peak bounds on the grid, which is dense (ζ/3 relative steps) across 0.6–1.6 × the structural
   mode, where |L| < 1 is also required (the mode is gain-stabilised).

Each NLP is built once: the loop response is one SX function of (parameters, ω), evaluated at all
frequencies by ``map`` inside an MX problem that IPOPT receives expanded (exact derivatives from
CasADi, output silenced).  It is solved from several deterministic starting points (a Halton
sequence over crossover frequency, PI ratio, lead phase, K and ε, the first start at the centre of
the box; k_p of a start follows from |L(ω_c)| = 1), on forked worker processes when several cores
are usable.  Every IPOPT result is then **verified** on the sampled loop (``analysis.margins`` on a
refined grid, the bandwidths, and stability as the spectral radius of each closed-loop state matrix
— of each pressure loop, and of the whole cascade for the position loop).  Where a margin misses
its target between grid points, the frequency of the miss becomes an *exchange point* (a parameter
of the NLP, with the disc rather than the flat ellipse) and the start is re-solved (at most twice;
best first-round optimum first, until a verified design beats every optimum still open).  A start whose verification
fails is discarded; the best verified start wins.  If none passes, the NLP is solved again in
*elastic* form (each target relaxed by a non-negative slack, squared slacks penalised with weight
10³ against ln(bandwidth)); the result with the least violation is returned as the best
compromise, the stage is reported **infeasible**, and the report names each target missed.

**Robust tuning** (a ``[robust]`` spec key, docs/design.md §9.7): both NLPs hold their constraints on
corner plants too (:func:`corner_models`), with the same controller variables and each corner's own
crossover and bandwidth variables, and maximise the worst bandwidth through an epigraph variable
(ln t ≤ ln ω_k); the verification runs on every corner, and ``reached["robust"]`` names the worst.
Without the key the NLPs are built exactly as above.

Tolerances of the verification: phase margins 0.5°, gain margins, sensitivity and peak bounds
0.2 dB (a target missed by more is unmet).  Frequencies in the controller file's ``[achieved]``
table are in Hz.
"""

from __future__ import annotations

import concurrent.futures
import copy
import math
import multiprocessing
import os
import time
from collections import OrderedDict
from types import SimpleNamespace
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
import scipy.optimize
import scipy.stats

from pneuid import analysis as an
from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, LoopGains, PredictorSpec, with_model_feedforward
from pneuid.errors import SolverError
from pneuid.tuning.model import CX, DesignModel, force_response_cx, position_loop_cx
from pneuid.tuning.sampled import (
    cascade_state_matrix,
    controller_dcx,
    position_plant_dcx,
    predictor_dcx,
    pressure_loop_dcx,
    pressure_plant,
    sampled_loops,
    spectral_radius,
)
from pneuid.tuning.result import DB_TOL, PM_TOL_DEG, StageResult, TuneResult, _clean
from pneuid.tuning.spec import PositionTargets, PressureTargets, TuneSpec, preset

__all__ = ["StageResult", "TuneResult", "tune", "clear_cache", "corner_models", "robust_corners", "tune_pressure",
           "tune_position", "verify_pressure", "verify_position", "PressureStart", "PositionStart", "pressure_starts",
           "position_starts"]

TAU = 2.0 * math.pi
IPOPT_OPTIONS = {
    "expand": True,  # the NLP is built in MX from mapped SX functions (fast to build), then expanded to SX (fast to evaluate)
    "ipopt.print_level": 0,
    "print_time": False,
    "ipopt.sb": "yes",
    "ipopt.max_iter": 120,  # a start still far from converged by then rarely wins; the verification judges what it returns
    "ipopt.max_cpu_time": 20.0,
    "ipopt.tol": 1e-7,
    "ipopt.acceptable_tol": 1e-6,
    "ipopt.constr_viol_tol": 1e-8,
    "ipopt.mu_strategy": "adaptive",
}
FREE_PREDICTOR_OPTIONS = {"ipopt.mu_oracle": "probing"}
"""Added to IPOPT_OPTIONS for the pressure NLP whose predictor K and ε are free: the barrier parameter from Mehrotra's
probing (one extra back-solve per iteration) rather than the quality function (several).  Measured on
the bench_01 valve: fewer iterations and exchange re-solves for that NLP; the NLPs with a fixed predictor
and the position NLP converge no faster with it."""
PAPER_PRESETS = ("case1", "case2", "case3")
"""The paper's configurations: their controllers keep the paper's feedforward (9)."""
GRID_PER_DECADE = 40
BW_GRID = np.concatenate([np.geomspace(0.02, 0.5, 12, endpoint=False), np.linspace(0.5, 0.99, 13)])
"""Relative frequencies c_j below a bandwidth variable where the bandwidth condition must not yet hold."""
ABOVE_POINTS = np.linspace(0.0, 1.0, 24)
"""Positions u_j of the frequencies between 1.15·ω_c and the top of the grid (log-spaced) where
|L| < 1 must hold (a single crossover); they move with the crossover variable ω_c."""
NYQUIST_FRACTION = 0.995
"""The design grid ends this close below the Nyquist frequency π/T_s (at π/T_s a prewarped Tustin
block's tan(ωT_s/2) is infinite)."""
SLACK_WEIGHT = 1.0e3
LEAD_POLE_MAX = 0.5
"""A lead's pole stays below this fraction of the Nyquist frequency (the continuous design must survive Tustin at T_s)."""
GM_ASPECT = 0.3
"""Imaginary/real semi-axis ratio of the gain-margin ellipse (a flat ellipse is less conservative than a disc;
the exchange step catches a crossing that slips between grid points)."""
N_EXCHANGE = 3
"""Parametric frequencies per loop where the verification's worst points are added (exchange method)."""
MAX_EXCHANGE = 2
"""Re-solves per start with new exchange points."""
EXCHANGE_BATCH = 2
"""Open first-round optima re-solved together in the exchange phase (in parallel where there are cores)."""
PROMISING_VIOLATION = 5.0
"""A first-round result with a larger normalised shortfall (see ``_violation``) is not worth exchange rounds."""
SAME_OPTIMUM_REL = 0.003
"""Two first-round scores closer than this (relative) are taken as the same local optimum."""
EXCHANGE_DB = 0.05
"""A margin short of its target by more than this [dB] adds its frequency as an exchange point."""


def _hz(w: float) -> float:
    return float(w) / TAU if w is not None and math.isfinite(w) else float("nan")


def _db(x: float) -> float:
    return 20.0 * math.log10(x) if x > 0 and math.isfinite(x) else (math.inf if x == math.inf or x == 0 else math.nan)


def _halton_point(i: int, dim: int) -> list[float]:
    """Deterministic low-discrepancy point i ≥ 1 in [0, 1)^dim (unscrambled Halton); point 0 is the centre.

    The unscrambled sequence's point 0 is the origin, a corner of the box: the centre replaces it.
    """
    if i == 0:
        return [0.5] * dim
    h = scipy.stats.qmc.Halton(d=dim, scramble=False)
    h.fast_forward(i)
    return [float(u) for u in h.random(1)[0]]


# ====================================================================== variables and constraints
class _Vars:
    """Decision variables with bounds, by name."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.syms: list[ca.MX] = []
        self.lb: list[float] = []
        self.ub: list[float] = []

    def add(self, name: str, lb: float, ub: float) -> ca.MX:
        s = ca.MX.sym(name)
        self.names.append(name)
        self.syms.append(s)
        self.lb.append(float(lb))
        self.ub.append(float(ub))
        return s

    @property
    def x(self) -> ca.MX:
        return ca.vertcat(*self.syms)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def vector(self, values: dict[str, float]) -> np.ndarray:
        x = np.array([values.get(n, 0.5 * (lo + hi)) for n, lo, hi in zip(self.names, self.lb, self.ub)])
        return np.clip(x, np.array(self.lb) + 1e-9, np.array(self.ub) - 1e-9)

    def values(self, x: Any) -> dict[str, float]:
        x = np.asarray(x, dtype=float).ravel()
        return {n: float(v) for n, v in zip(self.names, x)}


class _Cons:
    """Constraints g with bounds and a family label per entry (for diagnostics)."""

    def __init__(self) -> None:
        self.g: list[Any] = []
        self.lb: list[float] = []
        self.ub: list[float] = []
        self.family: list[str] = []

    def _add(self, e: Any, lo: float, hi: float, fam: str) -> None:
        n = int(e.numel()) if hasattr(e, "numel") else 1
        self.g.append(e)
        self.lb += [lo] * n
        self.ub += [hi] * n
        self.family += [fam] * n

    def eq(self, e: Any, fam: str) -> None:
        self._add(e, 0.0, 0.0, fam)

    def ge(self, e: Any, fam: str, lo: float = 0.0) -> None:
        self._add(e, lo, math.inf, fam)

    def le(self, e: Any, fam: str, hi: float = 0.0) -> None:
        self._add(e, -math.inf, hi, fam)


def _gm_disc(gm_db: Any) -> tuple[Any, Any]:
    """Centre and semi-axis of the ellipse whose real axis is the segment [−1, −1/GM]."""
    inv = ca.exp(-gm_db * (math.log(10.0) / 20.0)) if not isinstance(gm_db, (int, float)) else 10.0 ** (-gm_db / 20.0)
    return -(1.0 + inv) / 2.0, (1.0 - inv) / 2.0


def _lead_pole_log(ln_f: Any, phase: Any) -> Any:
    """ln of the lead's pole frequency f_c·√α [Hz], √α = (1 + sin φ)/cos φ."""
    return ln_f + ca.log((1.0 + ca.sin(phase)) / ca.cos(phase))


def _scaled(expr: Any, L: CX) -> Any:
    """expr/(1 + |L|²): the same sign, O(1) even where |L| is huge (low frequencies)."""
    return expr / (1.0 + L.abs2())


def _above(lwc: Any, w_top: float) -> Any:
    """Row of frequencies log-spaced from 1.15·ω_c to ``w_top`` (ω_c = e^{lwc} symbolic): the single-crossover points.

    On the unit circle the response above the Nyquist frequency folds back, so fixed multiples of
    ω_c would land below it; these points stay between the crossover and ``w_top``.
    """
    lo = lwc + math.log(1.15)
    return ca.exp(lo + ca.DM(ABOVE_POINTS).T * (math.log(w_top) - lo))


def _design_grid(lo: float, hi: float) -> np.ndarray:
    n = int(math.ceil(GRID_PER_DECADE * math.log10(hi / lo))) + 1
    return np.geomspace(lo, hi, n)


# ====================================================================== verification
def _limits(model: DesignModel) -> tuple[float, float]:
    return 0.1, math.pi / model.ts_s


def _margin_summary(Lf: Any, lim: tuple[float, float]) -> dict[str, Any]:
    return an.margins(Lf, omega_limits=lim).summary()


def _ff(fn: Callable[[np.ndarray], np.ndarray], model: DesignModel, label: str) -> an.FrequencyFunction:
    """A discrete frequency function z ↦ H(z) of the sampled design model."""
    return an.FrequencyFunction(fn, model.ts_s, _limits(model), label)


def _stability_entry(A: np.ndarray, what: str) -> dict[str, Any]:
    rho = spectral_radius(A)
    return {"stable": bool(rho < 1.0), "spectral_radius": rho, "n_states": int(A.shape[0]),
            "method": f"eigenvalues of the sampled {what}'s closed-loop state matrix"}


def verify_pressure(model: DesignModel, gains: Sequence[LoopGains], predictors: Sequence[PredictorSpec],
                    cross_check: bool = False) -> dict[str, Any]:
    """Margins, bandwidths and stability of both pressure loops and of f̂/f_ref as they run at T_s.

    Every number is of the implemented sampled loop (:mod:`pneuid.tuning.sampled`: the discrete
    controller and predictor, the ZOH plant with its delay in whole and fractional samples),
    evaluated at z = e^{jωT_s} up to the Nyquist frequency; stability is the spectral radius of
    each loop's closed-loop state matrix.  With ``cross_check`` each loop also gets the
    continuous exact-delay model's margins (``continuous``: the paper's analysis, which no longer
    decides).

    Returns a dict with ``pressure1``/``pressure2`` (margins with crossover frequencies, stability
    verdict and its evidence, the −90° bandwidth of the loop) and the −90° and −3 dB bandwidths and
    the peak of f̂/f_ref.
    """
    lim = _limits(model)
    sl = sampled_loops(model, gains, predictors)
    out: dict[str, Any] = {}
    for i in (0, 1):
        d = _margin_summary(_ff(lambda z, i=i: sl.loop_gain(i, z), model, f"L_P{i + 1}"), lim)
        d.update(_stability_entry(sl.pressure_state_matrix(i), f"pressure loop {i + 1}"))
        d["bandwidth_90_hz"] = _hz(an.phase_crossover_bandwidth(_ff(lambda z, i=i: sl.closed(i, z), model, "T"),
                                                                omega_limits=lim))
        if cross_check:
            d["continuous"] = _continuous_pressure(model, i, gains[i], predictors[i])
        out[f"pressure{i + 1}"] = d
    F = _ff(sl.force, model, "f/f_ref")
    out["bandwidth_90_hz"] = _hz(an.phase_crossover_bandwidth(F, omega_limits=lim))
    try:
        out["bandwidth_3db_hz"] = _hz(an.bandwidth(F, omega_limits=lim))
    except ValueError:
        out["bandwidth_3db_hz"] = math.nan
    out["peak_db"], out["peak_hz"] = _peak(F, lim, model)
    out["stable"] = bool(out["pressure1"]["stable"] and out["pressure2"]["stable"])
    return out


def _continuous_pressure(model: DesignModel, i: int, g: LoopGains, p: PredictorSpec) -> dict[str, Any]:
    """Margins of the continuous exact-delay model of loop i (a cross-check; the sampled loop decides)."""
    lp = model.pressure[i].loop(g, p)
    try:
        mg = an.margins(lp, omega_limits=_limits(model))
    except (ValueError, SolverError) as exc:
        return {"checked": False, "why": str(exc)}
    return {"phase_margin_deg": float(mg.phase_margin_deg), "gain_margin_db": float(mg.gain_margin_db),
            "gain_crossover_hz": _hz(mg.gain_crossover_omega),
            "note": "continuous exact-delay model (delay + Ts/2 for the hold): a cross-check, not the verdict"}


def verify_position(model: DesignModel, xgains: LoopGains, gains: Sequence[LoopGains],
                    predictors: Sequence[PredictorSpec]) -> dict[str, Any]:
    """Margins (with crossover frequencies), −3 dB bandwidth and cascade stability of the sampled position loop."""
    lim = _limits(model)
    sl = sampled_loops(model, gains, predictors)
    Cx = xgains.block().discrete(model.ts_s)

    def L(z: np.ndarray) -> np.ndarray:
        return Cx(z) * sl.position_plant(z)

    Lx = _ff(L, model, "L_x")
    Tx = _ff(lambda z: L(z) / (1.0 + L(z)), model, "x/x_ref")
    d = _margin_summary(Lx, lim)
    try:
        d["bandwidth_3db_hz"] = _hz(an.bandwidth(Tx, omega_limits=lim))
    except ValueError:
        d["bandwidth_3db_hz"] = math.nan
    d["peak_db"], d["peak_hz"] = _peak(Tx, lim, model)
    d.update(_stability_entry(cascade_state_matrix(model, xgains, gains, predictors), "cascade"))
    return d


def _peak(H: an.FrequencyFunction, lim: tuple[float, float], model: DesignModel) -> tuple[float, float]:
    """max |H| [dB] and its frequency [Hz]: dense log grid plus the structural-mode band, refined locally."""
    w = np.unique(np.concatenate([np.geomspace(lim[0], lim[1], 4000), _mode_band(model)]))
    mag = np.abs(H.at_omega(w))
    k = int(np.argmax(mag))
    a, b = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    best_w, best = float(w[k]), float(mag[k])
    if b > a:
        res = scipy.optimize.minimize_scalar(lambda x: -abs(complex(H.at_omega(np.array([x]))[0])),
                                             bounds=(a, b), method="bounded", options={"xatol": 1e-9 * b})
        if -res.fun > best:
            best_w, best = float(res.x), float(-res.fun)
    return _db(best), _hz(best_w)


# ====================================================================== targets and their checks
@dataclass(frozen=True)
class _Targets:
    """The margin targets of one loop (shared by the checks of both stages)."""

    pm: float
    gm: float | None
    ms: float | None
    peak: float | None = None


def _shortfalls(reached: dict[str, Any], t: _Targets, peak: float | None = None) -> list[str]:
    """Targets that ``reached`` misses (beyond the tolerances), in words."""
    out = []
    if not reached.get("stable", False):
        out.append("closed loop not stable")
    p = reached.get("phase_margin_deg", -math.inf)
    if not p >= t.pm - PM_TOL_DEG:
        out.append(f"phase margin {p:.2f} deg < {t.pm:g} deg")
    if t.gm is not None:
        g = reached.get("gain_margin_db", -math.inf)
        if not g >= t.gm - DB_TOL:
            out.append(f"gain margin {g:.2f} dB < {t.gm:g} dB")
    if t.ms is not None:
        s = reached.get("max_sensitivity_db", math.inf)
        if not s <= t.ms + DB_TOL:
            out.append(f"sensitivity peak {s:.2f} dB > {t.ms:g} dB")
    if t.peak is not None and peak is not None and not peak <= t.peak + DB_TOL:
        out.append(f"closed-loop peak {peak:.2f} dB > {t.peak:g} dB")
    return out


def _violation(reached: dict[str, Any], t: _Targets, peak: float | None = None) -> float:
    """Normalised total shortfall beyond the tolerances (0 when every target is met); unstable adds 100."""
    v = 0.0 if reached.get("stable", False) else 100.0
    p = reached.get("phase_margin_deg", -math.inf)
    v += max(0.0, t.pm - PM_TOL_DEG - p) / 10.0 if p > -math.inf else 50.0
    if t.gm is not None:
        g = reached.get("gain_margin_db", -math.inf)
        v += max(0.0, t.gm - DB_TOL - g) / 3.0 if g > -math.inf else 50.0
    if t.ms is not None:
        s = reached.get("max_sensitivity_db", math.inf)
        v += max(0.0, s - t.ms - DB_TOL) / 3.0 if s < math.inf else 50.0
    if t.peak is not None and peak is not None:
        v += max(0.0, peak - t.peak - DB_TOL) / 3.0 if math.isfinite(peak) else 50.0
    return v


def _offending(reached: dict[str, Any], t: _Targets, peak: float | None = None,
               peak_hz: float | None = None) -> list[float]:
    """Frequencies [rad/s] where the verification finds a margin short of its target (exchange points)."""
    out: list[float] = []
    if t.gm is not None:
        for g, f in zip(reached.get("all_gain_margins_db", []), reached.get("all_phase_crossovers_hz", [])):
            if abs(g) < t.gm - EXCHANGE_DB:
                out.append(TAU * f)
    if t.ms is not None and reached.get("max_sensitivity_db", -math.inf) > t.ms + EXCHANGE_DB:
        out.append(TAU * reached["max_sensitivity_hz"])
    if t.peak is not None and peak is not None and peak > t.peak + EXCHANGE_DB and peak_hz:
        out.append(TAU * peak_hz)
    return [w for w in out if math.isfinite(w) and w > 0.0]


# ====================================================================== NLP machinery
def _mode_band(model: DesignModel) -> np.ndarray:
    """Dense frequencies around the structural mode (a lightly damped peak a log grid would step over)."""
    m = model.mech
    if not m.mode_enabled:
        return np.zeros(0)
    w_hi = 0.98 * math.pi / model.ts_s
    wm = TAU * m.mode_hz
    step = max(min(m.mode_zeta, 0.05) / 3.0, 0.002)
    n = int(math.ceil(math.log(1.6 / 0.6) / step))
    band = wm * np.exp(np.linspace(math.log(0.6), math.log(1.6), n))
    return band[band < w_hi]


class _Problem:
    """Decision variables, constraints and parametric exchange frequencies of one NLP, solved by IPOPT."""

    def __init__(self, name: str, elastic: bool) -> None:
        self.name = name
        self.elastic = elastic
        self.v = _Vars()
        self.c = _Cons()
        self.p_syms: list[ca.MX] = []
        self.p_groups: dict[str, list[int]] = {}
        self.slacks: list[Any] = []

    def slack(self, name: str, hi: float) -> Any:
        """A non-negative slack in elastic mode (0.0 otherwise)."""
        if not self.elastic:
            return 0.0
        s = self.v.add(name, 0.0, hi)
        self.slacks.append(s)
        return s

    def params(self, group: str, n: int) -> list[ca.MX]:
        """``n`` parametric frequencies [rad/s] (exchange points) of ``group``."""
        syms = [ca.MX.sym(f"{group}_w{k}") for k in range(n)]
        self.p_groups[group] = list(range(len(self.p_syms), len(self.p_syms) + n))
        self.p_syms += syms
        return syms

    def build(self, objective: Any, options: dict[str, Any] | None = None) -> None:
        """The IPOPT solver of min ``objective`` (plus the slack penalty), with IPOPT_OPTIONS updated by ``options``."""
        f = objective + SLACK_WEIGHT * sum(s * s for s in self.slacks)
        self.nlp = {"x": self.v.x, "f": f, "g": ca.vertcat(*self.c.g), "p": ca.vertcat(*self.p_syms)}
        self.solver = ca.nlpsol(self.name, "ipopt", self.nlp, {**IPOPT_OPTIONS, **(options or {})})

    def p_default(self, w: float) -> np.ndarray:
        return np.full(len(self.p_syms), float(w))

    def solve(self, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray | None, str]:
        from pneuid.errors import interruptible

        try:
            # CasADi reports Ctrl-C as a failed solve ("NonIpopt_Exception_Thrown"): make it an interrupt.
            with interruptible():
                sol = self.solver(x0=x0, p=p, lbx=self.v.lb, ubx=self.v.ub, lbg=self.c.lb, ubg=self.c.ub)
        except RuntimeError as exc:  # an evaluation error (NaN) aborts the solve
            return None, f"error: {exc}"
        x = np.asarray(sol["x"]).ravel()
        if not np.all(np.isfinite(x)):
            return None, "non-finite solution"
        self.last_g = np.asarray(sol["g"]).ravel()
        self.last_lam = np.asarray(sol["lam_g"]).ravel()
        return x, str(self.solver.stats().get("return_status", "unknown"))

    def active(self) -> list[str]:
        """Constraint families with a non-zero multiplier at the last solution (what limits the objective)."""
        lam = getattr(self, "last_lam", None)
        if lam is None:
            return []
        scale = max(float(np.max(np.abs(lam), initial=0.0)), 1e-12)
        fams: dict[str, int] = {}
        for fam, l, lo, hi in zip(self.c.family, lam, self.c.lb, self.c.ub):
            if lo == hi:
                continue  # equalities define the variables (crossovers, bandwidths)
            if abs(l) > 1e-6 * scale:
                fams[fam] = fams.get(fam, 0) + 1
        return [f"{k} ({n})" if n > 1 else k for k, n in fams.items()]

    def at_bounds(self, x: np.ndarray) -> list[str]:
        """Names of the (non-slack) variables that sit on a bound."""
        out = []
        for n, v, lo, hi in zip(self.v.names, x, self.v.lb, self.v.ub):
            if n.startswith("s_"):
                continue
            tol = 1e-6 * max(1.0, hi - lo)
            if v <= lo + tol:
                out.append(f"{n} (lower)")
            elif v >= hi - tol:
                out.append(f"{n} (upper)")
        return out

    def nyquist(self, L: CX, t: _Targets, fam: str, s_gm: Any, s_ms: Any, aspect: float = 0.0) -> None:
        """Sensitivity-peak and gain-margin conditions on one value L(jω).

        ``aspect`` is the gain-margin ellipse's height/width (default :data:`GM_ASPECT`); the
        exchange points use a disc (1.0), which still holds when the crossing moves a little.
        """
        aspect = aspect or GM_ASPECT
        if t.ms is not None:
            ms_db = t.ms + 3.0 * s_ms
            m2 = ca.exp(-ms_db * (math.log(10.0) / 10.0)) if self.elastic else 10.0 ** (-t.ms / 10.0)
            self.c.ge(_scaled((L + 1.0).abs2() - m2, L), f"sensitivity{fam}")
        if t.gm is not None:
            gc, gr = _gm_disc(t.gm - 3.0 * s_gm if self.elastic else t.gm)
            d = L - gc
            self.c.ge(_scaled(d.re * d.re + d.im * d.im / (aspect * aspect) - gr * gr, L), f"gain_margin{fam}")


def _update_params(p: np.ndarray, idx: list[int], new: list[float], cursor: dict[str, int], group: str) -> bool:
    """Write new exchange frequencies into p (round robin over the group's slots); True if anything changed."""
    changed = False
    for w in new:
        if any(abs(p[i] - w) <= 1e-6 * w for i in idx):
            continue
        k = cursor.get(group, 0)
        p[idx[k % len(idx)]] = w
        cursor[group] = k + 1
        changed = True
    return changed


@dataclass
class _Candidate:
    decoded: Any
    reached: dict[str, Any]
    status: str
    score: float
    violation: float
    at_bounds: list[str]
    rounds: int
    active: list[str] = field(default_factory=list)


# ====================================================================== pressure stage
@dataclass(frozen=True)
class PressureStart:
    """A starting point of the pressure NLP (the same controller shape for both chambers).

    Parameters
    ----------
    wc : float
        Gain crossover [rad/s] the start is designed for (k_p then follows from |L(jω_c)| = 1).
    ratio : float
        ω_c/ω_i of the PI.
    lead_deg : float
        Lead phase at ω_c (0: none).
    K : float or None
        Start value of a free K (None: the spec's).
    eps : float or None
        Start value of a free ε [rad/s].
    """

    wc: float
    ratio: float
    lead_deg: float = 0.0
    K: float | None = None
    eps: float | None = None


def _tau_total(model: DesignModel) -> float:
    m = model.pressure[0]
    return m.delay_s + m.valve_lag_s + m.sensor_lag_s


def pressure_starts(model: DesignModel, t: PressureTargets, n: int) -> list[PressureStart]:
    """``n`` deterministic starting points (a Halton sequence; the first is the centre of the box).

    The centre crossover is the one at which a PI on e^{−τs}/s (τ the delay plus the lags) has the
    target phase margin; with a predictor the range reaches higher.
    """
    pm = min(t.phase_margin_deg, 80.0)
    r0 = t.integral_ratio
    wc0 = max(math.radians(90.0 - pm - math.degrees(math.atan(1.0 / r0))), 0.05) / _tau_total(model)
    lo, hi = (0.5, 1.6) if t.predictor == "none" else (0.7, 2.5)
    out = []
    for i in range(n):
        u = _halton_point(i, 5)
        wc = wc0 * lo * (hi / lo) ** u[0]
        ratio = r0 ** (0.15 + 0.85 * u[1])  # ω_c/ω_i in [r0^0.15, r0]: the integral bound holds at the start
        lead = (0.15 + 0.6 * u[2]) * t.lead_max_deg if t.lead else 0.0
        K = t.K_bounds[0] + (t.K_bounds[1] - t.K_bounds[0]) * (0.2 + 0.6 * u[3]) if t.K_free else None
        e0, e1 = t.eps_bounds_rad_s
        eps = e0 * (e1 / e0) ** (0.2 + 0.6 * u[4]) if t.eps_free else None
        out.append(PressureStart(wc, ratio, lead, K, eps))
    return out


def _pressure_targets(t: PressureTargets) -> _Targets:
    return _Targets(t.phase_margin_deg, t.gain_margin_db, t.max_sensitivity_db, t.max_peak_db)


def _pressure_function(G: Any, ts: float, t: PressureTargets) -> ca.Function:
    """(q, ω) ↦ (Re L, Im L, Re T, Im T) of one sampled pressure loop, q = [k_p, k_i, (lead f, φ), (notch f, depth, ζ), (K, ε)].

    Built once in SX from the sampled design model; the NLP evaluates it at many frequencies through
    :func:`_mapped`, so its derivatives are generated once, not once per frequency.
    """
    nq = 2 + (2 if t.lead else 0) + (3 if t.notch else 0) + (2 if t.predictor == "msp" else 0)
    q = ca.SX.sym("q", nq)
    w = ca.SX.sym("w")
    k = 2
    lead = None
    if t.lead:
        lead = (q[k], q[k + 1])
        k += 2
    notches = []
    if t.notch:
        notches = [(q[k], q[k + 1], q[k + 2])]
        k += 3
    K: Any = 1.0
    eps: Any = 0.0
    if t.predictor == "msp":
        K, eps = q[k], q[k + 1]
    C = controller_dcx(w, ts, q[0], q[1], lead, notches)
    r = pressure_loop_dcx(G, C, predictor_dcx(t.predictor, w, ts, K, eps, t.tau_n_s), w)
    return ca.Function("pressure_loop", [q, w], [r["L"].re, r["L"].im, r["T"].re, r["T"].im])


def _mapped(f: ca.Function, q: Any) -> Callable[[Any], dict[str, CX]]:
    """ω (a number, an array, or a CasADi row/scalar) ↦ {"L": CX, "T": CX} of column vectors, by ``f.map``."""

    def fn(w: Any) -> dict[str, CX]:
        if isinstance(w, (list, tuple)):
            w = ca.horzcat(*w)
        elif isinstance(w, np.ndarray):
            w = ca.DM(w.reshape(1, -1))
        n = int(w.numel()) if hasattr(w, "numel") else 1
        w = ca.reshape(w, 1, n)
        out = f.map(n)(ca.repmat(q, 1, n), w)
        return {"L": CX(out[0].T, out[1].T), "T": CX(out[2].T, out[3].T)}

    return fn


class _PressureNLP(_Problem):
    """The pressure NLP (both chambers jointly, one ω_90 for f̂/f_ref)."""

    def __init__(self, model: DesignModel, t: PressureTargets, elastic: bool = False,
                 corners: Sequence[tuple[str, DesignModel]] = ()) -> None:
        super().__init__("pressure", elastic)
        self.model, self.t, self.corners = model, t, tuple(corners)
        qs: list[Any] = []
        tg = _pressure_targets(t)
        ts = model.ts_s
        w_hi = math.pi / ts
        w_top = NYQUIST_FRACTION * w_hi
        self.w_default = w_top
        grid = _design_grid(1.0, w_top)
        v, c = self.v, self.c
        lnw = (math.log(0.5), math.log(w_top))
        s_pm = self.slack("s_pm", max(t.phase_margin_deg - 1.0, 0.0) / 10.0)
        s_gm = self.slack("s_gm", t.gain_margin_db / 3.0) if t.gain_margin_db is not None else 0.0
        s_ms = self.slack("s_ms", 10.0) if t.max_sensitivity_db is not None else 0.0
        s_pk = self.slack("s_pk", 10.0) if t.max_peak_db is not None else 0.0
        pm = math.radians(t.phase_margin_deg) - math.radians(10.0) * s_pm
        self.loop_fns: list[Callable[[Any], dict[str, CX]]] = []
        on_grid: list[dict[str, CX]] = []
        for i in (0, 1):
            lkp = v.add(f"lkp{i}", math.log(0.5), math.log(5e3))
            lwi = v.add(f"lwi{i}", math.log(0.05), math.log(1e3))
            kp = ca.exp(lkp)
            q = [kp, kp * ca.exp(lwi)]
            if t.lead:
                lf = v.add(f"llead{i}", math.log(0.5), math.log(0.45 / ts))
                ph = v.add(f"ph{i}", 0.0, math.radians(t.lead_max_deg))
                q += [ca.exp(lf), ph]
                c.le(_lead_pole_log(lf, ph) - math.log(LEAD_POLE_MAX * 0.5 / ts), f"lead_pole{i + 1}")
            if t.notch:
                lnf = v.add(f"lnotch{i}", math.log(1.0), math.log(0.45 / ts))
                q += [ca.exp(lnf), 20.0 * v.add(f"depth{i}", 0.0, 2.0), v.add(f"zeta{i}", 0.05, 1.0)]
            if t.predictor == "msp":
                q.append(v.add(f"K{i}", *t.K_bounds) if t.K_free else ca.MX(t.K[i]))  # type: ignore[index]
                q.append(ca.exp(v.add(f"leps{i}", *(math.log(b) for b in t.eps_bounds_rad_s))) if t.eps_free
                         else ca.MX(t.eps_rad_s))
            lwc = v.add(f"lwc{i}", *lnw)
            qs.append(ca.vertcat(*q))
            fn = _mapped(_pressure_function(pressure_plant(model.pressure[i], ts), ts, t), ca.vertcat(*q))
            self.loop_fns.append(fn)
            Lc = fn(ca.exp(lwc))["L"]
            c.eq(Lc.abs2() - 1.0, f"crossover{i + 1}")
            c.ge(Lc.re + ca.cos(pm), f"phase_margin{i + 1}")
            c.ge(lwi - lwc + math.log(t.integral_ratio), f"integral{i + 1}")
            c.le(fn(_above(lwc, w_top))["L"].abs2() - 1.0, f"single_crossover{i + 1}")
            on_grid.append(fn(grid))  # evaluated once: the peak bound of f̂/f_ref below reuses T on the grid
            self.nyquist(on_grid[-1]["L"], tg, str(i + 1), s_gm, s_ms)
            self.nyquist(fn(ca.horzcat(*self.params(f"p{i + 1}", N_EXCHANGE)))["L"], tg, str(i + 1), s_gm, s_ms,
                         aspect=1.0)
        lw90 = v.add("lw90", *lnw)
        w90 = ca.exp(lw90)

        def F(w: Any) -> tuple[CX, CX, CX]:
            T1, T2 = self.loop_fns[0](w)["T"], self.loop_fns[1](w)["T"]
            return force_response_cx(T1, T2), T1, T2

        F90 = F(w90)[0]
        c.eq(F90.re, "bandwidth_90")
        c.le(F90.im, "bandwidth_90_sign", -1e-3)
        Fj, T1, T2 = F(w90 * ca.DM(BW_GRID).T)
        c.ge(Fj.re, "bandwidth_90_first")
        c.ge(Fj.abs2() - 0.5, "bandwidth_90_passband")
        for k, Tk in ((1, T1), (2, T2)):
            c.ge(Tk.re, f"bandwidth_90_first_chamber{k}")
            c.ge(Tk.abs2() - 0.5, f"bandwidth_90_passband_chamber{k}")
        if t.max_peak_db is not None:
            pk_db = t.max_peak_db + 3.0 * s_pk
            peak2 = ca.exp(pk_db * (math.log(10.0) / 10.0)) if elastic else 10.0 ** (t.max_peak_db / 10.0)
            c.le(force_response_cx(on_grid[0]["T"], on_grid[1]["T"]).abs2() - peak2, "peak")
            c.le(F(ca.horzcat(*self.params("F", N_EXCHANGE)))[0].abs2() - peak2, "peak")
        objective = -lw90
        if self.corners:
            # every corner: the same controller variables, its own crossovers and bandwidth; the
            # objective becomes the worst bandwidth (epigraph ln t ≤ ln ω_90,k for the nominal and each corner)
            lt = v.add("lt", *lnw)
            c.le(lt - lw90, "worst_bandwidth")
            peak2_c = None
            if t.max_peak_db is not None:
                peak2_c = (ca.exp((t.max_peak_db + 3.0 * s_pk) * (math.log(10.0) / 10.0)) if elastic
                           else 10.0 ** (t.max_peak_db / 10.0))
            for k, (label, cm) in enumerate(self.corners):
                c.le(lt - self._corner(k, label, cm, qs, tg, pm, grid, lnw, w_top, s_gm, s_ms, peak2_c),
                     "worst_bandwidth")
            objective = -lt
        self.build(objective, FREE_PREDICTOR_OPTIONS if (t.K_free or t.eps_free) else None)

    def _corner(self, k: int, label: str, cm: DesignModel, qs: Sequence[Any], tg: _Targets, pm: Any,
                grid: np.ndarray, lnw: tuple[float, float], w_top: float, s_gm: Any, s_ms: Any,
                peak2: Any) -> Any:
        """Margin, sensitivity, single-crossover and bandwidth conditions on corner ``k``; returns its ln ω_90."""
        v, c, t, ts = self.v, self.c, self.t, self.model.ts_s
        fns = []
        on_grid = []
        for i in (0, 1):
            fam = f"{i + 1}[{label}]"
            fn = _mapped(_pressure_function(pressure_plant(cm.pressure[i], ts), ts, t), qs[i])
            fns.append(fn)
            lwc = v.add(f"lwc{i}_c{k}", *lnw)
            Lc = fn(ca.exp(lwc))["L"]
            c.eq(Lc.abs2() - 1.0, f"crossover{fam}")
            c.ge(Lc.re + ca.cos(pm), f"phase_margin{fam}")
            c.le(fn(_above(lwc, w_top))["L"].abs2() - 1.0, f"single_crossover{fam}")
            on_grid.append(fn(grid))
            self.nyquist(on_grid[-1]["L"], tg, fam, s_gm, s_ms)
            self.nyquist(fn(ca.horzcat(*self.params(f"c{k}p{i + 1}", N_EXCHANGE)))["L"], tg, fam, s_gm, s_ms,
                         aspect=1.0)
        lw90 = v.add(f"lw90_c{k}", *lnw)

        def F(w: Any) -> tuple[CX, CX, CX]:
            T1, T2 = fns[0](w)["T"], fns[1](w)["T"]
            return force_response_cx(T1, T2), T1, T2

        w90 = ca.exp(lw90)
        F90 = F(w90)[0]
        c.eq(F90.re, f"bandwidth_90[{label}]")
        c.le(F90.im, f"bandwidth_90_sign[{label}]", -1e-3)
        Fj, T1, T2 = F(w90 * ca.DM(BW_GRID).T)
        c.ge(Fj.re, f"bandwidth_90_first[{label}]")
        c.ge(Fj.abs2() - 0.5, f"bandwidth_90_passband[{label}]")
        for j, Tj in ((1, T1), (2, T2)):
            c.ge(Tj.re, f"bandwidth_90_first_chamber{j}[{label}]")
            c.ge(Tj.abs2() - 0.5, f"bandwidth_90_passband_chamber{j}[{label}]")
        if peak2 is not None:
            c.le(force_response_cx(on_grid[0]["T"], on_grid[1]["T"]).abs2() - peak2, f"peak[{label}]")
            c.le(F(ca.horzcat(*self.params(f"c{k}F", N_EXCHANGE)))[0].abs2() - peak2, f"peak[{label}]")
        return lw90

    def decode(self, x: np.ndarray) -> tuple[tuple[LoopGains, LoopGains], tuple[PredictorSpec, PredictorSpec]]:
        val = self.v.values(x)
        t = self.t
        gains, preds = [], []
        for i in (0, 1):
            kp = math.exp(val[f"lkp{i}"])
            ki = kp * math.exp(val[f"lwi{i}"])
            lead_f, lead_ph = None, 0.0
            if t.lead and val[f"ph{i}"] > math.radians(0.05):
                lead_f, lead_ph = math.exp(val[f"llead{i}"]), math.degrees(val[f"ph{i}"])
            notches: tuple[tuple[float, float, float], ...] = ()
            if t.notch and 20.0 * val[f"depth{i}"] > 0.05:
                notches = ((math.exp(val[f"lnotch{i}"]), 20.0 * val[f"depth{i}"], val[f"zeta{i}"]),)
            gains.append(LoopGains(kp, ki, lead_f, lead_ph, notches))
            if t.predictor == "msp":
                K = val[f"K{i}"] if t.K_free else t.K[i]  # type: ignore[index]
                eps = math.exp(val[f"leps{i}"]) if t.eps_free else t.eps_rad_s
                preds.append(PredictorSpec("msp", float(K), float(eps), t.tau_n_s))
            elif t.predictor == "smith":
                preds.append(PredictorSpec("smith", 1.0, 0.0, t.tau_n_s))
            else:
                preds.append(PredictorSpec())
        return (gains[0], gains[1]), (preds[0], preds[1])

    def encode(self, start: PressureStart) -> np.ndarray:
        """x0 of a start: k_p from |L(jω_c)| = 1 at the start's crossover, ω_90 from the start's f̂/f_ref."""
        t, model = self.t, self.model
        val: dict[str, float] = {}
        gains, preds = [], []
        for i in (0, 1):
            if t.predictor == "msp":
                K = (start.K if start.K is not None else 0.5) if t.K_free else t.K[i]  # type: ignore[index]
                eps = (start.eps if start.eps is not None else 5.0) if t.eps_free else t.eps_rad_s
                pred = PredictorSpec("msp", float(K), float(eps), t.tau_n_s)  # type: ignore[arg-type]
            elif t.predictor == "smith":
                pred = PredictorSpec("smith", 1.0, 0.0, t.tau_n_s)
            else:
                pred = PredictorSpec()
            wi = start.wc / start.ratio
            lead_f = start.wc / TAU if (t.lead and start.lead_deg > 0) else None
            notches = ((0.3 / model.ts_s, 3.0, 0.3),) if t.notch else ()
            g1 = LoopGains(1.0, wi, lead_f, start.lead_deg if lead_f else 0.0, notches)
            sl = sampled_loops(model, (g1, g1), (pred, pred))
            L1 = complex(sl.loop_gain(i, np.exp(1j * np.array([start.wc]) * model.ts_s))[0])
            kp = 1.0 / max(abs(L1), 1e-12)
            gains.append(LoopGains(kp, kp * wi, lead_f, g1.lead_phase_deg, notches))
            preds.append(pred)
            val.update({f"lkp{i}": math.log(kp), f"lwi{i}": math.log(wi), f"lwc{i}": math.log(start.wc)})
            if t.lead:
                val[f"llead{i}"] = math.log(start.wc / TAU)
                val[f"ph{i}"] = math.radians(max(start.lead_deg, 1.0))
            if t.notch:
                val.update({f"lnotch{i}": math.log(0.3 / model.ts_s), f"depth{i}": 0.15, f"zeta{i}": 0.3})
            if t.K_free:
                val[f"K{i}"] = pred.K
            if t.eps_free:
                val[f"leps{i}"] = math.log(pred.eps_rad_s)
        sl = sampled_loops(model, gains, preds)
        w90 = an.phase_crossover_bandwidth(_ff(sl.force, model, "f/f_ref"), omega_limits=_limits(model))
        val["lw90"] = math.log(min(w90, 0.99 * NYQUIST_FRACTION * math.pi / model.ts_s) if math.isfinite(w90)
                               else 1.2 * start.wc)
        if self.corners:
            lws = [val["lw90"]]
            for k, (_label, cm) in enumerate(self.corners):
                slk = sampled_loops(cm, gains, preds)
                for i in (0, 1):
                    val[f"lwc{i}_c{k}"] = math.log(_crossover_near(lambda z, i=i: slk.loop_gain(i, z), cm, start.wc))
                w90k = an.phase_crossover_bandwidth(_ff(slk.force, cm, "f/f_ref"), omega_limits=_limits(cm))
                val[f"lw90_c{k}"] = math.log(min(w90k, 0.99 * NYQUIST_FRACTION * math.pi / cm.ts_s)
                                             if math.isfinite(w90k) else 1.2 * start.wc)
                lws.append(val[f"lw90_c{k}"])
            val["lt"] = min(lws)
        return self.v.vector(val)


def _crossover_near(L: Callable[[np.ndarray], np.ndarray], model: DesignModel, w0: float) -> float:
    """The gain crossover of the sampled loop L(z) nearest ``w0`` [rad/s] (``w0`` when |L| does not cross 1 near it)."""
    w_top = 0.99 * NYQUIST_FRACTION * math.pi / model.ts_s
    w = np.geomspace(max(w0 / 4.0, 0.6), min(4.0 * w0, w_top), 240)
    mag = np.abs(L(np.exp(1j * w * model.ts_s)))
    idx = np.nonzero(np.diff(np.sign(mag - 1.0)) != 0)[0]
    if not idx.size:
        return float(min(max(w0, 0.6), w_top))
    j = idx[np.argmin(np.abs(np.log(w[idx] / w0)))]
    return float(math.sqrt(w[j] * w[j + 1]))


def _pressure_targets_dict(t: PressureTargets) -> dict[str, Any]:
    return {"phase_margin_deg": t.phase_margin_deg, "gain_margin_db": t.gain_margin_db,
            "max_sensitivity_db": t.max_sensitivity_db, "max_peak_db": t.max_peak_db, "predictor": t.predictor,
            "K": "free" if t.K_free else (list(t.K) if t.predictor == "msp" and t.K else None),
            "eps_rad_s": "free" if t.eps_free else (t.eps_rad_s if t.predictor == "msp" else None),
            "tau_n_s": t.tau_n_s if t.predictor != "none" else None, "lead": t.lead, "notch": t.notch,
            "integral_ratio": t.integral_ratio}


def _pressure_eval(model: DesignModel, t: PressureTargets, decoded: Any,
                   corners: Sequence[tuple[str, DesignModel]] = ()
                   ) -> tuple[dict[str, Any], float, float, dict[str, list[float]]]:
    gains, preds = decoded
    reached = verify_pressure(model, gains, preds)
    tg = _pressure_targets(t)
    viol = sum(_violation(reached[f"pressure{i}"], tg) for i in (1, 2))
    viol += _violation({"stable": True, "phase_margin_deg": math.inf}, _Targets(0.0, None, None, t.max_peak_db),
                       reached["peak_db"])
    off = {f"p{i}": _offending(reached[f"pressure{i}"], tg) for i in (1, 2)}
    off["F"] = _offending({}, _Targets(0.0, None, None, t.max_peak_db), reached["peak_db"], reached["peak_hz"])
    score = reached["bandwidth_90_hz"]
    if corners:
        per: dict[str, dict[str, Any]] = {}
        scores = [score]
        for k, (label, cm) in enumerate(corners):
            rk, vk, sk, ok = _pressure_eval(cm, t, decoded)
            per[label] = rk
            viol += vk
            scores.append(sk)
            off.update({f"c{k}{g}": ws for g, ws in ok.items()})
        reached["robust"] = _robust_summary(reached, per, "pressure")
        score = min(scores)
    return reached, viol, score if math.isfinite(score) else -math.inf, off


_SUMMARY_KEYS = ("phase_margin_deg", "gain_crossover_hz", "gain_margin_db", "phase_crossover_hz",
                 "max_sensitivity_db", "stable", "spectral_radius")


def _robust_summary(nominal: dict[str, Any], per: dict[str, dict[str, Any]], stage: str) -> dict[str, Any]:
    """What ``[achieved]`` says of the corners: each corner's margins, and the worst corner of each quantity, named.

    ``nominal`` keeps its own values (the stage's top-level entries); the worst values are over the
    corners only, so that nominal and worst can be read side by side.
    """
    loops = ("pressure1", "pressure2") if stage == "pressure" else (None,)
    bw_key = "bandwidth_90_hz" if stage == "pressure" else "bandwidth_3db_hz"
    corners: dict[str, Any] = {}
    for label, r in per.items():
        entry: dict[str, Any] = {}
        for lp in loops:
            d = r[lp] if lp else r
            sub = {k: d.get(k) for k in _SUMMARY_KEYS}
            if lp:
                entry[lp] = sub
            else:
                entry.update(sub)
        entry[bw_key] = r.get(bw_key)
        if stage == "pressure":
            entry["peak_db"] = r.get("peak_db")
        else:
            entry["gain_crossover_hz"] = r.get("gain_crossover_hz")
        entry["stable"] = bool(r.get("stable", False))
        corners[label] = entry

    def worst(key: str, pick: Callable[[list[float]], float], default: float) -> tuple[float, str]:
        vals = []
        for label, r in per.items():
            for lp in loops:
                d = r[lp] if lp else r
                x = d.get(key, default)
                x = default if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)
                vals.append((x, label))
        x = pick([v for v, _ in vals])
        return x, next(lab for v, lab in vals if v == x)

    out: dict[str, Any] = {"corners": corners}
    for key, pick, default in (("phase_margin_deg", min, -math.inf), ("gain_margin_db", min, -math.inf),
                               ("max_sensitivity_db", max, math.inf), ("spectral_radius", max, math.inf)):
        x, lab = worst(key, pick, default)
        out[f"worst_{key}"], out[f"worst_{key}_corner"] = x, lab
    bws = [(float(r.get(bw_key, math.nan)), lab) for lab, r in per.items()]
    bws = [(-math.inf if math.isnan(b) else b, lab) for b, lab in bws]
    b, lab = min(bws)
    out[f"worst_{bw_key}"], out[f"worst_{bw_key}_corner"] = b, lab
    if stage == "position":
        g, lab = min((float(r.get("gain_crossover_hz", -math.inf)), lab) for lab, r in per.items())
        out["worst_gain_crossover_hz"], out["worst_gain_crossover_hz_corner"] = g, lab
    out["all_stable"] = all(bool(r.get("stable", False)) for r in per.values())
    out["nominal_" + bw_key] = nominal.get(bw_key)
    return out


@dataclass
class _Track:
    """The state of one start between exchange rounds."""

    best: _Candidate | None
    x: np.ndarray | None
    p: np.ndarray
    cursor: dict[str, int]
    rounds: int = 0
    open: bool = True
    """The last round found offending frequencies not yet in the NLP (another round may help)."""


def _run_start(problem: _Problem, x0: np.ndarray | None, evaluate: Callable[[Any], tuple[dict[str, Any], float, float, dict[str, list[float]]]],
               rounds: int = MAX_EXCHANGE + 1, track: _Track | None = None) -> _Track:
    """Solve from x0 (or go on with ``track``), verify, and re-solve with the verification's offending frequencies added (exchange)."""
    if track is None:
        track = _Track(None, x0, problem.p_default(problem.w_default), {})  # type: ignore[attr-defined]
    for _ in range(rounds):
        if not track.open or track.x is None:
            break
        x, status = problem.solve(track.x, track.p)
        track.open = False
        if x is None:
            break
        try:
            decoded = problem.decode(x)  # type: ignore[attr-defined]
            reached, viol, score, off = evaluate(decoded)
        except (ValueError, ZeroDivisionError, OverflowError, SolverError):
            break
        cand = _Candidate(decoded, reached, status, score, viol, problem.at_bounds(x), track.rounds, problem.active())
        track.rounds += 1
        best = track.best
        # a later round saw more exchange points: among results within tolerance it is the better verified
        if best is None or cand.violation == 0.0 or cand.violation < best.violation:
            if not (best is not None and best.violation == 0.0 and cand.violation > 0.0):
                track.best = cand
        changed = False
        for group, ws in off.items():
            if ws and group in problem.p_groups:
                changed |= _update_params(track.p, problem.p_groups[group], ws, cursor=track.cursor, group=group)
        track.x, track.open = x, changed
    return track


_FORK_TASK: Callable[[int], Any] | None = None


def _fork_call(i: int) -> Any:
    return _FORK_TASK(i)  # type: ignore[misc]


def _jobs(n: int) -> int:
    """Worker processes for ``n`` independent solves: ``PNEUID_JOBS`` if set, else the usable cores."""
    env = os.environ.get("PNEUID_JOBS", "").strip()
    try:
        want = int(env) if env else len(os.sched_getaffinity(0))
    except (ValueError, AttributeError):
        want = os.cpu_count() or 1
    return max(1, min(want, n))


def _map_starts(task: Callable[[int], Any], n: int, progress: Callable[[int, int], None] | None) -> list[Any]:
    """[task(0), ..., task(n−1)], on forked worker processes when more than one core is usable.

    The starts are independent and deterministic, so the result does not depend on the number of
    workers; the NLP solver and the verification are inherited by ``fork`` (never pickled).
    """
    from pneuid.errors import interruptible

    global _FORK_TASK
    jobs = _jobs(n)
    out: list[Any] = [None] * n
    if jobs <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        for i in range(n):
            out[i] = task(i)
            if progress:
                progress(i + 1, n)
        return out
    _FORK_TASK = task
    # A SIGINT seen here (or a worker's) ends as KeyboardInterrupt, whatever the pool made of it.
    with interruptible():
        pool = concurrent.futures.ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork"))
        try:
            futures = {pool.submit(_fork_call, i): i for i in range(n)}
            for done, fut in enumerate(concurrent.futures.as_completed(futures), 1):
                out[futures[fut]] = fut.result()
                if progress:
                    progress(done, n)
        except BaseException:
            # Do not wait for the other workers' solves (up to max_cpu_time each): stop them now.
            for proc in list((getattr(pool, "_processes", None) or {}).values()):
                proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        else:
            pool.shutdown(wait=True)
        finally:
            _FORK_TASK = None
    return out


def _open_by_score(tracks: Sequence[_Track]) -> list[int]:
    """Open tracks worth more exchange rounds, best first-round score first, one per distinct local optimum."""
    order = sorted((k for k, t in enumerate(tracks) if t.open and t.best is not None and math.isfinite(t.best.score)
                    and t.best.violation < PROMISING_VIOLATION), key=lambda k: -tracks[k].best.score)  # type: ignore[union-attr]
    out: list[int] = []
    for k in order:
        sc = tracks[k].best.score  # type: ignore[union-attr]
        if all(abs(sc - tracks[j].best.score) > SAME_OPTIMUM_REL * abs(sc) for j in out):  # type: ignore[union-attr]
            out.append(k)
    return out


def _verified_best(tracks: Sequence[_Track]) -> float:
    return max((t.best.score for t in tracks if t.best is not None and t.best.violation == 0.0), default=-math.inf)


def _multistart(nlp: Any, starts: Sequence[Any], evaluate: Any, key: str,
                progress: Callable[[int, int], None] | None) -> tuple[list[_Candidate], list[dict[str, Any]]]:
    """Solve and verify from every start: the candidates that came back and one history entry per start.

    Every start is solved once.  The exchange rounds (re-solves with the verification's offending
    frequencies added) then go on for the open first-round optima, best score first,
    :data:`EXCHANGE_BATCH` at a time, and stop once a verified design scores at least as well as every optimum
    still open: an exchange round only adds constraints, so it cannot raise a start's score above
    its first round's.
    """

    def first(k: int) -> _Track:
        try:
            x0 = nlp.encode(starts[k])
        except (ValueError, ZeroDivisionError, OverflowError):
            x0 = None
        return _run_start(nlp, x0, evaluate, rounds=1)

    tracks = _map_starts(first, len(starts), progress)
    pending = _open_by_score(tracks)
    while pending:
        bar = _verified_best(tracks)
        pending = [k for k in pending if tracks[k].best.score > bar]  # type: ignore[union-attr]
        # a fixed batch, not one per worker: which starts get exchange rounds must not depend on the machine
        batch, pending = pending[:EXCHANGE_BATCH], pending[EXCHANGE_BATCH:]
        if not batch:
            break
        for k, t in zip(batch, _map_starts(lambda j: _run_start(nlp, None, evaluate, MAX_EXCHANGE, tracks[batch[j]]),
                                           len(batch), None)):
            tracks[k] = t
    results = [t.best for t in tracks]
    history = [_history_entry(k, c, key) for k, c in enumerate(results)]
    return [c for c in results if c is not None], history


def _best_compromise(elastic: Any, starts: Sequence[Any], evaluate: Any, cands: list[_Candidate],
                     stage: str) -> _Candidate:
    """No start was feasible: re-solve half of them with elastic (slacked) targets, keep the least violation."""
    chosen = list(starts[: max(2, (len(starts) + 1) // 2)])

    def task(k: int) -> _Candidate | None:
        x0 = elastic.encode(chosen[k])
        x0[[elastic.v.index(n) for n in elastic.v.names if n.startswith("s_")]] = 0.0
        return _run_start(elastic, x0, evaluate).best

    cands = cands + [c for c in _map_starts(task, len(chosen), None) if c is not None]
    if not cands:
        raise SolverError(f"{stage} NLP: no start could be solved ({len(starts)} tried)")
    return min(cands, key=lambda c: (c.violation, -c.score))


def tune_pressure(model: DesignModel, t: PressureTargets, n_starts: int = 8,
                  starts: Sequence[PressureStart] | None = None,
                  progress: Callable[[int, int], None] | None = None,
                  corners: Sequence[tuple[str, DesignModel]] = ()
                  ) -> tuple[StageResult, tuple[LoopGains, LoopGains], tuple[PredictorSpec, PredictorSpec]]:
    """Tune both pressure loops for ``t``: the stage result, the gains and the predictors.

    ``starts`` overrides the deterministic starting points (:func:`pressure_starts`).  ``corners``
    (label, design model) are plants on which every target is held too, with the same controller;
    the objective is then the worst −90° bandwidth ω_90 [rad/s] over the nominal and the corners
    (docs/design.md §9.7).
    """
    t0 = time.perf_counter()
    corners = tuple(corners)
    starts = list(starts) if starts is not None else pressure_starts(model, t, n_starts)
    nlp = _PressureNLP(model, t, corners=corners)

    def evaluate(decoded: Any) -> tuple[dict[str, Any], float, float, dict[str, list[float]]]:
        return _pressure_eval(model, t, decoded, corners)

    cands, history = _multistart(nlp, starts, evaluate, "bandwidth_90_hz", progress)
    feasible = sorted((c for c in cands if c.violation == 0.0 and math.isfinite(c.score)), key=lambda c: -c.score)
    n_feasible = len(feasible)
    if feasible:
        best = feasible[0]
        status, unmet = "ok", []
    else:
        best = _best_compromise(_PressureNLP(model, t, elastic=True, corners=corners), starts, evaluate, cands,
                                "pressure")
        status = "infeasible"
        unmet = _pressure_unmet(best.reached, t)
        for label, cm in corners:
            unmet += [f"[{label}] {u}" for u in _pressure_unmet(_pressure_eval(cm, t, best.decoded)[0], t)]
        if not unmet and best.violation == 0.0:
            # the elastic re-solve found what no plain start did: a design that meets every target,
            # verified like the others on the sampled loop
            status, n_feasible = "ok", 1
    gains, preds = best.decoded
    for i in (0, 1):  # the kept design is verified already: only the continuous cross-check is added
        best.reached[f"pressure{i + 1}"]["continuous"] = _continuous_pressure(model, i, gains[i], preds[i])
    best.reached["at_bounds"] = best.at_bounds
    best.reached["active_constraints"] = best.active
    best.reached["exchange_rounds"] = best.rounds
    res = StageResult("pressure", status, _pressure_targets_dict(t), best.reached, unmet, len(starts), n_feasible,
                      best.status, time.perf_counter() - t0, history, _limit_notes(best))
    return res, gains, preds


def _pressure_unmet(reached: dict[str, Any], t: PressureTargets) -> list[str]:
    """The pressure targets ``reached`` misses, in words (empty when every one is met)."""
    tg = _pressure_targets(t)
    unmet = [f"pressure{i}: {s}" for i in (1, 2) for s in _shortfalls(reached[f"pressure{i}"], tg)]
    unmet += [f"f/f_ref: {s}" for s in _shortfalls({"stable": True, "phase_margin_deg": math.inf},
                                                    _Targets(0.0, None, None, t.max_peak_db), reached["peak_db"])]
    return unmet


_VAR_WORDS = {"ph": "lead phase", "lkp": "k_p", "lwi": "PI zero", "llead": "lead centre", "K": "predictor K",
              "leps": "predictor eps", "lnotch": "notch centre", "depth": "notch depth", "zeta": "notch width",
              "lwc": "crossover", "lw90": "bandwidth", "lwb": "bandwidth", "lt": "worst bandwidth"}


def _limit_notes(c: _Candidate) -> list[str]:
    """What limits the result: variables on a bound and the constraint families with non-zero multipliers."""
    out = []
    for b in c.at_bounds:
        name, side = b.split(" ", 1)
        corner = ""
        head, _, k = name.rpartition("_c")
        if head and k.isdigit():  # a corner's own variable (robust tuning): lwc0_c2 is chamber 1 on corner 2
            name, corner = head, f" on corner {int(k) + 1}"
        base = name if name in _VAR_WORDS else name.rstrip("0123456789")  # lw90 is a name, not lw of chamber 90
        idx = name[len(base):]
        where = f" (chamber {int(idx) + 1})" if idx and base not in ("lw90",) else ""
        out.append(f"{_VAR_WORDS.get(base, base)}{where}{corner} at its {side.strip('()')} bound")
    if c.active:
        out.append("active constraints: " + ", ".join(c.active))
    return out


def _history_entry(k: int, cand: _Candidate | None, key: str) -> dict[str, Any]:
    if cand is None:
        return {"start": k, "status": "failed"}
    return {"start": k, "status": cand.status, key: cand.score, "violation": round(cand.violation, 6),
            "exchange_rounds": cand.rounds}


# ====================================================================== position stage
@dataclass(frozen=True)
class PositionStart:
    """A starting point of the position NLP: crossover ω_c [rad/s], PI ratio ω_c/ω_i, lead phase [deg] at ω_c."""

    wc: float
    ratio: float
    lead_deg: float


def _position_phase_frequency(Gx: Any, lim: tuple[float, float], phase_deg: float) -> float:
    """First frequency where the unwrapped phase of G_x drops below ``phase_deg``."""
    w = np.geomspace(1.0, NYQUIST_FRACTION * lim[1], 3000)
    ph = an.frequency_response(Gx, w).phase_deg
    ph = ph - 360.0 * round((ph[0] + 180.0) / 360.0)  # G_x starts near −180° (double integrator)
    idx = np.nonzero(ph < phase_deg)[0]
    return float(w[idx[0]]) if idx.size else float(w[-1])


def position_starts(model: DesignModel, t: PositionTargets, gains: Sequence[LoopGains],
                    preds: Sequence[PredictorSpec], n: int) -> list[PositionStart]:
    """``n`` deterministic starting points; the centre crossover is where ∠G_x = −180° − φ_lead + PM + PI lag."""
    lead0 = 0.6 * t.lead_max_deg if t.lead else 0.0
    pi_lag = math.degrees(math.atan(1.0 / t.integral_ratio))
    Gx = _ff(sampled_loops(model, gains, preds).position_plant, model, "G_x")
    wc0 = _position_phase_frequency(Gx, _limits(model), -180.0 - lead0 + t.phase_margin_deg + pi_lag)
    out = []
    for i in range(n):
        u = _halton_point(i, 3)
        wc = wc0 * 0.4 * (1.5 / 0.4) ** u[0]
        ratio = t.integral_ratio ** (0.15 + 0.85 * u[1])
        lead = (0.35 + 0.6 * u[2]) * t.lead_max_deg if t.lead else 0.0
        out.append(PositionStart(wc, ratio, lead))
    return out


def _position_targets(t: PositionTargets) -> _Targets:
    return _Targets(t.phase_margin_deg, t.gain_margin_db, t.max_sensitivity_db, t.max_peak_db)


def _controller_function(ts: float, lead: bool, notch: bool) -> ca.Function:
    """(q, ω) ↦ (Re C_d, Im C_d, 0, 0) of PI · (lead) · (notch), q = [k_p, k_i, (lead f, φ), (notch f, depth, ζ)]."""
    q = ca.SX.sym("q", 2 + (2 if lead else 0) + (3 if notch else 0))
    w = ca.SX.sym("w")
    k = 2
    ld = None
    if lead:
        ld = (q[k], q[k + 1])
        k += 2
    nt = [(q[k], q[k + 1], q[k + 2])] if notch else []
    C = controller_dcx(w, ts, q[0], q[1], ld, nt)
    return ca.Function("controller", [q, w], [C.re, C.im, ca.SX(0.0), ca.SX(0.0)])


def _position_plant_function(model: DesignModel, gains: Sequence[LoopGains], preds: Sequence[PredictorSpec]) -> ca.Function:
    """(·, ω) ↦ (Re G_x, Im G_x, 0, 0) of the sampled position plant on fixed inner loops."""
    q = ca.SX.sym("q", 0)
    w = ca.SX.sym("w")
    G = position_plant_dcx(model, gains, preds, w)
    return ca.Function("position_plant", [q, w], [G.re, G.im, ca.SX(0.0), ca.SX(0.0)])


class _PositionNLP(_Problem):
    """The position NLP on fixed inner loops."""

    def __init__(self, model: DesignModel, t: PositionTargets, gains: Sequence[LoopGains],
                 preds: Sequence[PredictorSpec], elastic: bool = False,
                 corners: Sequence[tuple[str, DesignModel]] = ()) -> None:
        super().__init__("position", elastic)
        self.model, self.t, self.gains, self.preds = model, t, tuple(gains), tuple(preds)
        self.corners = tuple(corners)
        tg = _position_targets(t)
        ts = model.ts_s
        w_top = NYQUIST_FRACTION * math.pi / ts
        self.w_default = w_top
        band = _mode_band(model)
        grid = np.unique(np.concatenate([_design_grid(0.5, w_top), band]))
        # the inner loops are fixed numbers: G_x at the fixed frequencies is computed once, exactly
        Gx_num = sampled_loops(model, gains, preds).position_plant(np.exp(1j * grid * ts))
        v, c = self.v, self.c
        lnw = (math.log(0.2), math.log(w_top))
        s_pm = self.slack("s_pm", max(t.phase_margin_deg - 1.0, 0.0) / 10.0)
        s_gm = self.slack("s_gm", t.gain_margin_db / 3.0) if t.gain_margin_db is not None else 0.0
        s_ms = self.slack("s_ms", 10.0) if t.max_sensitivity_db is not None else 0.0
        s_pk = self.slack("s_pk", 10.0) if t.max_peak_db is not None else 0.0
        pm = math.radians(t.phase_margin_deg) - math.radians(10.0) * s_pm
        lkp = v.add("lkp", math.log(1.0), math.log(1e8))
        lwi = v.add("lwi", math.log(0.01), math.log(1e3))
        kp = ca.exp(lkp)
        q = [kp, kp * ca.exp(lwi)]
        if t.lead:
            lf = v.add("llead", math.log(0.1), math.log(0.45 / ts))
            ph = v.add("ph", 0.0, math.radians(t.lead_max_deg))
            q += [ca.exp(lf), ph]
            c.le(_lead_pole_log(lf, ph) - math.log(LEAD_POLE_MAX * 0.5 / ts), "lead_pole")
        if t.notch:
            fm = model.mech.mode_hz
            lnf = v.add("lnotch", math.log(0.5 * fm), math.log(min(2.0 * fm, 0.45 / ts)))
            q += [ca.exp(lnf), 20.0 * v.add("depth", 0.0, 2.0), v.add("zeta", 0.05, 1.0)]
        lwc = v.add("lwc", *lnw)
        # ω_b (the −3 dB bandwidth) is a variable only when it is the objective: as a by-stander its
        # "first −3 dB crossing" conditions would pin the design to whichever crossing it started at
        lwb = v.add("lwb", *lnw) if t.objective == "bandwidth" else None
        Cfn = _mapped(_controller_function(ts, t.lead, t.notch), ca.vertcat(*q))
        Gfn = _mapped(_position_plant_function(model, self.gains, self.preds), ca.MX(0, 1))

        def fn(w: Any, Gx: CX | None = None) -> dict[str, CX]:
            C = Cfn(w)["L"]
            return position_loop_cx(C, Gx if Gx is not None else Gfn(w)["L"])

        Lc = fn(ca.exp(lwc))["L"]
        c.eq(Lc.abs2() - 1.0, "crossover")
        c.ge(Lc.re + ca.cos(pm), "phase_margin")
        c.ge(lwi - lwc + math.log(t.integral_ratio), "integral")
        c.le(_scaled(fn(_above(lwc, w_top))["L"].abs2() - 1.0, CX(0.0)), "single_crossover")
        pk = 10.0 ** (t.max_peak_db / 10.0) if t.max_peak_db is not None else None
        if pk is not None and elastic:
            pk = ca.exp((t.max_peak_db + 3.0 * s_pk) * (math.log(10.0) / 10.0))
        L = fn(grid, CX(ca.DM(Gx_num.real), ca.DM(Gx_num.imag)))["L"]
        self.nyquist(L, tg, "", s_gm, s_ms)
        if pk is not None:
            c.le(_scaled(L.abs2() - pk * (L + 1.0).abs2(), L), "peak")  # |x/x_ref|² ≤ pk
        in_band = np.isin(grid, band)
        if in_band.any():  # gain-stabilise the structural mode: |L| < 1 across its band
            Lb = fn(grid[in_band], CX(ca.DM(Gx_num[in_band].real), ca.DM(Gx_num[in_band].imag)))["L"]
            c.le(_scaled(Lb.abs2() - 1.0, CX(0.0)), "mode_gain")
        L = fn(ca.horzcat(*self.params("x", N_EXCHANGE)))["L"]
        self.nyquist(L, tg, "", s_gm, s_ms, aspect=1.0)
        if pk is not None:
            c.le(_scaled(L.abs2() - pk * (L + 1.0).abs2(), L), "peak")
        if lwb is not None:
            wb = ca.exp(lwb)

            def bw_expr(w: Any) -> Any:
                L = fn(w)["L"]
                return _scaled(2.0 * L.abs2() - (L + 1.0).abs2(), L)  # ≥ 0 ⇔ |x/x_ref|² ≥ 1/2

            c.eq(bw_expr(wb), "bandwidth_3db")
            c.ge(bw_expr(wb * ca.DM(BW_GRID).T), "bandwidth_3db_first")
        if self.corners:
            # the same C_x on every corner's inner loops and mechanics; the crossover or bandwidth
            # objective becomes the worst one (epigraph), k_i is one variable for all corners anyway
            Cq = ca.vertcat(*q)
            objs = [lwb if t.objective == "bandwidth" else lwc]
            for k, (label, cm) in enumerate(self.corners):
                objs.append(self._corner(k, label, cm, Cq, tg, pm, lnw, w_top, s_gm, s_ms, pk))
            if t.objective == "integral":
                self.build(-(lkp + lwi))
            else:
                lt = v.add("lt", *lnw)
                for o in objs:
                    c.le(lt - o, "worst_" + ("bandwidth" if t.objective == "bandwidth" else "crossover"))
                self.build(-lt)
            return
        if t.objective == "bandwidth":
            self.build(-lwb)
        elif t.objective == "integral":
            self.build(-(lkp + lwi))  # ln k_i
        else:
            self.build(-lwc)

    def _corner(self, k: int, label: str, cm: DesignModel, Cq: Any, tg: _Targets, pm: Any,
                lnw: tuple[float, float], w_top: float, s_gm: Any, s_ms: Any, pk: Any) -> Any:
        """The position loop's conditions on corner ``k`` (its own inner loops, mass and mode).

        Returns its ln ω_c, or ln ω_b for the ``bandwidth`` objective.
        """
        v, c, t, ts = self.v, self.c, self.t, self.model.ts_s
        band = _mode_band(cm)
        grid = np.unique(np.concatenate([_design_grid(0.5, w_top), band]))
        Gx_num = sampled_loops(cm, self.gains, self.preds).position_plant(np.exp(1j * grid * ts))
        Cfn = _mapped(_controller_function(ts, t.lead, t.notch), Cq)
        Gfn = _mapped(_position_plant_function(cm, self.gains, self.preds), ca.MX(0, 1))

        def fn(w: Any, Gx: CX | None = None) -> dict[str, CX]:
            return position_loop_cx(Cfn(w)["L"], Gx if Gx is not None else Gfn(w)["L"])

        fam = f"[{label}]"
        lwc = v.add(f"lwc_c{k}", *lnw)
        Lc = fn(ca.exp(lwc))["L"]
        c.eq(Lc.abs2() - 1.0, f"crossover{fam}")
        c.ge(Lc.re + ca.cos(pm), f"phase_margin{fam}")
        c.le(_scaled(fn(_above(lwc, w_top))["L"].abs2() - 1.0, CX(0.0)), f"single_crossover{fam}")
        L = fn(grid, CX(ca.DM(Gx_num.real), ca.DM(Gx_num.imag)))["L"]
        self.nyquist(L, tg, fam, s_gm, s_ms)
        if pk is not None:
            c.le(_scaled(L.abs2() - pk * (L + 1.0).abs2(), L), f"peak{fam}")
        in_band = np.isin(grid, band)
        if in_band.any():
            Lb = fn(grid[in_band], CX(ca.DM(Gx_num[in_band].real), ca.DM(Gx_num[in_band].imag)))["L"]
            c.le(_scaled(Lb.abs2() - 1.0, CX(0.0)), f"mode_gain{fam}")
        L = fn(ca.horzcat(*self.params(f"c{k}x", N_EXCHANGE)))["L"]
        self.nyquist(L, tg, fam, s_gm, s_ms, aspect=1.0)
        if pk is not None:
            c.le(_scaled(L.abs2() - pk * (L + 1.0).abs2(), L), f"peak{fam}")
        if t.objective != "bandwidth":
            return lwc
        lwb = v.add(f"lwb_c{k}", *lnw)
        wb = ca.exp(lwb)

        def bw_expr(w: Any) -> Any:
            L = fn(w)["L"]
            return _scaled(2.0 * L.abs2() - (L + 1.0).abs2(), L)

        c.eq(bw_expr(wb), f"bandwidth_3db{fam}")
        c.ge(bw_expr(wb * ca.DM(BW_GRID).T), f"bandwidth_3db_first{fam}")
        return lwb

    def decode(self, x: np.ndarray) -> LoopGains:
        val = self.v.values(x)
        t = self.t
        kp = math.exp(val["lkp"])
        ki = kp * math.exp(val["lwi"])
        lead_f, lead_ph = None, 0.0
        if t.lead and val["ph"] > math.radians(0.05):
            lead_f, lead_ph = math.exp(val["llead"]), math.degrees(val["ph"])
        notches: tuple[tuple[float, float, float], ...] = ()
        if t.notch and 20.0 * val["depth"] > 0.05:
            notches = ((math.exp(val["lnotch"]), 20.0 * val["depth"], val["zeta"]),)
        return LoopGains(kp, ki, lead_f, lead_ph, notches)

    def encode(self, st: PositionStart) -> np.ndarray:
        t, model = self.t, self.model
        wi = st.wc / st.ratio
        lead_f = st.wc / TAU if t.lead else None
        lead_ph = st.lead_deg if t.lead else 0.0
        notches = ((model.mech.mode_hz, 6.0, 0.3),) if t.notch else ()
        g1 = LoopGains(1.0, wi, lead_f, lead_ph, notches)
        sl = sampled_loops(model, self.gains, self.preds)
        z1 = np.exp(1j * np.array([st.wc]) * model.ts_s)
        L1 = complex((g1.block().discrete(model.ts_s)(z1) * sl.position_plant(z1))[0])
        kp = 1.0 / max(abs(L1), 1e-300)
        g = LoopGains(kp, kp * wi, lead_f, lead_ph, notches)
        val = {"lkp": math.log(kp), "lwi": math.log(wi), "lwc": math.log(st.wc)}
        if t.objective == "bandwidth":
            Cd = g.block().discrete(model.ts_s)

            def T(z: np.ndarray) -> np.ndarray:
                L = Cd(z) * sl.position_plant(z)
                return L / (1.0 + L)

            try:
                wb = an.bandwidth(_ff(T, model, "x/x_ref"), omega_limits=_limits(model))
            except ValueError:
                wb = math.nan
            val["lwb"] = math.log(wb if math.isfinite(wb) else 1.3 * st.wc)
        if t.lead:
            val["llead"] = math.log(st.wc / TAU)
            val["ph"] = math.radians(max(lead_ph, 1.0))
        if t.notch:
            val.update({"lnotch": math.log(model.mech.mode_hz), "depth": 0.3, "zeta": 0.3})
        if self.corners:
            Cd = g.block().discrete(model.ts_s)
            objs = [val.get("lwb", val["lwc"])]
            for k, (_label, cm) in enumerate(self.corners):
                slk = sampled_loops(cm, self.gains, self.preds)

                def Lk(z: np.ndarray, slk: Any = slk) -> np.ndarray:
                    return Cd(z) * slk.position_plant(z)

                val[f"lwc_c{k}"] = math.log(_crossover_near(Lk, cm, st.wc))
                if t.objective == "bandwidth":
                    try:
                        wb = an.bandwidth(_ff(lambda z, Lk=Lk: Lk(z) / (1.0 + Lk(z)), cm, "x/x_ref"),
                                          omega_limits=_limits(cm))
                    except ValueError:
                        wb = math.nan
                    val[f"lwb_c{k}"] = math.log(wb if math.isfinite(wb) else 1.3 * st.wc)
                objs.append(val.get(f"lwb_c{k}", val[f"lwc_c{k}"]))
            val["lt"] = min(objs)
        return self.v.vector(val)


_OBJECTIVE_NAMES = {"crossover": "gain crossover", "bandwidth": "-3 dB bandwidth", "integral": "integral gain"}
_OBJECTIVE_KEYS = {"crossover": "gain_crossover_hz", "bandwidth": "bandwidth_3db_hz", "integral": "ki_N_m_s"}


def _position_targets_dict(t: PositionTargets) -> dict[str, Any]:
    return {"phase_margin_deg": t.phase_margin_deg, "gain_margin_db": t.gain_margin_db,
            "max_sensitivity_db": t.max_sensitivity_db, "max_peak_db": t.max_peak_db, "lead": t.lead,
            "notch": t.notch, "keep_from": t.keep_from, "integral_ratio": t.integral_ratio,
            "objective": _OBJECTIVE_NAMES[t.objective]}


def _position_eval(model: DesignModel, t: PositionTargets, gains: Sequence[LoopGains], preds: Sequence[PredictorSpec],
                   xg: LoopGains, corners: Sequence[tuple[str, DesignModel]] = ()
                   ) -> tuple[dict[str, Any], float, float, dict[str, list[float]]]:
    reached = verify_position(model, xg, gains, preds)
    tg = _position_targets(t)
    viol = _violation(reached, tg, reached["peak_db"])
    off = {"x": _offending(reached, tg, reached["peak_db"], reached["peak_hz"])}
    score = xg.ki if t.objective == "integral" else reached[_OBJECTIVE_KEYS[t.objective]]
    if corners:
        per: dict[str, dict[str, Any]] = {}
        scores = [score]
        for k, (label, cm) in enumerate(corners):
            rk, vk, sk, ok = _position_eval(cm, t, gains, preds, xg)
            per[label] = rk
            viol += vk
            scores.append(sk)
            off[f"c{k}x"] = ok["x"]
        reached["robust"] = _robust_summary(reached, per, "position")
        score = min(scores)
    return reached, viol, score if math.isfinite(score) else -math.inf, off


def tune_position(model: DesignModel, t: PositionTargets, gains: Sequence[LoopGains], preds: Sequence[PredictorSpec],
                  n_starts: int = 8, starts: Sequence[PositionStart] | None = None,
                  progress: Callable[[int, int], None] | None = None,
                  corners: Sequence[tuple[str, DesignModel]] = ()) -> tuple[StageResult, LoopGains]:
    """Tune C_fb^x on the closed inner loops (``gains``, ``preds``) for ``t``.

    ``corners`` (label, design model): plants on which every target is held too (each with the same
    inner-loop gains on its own pressure plant); a crossover or bandwidth objective becomes the
    worst one over the nominal and the corners (docs/design.md §9.7).
    """
    t0 = time.perf_counter()
    corners = tuple(corners)
    starts = list(starts) if starts is not None else position_starts(model, t, gains, preds, n_starts)
    nlp = _PositionNLP(model, t, gains, preds, corners=corners)

    def evaluate(xg: Any) -> tuple[dict[str, Any], float, float, dict[str, list[float]]]:
        return _position_eval(model, t, gains, preds, xg, corners)

    cands, history = _multistart(nlp, starts, evaluate, _OBJECTIVE_KEYS[t.objective], progress)
    feasible = [c for c in cands if c.violation == 0.0 and math.isfinite(c.score)]
    if feasible:
        best = max(feasible, key=lambda c: c.score)
        status, unmet = "ok", []
    else:
        best = _best_compromise(_PositionNLP(model, t, gains, preds, elastic=True, corners=corners), starts, evaluate,
                                cands, "position")
        status = "infeasible"
        unmet = [f"position: {s}" for s in _shortfalls(best.reached, _position_targets(t), best.reached["peak_db"])]
        for label, r in best.reached.get("robust", {}).get("corners", {}).items():
            full = verify_position(dict(corners)[label], best.decoded, gains, preds)
            unmet += [f"[{label}] position: {s}" for s in _shortfalls(full, _position_targets(t), full["peak_db"])]
        if not unmet and best.violation == 0.0:  # the elastic re-solve met every target (verified)
            status, feasible = "ok", [best]
    best.reached["at_bounds"] = best.at_bounds
    best.reached["active_constraints"] = best.active
    best.reached["exchange_rounds"] = best.rounds
    res = StageResult("position", status, _position_targets_dict(t), best.reached, unmet, len(starts), len(feasible),
                      best.status, time.perf_counter() - t0, history, _limit_notes(best))
    return res, best.decoded


# ====================================================================== the whole tuner
def _as_model(plant: PlantConfig | DesignModel, valve_timing: Any) -> DesignModel:
    if isinstance(plant, DesignModel):
        return plant
    return DesignModel.from_plant(plant, valve_timing)


def robust_corners(ranges: Sequence[Any], corners: str | int = "all") -> list[tuple[str, dict[str, float]]]:
    """The corner plants (label, parameter values) the robust NLPs hold (docs/design.md §9.7).

    ``"all"``: each uncertain parameter at its low and at its high end with the others nominal, then
    all low and all high (the corners of ``pneuid robustness``); a number N: the first N of all high,
    all low, then each parameter's high and low end.  All high comes first because a longer delay
    and a heavier mass both cost phase, the usual worst case; all low is the other extreme of the box.
    """
    from pneuid.robustness import plant_set

    found = [(label, values) for kind, label, values in plant_set(ranges, samples=0).plants if kind == "corner"]
    if corners == "all":
        return found
    by_label = dict(found)
    order = ["all high", "all low"] + [f"{r.name} {end}" for r in ranges for end in ("high", "low")]
    return [(lab, by_label[lab]) for lab in order if lab in by_label][: int(corners)]


def corner_models(plant: PlantConfig, valve_timing: Any, robust: Any) -> tuple[tuple[str, DesignModel], ...]:
    """(label, design model) of every corner plant of ``robust`` (a :class:`~pneuid.tuning.spec.RobustSpec`).

    The plant is perturbed as ``pneuid robustness`` perturbs it (:func:`pneuid.robustness.perturbed_plant`,
    the valve timing shifted by the same delay and lag offsets, ``valve_gain`` on the pressure plant);
    a fitted valve model's standard errors add ``fit_delay_s`` / ``fit_lag_s`` as there.

    Raises
    ------
    InputError
        The tolerance file or the inline tables are not valid (file, key and problem).
    """
    from pneuid import robustness as rb

    stderr = rb.fit_stderr(valve_timing) if valve_timing is not None and not isinstance(valve_timing, (tuple, list)) \
        else None
    if robust.tolerances is not None:
        ranges = rb.load_tolerances(robust.tolerances, plant, stderr)
    else:
        ranges = rb.load_tolerances(None, plant, stderr, tables=robust.tolerance_tables(),
                                    source="[robust].tolerances")
    return tuple((label, rb.perturbed_model(plant, valve_timing, values))
                 for label, values in robust_corners(ranges, robust.corners))


_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_CACHE_SIZE = 32


def _cached(key: tuple[Any, ...], make: Callable[[], Any]) -> tuple[Any, bool]:
    """A deep copy of the cached value of ``key`` (computed by ``make`` on a miss) and whether it was a hit.

    Tuning is deterministic, so the same design model and targets give the same stage; a preset
    that keeps another's position gains, or two presets with the same pressure targets, reuse it.
    """
    hit = key in _CACHE
    if hit:
        _CACHE.move_to_end(key)  # least recently used first out
    else:
        _CACHE[key] = make()
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.popitem(last=False)
    return copy.deepcopy(_CACHE[key]), hit


def clear_cache() -> None:
    """Forget every cached stage (the tuner is deterministic; this only frees memory or times a cold run)."""
    _CACHE.clear()


def _tune_cached(model: DesignModel, spec: TuneSpec, valve_model: str) -> TuneResult:
    return _cached(("tune", model, spec, valve_model), lambda: _tune(model, spec, valve_model, None))[0]


def tune(plant: PlantConfig | DesignModel, valve_timing: Any = None, spec: TuneSpec | str | None = None,
         progress: Callable[[int, int], None] | None = None, valve_model: str = "plant") -> TuneResult:
    """Tune the cascade for ``spec`` on the design model of ``plant``.

    Parameters
    ----------
    plant : PlantConfig or DesignModel
        The plant configuration (geometry, mass, friction, mode, sensor lag, sample time; its valve
        timing unless ``valve_timing`` is given), or a ready design model.
    valve_timing : optional
        One object or one per chamber with ``delay_s`` and ``lag_s`` (a fitted valve model works:
        its ``transport_delay_s`` is used), see :func:`pneuid.tuning.model.as_valve_timing`.
    spec : TuneSpec or preset name, optional
        What to reach (default preset case3).  With ``spec.robust`` every target is held on the
        corner plants of its tolerance set too (:func:`corner_models`, docs/design.md §9.7).
    progress : callable(done, total), optional
        Called after each start of each NLP.
    valve_model : str
        Written into the controller file ("plant" or the fitted valve JSON's path).

    Returns
    -------
    TuneResult
        Unreachable targets do not raise: the stage is reported infeasible with the best compromise.
        For the proposed structure outside the paper's presets (``beyond``, or a spec of one's own),
        the controller carries the model feedforward with the valve delay as preview
        (:func:`pneuid.control.cascade.with_model_feedforward`); case 1–3 keep the paper's (9).
    """
    model = _as_model(plant, valve_timing)
    if spec is None:
        spec = preset("case3")
    elif isinstance(spec, str):
        spec = preset(spec)
    corners: tuple[tuple[str, DesignModel], ...] = ()
    if spec.robust is not None:
        if not isinstance(plant, PlantConfig):
            from pneuid.errors import InputError

            raise InputError("tune", "plant", "robust tuning perturbs a plant configuration: pass a PlantConfig, "
                             "not a DesignModel")
        corners = corner_models(plant, valve_timing, spec.robust)
    from pneuid.runtime.threads import one_blas_thread

    with one_blas_thread():  # the starts' workers fork from here and inherit it
        result = _tune(model, spec, valve_model, progress, corners)
    if isinstance(plant, PlantConfig) and result.spec.structure == "proposed" and spec.preset not in PAPER_PRESETS:
        # beyond the paper: the model feedforward with the delay as preview (docs/design.md §6); the
        # paper's cases keep (9) so that their tables stay comparable
        t = model.timing[0]
        result.spec = with_model_feedforward(result.spec, plant, SimpleNamespace(delay_s=t.delay_s + t.lag_s))
    return result.with_inputs(plant, valve_timing)


def _tune(model: DesignModel, spec: TuneSpec, valve_model: str, progress: Callable[[int, int], None] | None,
          corners: tuple[tuple[str, DesignModel], ...] = ()) -> TuneResult:
    t0 = time.perf_counter()
    n_p, n_x = spec.pressure_starts, spec.position_starts
    keep = spec.position.keep_from
    total = n_p + n_x
    done = [0]

    def tick(_k: int, _n: int) -> None:
        done[0] += 1
        if progress:
            progress(done[0], total)

    # the corners' pressure plants only: a corner that changes the mechanics alone adds no pressure constraints
    pcorners = tuple((lab, cm) for lab, cm in corners if cm.pressure != model.pressure)
    pcorners = tuple((lab, cm) for j, (lab, cm) in enumerate(pcorners)
                     if all(cm.pressure != other.pressure for _l, other in pcorners[:j]))
    (pres, gains, preds), hit = _cached(("pressure", model, spec.pressure, n_p) + ((pcorners,) if pcorners else ()),
                                        lambda: tune_pressure(model, spec.pressure, n_p, progress=tick,
                                                              corners=pcorners))
    if hit:
        for _ in range(n_p):
            tick(0, n_p)
    if keep is None:
        (xres, xg), hit = _cached(("position", model, spec.position, gains, preds, n_x) + ((corners,) if corners else ()),
                                  lambda: tune_position(model, spec.position, gains, preds, n_x, progress=tick,
                                                        corners=corners))
        if hit:
            for _ in range(n_x):
                tick(0, n_x)
    else:
        ref = _tune_cached(model, replace(preset(keep), n_starts=spec.n_starts), valve_model)
        xg = ref.spec.position
        reached = verify_position(model, xg, gains, preds)
        t = spec.position
        targets = _position_targets_dict(t)
        targets["note"] = (f"position gains kept from {keep} (tuned there for its own targets) and not retuned; "
                           "the margins they have on these inner loops are reported")
        if corners:
            per = {lab: verify_position(cm, xg, gains, preds) for lab, cm in corners}
            reached["robust"] = _robust_summary(reached, per, "position")
        reached["kept_from"] = keep
        reached["kept_from_reached"] = {k: ref.position.reached.get(k) for k in (
            "gain_margin_db", "phase_crossover_hz", "phase_margin_deg", "gain_crossover_hz", "bandwidth_3db_hz")}
        xres = StageResult("position", "kept", targets, reached, [], 0, 0, f"kept from {keep}",
                           ref.position.wall_time_s)
        if not reached.get("stable", False):
            xres.unmet.append("position: closed loop not stable with the kept gains")
        xres.notes += [f"kept gains (not retuned, not required): {m}"
                       for m in _shortfalls(reached, _position_targets(t), reached["peak_db"])
                       if "not stable" not in m]
        for lab, d in (per.items() if corners else ()):
            if not d.get("stable", False):  # a corner the kept gains do not hold: the tuning is not ok
                xres.unmet.append(f"[{lab}] position: closed loop not stable with the kept gains")
                xres.status = "infeasible"
            xres.notes += [f"[{lab}] kept gains (not retuned, not required): {m}"
                           for m in _shortfalls(d, _position_targets(t), d["peak_db"]) if "not stable" not in m]
        done[0] += n_x
        if progress:
            progress(done[0], total)
    structure = "conventional" if all(p.type == "none" for p in preds) else "proposed"
    wall = time.perf_counter() - t0
    result = TuneResult(CascadeSpec(name=spec.name, structure=structure, ts_s=model.ts_s, position=xg,
                                    pressure=gains, predictor=preds, valve_model=valve_model),
                        spec, model, pres, xres, wall)
    achieved = {
        "status": result.status,
        "tuner": "pneuid.tuning: CasADi/IPOPT on the sampled design model (the implemented 1 kHz loop), verified on it",
        "preset": spec.preset,
        "design_model": {
            "delay_s": [m.delay_s for m in model.pressure], "valve_lag_s": [m.valve_lag_s for m in model.pressure],
            "sensor_lag_s": model.sensor_lag_s, "mass_kg": model.mech.mass_kg,
            "viscous_N_s_m": model.mech.viscous_N_s_m, "mode_enabled": model.mech.mode_enabled,
            "mode_hz": model.mech.mode_hz,
            "note": ("margins and bandwidths are those of the implemented sampled loop at ts_s: discrete controller "
                     "and predictor, ZOH plant exp(-D s) / (s (1 + lag s)(1 + sensor s)) with D = delay_s - ts_s/2 "
                     "in whole and fractional samples"),
        },
        "pressure": pres.as_dict(),
        "position": xres.as_dict(),
    }
    if corners:
        achieved["robust"] = {
            "corners": [lab for lab, _m in corners],
            "pressure_corners": [lab for lab, _m in pcorners],
            "design_models": {lab: {"delay_s": [m.delay_s for m in cm.pressure],
                                    "valve_lag_s": [m.valve_lag_s for m in cm.pressure],
                                    "valve_gain": cm.pressure[0].gain, "mass_kg": cm.mech.mass_kg,
                                    "mode_hz": cm.mech.mode_hz} for lab, cm in corners},
            "note": ("every target is held on the nominal design model and on each corner at once, the "
                     "objective the worst bandwidth; each stage's [robust] gives every corner's margins and "
                     "the worst corner of each quantity; status ok only when every corner meets every target"),
        }
    result.spec = replace(result.spec, achieved=_clean(achieved))
    return result
