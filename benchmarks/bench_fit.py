"""Speed of the valve fit: pneuid's compiled sensitivities + IPOPT Gauss–Newton vs scipy's least_squares.

Both solve the same output-error problem (the same compiled chamber model, the same scaled
parameters, bounds, first guess and data): pneuid with the exact Jacobian from CasADi's forward
sensitivities (one sweep per iterate) and a Gauss–Newton Hessian in IPOPT; scipy's
``least_squares`` (trust-region reflective) with a finite-difference Jacobian ('2-point', one
residual evaluation per free parameter per Jacobian). The data are runs simulated by the
identification model itself at 5 kHz with 200 Pa sensor noise, so both must find the same optimum;
the table gives the time of the first guess (checks + equation-error linear least squares, the
floor any fit pays), of the output-error stage (IPOPT + standard errors), of the whole
``fit_valve``, iterations / residual evaluations, and how
far apart the two solutions are in units of the reported standard errors. The sample counts are
per run (two chambers each).

Usage: ``python benchmarks/bench_fit.py [--quick] [--scipy-max N]``; or ``run(quick)`` from Python.
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from pneuid.config import PlantConfig
from pneuid.identify.fit import fit_valve, prepare_fit
from pneuid.identify.oe import P_SCALE, window_bounds
from pneuid.identify.synth import excitation, perturbed, plant_valve_model, simulate_model_run

DT = 2.0e-4
"""Sample time of the benchmark runs (5 kHz, like the bench logs) [s]."""


def make_run(n_samples: int, seed: int = 0) -> Any:
    """A run of ``n_samples`` simulated by a plant-like identification model, 200 Pa noise."""
    cfg = PlantConfig()
    truth = perturbed(plant_valve_model(cfg, (3, 3)), seed=1, transport_delay_s=0.00813, lag_s=0.0021)
    u = excitation(n_samples * DT, DT, seed=seed)
    return simulate_model_run(truth, u, DT, p0=(cfg.p_ambient, cfg.p_ambient), noise_Pa=200.0, seed=seed)


def time_pneuid(run: Any) -> dict[str, Any]:
    """Time ``fit_valve`` end to end and its output-error stage (from the progress events)."""
    marks: dict[str, float] = {}

    def progress(p: Any) -> None:
        if p.stage == "equation-error" and p.message.startswith("first guess"):
            marks["oe_start"] = time.perf_counter()
        if p.stage == "done":
            marks["end"] = time.perf_counter()

    t0 = time.perf_counter()
    fit = fit_valve([run], progress=progress)
    total = time.perf_counter() - t0
    return {"fit": fit, "total_s": total, "oe_s": marks["end"] - marks["oe_start"], "ee_s": marks["oe_start"] - t0,
            "iterations": fit.stats["iterations"], "cost": 0.5 * (fit.stats["residual_std_Pa"] / P_SCALE) ** 2}


def time_scipy(run: Any, max_nfev: int | None = None) -> dict[str, Any]:
    """Solve the same problem from the same first guess with ``least_squares`` and a 2-point FD Jacobian."""
    setup = prepare_fit([run])
    prob = setup.problem
    params = prob.params
    free = [params[prob.names[i]] for i in prob.free]
    lb = np.array([(p.min - r) / p.scale for p, r in zip(free, prob.ref)])
    ub = np.array([(p.max - r) / p.scale for p, r in zip(free, prob.ref)])
    theta0 = np.array([p.value for p in params])
    window, lo, hi = window_bounds(params["delay"].value, prob.segs, params["delay"].max)
    prob.window = window
    k_tau = next(k for k, i in enumerate(prob.free) if prob.names[i] == "delay")
    lb[k_tau], ub[k_tau] = lo / free[k_tau].scale, hi / free[k_tau].scale
    x0 = np.clip(prob.xi(theta0), lb + 1e-9, ub - 1e-9)
    w = 1.0 / (P_SCALE * math.sqrt(prob.n_total))

    def residuals(xi: np.ndarray) -> np.ndarray:
        return np.concatenate(prob.residuals(xi)) * w

    t0 = time.perf_counter()
    sol = least_squares(residuals, x0, jac="2-point", bounds=(lb, ub), method="trf", x_scale=1.0,
                        ftol=1e-10, xtol=1e-10, gtol=1e-10, max_nfev=max_nfev)
    elapsed = time.perf_counter() - t0
    return {"theta": prob.theta(sol.x), "names": prob.names, "time_s": elapsed, "nfev": int(sol.nfev),
            "njev": int(sol.njev or 0), "cost": float(sol.cost), "status": int(sol.status)}


def compare(fit: Any, sp: dict[str, Any]) -> float:
    """Largest |θ_scipy − θ_pneuid| over the free parameters, in units of pneuid's standard errors."""
    worst = 0.0
    for name, value in zip(sp["names"], sp["theta"]):
        p = fit.params[name]
        if p.vary and p.stderr is not None and math.isfinite(p.stderr) and p.stderr > 0:
            worst = max(worst, abs(value - p.value) / p.stderr)
    return worst


