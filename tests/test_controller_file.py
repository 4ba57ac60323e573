"""The controller-file loader: every malformed or implausible value is one InputError, nothing else."""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pneuid.config import PlantConfig
from pneuid.control.cascade import (
    BUFFER_MAX_SAMPLES,
    CascadeController,
    CascadeSpec,
    LoopGains,
    controller_from_dict,
    load_controller,
    proposed,
)
from pneuid.errors import InputError

CFG = PlantConfig()
VALID = proposed(position=LoopGains(4000.0, 8000.0, 5.0, 35.0, ((80.0, 20.0, 0.3),)),
                 pressure=(LoopGains(150.0, 1500.0, 30.0, 20.0), LoopGains(140.0, 1400.0))).to_dict()


def _write(tmp_path: Path, d: dict[str, Any], name: str = "ctl.toml") -> Path:
    p = tmp_path / name
    p.write_bytes(tomli_w.dumps(d).encode())
    return p


def _one_line(exc: pytest.ExceptionInfo[InputError], *words: str) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (lambda d: d["position"].update(notches=5.0), "position.notches", "list of tables"),
        (lambda d: d["position"].update(notches=["80 Hz"]), "position.notches[0]", "table"),
        (lambda d: d["position"]["notches"][0].update(f_hz=float("nan")), "position.notches[0].f_hz", "finite"),
        (lambda d: d["position"]["notches"][0].update(depth_db="deep"), "position.notches[0].depth_db", "finite"),
        (lambda d: d["position"]["notches"][0].update(zeta=0.0), "position.notches[0].zeta", "positive"),
        (lambda d: d["position"]["notches"][0].update(f_hz=700.0), "position.notches[0].f_hz", "limit 500"),
        (lambda d: d["position"]["notches"][0].update(f_hz=500.0), "position.notches[0].f_hz",
         "must lie below the Nyquist frequency 500 Hz"),
        (lambda d: d["pressure1"].update(lead_f_hz=500.0), "pressure1.lead_f_hz",
         "must lie below the Nyquist frequency 500 Hz"),
        (lambda d: d["position"].update(kp_N_m=[3000.0]), "position.kp_N_m", "finite number"),
        (lambda d: d["position"].update(kp_N_m=1e12), "position.kp_N_m", "plausible limit"),
        (lambda d: d["pressure1"].update(ki_1_s2=10**400), "pressure1.ki_1_s2", "finite number"),
        (lambda d: d["pressure2"].update(kp_1_s=True), "pressure2.kp_1_s", "finite number"),
        (lambda d: d["pressure1"]["predictor"].update(tau_n_s=30), "pressure1.predictor.tau_n_s", "ms"),
        (lambda d: d["pressure1"]["predictor"].update(K=-0.3), "pressure1.predictor.K", "negative"),
        (lambda d: d["pressure1"]["predictor"].update(K=1e6), "pressure1.predictor.K", "plausible limit"),
        (lambda d: d["pressure2"].update(predictor=[1, 2]), "pressure2.predictor", "table"),
        (lambda d: d["controller"].update(ts_s=1.0), "controller.ts_s", "ms"),
        (lambda d: d["controller"].update(ts_s=1e-9), "controller.ts_s", "outside"),
        (lambda d: d["controller"].update(valve_model=""), "controller.valve_model", "non-empty"),
        (lambda d: d["controller"].update(feedforward="yes"), "controller.feedforward",
         "must be true or false, got 'yes'"),
        (lambda d: d.update(achieved=3), "achieved", "table"),
        (lambda d: d.update(controller=[1]), "controller", "table"),
        (lambda d: d["pressure1"].pop("lead_f_hz"), "pressure1.lead_phase_deg", "without lead_f_hz"),
    ],
)
def test_malformed_values_are_one_clear_line(tmp_path: Path, edit, field: str, words: str) -> None:  # noqa: ANN001
    d = copy.deepcopy(VALID)
    edit(d)
    with pytest.raises(InputError) as exc:
        load_controller(_write(tmp_path, d))
    _one_line(exc, "ctl.toml", field, words)


