"""The tuning spec: what ``pneuid tune`` is asked to reach, with the paper's configurations as presets.

A spec file is TOML::

    preset = "case2"          # case1 | case2 | case3 | beyond (default case3)
    name = "my controller"    # optional; default the preset's name
    n_starts = 8              # optional: starting points of both NLPs (overrides each stage's n_starts)

    [pressure]                # every key optional: absent keys keep the preset's value
    phase_margin_deg = 35.0   # minimum phase margin of each pressure loop
    gain_margin_db = 6.0      # minimum gain margin (false: no target)
    max_sensitivity_db = 10.0 # bound on |S| = |1/(1 + L)| on the whole axis (false: none)
    max_peak_db = false       # bound on the peak of |f̂/f_ref| (false: none)
    predictor = "msp"         # none | msp | smith
    K = [0.3, 0.4]            # MSP gains of chamber 1 and 2, one number for both, or "free"
    eps_rad_s = 6.283         # MSP HPF cut-off ε [rad/s], or "free"
    tau_n_s = 0.010           # predictor delay τ_n [s] (a whole number of samples)
    lead = true               # a phase lead in C_fb^P
    notch = true              # a notch in C_fb^P (no resonance to cancel: it shapes |L| near the phase crossover)
    integral_ratio = 5.0      # the PI zero k_i/k_p is at least ω_c / integral_ratio
    lead_max_deg = 60.0       # upper bound of the lead's phase
    K_bounds = [0.1, 1.0]     # range of a free K
    eps_bounds_rad_s = [1.0, 30.0]   # range of a free ε
    n_starts = 4              # starting points of the pressure NLP

    [position]
    phase_margin_deg = 26.0
    gain_margin_db = 9.6
    max_sensitivity_db = false
    max_peak_db = false       # bound on the peak of |x/x_ref|
    lead = true
    notch = false             # a notch near the structural mode, its placement a variable
    keep_from = "case1"       # keep that preset's position gains instead of tuning (false: tune)
    integral_ratio = 5.0
    lead_max_deg = 80.0
    objective = "crossover"   # maximise the gain crossover ("crossover"), the −3 dB bandwidth ("bandwidth")
                              # or the integral gain k_i ("integral": least error to load disturbances)
    n_starts = 8              # starting points of the position NLP

    [robust]                  # optional: hold the margins on corner plants too (docs/design.md §9.7)
    tolerances = "tol.toml"   # a tolerance file of ``pneuid robustness`` (relative to this file), or
                              # inline tables in its format: [robust.tolerances.valve_delay_s] abs = [0, 0.003]
    corners = "all"           # "all" (each parameter at either end, then all low and all high) or a
                              # number N (the first N of: all high, all low, each parameter high, low)

    [plant]                   # optional: the payload range the position loop holds (docs/design.md §9.7)
    payload_kg = [0.0, 3.0]   # mass added to the plant's moving mass M [kg] (negative: lighter); the
                              # position NLP holds every target on M + low and M + high too
    max_sensitivity_db = 8.0  # bound on the position loop's |S| on the nominal and on both payload corners
                              # (false: only the [position] target); keeps the loop damped over the range
    mass_estimate = false     # the controller estimates M on line (bounds M + payload_kg) and scales the
                              # model feedforward's inertial terms ([feedforward.mass_estimate])

The model feedforward keeps the plant's mass M (the nominal); a payload range without
``mass_estimate`` holds the margins but not the tracking: the inertial force the feedforward misses,
ΔM·a_ref, is a load the position loop rejects only as far as its low-frequency stiffness allows
(docs/design.md §9.7 gives the numbers).

Presets (docs/design.md §9.6; the paper's numbers in §11):

* ``case1`` — conventional system (Fig. 10, no predictor); pressure PI at PM ≥ 35° (and GM ≥ 6 dB);
  position PI + lead tuned for the paper's case-1 margins, GM ≥ 7.0 dB and PM ≥ 22°.
* ``case2`` — proposed system (Fig. 11), MSP with τ_n = 10 ms, K1 = 0.3, K2 = 0.4, ε = 2π rad/s;
  pressure PI + lead + notch (the paper's C_fb^P is "PI, phase lead and notch filters") retuned at
  PM ≥ 35°, GM ≥ 6 dB; position gains *the same as case 1* (``keep_from = "case1"``), not retuned:
  the report gives the margins they have on the faster inner loops.
* ``case3`` — pressure as case 2; position retuned for bandwidth at GM ≥ 9.6 dB, PM ≥ 26°.
* ``beyond`` — K1, K2 and ε free (tuned jointly with the PI + lead + notch of the pressure loops),
  ε ≥ 2π rad/s and the peak of |f̂/f_ref| ≤ 14 dB; position PI + lead + notch at the margins of
  case 3, tuned for the largest integral gain k_i (``objective = "integral"``) instead of the
  largest crossover.

Why beyond is set up so (each judged by the max position error on the scan of the default plant;
the figures are in ``benchmarks/RESULTS.md`` and the tuning reports):

* ``objective = "integral"`` is the MIGO rule (Åström and Hägglund): under a robustness constraint,
  the largest k_i gives the least integrated error to a load disturbance, and the scan's error at
  constant velocity is a load-disturbance error (the air-spring residual of the polytropic chambers,
  friction, the force the delayed pressures owe the feedforward).  On case 3's inner loops it lowers
  the error at the same phase and gain margins;
* ε ≥ 2π rad/s (the paper's value as the floor): a free ε runs to its lower bound for bandwidth,
  and a small ε slows the convergence after a disturbance (Sec. III of the paper: at ε = 1 rad/s
  the predictor's correction decays with a 1 s time constant, longer than a scan stroke);
* the peak bound of 14 dB is one that case 2 and 3 meet anyway.  A much tighter bound flattens
  |f̂/f_ref| but leaves the error at case 3's (the smoother force loop comes with a lower position k_i);
  no bound at all gave, with the fitted valve model, pressure loops whose sampled loop could not be
  proven stable.

The pressure notch has no resonance to cancel: with the MSP, |L| stays close to 1 over a wide band
above the crossover, and a shallow notch at the phase crossover buys the gain margin that a higher
crossover needs (on the default plant, with the valve model fitted to ``bench_01``, it raises the
case-2 bandwidth).

Case 1 has no pressure lead: it is the paper's "low gain" configuration.  (``lead = true`` is one
line in a spec file; on the default plant it roughly doubles the conventional loop's −90° bandwidth,
with a flat |L| just below 1 that pushes the −90° point up at a much larger phase margin.)  The GM
target of 6 dB keeps the pressure loops from the degenerate shape in which |L| hovers at 1 and a
closed-loop resonance, not the loop bandwidth, sets the −90° frequency.

Every target is a *minimum* margin (or a maximum sensitivity or peak); the tuner maximises
bandwidth subject to them, so a margin usually ends at its target.  "About 35°" in the paper
becomes PM ≥ 35°.

``integral_ratio`` is a choice the paper does not state: maximising bandwidth alone would push the
PI zero towards zero (its phase lag costs bandwidth), leaving no integral action.  The bound keeps
the PI zero within a factor ``integral_ratio`` of the gain crossover.

Errors in a spec file are one :class:`~pneuid.errors.InputError` line each (file, key, problem).
Predictor settings outside what a pneumatic pressure loop can use (a τ_n of 30 s where 30 ms was meant,
see :mod:`pneuid.plausibility`) are refused, borderline ones warned about; an intended oddity is stated
in the file as ``[plausibility] accept = ["tau_n_s"]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

from pneuid import plausibility, tables
from pneuid.errors import InputError
from pneuid.io import read_toml

__all__ = ["PRESETS", "PayloadSpec", "PressureTargets", "PositionTargets", "RobustSpec", "TuneSpec", "preset",
           "spec_from_dict", "load_spec"]

PRESETS = ("case1", "case2", "case3", "beyond")
PREDICTORS = ("none", "msp", "smith")
OBJECTIVES = ("crossover", "bandwidth", "integral")
DEFAULT_PRESET = "case3"


@dataclass(frozen=True)
class PressureTargets:
    """Targets and structure of the two pressure loops (see the module docstring for each field).

    ``K`` None means free (tuned), else (K1, K2); ``eps_rad_s`` None means free.
    """

    phase_margin_deg: float = 35.0
    gain_margin_db: float | None = None
    max_sensitivity_db: float | None = 10.0
    max_peak_db: float | None = None
    predictor: str = "none"
    K: tuple[float, float] | None = (0.3, 0.4)
    eps_rad_s: float | None = 2.0 * math.pi
    tau_n_s: float = 0.010
    lead: bool = False
    notch: bool = False
    integral_ratio: float = 5.0
    lead_max_deg: float = 60.0
    K_bounds: tuple[float, float] = (0.1, 1.0)
    eps_bounds_rad_s: tuple[float, float] = (1.0, 30.0)
    n_starts: int = 4
    """Starting points of the pressure NLP, fewer than the position NLP's: each is a full solve of the
    larger NLP (docs/design.md §9.3)."""

    @property
    def K_free(self) -> bool:
        """K is a decision variable."""
        return self.predictor == "msp" and self.K is None

    @property
    def eps_free(self) -> bool:
        """ε is a decision variable."""
        return self.predictor == "msp" and self.eps_rad_s is None


@dataclass(frozen=True)
class PositionTargets:
    """Targets and structure of the position loop (see the module docstring)."""

    phase_margin_deg: float = 26.0
    gain_margin_db: float | None = 9.6
    max_sensitivity_db: float | None = None
    max_peak_db: float | None = None
    lead: bool = True
    notch: bool = False
    keep_from: str | None = None
    integral_ratio: float = 5.0
    lead_max_deg: float = 80.0
    objective: str = "crossover"
    n_starts: int = 8
    """Starting points of the position NLP (a small NLP with more local optima than the pressure one)."""


@dataclass(frozen=True)
class RobustSpec:
    """Corner plants the NLPs hold every margin on (docs/design.md §9.7).

    Parameters
    ----------
    tolerances : str or None
        Path of a tolerance file in the format of :func:`pneuid.robustness.load_tolerances`.
    inline : tuple
        Inline tolerance tables instead of a file, as ``((name, ((key, value), ...)), ...)``
        (hashable; lists become tuples).
    corners : str or int
        ``"all"`` or the number N of corners taken (see :func:`pneuid.tuning.tuner.robust_corners`).
    """

    tolerances: str | None = None
    inline: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = ()
    corners: str | int = "all"

    def tolerance_tables(self) -> dict[str, dict[str, Any]]:
        """The inline tables as the dict a tolerance file parses to."""
        return {name: {k: (list(v) if isinstance(v, tuple) else v) for k, v in items} for name, items in self.inline}


PAYLOAD_MAX_SENSITIVITY_DB = 8.0
"""Default bound on the position loop's |S| [dB] over a payload range (M_s ≈ 2.5)."""


