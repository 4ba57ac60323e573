"""Is a fitted model adequate? Residual analysis and one verdict for every fit (docs/design.md §5.6).

The checks of system-identification practice, shared by ``fit-valve`` and ``fit-stage``:

- :func:`residual_test`: one output's residual ε — its autocorrelation ρ_εε(τ), τ = 0..M, and its
  cross-correlation ρ_εu(τ), τ = −M..M, with each input u, with the 99 % band ±2.58/√N of white
  residuals; verdicts *white* and *independent of the inputs*. An output-error model has no noise
  model, so a coloured residual alone is no defect (the standard errors account for it, see
  :func:`hac_covariance`); a residual that the inputs predict is. Its band therefore uses the
  variance of ρ_εu(τ) for a coloured residual, (1/N)·Σ_k ρ_εε(k)ρ_uu(k) (Bartlett's formula), and
  only τ ≥ 0 (the input before the residual) counts: in closed loop the residual drives later
  inputs through the controller (τ < 0).
- :func:`assess`: the verdict ``adequate`` with its reasons (NRMSE, held-out against fitted,
  parameters on a physical bound, residuals that depend on the inputs, too few independent
  samples) and what to try.
- :func:`hac_covariance`: the Newey–West (Bartlett-kernel) sandwich covariance of least-squares
  parameters with serially correlated residuals.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

__all__ = ["Adequacy", "Thresholds", "ResidualTest", "THRESHOLDS", "assess", "correlation_pairs", "hac_covariance",
           "integrated_time", "plot_residual_tests", "residual_test"]

Z99 = 2.576
"""Two-sided 99 % quantile of the standard normal: the band ±Z99/√N of a white residual's correlations."""


@dataclass(frozen=True)
class Thresholds:
    """The thresholds of the adequacy verdict (their reasons in docs/design.md §5.6).

    Attributes
    ----------
    nrmse_max : float
        Largest NRMSE of any output, fitted or held out (0.05 = 5 % of the measured range).
    held_out_ratio : float
        Held-out NRMSE above this multiple of the fitted one (of the same output) …
    held_out_floor : float
        … and above this NRMSE: the model does not carry over to new data.
    dependence_rho : float
        A residual whose cross-correlation with an input exceeds its 99 % band and this
        magnitude (the input explains ≥ 9 % of the residual's variance at one lag) …
    dependence_floor : float
        … on an output whose fitted NRMSE exceeds this: below it, what the inputs predict of the
        residual is below 1 % of the range, inside every tolerance a design on the model allows for.
    samples_per_parameter : float
        Fewest independent residual samples (N_eff = N/τ_int) per fitted parameter: below one, the
        covariance of the scores (the sandwich's Ω) cannot be estimated and no standard error holds.
    strong_correlation : float
        |ρ| between two parameters flagged in the report (the data barely tell them apart).
    """

    nrmse_max: float = 0.05
    held_out_ratio: float = 1.5
    held_out_floor: float = 0.02
    dependence_rho: float = 0.3
    dependence_floor: float = 0.01
    samples_per_parameter: float = 1.0
    strong_correlation: float = 0.95


THRESHOLDS = Thresholds()
"""The thresholds every fit uses."""


