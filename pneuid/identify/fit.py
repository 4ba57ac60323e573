"""``fit_valve``: the valve polynomial NL, cracking and saturation voltages, delay and lag from logs.

The fit (docs/design.md §5.4):

1. **Checks.** Every run is a :class:`pneuid.data.Run` (the file contract is checked by
   :func:`pneuid.data.load_run`); every valve's command must vary.
2. **Equation-error first guess** (:mod:`pneuid.identify.equation_error`): ṁ from a smoothed
   dP/dt and the known volume, non-negative linear least squares, delay and voltages by grid search.
3. **Excitation checks**: each valve must be seen open, at command levels across its range and
   (for a pressure-dependent map) at several pressures; else :class:`IdentifiabilityError` names
   the valve and what is missing.
4. **Output-error refinement** (:mod:`pneuid.identify.chamber`): the chamber pressures are
   simulated through (5) over the logged commands (and the measured position for a free piston),
   each chamber from its own initial pressure (a nuisance parameter, started at the measured
   value); the increments δ, cracking and saturation voltages, the delay τ and the lag T are
   fitted together by IPOPT with the exact Jacobian (forward sensitivities, compiled) and a
   Gauss–Newton Hessian JᵀJ. All variables are scaled to O(1). The delay is real-valued
   (interpolated command); its integer part is profiled: when τ ends on the edge of its sample
   window the window moves and the problem is solved again, warm-started.
5. **Uncertainty**: standard errors from the Jacobian at the optimum, σ̂²(JᵀJ)⁻¹, a batch-means
   sandwich estimate that accounts for correlated residuals (model mismatch) and σ̂²τ_int(JᵀJ)⁻¹ with
   the residuals' integrated autocorrelation time τ_int (docs/design.md §5.6); the largest
   is reported. Parameters that end on a bound are flagged and get no standard error.
6. **Quality**: NRMSE of the simulated pressure per run and chamber, and on held-out runs.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid.config import VALVE_NAMES
from pneuid.errors import IdentifiabilityError, InputError
from pneuid.identify import basis
from pneuid.identify.chamber import Segment, kernel, segments_from_run, simulate_segment
from pneuid.identify.equation_error import EquationErrorResult, delayed, equation_error
from pneuid.identify.oe import FitProgress, OutputErrorProblem, profile_delay, stderr_progress, uncertainty
from pneuid.identify.params import Parameters
from pneuid.identify.report import fit_summary, report_text
from pneuid.identify.valve_model import U_MAX_V, ValveMap, ValveModel

__all__ = ["FitProgress", "FitSetup", "ValveFit", "fit_valve", "prepare_fit", "start_index"]


# --------------------------------------------------------------------------------------------------
# the result
# --------------------------------------------------------------------------------------------------
@dataclass
class ValveFit:
    """Result of :func:`fit_valve`.

    Attributes
    ----------
    model : ValveModel
        The identified NL, NL⁻¹, delay and lag (carries the fit summary in ``model.fit``).
    params : Parameters
        All parameters with values, bounds, ``vary`` and standard errors.
    nrmse : dict
        NRMSE of the simulated pressure per fitted run: ``{run: {"p1": .., "p2": .., "all": ..}}``;
        NRMSE = RMS(P_sim − P_meas)/(max P_meas − min P_meas).
    validation : dict
        The same for the held-out runs.
    rms_Pa : dict
        RMS pressure residual [Pa] per run and chamber (fitted and held-out).
    warnings : list of str
    stats : dict
        Solver statistics (iterations, windows, time, status, first guess).
    covariance : pandas.DataFrame
        Covariance of the free parameters that are not on a bound (reported one).
    segments, validation_segments : list of Segment
        The chamber segments fitted and held out.
    runs : list of Run
        The fitted runs, then the held-out ones (named as ``stats["runs"]``, ``stats["validation_runs"]``).
    """

    model: ValveModel
    params: Parameters
    nrmse: dict[str, dict[str, float]]
    validation: dict[str, dict[str, float]]
    rms_Pa: dict[str, dict[str, float]]
    warnings: list[str]
    stats: dict[str, Any]
    covariance: pd.DataFrame
    segments: list[Segment] = field(repr=False, default_factory=list)
    validation_segments: list[Segment] = field(repr=False, default_factory=list)
    runs: list[Any] = field(repr=False, default_factory=list)
    adequacy: Any = None
    """:class:`pneuid.identify.adequacy.Adequacy`: residual analysis and the verdict (docs/design.md §5.6)."""

    @property
    def adequate(self) -> bool:
        """The adequacy verdict (True when no check failed)."""
        return bool(self.adequacy is None or self.adequacy.adequate)

    @property
    def delay_s(self) -> float:
        """Effective delay τ + T [s]."""
        return self.model.delay_s

    def stderr(self, name: str) -> float:
        """Standard error of a parameter or of ``"delay_total"`` (τ + T) [its unit]."""
        if name == "delay_total":
            return self.stats.get("delay_total_stderr_s", math.nan)
        e = self.params[name].stderr
        return math.nan if e is None else float(e)

    def coefficient_stderr(self, valve: int) -> np.ndarray:
        """Standard errors of the Bernstein coefficients a_ik of one valve (d+1, m+1) [kg/s]."""
        d, m = self.model.degree
        cov = self.covariance
        out = np.zeros((d + 1, m + 1))
        for i in range(1, d + 1):
            for k in range(m + 1):
                # a_ik = Σ_{j≤i} δ_jk: its variance is the sum of the covariance block.
                sel = [f"{VALVE_NAMES[valve]}.d{j}{k}" for j in range(1, i + 1)]
                sel = [s for s in sel if s in cov.index]
                out[i, k] = math.sqrt(max(float(cov.loc[sel, sel].to_numpy().sum()), 0.0)) if sel else 0.0
        return out

    def to_frame(self) -> pd.DataFrame:
        """The parameter table (value, stderr, bounds, vary, unit, at_bound, doc)."""
        return self.params.to_frame()

    def simulate(self, run: Any, name: str | None = None) -> pd.DataFrame:
        """Measured and simulated pressures of a run: columns time_s, p1_Pa, p1_sim_Pa, p2_Pa, p2_sim_Pa.

        The simulation starts once the delayed commands are logged (NaN before), from the fitted
        initial pressure for a run of the fit (matched by ``name``, default the file stem) and
        from the smoothed measurement otherwise.
        """
        segs = segments_from_run(run, 0, name or _run_name(run, 0))
        out: dict[str, np.ndarray] = {"time_s": run.data["time_s"].to_numpy()}
        for s in segs:
            ts = self._trimmed(s)
            sim = np.full(s.n, np.nan)
            sim[ts.start:] = simulate_segment(self.model, ts, self._fitted_p0(ts))
            out[f"p{s.chamber}_Pa"] = s.p_meas
            out[f"p{s.chamber}_sim_Pa"] = sim
        return pd.DataFrame(out)

    def _trimmed(self, seg: Segment) -> Segment:
        for s in self.segments + self.validation_segments:
            if s.run_name == seg.run_name and s.chamber == seg.chamber and s.n + s.start == seg.n:
                return seg.trim(s.start)
        return seg.trim(start_index(self.model, seg.dt))

    def _fitted_p0(self, seg: Segment) -> float | None:
        name = f"p0.{seg.run_name}.p{seg.chamber}"
        for s in self.segments:
            if s.run_name == seg.run_name and s.chamber == seg.chamber and s.n == seg.n and name in self.params:
                return self.params[name].value
        return None

    def save(self, path: str | Path) -> Path:
        """Write the valve model with the fit summary as JSON, atomically (never over a run it was fitted to)."""
        from pneuid.io import check_outputs

        check_outputs(self._input_files(), [path])
        return self.model.save(path)

    def report(self) -> str:
        """The fit report: data, solver, delay, per-valve parameters and coefficients ± stderr, NRMSE, warnings."""
        return report_text(self)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: the valve model (as its file holds it), NRMSE per run, RMS residuals, warnings, stats."""
        from pneuid.io import to_plain

        cov = self.covariance
        sd = np.sqrt(np.maximum(np.diag(cov.to_numpy()), 1e-300))
        corr = cov.to_numpy() / np.outer(sd, sd)
        keep = [k for k, n in enumerate(cov.index) if not str(n).startswith("p0.")]
        names = [str(cov.index[k]) for k in keep]
        return to_plain({"format": "pneuid.valve_fit", "model": self.model.to_dict(), "nrmse": self.nrmse,
                         "validation": self.validation, "rms_Pa": self.rms_Pa, "warnings": self.warnings,
                         "stats": self.stats, "adequate": self.adequate,
                         "adequacy": self.adequacy.to_dict() if self.adequacy is not None else None,
                         "correlation": {"names": names, "matrix": corr[np.ix_(keep, keep)].tolist()}})

    def plot(self, out_dir: str | Path) -> dict[str, Path]:
        """The fitted flow map (``flow_map.png``), the residual analysis (``residuals.png``) and, per run
        it carries, measured against simulated pressure (``pressure_<run>.png``), by :mod:`pneuid.identify.plots`."""
        from pneuid.identify.plots import plot_flow_map, plot_pressures, residuals_plot_path

        names = list(self.stats.get("runs", [])) + list(self.stats.get("validation_runs", []))
        out = {"flow_map": plot_flow_map(self.model, out_dir)}
        if self.adequacy is not None:
            from pneuid.identify.adequacy import plot_residual_tests

            out["residuals"] = plot_residual_tests(self.adequacy.tests, residuals_plot_path(out_dir), "valve fit")
        for name, path in zip(names, plot_pressures(self, self.runs, names[: len(self.runs)], out_dir)):
            out[f"pressure_{name}"] = path
        return out

    def _input_files(self) -> list[Path]:
        files: list[Path] = []
        for r in self.runs:
            csv = getattr(r, "path", None)
            if csv is not None:
                files += [Path(csv), Path(csv).with_suffix(".toml")]
        return files


