"""Property tests of the plant, spec, run-sidecar and valve-model loaders: a mutated valid file gives a valid
object or pneuid's one-line InputError, never anything else (no traceback of a TypeError, ValueError,
OverflowError...)."""

from __future__ import annotations

import copy
import json
import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pneuid.config import PlantConfig, load_plant
from pneuid.data import RunMeta, load_run, save_run
from pneuid.errors import InputError
from pneuid.identify.synth import plant_valve_model
from pneuid.identify.valve_model import load_valve
from pneuid.plausibility import PlausibilityWarning
from pneuid.tuning.spec import load_spec

PLANT = PlantConfig().to_dict()
VALVE = json.loads(json.dumps(plant_valve_model(PlantConfig()).to_dict()))
SIDECAR_META = RunMeta(p_supply_Pa=501325.0, p_ambient_Pa=101325.0, temperature_K=293.15, area_m2=2.6e-4,
                       stroke_m=0.1, dead_volume_m3=3e-6, x_blocked_m=0.0, notes={"seed": 7, "run": "blocked"})
SIDECAR = {**SIDECAR_META.to_dict(), "plausibility": {"accept": ["dead_volume_m3"]}}
SIDECAR_RUN = pd.DataFrame({"time_s": 1e-3 * np.arange(5), "u1_in_V": np.full(5, 5.0), "u1_out_V": np.zeros(5),
                            "u2_in_V": np.zeros(5), "u2_out_V": np.full(5, 5.0),
                            "p1_Pa": np.linspace(2.0e5, 2.1e5, 5), "p2_Pa": np.linspace(2.0e5, 1.9e5, 5)})
SPEC = {"preset": "beyond", "name": "mine", "n_starts": 4,
        "pressure": {"phase_margin_deg": 40.0, "gain_margin_db": 6.0, "predictor": "msp", "K": [0.3, 0.4],
                     "eps_rad_s": 6.3, "tau_n_s": 0.01, "lead": True, "K_bounds": [0.1, 1.0],
                     "eps_bounds_rad_s": [2.0, 30.0]},
        "position": {"phase_margin_deg": 26.0, "gain_margin_db": 9.6, "lead": True, "notch": False,
                     "objective": "crossover", "keep_from": False},
        "plausibility": {"accept": ["tau_n_s"]}}

scalars = st.one_of(
    st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e300, -1e300, 5.0, 1e-300, float("nan"), float("inf")]),
    st.text(max_size=6), st.sampled_from(["free", "msp", "crack", "gauge", "u1_in", "case1"]), st.booleans(),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.text("abcKp_", min_size=1, max_size=6),
                                                                       inner, max_size=3)), max_leaves=8)


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path to a node of a nested dict/list (the root excluded)."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for k, v in items:
        out.append((*prefix, k))
        out += _paths(v, (*prefix, k))
    return out


@st.composite
def mutated(draw: st.DrawFn, base: dict) -> dict:
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
        if action == "delete":
            del parent[path[-1]]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(st.sampled_from(["extra", "accept", "K", "lag_s", "mass_kg"]))] = draw(values)
        else:
            parent[path[-1]] = draw(values)
    return doc


def _only_input_error(load: Any, path: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlausibilityWarning)
        warnings.simplefilter("error", RuntimeWarning)  # an overflow inside pneuid is not an answer either
        try:
            load(path)
        except InputError as exc:
            assert "\n" not in str(exc) and str(path) in str(exc)