def run(quick: bool = True, scipy_max: int | None = None) -> list[dict[str, Any]]:
    """The benchmark table, one dict per sample count.

    Parameters
    ----------
    quick : bool
        10⁴ and 3·10⁴ samples (a minute); otherwise 10⁴, 10⁵ and 10⁶ (several minutes).
    scipy_max : int, optional
        Largest sample count scipy is run at (default: all in quick mode, 10⁵ otherwise: at 10⁶
        samples a finite-difference Jacobian costs ~40 simulations of 2·10⁶ chamber samples).

    Returns
    -------
    list of dict
        ``samples``, ``first_guess_ls_s`` (checks + the equation-error linear least squares, the
        floor), ``pneuid_oe_s`` (output error + standard errors), ``pneuid_total_s``,
        ``pneuid_iterations``, ``scipy_s``, ``scipy_nfev``, ``speedup`` (scipy / pneuid output
        error), ``cost_pneuid``, ``cost_scipy``, ``max_diff_stderr``.
    """
    sizes = [10_000, 30_000] if quick else [10_000, 100_000, 1_000_000]
    limit = scipy_max if scipy_max is not None else (max(sizes) if quick else 100_000)
    rows = []
    for n in sizes:
        data = make_run(n)
        pn = time_pneuid(data)
        row: dict[str, Any] = {"samples": n, "first_guess_ls_s": pn["ee_s"], "pneuid_oe_s": pn["oe_s"],
                               "pneuid_total_s": pn["total_s"],
                               "pneuid_iterations": pn["iterations"], "cost_pneuid": pn["cost"]}
        if n <= limit:
            sp = time_scipy(data)
            row.update({"scipy_s": sp["time_s"], "scipy_nfev": sp["nfev"], "cost_scipy": sp["cost"],
                        "speedup": sp["time_s"] / pn["oe_s"], "max_diff_stderr": compare(pn["fit"], sp)})
        rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]]) -> str:
    """The rows as a text table."""
    head = (f"{'samples':>9} {'1st guess [s]':>13} {'pneuid OE [s]':>13} {'fit total [s]':>13} {'iters':>5} {'scipy FD [s]':>12} "
            f"{'nfev':>6} {'speedup':>8} {'Δθ/σ':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        sp = (f"{r['scipy_s']:12.1f} {r['scipy_nfev']:6d} {r['speedup']:7.1f}× {r['max_diff_stderr']:6.3f}"
              if "scipy_s" in r else f"{'—':>12} {'—':>6} {'—':>8} {'—':>6}")
        lines.append(f"{r['samples']:9d} {r['first_guess_ls_s']:13.2f} {r['pneuid_oe_s']:13.2f} {r['pneuid_total_s']:13.2f} "
                     f"{r['pneuid_iterations']:5d} {sp}")
    if len(rows) >= 2:
        a, b = rows[0], rows[-1]
        slope = math.log(b["pneuid_oe_s"] / a["pneuid_oe_s"]) / math.log(b["samples"] / a["samples"])
        lines.append(f"pneuid output-error time grows as N^{slope:.2f} from {a['samples']} to {b['samples']} samples")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="10^4 and 3·10^4 samples only")
    ap.add_argument("--scipy-max", type=int, default=None, help="largest sample count for scipy")
    args = ap.parse_args()
    print(format_table(run(args.quick, args.scipy_max)))


if __name__ == "__main__":
    main()
