"""The tuned gain margin holds on the nonlinear simulator: the pressure loop of the implemented
controller goes unstable where the sampled design model says, within 0.5 dB."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pneuid.config import PlantConfig
from pneuid.control.cascade import LoopGains, controller_for
from pneuid.sim.scan import run_scan
from pneuid.trajectory import scan_trajectory

HALF_BAND_DB = 0.25
"""Gains are scaled GM − 0.25 dB and GM + 0.25 dB: the margin is confirmed within a 0.5 dB band."""


def _oscillation(spec: object, plant: PlantConfig, i: int, scale_db: float) -> float:
    """Largest RMS of the second difference of chamber i's pressure error over 0.3 s windows of a long cruise.

    The cruise keeps the valves flowing (the operating point the linear design model describes);
    the second difference keeps what lies near the phase crossover, a few hundred hertz, where a
    loop past its gain margin oscillates, and drops the tracking error of the move itself.
    """
    k = 10.0 ** (scale_db / 20.0)
    g: LoopGains = spec.pressure[i]  # type: ignore[attr-defined]
    pressure = list(spec.pressure)  # type: ignore[attr-defined]
    pressure[i] = replace(g, kp=g.kp * k, ki=g.ki * k)
    traj = scan_trajectory(stroke_m=0.08, speed_m_s=0.025, start_m=0.01, ts=plant.timing.ts_s)
    frame = run_scan(controller_for(replace(spec, pressure=tuple(pressure)), plant), plant, trajectory=traj).sim.frame
    cruise = np.nonzero(traj.constant_velocity_mask)[0]
    segments = np.split(cruise, np.nonzero(np.diff(cruise) > 1)[0] + 1)
    seg = max(segments, key=len)
    e = (frame[f"p{i + 1}_Pa"] - frame[f"p{i + 1}_ref_Pa"]).to_numpy()[seg]
    hp = np.diff(e, 2)
    return max(float(np.std(hp[j:j + 300])) for j in range(0, len(hp) - 300, 100))


@pytest.mark.parametrize("chamber", [0, 1])
def test_gain_margin_confirmed_on_the_nonlinear_simulator(tuned_presets: dict, chamber: int) -> None:
    """case 2 (plant valve law): just below the verified gain margin the oscillation stays at the
    nominal level, just above it grows to several times that (measured: under 1.3× and over 2.5×)."""
    res = tuned_presets["case2"]
    plant = PlantConfig()
    gm = res.pressure.reached[f"pressure{chamber + 1}"]["gain_margin_db"]
    nominal = _oscillation(res.spec, plant, chamber, 0.0)
    below = _oscillation(res.spec, plant, chamber, gm - HALF_BAND_DB)
    above = _oscillation(res.spec, plant, chamber, gm + HALF_BAND_DB)
    assert below < 1.5 * nominal, (gm, nominal, below, above)
    assert above > 2.0 * nominal, (gm, nominal, below, above)


@pytest.fixture(scope="module")
def bench_designs(bench_fit, tmp_path_factory: pytest.TempPathFactory) -> dict:  # noqa: ANN001
    """case 3 (case 2's pressure loops) and beyond tuned as ``pneuid tune`` does on the valve fitted to bench_01."""
    from pneuid.tuning import tuner

    path = bench_fit.model.save(tmp_path_factory.mktemp("valve") / "valve.json")
    return {name: tuner.tune(PlantConfig(), bench_fit.model, name, valve_model=str(path)) for name in ("case3", "beyond")}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["case3", "beyond"])
@pytest.mark.parametrize("chamber", [0, 1])
def test_gain_margin_of_the_bench_01_designs_confirmed_on_the_nonlinear_simulator(bench_designs: dict, name: str,
                                                                                   chamber: int) -> None:
    """The designs a user gets from bench_01, on the simulation plant (its four valves' own lags):
    measured below/nominal 1.21–1.29, above/nominal 2.04–3.21."""
    res = bench_designs[name]
    plant = PlantConfig()
    gm = res.pressure.reached[f"pressure{chamber + 1}"]["gain_margin_db"]
    assert gm >= 6.0 - 0.2
    nominal = _oscillation(res.spec, plant, chamber, 0.0)
    below = _oscillation(res.spec, plant, chamber, gm - HALF_BAND_DB)
    above = _oscillation(res.spec, plant, chamber, gm + HALF_BAND_DB)
    assert below < 1.5 * nominal, (gm, nominal, below, above)
    assert above > 2.0 * nominal, (gm, nominal, below, above)
