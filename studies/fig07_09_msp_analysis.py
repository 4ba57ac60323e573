"""Sec. III of the paper: the modified Smith predictor on P = e^{-0.01 s}/s (Fig. 7, Fig. 8, Fig. 9).

PI controller with the delay-free closed-loop double pole at -2π·20 rad/s (k_p = 2ω, k_i = ω²).
Cases: no predictor, Smith predictor, modified Smith predictor (docs/design.md §7) with K ∈ {1, 0.7, 0.5, 0.4,
0.05} at ε = 2π rad/s and with ε ∈ {0.1, 1, 5, 20}·2π rad/s at K = 1.

Every number comes from the continuous-time analysis with the exact delay: stability by the argument
principle on the characteristic quasi-polynomial, bandwidths from the exact frequency response, time
responses by RK4 integration of the delay-differential equations, steady-state errors as exact DC
gains.  Writes into ``--out`` (default ``studies/out/fig07_09/``):

* ``fig07_step_reference.png``, ``fig08_step_disturbance.png``, ``fig09_bode_y_over_r.png``;
* ``msp_analysis.json`` (the cases table);
* ``claims.md`` (which of the paper's Sec. III statements this structure reproduces, with numbers).

Run ``python studies/fig07_09_msp_analysis.py [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pneuid.analysis import (  # noqa: E402
    DelayLoop,
    bandwidth,
    frequency_response,
    is_stable,
    margins,
    phase_crossover_bandwidth,
    step_response,
    step_metrics,
)
from pneuid.control import PI, DelayCompensator, ModifiedSmithPredictor, NoPredictor, SmithPredictor  # noqa: E402
from pneuid.io import write_json, write_text  # noqa: E402

TAU_S = 0.01  # plant input delay τ [s]
OMEGA_CL = 2.0 * math.pi * 20.0  # delay-free closed-loop double pole ω [rad/s]
K_SWEEP = (1.0, 0.7, 0.5, 0.4, 0.05)  # predictor gains K [-] at ε = EPS_FOR_K
EPS_FOR_K = 2.0 * math.pi  # ε [rad/s] of the K sweep
EPS_SWEEP_HZ = (0.1, 1.0, 5.0, 20.0)  # ε/2π [Hz] of the ε sweep at K = K_FOR_EPS
K_FOR_EPS = 1.0
DEFAULT_OUT = Path(__file__).resolve().parent / "out" / "fig07_09"


@dataclass(frozen=True)
class Settings:
    """Run settings.

    Parameters
    ----------
    steps_per_delay : int
        RK4 steps per delay τ (h = τ/steps_per_delay) [-].
    t_reference_s : float
        Horizon of the reference-step responses [s].
    t_disturbance_s : float
        Horizon of the disturbance-step responses [s].
    n_bode : int
        Points of the Bode plots [-].
    k_tol : float
        Tolerance of the bisection for the smallest stable K [-].
    """

    steps_per_delay: int
    t_reference_s: float
    t_disturbance_s: float
    n_bode: int
    k_tol: float


FULL = Settings(steps_per_delay=40, t_reference_s=1.0, t_disturbance_s=10.0, n_bode=1500, k_tol=1e-4)
QUICK = Settings(steps_per_delay=10, t_reference_s=0.6, t_disturbance_s=3.0, n_bode=300, k_tol=1e-2)


@dataclass(frozen=True)
class Case:
    """One analysed loop.

    Parameters
    ----------
    label : str
        Legend text.
    structure : str
        "none", "smith" or "msp".
    K : float or None
        Predictor gain K [-] (modified predictor only).
    eps_rad_s : float or None
        HPF cut-off ε [rad/s] (modified predictor only).
    groups : tuple of str
        Figure panels the case belongs to: "K" (panel a) and/or "eps" (panel b).
    """

    label: str
    structure: str
    K: float | None
    eps_rad_s: float | None
    groups: tuple[str, ...]

    def compensator(self, tau: float, plant: control.TransferFunction) -> DelayCompensator:
        """The dead-time compensator of this case."""
        if self.structure == "none":
            return NoPredictor()
        if self.structure == "smith":
            return SmithPredictor(plant, tau)
        return ModifiedSmithPredictor(float(self.K), float(self.eps_rad_s), tau)  # type: ignore[arg-type]


def _eps_label(eps: float) -> str:
    return f"{eps / (2.0 * math.pi):g}x2pi"


def build_cases() -> list[Case]:
    """No predictor, Smith, the K sweep at ε = 2π rad/s and the ε sweep at K = 1 (shared case once)."""
    cases = [
        Case("no predictor", "none", None, None, ("K", "eps")),
        Case("Smith", "smith", None, None, ("K", "eps")),
    ]
    seen: dict[tuple[float, float], int] = {}
    for K in K_SWEEP:
        seen[(K, EPS_FOR_K)] = len(cases)
        cases.append(Case(f"MSP K={K:g}, eps={_eps_label(EPS_FOR_K)}", "msp", K, EPS_FOR_K, ("K",)))
    for f in EPS_SWEEP_HZ:
        eps = 2.0 * math.pi * f
        key = next((k for k in seen if math.isclose(k[0], K_FOR_EPS) and math.isclose(k[1], eps)), None)
        if key is not None:
            i = seen[key]
            c = cases[i]
            cases[i] = Case(c.label, c.structure, c.K, c.eps_rad_s, c.groups + ("eps",))
        else:
            cases.append(Case(f"MSP K={K_FOR_EPS:g}, eps={_eps_label(eps)}", "msp", K_FOR_EPS, eps, ("eps",)))
    return cases


def _hz(omega: float) -> float | None:
    return omega / (2.0 * math.pi) if math.isfinite(omega) else None


def _num(x: float | None) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def analyse(case: Case, settings: Settings, C: PI, plant: control.TransferFunction) -> tuple[dict[str, Any], dict[str, Any]]:
    """Analyse one case; returns (JSON row, curves for the plots)."""
    loop = DelayLoop(C, plant, TAU_S, case.compensator(TAU_S, plant))
    st = is_stable(loop)
    mg = margins(loop)
    row: dict[str, Any] = {
        "label": case.label,
        "structure": case.structure,
        "K": case.K,
        "eps_rad_s": case.eps_rad_s,
        "stable": bool(st.stable),
        "overshoot_pct": None,
        "steady_state_disturbance_error": None,
        "minus90_bandwidth_Hz": None,
        "minus3dB_bandwidth_Hz": None,
        "rise_time_s": None,
        "settling_time_s": None,
        "disturbance_peak": None,
        "disturbance_settling_time_s": None,
        "disturbance_iae": None,
        "n_unstable_roots": int(st.n_unstable),
        "hidden_modes": [str(complex(p)) for p in st.hidden_modes],
        "phase_margin_deg": _num(mg.phase_margin_deg),
        "gain_margin_dB": _num(mg.gain_margin_db),
        "gain_crossover_Hz": _hz(mg.gain_crossover_omega),
        "groups": list(case.groups),
    }
    curves: dict[str, Any] = {"case": case, "stable": st.stable}
    if not st.stable:
        return row, curves
    yr = loop.y_r()
    yd = loop.y_d()
    sr = step_response(loop, settings.t_reference_s, "r", steps_per_delay=settings.steps_per_delay)
    sd = step_response(loop, settings.t_disturbance_s, "d", steps_per_delay=settings.steps_per_delay)
    mr = step_metrics(sr, yr.dcgain())
    e_ss = yd.dcgain()
    md = step_metrics(sd, e_ss)
    row.update(
        overshoot_pct=_num(mr.overshoot_pct),
        steady_state_disturbance_error=_num(e_ss),
        minus90_bandwidth_Hz=_hz(phase_crossover_bandwidth(yr, -90.0)),
        minus3dB_bandwidth_Hz=_hz(bandwidth(yr, -3.0)),
        rise_time_s=_num(mr.rise_time_s),
        settling_time_s=_num(mr.settling_time_s),
        disturbance_peak=_num(md.peak),
        disturbance_settling_time_s=_num(md.settling_time_s),
        disturbance_iae=_num(float(np.trapezoid(np.abs(sd.y - e_ss), sd.time))),
    )
    omega = 2.0 * math.pi * np.logspace(-1, math.log10(500.0), settings.n_bode)
    curves.update(step_r=sr, step_d=sd, bode=frequency_response(yr, omega))
    return row, curves


def stable_k_boundary(C: PI, plant: control.TransferFunction, eps: float, tol: float) -> float:
    """Smallest K [-] (to ``tol``) at which the modified predictor with cut-off ``eps`` [rad/s] is stable.

    Bisection on the argument-principle verdict between K = 0 (no correction: unstable) and K = 1.
    """
    lo, hi = 0.0, 1.0
    if not is_stable(DelayLoop(C, plant, TAU_S, ModifiedSmithPredictor(hi, eps, TAU_S))).stable:
        return math.nan
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if is_stable(DelayLoop(C, plant, TAU_S, ModifiedSmithPredictor(mid, eps, TAU_S))).stable:
            hi = mid
        else:
            lo = mid
    return hi


# ---------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Claim:
    """One statement of the paper, checked against the computed numbers."""

    statement: str
    source: str
    verdict: str
    evidence: str


def _strict(values: Sequence[float], increasing: bool) -> bool:
    pairs = list(zip(values[:-1], values[1:]))
    return all((b > a) if increasing else (b < a) for a, b in pairs) and len(values) > 1


def _fmt(x: float | None, unit: str = "", digits: int = 4) -> str:
    if x is None:
        return "n/a"
    return f"{x:.{digits}g}{unit}"


def _verdict(*checks: bool) -> str:
    if all(checks):
        return "reproduced"
    if any(checks):
        return "partly reproduced"
    return "not reproduced"


def evaluate_claims(rows: list[dict[str, Any]], settings: Settings, k_min: float) -> list[Claim]:
    """Check the paper's Sec. III statements (docs/design.md §11) against the computed table."""
    none = next(r for r in rows if r["structure"] == "none")
    smith = next(r for r in rows if r["structure"] == "smith")
    k_rows = sorted((r for r in rows if r["structure"] == "msp" and "K" in r["groups"]), key=lambda r: -r["K"])
    e_rows = sorted((r for r in rows if r["structure"] == "msp" and "eps" in r["groups"]), key=lambda r: r["eps_rad_s"])
    k_st = [r for r in k_rows if r["stable"]]
    e_st = [r for r in e_rows if r["stable"]]
    horizon = settings.t_disturbance_s
    claims: list[Claim] = []

    def listing(rs: list[dict[str, Any]], key: str, unit: str = "", scale: float = 1.0) -> str:
        def one(r: dict[str, Any]) -> str:
            v = r[key]
            return "unstable" if not r["stable"] else _fmt(None if v is None else v * scale, unit)

        return "; ".join(f"{r['label']} -> {one(r)}" for r in rs)

    claims.append(
        Claim(
            "Without a predictor the loop is unstable.",
            "Sec. III-B",
            _verdict(not none["stable"]),
            f"no predictor: stable = {none['stable']}, {none['n_unstable_roots']} characteristic roots in the "
            f"right half-plane; phase margin {_fmt(none['phase_margin_deg'], ' deg')}, gain margin "
            f"{_fmt(none['gain_margin_dB'], ' dB')}.",
        )
    )
    rise_k = [r["rise_time_s"] for r in k_st]
    bw_k = [r["minus90_bandwidth_Hz"] for r in k_st]
    claims.append(
        Claim(
            "The smaller K, the faster the reference step response.",
            "Fig. 7(a)",
            _verdict(_strict(rise_k, increasing=False), _strict(bw_k, increasing=True)),
            "10-90 % rise time (stable cases, K decreasing): "
            + listing(k_st, "rise_time_s", " ms", 1e3)
            + ". -90 deg bandwidth: "
            + listing(k_st, "minus90_bandwidth_Hz", " Hz")
            + ".",
        )
    )
    iae_k = [r["disturbance_iae"] for r in k_st]
    dpk_k = [abs(r["disturbance_peak"]) for r in k_st]
    claims.append(
        Claim(
            "The smaller K, the faster the disturbance response.",
            "Fig. 8(a)",
            _verdict(_strict(iae_k, increasing=False), _strict(dpk_k, increasing=False)),
            f"integral of |y - y(inf)| over the {horizon:g} s horizon after a unit input-disturbance step "
            "(K decreasing): "
            + listing(k_st, "disturbance_iae", " s")
            + ". Peak output: "
            + listing(k_st, "disturbance_peak")
            + ". 2 %-of-peak settling time: "
            + listing(k_st, "disturbance_settling_time_s", " s")
            + ".",
        )
    )
    k005 = [r for r in k_rows if r["K"] is not None and math.isclose(r["K"], 0.05)]
    if k005:
        r = k005[0]
        claims.append(
            Claim(
                "Too small K (K = 0.05) makes the closed loop unstable.",
                "Fig. 9(a)",
                _verdict(not r["stable"]),
                f"{r['label']}: stable = {r['stable']}, {r['n_unstable_roots']} right-half-plane roots, phase "
                f"margin {_fmt(r['phase_margin_deg'], ' deg')}, gain margin {_fmt(r['gain_margin_dB'], ' dB')}. "
                f"Bisection on the stability verdict puts the boundary at K = {_fmt(k_min)} (eps = 2*pi rad/s): "
                "as K -> 0 the correction vanishes and the loop tends to the unstable uncompensated one.",
            )
        )
    bw3_k = [r["minus3dB_bandwidth_Hz"] for r in k_st]
    claims.append(
        Claim(
            "Small K improves the closed-loop frequency response (wider bandwidth).",
            "Fig. 9(a)",
            _verdict(_strict(bw_k, increasing=True), _strict(bw3_k, increasing=True)),
            "-90 deg bandwidth: "
            + listing(k_st, "minus90_bandwidth_Hz", " Hz")
            + ". -3 dB bandwidth: "
            + listing(k_st, "minus3dB_bandwidth_Hz", " Hz")
            + ".",
        )
    )
    rise_e = [r["rise_time_s"] for r in e_st]
    bw_e = [r["minus90_bandwidth_Hz"] for r in e_st]
    claims.append(
        Claim(
            "The smaller eps, the faster the reference step response.",
            "Fig. 7(b)",
            _verdict(_strict(rise_e, increasing=True), _strict(bw_e, increasing=False)),
            "10-90 % rise time (eps increasing): "
            + listing(e_st, "rise_time_s", " ms", 1e3)
            + ". -90 deg bandwidth: "
            + listing(e_st, "minus90_bandwidth_Hz", " Hz")
            + "."
            + " Note: in this structure K = 1, eps -> 0 is the Smith predictor, so shrinking eps moves the "
            "response towards the Smith response, while a large eps high-passes the correction away below "
            "eps and moves the loop towards the uncompensated (unstable) one.",
        )
    )
    iae_e = [r["disturbance_iae"] for r in e_st]
    dpk_e = [abs(r["disturbance_peak"]) for r in e_st]
    claims.append(
        Claim(
            "The smaller eps, the faster the disturbance response.",
            "Fig. 8(b)",
            _verdict(_strict(iae_e, increasing=True), _strict(dpk_e, increasing=True)),
            f"integral of |y - y(inf)| over the {horizon:g} s horizon (eps increasing): "
            + listing(e_st, "disturbance_iae", " s")
            + ". Peak output: "
            + listing(e_st, "disturbance_peak")
            + ".",
        )
    )
    settle_e = [r["disturbance_settling_time_s"] for r in e_st]
    settle_val = [math.inf if s is None else s for s in settle_e]
    slowest = len(settle_val) > 1 and settle_val[0] == max(settle_val) and settle_val[0] > 2.0 * sorted(settle_val)[-2]
    claims.append(
        Claim(
            "Too small eps needs a long time for the disturbance response to converge.",
            "Fig. 8(b)",
            _verdict(slowest),
            "2 %-of-peak settling time after the disturbance step (eps increasing; n/a = not settled within "
            f"the {horizon:g} s horizon): "
            + listing(e_st, "disturbance_settling_time_s", " s")
            + ". The slow closed-loop root sits near s = -eps: the predictor's leaky integrator forgets "
            "the disturbance-induced correction at rate eps.",
        )
    )
    bw3_e = [r["minus3dB_bandwidth_Hz"] for r in e_st]
    claims.append(
        Claim(
            "Small eps improves the closed-loop frequency response (wider bandwidth).",
            "Fig. 9(b)",
            _verdict(_strict(bw_e, increasing=False), _strict(bw3_e, increasing=False)),
            "-90 deg bandwidth: "
            + listing(e_st, "minus90_bandwidth_Hz", " Hz")
            + ". -3 dB bandwidth: "
            + listing(e_st, "minus3dB_bandwidth_Hz", " Hz")
            + ".",
        )
    )
    msp_ss = [r["steady_state_disturbance_error"] for r in rows if r["structure"] == "msp" and r["stable"]]
    e_smith = smith["steady_state_disturbance_error"]
    claims.append(
        Claim(
            "The Smith predictor keeps a steady-state error to a constant input disturbance (the modified one does not).",
            "Sec. III-B 2)",
            _verdict(
                smith["stable"] and e_smith is not None and abs(e_smith) > 1e-9,
                all(v is not None and abs(v) < 1e-9 for v in msp_ss),
            ),
            f"steady error y(inf) after a unit input-disturbance step (exact DC gain of y/d): Smith "
            f"{_fmt(e_smith)} (tau = {TAU_S:g} s); modified predictor, all stable cases: "
            f"max |y(inf)| = {_fmt(max((abs(v) for v in msp_ss), default=None))}.",
        )
    )
    os_k = [r["overshoot_pct"] for r in k_st]
    claims.append(
        Claim(
            "Too small K gives a big overshoot.",
            "Fig. 7",
            _verdict(bool(os_k) and os_k[-1] == max(os_k) and _strict(os_k, increasing=True)),
            "overshoot (K decreasing): " + listing(k_st, "overshoot_pct", " %") + ".",
        )
    )
    os_e = [r["overshoot_pct"] for r in e_st]
    claims.append(
        Claim(
            "Too small eps gives a big overshoot.",
            "Fig. 7",
            _verdict(bool(os_e) and os_e[0] == max(os_e)),
            "overshoot (eps increasing): "
            + listing(e_st, "overshoot_pct", " %")
            + f". For reference the Smith predictor (the eps -> 0 limit at K = 1) overshoots "
            f"{_fmt(smith['overshoot_pct'], ' %')}."
            " Note: in this structure K = 1, eps -> 0 is the Smith predictor, so shrinking eps moves the "
            "response towards the Smith response, while a large eps high-passes the correction away below "
            "eps and moves the loop towards the uncompensated (unstable) one. Read as one case with both K and eps small (the K sweep runs at a small eps "
            "= 2*pi rad/s), the statement matches claim 'too small K gives a big overshoot'.",
        )
    )
    return claims


