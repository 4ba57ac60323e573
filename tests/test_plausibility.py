"""Physical plausibility (pneuid.plausibility), the CSV formats of the run loader, and the identification slips.

Each test triggers one check and fails when that check is removed.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from pneuid.config import PlantConfig, load_plant
from pneuid.data import RunMeta, load_run, save_run
from pneuid.errors import InputError
from pneuid.identify.synth import plant_valve_model
from pneuid.identify.valve_model import load_valve
from pneuid.plausibility import PlausibilityWarning
from pneuid.tuning.spec import load_spec

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
PA, PS = 101325.0, 501325.0
SIDECAR = {"conditions": {"p_supply_Pa": PS, "p_ambient_Pa": PA, "temperature_K": 293.15},
           "geometry": {"area_m2": 2.639e-4, "stroke_m": 0.1, "dead_volume_m3": 3e-6, "x_blocked_m": 0.0}}


def frame(n: int = 200, dt: float = 2e-4, lo: float = 1.2e5, hi: float = 4.8e5) -> pd.DataFrame:
    k = np.arange(n)
    return pd.DataFrame({
        "time_s": k * dt, "u1_in_V": 2.0 + np.sin(k), "u1_out_V": np.zeros(n), "u2_in_V": np.full(n, 1.0),
        "u2_out_V": np.full(n, 3.0), "p1_Pa": np.linspace(lo, hi, n), "p2_Pa": np.linspace(hi, lo, n)})


def write(tmp_path: Path, data: pd.DataFrame, sidecar: dict, stem: str = "run", fmt: str = "%r") -> Path:
    csv = tmp_path / f"{stem}.csv"
    csv.write_text(",".join(data.columns) + "\n" + "".join(
        ",".join(fmt % float(v) for v in row) + "\n" for row in data.itertuples(index=False)))
    (tmp_path / f"{stem}.toml").write_bytes(tomli_w.dumps(sidecar).encode())
    return csv


def sidecar_with(table: str, key: str, value: object) -> dict:
    s = copy.deepcopy(SIDECAR)
    s[table][key] = value
    return s


def no_warnings() -> warnings.catch_warnings:
    w = warnings.catch_warnings()
    w.__enter__()
    warnings.simplefilter("error")
    return w


# ---------------------------------------------------------------------------------------- the bundled files
def test_bundled_datasets_default_plant_and_fitted_model_pass_without_warnings(tmp_path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for stem in ("bench_01", "bench_02", "step_01", "free_01"):
            load_run(DATASETS / f"{stem}.csv")
        assert load_plant(DATASETS / "true_plant.toml") == load_plant()
        load_valve(plant_valve_model(PlantConfig()).save(tmp_path / "v.json"))
        for name in ("case1", "case2", "case3", "beyond"):
            load_spec(None, name)


# ---------------------------------------------------------------------------------------- sidecar: unit slips
@pytest.mark.parametrize(("table", "key", "value", "slip"), [
    ("geometry", "area_m2", 12.5, "looks like cm²"),
    ("geometry", "area_m2", 264.0, "looks like mm²"),
    ("geometry", "stroke_m", 100.0, "looks like mm"),
    ("geometry", "dead_volume_m3", 3.0, "looks like cm³"),
    ("conditions", "p_ambient_Pa", 1013.25, "looks like hPa"),
    ("conditions", "p_ambient_Pa", 101.325, "looks like kPa"),
    ("conditions", "p_ambient_Pa", 14.7, "looks like psi"),
    ("conditions", "p_ambient_Pa", 1.01325, "looks like bar"),
    ("conditions", "p_supply_Pa", 5.0, "looks like bar"),
    ("conditions", "temperature_K", 20.0, "looks like degrees Celsius"),
])
def test_sidecar_unit_slip_is_one_line_naming_file_key_value_and_slip(tmp_path: Path, table: str, key: str,
                                                                     value: float, slip: str) -> None:
    csv = write(tmp_path, frame(), sidecar_with(table, key, value))
    with pytest.raises(InputError) as err:
        load_run(csv)
    msg = str(err.value)
    assert err.value.source == str(csv.with_suffix(".toml")) and err.value.field == f"[{table}].{key}"
    assert f"{value:g}" in msg and slip in msg and "\n" not in msg


def test_borderline_sidecar_value_warns_and_accept_silences_it(tmp_path: Path) -> None:
    csv = write(tmp_path, frame(), sidecar_with("geometry", "area_m2", 5e-2))  # a 250 mm bore: possible, unusual
    with pytest.warns(PlausibilityWarning, match=r"\[geometry\]\.area_m2: 0\.05 is unusual"):
        load_run(csv)
    s = sidecar_with("geometry", "area_m2", 5e-2)
    s["plausibility"] = {"accept": ["area_m2"]}
    csv = write(tmp_path, frame(), s, "accepted")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        run = load_run(csv)
    assert run.meta.accept == ("area_m2",)
    again = load_run(save_run(run, None, tmp_path / "saved"))  # the accept list survives a save
    assert again.meta.accept == ("area_m2",)


def test_accept_waives_an_error_and_a_misspelt_accept_is_refused(tmp_path: Path) -> None:
    s = sidecar_with("geometry", "area_m2", 0.5)
    s["plausibility"] = {"accept": ["[geometry].area_m2"]}
    assert load_run(write(tmp_path, frame(), s)).meta.area_m2 == 0.5
    s["plausibility"] = {"accept": ["aera_m2"]}
    with pytest.raises(InputError, match=r"\[plausibility\]\.accept: 'aera_m2' names no plausibility check"):
        load_run(write(tmp_path, frame(), s, "typo"))


# ---------------------------------------------------------------------------------------- run: across columns
def test_gauge_supply_with_absolute_chambers_is_refused(tmp_path: Path) -> None:
    csv = write(tmp_path, frame(), sidecar_with("conditions", "p_supply_Pa", 4.0e5))
    with pytest.raises(InputError) as err:
        load_run(csv)
    assert "column p1_Pa" in err.value.field and "above p_supply_Pa" in err.value.problem
    assert "looks like gauge (absolute would be 501325 Pa)" in err.value.problem


def test_gauge_pressure_run_that_never_falls_below_half_ambient_is_refused(tmp_path: Path) -> None:
    data = frame(lo=1.6e5, hi=4.8e5)
    for c in ("p1_Pa", "p2_Pa"):
        data[c] -= PA  # gauge: 0.58..3.8 bar, never below half of ambient
    csv = write(tmp_path, data, SIDECAR)
    with pytest.raises(InputError) as err:
        load_run(csv)
    assert "below p_ambient_Pa" in err.value.problem and "looks like gauge pressure" in err.value.problem


def test_chamber_slightly_beyond_supply_warns(tmp_path: Path) -> None:
    csv = write(tmp_path, frame(hi=PS + 8e3), SIDECAR)
    with pytest.warns(PlausibilityWarning, match="above p_supply_Pa"):
        load_run(csv)


def test_time_in_milliseconds_is_refused(tmp_path: Path) -> None:
    csv = write(tmp_path, frame(dt=0.2), SIDECAR)  # 5 kHz written in ms
    with pytest.raises(InputError) as err:
        load_run(csv)
    assert err.value.field == "column time_s" and "looks like ms (0.0002 s)" in err.value.problem


def test_consistency_checks_can_be_accepted(tmp_path: Path) -> None:
    s = sidecar_with("conditions", "p_supply_Pa", 4.0e5)
    s["plausibility"] = {"accept": ["p1_Pa", "p2_Pa"]}
    assert load_run(write(tmp_path, frame(), s)).n_samples == 200


# ---------------------------------------------------------------------------------------- run: time precision
def test_epoch_timestamps_are_uniform(tmp_path: Path) -> None:
    data = frame(n=5000)
    data["time_s"] = 1.7e9 + data["time_s"]
    run = load_run(write(tmp_path, data, SIDECAR))
    assert run.n_samples == 5000


def test_microsecond_rounded_times_are_uniform_but_a_gap_is_not(tmp_path: Path) -> None:
    data = frame(n=3000, dt=1 / 3000)  # 333.33 µs printed to the µs
    csv = write(tmp_path, data, SIDECAR, fmt="%.6f")
    assert load_run(csv).n_samples == 3000
    csv = write(tmp_path, data.drop(index=1234).reset_index(drop=True), SIDECAR, "gap", fmt="%.6f")
    with pytest.raises(InputError, match=r"row 1235 \(line 1236\), column time_s: non-uniform time step"):
        load_run(csv)


def test_epoch_timestamps_with_a_gap_are_caught(tmp_path: Path) -> None:
    data = frame(n=500)
    data["time_s"] = 1.7e9 + data["time_s"]
    with pytest.raises(InputError, match="non-uniform time step"):
        load_run(write(tmp_path, data.drop(index=100).reset_index(drop=True), SIDECAR))


# ---------------------------------------------------------------------------------------- run: CSV formats
def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    for c in a.columns:
        np.testing.assert_array_equal(a[c].to_numpy(), b[c].to_numpy(), err_msg=c)


def test_semicolon_and_decimal_comma_files_are_read(tmp_path: Path) -> None:
    ref = load_run(write(tmp_path, frame(), SIDECAR)).data
    text = (tmp_path / "run.csv").read_text()
    for name, body in (("semi", text.replace(",", ";")),
                       ("semicomma", text.replace(",", ";").replace(".", ",")),
                       ("tab", text.replace(",", "\t"))):
        (tmp_path / f"{name}.csv").write_text(body)
        (tmp_path / f"{name}.toml").write_bytes(tomli_w.dumps(SIDECAR).encode())
        _same(load_run(tmp_path / f"{name}.csv").data, ref)


def test_decimal_commas_with_comma_separator_are_named(tmp_path: Path) -> None:
    write(tmp_path, frame(), SIDECAR)
    text = (tmp_path / "run.csv").read_text().splitlines()
    body = [text[0]] + [ln.replace(".", ",") for ln in text[1:]]
    (tmp_path / "run.csv").write_text("\n".join(body) + "\n")
    with pytest.raises(InputError, match="decimal commas in a ','-separated file"):
        load_run(tmp_path / "run.csv")


def test_comment_lines_are_skipped_and_lines_still_counted(tmp_path: Path) -> None:
    ref = load_run(write(tmp_path, frame(), SIDECAR)).data
    lines = (tmp_path / "run.csv").read_text().splitlines()
    text = ["# logged on the bench", "# operator: ab", lines[0], *lines[1:50], "# valve swap here", *lines[50:]]
    (tmp_path / "run.csv").write_text("\n".join(text) + "\n# end\n")
    _same(load_run(tmp_path / "run.csv").data, ref)
    text[60] = text[60].replace(text[60].split(",")[1], "abc", 1)  # data row 57, file line 61
    (tmp_path / "run.csv").write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match=r"row 57 \(line 61\), column u1_in_V: not a number: 'abc'"):
        load_run(tmp_path / "run.csv")


def test_fast_and_exact_readers_agree_on_bundled_logs() -> None:
    from pneuid import data as D

    path = DATASETS / "bench_02.csv"
    layout = D._layout(path.read_bytes(), path)
    table, _ = D._parse_fast(layout)
    fast = D._fast_columns(table)
    header, rows, _ = D._read_csv_cells(path, layout)
    for j, c in enumerate(header):
        exact = np.array([float(r[j]) for r in rows])
        np.testing.assert_array_equal(fast[c].view(np.int64), exact.view(np.int64))


# ---------------------------------------------------------------------------------------- plant, spec, valve model
@pytest.mark.parametrize(("section", "key", "value", "words"), [
    ("geometry", "bore_m", 20.0, "looks like mm"),
    ("geometry", "stroke_m", 100.0, "looks like mm"),
    ("geometry", "mass_kg", 10000.0, "looks like g"),
    ("timing", "valve_delay_s", 8.0, "looks like ms"),
    ("conditions", "p_ambient_Pa", 1013.25, "looks like hPa"),
    ("conditions", "temperature_K", 20.0, "degrees Celsius"),
])
def test_plant_unit_slips(tmp_path: Path, section: str, key: str, value: float, words: str) -> None:
    doc = PlantConfig().to_dict()
    doc[section][key] = value
    (tmp_path / "plant.toml").write_bytes(tomli_w.dumps(doc).encode())
    with pytest.raises(InputError) as err:
        load_plant(tmp_path / "plant.toml")
    assert err.value.field == f"{section}.{key}" and words in err.value.problem


def test_plant_valve_lag_in_ms_and_accept(tmp_path: Path) -> None:
    doc = PlantConfig().to_dict()
    doc["valves"][2]["lag_s"] = 2.0
    (tmp_path / "plant.toml").write_bytes(tomli_w.dumps(doc).encode())
    with pytest.raises(InputError, match=r"valves\[2\]\.lag_s: 2 is implausible.*looks like ms"):
        load_plant(tmp_path / "plant.toml")
    doc["valves"][2]["lag_s"] = 0.05
    doc["plausibility"] = {"accept": ["valves[2].lag_s"]}
    (tmp_path / "plant.toml").write_bytes(tomli_w.dumps(doc).encode())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant = load_plant(tmp_path / "plant.toml")
    assert plant.accept == ("valves[2].lag_s",) and load_plant(plant.save(tmp_path / "again.toml")) == plant


def test_spec_predictor_delay_in_ms_is_refused_and_borderline_warns(tmp_path: Path) -> None:
    p = tmp_path / "spec.toml"
    p.write_text('preset = "case3"\n[pressure]\ntau_n_s = 30.0\n')
    with pytest.raises(InputError, match=r"pressure\.tau_n_s: 30 is implausible.*looks like ms \(0\.03 s\)"):
        load_spec(p)
    p.write_text('preset = "case3"\n[pressure]\ntau_n_s = 0.2\n')
    with pytest.warns(PlausibilityWarning, match="tau_n_s"):
        load_spec(p)
    p.write_text('preset = "case3"\n[pressure]\ntau_n_s = 0.2\n[plausibility]\naccept = ["tau_n_s"]\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_spec(p).pressure.tau_n_s == 0.2


@pytest.mark.parametrize(("where", "value", "words"), [
    (("conditions", "p_supply_Pa"), 5.0, "looks like bar"),
    (("conditions", "p_ambient_Pa"), 1.01325, "looks like bar"),
    (("delay", "transport_s"), 8.0, "looks like ms"),
    (("conditions", "p_supply_Pa"), 90000.0, "must exceed p_ambient_Pa"),
])
def test_valve_model_implausible_conditions(tmp_path: Path, where: tuple, value: float, words: str) -> None:
    doc = plant_valve_model(PlantConfig()).to_dict()
    doc[where[0]][where[1]] = value
    (tmp_path / "v.json").write_text(json.dumps(doc))
    with pytest.raises(InputError) as err:
        load_valve(tmp_path / "v.json")
    assert words in err.value.problem and str(tmp_path / "v.json") in str(err.value)


def test_valve_model_pressure_range_in_bar_is_refused(tmp_path: Path) -> None:
    doc = plant_valve_model(PlantConfig()).to_dict()
    doc["valves"][1]["p_range_Pa"] = [1.0, 5.0]
    doc["valves"][1]["variable_range"] = [0.0, 1.0]
    (tmp_path / "v.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"valves\[1\]\.p_range_Pa: .*outside ambient\.\.supply"):
        load_valve(tmp_path / "v.json")


# ---------------------------------------------------------------------------------------- identification slips
def _relabel(tmp_path: Path, mapping: dict[str, str], stem: str) -> Path:
    d = pd.read_csv(DATASETS / "bench_01.csv").rename(columns=mapping)
    d.to_csv(tmp_path / f"{stem}.csv", index=False)
    (tmp_path / f"{stem}.toml").write_text((DATASETS / "bench_01.toml").read_text())
    return tmp_path / f"{stem}.csv"


def test_swapped_pressure_labels_are_refused_before_the_fit(tmp_path: Path) -> None:
    from pneuid.identify.fit import fit_valve

    run = _relabel(tmp_path, {"p1_Pa": "p2_Pa", "p2_Pa": "p1_Pa"}, "swapped")
    with pytest.raises(InputError) as err:
        fit_valve([run])
    assert err.value.field == "columns p1_Pa, p2_Pa" and "look swapped" in err.value.problem


def test_swapped_supply_and_exhaust_labels_are_refused(tmp_path: Path) -> None:
    from pneuid.identify.fit import fit_valve

    run = _relabel(tmp_path, {"u2_in_V": "u2_out_V", "u2_out_V": "u2_in_V"}, "inout")
    with pytest.raises(InputError) as err:
        fit_valve([run])
    assert err.value.field == "columns u2_in_V, u2_out_V" and "look swapped" in err.value.problem


def test_bundled_bench_runs_are_labelled_right() -> None:
    from pneuid.identify.fit import _check_labels, _label_response

    runs = [load_run(DATASETS / f"{s}.csv") for s in ("bench_01", "bench_02")]
    assert all(_label_response(r) is not None for r in runs)
    _check_labels(runs, ["bench_01", "bench_02"])


def test_validation_on_the_training_run_is_refused(tmp_path: Path) -> None:
    from pneuid.identify.fit import fit_valve

    train = DATASETS / "bench_01.csv"
    link = tmp_path / "link.csv"
    os.symlink(train, link)
    os.symlink(train.with_suffix(".toml"), tmp_path / "link.toml")
    for other in (train, link):
        with pytest.raises(InputError, match="same file as training run bench_01: not held out"):
            fit_valve([train], validate=[other])
    copy_ = tmp_path / "copy.csv"
    copy_.write_bytes(train.read_bytes())
    copy_.with_suffix(".toml").write_bytes(train.with_suffix(".toml").read_bytes())
    with pytest.raises(InputError, match="same samples as training run bench_01: not held out"):
        fit_valve([train], validate=[copy_])


def test_meta_accept_must_be_names() -> None:
    with pytest.raises(ValueError, match="accept"):
        RunMeta(PS, PA, 293.15, 2.6e-4, 0.1, 3e-6, accept="area_m2")  # type: ignore[arg-type]
