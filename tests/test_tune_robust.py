"""tune --robust: the margins held on corner plants at once (docs/design.md §9.7)."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.robustness import load_tolerances
from pneuid.tuning import tuner, verify
from pneuid.tuning.model import DesignModel
from pneuid.tuning.result import DB_TOL, PM_TOL_DEG
from pneuid.tuning.spec import RobustSpec, preset, spec_from_dict

TOL = "[valve_delay_s]\nabs = [0.0, 0.002]\n[mass_kg]\nrel = 0.2\n"
"""2 ms more delay at most, ±20 % mass: enough to take the nominal case-1 design below its gain margins."""
ROBUST = RobustSpec(inline=(("valve_delay_s", (("abs", (0.0, 0.002)),)), ("mass_kg", (("rel", 0.2),))))
N = 2


@pytest.fixture(scope="module")
def designs() -> tuple[tuner.TuneResult, tuner.TuneResult]:
    spec = replace(preset("case1"), n_starts=N)
    plant = PlantConfig()
    return tuner.tune(plant, None, spec), tuner.tune(plant, None, replace(spec, robust=ROBUST))


def _on_corners(res: tuner.TuneResult) -> dict[str, tuple[dict, dict]]:
    """Each corner's pressure and position verification of ``res``'s controller (the tuner's verify functions)."""
    s = res.spec
    return {lab: (verify.verify_pressure(cm, s.pressure, s.predictor),
                  verify.verify_position(cm, s.position, s.pressure, s.predictor))
            for lab, cm in tuner.corner_models(PlantConfig(), None, ROBUST)}


def test_nominal_design_misses_a_corner_the_robust_design_holds(
        designs: tuple[tuner.TuneResult, tuner.TuneResult]) -> None:
    nominal, robust = designs
    assert nominal.status == "ok"
    pt, xt = nominal.tune_spec.pressure, nominal.tune_spec.position
    nom = _on_corners(nominal)
    assert set(nom) == {"valve_delay_s low", "valve_delay_s high", "mass_kg low", "mass_kg high", "all low",
                        "all high"}
    # the longer delay costs the nominal design more than the 0.2 dB tolerance of both gain margins
    vp, vx = nom["valve_delay_s high"]
    assert vp["pressure1"]["gain_margin_db"] < pt.gain_margin_db - 1.0
    assert vx["gain_margin_db"] < xt.gain_margin_db - 1.0
    assert nom["mass_kg low"][1]["gain_margin_db"] < xt.gain_margin_db - 1.0

    assert robust.status == "ok" and robust.pressure.status == "ok" and robust.position.status == "ok"
    for lab, (vp, vx) in _on_corners(robust).items():
        for i in (1, 2):
            d = vp[f"pressure{i}"]
            assert d["stable"], lab
            assert d["gain_margin_db"] >= pt.gain_margin_db - DB_TOL, lab
            assert d["phase_margin_deg"] >= pt.phase_margin_deg - PM_TOL_DEG, lab
            assert d["max_sensitivity_db"] <= pt.max_sensitivity_db + DB_TOL, lab
        assert vx["stable"], lab
        assert vx["gain_margin_db"] >= xt.gain_margin_db - DB_TOL, lab
        assert vx["phase_margin_deg"] >= xt.phase_margin_deg - PM_TOL_DEG, lab
    # the worst-case bandwidth is bought with nominal bandwidth
    rp, rx = robust.pressure.reached, robust.position.reached
    assert rp["robust"]["worst_bandwidth_90_hz"] <= rp["bandwidth_90_hz"]
    assert rp["robust"]["worst_bandwidth_90_hz"] <= nominal.pressure.reached["bandwidth_90_hz"]
    assert rx["robust"]["worst_gain_crossover_hz"] <= nominal.position.reached["gain_crossover_hz"]


def test_achieved_names_the_worst_corner(designs: tuple[tuner.TuneResult, tuner.TuneResult],
                                         tmp_path: Path) -> None:
    nominal, robust = designs
    assert "robust" not in nominal.spec.achieved
    path = robust.save(tmp_path / "c.toml")
    ach = tomllib.loads(path.read_text())["achieved"]
    assert ach["status"] == "ok"
    assert ach["robust"]["corners"][-2:] == ["all low", "all high"]
    # the mass changes only the mechanics and the low delay end is the nominal one: the pressure NLP
    # holds the one corner whose pressure plant differs
    assert ach["robust"]["pressure_corners"] == ["valve_delay_s high"]
    dm, hi = ach["design_model"], ach["robust"]["design_models"]["all high"]
    assert hi["delay_s"] == [pytest.approx(d + 0.002) for d in dm["delay_s"]]
    assert hi["mass_kg"] == pytest.approx(1.2 * dm["mass_kg"])
    pr = ach["pressure"]["robust"]
    assert pr["worst_gain_margin_db_corner"] == "valve_delay_s high"
    worst = pr["corners"]["valve_delay_s high"]
    assert pr["worst_gain_margin_db"] == min(worst["pressure1"]["gain_margin_db"], worst["pressure2"]["gain_margin_db"])
    assert ach["pressure"]["bandwidth_90_hz"] == pytest.approx(robust.pressure.reached["bandwidth_90_hz"])
    xr = ach["position"]["robust"]
    assert set(xr["corners"]) == set(ach["robust"]["corners"])
    assert xr["worst_gain_margin_db"] == min(c["gain_margin_db"] for c in xr["corners"].values())
    assert xr["all_stable"] is True
    # the printed report shows the worst corner beside the nominal values, named by its corner
    text = robust.report()
    gm_row = next(line for line in text.splitlines() if "worst" in line and "pressure gain margin" in line)
    assert "[valve_delay_s high]" in gm_row and f"{pr['worst_gain_margin_db']:.2f}" in gm_row
    assert gm_row.rstrip().endswith("yes")
    assert "pressure gain margin [" not in nominal.report()


def test_robust_spec_key_is_parsed_and_checked(tmp_path: Path) -> None:
    src = str(tmp_path / "spec.toml")
    s = spec_from_dict({"preset": "case1", "robust": {"tolerances": "tol.toml", "corners": 3}}, src)
    assert s.robust == RobustSpec(str(tmp_path / "tol.toml"), (), 3)
    s = spec_from_dict({"robust": {"tolerances": {"mass_kg": {"rel": 0.2}, "valve_delay_s": {"abs": [0.0, 0.002]}}}},
                       src)
    assert s.robust is not None and s.robust.corners == "all"
    assert s.robust.tolerance_tables() == {"mass_kg": {"rel": 0.2}, "valve_delay_s": {"abs": [0.0, 0.002]}}
    assert spec_from_dict({"preset": "case1"}, src).robust is None
    for table, key in (({"tolerances": "t.toml", "corners": 0}, "robust.corners"),
                       ({"tolerances": "t.toml", "corners": "some"}, "robust.corners"),
                       ({"corners": 2}, "robust.tolerances"),
                       ({"tolerances": 3}, "robust.tolerances"),
                       ({"tolerances": "t.toml", "sigma": 2}, "robust.sigma")):
        with pytest.raises(InputError) as exc:
            spec_from_dict({"robust": table}, src)
        assert exc.value.field == key
    # inline tables go through the tolerance reader: its errors name the key
    bad = replace(ROBUST, inline=(("mass_kg", (("rel", -0.1),)),))
    with pytest.raises(InputError, match=r"\[mass_kg\]\.rel"):
        tuner.corner_models(PlantConfig(), None, bad)
    # a ready design model has no plant to perturb
    with pytest.raises(InputError, match="PlantConfig"):
        tuner.tune(DesignModel.from_plant(PlantConfig()), None, replace(preset("case1"), robust=ROBUST))


def test_a_number_of_corners_takes_the_extremes_first(tmp_path: Path) -> None:
    (tmp_path / "tol.toml").write_text(TOL)
    ranges = load_tolerances(tmp_path / "tol.toml", PlantConfig())
    labels = [lab for lab, _ in tuner.robust_corners(ranges, 3)]
    assert labels == ["all high", "all low", "valve_delay_s high"]
    assert len(tuner.robust_corners(ranges, "all")) == 6
    models = dict(tuner.corner_models(PlantConfig(), None, RobustSpec(str(tmp_path / "tol.toml"), (), 3)))
    nom = DesignModel.from_plant(PlantConfig())
    assert models["all high"].pressure[0].delay_s == pytest.approx(nom.pressure[0].delay_s + 0.002)
    assert models["all high"].mech.mass_kg == pytest.approx(1.2 * nom.mech.mass_kg)
    assert models["valve_delay_s high"].mech.mass_kg == pytest.approx(nom.mech.mass_kg)


def test_cli_robust_flag_end_to_end(tmp_path: Path) -> None:
    (tmp_path / "tol.toml").write_text(TOL)
    out = tmp_path / "c.toml"
    r = CliRunner().invoke(main, ["tune", "--valve", "plant", "--preset", "case1", "--starts", "1", "--robust",
                                  str(tmp_path / "tol.toml"), "--corners", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    ach = tomllib.loads(out.read_text())["achieved"]
    assert ach["robust"]["corners"] == ["all high", "all low"]
    assert ach["status"] == "ok"
    assert ach["position"]["robust"]["worst_gain_margin_db"] >= 7.0 - DB_TOL
    r = CliRunner().invoke(main, ["tune", "--valve", "plant", "--corners", "2", "--out", str(tmp_path / "d.toml")])
    assert r.exit_code == 1 and "--corners" in r.output