# --------------------------------------------------------------------------------------------------
# adequacy
# --------------------------------------------------------------------------------------------------
def _adequacy(fit: ValveFit, residuals: Sequence[np.ndarray], kept: Sequence[str]) -> Any:
    """Residual analysis of each chamber's pressure against its two valve commands, and the verdict."""
    from pneuid.identify.adequacy import assess, residual_test

    tests = []
    for c in (1, 2):
        pieces = [(r, np.c_[s.u_in, s.u_out]) for r, s in zip(residuals, fit.segments) if s.chamber == c]
        if pieces:
            # 10 ms at the sample rate (the valve delay and lag): lags where unmodelled valve dynamics show.
            lag = int(max(20, round(0.02 / fit.segments[0].dt)))
            tests.append(residual_test(f"p{c}", pieces, (f"{VALVE_NAMES[2 * c - 2]}", f"{VALVE_NAMES[2 * c - 1]}"), lag))
    bounds = []
    for p in fit.params:
        side = p.at_bound(1e-5)
        # A cracking voltage or a delay on its bound, or the lag at its top, is the model pressed to an edge;
        # a saturation voltage at 10 V (never saturated) or a monotonicity bound of an increment is not.
        if side and (p.name.endswith(".u_crack") or p.name == "delay" or (p.name == "lag" and side == "max")):
            bounds.append(f"{p.name} = {p.value:.4g} {p.unit} [at {side}]".replace("  ", " "))
    cov = fit.covariance
    names = [n for n in cov.index if not str(n).startswith("p0.")]
    sd = np.sqrt(np.maximum(np.diag(cov.loc[names, names].to_numpy()), 1e-300))
    corr = pd.DataFrame(cov.loc[names, names].to_numpy() / np.outer(sd, sd), index=names, columns=names)
    fitted = {k: {"p1": v["p1"], "p2": v["p2"]} for k, v in fit.nrmse.items()}
    held = {k: {"p1": v["p1"], "p2": v["p2"]} for k, v in fit.validation.items()}
    # Per chamber: the parameters that chamber's residual informs (its valves, delay, lag, initial pressures).
    per_chamber = max(sum(1 for n in kept if n.startswith(f"u{c}_") or n in ("delay", "lag")
                          or (n.startswith("p0.") and n.endswith(f".p{c}"))) for c in (1, 2))
    return assess(tests, fitted, held, ("p1", "p2"), at_bound=bounds, n_params=per_chamber, correlation=corr,
                  kind="valve")