def claims_markdown(claims: list[Claim], rows: list[dict[str, Any]], kp: float, ki: float, quick: bool) -> str:
    """The ``claims.md`` text."""
    counts = {v: sum(c.verdict == v for c in claims) for v in ("reproduced", "partly reproduced", "not reproduced")}
    lines = [
        "# Sec. III claims against the docs/design.md §7 modified Smith predictor",
        "",
        f"Plant P = e^(-{TAU_S:g} s)/s, PI k_p = {kp:.6g}, k_i = {ki:.6g} (delay-free double pole at -2*pi*20 rad/s).",
        "Structure (docs/design.md §7): y_fb = y + K * s/(s+eps) * (1/s) * (1 - e^(-tau_n s)) * u, tau_n = tau.",
        "All figures are computed by `studies/fig07_09_msp_analysis.py` from the continuous loop with the exact",
        "delay (argument principle for stability, exact frequency response, RK4 on the delay-differential",
        "equations for the time responses)" + (" in --quick mode (coarser step, shorter horizons)." if quick else "."),
        "",
        f"Summary: {counts['reproduced']} reproduced, {counts['partly reproduced']} partly reproduced, "
        f"{counts['not reproduced']} not reproduced.",
        "",
    ]
    for i, c in enumerate(claims, 1):
        lines += [f"## {i}. {c.statement}", "", f"- Paper: {c.source}", f"- Verdict: **{c.verdict}**", f"- Numbers: {c.evidence}", ""]
    lines += [
        "## Cases",
        "",
        "| case | stable | overshoot % | rise ms | -90 deg bw Hz | -3 dB bw Hz | y(inf) after d | d settle s | PM deg |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['stable']} | {_fmt(r['overshoot_pct'])} | "
            f"{_fmt(None if r['rise_time_s'] is None else 1e3 * r['rise_time_s'])} | {_fmt(r['minus90_bandwidth_Hz'])} | "
            f"{_fmt(r['minus3dB_bandwidth_Hz'])} | {_fmt(r['steady_state_disturbance_error'])} | "
            f"{_fmt(r['disturbance_settling_time_s'])} | {_fmt(r['phase_margin_deg'])} |"
        )
    lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------- plots
