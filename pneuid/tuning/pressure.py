"""The pressure stage of the tuner: both pressure loops in one NLP (see :mod:`pneuid.tuning.tuner`, item 1)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from pneuid import analysis as an
from pneuid.control.cascade import LoopGains, PredictorSpec
from pneuid.control.blocks import CX
from pneuid.tuning.model import DesignModel, force_response_cx
from pneuid.tuning.nlp import (
    BW_GRID,
    FREE_PREDICTOR_OPTIONS,
    LEAD_POLE_MAX,
    NYQUIST_FRACTION,
    N_EXCHANGE,
    TAU,
    _Problem,
    _above,
    _best_compromise,
    _crossover_near,
    _design_grid,
    _halton_point,
    _lead_pole_log,
    _limit_notes,
    _mapped,
    _multistart,
)
from pneuid.tuning.result import StageResult
from pneuid.tuning.sampled import controller_dcx, predictor_dcx, pressure_loop_dcx, pressure_plant, sampled_loops
from pneuid.tuning.spec import PressureTargets
from pneuid.tuning.verify import (
    _Targets,
    _continuous_pressure,
    _ff,
    _limits,
    _offending,
    _robust_summary,
    _shortfalls,
    _violation,
    verify_pressure,
)

__all__ = ["PressureStart", "pressure_starts", "tune_pressure"]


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


def symmetric(model: DesignModel, t: PressureTargets) -> bool:
    """Both chambers have the same design model and the same targets (the same MSP gain K or a free one).

    Then the two loops are one problem: the pressure NLP is solved for chamber 1 and its design is
    used for both (docs/design.md §9.3).
    """
    same_K = t.predictor != "msp" or t.K_free or t.K[0] == t.K[1]  # type: ignore[index]
    return model.pressure[0] == model.pressure[1] and bool(same_K)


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


class _PressureNLP(_Problem):
    """The pressure NLP (both chambers jointly, one ω_90 for f̂/f_ref)."""

    def __init__(self, model: DesignModel, t: PressureTargets, elastic: bool = False,
                 corners: Sequence[tuple[str, DesignModel]] = ()) -> None:
        super().__init__("pressure", elastic)
        self.model, self.t, self.corners = model, t, tuple(corners)
        # identical chambers (and no corner plants, which may tell them apart): one set of variables
        self.sym = not self.corners and symmetric(model, t)
        chambers = (0,) if self.sym else (0, 1)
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
        for i in chambers:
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
        if self.sym:
            qs, self.loop_fns, on_grid = qs * 2, self.loop_fns * 2, on_grid * 2
        lw90 = v.add("lw90", *lnw)
        w90 = ca.exp(lw90)

        def F(w: Any) -> tuple[CX, CX, CX]:
            T1 = self.loop_fns[0](w)["T"]
            T2 = T1 if self.sym else self.loop_fns[1](w)["T"]
            return force_response_cx(T1, T2), T1, T2

        F90 = F(w90)[0]
        c.eq(F90.re, "bandwidth_90")
        c.le(F90.im, "bandwidth_90_sign", -1e-3)
        Fj, T1, T2 = F(w90 * ca.DM(BW_GRID).T)
        c.ge(Fj.re, "bandwidth_90_first")
        c.ge(Fj.abs2() - 0.5, "bandwidth_90_passband")
        for k, Tk in ((1, T1), (2, T2))[: 1 if self.sym else 2]:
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
        for i in (0, 0) if self.sym else (0, 1):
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


def tune_pressure(model: DesignModel, t: PressureTargets, n_starts: int | None = None,
                  starts: Sequence[PressureStart] | None = None,
                  progress: Callable[[int, int], None] | None = None,
                  corners: Sequence[tuple[str, DesignModel]] = ()
                  ) -> tuple[StageResult, tuple[LoopGains, LoopGains], tuple[PredictorSpec, PredictorSpec]]:
    """Tune both pressure loops for ``t``: the stage result, the gains and the predictors.

    ``n_starts`` (default ``t.n_starts``) deterministic starting points (:func:`pressure_starts`),
    or ``starts`` instead.  ``corners``
    (label, design model) are plants on which every target is held too, with the same controller;
    the objective is then the worst −90° bandwidth ω_90 [rad/s] over the nominal and the corners
    (docs/design.md §9.7).
    """
    t0 = time.perf_counter()
    corners = tuple(corners)
    starts = list(starts) if starts is not None else pressure_starts(model, t, n_starts or t.n_starts)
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
                      best.status, time.perf_counter() - t0, history,
                      (["both chambers have the same design model and targets: one design for both "
                        "(docs/design.md §9.3)"] if nlp.sym else []) + _limit_notes(best))
    return res, gains, preds


def _pressure_unmet(reached: dict[str, Any], t: PressureTargets) -> list[str]:
    """The pressure targets ``reached`` misses, in words (empty when every one is met)."""
    tg = _pressure_targets(t)
    unmet = [f"pressure{i}: {s}" for i in (1, 2) for s in _shortfalls(reached[f"pressure{i}"], tg)]
    unmet += [f"f/f_ref: {s}" for s in _shortfalls({"stable": True, "phase_margin_deg": math.inf},
                                                    _Targets(0.0, None, None, t.max_peak_db), reached["peak_db"])]
    return unmet
