"""The position stage of the tuner: the outer loop on the closed inner loops (see :mod:`pneuid.tuning.tuner`, item 2)."""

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
from pneuid.tuning.model import DesignModel, position_loop_cx
from pneuid.tuning.nlp import (
    BW_GRID,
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
    _mode_band,
    _multistart,
    _scaled,
)
from pneuid.tuning.result import StageResult
from pneuid.tuning.sampled import controller_dcx, position_plant_dcx, sampled_loops
from pneuid.tuning.spec import PositionTargets
from pneuid.tuning.verify import (
    _Targets,
    _ff,
    _limits,
    _offending,
    _robust_summary,
    _shortfalls,
    _violation,
    verify_position,
)

__all__ = ["PositionStart", "position_starts", "tune_position"]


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
                  n_starts: int | None = None, starts: Sequence[PositionStart] | None = None,
                  progress: Callable[[int, int], None] | None = None,
                  corners: Sequence[tuple[str, DesignModel]] = ()) -> tuple[StageResult, LoopGains]:
    """Tune C_fb^x on the closed inner loops (``gains``, ``preds``) for ``t``.

    ``n_starts`` (default ``t.n_starts``) deterministic starting points (:func:`position_starts`),
    or ``starts`` instead.

    ``corners`` (label, design model): plants on which every target is held too (each with the same
    inner-loop gains on its own pressure plant); a crossover or bandwidth objective becomes the
    worst one over the nominal and the corners (docs/design.md §9.7).
    """
    t0 = time.perf_counter()
    corners = tuple(corners)
    starts = list(starts) if starts is not None else position_starts(model, t, gains, preds, n_starts or t.n_starts)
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
