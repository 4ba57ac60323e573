"""How much plant error a controller survives: corners and Monte Carlo over a set of plants.

For each plant of the set :func:`robustness` evaluates

* the **sampled-loop margins and stability** of the controller on that plant's design model
  (docs/design.md §9.1–§9.2, §8): :class:`~pneuid.tuning.model.DesignModel` of the perturbed plant,
  :func:`~pneuid.tuning.verify.verify_pressure` and :func:`~pneuid.tuning.verify.verify_position`
  (phase margin PM [deg], gain margin GM [dB] and the spectral-radius verdict per loop, the whole
  cascade's for the position loop);
* a **scan on the nonlinear simulator** (docs/design.md §10.1): the maximum position error
  e_x,max [m] and pressure error [Pa] of the controller, built once for the *nominal* plant (it
  knows only that one: NL⁻¹, (8) and the feedforward keep their nominal numbers), on the perturbed
  plant.

The plant set
-------------
Parameters (name, what it changes, nominal value):

================  ==========================================================  ===================
name              changes                                                     nominal
================  ==========================================================  ===================
``valve_delay_s`` valve transport delay τ_d [s] (simulator and design model)  the plant's τ_d
``mass_kg``       moving mass M [kg]                                          the plant's M
``viscous_N_s_m`` viscous friction b [N·s/m]                                  the plant's b
``supply_Pa``     absolute supply pressure P_s [Pa] (simulator only)          the plant's P_s
``temperature_K`` air temperature T [K] (simulator only)                      the plant's T
``mode_Hz``       structural-mode frequency f_m [Hz]                          the plant's f_m
``mode_zeta``     structural-mode damping ratio ζ_m [1]                       the plant's ζ_m
``valve_gain``    factor k_v on every valve's C_max (simulator) and on the    1
                  design model's pressure plant, Ṗ = k_v Ṗ_cmd
``fit_delay_s``   offset Δτ [s] on the delay, ±k σ_τ of a fitted valve model  0
``fit_lag_s``     offset ΔT [s] on the valve lag, ±k σ_T of the fitted model  0
================  ==========================================================  ===================

Supply pressure and temperature act on the simulator only: the design model assumes an exact NL⁻¹
(docs/design.md §9.1), and what a wrong supply or temperature does to the inverse is what the
scan shows. The delay offsets add: the true delay is τ_d + (valve_delay_s − nominal) + Δτ.

Tolerance file (TOML), one table per parameter the user is unsure of, each with exactly one of

* ``rel``: a relative range, either a number r ≥ 0 (nominal × [1 − r, 1 + r]) or a pair
  [r_lo, r_hi] with r_lo ≤ r_hi (nominal × [1 + r_lo, 1 + r_hi]);
* ``abs``: an absolute range in the parameter's unit, a number a ≥ 0 (nominal ± a) or a pair
  [a_lo, a_hi] with a_lo ≤ a_hi (nominal + [a_lo, a_hi]).

An optional ``[fit]`` table sets ``sigmas`` (k ≥ 0, default 2): when the controller's valve model
is a fitted one (``valve_model`` a valve JSON with the fit's standard errors σ_τ, σ_T of delay and
lag), ``fit_delay_s`` and ``fit_lag_s`` span ±k σ; k = 0 leaves them out. Example::

    [valve_delay_s]
    abs = [0.0, 0.003]        # the real delay is 0 … 3 ms longer than the plant file says
    [mass_kg]
    rel = 0.2                 # ±20 %
    [mode_Hz]
    rel = [-0.25, 0.1]
    [fit]
    sigmas = 3.0

Without a file, :data:`DEFAULT_TOLERANCES` (a starting point, not a statement about any rig).

A fitted stage (moving mass, friction, mode with their standard errors, as an identification of
the stage reports them) joins the set through ``stage_stderr`` of :func:`load_tolerances`, a
mapping from parameter names of the table above to σ: a parameter the file leaves out spans
nominal ± k σ, one it names has its range widened by k σ at each end (the same ``[fit].sigmas``
k).

Missing, unknown or mistyped keys, negative or reversed ranges and ranges that leave the physical
domain (a non-positive mass, a supply not above the set pressure …) are one
:class:`~pneuid.errors.InputError` naming the file, the ``[table].key`` and the problem.

The set evaluated: the nominal plant; the corners (each parameter at its low and at its high end,
the others nominal, then all low and all high at once); N Monte Carlo plants, each parameter
uniform on its range, drawn by ``numpy.random.default_rng(seed)``. The plants are independent, so
they run on worker processes (``concurrent.futures``; any executor with that interface, e.g. a
Dask cluster's); the result does not depend on the number of workers.

All plants of the set run on one compiled simulator: the perturbed parameters (supply,
temperature, mass, friction, mode, valve C_max and lag, and the delay up to the set's longest) are
inputs of the compiled function, not constants of its graph
(:func:`pneuid.sim.simulator.simulate` with ``max_delay_s``), so the set costs one C compilation
(per controller structure and delay-buffer length), cached like every other (docs/design.md §4.5). The margins come from :func:`verify_margins`, the
tuner's verification without the bandwidths and peaks it also finds.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.io import to_plain

__all__ = [
    "DEFAULT_TOLERANCES",
    "PARAMETERS",
    "ParameterRange",
    "PlantSet",
    "RobustnessResult",
    "load_tolerances",
    "plant_set",
    "robustness",
]

PARAMETERS: dict[str, str] = {
    "valve_delay_s": "valve transport delay τ_d [s]",
    "mass_kg": "moving mass M [kg]",
    "viscous_N_s_m": "viscous friction b [N·s/m]",
    "supply_Pa": "supply pressure P_s [Pa abs]",
    "temperature_K": "air temperature T [K]",
    "mode_Hz": "structural-mode frequency f_m [Hz]",
    "mode_zeta": "structural-mode damping ratio ζ_m [1]",
    "valve_gain": "valve gain k_v (× C_max; Ṗ = k_v Ṗ_cmd) [1]",
}
"""Parameters a tolerance file may name, with what they mean."""

FIT_PARAMETERS: dict[str, str] = {
    "fit_delay_s": "offset on the delay from the valve fit's standard error [s]",
    "fit_lag_s": "offset on the valve lag from the valve fit's standard error [s]",
}
"""Parameters taken from a fitted valve model's standard errors."""