@dataclass(frozen=True)
class PayloadSpec:
    """The payload range the position loop is designed for (the ``[plant]`` table, docs/design.md §9.7).

    Parameters
    ----------
    payload_kg : (float, float)
        ΔM_lo, ΔM_hi [kg]: mass added to the plant's moving mass M (low ≤ 0 ≤ high is not required;
        the nominal design model keeps M).
    max_sensitivity_db : float or None
        Bound on max |S| of the position loop [dB] on the nominal plant and on both payload corners
        (None: only the ``[position]`` target, if any).
    mass_estimate : bool
        The controller carries the on-line mass estimate
        (:class:`~pneuid.control.cascade.MassEstimate`, bounds M + ``payload_kg``).
    """

    payload_kg: tuple[float, float]
    max_sensitivity_db: float | None = PAYLOAD_MAX_SENSITIVITY_DB
    mass_estimate: bool = False

    def masses(self, mass_kg: float) -> tuple[float, float]:
        """The moving masses M + ΔM_lo and M + ΔM_hi [kg] of the payload corners."""
        return mass_kg + self.payload_kg[0], mass_kg + self.payload_kg[1]

    def to_dict(self) -> dict[str, Any]:
        return {"payload_kg": list(self.payload_kg), "max_sensitivity_db": self.max_sensitivity_db,
                "mass_estimate": self.mass_estimate}


