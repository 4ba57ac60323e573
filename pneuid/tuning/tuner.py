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
   * sensitivity peak: |1 + L(ω_k)|² ≥ 1/M_s² on a fixed log grid ω_k (:data:`~pneuid.tuning.nlp.GRID_PER_DECADE`
     per decade up to :data:`~pneuid.tuning.nlp.NYQUIST_FRACTION` of the Nyquist frequency), which also keeps other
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

import copy
import math
import time
from collections import OrderedDict
from importlib import import_module
from types import SimpleNamespace
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, MassEstimate, with_model_feedforward
from pneuid.tuning.model import DesignModel
from pneuid.tuning.nlp import _in_background
from pneuid.tuning.position import _position_targets, _position_targets_dict, tune_position
from pneuid.tuning.pressure import tune_pressure
from pneuid.tuning.result import StageResult, TuneResult, _clean
from pneuid.tuning.spec import TuneSpec, preset
from pneuid.tuning.verify import _robust_summary, _shortfalls, verify_position

__all__ = ["StageResult", "TuneResult", "tune", "clear_cache", "corner_models", "payload_corners", "robust_corners"]

PAPER_PRESETS = ("case1", "case2", "case3")
"""The paper's configurations: their controllers keep the paper's feedforward (9)."""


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
    rb = import_module("pneuid.robustness")  # the module (pneuid.robustness the name is the function)

    stderr = rb.fit_stderr(valve_timing) if valve_timing is not None and not isinstance(valve_timing, (tuple, list)) \
        else None
    if robust.tolerances is not None:
        ranges = rb.load_tolerances(robust.tolerances, plant, stderr)
    else:
        ranges = rb.load_tolerances(None, plant, stderr, tables=robust.tolerance_tables(),
                                    source="[robust].tolerances")
    return tuple((label, rb.perturbed_model(plant, valve_timing, values))
                 for label, values in robust_corners(ranges, robust.corners))


def payload_corners(plant: PlantConfig, valve_timing: Any, payload: Any) -> tuple[tuple[str, DesignModel], ...]:
    """(label, design model) of the two payload corners of ``payload`` (a :class:`~pneuid.tuning.spec.PayloadSpec`):
    the plant with moving mass M + ΔM_lo and M + ΔM_hi, perturbed as :func:`corner_models` perturbs it.

    Raises
    ------
    InputError
        A corner mass that is not positive.
    """
    rb = import_module("pneuid.robustness")  # the module (pneuid.robustness the name is the function)
    from pneuid.errors import InputError

    out = []
    for end, m in zip(("low", "high"), payload.masses(plant.geometry.mass_kg)):
        if not m > 0:
            raise InputError("tuning spec", "plant.payload_kg", f"the {end} end gives a moving mass of {m:g} kg "
                             f"(the plant's {plant.geometry.mass_kg:g} kg plus the payload): not positive")
        out.append((f"payload {end} ({m:g} kg)", rb.perturbed_model(plant, valve_timing, {"mass_kg": m})))
    return tuple(out)


def _with_payload_targets(spec: TuneSpec) -> TuneSpec:
    """``spec`` with the payload range's M_s bound on the position loop (the tighter of the two)."""
    ms = spec.payload.max_sensitivity_db if spec.payload is not None else None
    if ms is None:
        return spec
    own = spec.position.max_sensitivity_db
    return replace(spec, position=replace(spec.position, max_sensitivity_db=ms if own is None else min(own, ms)))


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
    from pneuid import checks  # the API refuses what the command line refuses
    checks.instance(plant, (PlantConfig, DesignModel), "plant", "a PlantConfig or a DesignModel")
    checks.valve_timing(valve_timing), checks.instance(spec, (TuneSpec, str, type(None)), "spec", "a TuneSpec or a preset name")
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
    if spec.payload is not None:
        from pneuid.errors import InputError

        if not isinstance(plant, PlantConfig):
            raise InputError("tune", "plant", "a payload range perturbs a plant configuration: pass a PlantConfig, "
                             "not a DesignModel")
        if spec.payload.mass_estimate and (spec.structure != "proposed" or spec.preset in PAPER_PRESETS):
            raise InputError("tuning spec", "plant.mass_estimate", "scales the model feedforward, which only the "
                             "proposed structure outside the paper's presets carries (preset beyond or a spec of "
                             "one's own)")
        corners += payload_corners(plant, valve_timing, spec.payload)
        spec = _with_payload_targets(spec)
    from pneuid.runtime.threads import one_blas_thread

    with one_blas_thread():  # the starts' workers fork from here and inherit it
        result = _tune(model, spec, valve_model, progress, corners)
    if isinstance(plant, PlantConfig) and result.spec.structure == "proposed" and spec.preset not in PAPER_PRESETS:
        # beyond the paper: the model feedforward with the delay as preview (docs/design.md §6); the
        # paper's cases keep (9) so that their tables stay comparable
        t = model.timing[0]
        result.spec = with_model_feedforward(result.spec, plant, SimpleNamespace(delay_s=t.delay_s + t.lag_s))
        if spec.payload is not None and spec.payload.mass_estimate:
            # the feedforward keeps the nominal M; the estimate starts there and stays in the payload range
            m = plant.geometry.mass_kg
            lo, hi = spec.payload.masses(m)
            mff = result.spec.model_feedforward
            result.spec = replace(result.spec, model_feedforward=replace(
                mff, mass_estimate=MassEstimate((min(lo, m), max(hi, m)))))
    return result.with_inputs(plant, valve_timing)


