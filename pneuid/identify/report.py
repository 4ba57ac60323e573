"""The text report of a valve fit and the summary stored with the saved model."""

from __future__ import annotations

import math
from typing import Any


def fit_summary(fit: Any) -> dict[str, Any]:
    """The JSON-ready summary of a :class:`~pneuid.identify.fit.ValveFit` stored with the model."""

    def clean(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    return {
        "runs": fit.stats["runs"], "validation_runs": fit.stats["validation_runs"],
        "samples": fit.stats["samples"], "iterations": fit.stats["iterations"], "status": fit.stats["status"],
        "residual_std_Pa": clean(fit.stats["residual_std_Pa"]),
        "delay_total_stderr_s": clean(fit.stats["delay_total_stderr_s"]),
        "nrmse": fit.nrmse, "validation_nrmse": fit.validation,
        "parameters": {p.name: {"value": p.value, "stderr": clean(p.stderr), "unit": p.unit,
                                "vary": p.vary, "at_bound": p.at_bound(1e-5)} for p in fit.params
                       if not p.name.startswith("p0.")},
        "warnings": list(fit.warnings),
        **({"adequate": fit.adequacy.adequate, "adequacy": fit.adequacy.summary()}
           if getattr(fit, "adequacy", None) is not None else {}),
    }


def _fmt_pm(v: float, e: float | None, scale: float = 1.0, fmt: str = ".3f") -> str:
    """``v ± e`` (scaled), or just v when there is no standard error."""
    if e is None or not math.isfinite(e):
        return f"{v * scale:{fmt}}"
    return f"{v * scale:{fmt}} ± {e * scale:{fmt}}"


def report_text(fit: Any) -> str:
    """The fit report of a :class:`~pneuid.identify.fit.ValveFit` as text."""
    m, p, st = fit.model, fit.params, fit.stats
    d, dm = m.degree
    lines = ["valve fit (pneuid fit-valve)", "=" * 28]
    lines.append(f"runs: {', '.join(st['runs'])}  ({st['samples']} chamber samples)"
                 + (f"; held out: {', '.join(st['validation_runs'])}" if st["validation_runs"] else ""))
    var = ("σ = √(1 − P_down/P_up), flow ∝ P_up (ISO 6358 structure)" if st["pressure_variable"] == "sqrt_ratio"
           else "the chamber pressure")
    lines.append(f"model: Bernstein polynomial, degree {d} in the command, {dm} in {var}; monotone in the command; "
                 f"{'delay + first-order lag' if st['lag'] else 'pure delay'}")
    lines.append(f"solver: IPOPT, Gauss–Newton Hessian, {st['iterations']} iterations in {len(st['windows'])} delay "
                 f"window(s), status {st['status']}, {st['time_s']:.1f} s; residual std {st['residual_std_Pa']:.0f} Pa")
    lines.append("")
    tau, lag = p["delay"], p["lag"]
    lines.append(f"delay τ            {_fmt_pm(tau.value, tau.stderr, 1e3)} ms")
    if st["lag"]:
        lines.append(f"lag T              {_fmt_pm(lag.value, lag.stderr, 1e3)} ms"
                     + (f"  [at {lag.at_bound(1e-5)}]" if lag.at_bound(1e-5) else ""))
    lines.append(f"effective τ + T    {_fmt_pm(m.delay_s, st['delay_total_stderr_s'], 1e3)} ms")
    lines.append("")
    lines.append(f"{'valve':<8} {'u_crack [V]':>16} {'u_sat [V]':>16} {'p range [kPa]':>16}")
    for j, vm in enumerate(m.valves):
        pc, ps = p[f"{vm.name}.u_crack"], p[f"{vm.name}.u_sat"]
        fc = f" [at {pc.at_bound(1e-5)}]" if pc.at_bound(1e-5) else ""
        fs = f" [at {ps.at_bound(1e-5)}]" if ps.at_bound(1e-5) else ""
        lines.append(f"{vm.name:<8} {_fmt_pm(pc.value, pc.stderr):>16}{fc} {_fmt_pm(ps.value, ps.stderr):>16}{fs} "
                     f"{vm.p_lo_Pa / 1e3:7.0f}–{vm.p_hi_Pa / 1e3:.0f}")
    lines.append("")
    zero_col = m.valves[0].variable == "sqrt_ratio"
    lines.append("Bernstein coefficients a_ik [g/s] ± stderr: flow at command node i and pressure node k "
                 "(a_0k = 0: no flow at cracking" + ("; a_i0 = 0: no flow without a pressure difference" if zero_col
                                                     else "") + "; '*': monotonicity bound active)")
    for j, vm in enumerate(m.valves):
        se = fit.coefficient_stderr(j)
        pnodes = vm.node_pressures()
        what = "σ nodes at P =" if vm.variable == "sqrt_ratio" else "pressure nodes"
        lines.append(f"  {vm.name}: {what} " + ", ".join(f"{x / 1e3:.0f}" for x in pnodes) + " kPa")
        for i in range(1, d + 1):
            u_node = vm.u_crack_V + i / d * (vm.u_sat_V - vm.u_crack_V)
            cells = []
            for k in range(dm + 1):
                par = p[f"{vm.name}.d{i}{k}"]
                if not par.vary:
                    cells.append(f"{vm.coefficients[i, k] * 1e3:8.4f}   (fixed)")
                    continue
                flag = "*" if par.at_bound(1e-5) else " "
                cells.append(f"{vm.coefficients[i, k] * 1e3:8.4f} ± {se[i, k] * 1e3:6.4f}{flag}")
            lines.append(f"    i={i} (u={u_node:5.2f} V) " + "  ".join(cells))
    lines.append("")
    lines.append("NRMSE of the simulated pressure (RMS error / range of the measured pressure):")
    for name, v in fit.nrmse.items():
        lines.append(f"  {name:<16} p1 {v['p1'] * 100:6.2f} %   p2 {v['p2'] * 100:6.2f} %   "
                     f"(rms {fit.rms_Pa[name]['p1']:.0f} / {fit.rms_Pa[name]['p2']:.0f} Pa)")
    for name, v in fit.validation.items():
        lines.append(f"  {name:<16} p1 {v['p1'] * 100:6.2f} %   p2 {v['p2'] * 100:6.2f} %   "
                     f"(rms {fit.rms_Pa[name]['p1']:.0f} / {fit.rms_Pa[name]['p2']:.0f} Pa)  [held out]")
    lines.append("")
    lines.append("standard errors: the largest of σ̂²(JᵀJ)⁻¹, a batch-means estimate and σ̂²τ_int(JᵀJ)⁻¹ (the "
                 f"residuals' correlation time τ_int {fit.stats.get('tau_int', 1.0):.0f} samples) for correlated "
                 "residuals; "
                 "they do not include the bias of the model's mismatch with the real valves")
    if fit.warnings:
        lines.append("")
        lines.append("warnings:")
        lines += [f"  - {w}" for w in fit.warnings]
    ad = getattr(fit, "adequacy", None)
    if ad is not None:
        lines += ["", *ad.report_lines(), "", ad.block()]
    return "\n".join(lines)
