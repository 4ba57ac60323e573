"""Identification that knows when it is wrong (issue 20, docs/design.md §5.6): residual analysis, the
adequacy verdict, the covariance for correlated residuals, and the verdict read back by tune/robustness/learn.

The residual tests here run on signals of known structure (white noise, a residual that is a filtered
input, a coloured residual independent of the input), so each verdict has a known right answer.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pneuid.identify.adequacy import (THRESHOLDS, Z99, assess, correlation_pairs, hac_covariance, integrated_time,
                                      plot_residual_tests, residual_test)
from pneuid.identify.verdict import inadequacy, warning


def _ar1(n: int, a: float, rng: np.random.Generator) -> np.ndarray:
    w = rng.normal(size=n) * math.sqrt(1 - a * a)
    out = np.empty(n)
    x = rng.normal()
    for k in range(n):
        x = a * x + w[k]
        out[k] = x
    return out


def _inputs(n: int, rng: np.random.Generator) -> np.ndarray:
    # Two held random levels (as valve commands are): coloured inputs.
    hold = 20
    return np.repeat(rng.uniform(0, 10, size=(n // hold + 1, 2)), hold, axis=0)[:n]


def test_white_residual_is_white_and_independent() -> None:
    rng = np.random.default_rng(1)
    n = 8000
    t = residual_test("p1", [(rng.normal(size=n), _inputs(n, rng))], ("a", "b"), 40)
    assert t.band == pytest.approx(Z99 / math.sqrt(n))
    assert t.white and t.independent
    # White: ρ(0) = 1, the rest inside the band but for what chance allows, τ_int ≈ 1.
    assert t.auto[0] == pytest.approx(1.0)
    assert t.auto_outside <= t.allowed_auto and t.tau_int < 1.5
    # The band of ρ_εu for a white residual is the white band, whatever the input's colour.
    assert np.allclose(t.cross_band, t.band, rtol=0.15)


def test_residual_that_is_a_filtered_input_is_not_independent() -> None:
    rng = np.random.default_rng(2)
    n = 8000
    u = _inputs(n, rng)
    # The model missed a path: the residual carries the first input 3 samples late.
    e = 0.5 * (np.r_[np.zeros(3), u[:-3, 0]] - u[:, 0].mean()) + rng.normal(size=n)
    t = residual_test("x", [(e, u)], ("a", "b"), 40)
    assert not t.independent
    name, lag, rho, band = t.worst_dependence()
    assert name == "a" and abs(rho) > 0.3 and abs(rho) > band
    ad = assess([t], {"r": {"x": 0.03}}, {}, ("x",))
    assert not ad.adequate
    assert any("depends on the input a" in r for r in ad.reasons)
    # The same dependence at 0.5 % of the range is a note, not a verdict.
    small = assess([t], {"r": {"x": 0.005}}, {}, ("x",))
    assert small.adequate and any("depends on the input a" in n for n in small.notes)


def test_coloured_residual_independent_of_the_inputs_is_not_white_but_independent() -> None:
    # An output-error fit has no noise model: coloured residuals are no defect by themselves; the band
    # of ρ_εu widens with the residual's and the input's colour (Bartlett), so chance stays within it.
    outside = []
    for seed in range(6):
        rng = np.random.default_rng(10 + seed)
        n = 6000
        t = residual_test("p2", [(_ar1(n, 0.95, rng), _inputs(n, rng))], ("a", "b"), 40)
        assert not t.white
        assert t.tau_int == pytest.approx((1 + 0.95) / (1 - 0.95), rel=0.4)
        outside.append(t.independent)
        # With the white band instead, the verdict would be wrong: ρ_εu strays far beyond ±2.58/√N.
        assert t.cross_band.min() > 2.0 * t.band
    assert sum(outside) >= 5, outside


def test_pieces_are_correlated_within_themselves_only() -> None:
    rng = np.random.default_rng(3)
    # Two stretches whose joint would fake a correlation at the seam: a step between them.
    e1, e2 = rng.normal(size=3000) + 5.0, rng.normal(size=3000) - 5.0
    u1, u2 = _inputs(3000, rng), _inputs(3000, rng)
    joined = residual_test("p1", [(np.r_[e1, e2], np.r_[u1, u2])], ("a", "b"), 30)
    apart = residual_test("p1", [(e1 - 5.0, u1), (e2 + 5.0, u2)], ("a", "b"), 30)
    assert not joined.white and apart.white and apart.n == 6000


def test_verdict_thresholds() -> None:
    rng = np.random.default_rng(4)
    t = residual_test("p1", [(rng.normal(size=4000), _inputs(4000, rng))], ("a", "b"), 30)
    ok = assess([t], {"r1": {"p1": 0.004}}, {"r2": {"p1": 0.007}}, ("p1",), n_params=20)
    assert ok.adequate and ok.reasons == () and ok.suggestions == ()
    assert ok.block().startswith("adequate = true")
    # Above 5 % fitted or held out; held out more than 1.5× the fitted above 2 %; a physical bound.
    bad = assess([t], {"r1": {"p1": 0.06}}, {}, ("p1",))
    assert not bad.adequate and "exceeds 5 %" in bad.reasons[0]
    bad = assess([t], {"r1": {"p1": 0.01}}, {"r2": {"p1": 0.03}}, ("p1",))
    assert not bad.adequate and "3.0× the fitted" in bad.reasons[0]
    # Eight times the fitted but below the 2 % floor: the bundled stage fit's position (0.92 % against 0.12 %).
    assert not assess([t], {"r1": {"p1": 0.0241}}, {"r2": {"p1": 0.0477}}, ("p1",)).adequate
    assert assess([t], {"r1": {"p1": 0.0012}}, {"r2": {"p1": 0.0092}}, ("p1",)).adequate
    bad = assess([t], {"r1": {"p1": 0.01}}, {}, ("p1",), at_bound=["polytropic_n = 1.4 [at max]"])
    assert not bad.adequate and "polytropic_n" in bad.reasons[0]
    # One block at the end: why, what to try (a richer run, a model option, --fix).
    block = bad.block()
    assert block.startswith("adequate = false") and "what to try:" in block
    assert "[friction]" in block and "[heat]" in block and "--fix" in block
    # Fewer independent samples than parameters: no standard error can be estimated.
    tc = residual_test("p1", [(_ar1(2000, 0.99, rng), _inputs(2000, rng))], ("a", "b"), 30)
    assert not assess([tc], {"r": {"p1": 0.02}}, {}, ("p1",), n_params=int(tc.n_eff) + 5).adequate
    assert assess([tc], {"r": {"p1": 0.005}}, {}, ("p1",), n_params=int(tc.n_eff) + 5).adequate
    d = bad.to_dict()
    assert d["adequate"] is False and d["thresholds"]["nrmse_max"] == THRESHOLDS.nrmse_max
    json.dumps(d)


def test_strongly_correlated_pairs_are_flagged_and_suggested() -> None:
    c = pd.DataFrame([[1.0, 0.97, 0.1], [0.97, 1.0, 0.99], [0.1, 0.99, 1.0]], index=list("abc"), columns=list("abc"))
    assert correlation_pairs(c) == [("a", "b", 0.97), ("b", "c", 0.99)]
    assert correlation_pairs(c, skip=[{"b", "c"}]) == [("a", "b", 0.97)]
    rng = np.random.default_rng(5)
    t = residual_test("p1", [(rng.normal(size=2000), _inputs(2000, rng))], ("a", "b"), 20)
    ad = assess([t], {"r": {"p1": 0.09}}, {}, ("p1",), correlation=c)
    assert "--fix c=VALUE" in "\n".join(ad.suggestions)
    assert any("b–c +0.990" in ln for ln in ad.report_lines())


def test_hac_covariance_covers_the_truth_with_coloured_errors() -> None:
    # A regression with AR(1) errors (a = 0.9, τ_int = 19): the white-noise covariance is about
    # √19 ≈ 4× too small; the Newey–West estimate gives z-scores of unit spread.
    z_white, z_hac = [], []
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        n = 1500
        X = np.c_[np.ones(n), _ar1(n, 0.9, rng)]
        e = _ar1(n, 0.9, rng)
        y = X @ np.array([1.0, 2.0]) + e
        beta, *_ = np.linalg.lstsq(X, y, rcond=None)
        r = y - X @ beta
        hinv = np.linalg.inv(X.T @ X)
        cov_w = float(r @ r) / (n - 2) * hinv
        cov_h, bw = hac_covariance([(r, X)], hinv)
        z_white.append((beta[1] - 2.0) / math.sqrt(cov_w[1, 1]))
        z_hac.append((beta[1] - 2.0) / math.sqrt(cov_h[1, 1]))
    rms_w, rms_h = float(np.sqrt(np.mean(np.square(z_white)))), float(np.sqrt(np.mean(np.square(z_hac))))
    assert rms_w > 2.5
    assert 0.7 < rms_h < 1.4, rms_h
    assert max(abs(z) for z in z_hac) < 3.5


def test_integrated_time_of_an_ar1() -> None:
    a = 0.8
    rho = a ** np.arange(200)
    assert integrated_time(rho) == pytest.approx((1 + a) / (1 - a), rel=0.05)
    assert integrated_time(np.r_[1.0, np.zeros(10)]) == 1.0


def test_plot_has_a_panel_per_output_and_input(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    tests = [residual_test(o, [(rng.normal(size=1000), _inputs(1000, rng))], ("a", "b"), 20) for o in ("p1", "p2")]
    path = plot_residual_tests(tests, tmp_path / "residuals.png", "test")
    assert path.is_file() and path.stat().st_size > 10_000


def test_verdict_is_read_from_every_written_file(tmp_path: Path) -> None:
    valve = tmp_path / "valve.json"
    valve.write_text(json.dumps({"format": "pneuid.valve_model", "fit": {
        "adequate": False, "adequacy": {"reasons": ["p1: held-out NRMSE 3.7 % is 3.4× the fitted 1.10 %"]}}}))
    assert inadequacy(valve).startswith("p1: held-out NRMSE 3.7 %")
    stage = tmp_path / "stage.json"
    stage.write_text(json.dumps({"format": "pneuid.stage_fit", "adequate": True}))
    assert inadequacy(stage) is None
    plant = tmp_path / "plant.toml"
    plant.write_text("# Plant identified by pneuid fit-stage\n# adequate = false\n# inadequate: x: NRMSE 42.6 %\n\n"
                     "[geometry]\nmass_kg = 13.96\n")
    assert inadequacy(plant) == "x: NRMSE 42.6 %"
    plain = tmp_path / "plain.toml"
    plain.write_text("[geometry]\nmass_kg = 10.0\n# adequate = true\n")
    assert inadequacy(plain) is None and inadequacy(tmp_path / "missing.toml") is None
    line = warning([None, plain, plant])
    assert line is not None and "\n" not in line and str(plant) in line and "adequate = false" in line
    assert warning([None, plain, stage]) is None


def test_tune_warns_before_any_work_on_an_inadequate_plant(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from pneuid.cli import main

    plant = tmp_path / "plant.toml"
    plant.write_text("# adequate = false\n# inadequate: x: NRMSE 42.6 % on run (fitted) exceeds 5 %\n\n"
                     "[geometry]\nmass_kg = 0.0\n")
    # A broken plant: tune stops on it at once, but the warning comes first.
    r = CliRunner().invoke(main, ["tune", "--valve", "plant", "--plant", str(plant), "--out",
                                  str(tmp_path / "c.toml")])
    assert r.exit_code == 1
    lines = r.output.splitlines()
    assert lines[0].startswith(f"warning: {plant}: the identified model is inadequate (adequate = false: x: NRMSE")
    assert "mass_kg" in lines[-1]


# --------------------------------------------------------------------------------------------------
# coverage of the fits' standard errors when the residuals are coloured
def _coloured_valve_fit(seed: int, a: float = 0.98, noise_Pa: float = 300.0, duration_s: float = 1.6):  # noqa: ANN202
    from pneuid.config import PlantConfig
    from pneuid.identify import fit_valve
    from pneuid.identify.synth import excitation, perturbed, plant_valve_model, simulate_model_run

    cfg = PlantConfig()
    truth = perturbed(plant_valve_model(cfg, (3, 3), x_range=(0.0, 0.9)), seed=1, transport_delay_s=0.00813,
                      lag_s=0.0021)
    run = simulate_model_run(truth, excitation(duration_s, 2.0e-4, seed=3), 2.0e-4, p0=(cfg.p_ambient, cfg.p_ambient))
    rng = np.random.default_rng(seed)
    for c in ("p1_Pa", "p2_Pa"):
        # AR(1) sensor noise of 300 Pa with a correlation time of (1 + a)/(1 − a) = 99 samples (20 ms).
        run.data[c] = run.data[c].to_numpy() + noise_Pa * _ar1(len(run.data), a, rng)
    fit = fit_valve([run], degree=(3, 3), variable_range=(0.0, 0.9))
    from pneuid.identify import basis

    want = {"delay": truth.transport_delay_s, "lag": truth.lag_s}
    d, m = truth.degree
    for vm in truth.valves:
        dl = basis.coefficients_to_increments(vm.coefficients).reshape(d, m + 1)
        for i in range(d):
            for k in range(1, m + 1):
                want[f"{vm.name}.d{i + 1}{k}"] = float(dl[i, k])
        want[f"{vm.name}.u_crack"] = vm.u_crack_V
    z = {n: (fit.params[n].value - v) / fit.params[n].stderr for n, v in want.items()
         if fit.params[n].stderr is not None and math.isfinite(fit.params[n].stderr) and fit.params[n].stderr > 0}
    return fit, z


class _Regression:
    """A linear least-squares problem in the interface of :func:`pneuid.identify.oe.information`."""

    def __init__(self, X: np.ndarray, r: np.ndarray) -> None:
        self.X, self.r, self.free, self.segs = X, r, list(range(X.shape[1])), [0]

    def theta(self, xi: np.ndarray) -> np.ndarray:
        return xi

    def seg_jacobian(self, j: int, th: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.r, self.X, np.eye(self.X.shape[1])


def test_fit_covariance_covers_the_truth_with_coloured_residuals() -> None:
    # The fits' own covariance (pneuid.identify.oe.information and covariance, which fit-valve uses) on a
    # regression whose errors are AR(1) with a = 0.98 (τ_int = 99 samples) and whose regressors are
    # slow: the batch means alone fall short (RMS z 1.32, max 3.1 over these seeds), the effective-sample
    # term covers (RMS z 1.03, max 2.7).
    from pneuid.identify.oe import covariance, information

    z_batch, z_rep = [], []
    for seed in range(30):
        rng = np.random.default_rng(200 + seed)
        n = 4000
        X = np.c_[np.ones(n), _ar1(n, 0.995, rng), _ar1(n, 0.99, rng)]
        y = X @ np.array([1.0, 2.0, -1.0]) + _ar1(n, 0.98, rng)
        beta, *_ = np.linalg.lstsq(X, y, rcond=None)
        info = information(_Regression(X, y - X @ beta), beta)
        cov_w, cov_b, _, extra = covariance(info, np.ones(3, dtype=bool))
        bm = np.linalg.inv(info.H) @ info.Omega @ np.linalg.inv(info.H)
        err = beta - np.array([1.0, 2.0, -1.0])
        z_batch += list(err / np.sqrt(np.maximum(np.diag(bm), np.diag(cov_w))))
        z_rep += list(err / np.sqrt(np.maximum(np.diag(cov_b), np.diag(cov_w))))
        assert extra["tau_int"] > 20.0
    rms = lambda z: float(np.sqrt(np.mean(np.square(z))))  # noqa: E731
    assert rms(z_batch) > 1.2
    assert 0.5 < rms(z_rep) < 1.3 and max(abs(v) for v in z_rep) < 3.5, (rms(z_rep), max(map(abs, z_rep)))


@pytest.mark.slow
def test_valve_fit_standard_errors_cover_the_truth_with_coloured_noise() -> None:
    # One seed; the residuals are coloured (not white), independent of the inputs.
    fit, z = _coloured_valve_fit(seed=11)
    assert len(z) >= 40
    assert max(abs(v) for v in z.values()) <= 3.0, sorted(z.items(), key=lambda kv: -abs(kv[1]))[:3]
    ad = fit.adequacy
    assert all(not t.white for t in ad.tests) and all(t.independent for t in ad.tests)
    assert ad.adequate, ad.reasons


@pytest.mark.slow
def test_valve_fit_coverage_over_seeds_with_coloured_noise() -> None:
    zs = np.concatenate([list(_coloured_valve_fit(seed)[1].values()) for seed in range(5)])
    # 5 seeds × ~44 parameters: |z| ≤ 3 but for a few (0.3 % for Gaussian errors), an RMS z-score near 1.
    assert np.mean(np.abs(zs) > 3.0) <= 0.02, np.sort(np.abs(zs))[-5:]
    assert 0.5 < float(np.sqrt(np.mean(zs**2))) < 1.5
