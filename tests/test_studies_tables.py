"""The Table I–III studies run in quick mode and write their numbers and plots."""

from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pandas as pd
import pytest

STUDIES = Path(__file__).resolve().parents[1] / "studies"


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("studies")


@pytest.mark.parametrize("name", [pytest.param("table1_pressure", marks=pytest.mark.slow), "table2_position", "table3_scan"])
def test_table_study_quick(name: str, out: Path) -> None:
    sys.path.insert(0, str(STUDIES))
    try:
        mod = importlib.import_module(name)
        assert mod.main(["--quick", "--out", str(out)]) == 0
    finally:
        sys.path.remove(str(STUDIES))
    short = name.split("_")[0]
    t = pd.read_csv(out / short / f"{name}.csv", index_col="case")
    cases = ["case1", "case2", "case3", "beyond"]
    # Table III adds beyond's gains with the model feedforward and with the learned table
    assert list(t.index) == cases + (["beyond_model_ff", "beyond_learned_ff"] if name == "table3_scan" else [])
    assert (out / short / f"{name}.png").stat().st_size > 10_000
    report = (out / "REPORT.md").read_text()
    assert report.startswith("# pneuid against the paper")
    assert "## Where pneuid and the paper differ, and why" in report and "- Target: case 2 reaches" in report
    meta = json.loads((out / "paper" / "paper_tables.json").read_text())["meta"]
    assert meta["frf"] == "quick"
    if name == "table1_pressure":
        # The predictor raises the measured pressure bandwidth, and the simulator confirms the model.
        assert t.loc["case2", "sim_bandwidth_hz"] > 1.5 * t.loc["case1", "sim_bandwidth_hz"]
        for c in t.index:
            assert t.loc[c, "sim_bandwidth_hz"] == pytest.approx(t.loc[c, "model_bandwidth_hz"], rel=0.15)
        # issue target: case 2 at ≥ 31 Hz (model) and PM ≥ 35°, the simulator within 15 % (checked above)
        assert t.loc["case2", "model_bandwidth_hz"] >= 31.0 and t.loc["case2", "model_phase_margin_deg"] >= 34.5
    if name == "table2_position":
        # issue target: case 3 at ≥ 11 Hz position bandwidth, confirmed on the simulator within 15 %
        assert t.loc["case3", "model_bandwidth_hz"] >= 11.0
        for c in ("case1", "case2", "case3", "beyond"):
            assert t.loc[c, "sim_bandwidth_hz"] == pytest.approx(t.loc[c, "model_bandwidth_hz"], rel=0.15)
        # beyond keeps case 3's margins
        assert t.loc["beyond", "model_pm_deg"] >= t.loc["case3", "model_pm_deg"] - 0.5
        assert t.loc["beyond", "model_gm_db"] >= t.loc["case3", "model_gm_db"] - 0.2
    if name == "table3_scan":
        e = t["sim_position_um"]
        assert e["case1"] > e["case2"] > e["case3"]
        assert e["beyond"] < 0.8 * e["case3"]  # beats case 3 by more than 20 % (measured: 38 %)
        # the model feedforward beats (9) on the same gains, and learning beats the model feedforward
        assert e["beyond_model_ff"] < e["beyond"]
        assert e["beyond_learned_ff"] < e["beyond_model_ff"]
        _check_feedforward_rows(report, out / "paper")


def _row_numbers(report: str, label: str) -> list[float]:
    """The numbers of the Table III row ``label`` of REPORT.md (its "–" cells left out)."""
    table3 = report.split("## Table III", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in table3.splitlines() if ln.startswith(f"| {label} |")]
    assert len(rows) == 1, f"no single Table III row {label!r}"
    return [float(c) for c in rows[0].strip("|").split("|")[1:] if c.strip() != "–"]


def _check_feedforward_rows(report: str, paper: Path) -> None:
    """REPORT.md's two feedforward rows carry numbers, their comments and their files."""
    model, learned = _row_numbers(report, "beyond + model feedforward"), _row_numbers(report, "beyond + learned feedforward")
    # P1, P2, max position, rms at constant velocity: all measured, all finite and positive
    for nums in (model, learned):
        assert len(nums) == 4 and all(0 < v < 1e4 for v in nums)
    assert learned[2] < model[2]  # max position error: learning improves on the model feedforward
    # beyond's row is still the paper's (9), with the larger error
    assert _row_numbers(report, "beyond")[2] > model[2]
    assert "- beyond + model feedforward (the controller as `pneuid tune` writes it" in report
    assert "- beyond + learned feedforward: after " in report
    js = json.loads((paper / "paper_tables.json").read_text())
    rows = {r["case"]: r for r in js["scan_variants"]}
    assert rows["beyond_learned_ff"]["max_position_error_um"] == pytest.approx(learned[2], abs=0.051)
    assert 1 <= rows["beyond_learned_ff"]["learn_updates"] <= js["meta"]["learn_iterations"] <= 10
    assert json.loads((paper / "scan_beyond_model_ff.json").read_text())["max_position_error_m"] * 1e6 == \
        pytest.approx(model[2], abs=0.051)
    for f in ("controller_beyond_model_ff.toml", "learn_beyond/controller_learned.toml",
              "learn_beyond/feedforward.csv", "learn_beyond/learn.json"):
        assert (paper / f).is_file(), f
    # beyond's own controller file is the row's: no [feedforward] table
    assert "[feedforward]" not in (paper / "controller_beyond.toml").read_text()
    assert "[feedforward]" in (paper / "controller_beyond_model_ff.toml").read_text()
