"""Describing-function limit cycles, checked against time-domain simulations of the same loops."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from pneuid.analysis.limit_cycle import Backlash, Relay, describing_function_numeric, find_limit_cycles
from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, LoopGains, PredictorSpec
from pneuid.tuning.hunting import hold_slope, hunting_check, plant_gain_range
from pneuid.tuning.model import DesignModel
from pneuid.tuning.sampled import sampled_loops

TS = 1e-3


@pytest.mark.parametrize("amplitude", [0.11, 0.15, 0.3, 1.0, 5.0])
def test_backlash_describing_function_is_the_first_harmonic(amplitude: float) -> None:
    bl = Backlash(0.2)
    assert_allclose(bl.describing_function(amplitude)[0], describing_function_numeric(bl, amplitude), atol=1e-6)


def test_backlash_below_its_half_band_passes_nothing() -> None:
    assert Backlash(0.2).describing_function(0.05)[0] == 0


def test_relay_describing_function_is_the_first_harmonic() -> None:
    r = Relay(2.0)
    assert_allclose(r.describing_function(1.0)[0], 8.0 / math.pi)
    assert_allclose(describing_function_numeric(r, 1.0), 8.0 / math.pi, rtol=1e-3, atol=3e-3)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="band"):
        Backlash(0.0)
    with pytest.raises(ValueError, match="omega"):
        find_limit_cycles(lambda w: 1 / (1j * w), Relay(1.0), [1.0, 0.5, 2.0])


def _pi_integrator(kp: float, ki: float, lag_s: float, delay: int):  # noqa: ANN202
    """A PI on an integrator with a lag and a delay: the shape of a pressure loop."""
    a = math.exp(-TS / lag_s)

    def G(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * TS)
        return (kp + ki * TS * z / (z - 1)) * TS / (z - 1) * (1 - a) / (z - a) * z ** (-delay)

    def simulate(nl: object, steps: int = 40000) -> np.ndarray:
        y = lag = integ = v = 0.0
        buf = [0.0] * (delay + 1)
        us = np.empty(steps)
        for k in range(steps):
            e = -y + (0.01 if k < 100 else 0.0)
            integ += ki * TS * e
            u = kp * e + integ
            v = nl.apply(np.array([u]), v)[0]  # type: ignore[attr-defined]
            buf.append(v)
            lag = a * lag + (1 - a) * buf.pop(0)
            y += TS * lag
            us[k] = u
        return us

    return G, simulate


def _amplitude_and_frequency(u: np.ndarray, tail_samples: int = 8000) -> tuple[float, float]:
    tail = u[-tail_samples:]
    spec = np.abs(np.fft.rfft(tail - tail.mean()))
    return 0.5 * (tail.max() - tail.min()), float(np.fft.rfftfreq(tail.size, TS)[np.argmax(spec)])


def test_backlash_cycle_of_a_type_two_loop_matches_its_simulation() -> None:
    G, simulate = _pi_integrator(60.0, 900.0, 0.003, 8)
    bl = Backlash(0.05)
    res = find_limit_cycles(G, bl, np.geomspace(1.0, 0.999 * math.pi / TS, 4000))
    assert res.hunts and len(res.sustained) == 1
    cyc = res.sustained[0]
    amp, freq = _amplitude_and_frequency(simulate(bl))
    # The describing function's first-harmonic balance: amplitude to a few per cent, frequency to
    # the FFT's 0.125 Hz bins and the method's usual ~5 %.
    assert_allclose(cyc.amplitude, amp, rtol=0.03)
    assert_allclose(cyc.frequency_Hz, freq, rtol=0.08)


def test_relay_cycle_matches_its_simulation() -> None:
    a = math.exp(-TS / 0.02)

    def G(w: np.ndarray) -> np.ndarray:
        z = np.exp(1j * w * TS)
        return 5 * TS / (z - 1) * ((1 - a) / (z - a)) ** 2 * z ** (-5)

    relay = Relay(1.0)
    res = find_limit_cycles(G, relay, np.geomspace(0.1, 0.999 * math.pi / TS, 4000))
    main = max(res.sustained, key=lambda c: c.amplitude)
    y = l1 = l2 = 0.0
    buf = [0.0] * 6
    us = np.empty(40000)
    for k in range(us.size):
        u = -y + (0.01 if k < 100 else 0.0)
        buf.append(relay.level * np.sign(u))
        l1 = a * l1 + (1 - a) * buf.pop(0)
        l2 = a * l2 + (1 - a) * l1
        y += 5 * TS * l2
        us[k] = u
    amp, freq = _amplitude_and_frequency(us)
    assert_allclose(main.amplitude, amp, rtol=0.05)
    assert_allclose(main.frequency_Hz, freq, rtol=0.05)


def test_no_cycle_without_integral_action_and_phase_lag() -> None:
    res = find_limit_cycles(lambda w: 10.0 / (1 + 1j * w * 0.01), Backlash(0.1), np.geomspace(1, 1e3, 500))
    assert not res.hunts and res.clearance > 0


# ---------------------------------------------------------------- the pressure loops of a controller
def _controller() -> CascadeSpec:
    msp = PredictorSpec("msp", K=0.465, eps_rad_s=6.55, tau_n_s=0.010)
    p = LoopGains(278.0, 13734.0, 9.5, 59.4)
    return CascadeSpec(name="t", structure="proposed", pressure=(p, p), predictor=(msp, msp),
                       position=LoopGains(3.0e5, 9.6e5, 14.0, 40.0))


def _simulate_pressure_loop(model: DesignModel, spec: CascadeSpec, gain: float, band_Pa_s: float,
                            steps: int = 20000) -> np.ndarray:
    """Chamber 1's sampled loop with a play of ``band_Pa_s`` on the valve and the plant scaled by ``gain``."""
    sl = sampled_loops(model, spec.pressure, spec.predictor)
    c, g, m = sl.controllers[0], sl.plants[0].ss, sl.compensators[0].ss()
    xc, xg, xm = np.zeros(c.A.shape[0]), np.zeros(g.A.shape[0]), np.zeros(m.A.shape[0])
    play = Backlash(band_Pa_s) if band_Pa_s > 0 else None
    v = 0.0
    ys = np.empty(steps)
    for k in range(steps):
        y = float((g.C @ xg)[0]) + (1000.0 if k < 5 else 0.0)
        e = -(y + float((m.C @ xm)[0]))
        u = float((c.C @ xc)[0] + c.D.ravel()[0] * e)
        xc = c.A @ xc + c.B.ravel() * e
        v = play.apply(np.array([u]), v)[0] if play else u
        xg = g.A @ xg + g.B.ravel() * (gain * v)
        xm = m.A @ xm + m.B.ravel() * u
        ys[k] = y
    return ys