DEFAULT_TOLERANCES: dict[str, dict[str, Any]] = {
    "valve_delay_s": {"abs": 0.001},
    "mass_kg": {"rel": 0.1},
    "supply_Pa": {"rel": 0.05},
    "temperature_K": {"abs": 10.0},
    "mode_Hz": {"rel": 0.1},
    "valve_gain": {"rel": 0.1},
}
"""The tolerances used without a file (the TOML layout of the module docstring)."""

DEFAULT_SIGMAS = 2.0
"""Default k of the ±k σ range on a fitted delay and lag."""

MIN_LAG_S = 1e-5
"""Smallest valve lag [s] a perturbed plant keeps (the plant needs a positive lag)."""


@dataclass(frozen=True)
class ParameterRange:
    """The range of one uncertain parameter.

    Parameters
    ----------
    name : str
        A key of :data:`PARAMETERS` or :data:`FIT_PARAMETERS`.
    nominal, low, high : float
        Nominal value and the range [low, high] in the parameter's unit.
    source : str
        Where the range came from (the tolerance file's key, or the valve fit).
    """

    name: str
    nominal: float
    low: float
    high: float
    source: str = ""


@dataclass(frozen=True)
class PlantSet:
    """The uncertain parameters and the plants to evaluate.

    Parameters
    ----------
    ranges : tuple of ParameterRange
    plants : tuple of (kind, label, values)
        ``kind`` is ``"nominal"``, ``"corner"`` or ``"sample"``; ``values`` maps every parameter of
        ``ranges`` to its value in that plant.
    seed : int
        Seed of the Monte Carlo draw.
    """

    ranges: tuple[ParameterRange, ...]
    plants: tuple[tuple[str, str, dict[str, float]], ...]
    seed: int = 0


# ====================================================================== tolerances
def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(float(v))


def _parse_range(source: str, name: str, table: Any) -> tuple[str, float, float]:
    """(kind, lo, hi) of one parameter table: kind ``rel`` or ``abs``."""
    if not isinstance(table, Mapping):
        raise InputError(source, f"[{name}]", "must be a table with one key, rel or abs")
    unknown = [k for k in table if k not in ("rel", "abs")]
    if unknown:
        raise InputError(source, f"[{name}].{unknown[0]}", "unknown key (allowed: rel, abs)")
    kinds = [k for k in ("rel", "abs") if k in table]
    if len(kinds) != 1:
        raise InputError(source, f"[{name}]", "needs exactly one of rel (relative range) or abs (absolute range)")
    kind = kinds[0]
    v = table[kind]
    where = f"[{name}].{kind}"
    if _number(v):
        if v < 0:
            raise InputError(source, where, f"a symmetric range must not be negative, got {v!r}")
        return kind, -float(v), float(v)
    if isinstance(v, list) and len(v) == 2 and all(_number(x) for x in v):
        lo, hi = float(v[0]), float(v[1])
        if lo > hi:
            raise InputError(source, where, f"range [{lo:g}, {hi:g}] is reversed (low above high)")
        return kind, lo, hi
    raise InputError(source, where, f"must be a number ≥ 0 or a pair [low, high] of numbers, got {v!r}")


def _nominals(plant: PlantConfig) -> dict[str, float]:
    return {"valve_delay_s": plant.timing.valve_delay_s, "mass_kg": plant.geometry.mass_kg,
            "viscous_N_s_m": plant.structure.viscous_N_s_m,
            "supply_Pa": plant.p_supply, "temperature_K": plant.conditions.temperature_K,
            "mode_Hz": plant.structure.mode_Hz, "mode_zeta": plant.structure.mode_zeta, "valve_gain": 1.0}


def load_tolerances(path: str | Path | None, plant: PlantConfig,
                    fit_stderr: Mapping[str, float] | None = None,
                    stage_stderr: Mapping[str, float] | None = None, *,
                    tables: Mapping[str, Any] | None = None,
                    source: str | None = None) -> tuple[ParameterRange, ...]:
    """The parameter ranges of a tolerance file (module docstring), resolved on ``plant``.

    Parameters
    ----------
    path : str, Path or None
        Tolerance TOML; ``None`` takes :data:`DEFAULT_TOLERANCES`.
    plant : PlantConfig
        The nominal plant (the values relative and absolute ranges are taken about).
    fit_stderr : mapping, optional
        ``{"delay": σ_τ, "lag": σ_T}`` [s] of a fitted valve model; each finite, positive one gives
        ``fit_delay_s`` / ``fit_lag_s`` = ±k σ.
    stage_stderr : mapping, optional
        Standard errors σ of fitted plant parameters, keyed by :data:`PARAMETERS` names in their
        units (e.g. ``{"mass_kg": 0.05, "mode_Hz": 0.8}``): each finite, positive one adds ±k σ
        to that parameter's range (module docstring). An unknown name or a σ that is not a
        number ≥ 0 is an :class:`~pneuid.errors.InputError`.
    tables : mapping, optional
        The tolerance tables themselves (the file's layout), checked as a file's are; ``path`` is
        then not read.
    source : str, optional
        The name the error lines give ``tables`` (e.g. the spec file and its table).

    Returns
    -------
    tuple of ParameterRange

    Raises
    ------
    InputError
        One line naming the file, the ``[table].key`` and the problem.
    """
    from pneuid.io import read_toml

    if tables is not None:
        source = source or "tolerance tables"
        raw = {k: dict(v) if isinstance(v, Mapping) else v for k, v in tables.items()}
    else:
        source = str(path) if path is not None else "default tolerances"
        raw = dict(read_toml(path)) if path is not None else {k: dict(v) for k, v in DEFAULT_TOLERANCES.items()}
    fit = raw.pop("fit", {})
    if not isinstance(fit, Mapping):
        raise InputError(source, "[fit]", "must be a table (key: sigmas)")
    for k in fit:
        if k != "sigmas":
            raise InputError(source, f"[fit].{k}", "unknown key (allowed: sigmas)")
    sigmas = fit.get("sigmas", DEFAULT_SIGMAS)
    if not _number(sigmas) or sigmas < 0:
        raise InputError(source, "[fit].sigmas", f"must be a number ≥ 0, got {sigmas!r}")
    nominal = _nominals(plant)
    stage = _stage_sigmas(stage_stderr)
    out: list[ParameterRange] = []
    for name, table in raw.items():
        if name not in PARAMETERS:
            what = f"[{name}]" if isinstance(table, Mapping) else name
            raise InputError(source, what, f"unknown parameter (allowed: {', '.join([*PARAMETERS, 'fit'])})")
        kind, a, b = _parse_range(source, name, table)
        nom = nominal[name]
        lo, hi = (nom * (1 + a), nom * (1 + b)) if kind == "rel" else (nom + a, nom + b)
        where, origin = f"[{name}].{kind}", f"{source} [{name}].{kind}"
        if name in stage and sigmas > 0:
            widen = sigmas * stage.pop(name)
            lo, hi = lo - widen, hi + widen
            where, origin = f"{where} widened by ±{sigmas:g} σ", f"{origin} ± {sigmas:g} σ of the stage fit"
        _check_domain(source, where, name, lo, hi, plant)
        out.append(ParameterRange(name, nom, lo, hi, origin))
    for name, s in stage.items():
        if sigmas > 0:
            nom = nominal[name]
            lo, hi = nom - sigmas * s, nom + sigmas * s
            _check_domain("stage fit", f"{name} ± {sigmas:g} σ", name, lo, hi, plant)
            out.append(ParameterRange(name, nom, lo, hi, f"stage fit: ±{sigmas:g} σ, σ = {s:.3g}"))
    for key, name in (("delay", "fit_delay_s"), ("lag", "fit_lag_s")):
        s = (fit_stderr or {}).get(key)
        if s is not None and math.isfinite(s) and s > 0 and sigmas > 0:
            out.append(ParameterRange(name, 0.0, -sigmas * s, sigmas * s, f"valve fit: ±{sigmas:g} σ, σ = {s:.3g} s"))
    return tuple(out)