def test_a_predictor_delay_in_ms_is_refused_at_once_naming_the_slip(tmp_path: Path) -> None:
    d = copy.deepcopy(VALID)
    d["pressure1"]["predictor"]["tau_n_s"] = 30.0
    p = _write(tmp_path, d)
    t0 = time.perf_counter()
    r = CliRunner().invoke(__import__("pneuid.cli", fromlist=["main"]).main, ["simulate", "--controller", str(p)])
    assert time.perf_counter() - t0 < 20.0  # refused before any graph is built or compiled
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "tau_n_s" in lines[0] and "30 ms" in lines[0] and "0.03 s" in lines[0]
    assert "Traceback" not in r.output


def test_a_long_but_plausible_buffer_is_still_bounded(tmp_path: Path) -> None:
    d = copy.deepcopy(VALID)
    d["controller"]["ts_s"] = 1e-5
    d["pressure1"]["predictor"]["tau_n_s"] = 0.5  # 50 000 samples of 10 µs
    with pytest.raises(InputError) as exc:
        load_controller(_write(tmp_path, d))
    _one_line(exc, "pressure1.predictor.tau_n_s", f"at most {BUFFER_MAX_SAMPLES}")


def test_a_file_that_is_not_utf8_is_one_line(tmp_path: Path) -> None:
    p = tmp_path / "ctl.toml"
    p.write_bytes(b"[controller]\nname = \"\xff\xfe\"\n")
    with pytest.raises(InputError) as exc:
        load_controller(p)
    _one_line(exc, "ctl.toml", "UTF-8")


# --------------------------------------------------------------------------- property test
def _paths(d: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = []
    if isinstance(d, dict):
        for k, v in d.items():
            out.append((*prefix, k))
            out += _paths(v, (*prefix, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out.append((*prefix, i))
            out += _paths(v, (*prefix, i))
    return out


PATHS = _paths(VALID)
_scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.integers(-10**30, 10**30),
    st.just(10**400),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from([0.0, -0.0, -1.0, 1e-12, 30.0, 1e12, "msp", "smith", "none", "proposed", "plant"]),
)
_values = st.recursive(_scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                        st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                       max_leaves=6)


def _mutate(d: dict[str, Any], ops: list[tuple[str, int, Any]]) -> dict[str, Any]:
    d = copy.deepcopy(d)
    for kind, which, value in ops:
        paths = _paths(d)
        if not paths:
            break
        path = paths[which % len(paths)]
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        if kind == "replace":
            parent[path[-1]] = value
        elif kind == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):  # add a key beside an existing one
            parent[f"{path[-1]}_extra" if isinstance(path[-1], str) else "extra"] = value
    return d


@settings(max_examples=400, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(st.tuples(st.sampled_from(["replace", "delete", "add"]), st.integers(0, 10**6), _values),
                    min_size=1, max_size=3))
def test_any_mutation_gives_a_valid_controller_or_an_input_error(ops: list[tuple[str, int, Any]]) -> None:
    d = _mutate(VALID, ops)
    try:
        spec = controller_from_dict(d, "mutant.toml")
    except InputError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("mutant.toml")
        return
    # Whatever loads is a controller the simulator can build: its step, θ and state.
    assert isinstance(spec, CascadeSpec)
    ctl = CascadeController(spec)
    ts = spec.ts_s
    assert ctl.n_state(ts) <= 2 * BUFFER_MAX_SAMPLES + 64
    if math.isclose(ts, CFG.timing.ts_s):
        assert all(math.isfinite(v) for v in ctl.parameters(CFG))


@settings(max_examples=150, deadline=None, derandomize=True)
@given(cut=st.integers(0, 10**6), junk=st.text(max_size=12), where=st.integers(0, 10**6))
def test_damaged_toml_text_gives_a_valid_controller_or_an_input_error(tmp_path_factory: pytest.TempPathFactory,
                                                                      cut: int, junk: str, where: int) -> None:
    text = tomli_w.dumps(VALID)
    i = where % (len(text) + 1)
    damaged = (text[:i] + junk + text[i:])[: max(1, cut % (len(text) + len(junk) + 1))]
    p = tmp_path_factory.mktemp("ctl") / "ctl.toml"
    p.write_text(damaged, encoding="utf-8")
    try:
        load_controller(p)
    except InputError as exc:
        assert "\n" not in str(exc)