@dataclass(frozen=True)
class TuneSpec:
    """A complete tuning spec.

    Parameters
    ----------
    preset : str
        The preset it was built from.
    name : str
        Name of the controller it produces.
    pressure : PressureTargets
    position : PositionTargets
    n_starts : int or None
        Starting points of both NLPs (deterministic grid); None: each stage's own ``n_starts``.
    robust : RobustSpec or None
        Corner plants held at once (None: the nominal design model only).
    payload : PayloadSpec or None
        The payload range of the position loop (None: the plant's mass only).
    """

    preset: str = DEFAULT_PRESET
    name: str = DEFAULT_PRESET
    pressure: PressureTargets = field(default_factory=PressureTargets)
    position: PositionTargets = field(default_factory=PositionTargets)
    n_starts: int | None = None
    robust: RobustSpec | None = None
    payload: PayloadSpec | None = None

    @property
    def pressure_starts(self) -> int:
        """Starting points of the pressure NLP."""
        return self.n_starts if self.n_starts is not None else self.pressure.n_starts

    @property
    def position_starts(self) -> int:
        """Starting points of the position NLP."""
        return self.n_starts if self.n_starts is not None else self.position.n_starts

    @property
    def structure(self) -> str:
        """"conventional" (Fig. 10) without a predictor, else "proposed" (Fig. 11)."""
        return "conventional" if self.pressure.predictor == "none" else "proposed"

    def targets_dict(self) -> dict[str, Any]:
        """The targets as a plain dict (for the report and the controller file)."""
        p, x = self.pressure, self.position
        out: dict[str, Any] = {
            "preset": self.preset,
            "pressure": {"phase_margin_deg": p.phase_margin_deg, "gain_margin_db": p.gain_margin_db,
                         "max_sensitivity_db": p.max_sensitivity_db, "predictor": p.predictor,
                         "K": "free" if p.K_free else (list(p.K) if p.predictor == "msp" and p.K else None),
                         "eps_rad_s": "free" if p.eps_free else (p.eps_rad_s if p.predictor == "msp" else None),
                         "tau_n_s": p.tau_n_s if p.predictor != "none" else None, "lead": p.lead,
                         "notch": p.notch, "integral_ratio": p.integral_ratio},
            "position": {"phase_margin_deg": x.phase_margin_deg, "gain_margin_db": x.gain_margin_db,
                         "max_sensitivity_db": x.max_sensitivity_db, "lead": x.lead, "notch": x.notch,
                         "keep_from": x.keep_from, "integral_ratio": x.integral_ratio},
        }
        return out