def _stage_sigmas(stage_stderr: Mapping[str, float] | None) -> dict[str, float]:
    """The finite, positive standard errors of a stage fit, by parameter (checked)."""
    out: dict[str, float] = {}
    for name, s in (stage_stderr or {}).items():
        if name not in PARAMETERS:
            raise InputError("stage fit", name, f"unknown parameter (allowed: {', '.join(PARAMETERS)})")
        if not isinstance(s, (int, float)) or isinstance(s, bool) or s < 0:
            raise InputError("stage fit", name, f"standard error must be a number ≥ 0, got {s!r}")
        if math.isfinite(s) and s > 0:
            out[name] = float(s)
    return out


def _check_domain(source: str, where: str, name: str, lo: float, hi: float, plant: PlantConfig) -> None:
    for end, v in (("low", lo), ("high", hi)):
        problem = _domain_problem(name, v, plant)
        if problem:
            raise InputError(source, where, f"the {end} end {v:g} {problem}")


def _domain_problem(name: str, v: float, plant: PlantConfig) -> str | None:
    """Why ``v`` is outside the physical domain of parameter ``name`` (None when it is inside)."""
    if name == "valve_delay_s" and v < 0:
        return "is a negative delay"
    if name == "supply_Pa" and not v > plant.p_set:
        return f"is not above the set pressure {plant.p_set:g} Pa"
    if name in ("mass_kg", "temperature_K", "mode_Hz", "mode_zeta", "valve_gain") and not v > 0:
        return "must be positive"
    if name == "viscous_N_s_m" and v < 0:
        return "is a negative friction"
    return None


def plant_set(ranges: Sequence[ParameterRange], samples: int = 50, seed: int = 0) -> PlantSet:
    """The nominal plant, the corners and ``samples`` seeded Monte Carlo plants over ``ranges``.

    Parameters
    ----------
    ranges : sequence of ParameterRange
    samples : int
        Number N of Monte Carlo plants (≥ 0), each parameter uniform on [low, high].
    seed : int
        Seed of ``numpy.random.default_rng``.
    """
    if samples < 0:
        raise ValueError(f"samples must be ≥ 0, got {samples}")
    nominal = {r.name: r.nominal for r in ranges}
    plants: list[tuple[str, str, dict[str, float]]] = [("nominal", "nominal", dict(nominal))]
    for r in ranges:
        for end, v in (("low", r.low), ("high", r.high)):
            plants.append(("corner", f"{r.name} {end}", {**nominal, r.name: v}))
    if len(ranges) > 1:
        plants.append(("corner", "all low", {r.name: r.low for r in ranges}))
        plants.append(("corner", "all high", {r.name: r.high for r in ranges}))
    rng = np.random.default_rng(seed)
    lo = np.array([r.low for r in ranges])
    hi = np.array([r.high for r in ranges])
    draws = rng.uniform(size=(samples, len(ranges)))
    for k in range(samples):
        vals = lo + (hi - lo) * draws[k]
        plants.append(("sample", f"sample {k}", {r.name: float(v) for r, v in zip(ranges, vals)}))
    return PlantSet(tuple(ranges), tuple(plants), seed)


# ====================================================================== one plant
def perturbed_plant(plant: PlantConfig, values: Mapping[str, float]) -> PlantConfig:
    """``plant`` with the parameters of ``values`` (a plant of the set) applied.

    The delay parameters add: τ_d' = τ_d + (valve_delay_s − τ_d) + fit_delay_s; the lag offset adds
    to every valve's lag (kept ≥ :data:`MIN_LAG_S`); ``valve_gain`` scales every valve's C_max.
    """
    t, c = plant.timing, plant.conditions
    delay = values.get("valve_delay_s", t.valve_delay_s) + values.get("fit_delay_s", 0.0)
    dlag = values.get("fit_lag_s", 0.0)
    k = values.get("valve_gain", 1.0)
    gauge = c.p_ambient_Pa if c.paper_pressures_are == "gauge" else 0.0
    supply = values.get("supply_Pa", plant.p_supply)
    valves = tuple(dataclasses.replace(v, lag_s=max(v.lag_s + dlag, MIN_LAG_S), c_max_m3_s_Pa=v.c_max_m3_s_Pa * k)
                   for v in plant.valves)
    out = plant.with_changes(
        timing={"valve_delay_s": max(delay, 0.0)},
        geometry={"mass_kg": values.get("mass_kg", plant.geometry.mass_kg)},
        conditions={"paper_supply_Pa": supply - gauge,
                    "temperature_K": values.get("temperature_K", c.temperature_K)},
        structure={"mode_Hz": values.get("mode_Hz", plant.structure.mode_Hz),
                   "mode_zeta": values.get("mode_zeta", plant.structure.mode_zeta),
                   "viscous_N_s_m": values.get("viscous_N_s_m", plant.structure.viscous_N_s_m)})
    return dataclasses.replace(out, valves=valves)


