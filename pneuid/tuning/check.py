"""Is a controller file what it claims?  Asked before a controller is simulated, exported or studied.

:func:`unstable_loops` gives the verdict ``pneuid tune`` proves (docs/design.md §9.2): the spectral
radius of each sampled pressure loop's closed-loop state matrix and of the whole sampled cascade's,
on the design model of the plant with the valve timing of the controller's valve model (milliseconds).

:func:`verify_controller` is the check of docs/design.md §9.8: the sampled loops' margins,
bandwidths and stability recomputed with the tuner's own verification (:mod:`pneuid.tuning.verify`)
on the design model the file's ``[achieved]`` table was written for, and compared with what that
table claims; an unstable controller is refused unless allowed.  It costs well under a second.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from pneuid.config import PlantConfig
from pneuid.errors import InputError

__all__ = ["unstable_loops", "verify_controller", "ACHIEVED_TOLERANCES"]

ACHIEVED_TOLERANCES = {"deg": 0.5, "dB": 0.2, "Hz": 0.02}
"""How far a recomputed value may lie from the ``[achieved]`` claim (docs/design.md §9.8): phase
margins 0.5° and margins, sensitivity and closed-loop peaks 0.2 dB (the tuner's own tolerances,
§9.4), crossover frequencies and bandwidths 2 % (relative)."""

_PRESSURE_LOOP_KEYS = (("phase_margin_deg", "deg"), ("gain_margin_db", "dB"), ("max_sensitivity_db", "dB"),
                       ("gain_crossover_hz", "Hz"), ("stable", ""))
_PRESSURE_KEYS = (("bandwidth_90_hz", "Hz"), ("peak_db", "dB"))
_POSITION_KEYS = (("phase_margin_deg", "deg"), ("gain_margin_db", "dB"), ("max_sensitivity_db", "dB"),
                  ("gain_crossover_hz", "Hz"), ("bandwidth_3db_hz", "Hz"), ("peak_db", "dB"), ("stable", ""))


def _valve_timing(spec: Any, source: str | Path | None) -> Any:
    if spec.valve_model == "plant":
        return None
    from pneuid.identify.valve_model import load_valve
    from pneuid.tuning.model import as_valve_timing

    path = Path(spec.valve_model)
    if not path.is_absolute() and source is not None:
        path = Path(source).parent / path
    if not path.is_file():  # named as controller_for names it: by the key that gives it
        raise InputError(source or spec.name, "controller.valve_model", f"valve model file not found: {path}")
    return as_valve_timing(load_valve(path))


def unstable_loops(spec: Any, plant: PlantConfig, source: str | Path | None = None) -> list[str]:
    """What is unstable about ``spec`` (a CascadeSpec) on the sampled design model of ``plant``, in words.

    Parameters
    ----------
    spec : CascadeSpec
        The controller.
    plant : PlantConfig
        The plant it is to run on (mass, friction, mode, sensor lag, T_s; the valve timing comes
        from the controller's valve model, or from the plant for ``valve_model = "plant"``).
    source : path, optional
        The controller file (a relative valve-model path is taken from its folder).

    Returns
    -------
    list of str
        Empty when every pressure loop and the whole cascade are stable.
    """
    from pneuid.tuning.model import DesignModel

    return _unstable(DesignModel.from_plant(plant, _valve_timing(spec, source)), spec)


def _unstable(model: Any, spec: Any) -> list[str]:
    """The spectral-radius verdicts of :func:`unstable_loops` on a given design model."""
    from pneuid.tuning.sampled import cascade_state_matrix, sampled_loops, spectral_radius

    sl = sampled_loops(model, spec.pressure, spec.predictor)
    out = []
    for i in (0, 1):
        rho = spectral_radius(sl.pressure_state_matrix(i))
        if rho >= 1.0:
            out.append(f"pressure loop {i + 1} is unstable on the sampled design model (spectral radius {rho:.4f} >= 1)")
    rho = spectral_radius(cascade_state_matrix(model, spec.position, spec.pressure, spec.predictor))
    if rho >= 1.0:
        out.append(f"the cascade (position loop on the pressure loops) is unstable on the sampled design model "
                   f"(spectral radius {rho:.4f} >= 1)")
    return out

def _recorded_model(model: Any, recorded: Any, source: str) -> Any:
    """``model`` with the entries ``[achieved.design_model]`` records (delays, lags, mass, friction, mode).

    The claim was made on that model; the plant a command runs on may be another one (a study of
    the true plant).  What the table does not record (mode damping, piston fraction, area) is the plant's.
    """
    if not isinstance(recorded, dict):
        return model
    try:
        pm = list(model.pressure)
        for key, field in (("delay_s", "delay_s"), ("valve_lag_s", "valve_lag_s")):
            vals = recorded.get(key)
            if vals is not None:
                if not isinstance(vals, list) or len(vals) != 2:
                    raise InputError(source, f"achieved.design_model.{key}", "must be a list of two numbers")
                pm = [replace(m, **{field: float(v)}) for m, v in zip(pm, vals)]
        if "sensor_lag_s" in recorded:
            pm = [replace(m, sensor_lag_s=float(recorded["sensor_lag_s"])) for m in pm]
        mech = model.mech
        for key in ("mass_kg", "viscous_N_s_m", "mode_hz"):
            if key in recorded:
                mech = replace(mech, **{key: float(recorded[key])})
        if "mode_enabled" in recorded:
            mech = replace(mech, mode_enabled=bool(recorded["mode_enabled"]))
    except (TypeError, ValueError) as exc:
        raise InputError(source, "achieved.design_model", f"cannot be read as a design model ({exc})") from None
    return replace(model, pressure=(pm[0], pm[1]), mech=mech)


def _mismatch(claimed: Any, got: Any, unit: str) -> bool:
    """Whether a recomputed value lies outside the tolerance of :data:`ACHIEVED_TOLERANCES` from the claim."""
    if unit == "":
        return bool(claimed) != bool(got)
    if isinstance(claimed, bool) or not isinstance(claimed, (int, float)):
        return True
    c, g = float(claimed), float(got)
    if not (math.isfinite(c) and math.isfinite(g)):
        return not (c == g or (math.isnan(c) and math.isnan(g)))
    tol = ACHIEVED_TOLERANCES[unit]
    return abs(c - g) > (tol * max(abs(c), 1e-12) if unit == "Hz" else tol)


def _fmt(x: Any, unit: str) -> str:
    if unit == "" or not isinstance(x, (int, float)) or isinstance(x, bool):
        return repr(x)
    return f"{float(x):.3f} {unit}" if unit != "Hz" else f"{float(x):.3f} Hz"


def verify_controller(spec: Any, plant: PlantConfig, source: str | Path | None = None,
                      allow_unstable: bool = False) -> list[str]:
    """Check a controller file against its own claims before it is used (docs/design.md §9.8).

    The sampled pressure loops, f̂/f_ref and the sampled position loop are verified as ``pneuid tune``
    verifies them (:func:`~pneuid.tuning.verify.verify_pressure`, :func:`~pneuid.tuning.verify.verify_position`)
    on the design model of ``plant`` with the controller's valve timing and the entries
    ``[achieved.design_model]`` records; every value the ``[achieved]`` table claims for the nominal
    loops (margins, crossovers, bandwidths, peaks, stability) must agree within
    :data:`ACHIEVED_TOLERANCES`.

    Parameters
    ----------
    spec : CascadeSpec
        The controller (as :func:`~pneuid.control.cascade.load_controller` read it: the valve model's
        and the learned table's checksums are checked there).
    plant : PlantConfig
        The plant the command runs on (sample time, and what the design model does not record).
    source : path, optional
        The controller file (named in every message; a relative valve-model path is taken from its folder).
    allow_unstable : bool
        Accept a controller that is unstable on its design model (the instability is returned as a warning).

    Returns
    -------
    list of str
        Lines to show the user, each starting ``warning:`` or ``note:`` (an allowed instability; a
        file written before checksums were recorded).

    Raises
    ------
    InputError
        A claimed value that the recomputation contradicts (naming the file, the key and both
        values); an unstable controller unless ``allow_unstable``; a sample time that differs from
        the plant's.
    """
    from pneuid.tuning.model import DesignModel
    from pneuid.tuning.verify import verify_pressure, verify_position

    src = str(source) if source is not None else spec.name
    if abs(spec.ts_s - plant.timing.ts_s) > 1e-12:
        raise InputError(src, "controller.ts_s", f"{spec.ts_s} s differs from the plant's sample time "
                                                 f"{plant.timing.ts_s} s")
    lines: list[str] = []
    if spec.valve_model != "plant" and spec.valve_model_sha256 is None:
        lines.append(f"note: {src}: no controller.valve_model_sha256 (written before valve model checksums were "
                     f"recorded): {spec.valve_model} is used unverified")
    achieved = spec.achieved if isinstance(spec.achieved, dict) else {}
    model = DesignModel.from_plant(plant, _valve_timing(spec, source))
    model = _recorded_model(model, achieved.get("design_model"), src)
    unstable = _unstable(model, spec)  # milliseconds: a refusal needs no margins
    if unstable and not allow_unstable:
        raise InputError(src, None, "; ".join(unstable) + " (--allow-unstable runs it anyway)")
    lines += [f"warning: {src}: {m}" for m in unstable]
    if not any(isinstance(achieved.get(k), dict) for k in ("pressure", "position")):
        return lines  # nothing claimed (a hand-written file)
    pr = verify_pressure(model, spec.pressure, spec.predictor)
    xr = verify_position(model, spec.position, spec.pressure, spec.predictor)

    checks: list[tuple[str, Any, Any, str]] = []
    pa = achieved.get("pressure") if isinstance(achieved.get("pressure"), dict) else {}
    for i in (1, 2):
        loop = pa.get(f"pressure{i}") if isinstance(pa.get(f"pressure{i}"), dict) else {}
        checks += [(f"achieved.pressure.pressure{i}.{k}", loop[k], pr[f"pressure{i}"].get(k, math.nan), u)
                   for k, u in _PRESSURE_LOOP_KEYS if k in loop]
    checks += [(f"achieved.pressure.{k}", pa[k], pr.get(k, math.nan), u) for k, u in _PRESSURE_KEYS if k in pa]
    xa = achieved.get("position") if isinstance(achieved.get("position"), dict) else {}
    checks += [(f"achieved.position.{k}", xa[k], xr.get(k, math.nan), u) for k, u in _POSITION_KEYS if k in xa]
    for key, claimed, got, unit in checks:
        if _mismatch(claimed, got, unit):
            raise InputError(src, key, f"claims {_fmt(claimed, unit)}, the gains give {_fmt(got, unit)} on the "
                                       f"sampled design model (tolerance {_tol_text(unit)}): the file was edited "
                                       f"after tuning (re-tune, or delete its [achieved] table), or it was tuned on "
                                       f"another plant (give that one with --plant: the mode damping and piston "
                                       f"fraction are the plant's)")
    return lines


def _tol_text(unit: str) -> str:
    if unit == "":
        return "none"
    t = ACHIEVED_TOLERANCES[unit]
    return f"{t * 100:g} %" if unit == "Hz" else f"{t:g} {unit}"