def preset(name: str) -> TuneSpec:
    """The spec of preset ``name`` (case1, case2, case3, beyond)."""
    paper_msp = dict(predictor="msp", K=(0.3, 0.4), eps_rad_s=2.0 * math.pi, tau_n_s=0.010, lead=True, notch=True)
    if name == "case1":
        return TuneSpec("case1", "case1", PressureTargets(phase_margin_deg=35.0, gain_margin_db=6.0, predictor="none"),
                        PositionTargets(phase_margin_deg=22.0, gain_margin_db=7.0))
    if name == "case2":
        return TuneSpec("case2", "case2",
                        PressureTargets(phase_margin_deg=35.0, gain_margin_db=6.0, **paper_msp),  # type: ignore[arg-type]
                        PositionTargets(phase_margin_deg=22.0, gain_margin_db=7.0, keep_from="case1"))
    if name == "case3":
        return TuneSpec("case3", "case3",
                        PressureTargets(phase_margin_deg=35.0, gain_margin_db=6.0, **paper_msp),  # type: ignore[arg-type]
                        PositionTargets(phase_margin_deg=26.0, gain_margin_db=9.6))
    if name == "beyond":
        return TuneSpec("beyond", "beyond",
                        PressureTargets(phase_margin_deg=35.0, gain_margin_db=6.0, predictor="msp", K=None,
                                        eps_rad_s=None, eps_bounds_rad_s=(2.0 * math.pi, 30.0), tau_n_s=0.010,
                                        lead=True, notch=True, max_peak_db=14.0),
                        PositionTargets(phase_margin_deg=26.0, gain_margin_db=9.6, notch=True, objective="integral"))
    raise ValueError(f"unknown preset {name!r} (expected one of {', '.join(PRESETS)})")


# ====================================================================== reading
_TOP_KEYS = {"preset", "name", "n_starts", "pressure", "position", "robust", "plant", plausibility.ACCEPT_TABLE}


def _target(v: Any, src: str, key: str) -> float | None:
    """A bound in dB that ``false`` turns off."""
    if v is False:
        return None
    if v is True:
        raise InputError(src, key, "must be a number or false (no target)")
    return tables.number(v, src, key, gt=0.0)


