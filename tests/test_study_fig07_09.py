"""The Sec. III study (Fig. 7-9) runs in quick mode and writes its table, claims and figures."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

STUDY = Path(__file__).resolve().parents[1] / "studies" / "fig07_09_msp_analysis.py"
CASE_KEYS = {
    "label",
    "structure",
    "K",
    "eps_rad_s",
    "stable",
    "overshoot_pct",
    "steady_state_disturbance_error",
    "minus90_bandwidth_Hz",
}


@pytest.fixture(scope="module")
def study_out(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("fig07_09_msp_analysis", STUDY)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up while the file executes
    spec.loader.exec_module(mod)
    out = tmp_path_factory.mktemp("fig07_09")
    assert mod.main(["--quick", "--out", str(out)]) == 0
    return out


def test_writes_json_with_the_contract_keys(study_out):
    data = json.loads((study_out / "msp_analysis.json").read_text())
    assert data["tau_s"] == 0.01
    w = 2 * math.pi * 20
    assert data["kp"] == pytest.approx(2 * w) and data["ki"] == pytest.approx(w * w)
    cases = data["cases"]
    assert len(cases) == 10  # none, Smith, 5 K values, 4 eps values with (K = 1, eps = 2 pi) shared
    for c in cases:
        assert CASE_KEYS <= set(c)
        assert c["structure"] in {"none", "smith", "msp"}
        if c["structure"] == "msp":
            assert c["K"] is not None and c["eps_rad_s"] is not None
        else:
            assert c["K"] is None and c["eps_rad_s"] is None
        if not c["stable"]:
            assert c["overshoot_pct"] is None and c["minus90_bandwidth_Hz"] is None


def test_physically_required_values(study_out):
    cases = json.loads((study_out / "msp_analysis.json").read_text())["cases"]
    by = {c["structure"]: c for c in cases if c["structure"] != "msp"}
    assert by["none"]["stable"] is False
    smith = by["smith"]
    assert smith["stable"] is True
    assert smith["steady_state_disturbance_error"] == pytest.approx(0.01, rel=1e-6)
    assert smith["overshoot_pct"] == pytest.approx(100 * math.exp(-2), rel=1e-3)  # y0(t - tau), peak 1 + e^-2
    for c in cases:
        if c["structure"] == "msp" and c["stable"]:
            assert abs(c["steady_state_disturbance_error"]) < 1e-12
            assert 0 < c["minus90_bandwidth_Hz"] < 100


def test_stable_k_boundary_separates_the_cases(study_out):
    data = json.loads((study_out / "msp_analysis.json").read_text())
    k_min = data["stable_K_boundary"]["K_min"]
    for c in data["cases"]:
        if c["structure"] == "msp" and c["eps_rad_s"] == pytest.approx(2 * math.pi):
            assert c["stable"] is (c["K"] >= k_min)


def test_writes_claims_and_figures(study_out):
    text = (study_out / "claims.md").read_text()
    assert "Verdict" in text and "K = 0.05" in text
    for name in ("fig07_step_reference.png", "fig08_step_disturbance.png", "fig09_bode_y_over_r.png"):
        assert (study_out / name).stat().st_size > 10_000