# --------------------------------------------------------------------------------------------------
# fit
# --------------------------------------------------------------------------------------------------
def start_index(model: ValveModel, dt: float) -> int:
    """First sample a simulation can start at: its delayed command and lag state are logged."""
    return int(math.ceil((model.transport_delay_s + 5.0 * model.lag_s + 1e-3) / dt)) + 1


def _run_name(run: Any, i: int) -> str:
    path = getattr(run, "path", None)
    return Path(path).stem if path is not None else f"run{i + 1}"


def _as_runs(runs: Any) -> list[Any]:
    from pneuid.data import load_run

    if runs is None:
        return []
    if isinstance(runs, (str, Path)) or hasattr(runs, "data"):
        runs = [runs]
    out = []
    for r in runs:
        out.append(load_run(r) if isinstance(r, (str, Path)) else r)
    return out


def _unique_names(runs: Sequence[Any], offset: int = 0) -> list[str]:
    names: list[str] = []
    for i, r in enumerate(runs):
        base = _run_name(r, i + offset)
        name, k = base, 2
        while name in names:
            name, k = f"{base}#{k}", k + 1
        names.append(name)
    return names


def _check_runs(runs: Sequence[Any], names: Sequence[str], min_samples: int) -> list[str]:
    warnings = []
    for r, name in zip(runs, names):
        if r.n_samples < min_samples:
            raise InputError(name, "data rows", f"{r.n_samples} samples; a valve fit needs at least {min_samples}")
    ps = [float(r.meta.p_supply_Pa) for r in runs]
    if max(ps) > 1.01 * min(ps):
        warnings.append(f"runs have different supply pressures ({min(ps):.0f}–{max(ps):.0f} Pa): the valve map is "
                        "a function of command and chamber pressure only, valid at one supply pressure")
    return warnings


LABEL_WINDOW_S = 0.02
"""Horizon [s] over which a chamber's pressure change after a valve opens is taken (the valve delay and
lag, about 10 ms, plus as much again)."""
LABEL_OPEN_V, LABEL_CLOSED_V = 3.0, 1.0
"""A valve counts as open above, and as closed below, these commands [V] (cracking is near 1.5 V)."""
LABEL_RATIO = 1.5
"""The other chamber's pressure answering a chamber's valves this many times more than its own means
the labels are swapped (the bundled bench logs have a ratio of about 0.4 between the two the right way)."""


def _label_response(r: Any) -> dict[tuple[int, int], float] | None:
    """How chamber q's pressure answers chamber c's valves in run ``r``: {(c, q): fill − vent response [Pa]}.

    The response is the mean pressure change over :data:`LABEL_WINDOW_S` after a sample where the supply
    valve is open and the exhaust valve closed, less the same with the exhaust open and the supply closed.
    ``None`` when a chamber's valves are not opened alone often enough to tell.
    """
    d = r.data
    t = d["time_s"].to_numpy()
    dt = float(np.median(np.diff(t)))
    lag = max(1, int(round(LABEL_WINDOW_S / dt)))
    if len(t) <= 10 * lag:
        return None
    p = {1: d["p1_Pa"].to_numpy(), 2: d["p2_Pa"].to_numpy()}
    out: dict[tuple[int, int], float] = {}
    for c in (1, 2):
        ui, uo = d[f"u{c}_in_V"].to_numpy()[:-lag], d[f"u{c}_out_V"].to_numpy()[:-lag]
        fill = (ui > LABEL_OPEN_V) & (uo < LABEL_CLOSED_V)
        vent = (uo > LABEL_OPEN_V) & (ui < LABEL_CLOSED_V)
        if fill.sum() < 20 or vent.sum() < 20:
            return None
        for q in (1, 2):
            dp = p[q][lag:] - p[q][:-lag]
            out[c, q] = float(dp[fill].mean() - dp[vent].mean())
    return out