def _msp_gain(v: Any, src: str, key: str) -> tuple[float, float] | None:
    """K: ``"free"``, one number for both chambers, or [K1, K2]."""
    if v == "free":
        return None
    if isinstance(v, list):
        if len(v) != 2:
            raise InputError(src, key, "must be [K1, K2], one number, or \"free\"")
        k1, k2 = tables.numbers(v, src, key, 2, gt=0.0)
        return k1, k2
    if tables.as_float(v) is None:
        raise InputError(src, key, f"must be [K1, K2], one number, or \"free\", got {tables.shown(v)}")
    k = tables.number(v, src, key, gt=0.0)
    return k, k


def _free_eps(v: Any, src: str, key: str) -> float | None:
    return None if v == "free" else tables.number(v, src, key, ge=0.0)


def _keep_from(v: Any, src: str, key: str) -> str | None:
    return None if v is False else tables.choice(v, src, key, PRESETS)


_SHARED_CHECKS = {
    "phase_margin_deg": partial(tables.number, gt=0.0, lt=180.0),
    "gain_margin_db": _target, "max_sensitivity_db": _target, "max_peak_db": _target,
    "lead": tables.boolean, "notch": tables.boolean,
    "integral_ratio": partial(tables.number, ge=1.0),
    "lead_max_deg": partial(tables.number, gt=0.0, lt=90.0),
    "n_starts": partial(tables.whole, lo=1, hi=64),
}
"""Keys the [pressure] and [position] tables share, with the same meaning and range."""

_PRESSURE_CHECKS = {
    **_SHARED_CHECKS,
    "predictor": partial(tables.choice, options=PREDICTORS),
    "K": _msp_gain,
    "eps_rad_s": _free_eps,
    "tau_n_s": partial(tables.number, gt=0.0),
    "K_bounds": partial(tables.bounds_pair, gt=0.0),
    "eps_bounds_rad_s": partial(tables.bounds_pair, gt=0.0),
}
_POSITION_CHECKS = {
    **_SHARED_CHECKS,
    "objective": partial(tables.choice, options=OBJECTIVES),
    "keep_from": _keep_from,
}


def _pressure(table: Any, base: PressureTargets, src: str) -> PressureTargets:
    out = tables.build(PressureTargets, table, src, "pressure", base, _PRESSURE_CHECKS)
    if out.predictor != "msp":
        for key in ("K", "eps_rad_s", "K_bounds", "eps_bounds_rad_s"):
            if key in table:
                raise InputError(src, f"pressure.{key}",
                                 f"only applies to predictor = \"msp\" (predictor is {out.predictor!r})")
    if out.predictor == "none" and "tau_n_s" in table:
        raise InputError(src, "pressure.tau_n_s", "needs a predictor (predictor is \"none\")")
    return out


def _position(table: Any, base: PositionTargets, src: str) -> PositionTargets:
    return tables.build(PositionTargets, table, src, "position", base, _POSITION_CHECKS)


def _robust(table: Any, src: str) -> RobustSpec:
    """The [robust] table: ``tolerances`` (a path, relative to the spec file, or inline tables) and ``corners``."""
    table = tables.table(table, src, "robust")
    tables.check_keys(table, {"tolerances", "corners"}, src, "robust")
    if "tolerances" not in table:
        raise InputError(src, "robust.tolerances", "is missing (a tolerance file or inline tables)")
    tol = table["tolerances"]
    path, inline = None, ()
    if isinstance(tol, str) and tol.strip():
        base = Path(src).parent if Path(src).suffix else Path(".")
        path = str(base / tol) if not Path(tol).is_absolute() else tol
    elif isinstance(tol, dict) and tol:
        for name, sub in tol.items():
            if not isinstance(sub, dict):
                raise InputError(src, f"robust.tolerances.{name}", "must be a table (rel or abs, or [fit] sigmas)")
        inline = tuple((name, tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in sub.items()))
                       for name, sub in tol.items())
    else:
        raise InputError(src, "robust.tolerances",
                         f"must be a file path or a table of tolerances, got {tables.shown(tol)}")
    corners = table.get("corners", "all")
    if corners != "all":
        if isinstance(corners, str):
            raise InputError(src, "robust.corners", f"must be \"all\" or a whole number in 1..32, got {corners!r}")
        corners = tables.whole(corners, src, "robust.corners", 1, 32)
    return RobustSpec(path, inline, corners)


