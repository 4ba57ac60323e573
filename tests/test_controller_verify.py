"""A controller file is verified, not trusted (docs/design.md §9.8).

Its ``[achieved]`` claims are recomputed on the sampled design model, an unstable controller is
refused unless allowed, and the valve model and learned table it names are checked against the
checksums recorded when it was written.  Each test fails when its check is removed.
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig
from pneuid.control.cascade import LearnedFeedforward, load_controller
from pneuid.errors import InputError
from pneuid.io import read_toml, write_toml
from pneuid.tuning.check import ACHIEVED_TOLERANCES, verify_controller

PLANT = PlantConfig()


def test_tuned_controllers_pass_their_own_verification(tuned_presets: dict, tmp_path: Path) -> None:
    for name, res in tuned_presets.items():
        path = res.save(tmp_path / f"{name}.toml")
        spec = load_controller(path)
        assert spec.achieved["pressure"]["pressure1"]["phase_margin_deg"] > 30.0  # there is a claim to check
        assert verify_controller(spec, PLANT, path) == []  # valve_model = "plant": no checksum, no note


def test_tampered_achieved_is_refused_naming_the_key_and_both_values(tuned_presets: dict, tmp_path: Path) -> None:
    # The gains edited to ×1.7 (about 4.5° / 1.4 dB on the sampled loop), [achieved] edited to claim 60° / 12 dB.
    spec = tuned_presets["case3"].spec
    d = copy.deepcopy(spec.to_dict())  # to_dict shares [achieved] with the fixture's spec
    for i in (1, 2):
        d[f"pressure{i}"]["kp_1_s"] *= 1.7
        d[f"pressure{i}"]["ki_1_s2"] *= 1.7
        d["achieved"]["pressure"][f"pressure{i}"].update(phase_margin_deg=60.0, gain_margin_db=12.0)
    path = write_toml(tmp_path / "tampered.toml", d)
    with pytest.raises(InputError) as err:
        verify_controller(load_controller(path), PLANT, path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: achieved.pressure.pressure1.phase_margin_deg: claims 60.000 deg, the gains give")
    got = float(msg.split("the gains give ")[1].split(" deg")[0])
    assert 2.0 < got < 8.0
    out = tmp_path / "out"
    for args in (["simulate", "--controller", str(path), "--out", str(out)],
                 ["export", str(path), "--out", str(out)]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 1 and "claims 60.000 deg" in r.output, r.output
        assert "Traceback" not in r.output and not out.exists()


def test_a_claim_within_the_tolerances_passes_and_one_beyond_them_does_not(tuned_presets: dict,
                                                                           tmp_path: Path) -> None:
    spec = tuned_presets["case1"].spec
    ach = spec.achieved
    bw = ach["position"]["bandwidth_3db_hz"]
    for factor, ok in ((1.0 + 0.5 * ACHIEVED_TOLERANCES["Hz"], True), (1.0 + 2.0 * ACHIEVED_TOLERANCES["Hz"], False)):
        edited = replace(spec, achieved={**ach, "position": {**ach["position"], "bandwidth_3db_hz": bw * factor}})
        path = edited.save(tmp_path / "c.toml")
        if ok:
            assert verify_controller(load_controller(path), PLANT, path) == []
        else:
            with pytest.raises(InputError, match=r"achieved\.position\.bandwidth_3db_hz: claims .* Hz, the gains give"):
                verify_controller(load_controller(path), PLANT, path)
    gm = ach["position"]["gain_margin_db"]
    edited = replace(spec, achieved={**ach, "position": {**ach["position"], "gain_margin_db": gm + 0.3}})
    with pytest.raises(InputError, match=r"achieved\.position\.gain_margin_db"):
        verify_controller(edited, PLANT, "c.toml")


def test_an_unstable_controller_is_refused_unless_allowed(tuned_presets: dict, tmp_path: Path) -> None:
    spec = tuned_presets["case3"].spec
    g = spec.pressure[0]
    bad = replace(spec, pressure=(replace(g, kp=4 * g.kp, ki=4 * g.ki), spec.pressure[1]), achieved={})
    with pytest.raises(InputError, match="pressure loop 1 is unstable.*--allow-unstable"):
        verify_controller(bad, PLANT, "edited.toml")
    lines = verify_controller(bad, PLANT, "edited.toml", allow_unstable=True)
    assert lines and all(s.startswith("warning: edited.toml: ") for s in lines)
    assert any("pressure loop 1 is unstable" in s for s in lines)
    # robustness refuses it before any plant is studied (simulate and export: tests/test_controller_check.py)
    path = bad.save(tmp_path / "edited.toml")
    out = tmp_path / "rob"
    r = CliRunner().invoke(main, ["robustness", "--controller", str(path), "--samples", "0", "--jobs", "1",
                                  "--out", str(out)])
    assert r.exit_code == 1 and "pressure loop 1 is unstable" in r.output and not out.exists(), r.output


def _valve_file(folder: Path) -> Path:
    from pneuid.identify.synth import plant_valve_model

    return plant_valve_model(PLANT).save(folder / "valve.json")


def test_the_valve_model_is_recorded_by_checksum_and_a_changed_one_is_refused(tuned_presets: dict,
                                                                               tmp_path: Path) -> None:
    valve = _valve_file(tmp_path)
    path = replace(tuned_presets["case1"].spec, valve_model="valve.json").save(tmp_path / "c.toml")
    head = read_toml(path)["controller"]
    assert head["valve_model_sha256"] == hashlib.sha256(valve.read_bytes()).hexdigest()
    assert load_controller(path).valve_model_sha256 == head["valve_model_sha256"]
    valve.write_text(valve.read_text().replace("0.", "0.0", 1))  # the valve refitted after tuning
    with pytest.raises(InputError) as err:
        load_controller(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: controller.valve_model_sha256: the valve model {valve} was changed")
    assert head["valve_model_sha256"] in msg and hashlib.sha256(valve.read_bytes()).hexdigest() in msg
    r = CliRunner().invoke(main, ["simulate", "--controller", str(path)])
    assert r.exit_code == 1 and "was changed" in r.output and "Traceback" not in r.output


def test_a_file_written_before_checksums_loads_with_one_note(tuned_presets: dict, tmp_path: Path) -> None:
    _valve_file(tmp_path)
    spec = replace(tuned_presets["case1"].spec, valve_model="valve.json", achieved={})
    d = spec.to_dict()  # as the files were written before: no valve_model_sha256
    assert "valve_model_sha256" not in d["controller"]
    path = write_toml(tmp_path / "old.toml", d)
    old = load_controller(path)
    assert old.valve_model_sha256 is None
    lines = verify_controller(old, PLANT, path)
    assert len(lines) == 1 and lines[0].startswith(f"note: {path}: no controller.valve_model_sha256")


def test_a_changed_learned_table_is_refused(tuned_presets: dict, tmp_path: Path) -> None:
    values = tuple(float(v) for v in np.sin(np.arange(50) / 7.0))
    spec = replace(tuned_presets["case1"].spec, learned=LearnedFeedforward("feedforward.csv", values))
    table = tmp_path / "feedforward.csv"

    def write(v: tuple[float, ...]) -> None:
        table.write_text("time_s,f_learn_N\n" + "".join(f"{k * 1e-3!r},{x!r}\n" for k, x in enumerate(v)))

    write(values)
    path = spec.save(tmp_path / "c.toml")
    assert load_controller(path).learned.values == values
    write(values[:10] + (values[10] + 0.5,) + values[11:])
    with pytest.raises(InputError, match=r"learned\.sha256: .*feedforward\.csv was changed since .* hash to [0-9a-f]+, "
                                         r"the file records [0-9a-f]+"):
        load_controller(path)
