"""Reproduce the paper's Tables I–III (cases 1–3) and a fourth, "beyond the paper", configuration.

For each case: tune the cascade with pneuid's tuner (:func:`pneuid.tuning.tune`, the case's
preset), prove it on the nonlinear simulator — the scan of docs/design.md §10.1 (Table III) and the frequency
responses of f̂/f_ref and of the position loop (Tables I and II) — and put pneuid's numbers beside
the paper's. :func:`reproduce_paper` is what the study scripts and ``pneuid demo`` call.

``pneuid tune`` gives ``beyond`` the model feedforward with delay preview; its Table III row keeps
the paper's feedforward (9) so that it stays comparable with cases 1–3, and two more scan rows show
what the feedforward adds: beyond with the model feedforward (the controller as ``tune`` writes it)
and beyond with a feedforward table learned on the simulator (:func:`pneuid.learn.learn`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from pneuid.config import PlantConfig
from pneuid.io import to_plain, write_json, write_text

CASES = ("case1", "case2", "case3", "beyond")

PAPER: dict[str, dict[str, Any]] = {
    "case1": {"pressure_bandwidth_hz": 9.4, "position_gm_db": 7.0, "position_gm_hz": 9.0, "position_pm_deg": 22.0,
              "position_pm_hz": 5.9, "position_bandwidth_hz": 5.3, "max_p1_error_kpa": 7.9, "max_p2_error_kpa": 8.4,
              "max_position_error_um": 507.7},
    "case2": {"pressure_bandwidth_hz": 31.0, "position_gm_db": 17.0, "position_gm_hz": 30.0, "position_pm_deg": 53.0,
              "position_pm_hz": 3.2, "position_bandwidth_hz": 7.7, "max_p1_error_kpa": 6.1, "max_p2_error_kpa": 10.1,
              "max_position_error_um": 417.8},
    "case3": {"pressure_bandwidth_hz": 31.0, "position_gm_db": 9.6, "position_gm_hz": 30.0, "position_pm_deg": 26.0,
              "position_pm_hz": 10.0, "position_bandwidth_hz": 11.0, "max_p1_error_kpa": 6.6, "max_p2_error_kpa": 12.5,
              "max_position_error_um": 135.3},
}
"""Tables I–III of the paper (Table I's bandwidths as quoted in its text)."""

CONFIRM_REL = 0.15
"""A measured bandwidth confirms the design model when within this fraction of it."""

LEARN_ITERATIONS = 10
"""Largest number of learning updates for the learned-feedforward row."""
QUICK_LEARN_ITERATIONS = 5
"""The same in quick mode (learning usually levels off within a few trials anyway)."""
FEEDFORWARD_TARGET_UM = 100.0
"""Issue 13's target for the model feedforward without learning: max position error [µm]."""
LEARNED_TARGET_UM = 25.0
"""Issue 13's target after at most 10 learning iterations: max position error [µm]."""

QUICK_FRF = {"n_lines": 25, "periods": 3, "settle_s": 4.0}
FULL_FRF = {"n_lines": 50, "periods": 5, "settle_s": 5.0}


@dataclass
class CaseResult:
    """One configuration: its tuning, its scan and its measured frequency responses."""

    name: str
    tune: Any
    scan: Any
    frf: Any
    controller_path: Path | None = None

    def row(self) -> dict[str, Any]:
        """pneuid's numbers for this case (design model and nonlinear simulator)."""
        pr, xr = self.tune.pressure.reached, self.tune.position.reached
        bw, mg = self.frf.bandwidths(), self.frf.margins()
        m = self.scan.metrics
        p_err = m["max_pressure_error_Pa"] or [math.nan, math.nan]
        spec = self.tune.spec
        return {
            "case": self.name,
            "structure": spec.structure,
            "tune_status": self.tune.status,
            "K1": spec.predictor[0].K if spec.predictor[0].type == "msp" else None,
            "K2": spec.predictor[1].K if spec.predictor[1].type == "msp" else None,
            "eps_rad_s": spec.predictor[0].eps_rad_s if spec.predictor[0].type == "msp" else None,
            "pressure_pm_deg_model": min(pr["pressure1"]["phase_margin_deg"], pr["pressure2"]["phase_margin_deg"]),
            "pressure_bandwidth_hz_model": pr["bandwidth_90_hz"],
            "pressure_bandwidth_hz_sim": bw.pressure_hz,
            "pressure_peak_db_model": pr.get("peak_db"),
            "position_gm_db_model": xr.get("gain_margin_db"),
            "position_gm_hz_model": xr.get("phase_crossover_hz"),
            "position_pm_deg_model": xr.get("phase_margin_deg"),
            "position_pm_hz_model": xr.get("gain_crossover_hz"),
            "position_bandwidth_hz_model": xr.get("bandwidth_3db_hz"),
            "position_gm_db_sim": mg.gain_margin_db,
            "position_gm_hz_sim": mg.phase_crossover_hz,
            "position_pm_deg_sim": mg.phase_margin_deg,
            "position_pm_hz_sim": mg.gain_crossover_hz,
            "position_bandwidth_hz_sim": bw.position_hz,
            "max_p1_error_kpa": p_err[0] / 1e3,
            "max_p2_error_kpa": p_err[1] / 1e3,
            "max_position_error_um": m["max_position_error_m"] * 1e6,
            "rms_position_error_cv_um": (m["rms_position_error_cv_m"] or math.nan) * 1e6,
            "stable_model": bool(pr.get("stable")) and bool(xr.get("stable")),
        }


@dataclass
class ScanVariant:
    """A case's gains with another feedforward, proven by the scan only (a Table III row).

    Parameters
    ----------
    name : str
        Row name, e.g. ``beyond_model_ff``.
    label : str
        What REPORT.md calls it.
    base : str
        The case whose gains it keeps.
    kind : str
        ``"model"`` (the model feedforward with preview) or ``"learned"`` (plus a learned table).
    scan : ScanResult
        The scan of docs/design.md §10.1 with the same seed as the cases'.
    controller_path : Path
        Its controller file.
    learn : LearnResult, optional
        The learning run that produced the table (``kind == "learned"``).
    preview_s : float, optional
        The model feedforward's preview [s].
    """

    name: str
    label: str
    base: str
    kind: str
    scan: Any
    controller_path: Path
    learn: Any = None
    preview_s: float | None = None

    def row(self) -> dict[str, Any]:
        """The scan numbers, in the columns of :meth:`CaseResult.row` that Table III reads."""
        m = self.scan.metrics
        p_err = m["max_pressure_error_Pa"] or [math.nan, math.nan]
        out: dict[str, Any] = {
            "case": self.name, "label": self.label, "base": self.base, "kind": self.kind,
            "max_p1_error_kpa": p_err[0] / 1e3, "max_p2_error_kpa": p_err[1] / 1e3,
            "max_position_error_um": m["max_position_error_m"] * 1e6,
            "rms_position_error_cv_um": (m["rms_position_error_cv_m"] or math.nan) * 1e6,
            "preview_ms": None if self.preview_s is None else self.preview_s * 1e3,
            "controller": self.controller_path.name,
        }
        if self.learn is not None:
            out.update({"learn_status": self.learn.status, "learn_updates": len(self.learn.iterations) - 1,
                        "learn_convergence_peak": self.learn.convergence.peak(),
                        "learn_trials": self.learn.iterations})
        return out


@dataclass
class PaperResult:
    """All cases, with the tables in the paper's layout, and the scan-only variants."""

    cases: list[CaseResult]
    meta: dict[str, Any] = field(default_factory=dict)
    variants: list[ScanVariant] = field(default_factory=list)

    def to_frame(self) -> pd.DataFrame:
        return pd.DataFrame([c.row() for c in self.cases]).set_index("case")

    def tables(self) -> dict[str, pd.DataFrame]:
        """Table I (pressure), Table II (position), Table III (scan): paper vs pneuid, by case."""
        df = self.to_frame()
        t1, t2, t3 = [], [], []
        for case, r in df.iterrows():
            p = PAPER.get(str(case), {})
            t1.append({"case": case, "paper_bandwidth_hz": p.get("pressure_bandwidth_hz"),
                       "model_bandwidth_hz": r.pressure_bandwidth_hz_model, "sim_bandwidth_hz": r.pressure_bandwidth_hz_sim,
                       "model_phase_margin_deg": r.pressure_pm_deg_model})
            t2.append({"case": case,
                       "paper_gm_db": p.get("position_gm_db"), "paper_gm_hz": p.get("position_gm_hz"),
                       "model_gm_db": r.position_gm_db_model, "model_gm_hz": r.position_gm_hz_model,
                       "sim_gm_db": r.position_gm_db_sim, "sim_gm_hz": r.position_gm_hz_sim,
                       "paper_pm_deg": p.get("position_pm_deg"), "paper_pm_hz": p.get("position_pm_hz"),
                       "model_pm_deg": r.position_pm_deg_model, "model_pm_hz": r.position_pm_hz_model,
                       "sim_pm_deg": r.position_pm_deg_sim, "sim_pm_hz": r.position_pm_hz_sim,
                       "paper_bandwidth_hz": p.get("position_bandwidth_hz"),
                       "model_bandwidth_hz": r.position_bandwidth_hz_model, "sim_bandwidth_hz": r.position_bandwidth_hz_sim})
            t3.append({"case": case, "paper_p1_kpa": p.get("max_p1_error_kpa"), "sim_p1_kpa": r.max_p1_error_kpa,
                       "paper_p2_kpa": p.get("max_p2_error_kpa"), "sim_p2_kpa": r.max_p2_error_kpa,
                       "paper_position_um": p.get("max_position_error_um"), "sim_position_um": r.max_position_error_um,
                       "sim_rms_cv_um": r.rms_position_error_cv_um})
        for v in self.variants:  # after the cases: the paper has no such rows
            r = v.row()
            t3.append({"case": v.name, "paper_p1_kpa": None, "sim_p1_kpa": r["max_p1_error_kpa"],
                       "paper_p2_kpa": None, "sim_p2_kpa": r["max_p2_error_kpa"],
                       "paper_position_um": None, "sim_position_um": r["max_position_error_um"],
                       "sim_rms_cv_um": r["rms_position_error_cv_um"]})
        return {"table1_pressure": pd.DataFrame(t1).set_index("case"),
                "table2_position": pd.DataFrame(t2).set_index("case"),
                "table3_scan": pd.DataFrame(t3).set_index("case")}

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write each table as CSV, everything as ``paper_tables.json`` and ``REPORT.md``."""
        out = Path(out_dir)
        paths: dict[str, Path] = {}
        from pneuid.io import atomic_open

        for name, t in self.tables().items():
            with atomic_open(out / f"{name}.csv") as fh:
                t.to_csv(fh, float_format="%.6g")
            paths[name] = out / f"{name}.csv"
        rows = self.to_frame().reset_index().to_dict(orient="records")
        variants = [v.row() for v in self.variants]
        paths["json"] = write_json(out / "paper_tables.json", {"cases": to_plain(rows), "scan_variants": to_plain(variants),
                                                               "paper": PAPER, "meta": self.meta})
        paths["report"] = write_text(out / "REPORT.md", report_markdown(self))
        return paths





def _f(x: Any, fmt: str = ".1f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x:{fmt}}"


def _ratio(a: Any, b: Any) -> str:
    try:
        return f"{a / b:.2f}"
    except (TypeError, ZeroDivisionError):
        return "–"


def report_markdown(res: PaperResult) -> str:
    """REPORT.md: the paper's tables and pneuid's side by side, ratio by ratio, with comments."""
    t = res.tables()
    t1, t2, t3 = t["table1_pressure"], t["table2_position"], t["table3_scan"]
    df = res.to_frame()
    lines = ["# pneuid against the paper: Tables I–III", "",
             "Each case is tuned by `pneuid tune` with its preset on the design model, then proven on the nonlinear",
             "simulator (ISO 6358 valves, delay + lag, polytropic chambers, two-mass stage, sensor noise): the scan",
             "for Table III, a multisine frequency response for Tables I and II. *model* = the linear design model",
             "of the implemented sampled loop (the discrete controller and predictor at T_s, the plant behind a",
             "zero-order hold with its delay in whole and fractional samples): every margin and model bandwidth",
             "below is of the loop that runs, not of a continuous approximation. *sim* = measured on the nonlinear",
             "simulator. The paper's numbers are from a real stage, so absolute values differ; the ratios between",
             "cases are what a reproduction should match.", ""]
    if res.meta:
        lines += [f"Plant: {res.meta.get('plant', 'default')}; valve model: {res.meta.get('valve', 'plant law')}; "
                  f"frequency response: {res.meta.get('frf', '')}.", ""]
    lines += ["## Table I — pressure loop (−90° bandwidth of f̂/f_ref)", "",
              "| case | paper [Hz] | pneuid model [Hz] | pneuid sim [Hz] | phase margin (model) [°] |", "|---|---|---|---|---|"]
    for c, r in t1.iterrows():
        lines.append(f"| {c} | {_f(r.paper_bandwidth_hz)} | {_f(r.model_bandwidth_hz)} | {_f(r.sim_bandwidth_hz)} | "
                     f"{_f(r.model_phase_margin_deg)} |")
    lines += ["", "## Table II — position loop", "",
              "| case | GM paper | GM model | GM sim | PM paper | PM model | PM sim | BW paper | BW model | BW sim |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for c, r in t2.iterrows():
        lines.append(
            f"| {c} | {_f(r.paper_gm_db)} dB ({_f(r.paper_gm_hz)} Hz) | {_f(r.model_gm_db)} dB ({_f(r.model_gm_hz)} Hz) | "
            f"{_f(r.sim_gm_db)} dB ({_f(r.sim_gm_hz)} Hz) | {_f(r.paper_pm_deg, '.0f')}° ({_f(r.paper_pm_hz)} Hz) | "
            f"{_f(r.model_pm_deg, '.0f')}° ({_f(r.model_pm_hz)} Hz) | {_f(r.sim_pm_deg, '.0f')}° ({_f(r.sim_pm_hz)} Hz) | "
            f"{_f(r.paper_bandwidth_hz)} Hz | {_f(r.model_bandwidth_hz)} Hz | {_f(r.sim_bandwidth_hz)} Hz |")
    lines += ["", "## Table III — scan (max errors)", "",
              "| case | P1 paper [kPa] | P1 sim | P2 paper [kPa] | P2 sim | position paper [µm] | position sim [µm] | rms (const. v) sim [µm] |",
              "|---|---|---|---|---|---|---|---|"]
    labels = {v.name: v.label for v in res.variants}
    for c, r in t3.iterrows():
        lines.append(f"| {labels.get(str(c), c)} | {_f(r.paper_p1_kpa)} | {_f(r.sim_p1_kpa)} | {_f(r.paper_p2_kpa)} | {_f(r.sim_p2_kpa)} | "
                     f"{_f(r.paper_position_um)} | {_f(r.sim_position_um)} | {_f(r.sim_rms_cv_um)} |")
    lines += ["", "## Ratio by ratio", "", "| ratio | paper | pneuid (sim) | pneuid (model) |", "|---|---|---|---|"]

    def get(tab: pd.DataFrame, case: str, col: str) -> Any:
        return tab.loc[case, col] if case in tab.index else None

    pairs = [
        ("pressure bandwidth case 2 / case 1", t1, "paper_bandwidth_hz", "sim_bandwidth_hz", "model_bandwidth_hz", "case2", "case1"),
        ("position bandwidth case 2 / case 1", t2, "paper_bandwidth_hz", "sim_bandwidth_hz", "model_bandwidth_hz", "case2", "case1"),
        ("position bandwidth case 3 / case 1", t2, "paper_bandwidth_hz", "sim_bandwidth_hz", "model_bandwidth_hz", "case3", "case1"),
        ("max position error case 2 / case 1", t3, "paper_position_um", "sim_position_um", None, "case2", "case1"),
        ("max position error case 3 / case 1", t3, "paper_position_um", "sim_position_um", None, "case3", "case1"),
    ]
    for label, tab, pc, sc, mc, a, b in pairs:
        lines.append(f"| {label} | {_ratio(get(tab, a, pc), get(tab, b, pc))} | {_ratio(get(tab, a, sc), get(tab, b, sc))} | "
                     f"{_ratio(get(tab, a, mc), get(tab, b, mc)) if mc else '–'} |")
    lines += ["", "## Verdicts", ""]
    lines += _verdicts(df)
    lines += _variant_comments(df, res.variants)
    diff = _differences(df)
    if diff:
        lines += ["", "## Where pneuid and the paper differ, and why", ""] + diff
    lines += ["", "## Controllers", ""]
    for c in res.cases:
        lines += [f"### {c.name}", "", "```", c.tune.report(), "```", ""]
    return "\n".join(lines) + "\n"


def _differences(df: pd.DataFrame) -> list[str]:
    """Where the numbers part from the paper's (:data:`PAPER`), each with the reason the data give."""
    out = []
    p1, p2, p3 = PAPER["case1"], PAPER["case2"], PAPER["case3"]
    if "case1" in df.index:
        r = df.loc["case1"]
        if abs(r.pressure_bandwidth_hz_sim / p1["pressure_bandwidth_hz"] - 1) > 0.1:
            out.append(f"- Case 1's pressure bandwidth is {r.pressure_bandwidth_hz_sim:.1f} Hz, not "
                       f"{p1['pressure_bandwidth_hz']:g} Hz: pneuid tunes the conventional loop to its phase margin "
                       f"(PM {r.pressure_pm_deg_model:.1f}°) where the paper's \"low gain\" was set by hand, so the "
                       "case 2 / case 1 ratio is smaller than the paper's.")
        gm = r.position_gm_db_model
        if gm < 7.7:
            out.append(f"- Case 1's position bandwidth ({r.position_bandwidth_hz_sim:.1f} Hz) is not comparable with the "
                       f"paper's {p1['position_bandwidth_hz']:g} Hz: at a gain margin of {gm:.1f} dB (< 7.7 dB) |x/x_ref| "
                       f"stays above −3 dB up to near the phase crossover ({r.position_gm_hz_model:.1f} Hz), so the −3 dB "
                       f"frequency measures the resonance, not the loop's speed (gain crossover {r.position_pm_hz_model:.1f} "
                       f"Hz). The paper's {p1['position_bandwidth_hz']:g} Hz lies below its crossover "
                       f"({p1['position_pm_hz']:g} Hz), so it was read another way; the ratios with case 1 inherit this.")
    if "case2" in df.index:
        r = df.loc["case2"]
        out.append(f"- Case 2 keeps case 1's position gains; on the faster inner loops their phase margin is "
                   f"{r.position_pm_deg_model:.0f}° (paper {p2['position_pm_deg']:g}°) and their gain margin "
                   f"{r.position_gm_db_model:.1f} dB (paper {p2['position_gm_db']:g} dB). pneuid's case-2 force loop "
                   f"reaches its bandwidth with a resonance (|f̂/f_ref| peaks at {r.pressure_peak_db_model:.1f} dB in the "
                   "model) that the outer loop sees in its plant G_x; the paper gives no peak to compare.")
    if _has_all(df, "case3", "beyond"):
        e3, eb = df.loc["case3", "max_position_error_um"], df.loc["beyond", "max_position_error_um"]
        if e3 > p3["max_position_error_um"]:
            out.append(f"- Case 3's scan error ({e3:.1f} µm) is larger than the paper's {p3['max_position_error_um']:g} µm. "
                       "The simulated stage has the part of a polytropic air spring that (8) does not cancel, friction "
                       "and sensor noise, and case 3 maximises the position crossover, not the rejection of those load "
                       f"disturbances; beyond, tuned for the largest integral gain at the same margins, reaches {eb:.1f} µm.")
    return out


def _has_all(df: pd.DataFrame, *cases: str) -> bool:
    return all(c in df.index for c in cases)


def _verdicts(df: pd.DataFrame) -> list[str]:
    out = []

    if _has_all(df, "case1", "case2", "case3"):
        e = [df.loc[c, "max_position_error_um"] for c in ("case1", "case2", "case3")]
        order = e[0] > e[1] > e[2]
        out.append(f"- Scan errors fall in the paper's order (case 1 > case 2 > case 3): "
                   f"{'yes' if order else 'no'} ({e[0]:.1f} / {e[1]:.1f} / {e[2]:.1f} µm).")
        b1, b2 = df.loc["case1", "pressure_bandwidth_hz_sim"], df.loc["case2", "pressure_bandwidth_hz_sim"]
        out.append(f"- The modified Smith predictor raises the pressure bandwidth (case 2 vs case 1): "
                   f"{'yes' if b2 > b1 else 'no'} ({b1:.1f} → {b2:.1f} Hz measured; paper 9.4 → 31 Hz).")
        x1, x3 = df.loc["case1", "position_bandwidth_hz_sim"], df.loc["case3", "position_bandwidth_hz_sim"]
        out.append(f"- Retuning the position loop on the faster inner loops raises its bandwidth (case 3 vs case 1): "
                   f"{'yes' if x3 > x1 else 'no'} ({x1:.1f} → {x3:.1f} Hz measured; paper 5.3 → 11 Hz).")
    # the issue's targets: the paper's case-2 pressure and case-3 position bandwidths, at the preset's PM,
    # confirmed on the simulator within CONFIRM_REL of the design model
    if _has_all(df, "case2"):
        m, s = df.loc["case2", "pressure_bandwidth_hz_model"], df.loc["case2", "pressure_bandwidth_hz_sim"]
        pm, goal = df.loc["case2", "pressure_pm_deg_model"], PAPER["case2"]["pressure_bandwidth_hz"]
        ok = m >= goal and pm >= 35.0 - 0.5 and abs(s / m - 1) <= CONFIRM_REL
        out.append(f"- Target: case 2 reaches a pressure bandwidth ≥ {goal:g} Hz at PM ≥ 35°, confirmed on the simulator "
                   f"within {CONFIRM_REL * 100:.0f} %: {'yes' if ok else 'no'} ({m:.1f} Hz model at PM {pm:.1f}°, {s:.1f} Hz measured).")
    if _has_all(df, "case3"):
        m, s = df.loc["case3", "position_bandwidth_hz_model"], df.loc["case3", "position_bandwidth_hz_sim"]
        goal = PAPER["case3"]["position_bandwidth_hz"]
        ok = m >= goal and abs(s / m - 1) <= CONFIRM_REL
        out.append(f"- Target: case 3 reaches a position bandwidth ≥ {goal:g} Hz, confirmed on the simulator within "
                   f"{CONFIRM_REL * 100:.0f} %: {'yes' if ok else 'no'} ({m:.1f} Hz model, {s:.1f} Hz measured).")
    for case in df.index:
        m, s = df.loc[case, "pressure_bandwidth_hz_model"], df.loc[case, "pressure_bandwidth_hz_sim"]
        if m and s and math.isfinite(m) and math.isfinite(s):
            out.append(f"- {case}: measured pressure bandwidth within {abs(s / m - 1) * 100:.1f} % of the design model.")
    if _has_all(df, "case3", "beyond"):
        e3, eb = df.loc["case3", "max_position_error_um"], df.loc["beyond", "max_position_error_um"]
        out.append(f"- Beyond the paper: max position error {eb:.1f} µm against case 3's {e3:.1f} µm "
                   f"({(1 - eb / e3) * 100:+.1f} % better), pressure bandwidth {df.loc['beyond', 'pressure_bandwidth_hz_sim']:.1f} "
                   f"vs {df.loc['case3', 'pressure_bandwidth_hz_sim']:.1f} Hz; position PM "
                   f"{df.loc['beyond', 'position_pm_deg_model']:.1f}° vs {df.loc['case3', 'position_pm_deg_model']:.1f}°, GM "
                   f"{df.loc['beyond', 'position_gm_db_model']:.1f} vs {df.loc['case3', 'position_gm_db_model']:.1f} dB (model).")
    return out


def _change(new: float, old: float) -> str:
    """``new`` against ``old`` as "x % lower" or "x % higher"."""
    if not old or not math.isfinite(old) or not math.isfinite(new):
        return "–"
    d = (new / old - 1) * 100
    return f"{abs(d):.1f} % {'lower' if d <= 0 else 'higher'}"


def _variant_comments(df: pd.DataFrame, variants: list[ScanVariant]) -> list[str]:
    """One sentence per scan variant, from its numbers and those of the row it improves on."""
    out = []
    by_kind = {v.kind: v for v in variants}
    for v in variants:
        r = v.row()
        e, rms = r["max_position_error_um"], r["rms_position_error_cv_um"]
        p = f"{r['max_p1_error_kpa']:.1f} / {r['max_p2_error_kpa']:.1f} kPa"
        if v.kind == "model" and v.base in df.index:
            e9 = df.loc[v.base, "max_position_error_um"]
            rms9 = df.loc[v.base, "rms_position_error_cv_um"]
            preview = f", preview {r['preview_ms']:.0f} ms" if r["preview_ms"] else ""
            ok = "yes" if e <= FEEDFORWARD_TARGET_UM else "no"
            out.append(f"- {v.label} (the controller as `pneuid tune` writes it{preview}): max position error "
                       f"{e:.1f} µm against {e9:.1f} µm with the paper's (9) ({_change(e, e9)}), rms at "
                       f"constant velocity {rms:.1f} vs {rms9:.1f} µm, max pressure errors {p}; "
                       f"≤ {FEEDFORWARD_TARGET_UM:g} µm: {ok}.")
        elif v.kind == "learned" and v.learn is not None:
            ref = by_kind.get("model")
            trials = len(v.learn.iterations) - 1
            base = ""
            if ref is not None:
                em = ref.row()["max_position_error_um"]
                base = f" against {em:.1f} µm with the model feedforward alone ({_change(e, em)})"
            ok = "yes" if e <= LEARNED_TARGET_UM and trials <= LEARN_ITERATIONS else "no"
            status = v.learn.status
            if status == "diverging":
                # near the noise floor one noisy trial can trip the growth rule; say what was kept
                status = "stopped when the rms error grew; the lowest-rms trial's table is kept"
            out.append(f"- {v.label}: after {trials} learning update{'s' if trials != 1 else ''} on the simulator "
                       f"({status}; |Q(1 − L·P·S)| ≤ {v.learn.convergence.peak():.2f} on the design model) "
                       f"the max position error is {e:.1f} µm{base}, rms at constant velocity {rms:.1f} µm, max "
                       f"pressure errors {p}; ≤ {LEARNED_TARGET_UM:g} µm: {ok}.")
    return out


def _scan_variants(case: str, tr: Any, cfg: PlantConfig, valve: Any, out: Path, *, quick: bool, seed: int,
                   say: Callable[[str], None], trajectory: Any = None) -> list[ScanVariant]:
    """The rows of ``case``'s gains with the model feedforward and with a learned table.

    ``tr.spec`` is the controller as ``pneuid tune`` wrote it (with the ``[feedforward]`` table);
    its valve model path is relative to ``out``.
    """
    from dataclasses import replace

    from pneuid.control.cascade import controller_for, load_controller
    from pneuid.learn import LearnOptions, design_model, learn, write_outputs
    from pneuid.report.plots import plot_scan
    from pneuid.sim.scan import run_scan

    spec = tr.spec
    rows = []
    name = f"{case}_model_ff"
    path = spec.save(out / f"controller_{name}.toml")
    say(f"{case} + model feedforward: scan on the nonlinear simulator")
    scan = run_scan(controller_for(spec, cfg, path), cfg, seed=seed, trajectory=trajectory)
    write_json(out / f"scan_{name}.json", dict(scan.metrics, controller=name))
    plot_scan(scan.sim.frame, out / f"scan_{name}.png", f"scan, {case} + model feedforward")
    rows.append(ScanVariant(name, f"{case} + model feedforward", case, "model", scan, path,
                            preview_s=spec.model_feedforward.preview_s))

    n_it = QUICK_LEARN_ITERATIONS if quick else LEARN_ITERATIONS
    say(f"{case} + learned feedforward: learning on the simulator ({n_it} updates at most)")
    model = design_model(spec, cfg, valve if hasattr(valve, "transport_delay_s") else None)
    opts = LearnOptions(iterations=n_it, seed=seed)

    def trial(sp: Any, trial_seed: int) -> Any:
        return run_scan(controller_for(sp, cfg, path), cfg, seed=trial_seed, trajectory=trajectory).sim.frame

    res = learn(spec, cfg, trial, model, opts, progress=lambda s: say(f"      {s}"))
    learn_dir = out / f"learn_{case}"
    learn_dir.mkdir(parents=True, exist_ok=True)
    # The learned controller lives one folder down: point it at the same valve file, relatively, so
    # that the output folder can be moved as a whole.
    vm = spec.valve_model if spec.valve_model == "plant" or Path(spec.valve_model).is_absolute() \
        else str(Path("..") / spec.valve_model)
    paths = write_outputs(res, replace(spec, valve_model=vm), learn_dir)
    spec_l = load_controller(paths["toml"])
    # Proven like every other row: one scan with the rows' seed (the learning trials ran with seed + k).
    scan_l = run_scan(controller_for(spec_l, cfg, paths["toml"]), cfg, seed=seed, trajectory=trajectory)
    name_l = f"{case}_learned_ff"
    write_json(out / f"scan_{name_l}.json", dict(scan_l.metrics, controller=name_l,
                                                 learn={"status": res.status, "iterations": res.iterations}))
    plot_scan(scan_l.sim.frame, out / f"scan_{name_l}.png", f"scan, {case} + learned feedforward")
    rows.append(ScanVariant(name_l, f"{case} + learned feedforward", case, "learned", scan_l, paths["toml"],
                            learn=res, preview_s=spec.model_feedforward.preview_s))
    return rows


def reproduce_paper(plant: PlantConfig | None = None, valve: Any = None, *, out_dir: str | Path,
                    valve_path: str | None = None, cases: tuple[str, ...] = CASES, quick: bool = False, seed: int = 0,
                    progress: Callable[[str], None] | None = None, trajectory: Any = None) -> PaperResult:
    """Tune, simulate and measure each case; write controllers, metrics, plots and the tables.

    Parameters
    ----------
    plant : PlantConfig, optional
        The plant (default docs/design.md §4).
    valve : optional
        A fitted valve model (its delay/lag feed the design model and its NL⁻¹ the controllers);
        None: the plant's own valve law and timing.
    out_dir : path
        Receives ``controller_<case>.toml``, ``scan_<case>.json``/``.png``, ``freqresp_<case>/``,
        the table CSVs, ``paper_tables.json`` and ``REPORT.md``; for a case that ``tune`` gives the
        model feedforward (``beyond``) also ``controller_<case>_model_ff.toml`` (as tuned; its
        ``controller_<case>.toml`` and row have the paper's (9) instead), ``scan_<case>_model_ff.*``,
        ``learn_<case>/`` (the output of :func:`pneuid.learn.write_outputs`) and
        ``scan_<case>_learned_ff.*``.
    valve_path : str, optional
        What the controller files name as their valve model (the JSON of ``valve``).
    cases : tuple of str
        Presets to run (``case1`` is needed by ``case2``, which keeps its position gains).
    quick : bool
        Coarser frequency responses and fewer learning updates (for the tests).
    seed : int
        Sensor-noise seed of every simulation.
    progress : callable(str), optional
        Told what is being done.
    trajectory : Trajectory, optional
        The scan of every simulation and of learning (default docs/design.md §10.1; the paper's
        Table III figures are of that one).
    """
    from dataclasses import replace

    from pneuid.control.cascade import controller_for
    from pneuid.report.plots import plot_scan
    from pneuid.sim.freqresp import measure_frequency_response, plot_position_loop, plot_pressure_loop
    from pneuid.tuning.sampled import predicted_responses
    from pneuid.sim.scan import run_scan
    from pneuid.tuning import tune

    cfg = plant or PlantConfig()
    out = Path(out_dir)
    say = progress or (lambda s: None)
    results = []
    variants: list[ScanVariant] = []
    frf_opts = QUICK_FRF if quick else FULL_FRF
    for case in cases:
        say(f"{case}: tuning")
        tr = tune(cfg, valve, case, valve_model=valve_path or "plant")
        if tr.spec.model_feedforward is not None:
            # beyond: the case's row keeps the paper's (9) so that Table III compares gains with
            # gains; the controller as tuned (model feedforward) and a learned table get rows of their own
            variants += _scan_variants(case, tr, cfg, valve, out, quick=quick, seed=seed, say=say,
                                       trajectory=trajectory)
            tr.spec = replace(tr.spec, feedforward=True, model_feedforward=None, learned=None)
        ctl_path = tr.save(out / f"controller_{case}.toml")
        ctrl = controller_for(tr.spec, cfg, ctl_path)
        say(f"{case}: scan on the nonlinear simulator")
        scan = run_scan(ctrl, cfg, seed=seed, trajectory=trajectory)
        write_json(out / f"scan_{case}.json", dict(scan.metrics, controller=case))
        plot_scan(scan.sim.frame, out / f"scan_{case}.png", f"scan, {case}")
        say(f"{case}: frequency response on the nonlinear simulator")
        frf = measure_frequency_response(ctrl, cfg, seed=seed, **frf_opts)
        models = predicted_responses(tr.model, tr.spec)
        frf.save(out / f"freqresp_{case}")
        plot_pressure_loop(frf, out / f"freqresp_{case}" / "bode_pressure.png", models=models["pressure_loop"])
        plot_position_loop(frf, out / f"freqresp_{case}" / "bode_position.png", models=models["position_open_loop"],
                           closed_loop_models=models["position_closed_loop"])
        results.append(CaseResult(case, tr, scan, frf, ctl_path))
    from pneuid import __version__

    meta = {"plant": "default" if plant is None else "given", "valve": valve_path or "plant law",
            "frf": "quick" if quick else "full", "seed": seed, "version": __version__,
            "learn_iterations": QUICK_LEARN_ITERATIONS if quick else LEARN_ITERATIONS}
    res = PaperResult(results, meta, variants)
    res.save(out)
    return res


def ensure_paper_run(out_dir: str | Path, *, quick: bool = False, seed: int = 0,
                     progress: Callable[[str], None] | None = None) -> dict[str, pd.DataFrame]:
    """The tables of :func:`reproduce_paper` in ``out_dir``, computed only if not there already.

    A previous run is reused when its ``paper_tables.json`` was made by the same pneuid version
    with the same options; otherwise everything is recomputed.
    """
    import json

    from pneuid import __version__

    out = Path(out_dir)
    # (a run from before the scan variants has no learn_iterations: recomputed)
    key = {"version": __version__, "frf": "quick" if quick else "full", "seed": seed,
           "learn_iterations": QUICK_LEARN_ITERATIONS if quick else LEARN_ITERATIONS}
    j = out / "paper_tables.json"
    if j.is_file():
        meta = json.loads(j.read_text()).get("meta", {})
        if all(meta.get(k) == v for k, v in key.items()) and all(
                (out / f"{n}.csv").is_file() for n in ("table1_pressure", "table2_position", "table3_scan")):
            return {n: pd.read_csv(out / f"{n}.csv", index_col="case")
                    for n in ("table1_pressure", "table2_position", "table3_scan")}
    return reproduce_paper(out_dir=out, quick=quick, seed=seed, progress=progress).tables()
