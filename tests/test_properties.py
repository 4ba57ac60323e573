"""Property-based checks of NL and NL⁻¹, and determinism of the fit and the tuner."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pneuid.config import PlantConfig
from pneuid.identify.synth import plant_valve_model
from pneuid.identify.valve_model import ValveModel

MODEL: ValveModel = plant_valve_model(PlantConfig())


@settings(max_examples=300, deadline=None, derandomize=True)
@given(chamber=st.sampled_from([1, 2]), frac=st.floats(-1.3, 1.3), p=st.floats(1.3e5, 4.7e5))
def test_commands_realise_the_asked_flow(chamber: int, frac: float, p: float) -> None:
    # frac scales the wanted flow to the valve's capacity at p; beyond ±1 the valve saturates.
    i_in, i_out = 2 * (chamber - 1), 2 * (chamber - 1) + 1
    vm = MODEL.valves[i_in if frac >= 0 else i_out]
    q_max = float(vm.max_flow(np.clip(p, vm.p_lo_Pa, vm.p_hi_Pa)))
    mdot = frac * q_max
    cmd = MODEL.commands(chamber, mdot, p)
    u_in, u_out = cmd
    got = float(MODEL.mass_flow(chamber, u_in, u_out, p))
    full = max(float(MODEL.valves[i_in].max_flow(3e5)), float(MODEL.valves[i_out].max_flow(3e5)))
    if abs(frac) < 0.999:
        assert got == pytest.approx(mdot, abs=1e-6 * full)
        assert not bool(np.any(cmd.saturated))
    elif abs(frac) > 1.001:
        assert bool(np.any(cmd.saturated))
        assert abs(got) == pytest.approx(q_max, rel=1e-9)
    # Only the valve in the flow's direction is above cracking; the other is parked.
    if frac > 1e-9:
        assert float(u_out) < MODEL.valves[i_out].u_crack_V
    elif frac < -1e-9:
        assert float(u_in) < MODEL.valves[i_in].u_crack_V


@settings(max_examples=200, deadline=None, derandomize=True)
@given(chamber=st.sampled_from([1, 2]), u1=st.floats(0.0, 10.0), u2=st.floats(0.0, 10.0), p=st.floats(1.3e5, 4.7e5))
def test_mass_flow_is_monotone_and_zero_below_cracking(chamber: int, u1: float, u2: float, p: float) -> None:
    i_in = 2 * (chamber - 1)
    lo, hi = sorted((u1, u2))
    crack = MODEL.valves[i_in].u_crack_V
    q_lo = float(MODEL.mass_flow(chamber, lo, 0.0, p))
    q_hi = float(MODEL.mass_flow(chamber, hi, 0.0, p))
    assert q_hi >= q_lo >= 0.0
    if hi <= crack:
        assert q_hi == 0.0


@pytest.mark.slow
def test_fit_is_deterministic(tmp_path, bench_fit) -> None:  # noqa: ANN001
    from pathlib import Path

    from pneuid.data import load_run
    from pneuid.identify.fit import fit_valve

    data = Path(__file__).resolve().parents[1] / "datasets"
    # the session's fit (conftest.py) made in another test, or another process, with the same arguments
    a = bench_fit
    b = fit_valve([load_run(data / "bench_01.csv")], validate=[load_run(data / "bench_02.csv")])
    pa, pb = a.model.save(tmp_path / "a.json"), b.model.save(tmp_path / "b.json")
    assert pa.read_bytes() == pb.read_bytes()


@pytest.mark.slow
def test_tune_is_deterministic(tmp_path) -> None:  # noqa: ANN001
    from dataclasses import replace

    from pneuid.tuning import tune
    from pneuid.tuning.spec import preset
    from pneuid.tuning.tuner import clear_cache

    spec = replace(preset("case1"), n_starts=2)  # still two forked workers; determinism does not need eight starts
    clear_cache()
    a = tune(PlantConfig(), None, spec).save(tmp_path / "a.toml")
    clear_cache()
    b = tune(PlantConfig(), None, spec).save(tmp_path / "b.toml")
    assert a.read_bytes() == b.read_bytes()