def test_plant_gain_range_is_where_the_sampled_loop_goes_unstable() -> None:
    plant = PlantConfig()
    model = DesignModel.from_plant(plant)
    spec = _controller()
    check = hunting_check(model, spec, plant)
    lo, hi = check.pressure[0].stable
    assert 1.0 < hi < 2.0 and lo == 0.0
    tail = [np.abs(_simulate_pressure_loop(model, spec, k, 0.0, steps=4000)[-500:]).max() for k in (0.9 * hi, 1.1 * hi)]
    assert tail[0] < 10.0 and tail[1] > 1e4  # a 1 kPa kick decays just inside the range, grows just outside it


def test_gain_range_beyond_the_margin_is_reported_as_hunting() -> None:
    plant = PlantConfig()
    spec = _controller()
    model = DesignModel.from_plant(plant)
    hi = hunting_check(model, spec, plant).pressure[0].stable[1]
    wide = hunting_check(model, spec, plant, gas_index_range=(1.0, 1.05 * hi * plant.conditions.polytropic_n))
    assert wide.pressure[0].unstable_in_range and wide.hunts
    assert "UNSTABLE" in wide.report()


def test_hysteresis_cycle_of_a_pressure_loop_matches_its_simulation() -> None:
    plant = PlantConfig()
    spec = _controller()
    model = DesignModel.from_plant(plant)
    unknown = hunting_check(model, spec, plant)
    assert not unknown.hunts  # a band nobody declared is a sensitivity, not a verdict
    declared = hunting_check(model, spec, plant, hysteresis_V=0.1)
    assert declared.hunts and declared.pressure[0].sustained
    nominal = next(r for r in declared.pressure[0].cycles if r.gain == 1.0)
    cyc = nominal.sustained[0]
    ys = _simulate_pressure_loop(model, spec, 1.0, 0.1 * hold_slope(plant, 0), steps=12000)
    amp, freq = _amplitude_and_frequency(ys, 6000)
    assert_allclose(cyc.observed_amplitude, amp, rtol=0.10)
    assert_allclose(cyc.frequency_Hz, freq, rtol=0.15)


def test_coulomb_friction_alone_does_not_hunt_a_stable_position_loop() -> None:
    plant = PlantConfig()
    check = hunting_check(DesignModel.from_plant(plant), _controller(), plant, coulomb_N=8.0)
    assert check.position is not None and not check.position.hunts
    d = check.to_dict()
    assert d["coulomb_N"] == 8.0 and d["position"]["hunts"] is False and not check.position.sustained


def test_hold_slope_scales_with_the_valve_conductance() -> None:
    plant = PlantConfig()
    doubled = replace(plant, valves=tuple(replace(v, c_max_m3_s_Pa=2 * v.c_max_m3_s_Pa) for v in plant.valves))
    assert_allclose(hold_slope(doubled, 0), 2 * hold_slope(plant, 0), rtol=1e-9)