def _tune(model: DesignModel, spec: TuneSpec, valve_model: str, progress: Callable[[int, int], None] | None,
          corners: tuple[tuple[str, DesignModel], ...] = ()) -> TuneResult:
    keep = spec.position.keep_from
    ref_spec = replace(preset(keep), n_starts=spec.n_starts) if keep is not None else None
    job = None
    if ref_spec is not None and ("tune", model, ref_spec, valve_model) not in _CACHE:
        # the preset whose position gains are kept is tuned beside this one's pressure stage
        job = _in_background(lambda: _tune(model, ref_spec, valve_model, None))
    try:
        return _tune_stages(model, spec, valve_model, progress, corners, ref_spec, job)
    finally:
        if job is not None:
            job.cancel()


def _tune_stages(model: DesignModel, spec: TuneSpec, valve_model: str, progress: Callable[[int, int], None] | None,
                 corners: tuple[tuple[str, DesignModel], ...], ref_spec: TuneSpec | None, job: Any) -> TuneResult:
    """The pressure stage, then the position stage or the gains kept from ``ref_spec`` (tuned by ``job`` when not cached)."""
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
        if job is not None:
            _cached(("tune", model, ref_spec, valve_model), job.result)
        ref = _tune_cached(model, ref_spec, valve_model)  # type: ignore[arg-type]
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
    if spec.payload is not None:
        xres.notes.append(_payload_note(spec, model, xres.reached))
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
    if spec.payload is not None:
        lo, hi = spec.payload.masses(model.mech.mass_kg)
        achieved["payload"] = {
            **spec.payload.to_dict(), "mass_range_kg": [lo, hi], "feedforward_mass_kg": model.mech.mass_kg,
            "note": ("the position targets (and max_sensitivity_db) are held on the nominal mass and on both payload "
                     "corners; the model feedforward keeps the nominal mass" + (
                         ", which the on-line mass estimate corrects" if spec.payload.mass_estimate else ""))}
    result.spec = replace(result.spec, achieved=_clean(achieved))
    return result


def _payload_note(spec: TuneSpec, model: DesignModel, reached: dict[str, Any]) -> str:
    """One line of the report: the payload range and the worst payload corner's margins and M_s."""
    p = spec.payload
    if p is None:
        return ""
    lo, hi = p.masses(model.mech.mass_kg)
    per = {lab: r for lab, r in reached.get("robust", {}).get("corners", {}).items() if lab.startswith("payload")}
    worst = ""
    if per:
        pm_lab = min(per, key=lambda k: per[k].get("phase_margin_deg", -math.inf))
        gm_lab = min(per, key=lambda k: per[k].get("gain_margin_db", -math.inf))
        ms_lab = max(per, key=lambda k: per[k].get("max_sensitivity_db", math.inf))
        worst = (f"; worst corner PM {per[pm_lab].get('phase_margin_deg', math.nan):.1f} deg ({pm_lab}), "
                 f"GM {per[gm_lab].get('gain_margin_db', math.nan):.2f} dB ({gm_lab}), "
                 f"Ms {per[ms_lab].get('max_sensitivity_db', math.nan):.2f} dB ({ms_lab})")
    est = "on-line mass estimate in the controller" if p.mass_estimate else "no mass estimate"
    return (f"payload {p.payload_kg[0]:+g} .. {p.payload_kg[1]:+g} kg: moving mass {lo:g} .. {hi:g} kg in the "
            f"position design (feedforward at the nominal {model.mech.mass_kg:g} kg, {est}){worst}")
