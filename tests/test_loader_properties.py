"""Property tests of the plant, spec and valve-model loaders: a mutated valid file gives a valid object or
pneuid's one-line InputError, never anything else (no traceback of a TypeError, ValueError, OverflowError...)."""

from __future__ import annotations

import copy
import json
import math
import tempfile
import warnings
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pneuid.config import PlantConfig, load_plant
from pneuid.errors import InputError
from pneuid.identify.synth import plant_valve_model
from pneuid.identify.valve_model import load_valve
from pneuid.plausibility import PlausibilityWarning
from pneuid.tuning.spec import load_spec

PLANT = PlantConfig().to_dict()
VALVE = json.loads(json.dumps(plant_valve_model(PlantConfig()).to_dict()))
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
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_plant(tmp_path / "p.toml") == PlantConfig()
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