PROPERTY = settings(max_examples=400, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _toml(doc: dict) -> bytes | None:
    try:
        return tomli_w.dumps(doc).encode()
    except (TypeError, ValueError):  # a mutation TOML cannot hold (e.g. a mixed-type array in old tomli-w)
        return None


@PROPERTY
@given(mutated(PLANT))
def test_plant_loader_gives_a_plant_or_input_error(doc: dict) -> None:
    text = _toml(doc)
    assume(text is not None)  # a rejected example, not a pass: if most were, the health check fails
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "plant.toml"
        p.write_bytes(text)
        _only_input_error(load_plant, p)


@PROPERTY
@given(mutated(SPEC))
def test_spec_loader_gives_a_spec_or_input_error(doc: dict) -> None:
    text = _toml(doc)
    assume(text is not None)  # a rejected example, not a pass: if most were, the health check fails
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "spec.toml"
        p.write_bytes(text)
        _only_input_error(load_spec, p)


@PROPERTY
@given(mutated(SIDECAR))
def test_run_sidecar_loader_gives_a_run_or_input_error(doc: dict) -> None:
    text = _toml(doc)
    assume(text is not None)  # a rejected example, not a pass: if most were, the health check fails
    with tempfile.TemporaryDirectory() as d:
        stem = Path(d) / "run"  # the stem names both files, so a CSV problem the sidecar causes counts too
        save_run(SIDECAR_RUN, SIDECAR_META, stem)
        stem.with_suffix(".toml").write_bytes(text)
        _only_input_error(load_run, stem)


@PROPERTY
@given(mutated(VALVE))
def test_valve_model_loader_gives_a_model_or_input_error(doc: dict) -> None:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "valve.json"
        p.write_text(json.dumps(doc))
        _only_input_error(load_valve, p)


def test_the_unmutated_files_load_without_warnings(tmp_path: Path) -> None:
    (tmp_path / "p.toml").write_bytes(tomli_w.dumps(PLANT).encode())
    (tmp_path / "s.toml").write_bytes(tomli_w.dumps(SPEC).encode())
    (tmp_path / "v.json").write_text(json.dumps(VALVE))
    save_run(SIDECAR_RUN, SIDECAR_META, tmp_path / "run")
    (tmp_path / "run.toml").write_bytes(tomli_w.dumps(SIDECAR).encode())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_plant(tmp_path / "p.toml") == PlantConfig()
        run = load_run(tmp_path / "run")
        assert run.meta.notes == {"seed": 7, "run": "blocked"} and run.meta.accept == ("dead_volume_m3",)
        assert run.meta.x_blocked_m == 0.0 and run.n_samples == 5
        assert load_spec(tmp_path / "s.toml").pressure.K == (0.3, 0.4)
        assert math.isclose(load_valve(tmp_path / "v.json").delay_s, 0.010)


@pytest.mark.parametrize(("where", "value", "words"), [
    (("sensors", "pressure_bias_Pa"), 5.0, "list of 2 numbers"),
    (("sensors", "pressure_bias_Pa"), [1.0, "x"], "pressure_bias_Pa[1]: must be a finite number"),
    (("sensors", "pressure_bias_Pa"), [1.0, float("nan")], "pressure_bias_Pa[1]: must be a finite number"),
    (("sensors", "pressure_noise_Pa"), -200.0, "must not be negative"),
    (("sensors", "encoder_noise_m"), -1e-7, "must not be negative"),
    (("structure", "mode_zeta"), 2.0, "[0, 1)"),
])
def test_malformed_plant_values(tmp_path: Path, where: tuple, value: Any, words: str) -> None:
    doc = copy.deepcopy(PLANT)
    doc[where[0]][where[1]] = value
    (tmp_path / "p.toml").write_bytes(tomli_w.dumps(doc).encode())
    with pytest.raises(InputError, match=None) as err:
        load_plant(tmp_path / "p.toml")
    assert words in str(err.value) and f"{where[0]}.{where[1]}" in str(err.value)


@pytest.mark.parametrize(("mutate", "words"), [
    (lambda d: d["valves"][0].__setitem__("coefficients_kg_s", [["0", 0, 0, 0]] * 4), "array of numbers"),
    (lambda d: d["valves"][1].__setitem__("coefficients_kg_s", 5.0), "coefficients_kg_s"),
    (lambda d: d["valves"][2].__setitem__("p_range_Pa", [1.0, "5"]), "p_range_Pa[1]"),
    (lambda d: d["degree"].__setitem__("command", True), "degree"),
    (lambda d: d["park"].__setitem__("mode", ["crack"]), "park.mode"),
    (lambda d: d["valves"][0].__setitem__("pressure_variable", {}), "pressure_variable"),
])
def test_malformed_valve_model_values(tmp_path: Path, mutate: Any, words: str) -> None:
    doc = copy.deepcopy(VALVE)
    mutate(doc)
    (tmp_path / "v.json").write_text(json.dumps(doc))
    with pytest.raises(InputError) as err:
        load_valve(tmp_path / "v.json")
    assert words in str(err.value)


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d["delay"].__setitem__("lag_s", -1), "delay.lag_s: must not be negative, got -1"),
    (lambda d: d["degree"].__setitem__("command", 13), "degree.command: must be a whole number in 1..12, got 13"),
    (lambda d: d["conditions"].__setitem__("p_supply_Pa", 10**400),
     "conditions.p_supply_Pa: must be a finite number, got 1000000000000000000000000000000000000..."),
    (lambda d: d["conditions"].pop("temperature_K"), "conditions.temperature_K: missing"),
    (lambda d: d["valves"][3].pop("variable_range"), "valves[3].variable_range: missing"),
    (lambda d: d["valves"].__setitem__(2, "u2_in"), "valves[2]: must be an object, got 'u2_in'"),
    (lambda d: d["valves"][0].__setitem__("p_range_Pa", [5e5, 1e5]),
     "valves[0].p_range_Pa: low must be below high, got [500000, 100000]"),
    (lambda d: d["park"].__setitem__("mode", "open"), "park.mode: must be one of crack, zero, got 'open'"),
    (lambda d: d.__setitem__("fit", [1]), "fit: must be an object, got a list"),
])
def test_valve_model_messages_name_the_key(tmp_path: Path, mutate: Any, message: str) -> None:
    doc = copy.deepcopy(VALVE)
    mutate(doc)
    path = tmp_path / "v.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(InputError) as err:
        load_valve(path)
    assert str(err.value) == f"{path}: {message}"


def test_a_pressure_map_without_a_variable_range_spans_its_pressure_range(tmp_path: Path) -> None:
    doc = copy.deepcopy(VALVE)
    for v in doc["valves"]:
        v["pressure_variable"] = "pressure"
        del v["variable_range"]
    (tmp_path / "v.json").write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlausibilityWarning)
        model = load_valve(tmp_path / "v.json")
    assert [(v.x_lo, v.x_hi) for v in model.valves] == [tuple(v["p_range_Pa"]) for v in doc["valves"]]