@dataclass(frozen=True)
class _Context:
    """What every plant's evaluation needs (picklable, so it travels to worker processes)."""

    spec: Any
    controller_path: str | None
    plant: PlantConfig
    valve_timing: Any
    seed: int
    max_delay_s: float | None = None
    """Longest valve delay of the set [s]: the compiled simulator's delay buffer (None: constant-plant simulator)."""
    trajectory: Any = None
    """The scan every plant runs (None: docs/design.md §10.1 at the plant's T_s)."""


class NominalController:
    """A simulator controller that knows only the nominal plant, whatever plant it runs on.

    The cascade's step reads the plant it is built for — A, M, P_set and R·T in (7)–(9), and the
    plant's own valve law for ``valve_model = "plant"`` — so built for the perturbed plant it
    would know that plant's mass, temperature and valve gain exactly. This wrapper builds the step
    (once: it is the same for every plant, which also saves its construction per plant) and its
    parameters θ for the nominal plant; the simulator's plant is then the only thing that changes.
    """

    def __init__(self, inner: Any, nominal: PlantConfig) -> None:
        self.inner, self.nominal = inner, nominal
        self.ext_names, self.ext_defaults, self.log_names = inner.ext_names, inner.ext_defaults, inner.log_names
        self._step: Any = None
        self._theta: Any = None
        self._key: str | None = None
        self._x0: dict[bytes, np.ndarray] = {}

    @property
    def n_ext(self) -> int:
        return len(self.ext_names)

    def n_state(self, ts: float) -> int:
        return self.inner.n_state(ts)

    def step_function(self, plant: PlantConfig) -> Any:
        if self._step is None:
            self._step = self.inner.step_function(self.nominal)
        return self._step

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        if self._theta is None:
            self._theta = self.inner.parameters(self.nominal)
        return self._theta

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        # Both discretise the whole controller; the set's plants share y0 (same start, bias and noise).
        k = np.asarray(y0, dtype=float).tobytes()
        if k not in self._x0:
            self._x0 = {k: np.asarray(self.inner.initial_state(self.nominal, y0), dtype=float)}
        return self._x0[k].copy()

    def complete_ext(self, frame: Any, plant: PlantConfig) -> Any:
        return self.inner.complete_ext(frame, self.nominal)

    def step_plant(self, plant: PlantConfig) -> PlantConfig:
        return self.nominal

    def structure_key(self, plant: PlantConfig) -> str:
        if self._key is None:
            self._key = self.inner.structure_key(self.nominal)
        return self._key


_CONTROLLERS: dict[tuple[str | None, str], NominalController] = {}


def _controller(ctx: _Context) -> NominalController:
    # One controller per worker process, built for the nominal plant: what the real controller knows.
    from pneuid.control.cascade import controller_for

    key = (ctx.controller_path, repr(ctx.spec))
    if key not in _CONTROLLERS:
        _CONTROLLERS.clear()
        _CONTROLLERS[key] = NominalController(controller_for(ctx.spec, ctx.plant, ctx.controller_path), ctx.plant)
    return _CONTROLLERS[key]


def _loop_entry(d: Mapping[str, Any]) -> dict[str, Any]:
    return {"stable": bool(d.get("stable", False)), "phase_margin_deg": float(d.get("phase_margin_deg", math.nan)),
            "gain_margin_db": float(d.get("gain_margin_db", math.nan)),
            "spectral_radius": float(d.get("spectral_radius", math.nan))}


@dataclass(frozen=True)
class _Discrete:
    """The controller's discrete blocks, which do not depend on the plant: discretised once per worker."""

    controllers: tuple[Any, ...]
    compensators: tuple[Any, ...]
    position: Any


_DISCRETE: dict[tuple[str, float], _Discrete] = {}


def _discrete(spec: Any, ts: float) -> _Discrete:
    key = (repr((spec.pressure, spec.predictor, spec.position)), ts)
    if key not in _DISCRETE:
        _DISCRETE.clear()
        _DISCRETE[key] = _Discrete(tuple(g.block().discrete(ts) for g in spec.pressure),
                                   tuple(p.compensator().discrete(ts) for p in spec.predictor),
                                   spec.position.block().discrete(ts))
    return _DISCRETE[key]


def verify_margins(model: Any, spec: Any) -> dict[str, dict[str, Any]]:
    """Phase and gain margins and the stability verdict of the three sampled loops on ``model``.

    The numbers of :func:`~pneuid.tuning.verify.verify_pressure` and
    :func:`~pneuid.tuning.verify.verify_position` (the same sampled loops, frequency range and
    margin search, docs/design.md §9.2), without the bandwidths and peaks they also find: the
    plant set needs only margins and stability, and those are most of the analysis's cost.

    Parameters
    ----------
    model : DesignModel
        The (perturbed) plant's design model.
    spec : CascadeSpec
        The controller.

    Returns
    -------
    dict
        ``pressure1``, ``pressure2``, ``position``: each ``stable``, ``phase_margin_deg`` [deg],
        ``gain_margin_db`` [dB] and ``spectral_radius`` [1].
    """
    from pneuid import analysis as an
    from pneuid.tuning.sampled import (SampledLoops, cascade_state_matrix, position_path, pressure_plant,
                                       spectral_radius)

    ts = model.ts_s
    lim = (0.1, math.pi / ts)  # the tuner's verification range: 0.1 rad/s to the Nyquist frequency
    d = _discrete(spec, ts)
    sl = SampledLoops(ts, d.controllers, d.compensators,  # type: ignore[arg-type]
                      tuple(pressure_plant(m, ts) for m in model.pressure),  # type: ignore[arg-type]
                      tuple(position_path(m, model.mech, ts) for m in model.pressure))  # type: ignore[arg-type]

    def entry(fn: Callable[[np.ndarray], np.ndarray], label: str, A: np.ndarray) -> dict[str, Any]:
        m = an.margins(an.FrequencyFunction(fn, ts, lim, label), omega_limits=lim)
        rho = spectral_radius(A)
        return {"stable": bool(rho < 1.0), "phase_margin_deg": float(m.phase_margin_deg),
                "gain_margin_db": float(m.gain_margin_db), "spectral_radius": float(rho)}

    out = {f"pressure{i + 1}": entry(lambda z, i=i: sl.loop_gain(i, z), f"L_P{i + 1}", sl.pressure_state_matrix(i))
           for i in (0, 1)}
    out["position"] = entry(lambda z: d.position(z) * sl.position_plant(z), "L_x",
                            cascade_state_matrix(model, spec.position, spec.pressure, spec.predictor))
    return out