def _check_labels(runs: Sequence[Any], names: Sequence[str]) -> None:
    """Refuse a run whose chamber-pressure or valve labels are swapped, before the long fit.

    The supply valve of chamber c fills chamber c: opening ``uc_in`` raises ``pc_Pa``. If the other
    chamber's pressure answers instead, p1/p2 are swapped; if the chamber's own pressure falls when its
    supply valve opens, uc_in/uc_out are swapped.
    """
    for r, name in zip(runs, names):
        s = _label_response(r)
        if s is None:
            continue
        own, cross = s[1, 1] + s[2, 2], s[1, 2] + s[2, 1]
        if cross > 0 and cross > LABEL_RATIO * abs(own):
            raise InputError(getattr(r, "path", None) or name, "columns p1_Pa, p2_Pa", (
                f"look swapped: opening u1_in moves p2_Pa by {s[1, 2] / 1e3:+.1f} kPa and p1_Pa by "
                f"{s[1, 1] / 1e3:+.1f} kPa, opening u2_in moves p1_Pa by {s[2, 1] / 1e3:+.1f} kPa and p2_Pa by "
                f"{s[2, 2] / 1e3:+.1f} kPa (fill minus vent, {LABEL_WINDOW_S * 1e3:.0f} ms after); the supply valve "
                "of a chamber fills that chamber"))
        for c in (1, 2):
            o = 3 - c
            if s[c, c] < 0 and abs(s[c, c]) > LABEL_RATIO * abs(s[c, o]):
                raise InputError(getattr(r, "path", None) or name, f"columns u{c}_in_V, u{c}_out_V", (
                    f"look swapped: opening u{c}_in (with u{c}_out closed) lowers p{c}_Pa "
                    f"({s[c, c] / 1e3:+.1f} kPa, fill minus vent, {LABEL_WINDOW_S * 1e3:.0f} ms after); "
                    "a supply valve fills its chamber"))


def _same_run(a: Any, b: Any) -> str | None:
    """Why run ``b`` is run ``a`` (the same file, a link to it, or the same samples), or ``None``."""
    pa_, pb_ = getattr(a, "path", None), getattr(b, "path", None)
    if pa_ is not None and pb_ is not None:
        try:
            if os.path.samefile(pa_, pb_):
                return "the same file"
        except OSError:
            pass
    da, db = a.data, b.data
    if da.shape == db.shape and list(da.columns) == list(db.columns) and np.array_equal(da.to_numpy(), db.to_numpy()):
        return "the same samples"
    return None


def _check_held_out(runs: Sequence[Any], validate: Sequence[Any]) -> None:
    """Refuse a validation run that is also a training run: its NRMSE would be reported as held out."""
    for j, v in enumerate(validate):
        for i, r in enumerate(runs):
            why = _same_run(r, v)
            if why is not None:
                raise InputError(getattr(v, "path", None) or _run_name(v, j), None, (
                    f"given for validation but it is {why} as training run {_run_name(r, i)}: not held out "
                    "(validate on a run the fit does not see)"))


def _check_fix_names(fix: Mapping[str, float], degree: tuple[int, int]) -> None:
    """Reject an unknown parameter name in ``fix`` before any work is done."""
    d, m = degree
    known = {"delay", "lag"}
    for v in VALVE_NAMES:
        known |= {f"{v}.u_crack", f"{v}.u_sat"} | {f"{v}.d{i}{k}" for i in range(1, d + 1) for k in range(m + 1)}
    for name, value in fix.items():
        if name not in known and not name.startswith("p0."):
            raise InputError("fix", name, "unknown parameter (known: delay, lag, <valve>.u_crack, <valve>.u_sat, "
                             f"<valve>.d<i><k> with i = 1..{d}, k = 0..{m}; valves {', '.join(VALVE_NAMES)})")
        if not math.isfinite(float(value)):
            raise InputError("fix", name, f"must be a finite number, got {value!r}")


def _command_checks(segs: Sequence[Segment]) -> list[float]:
    """Each valve's command must vary; returns the largest command of each valve [V]."""
    tops = []
    for j, name in enumerate(VALVE_NAMES):
        c = j // 2 + 1
        u = np.concatenate([s.u_in if j % 2 == 0 else s.u_out for s in segs if s.chamber == c])
        lo, hi = float(u.min()), float(u.max())
        if hi - lo < 0.5:
            raise IdentifiabilityError(
                f"valve {name}: its command never varies (stays within {lo:.2f}–{hi:.2f} V in every run); "
                "the data must drive it across its range (e.g. steps or ramps from 0 to 10 V)")
        tops.append(hi)
    return tops


def _pressure_ranges(segs: Sequence[Segment]) -> list[tuple[float, float]]:
    """Logged chamber-pressure range of each valve (0.1–99.9 percentile of its chamber, at least 10 kPa)."""
    out = []
    for c in (1, 2):
        p = np.concatenate([s.p_meas for s in segs if s.chamber == c])
        lo, hi = float(np.percentile(p, 0.1)), float(np.percentile(p, 99.9))
        if hi - lo < 1.0e4:
            mid = 0.5 * (lo + hi)
            lo, hi = mid - 5.0e3, mid + 5.0e3
        out += [(lo, hi), (lo, hi)]
    return out