def _payload(table: Any, src: str) -> PayloadSpec:
    """The [plant] table: ``payload_kg`` (required), ``max_sensitivity_db``, ``mass_estimate``."""
    table = tables.table(table, src, "plant")
    tables.check_keys(table, {"payload_kg", "max_sensitivity_db", "mass_estimate"}, src, "plant")
    if "payload_kg" not in table:
        raise InputError(src, "plant.payload_kg", "is missing ([low, high]: the mass added to the plant's moving "
                         "mass, kg)")
    v = table["payload_kg"]
    if not isinstance(v, list) or len(v) != 2:
        raise InputError(src, "plant.payload_kg", f"must be [low, high] in kg, got {tables.shown(v)}")
    lo, hi = tables.numbers(v, src, "plant.payload_kg", 2, limit=1.0e4)
    if not lo < hi:
        raise InputError(src, "plant.payload_kg", f"low must be below high, got [{lo:g}, {hi:g}]")
    ms = tables.take(table, "max_sensitivity_db", src, "plant", _target, PAYLOAD_MAX_SENSITIVITY_DB)
    est = tables.take(table, "mass_estimate", src, "plant", tables.boolean, False)
    return PayloadSpec((lo, hi), ms, est)


def spec_from_dict(data: dict[str, Any], source: str = "tuning spec", warn: bool = True) -> TuneSpec:
    """Build a :class:`TuneSpec` from the TOML layout of the module docstring.

    Parameters
    ----------
    data : dict
        The parsed file.
    source : str
        File named in messages.
    warn : bool
        Issue a :class:`~pneuid.plausibility.PlausibilityWarning` per borderline predictor setting.

    Raises
    ------
    InputError
        One line naming the file, the key and the problem.
    """
    src = str(source)
    tables.document(data, src)
    tables.check_keys(data, _TOP_KEYS, src, "")
    accept = plausibility.parse_accept(data.get(plausibility.ACCEPT_TABLE), src, plausibility.SPEC_KEYS)
    spec = preset(tables.take(data, "preset", src, "", tables.choice, DEFAULT_PRESET, options=PRESETS))
    if "name" in data:
        spec = replace(spec, name=tables.take(data, "name", src, "", tables.string, non_empty=True))
    if "n_starts" in data:
        spec = replace(spec, n_starts=tables.take(data, "n_starts", src, "", tables.whole, lo=1, hi=64))
    if "pressure" in data:
        spec = replace(spec, pressure=_pressure(data["pressure"], spec.pressure, src))
        plausibility.report(plausibility.spec_findings(spec.pressure, data["pressure"]), src, accept, warn=warn)
    if "position" in data:
        spec = replace(spec, position=_position(data["position"], spec.position, src))
    if "robust" in data:
        spec = replace(spec, robust=_robust(data["robust"], src))
    if "plant" in data:
        spec = replace(spec, payload=_payload(data["plant"], src))
        if spec.position.keep_from is not None:
            raise InputError(src, "plant.payload_kg", f"needs a tuned position loop (position.keep_from is "
                             f"{spec.position.keep_from!r})")
    keep = spec.position.keep_from
    if keep is not None:
        if keep == spec.preset:
            raise InputError(src, "position.keep_from", f"cannot keep the position gains of its own preset {keep!r}")
        if preset(keep).position.keep_from is not None:
            raise InputError(src, "position.keep_from", f"preset {keep!r} does not tune its own position loop")
    return spec


def load_spec(path: str | Path | None = None, preset_name: str | None = None) -> TuneSpec:
    """Read a spec file (or none: the preset); ``preset_name`` overrides the file's ``preset``.

    Raises
    ------
    InputError
        One line naming the file, the key and the problem.
    """
    if path is None:
        return preset(tables.choice(preset_name or DEFAULT_PRESET, "--preset", None, PRESETS))
    data = read_toml(path)
    if preset_name is not None:
        data = dict(data, preset=tables.choice(preset_name, "--preset", None, PRESETS))
    return spec_from_dict(data, str(path))