def evaluate_plant(ctx: _Context, index: int, kind: str, label: str, values: Mapping[str, float]) -> dict[str, Any]:
    """Margins, stability and scan errors of the controller on one plant of the set (one CSV row)."""
    spec = ctx.spec
    p = perturbed_plant(ctx.plant, values)
    model = perturbed_model(ctx.plant, ctx.valve_timing, values)
    row: dict[str, Any] = {"index": index, "kind": kind, "label": label, **{k: float(v) for k, v in values.items()}}
    loops: dict[str, dict[str, Any]] = {}
    try:
        loops = {k: _loop_entry(v) for k, v in verify_margins(model, spec).items()}
        row["analysis_error"] = ""
    except Exception as exc:  # noqa: BLE001 - a plant whose analysis fails is recorded, not fatal
        row["analysis_error"] = f"{type(exc).__name__}: {exc}"
        for name in ("pressure1", "pressure2", "position"):
            loops.setdefault(name, _loop_entry({}))
    for name, d in loops.items():
        for k, v in d.items():
            row[f"{name}_{k}"] = v
    row["stable"] = all(d["stable"] for d in loops.values())
    # NaN (a margin that could not be found) counts as the worst value, not as a missing one.
    row["min_phase_margin_deg"] = min(_nan_to(d["phase_margin_deg"], -math.inf) for d in loops.values())
    # |GM| in dB: a conditionally stable loop's nearest critical gain may lie below (docs/design.md §8).
    row["min_gain_margin_db"] = min(_nan_to(abs(d["gain_margin_db"]), -math.inf) for d in loops.values())
    try:
        m = _scan(ctx, p)
        row["scan_ok"] = True
        row["max_position_error_m"] = float(m["max_position_error_m"])
        row["max_pressure_error_Pa"] = float(max(m["max_pressure_error_Pa"] or [math.nan]))
        row["rms_position_error_cv_m"] = float(m["rms_position_error_cv_m"] or math.nan)
        row["scan_error"] = ""
    except (FloatingPointError, RuntimeError) as exc:  # a diverging run is a result: this plant fails
        row.update(scan_ok=False, max_position_error_m=math.inf, max_pressure_error_Pa=math.inf,
                   rms_position_error_cv_m=math.inf, scan_error=str(exc))
    return row


_TRAJECTORY: dict[float, Any] = {}


def _scan(ctx: _Context, plant: PlantConfig) -> dict[str, Any]:
    """The scan of docs/design.md §10.1 on ``plant`` (:func:`pneuid.sim.scan.run_scan`, its trajectory kept).

    With ``ctx.max_delay_s`` every plant of the set runs on one compiled simulator whose plant
    parameters and delay are inputs (:func:`pneuid.sim.simulator.simulate`, ``max_delay_s``).
    """
    from pneuid.sim.scan import scan_metrics
    from pneuid.sim.simulator import simulate
    from pneuid.trajectory import scan_trajectory

    ts = plant.timing.ts_s
    # keyed by content: the context (and its trajectory) arrives pickled anew in every task
    key = (ts, None if ctx.trajectory is None else hashlib.sha256(ctx.trajectory.position.tobytes()).hexdigest())
    if key not in _TRAJECTORY:
        traj = ctx.trajectory if ctx.trajectory is not None else scan_trajectory(cycles=1, ts=ts)
        _TRAJECTORY.clear()
        _TRAJECTORY[key] = (traj, traj.to_frame())
    traj, frame = _TRAJECTORY[key]
    sim = simulate(_controller(ctx), frame, plant, x0_m=float(traj.position[0]), seed=ctx.seed,
                   compiled=ctx.max_delay_s is not None, max_delay_s=ctx.max_delay_s)
    return scan_metrics(sim, traj.constant_velocity_mask)


def _shifted_timing(timing: Any, shift: float, dlag: float) -> Any:
    """``timing`` (one or per chamber) with ``shift`` [s] added to the delay and ``dlag`` [s] to the lag."""
    from pneuid.tuning.model import ValveTiming, as_valve_timing

    if isinstance(timing, (tuple, list)):
        return tuple(_shifted_timing(x, shift, dlag) for x in timing)
    vt = as_valve_timing(timing)
    return ValveTiming(max(vt.delay_s + shift, 0.0), max(vt.lag_s + dlag, 0.0), vt.measured)


def perturbed_model(plant: PlantConfig, valve_timing: Any, values: Mapping[str, float]) -> Any:
    """The design model of one plant of the set: :func:`perturbed_plant`, the valve timing shifted by the
    same delay (and the fit's delay and lag offsets), ``valve_gain`` on the pressure plant.

    Parameters
    ----------
    plant : PlantConfig
        The nominal plant.
    valve_timing : ValveTiming, ValveModel, tuple or None
        The controller's valve timing (None: the plant's own).
    values : mapping
        Parameter name → value of this plant (:data:`PARAMETERS`, :data:`FIT_PARAMETERS`).

    Returns
    -------
    pneuid.tuning.model.DesignModel
    """
    from pneuid.tuning.model import DesignModel

    timing = None
    if valve_timing is not None:
        shift = values.get("valve_delay_s", plant.timing.valve_delay_s) - plant.timing.valve_delay_s
        timing = _shifted_timing(valve_timing, shift + values.get("fit_delay_s", 0.0), values.get("fit_lag_s", 0.0))
    model = DesignModel.from_plant(perturbed_plant(plant, values), timing)
    gain = values.get("valve_gain", 1.0)
    if gain != 1.0:
        model = dataclasses.replace(model, pressure=tuple(dataclasses.replace(m, gain=gain) for m in model.pressure))
    return model