def _panel_cases(curves: list[dict[str, Any]], group: str) -> tuple[list[dict[str, Any]], list[str]]:
    def order(c: dict[str, Any]) -> float:
        case = c["case"]
        if case.structure != "msp":
            return -math.inf
        return -case.K if group == "K" else case.eps_rad_s

    shown = sorted((c for c in curves if group in c["case"].groups and c["stable"]), key=order)
    omitted = [c["case"].label for c in curves if group in c["case"].groups and not c["stable"]]
    return shown, omitted


def _note(ax: Any, omitted: list[str]) -> None:
    if omitted:
        ax.text(0.99, 0.02, "unstable, not shown: " + ", ".join(omitted), transform=ax.transAxes, ha="right", va="bottom", fontsize=7)


def plot_time(curves: list[dict[str, Any]], key: str, path: Path, title: str, windows: tuple[float, float]) -> None:
    """Fig. 7 (key "step_r") or Fig. 8 (key "step_d"): panel (a) K sweep, panel (b) eps sweep."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, group, name, t_max in zip(axes, ("K", "eps"), ("(a) K sweep, eps = 2*pi rad/s", "(b) eps sweep, K = 1"), windows):
        shown, omitted = _panel_cases(curves, group)
        for c in shown:
            r = c[key]
            sel = r.time <= t_max
            ax.plot(r.time[sel], r.y[sel], label=c["case"].label, lw=1.2)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("y")
        ax.set_title(name)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
        _note(ax, omitted)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_bode(curves: list[dict[str, Any]], path: Path) -> None:
    """Fig. 9: Bode diagram of y/r, panel (a) K sweep, panel (b) eps sweep."""
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for col, group, name in ((0, "K", "(a) K sweep, eps = 2*pi rad/s"), (1, "eps", "(b) eps sweep, K = 1")):
        shown, omitted = _panel_cases(curves, group)
        for c in shown:
            b = c["bode"]
            axes[0, col].semilogx(b.frequency_hz, b.magnitude_db, label=c["case"].label, lw=1.1)
            axes[1, col].semilogx(b.frequency_hz, b.phase_deg, lw=1.1)
        axes[0, col].set_title(name)
        axes[0, col].set_ylabel("|y/r| [dB]")
        axes[0, col].set_ylim(-40, 15)
        axes[1, col].set_ylabel("phase [deg]")
        axes[1, col].set_ylim(-720, 30)
        axes[1, col].axhline(-90.0, color="k", lw=0.6, ls=":")
        axes[1, col].set_xlabel("frequency [Hz]")
        for ax in axes[:, col]:
            ax.grid(True, which="both", alpha=0.3)
        axes[0, col].legend(fontsize=7)
        _note(axes[0, col], omitted)
    fig.suptitle("Fig. 9: closed-loop y/r with the exact delay")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------- main
def run(out: Path, quick: bool = False) -> dict[str, Any]:
    """Analyse every case, write the figures, ``msp_analysis.json`` and ``claims.md`` into ``out``."""
    settings = QUICK if quick else FULL
    kp, ki = 2.0 * OMEGA_CL, OMEGA_CL**2
    C = PI(kp, ki)
    plant = control.tf([1.0], [1.0, 0.0])
    rows, curves = [], []
    for case in build_cases():
        row, curve = analyse(case, settings, C, plant)
        rows.append(row)
        curves.append(curve)
    out.mkdir(parents=True, exist_ok=True)
    plot_time(curves, "step_r", out / "fig07_step_reference.png", "Fig. 7: unit reference step", (0.2, 0.2))
    plot_time(
        curves, "step_d", out / "fig08_step_disturbance.png", "Fig. 8: unit input-disturbance step (before the delay)",
        (1.0, settings.t_disturbance_s),
    )
    plot_bode(curves, out / "fig09_bode_y_over_r.png")
    k_min = stable_k_boundary(C, plant, EPS_FOR_K, settings.k_tol)
    result = {
        "tau_s": TAU_S,
        "kp": kp,
        "ki": ki,
        "quick": quick,
        "method": {
            "stability": "argument principle on the characteristic quasi-polynomial (D contour)",
            "time_responses": f"RK4 on the delay-differential equations, h = tau/{settings.steps_per_delay}",
            "horizons_s": {"reference": settings.t_reference_s, "disturbance": settings.t_disturbance_s},
            "settling_band": "2 % of the final value (reference) / of the peak deviation (disturbance)",
        },
        "stable_K_boundary": {"eps_rad_s": EPS_FOR_K, "K_min": _num(k_min), "tolerance": settings.k_tol},
        "cases": rows,
    }
    write_json(out / "msp_analysis.json", result)
    claims = evaluate_claims(rows, settings, k_min)
    write_text(out / "claims.md", claims_markdown(claims, rows, kp, ki, quick))
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="coarser integration step and shorter horizons")
    args = parser.parse_args(argv)
    result = run(args.out, args.quick)
    for r in result["cases"]:
        print(
            f"{r['label']:28s} stable={str(r['stable']):5s} overshoot={_fmt(r['overshoot_pct'], '%')} "
            f"e_ss={_fmt(r['steady_state_disturbance_error'])} bw90={_fmt(r['minus90_bandwidth_Hz'], ' Hz')}"
        )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