# --------------------------------------------------------------------------------------------------
# correlations
def _lag_products(a: np.ndarray, b: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """Σ_t a(t+τ)·b(t) for each τ in ``lags`` (over the overlap)."""
    n = len(a)
    out = np.zeros(len(lags))
    for i, tau in enumerate(lags):
        t = int(tau)
        if abs(t) >= n:
            continue
        out[i] = float(a[t:] @ b[:n - t]) if t >= 0 else float(a[:n + t] @ b[-t:])
    return out


def _autocov_fft(x: np.ndarray, nlag: int) -> np.ndarray:
    """Σ_t x(t+k)·x(t), k = 0..nlag, by FFT."""
    n = len(x)
    spec = np.fft.rfft(x, 2 * n)
    ac = np.fft.irfft(spec * np.conj(spec))[:n]
    out = np.zeros(nlag + 1)
    k = min(nlag, n - 1)
    out[:k + 1] = ac[:k + 1]
    return out


def integrated_time(rho: np.ndarray) -> float:
    """Integrated autocorrelation time τ_int = 1 + 2Σ_{k≥1} ρ(k) [samples], summed up to where ρ first falls below 0.05.

    N/τ_int is the effective number of independent samples of a residual.
    """
    below = np.flatnonzero(rho[1:] < 0.05)
    cut = int(below[0]) + 1 if below.size else len(rho)
    return max(1.0, 1.0 + 2.0 * float(np.sum(rho[1:cut])))


@dataclass(frozen=True)
class ResidualTest:
    """Residual analysis of one output (see :func:`residual_test`).

    Attributes
    ----------
    output : str
        Name of the output (``p1``, ``p2``, ``x``).
    inputs : tuple of str
        Names of the inputs.
    n : int
        Residual samples N (over all pieces).
    auto : ndarray (M+1,)
        ρ_εε(τ), τ = 0..M (ρ_εε(0) = 1).
    cross : ndarray (n_inputs, 2M+1)
        ρ_εu(τ) = Σ ε(t+τ)u(t)/(N σ_ε σ_u), τ = −M..M.
    band : float
        ±2.58/√N: the 99 % band of a white residual.
    cross_band : ndarray (n_inputs,)
        The 99 % band of ρ_εu for this (coloured) residual and input: 2.58·√(Σ_k ρ_εε(k)ρ_uu(k)/N).
    auto_outside, cross_outside : int
        Lags τ = 1..M (autocorrelation) and τ = 0..M, all inputs (cross-correlation) outside the band.
    allowed_auto, allowed_cross : int
        How many outside lags chance gives at 99 % (binomial, 1 % per lag) before the verdict turns.
    tau_int : float
        Integrated autocorrelation time of the residual [samples].
    white, independent : bool
    """

    output: str
    inputs: tuple[str, ...]
    n: int
    auto: np.ndarray
    cross: np.ndarray
    band: float
    cross_band: np.ndarray
    auto_outside: int
    cross_outside: int
    allowed_auto: int
    allowed_cross: int
    tau_int: float
    white: bool
    independent: bool

    @property
    def max_lag(self) -> int:
        """M [samples]."""
        return len(self.auto) - 1

    @property
    def n_eff(self) -> float:
        """Effective number of independent residual samples N/τ_int."""
        return self.n / self.tau_int

    def worst_dependence(self) -> tuple[str, int, float, float]:
        """(input, lag τ ≥ 0, ρ_εu(τ), its band) of the largest |ρ_εu(τ)|/band over τ ≥ 0."""
        M = self.max_lag
        pos = self.cross[:, M:]
        ratio = np.abs(pos) / np.maximum(self.cross_band[:, None], 1e-300)
        i, k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
        return self.inputs[i], int(k), float(pos[i, k]), float(self.cross_band[i])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the verdicts, the bands and the correlations."""
        name, lag, rho, band = self.worst_dependence()
        return {"output": self.output, "inputs": list(self.inputs), "samples": self.n, "max_lag": self.max_lag,
                "white": self.white, "independent_of_inputs": self.independent,
                "band_99": self.band, "cross_band_99": [float(x) for x in self.cross_band],
                "autocorrelation_outside": self.auto_outside, "autocorrelation_allowed": self.allowed_auto,
                "cross_correlation_outside": self.cross_outside, "cross_correlation_allowed": self.allowed_cross,
                "max_abs_autocorrelation": float(np.max(np.abs(self.auto[1:]))) if self.max_lag else 0.0,
                "worst_cross_correlation": {"input": name, "lag": lag, "rho": rho, "band_99": band},
                "integrated_time_samples": self.tau_int, "effective_samples": self.n_eff,
                "autocorrelation": [float(x) for x in self.auto],
                "cross_correlation": {u: [float(x) for x in row] for u, row in zip(self.inputs, self.cross)}}

    def line(self) -> str:
        """One report line: the verdicts and the figures behind them."""
        name, lag, rho, band = self.worst_dependence()
        auto = float(np.max(np.abs(self.auto[1:]))) if self.max_lag else 0.0
        return (f"  {self.output:<4} {'white' if self.white else 'not white':<10} "
                f"(|ρ_εε| ≤ {auto:.2f}, {self.auto_outside}/{self.max_lag} lags outside ±{self.band:.3f}; "
                f"N_eff {self.n_eff:.0f})  "
                f"{'independent of inputs' if self.independent else 'NOT independent of inputs'} "
                f"({self.cross_outside} lags outside; worst ρ_εu {rho:+.2f} with {name} at τ = {lag}, band ±{band:.3f})")


def _allowed(trials: int, p: float = 0.01, level: float = 0.99) -> int:
    """The count of chance exceedances a white residual stays within at ``level`` (binomial(trials, p))."""
    # The binomial quantile summed directly (scipy.stats costs seconds to import).
    n = max(int(trials), 1)
    term = (1.0 - p) ** n
    cdf, k = term, 0
    while cdf < level and k < n:
        term *= (n - k) / (k + 1) * p / (1.0 - p)
        k += 1
        cdf += term
    return k


def residual_test(output: str, pieces: Sequence[tuple[np.ndarray, np.ndarray]], inputs: Sequence[str],
                  max_lag: int = 50) -> ResidualTest:
    """Autocorrelation of one output's residual and its cross-correlation with each input.

    Parameters
    ----------
    output : str
        Name of the output.
    pieces : sequence of (ndarray (n,), ndarray (n, m))
        Contiguous stretches (runs, segments) of the residual ε = simulated − measured and of the m
        inputs over the same samples; lagged products are taken within a stretch only.
    inputs : sequence of str
        The m input names.
    max_lag : int
        M [samples] (cut to a tenth of the shortest stretch).

    Returns
    -------
    ResidualTest
    """
    pieces = [(np.asarray(e, float).ravel(), np.asarray(u, float).reshape(len(e), -1)) for e, u in pieces if len(e)]
    if not pieces:
        raise ValueError("no residual samples")
    m = pieces[0][1].shape[1]
    n = sum(len(e) for e, _ in pieces)
    # Lags up to a tenth of the typical stretch (a shorter last segment contributes where it reaches).
    M = int(max(1, min(max_lag, int(np.median([len(e) for e, _ in pieces])) // 10)))
    e_mean = sum(float(e.sum()) for e, _ in pieces) / n
    u_mean = sum(u.sum(axis=0) for _, u in pieces) / n
    ec = [e - e_mean for e, _ in pieces]
    uc = [u - u_mean for _, u in pieces]
    # Long lags for the band of the cross-correlation (Bartlett's formula needs ρ_εε·ρ_uu summed).
    L = int(max(M, min(min(len(e) for e in ec) // 4, 2000)))
    see = sum(_autocov_fft(e, L) for e in ec)
    suu = [sum(_autocov_fft(u[:, j], L) for u in uc) for j in range(m)]
    var_e = max(see[0], 1e-300)
    rho_e = see / var_e
    auto = rho_e[:M + 1].copy()
    lags = np.arange(-M, M + 1)
    cross = np.zeros((m, 2 * M + 1))
    cross_band = np.zeros(m)
    taper = 1.0 - np.arange(L + 1) / (L + 1)  # Bartlett: keeps the variance estimate positive
    for j in range(m):
        var_u = suu[j][0]
        if var_u <= 0:
            cross_band[j] = Z99 / math.sqrt(n)
            continue
        cross[j] = sum(_lag_products(e, u[:, j], lags) for e, u in zip(ec, uc)) / math.sqrt(var_e * var_u)
        rho_u = suu[j] / var_u
        s = 1.0 + 2.0 * float(np.sum((taper * rho_e * rho_u)[1:]))
        cross_band[j] = Z99 * math.sqrt(max(s, 1.0) / n)
    band = Z99 / math.sqrt(n)
    auto_out = int(np.sum(np.abs(auto[1:]) > band))
    pos = cross[:, M:]
    cross_out = int(np.sum(np.abs(pos) > cross_band[:, None]))
    allowed_a, allowed_c = _allowed(M), _allowed(m * (M + 1))
    return ResidualTest(output, tuple(inputs), n, auto, cross, band, cross_band, auto_out, cross_out, allowed_a,
                        allowed_c, integrated_time(rho_e), auto_out <= allowed_a, cross_out <= allowed_c)


# --------------------------------------------------------------------------------------------------
# the covariance for correlated residuals
def hac_covariance(blocks: Sequence[tuple[np.ndarray, np.ndarray]], hinv: np.ndarray, bandwidth: int | None = None,
                   ) -> tuple[np.ndarray, int]:
    """Newey–West sandwich H⁻¹ Ω H⁻¹ of least-squares parameters whose residuals are serially correlated.

    Ω = Σ_{|k| ≤ B} (1 − |k|/(B+1)) Σ_t s_t s_{t+k}ᵀ with the scores s_t = J_tᵀ r_t, summed within
    each contiguous block (a run or segment; scores of different blocks are taken as independent).

    Parameters
    ----------
    blocks : sequence of (r, J)
        Per block the residuals r (n, k) — k outputs per sample — and their Jacobian J (n, k, p), in
        the scaling ``hinv`` belongs to; a 1-D r (n,) with J (n, p) is one output.
    hinv : ndarray (p, p)
        (JᵀJ)⁻¹ over all blocks.
    bandwidth : int, optional
        B [samples]; default 3·τ_int of the residuals (at least 4·(N/100)^(2/9), Newey–West's rule).

    Returns
    -------
    (ndarray (p, p), int)
        The covariance (same scaling) and the bandwidth used.
    """
    scores = []
    for r, J in blocks:
        r = np.asarray(r, float)
        J = np.asarray(J, float)
        if r.ndim == 1:
            r, J = r[:, None], J[:, None, :]
        scores.append((np.einsum("nk,nkp->np", r, J), r))
    p = hinv.shape[0]
    n_total = sum(s.shape[0] for s, _ in scores)
    if bandwidth is None:
        taus = []
        for _, r in scores:
            for k in range(r.shape[1]):
                x = r[:, k] - r[:, k].mean()
                if len(x) > 20 and np.any(x):
                    ac = _autocov_fft(x, min(len(x) - 1, 5000))
                    taus.append(integrated_time(ac / ac[0]))
        tau = max(taus) if taus else 1.0
        bandwidth = int(max(3.0 * tau, 4.0 * (n_total / 100.0) ** (2.0 / 9.0)))
    omega = np.zeros((p, p))
    for s, _ in scores:
        n = s.shape[0]
        B = min(bandwidth, n - 1)
        omega += s.T @ s
        for k in range(1, B + 1):
            g = s[k:].T @ s[:-k]
            omega += (1.0 - k / (B + 1.0)) * (g + g.T)
    return hinv @ omega @ hinv, int(bandwidth)


# --------------------------------------------------------------------------------------------------
# the verdict
def correlation_pairs(corr: pd.DataFrame | None, limit: float = THRESHOLDS.strong_correlation,
                      skip: Sequence[set[str]] = ()) -> list[tuple[str, str, float]]:
    """Pairs of parameters with |ρ| > ``limit`` (``skip``: sets of names whose mutual pairs are not flagged)."""
    if corr is None or corr.empty:
        return []
    names = list(corr.index)
    c = corr.to_numpy()
    out = []
    for a in range(len(names)):
        for b in range(a + 1, len(names)):
            if math.isfinite(c[a, b]) and abs(c[a, b]) > limit and not any({names[a], names[b]} <= s for s in skip):
                out.append((names[a], names[b], float(c[a, b])))
    return out


@dataclass(frozen=True)
class Adequacy:
    """The verdict on a fit and what it rests on (see :func:`assess`).

    Attributes
    ----------
    adequate : bool
    reasons : tuple of str
        Why not (empty when adequate).
    suggestions : tuple of str
        What to try (empty when adequate).
    tests : tuple of ResidualTest
        One per output.
    nrmse : dict
        {output: {"fitted": worst fitted NRMSE, "held_out": worst held-out NRMSE or None}}.
    at_bound : tuple of str
        Physical parameters on a bound (``name = value [at min|max]``).
    strong_pairs : tuple of (str, str, float)
        Parameter pairs with |ρ| > the threshold.
    held : tuple of str
        Parameters held because the data could not determine them.
    notes : tuple of str
        Observations that do not turn the verdict.
    """

    adequate: bool
    reasons: tuple[str, ...]
    suggestions: tuple[str, ...]
    tests: tuple[ResidualTest, ...]
    nrmse: dict[str, dict[str, float | None]]
    at_bound: tuple[str, ...] = ()
    strong_pairs: tuple[tuple[str, str, float], ...] = ()
    held: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()
    thresholds: Thresholds = field(default=THRESHOLDS)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the verdict, its reasons, what to try, the residual tests, the NRMSE comparison."""
        return {"adequate": self.adequate, "reasons": list(self.reasons), "suggestions": list(self.suggestions),
                "nrmse": self.nrmse, "parameters_at_bound": list(self.at_bound),
                "strongly_correlated": [{"a": a, "b": b, "rho": r} for a, b, r in self.strong_pairs],
                "held": list(self.held), "notes": list(self.notes),
                "thresholds": {k: getattr(self.thresholds, k) for k in self.thresholds.__dataclass_fields__},
                "residuals": [t.to_dict() for t in self.tests]}

    def summary(self) -> dict[str, Any]:
        """The short record a written model carries: the verdict, its reasons, the residual verdicts."""
        return {"adequate": self.adequate, "reasons": list(self.reasons), "suggestions": list(self.suggestions),
                "residuals": {t.output: {"white": t.white, "independent_of_inputs": t.independent}
                              for t in self.tests},
                "nrmse": self.nrmse, "parameters_at_bound": list(self.at_bound), "held": list(self.held)}

    def report_lines(self) -> list[str]:
        """The residual-analysis section of a fit report (the verdict block is :meth:`block`)."""
        lines = [f"residual analysis (99 % bands; lags up to {self.tests[0].max_lag if self.tests else 0} samples; "
                 "cross-correlation band for the residual's own colour, input leading):"]
        lines += [t.line() for t in self.tests]
        held = [f"{k} {v['held_out'] * 100:.2f} % held out vs {v['fitted'] * 100:.2f} % fitted"
                for k, v in self.nrmse.items() if v.get("held_out") is not None]
        if held:
            lines.append("held-out against fitted NRMSE (worst run): " + "; ".join(held))
        if self.at_bound:
            lines.append("parameters at a bound: " + ", ".join(self.at_bound))
        if self.strong_pairs:
            lines.append(f"parameter correlations |ρ| > {self.thresholds.strong_correlation}: "
                         + ", ".join(f"{a}–{b} {r:+.3f}" for a, b, r in self.strong_pairs))
        if self.held:
            lines.append("held (the data cannot determine them): " + ", ".join(self.held))
        lines += [f"note: {n}" for n in self.notes]
        return lines

    def block(self) -> str:
        """The one block that ends the report: ``adequate = true``, or ``false`` with reasons and what to try."""
        if self.adequate:
            return "adequate = true (" + ", ".join(
                f"{t.output} {'white' if t.white else 'coloured'}/{'independent' if t.independent else 'dependent'}"
                for t in self.tests) + "; thresholds in docs/design.md §5.6)" + (
                f"\nheld at the start plant's values (the data cannot determine them): {', '.join(self.held)}"
                if self.held else "")
        lines = ["adequate = false: this model is short of the data", "why:"]
        lines += [f"  - {r}" for r in self.reasons]
        if self.held:
            lines.append("held at the start plant's values (the data cannot determine them): " + ", ".join(self.held))
        lines.append("what to try:")
        lines += [f"  - {s}" for s in self.suggestions]
        lines.append("(the files are written all the same and carry adequate = false; tune, robustness and learn "
                     "warn when given them)")
        return "\n".join(lines)


def assess(tests: Sequence[ResidualTest], fitted: Mapping[str, Mapping[str, float]],
           held_out: Mapping[str, Mapping[str, float]], outputs: Sequence[str], *, at_bound: Sequence[str] = (),
           n_params: int = 0, correlation: pd.DataFrame | None = None,
           correlation_skip: Sequence[set[str]] = (), held: Sequence[str] = (), kind: str = "stage",
           thresholds: Thresholds = THRESHOLDS) -> Adequacy:
    """The adequacy verdict of a fit.

    Parameters
    ----------
    tests : sequence of ResidualTest
        One per output (:func:`residual_test`).
    fitted, held_out : mapping
        NRMSE per run and output, {run: {output: value}} (``held_out`` may be empty).
    outputs : sequence of str
        The outputs the NRMSE tables carry (``p1``, ``p2``[, ``x``]).
    at_bound : sequence of str
        Physical parameters that ended on a bound (already formatted).
    n_params : int
        Free parameters of the fit (for the independent samples per parameter).
    correlation : DataFrame, optional
        Parameter correlation matrix; pairs above the threshold are reported.
    correlation_skip : sequence of sets
        Name sets whose mutual correlation is by construction (not flagged).
    held : sequence of str
        Parameters held because the data could not determine them.
    kind : str
        ``"valve"`` or ``"stage"``: which suggestions apply.
    thresholds : Thresholds

    Returns
    -------
    Adequacy
    """
    th = thresholds
    reasons: list[str] = []
    notes: list[str] = []
    table: dict[str, dict[str, float | None]] = {}
    for o in outputs:
        f = max((float(v[o]) for v in fitted.values() if o in v), default=math.nan)
        h = max((float(v[o]) for v in held_out.values() if o in v), default=None)
        table[o] = {"fitted": f, "held_out": h}
        worst_f = max(fitted, key=lambda k: fitted[k].get(o, -1.0)) if fitted else "?"
        if math.isfinite(f) and f > th.nrmse_max:
            reasons.append(f"{o}: NRMSE {f * 100:.1f} % on {worst_f} (fitted) exceeds {th.nrmse_max * 100:.0f} %")
        if h is not None:
            worst_h = max(held_out, key=lambda k: held_out[k].get(o, -1.0))
            if h > th.nrmse_max:
                reasons.append(f"{o}: NRMSE {h * 100:.1f} % on {worst_h} (held out) exceeds {th.nrmse_max * 100:.0f} %")
            elif math.isfinite(f) and h > th.held_out_ratio * f and h > th.held_out_floor:
                reasons.append(f"{o}: held-out NRMSE {h * 100:.1f} % ({worst_h}) is {h / max(f, 1e-300):.1f}× the "
                               f"fitted {f * 100:.2f} % (limit {th.held_out_ratio:g}× above {th.held_out_floor * 100:g} %)")
    if not held_out:
        notes.append("no held-out run: the model is not checked on data it was not fitted to (--validate RUN)")
    for b in at_bound:
        reasons.append(f"{b}: a physical parameter on its bound (the model needed more than physics allows)")
    for t in tests:
        name, lag, rho, band = t.worst_dependence()
        f = table.get(t.output, {}).get("fitted")
        material = f is None or not math.isfinite(f) or f > th.dependence_floor
        if not t.independent and abs(rho) > th.dependence_rho and not material:
            notes.append(f"{t.output}: the residual depends on the input {name} (ρ_εu = {rho:+.2f} at lag {lag}), "
                         f"but it is {f * 100:.2f} % of the range (below {th.dependence_floor * 100:g} %)")
        elif not t.independent and abs(rho) > th.dependence_rho:
            reasons.append(f"{t.output}: the residual depends on the input {name} (ρ_εu = {rho:+.2f} at lag {lag}, "
                           f"99 % band ±{band:.3f}): the model misses how {name} drives {t.output}")
    if n_params > 0 and tests:
        worst = min(tests, key=lambda t: t.n_eff)
        fw = table.get(worst.output, {}).get("fitted")
        small = fw is not None and math.isfinite(fw) and fw <= th.dependence_floor
        if worst.n_eff < th.samples_per_parameter * n_params and small:
            notes.append(f"{worst.output}: {worst.n_eff:.0f} independent residual samples for {n_params} parameters: "
                         f"the standard errors cannot be estimated, but the model's error is {fw * 100:.2f} % of the "
                         f"range (below {th.dependence_floor * 100:g} %)")
        elif worst.n_eff < th.samples_per_parameter * n_params:
            reasons.append(f"{worst.output}: {worst.n_eff:.0f} independent residual samples (N {worst.n}, correlation "
                           f"time {worst.tau_int:.0f} samples) for {n_params} parameters: fewer than "
                           f"{th.samples_per_parameter:g} per parameter: the standard errors cannot be estimated")
        elif worst.n_eff < 10.0 * n_params:
            notes.append(f"the standard errors rest on {worst.n_eff:.0f} independent residual samples ({worst.output}: "
                         f"correlation time {worst.tau_int:.0f} samples) for {n_params} parameters")
    pairs = correlation_pairs(correlation, th.strong_correlation, correlation_skip)
    suggestions: list[str] = []
    if reasons:
        suggestions.append("a longer or richer run (more amplitude levels, pressures and speeds; a chirp or multisine "
                           "dither through the band of interest), with a held-out run (--validate)")
        if kind == "stage":
            suggestions.append("a model option: seal friction ([friction] in the plant file: Coulomb, stiction, "
                               "Stribeck) when the stage sticks in its dwells; heat exchange ([heat]) when the "
                               "polytropic index ends on its bound or the pressures lag")
        else:
            suggestions.append("another model structure: --degree D,M (a richer map), --no-lag or a longer "
                               "--max-delay-ms; a valve with hysteresis or spool dynamics is outside this model")
        if pairs:
            a, b, _ = max(pairs, key=lambda x: abs(x[2]))
            suggestions.append(f"holding a parameter the data barely determine, e.g. --fix {b}=VALUE "
                               f"(it is {abs(max(pairs, key=lambda x: abs(x[2]))[2]):.3f} correlated with {a})")
        else:
            suggestions.append("holding a parameter known from elsewhere with --fix NAME=VALUE (e.g. a sensor bias "
                               "from a run at rest)" if kind == "stage" else
                               "holding a parameter known from elsewhere with --fix NAME=VALUE (e.g. --fix lag=0.002)")
    return Adequacy(not reasons, tuple(reasons), tuple(suggestions), tuple(tests), table, tuple(at_bound),
                    tuple(pairs), tuple(held), tuple(notes), th)


# --------------------------------------------------------------------------------------------------
def plot_residual_tests(tests: Sequence[ResidualTest], path: str | Path, title: str) -> Path:
    """One PNG: per output, the residual's autocorrelation and its cross-correlation with each input, 99 % bands."""
    from pneuid.identify.plots import _pyplot, _save

    plt = _pyplot()
    ncol = 1 + max(len(t.inputs) for t in tests)
    fig, axes = plt.subplots(len(tests), ncol, figsize=(3.2 * ncol, 2.4 * len(tests)), squeeze=False)
    for row, t in enumerate(tests):
        M = t.max_lag
        ax = axes[row, 0]
        ax.vlines(np.arange(M + 1), 0, t.auto, lw=1.0)
        ax.axhline(t.band, color="C3", ls="--", lw=0.8)
        ax.axhline(-t.band, color="C3", ls="--", lw=0.8)
        ax.set_title(f"ρ_εε of {t.output}: {'white' if t.white else 'not white'}", fontsize=8)
        ax.set_xlabel("lag [samples]", fontsize=7)
        for j, name in enumerate(t.inputs):
            ax = axes[row, j + 1]
            ax.vlines(np.arange(-M, M + 1), 0, t.cross[j], lw=1.0)
            for b, st in ((t.band, "--"), (float(t.cross_band[j]), "-")):
                ax.axhline(b, color="C3", ls=st, lw=0.8)
                ax.axhline(-b, color="C3", ls=st, lw=0.8)
            ax.axvline(0, color="k", lw=0.5)
            ax.set_title(f"ρ_εu: {t.output} with {name}", fontsize=8)
            ax.set_xlabel("lag [samples] (> 0: input leads)", fontsize=7)
        for ax in axes[row, 1 + len(t.inputs):]:
            ax.axis("off")
        axes[row, -1].text(1.0, 1.0, "independent" if t.independent else "NOT independent", fontsize=7,
                           ha="right", va="bottom", transform=axes[row, -1].transAxes)
    for ax in axes.ravel():
        ax.tick_params(labelsize=7)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: residual analysis (dashed ±2.58/√N white band; solid: band for the residual's colour)",
                 fontsize=9)
    fig.tight_layout()
    out = _save(fig, Path(path))
    plt.close(fig)
    return out