def _evaluate_task(args: tuple[Any, ...]) -> dict[str, Any]:
    from pneuid.runtime.threads import one_blas_thread

    # Per plant too: a Dask worker does not inherit the limit from the study's process.
    with one_blas_thread():
        return evaluate_plant(*args)


# ====================================================================== the study
def default_jobs() -> int:
    """Worker processes by default: ``PNEUID_JOBS`` if set, else the usable cores."""
    env = os.environ.get("PNEUID_JOBS", "").strip()
    try:
        return max(1, int(env) if env else len(os.sched_getaffinity(0)))
    except (ValueError, AttributeError):
        return os.cpu_count() or 1


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"min": None, "p05": None, "median": None, "p95": None, "max": None, "n_finite": 0}
    q = np.quantile(x, [0.0, 0.05, 0.5, 0.95, 1.0])
    return {"min": float(q[0]), "p05": float(q[1]), "median": float(q[2]), "p95": float(q[3]), "max": float(q[4]),
            "n_finite": int(x.size)}





@dataclass(frozen=True)
class RobustnessResult:
    """The controller on every plant of the set.

    Attributes
    ----------
    controller : str
        The controller's name and structure.
    plants : PlantSet
    rows : tuple of dict
        One per plant, in the order of ``plants.plants`` (the columns of :meth:`to_frame`).
    options : dict
        The study's inputs (controller and plant files, tolerance file, samples, seed).
    """

    controller: str
    plants: PlantSet
    rows: tuple[dict[str, Any], ...]
    options: dict[str, Any] = field(default_factory=dict)

    @property
    def stable_fraction(self) -> float:
        """Fraction of the plants whose sampled cascade is stable (all three loops)."""
        return float(np.mean([r["stable"] for r in self.rows])) if self.rows else math.nan

    @property
    def scan_ok_fraction(self) -> float:
        """Fraction of the plants whose scan on the simulator stayed finite."""
        return float(np.mean([r["scan_ok"] for r in self.rows])) if self.rows else math.nan

    def worst(self) -> dict[str, dict[str, Any]]:
        """The worst plant by scan error, by phase margin and by gain margin (an unstable plant ranks first)."""
        def least(key: str) -> dict[str, Any]:
            return max(self.rows, key=lambda r: (not r["stable"], -_nan_to(r[key], -math.inf), -r["index"]))

        err = max(self.rows, key=lambda r: (_finite(r["max_position_error_m"], math.inf), -r["index"]))
        return {"by_error": err, "by_phase_margin": least("min_phase_margin_deg"),
                "by_gain_margin": least("min_gain_margin_db")}

    def to_frame(self) -> Any:
        """Every plant as one row of a pandas DataFrame (parameters, margins, stability, scan errors)."""
        import pandas as pd

        return pd.DataFrame(list(self.rows))

    def to_dict(self) -> dict[str, Any]:
        """The JSON summary: ranges, counts, the stable fraction, distributions and the worst plants."""
        f = self.to_frame()
        params = [r.name for r in self.plants.ranges]

        def brief(r: dict[str, Any]) -> dict[str, Any]:
            keys = ["index", "kind", "label", *params, "stable", "min_phase_margin_deg", "min_gain_margin_db",
                    "max_position_error_m", "scan_ok"]
            return {k: r[k] for k in keys}

        dist = {k: _stats(f[k].to_numpy(dtype=float)) for k in
                ("min_phase_margin_deg", "min_gain_margin_db", "max_position_error_m", "max_pressure_error_Pa",
                 *[f"{loop}_{m}" for loop in ("pressure1", "pressure2", "position")
                   for m in ("phase_margin_deg", "gain_margin_db")])}
        return to_plain({
            "format": "pneuid.robustness", "version": 1, "controller": self.controller, "options": self.options,
            "ranges": [dataclasses.asdict(r) for r in self.plants.ranges],
            "plants": {"total": len(self.rows), "corners": int(sum(r["kind"] == "corner" for r in self.rows)),
                       "samples": int(sum(r["kind"] == "sample" for r in self.rows)), "seed": self.plants.seed},
            "stable_fraction": self.stable_fraction, "scan_ok_fraction": self.scan_ok_fraction,
            "unstable": [r["label"] for r in self.rows if not r["stable"]],
            "distributions": dist, "worst": {k: brief(v) for k, v in self.worst().items()},
            "nominal": brief(self.rows[0]) if self.rows else None,
        })

    def report(self) -> str:
        """The study in a few lines: the set, the stable fraction, distributions and the worst plants."""
        d = self.to_dict()
        lines = [f"robustness of {self.controller}: {d['plants']['total']} plants "
                 f"({d['plants']['corners']} corners, {d['plants']['samples']} Monte Carlo, seed {self.plants.seed})"]
        for r in self.plants.ranges:
            lines.append(f"  {r.name:<14} {r.low:.6g} … {r.high:.6g}   (nominal {r.nominal:.6g}; {r.source})")
        lines.append(f"stable (sampled cascade): {self.stable_fraction * 100:.1f} %"
                     f"   scans finite: {self.scan_ok_fraction * 100:.1f} %")
        failed = [r["label"] for r in self.rows if r["analysis_error"]]
        if failed:  # counted as not stable: no proof of stability was found for them
            lines.append(f"analysis failed (counted as not stable): {', '.join(failed[:5])}"
                         + (" …" if len(failed) > 5 else "") + f" — {self.rows[0]['analysis_error'] or 'see the CSV'}")
        dist = d["distributions"]

        def rng(key: str, scale: float = 1.0) -> str:
            s = dist[key]
            if s["min"] is None:
                return "–"
            return f"min {s['min'] * scale:.3g}  median {s['median'] * scale:.3g}  max {s['max'] * scale:.3g}"

        lines.append(f"min phase margin [deg]      {rng('min_phase_margin_deg')}")
        lines.append(f"min |gain margin| [dB]      {rng('min_gain_margin_db')}")
        lines.append(f"max position error [µm]     {rng('max_position_error_m', 1e6)}")
        for what, r in d["worst"].items():
            e = r["max_position_error_m"]
            lines.append(f"worst {what.replace('_', ' '):<17} {r['label']:<22} "
                         f"{'stable' if r['stable'] else 'UNSTABLE'}, PM {_fmt(r['min_phase_margin_deg'])} deg, "
                         f"|GM| {_fmt(r['min_gain_margin_db'])} dB, error "
                         f"{'diverged' if e is None else f'{e * 1e6:.1f} µm'}")
        if d["unstable"]:
            shown = ", ".join(d["unstable"][:8]) + (" …" if len(d["unstable"]) > 8 else "")
            lines.append(f"unstable plants: {shown}")
        return "\n".join(lines)

    def save(self, out_dir: str | Path, plots: bool = True) -> dict[str, Path]:
        """Write ``robustness.json``, ``robustness_plants.csv`` and (``plots``) the figures; returns the paths.

        None of them may be an input of the study (its controller, tolerance or valve model file).
        """
        from pneuid.io import check_outputs, valve_model_file, write_json, write_with

        out = Path(out_dir)
        opts = self.options
        ctl = opts.get("controller")
        check_outputs([ctl, opts.get("tolerances"), valve_model_file(str(opts.get("valve_model", "plant")), ctl)],
                      [out / n for n in ("robustness.json", "robustness_plants.csv", "robustness_hist.png",
                                         "robustness_vs_parameters.png")])
        paths = {"json": write_json(out / "robustness.json", self.to_dict()),
                 "csv": write_with(out / "robustness_plants.csv",
                                   lambda fh: self.to_frame().to_csv(fh, index=False, float_format="%.10g"))}
        if plots:
            paths.update(self.plot(out))
        return paths

    def plot(self, out_dir: str | Path) -> dict[str, Path]:
        """Histograms of the margins and the error, and the error against each parameter (PNG files)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from pneuid.io import write_with

        out = Path(out_dir)
        f = self.to_frame()
        stable = f["stable"].to_numpy(dtype=bool)
        err_um = f["max_position_error_m"].to_numpy(dtype=float) * 1e6
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
        for ax, (key, label) in zip(axes, (("min_phase_margin_deg", "min phase margin [deg]"),
                                           ("min_gain_margin_db", "min |gain margin| [dB]"),
                                           ("max_position_error_m", "max position error [µm]"))):
            x = f[key].to_numpy(dtype=float) * (1e6 if key.endswith("_m") else 1.0)
            ok = np.isfinite(x)
            ax.hist([x[ok & stable], x[ok & ~stable]], bins=20, stacked=True, label=["stable", "unstable"],
                    color=["tab:blue", "tab:red"])
            ax.set_xlabel(label)
            ax.set_ylabel("plants")
        axes[0].legend()
        fig.suptitle(f"{self.controller}: {len(f)} plants, {self.stable_fraction * 100:.0f} % stable")
        fig.tight_layout()
        hist = write_with(out / "robustness_hist.png", lambda fh: fig.savefig(fh, format="png", dpi=110), binary=True)
        plt.close(fig)
        names = [r.name for r in self.plants.ranges]
        n = max(len(names), 1)
        cols = min(n, 3)
        fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4 * cols, 3.2 * ((n + cols - 1) // cols)),
                                 squeeze=False)
        shown = np.where(np.isfinite(err_um), err_um, np.nan)
        for ax, name in zip(axes.flat, names):
            x = f[name].to_numpy(dtype=float)
            ax.scatter(x[stable], shown[stable], s=12, color="tab:blue", label="stable")
            ax.scatter(x[~stable], shown[~stable], s=16, color="tab:red", marker="x", label="unstable")
            ax.set_xlabel(name)
            ax.set_ylabel("max position error [µm]")
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
        axes.flat[0].legend()
        fig.tight_layout()
        scatter = write_with(out / "robustness_vs_parameters.png", lambda fh: fig.savefig(fh, format="png", dpi=110),
                             binary=True)
        plt.close(fig)
        return {"hist": hist, "scatter": scatter}


def _finite(v: float, default: float) -> float:
    return v if math.isfinite(v) else default


def _nan_to(v: float, default: float) -> float:
    return default if math.isnan(v) else v


def _fmt(v: float | None) -> str:
    return "–" if v is None else f"{v:.3g}"


def fit_stderr(valve_model: Any) -> dict[str, float]:
    """The standard errors σ_τ, σ_T [s] of a fitted valve model's delay and lag (those it stores)."""
    params = (getattr(valve_model, "fit", None) or {}).get("parameters", {}) or {}
    out = {}
    for key in ("delay", "lag"):
        e = (params.get(key) or {}).get("stderr")
        if isinstance(e, (int, float)) and math.isfinite(e):
            out[key] = float(e)
    return out


