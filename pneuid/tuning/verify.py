"""Verification of a design on the implemented sampled loop, and the targets it is checked against.

What :mod:`pneuid.tuning.tuner` reports as reached: margins, bandwidths, peaks and stability of the
sampled loops (docs/design.md §9.2), the shortfall against each target, and the worst corner of a
robust design.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize

from pneuid import analysis as an
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.errors import SolverError
from pneuid.tuning.model import DesignModel
from pneuid.tuning.nlp import EXCHANGE_DB, TAU, _db, _hz, _mode_band
from pneuid.tuning.result import DB_TOL, PM_TOL_DEG
from pneuid.tuning.sampled import cascade_state_matrix, sampled_loops, spectral_radius

__all__ = ["verify_pressure", "verify_position"]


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


# ====================================================================== pressure stage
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