def _variable_ranges(segs: Sequence[Segment], variable: str, p_ranges: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Range of each valve's pressure variable: the pressure range, or [0, σ_max] for ``sqrt_ratio``.

    σ_max is the 99.9 percentile of σ = √(1 − P_down/P_up) over the valve's chamber samples
    (each run with its own supply and ambient pressure); the simulated pressure beyond the range
    sees the map at its edge.
    """
    if variable == "pressure":
        return [tuple(r) for r in p_ranges]  # type: ignore[misc]
    out = []
    for j in range(4):
        c, supply = j // 2 + 1, j % 2 == 0
        sig = []
        for s in segs:
            if s.chamber != c:
                continue
            x = 1.0 - (s.p_meas / s.p_supply_Pa if supply else s.p_ambient_Pa / np.maximum(s.p_meas, 1.0))
            sig.append(basis.soft_sqrt(x))
        hi = float(np.percentile(np.concatenate(sig), 99.9))
        out.append((0.0, max(hi, 0.05)))
    return out


def _excitation_checks(segs: Sequence[Segment], ee: EquationErrorResult, degree: tuple[int, int],
                       min_open_fraction: float, min_pressure_span_Pa: float) -> list[str]:
    """Raise IdentifiabilityError naming the valve and what is missing; return soft warnings."""
    d, m = degree
    warnings = []
    for j, name in enumerate(VALVE_NAMES):
        c = j // 2 + 1
        supply = j % 2 == 0
        uc, us = ee.cracks[j], ee.sats[j]
        us_eff = min(us, U_MAX_V)
        ucmd, pp = [], []
        n_total = 0
        for s in segs:
            if s.chamber != c:
                continue
            k = np.arange(s.n)
            u = delayed(s.u_in if supply else s.u_out, k, ee.delay_s / s.dt)
            span = s.p_supply_Pa - s.p_ambient_Pa
            drop = (s.p_supply_Pa - s.p_meas) if supply else (s.p_meas - s.p_ambient_Pa)
            sel = (u > uc + 0.02 * (us_eff - uc)) & (drop > 0.02 * span)
            ucmd.append(u[sel])
            pp.append(s.p_meas[sel])
            n_total += s.n
        u = np.concatenate(ucmd)
        p = np.concatenate(pp)
        need = max(50, int(min_open_fraction * n_total))
        if u.size < need:
            raise IdentifiabilityError(
                f"valve {name}: open (command above its cracking voltage ≈{uc:.2f} V, with a pressure difference "
                f"across it) in only {u.size} of {n_total} samples; needs at least {need}: drive it open longer")
        if float(np.sum(ee.deltas[j])) <= 0.0:
            raise IdentifiabilityError(
                f"valve {name}: no flow through it is seen (the chamber pressure does not respond to its command)")
        bands = np.linspace(uc, us_eff, 2 * d + 1)
        counts = np.histogram(np.clip(u, uc, us_eff), bands)[0]
        occupied = int(np.sum(counts >= max(10, 0.002 * u.size)))
        if occupied < d + 1:
            raise IdentifiabilityError(
                f"valve {name}: while open its command only covers {np.percentile(u, 1):.2f}–{np.percentile(u, 99):.2f} V "
                f"({occupied} of {2 * d} bands between cracking ≈{uc:.2f} V and saturation ≈{us_eff:.2f} V); a degree-{d} "
                f"map in the command needs command levels across that range (at least {d + 1} bands)")
        if m >= 1:
            # The central 80 % of the pressures seen with the valve open: a start-up transient
            # through other pressures does not make a pressure dependence identifiable.
            p10, p90 = (float(x) for x in np.percentile(p, [10, 90]))
            need_p = min_pressure_span_Pa * m
            if p90 - p10 < need_p:
                raise IdentifiabilityError(
                    f"valve {name}: while it is open the chamber pressure only spans {(p90 - p10) / 1e3:.1f} kPa "
                    f"({p10 / 1e3:.0f}–{p90 / 1e3:.0f} kPa, 10–90 %); a degree-{m} pressure dependence needs at "
                    f"least {need_p / 1e3:.0f} kPa: excite it at other pressures or lower the pressure degree")
        if occupied < 2 * d - 1:
            warnings.append(f"valve {name}: commands while open leave {2 * d - occupied} of {2 * d} bands between "
                            f"{uc:.2f} and {us_eff:.2f} V nearly empty; the map is interpolated there")
    return warnings


def _initial_parameters(ee: EquationErrorResult, degree: tuple[int, int], segs: Sequence[Segment], lag: bool,
                        lag0_s: float, max_delay_s: float, crack_bounds: tuple[float, float],
                        sat_bounds: tuple[float, float], fit_initial: bool) -> Parameters:
    d, m = degree
    params = Parameters()
    qref = max(ee.max_flow, 1e-9)
    for j, name in enumerate(VALVE_NAMES):
        dl = np.asarray(ee.deltas[j]).reshape(d, m + 1)
        for i in range(d):
            for k in range(m + 1):
                params.add(f"{name}.d{i + 1}{k}", float(dl[i, k]), 0.0, math.inf, True, "kg/s", qref / d,
                           f"increment δ_{i + 1}{k} of the Bernstein coefficients of {name} (a_ik = Σ_j≤i δ_jk)")
        params.add(f"{name}.u_crack", ee.cracks[j], crack_bounds[0], crack_bounds[1], True, "V", 1.0,
                   f"cracking voltage of {name}: no flow at or below it")
        params.add(f"{name}.u_sat", ee.sats[j], sat_bounds[0], sat_bounds[1], True, "V", 1.0,
                   f"saturation voltage of {name}: the flow no longer grows above it")
    tau0 = max(ee.delay_s - (lag0_s if lag else 0.0), 0.0)
    params.add("delay", tau0, 0.0, max_delay_s, True, "s", 1e-3, "transport delay τ of the valves (command to opening)")
    params.add("lag", lag0_s if lag else 0.0, 1e-5 if lag else 0.0, 0.05, lag, "s", 1e-3,
               "first-order lag T of the valve opening after the delay")
    for s in segs:
        p0 = s.initial_pressure()
        width = max(2.0e3, 20.0 * s.noise_std())
        params.add(f"p0.{s.run_name}.p{s.chamber}", p0, p0 - width, p0 + width, fit_initial, "Pa", 1e3,
                   f"initial pressure of chamber {s.chamber} in run {s.run_name} (nuisance)")
    return params


def _nrmse(segs: Sequence[Segment], sims: Sequence[np.ndarray]) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    out: dict[str, dict[str, float]] = {}
    rms: dict[str, dict[str, float]] = {}
    acc: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for s, sim in zip(segs, sims):
        e = sim - s.p_meas
        rng = float(np.ptp(s.p_meas)) or 1.0
        out.setdefault(s.run_name, {})[f"p{s.chamber}"] = float(np.sqrt(np.mean(e**2)) / rng)
        rms.setdefault(s.run_name, {})[f"p{s.chamber}"] = float(np.sqrt(np.mean(e**2)))
        acc.setdefault(s.run_name, []).append((e, s.p_meas))
    for name, parts in acc.items():
        e = np.concatenate([a for a, _ in parts])
        rng = float(np.mean([np.ptp(p) for _, p in parts])) or 1.0
        out[name]["all"] = float(np.sqrt(np.mean(e**2)) / rng)
        rms[name]["all"] = float(np.sqrt(np.mean(e**2)))
    return out, rms


def _to_model(params: Parameters, degree: tuple[int, int], p_ranges: Sequence[tuple[float, float]],
              x_ranges: Sequence[tuple[float, float]], variable: str, segs: Sequence[Segment], park: str,
              park_margin_V: float) -> ValveModel:
    d, m = degree
    s0 = segs[0]
    maps = []
    for j, name in enumerate(VALVE_NAMES):
        dl = np.array([params[f"{name}.d{i}{k}"].value for i in range(1, d + 1) for k in range(m + 1)])
        a = basis.increments_to_coefficients(np.maximum(dl, 0.0), d, m)
        maps.append(ValveMap(name, params[f"{name}.u_crack"].value, params[f"{name}.u_sat"].value,
                             p_ranges[j][0], p_ranges[j][1], a, variable, x_ranges[j][0], x_ranges[j][1],
                             s0.p_supply_Pa, s0.p_ambient_Pa))
    return ValveModel(tuple(maps), params["delay"].value, params["lag"].value,  # type: ignore[arg-type]
                      s0.p_supply_Pa, s0.p_ambient_Pa, s0.temperature_K, park, park_margin_V)


@dataclass
class FitSetup:
    """Everything :func:`fit_valve` has prepared before the output-error solve (see :func:`prepare_fit`).

    Attributes
    ----------
    problem : OutputErrorProblem
        The scaled least-squares problem at the first guess (its ``params`` hold the first guess).
    first_guess : EquationErrorResult
    segments : list of Segment
        The chamber segments of the fit, trimmed to where the delayed commands are logged.
    names : list of str
        Run names.
    p_ranges, x_ranges : list of (float, float)
        Logged pressure range and pressure-variable range of each valve.
    warnings : list of str
    degree : (int, int)
    lag : bool
    variable : str
    progress : callable or None
    """

    problem: OutputErrorProblem
    first_guess: EquationErrorResult
    segments: list[Segment]
    names: list[str]
    p_ranges: list[tuple[float, float]]
    x_ranges: list[tuple[float, float]]
    warnings: list[str]
    degree: tuple[int, int]
    lag: bool
    variable: str
    progress: Callable[[FitProgress], None] | None

    @property
    def params(self) -> Parameters:
        """The parameters (first guess until the problem is solved)."""
        return self.problem.params


def prepare_fit(
    runs: Any,
    *,
    degree: tuple[int, int] | int = (3, 3),
    lag: bool = True,
    fix: Mapping[str, float] | None = None,
    max_delay_s: float = 0.05,
    crack_bounds: tuple[float, float] = (0.0, 5.0),
    sat_bounds: tuple[float, float] = (5.5, 10.0),
    fit_initial: bool = True,
    pressure_variable: str = "sqrt_ratio",
    variable_range: Sequence[tuple[float, float]] | tuple[float, float] | None = None,
    min_open_fraction: float = 0.005,
    min_pressure_span_Pa: float = 1.0e4,
    progress: Callable[[FitProgress], None] | bool | None = None,
    compiled: bool = True,
) -> FitSetup:
    """The first stages of :func:`fit_valve`: checks, equation-error first guess, excitation checks, problem.

    Same arguments as :func:`fit_valve` (less the solver's); useful to run another solver on the
    same problem (``benchmarks/bench_fit.py`` does) or to inspect the first guess.
    """
    cb: Callable[[FitProgress], None] | None = stderr_progress if progress is True else (progress or None)  # type: ignore[assignment]
    if isinstance(degree, int):
        degree = (degree, 3)
    d, m = int(degree[0]), int(degree[1])
    if not (1 <= d <= 6 and 1 <= m <= 4):
        raise InputError("degree", None, f"command degree must be 1–6 and pressure degree 1–4, got ({d}, {m})")
    degree = (d, m)
    if not crack_bounds[1] < sat_bounds[0]:
        raise InputError("bounds", None, "the cracking-voltage bounds must lie below the saturation-voltage bounds")
    run_list = _as_runs(runs)
    if not run_list:
        raise InputError("runs", None, "no runs given")
    _check_fix_names(fix or {}, degree)
    names = _unique_names(run_list)
    min_samples = 100
    warnings = _check_runs(run_list, names, min_samples)
    _check_labels(run_list, names)
    segs = [s for i, (r, nm) in enumerate(zip(run_list, names)) for s in segments_from_run(r, i, nm)]
    tops = _command_checks(segs)
    if pressure_variable not in basis.VARIABLES:
        raise InputError("pressure_variable", None, f"must be one of {', '.join(basis.VARIABLES)}, got {pressure_variable!r}")
    p_ranges = _pressure_ranges(segs)
    if variable_range is not None:
        vr = list(variable_range)
        ranges = [vr] * 4 if len(vr) == 2 and np.isscalar(vr[0]) else vr
        if len(ranges) != 4 or any(len(r) != 2 or not r[0] < r[1] for r in ranges):  # type: ignore[arg-type]
            raise InputError("variable_range", None, f"must be (lo, hi) with lo < hi, or 4 such pairs; got {variable_range!r}")
        x_ranges = [(float(r[0]), float(r[1])) for r in ranges]  # type: ignore[index]
    else:
        x_ranges = _variable_ranges(segs, pressure_variable, p_ranges)
    p_ref = float(segs[0].p_supply_Pa)

    # 1. equation-error first guess
    if cb:
        cb(FitProgress("equation-error", message=f"{len(run_list)} run(s), {sum(s.n for s in segs)} chamber samples"))
    caps = [max(crack_bounds[0], t - 0.3) for t in tops]
    ee = equation_error(segs, degree, x_ranges, max_delay_s, crack_bounds, sat_bounds, crack_cap=caps,
                        variable=pressure_variable, p_ref=p_ref)
    warnings += _excitation_checks(segs, ee, degree, min_open_fraction, min_pressure_span_Pa)
    if cb:
        cb(FitProgress("equation-error", delay_s=ee.delay_s, message=(
            f"first guess: delay {ee.delay_s * 1e3:.2f} ms, cracking " + ", ".join(f"{u:.2f}" for u in ee.cracks) + " V")))

    # The simulation of each chamber starts once the delayed commands are logged, from a fitted
    # initial pressure: nothing is assumed about commands before the log.
    full_segs = segs
    segs = []
    for s in full_segs:
        k0 = int(math.ceil((1.5 * ee.delay_s + 5e-3) / s.dt))
        if s.n - k0 < min_samples:
            raise InputError(s.run_name, "data rows", f"only {s.n - k0} samples after the first "
                             f"{k0} (the delay); a valve fit needs at least {min_samples}")
        segs.append(s.trim(k0))

    # 2. parameters
    lag0 = min(2.0e-3, ee.delay_s / 3.0) if ee.delay_s > 0 else 1.0e-3
    params = _initial_parameters(ee, degree, segs, lag, lag0, max_delay_s, crack_bounds, sat_bounds, fit_initial)
    if pressure_variable == "sqrt_ratio" and all(r[0] <= 0.0 for r in x_ranges):
        # No flow without a pressure difference: the coefficients at σ = 0 are zero.
        for name in VALVE_NAMES:
            for i in range(1, d + 1):
                p = params[f"{name}.d{i}0"]
                p.value, p.vary = 0.0, False
    for name, value in (fix or {}).items():
        if name not in params:
            raise InputError("fix", name, f"unknown parameter (known: {', '.join(params.names()[:8])}, …)")
        p = params[name]
        p.value, p.vary = float(value), False
        if name == "lag" and value > 0 and not lag:
            raise InputError("fix", "lag", "a fixed lag needs lag=True")
    if not params["lag"].vary and params["lag"].value <= 0:
        lag = False
    kern = kernel(d, m, lag, pressure_variable, compiled)
    prob = OutputErrorProblem(segs, kern, params, degree, x_ranges, p_ref, cb)

    return FitSetup(prob, ee, segs, names, p_ranges, x_ranges, warnings, degree, lag, pressure_variable, cb)


def fit_valve(
    runs: Any,
    *,
    validate: Any = None,
    degree: tuple[int, int] | int = (3, 3),
    lag: bool = True,
    fix: Mapping[str, float] | None = None,
    max_delay_s: float = 0.05,
    crack_bounds: tuple[float, float] = (0.0, 5.0),
    sat_bounds: tuple[float, float] = (5.5, 10.0),
    fit_initial: bool = True,
    pressure_variable: str = "sqrt_ratio",
    variable_range: Sequence[tuple[float, float]] | tuple[float, float] | None = None,
    park: str = "crack",
    park_margin_V: float = 0.1,
    max_iter: int = 200,
    tol: float = 1e-9,
    max_windows: int = 12,
    min_open_fraction: float = 0.005,
    min_pressure_span_Pa: float = 1.0e4,
    progress: Callable[[FitProgress], None] | bool | None = None,
    compiled: bool = True,
    ipopt_options: Mapping[str, Any] | None = None,
) -> ValveFit:
    """Fit the valve polynomial NL, cracking and saturation voltages, delay and lag to logged runs.

    Parameters
    ----------
    runs : Run, path, or a sequence of them
        Logged runs (:class:`pneuid.data.Run`, or CSV paths read by :func:`pneuid.data.load_run`).
        Each run keeps its own conditions and geometry; a free-piston run (``x_m`` column) uses the
        measured position for V_i(x) and V̇_i.
    validate : Run, path, or a sequence of them, optional
        Held-out runs: simulated with the fitted model (from their measured initial pressure) and
        reported as validation NRMSE; not used in the fit.
    degree : (d, m) or int
        Polynomial degree in the command (1 ≤ d ≤ 6, default 3: cubic) and in the pressure
        variable (1 ≤ m ≤ 4, default 3); an int sets d and keeps m = 3.
    lag : bool
        Fit a first-order valve lag T after the delay τ (default). Without it, the delay absorbs
        the lag. The model reports τ, T and the effective delay τ + T.
    fix : mapping, optional
        Parameters to hold at the given value, e.g. ``{"u1_in.u_sat": 10.0}`` or ``{"lag": 0.002}``.
    max_delay_s : float
        Largest delay considered [s].
    crack_bounds, sat_bounds : (float, float)
        Bounds of the cracking and saturation voltages [V] (they keep u_s > u_c).
    fit_initial : bool
        Fit each chamber's initial pressure (robust to sensor noise and bias on the first sample).
    pressure_variable : str
        ``"sqrt_ratio"`` (default): the ISO 6358 structure, flow = P_up/P_s × polynomial in the
        command and σ = √(1 − P_down/P_up), zero without a pressure difference; ``"pressure"``:
        a plain polynomial in the command and the chamber pressure (see :mod:`pneuid.identify.basis`).
    variable_range : (lo, hi) or 4 of them, optional
        Range of the pressure variable of every (or each) valve's polynomial (σ, or Pa); default:
        from the logged pressures ([0, σ_max], or the 0.1–99.9 percentile pressure range).
    park, park_margin_V
        Where NL⁻¹ parks a closed valve (see :class:`ValveModel`).
    max_iter, tol : int, float
        IPOPT iteration limit and tolerance (per delay window).
    max_windows : int
        Delay windows the profile may visit.
    min_open_fraction, min_pressure_span_Pa : float
        Excitation requirements per valve (fraction of samples open; pressure span per pressure degree).
    progress : callable, True or None
        Called with a :class:`FitProgress` per stage and per IPOPT iteration; ``True`` prints one
        line per iteration to stderr.
    compiled : bool
        Compile the chamber model to native code (cached on disk).
    ipopt_options : mapping, optional
        Extra IPOPT options (they override pneuid's).

    Returns
    -------
    ValveFit

    Raises
    ------
    InputError
        A run breaks the contract or is too short.
    IdentifiabilityError
        The data do not excite a valve enough (the message names the valve and what is missing),
        or parameters cannot be told apart.
    SolverError
        IPOPT fails or the result is not finite.
    """
    from pneuid.data import check_fit_runs  # the data's plausibility before any work (docs/design.md §3.1)
    runs, validate = check_fit_runs(runs, validate, fit="valve")
    t_start = time.perf_counter()
    run_list = _as_runs(runs)
    val_list = _as_runs(validate)
    _check_held_out(run_list, val_list)
    setup = prepare_fit(run_list, degree=degree, lag=lag, fix=fix, max_delay_s=max_delay_s, crack_bounds=crack_bounds,
                        sat_bounds=sat_bounds, fit_initial=fit_initial, pressure_variable=pressure_variable,
                        variable_range=variable_range, min_open_fraction=min_open_fraction,
                        min_pressure_span_Pa=min_pressure_span_Pa, progress=progress, compiled=compiled)
    prob, params, segs, ee = setup.problem, setup.params, setup.segments, setup.first_guess
    warnings, names, degree, lag, cb = setup.warnings, setup.names, setup.degree, setup.lag, setup.progress
    p_ranges, x_ranges = setup.p_ranges, setup.x_ranges
    run_count = len({s.run for s in segs})
    val_names = _unique_names(val_list, run_count)

    # 3. output error, profiling the integer part of the delay; 4. uncertainty
    theta, solver_stats = profile_delay(prob, max_iter, tol, max_windows, ipopt_options)
    unc = uncertainty(prob, theta)
    warnings += unc.warnings
    xi = prob.xi(np.array([p.value for p in params]))
    covariance = pd.DataFrame(unc.covariance, index=unc.names, columns=unc.names)
    var_total = math.nan
    if "delay" in covariance.index and "lag" in covariance.index:
        var_total = float(covariance.loc["delay", "delay"] + covariance.loc["lag", "lag"]
                          + 2 * covariance.loc["delay", "lag"])
    elif "delay" in covariance.index:
        var_total = float(covariance.loc["delay", "delay"])
    for p in params:
        side = p.at_bound(1e-5)
        if side and p.name.endswith((".u_crack", ".u_sat")):
            warnings.append(f"{p.name} ended on its {side} bound ({p.value:g} {p.unit}): widen the bounds or check the data")
        elif side and p.name in ("delay", "lag"):
            warnings.append(f"{p.name} ended on its {side} bound ({p.value:g} s)")

    # 5. quality
    r = prob.residuals(xi)
    sims = [ri + s.p_meas for ri, s in zip(r, segs)]
    nrmse, rms = _nrmse(segs, sims)
    model = _to_model(params, degree, p_ranges, x_ranges, pressure_variable, segs, park, park_margin_V)
    val_segs = [s.trim(start_index(model, s.dt)) for i, (rr, nm) in enumerate(zip(val_list, val_names))
                for s in segments_from_run(rr, run_count + i, nm)]
    validation: dict[str, dict[str, float]] = {}
    if val_segs:
        vs = [simulate_segment(model, s, None, compiled) for s in val_segs]
        validation, vrms = _nrmse(val_segs, vs)
        rms.update(vrms)
    total_iter = sum(s["iterations"] for s in solver_stats)
    stats = {
        "status": solver_stats[-1]["status"] if solver_stats else "?",
        "iterations": total_iter,
        "windows": solver_stats,
        "time_s": time.perf_counter() - t_start,
        "samples": int(sum(s.n for s in segs)),
        "residual_std_Pa": unc.residual_std_Pa,
        "batch_samples": unc.batch_samples,
        "tau_int": unc.tau_int,
        "delay_total_stderr_s": math.sqrt(var_total) if math.isfinite(var_total) else math.nan,
        "first_guess": {"delay_s": ee.delay_s, "u_crack_V": ee.cracks, "u_sat_V": ee.sats},
        "runs": names, "validation_runs": val_names,
        "degree": list(degree), "lag": lag, "pressure_variable": pressure_variable,
    }
    fit = ValveFit(model, params, nrmse, validation, rms, warnings, stats, covariance, segs, val_segs,
                   [*run_list, *val_list])
    fit.adequacy = _adequacy(fit, r, unc.names)
    model = model.with_fit(fit_summary(fit))
    fit.model = model
    if cb:
        cb(FitProgress("done", delay_s=model.transport_delay_s,
                       message=f"{total_iter} IPOPT iterations in {len(solver_stats)} delay window(s), "
                               f"{stats['time_s']:.1f} s"))
    return fit