def load_stage_stderr(path: str | Path) -> dict[str, float]:
    """The standard errors of a stage fit (``pneuid fit-stage --json``) that a tolerance set can use.

    Parameters the plant set does not vary (Coulomb friction, the polytropic index, the sensor biases,
    the mode's mass fraction) and held parameters (no standard error) are left out.

    Parameters
    ----------
    path : str or Path
        The fit-stage JSON (``"format": "pneuid.stage_fit"``).

    Returns
    -------
    dict
        Parameter name of :data:`PARAMETERS` → standard error σ (SI).
    """
    import json

    source = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(source, None, "file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(source, None, f"not a readable JSON file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != "pneuid.stage_fit":
        raise InputError(source, "format", "not a fit-stage result (expected \"pneuid.stage_fit\", "
                                           "as `pneuid fit-stage --json` writes)")
    params = doc.get("parameters")
    if not isinstance(params, dict):
        raise InputError(source, "parameters", "missing or not a table")
    out: dict[str, float] = {}
    for name, entry in params.items():
        if name not in PARAMETERS or not isinstance(entry, dict):
            continue
        se = entry.get("stderr")
        if se is None:
            continue
        if not isinstance(se, (int, float)) or isinstance(se, bool) or not math.isfinite(se) or se < 0:
            raise InputError(source, f"parameters.{name}.stderr", f"must be a number ≥ 0, got {se!r}")
        out[name] = float(se)
    return out


def robustness(spec: Any, plant: PlantConfig | None = None, *, controller_path: str | Path | None = None,
               tolerances: str | Path | None = None, samples: int = 50, seed: int = 0, jobs: int | None = None,
               executor: concurrent.futures.Executor | None = None,
               progress: Callable[[int, int], None] | None = None,
               stage_stderr: Mapping[str, float] | None = None, trajectory: Any = None) -> RobustnessResult:
    """Evaluate the controller ``spec`` on the nominal plant, the corners and N Monte Carlo plants.

    Parameters
    ----------
    spec : CascadeSpec
        The controller (:func:`pneuid.control.cascade.load_controller`).
    plant : PlantConfig, optional
        The nominal plant (default: the built-in plant of docs/design.md §4.6).
    controller_path : str or Path, optional
        The controller file; a relative ``valve_model`` path is taken from its folder.
    tolerances : str or Path, optional
        Tolerance TOML (module docstring); default :data:`DEFAULT_TOLERANCES`. A fitted valve
        model adds its delay and lag standard errors.
    samples : int
        Number N of Monte Carlo plants.
    seed : int
        Seed of the draw and of the scans' sensor noise (the same noise on every plant).
    jobs : int, optional
        Worker processes (default :func:`default_jobs`; 1 runs in this process).
    executor : concurrent.futures.Executor, optional
        Runs the plants instead of a local process pool (e.g. a Dask client's ``get_executor()``);
        its workers must see the controller's valve model file.
    progress : callable(done, total), optional
    stage_stderr : mapping, optional
        Standard errors of a fitted stage's parameters (:func:`load_tolerances`), added to the set.
    trajectory : Trajectory, optional
        The scan every plant runs (default docs/design.md §10.1; :func:`pneuid.trajectory.load_trajectory`).

    Returns
    -------
    RobustnessResult

    Raises
    ------
    InputError
        A bad tolerance file, or a controller that does not fit the plant (sample time, valve model).
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.instance(plant, (PlantConfig, type(None)), "plant")
    from pneuid.runtime.threads import one_blas_thread

    with one_blas_thread():  # here and in the workers, which fork from here
        return _robustness(spec, plant, controller_path=controller_path, tolerances=tolerances, samples=samples,
                           seed=seed, jobs=jobs, executor=executor, progress=progress, stage_stderr=stage_stderr,
                           trajectory=trajectory)


def _robustness(spec: Any, plant: PlantConfig | None = None, *, controller_path: str | Path | None = None,
                tolerances: str | Path | None = None, samples: int = 50, seed: int = 0, jobs: int | None = None,
                executor: concurrent.futures.Executor | None = None,
                progress: Callable[[int, int], None] | None = None,
                stage_stderr: Mapping[str, float] | None = None, trajectory: Any = None) -> RobustnessResult:
    from pneuid.control.cascade import controller_for
    from pneuid.tuning.model import as_valve_timing

    cfg = plant or PlantConfig()
    ctrl = controller_for(spec, cfg, controller_path)  # checks the sample time and the valve model first
    valve = ctrl.valve_inverse if hasattr(ctrl.valve_inverse, "transport_delay_s") else None  # a fitted model
    timing = as_valve_timing(valve) if valve is not None else None
    ranges = load_tolerances(tolerances, cfg, fit_stderr(valve) if valve is not None else None, stage_stderr)
    pset = plant_set(ranges, samples, seed)
    # One compiled simulator for the whole set: its delay buffer holds the set's longest delay.
    max_delay = max(perturbed_plant(cfg, values).timing.valve_delay_s for _, _, values in pset.plants)
    ctx = _Context(spec, None if controller_path is None else str(controller_path), cfg, timing, seed, max_delay,
                   trajectory)
    tasks = [(ctx, i, kind, label, values) for i, (kind, label, values) in enumerate(pset.plants)]
    rows: list[dict[str, Any] | None] = [None] * len(tasks)
    # The nominal plant first, here: it builds (or loads) the compiled simulator and the controller
    # once, and forked workers inherit them instead of each building its own.
    rows[0] = _evaluate_task(tasks[0])
    done = 1
    if progress:
        progress(done, len(tasks))
    tasks = tasks[1:]
    n_jobs = jobs if jobs is not None else default_jobs()
    own = None
    if executor is None and n_jobs > 1 and len(tasks) > 1:
        from pneuid.runtime.workers import can_fork, fork_pool

        if can_fork():
            # fork: the workers inherit the imported modules (CasADi, the controller) instead of re-importing;
            # they end with this process (pneuid.runtime.workers)
            own = executor = fork_pool(min(n_jobs, len(tasks)))
        else:  # pragma: no cover - no fork: the platform's default start method
            own = executor = concurrent.futures.ProcessPoolExecutor(min(n_jobs, len(tasks)))
    finished = False
    try:
        if executor is None:
            for t in tasks:
                rows[t[1]] = _evaluate_task(t)
                done += 1
                if progress:
                    progress(done, len(rows))
        else:
            futures = {executor.submit(_evaluate_task, t): t[1] for t in tasks}
            for fut in concurrent.futures.as_completed(futures):
                rows[futures[fut]] = fut.result()
                done += 1
                if progress:
                    progress(done, len(rows))
        finished = True
    finally:
        if own is not None:
            if finished:
                own.shutdown(cancel_futures=True)
            else:  # interrupted or failed: the running plants are not waited for
                from pneuid.runtime.workers import stop_pool

                stop_pool(own)
    options = {"controller": ctx.controller_path, "tolerances": None if tolerances is None else str(tolerances),
               "samples": samples, "seed": seed, "valve_model": spec.valve_model}
    return RobustnessResult(f"{spec.name} ({spec.structure})", pset, tuple(r for r in rows if r is not None), options)
