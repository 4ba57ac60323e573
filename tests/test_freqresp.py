"""Frequency-response measurement: the multisine/DFT machinery on linear systems with a known FRF,
crossings and margins against analytic answers, then the loops of the nonlinear simulator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import scipy.signal
from click.testing import CliRunner
from numpy.testing import assert_allclose, assert_array_equal

from pneuid.control.cascade import CascadeController, LoopGains, conventional, proposed
from pneuid.errors import PneuidError
from pneuid.sim.freqresp import (
    RESPONSES,
    FreqRespArgumentError,
    MeasuredFRF,
    line_spectra,
    loop_margins,
    magnitude_crossover_hz,
    measure_frequency_response,
    multisine,
    multisine_lines,
    phase_crossover_hz,
    plot_position_loop,
    plot_pressure_loop,
    ratio_estimate,
)
from pneuid.cli.freqresp import freqresp_command

TS = 1.0e-3
FAST = {"n_lines": 30, "periods": 3, "settle_s": 5.0}


# ============================================================================ excitation design
@pytest.mark.parametrize("odd", [True, False])
def test_lines_are_distinct_bins_in_the_band(odd: bool) -> None:
    n_period = 5000  # 0.2 Hz at 1 kHz
    k = multisine_lines(1.0, 80.0, 50, n_period, TS, odd)
    f = k / (n_period * TS)
    assert k.size == 50
    assert np.all(np.diff(k) > 0)
    assert f[0] == pytest.approx(1.0) and f[-1] <= 80.0
    if odd:
        assert np.all(k % 2 == 1)
    # roughly logarithmic: the ratio of neighbours shrinks little from bottom to top
    r = f[1:] / f[:-1]
    assert r.max() < 1.5


def test_lines_take_every_bin_when_more_are_asked_than_exist() -> None:
    k = multisine_lines(1.0, 3.0, 100, 1000, TS, odd=True)  # 1 Hz grid, odd bins 1, 3
    assert_array_equal(k, [1, 3])


@pytest.mark.parametrize("kw", [{"f_min_hz": 0.0}, {"f_min_hz": 5.0, "f_max_hz": 4.0}, {"f_max_hz": 600.0},
                                {"n_lines": 0}, {"f_min_hz": 1.1, "f_max_hz": 1.2}])
def test_bad_line_grids_are_refused(kw: dict) -> None:
    args = {"f_min_hz": 1.0, "f_max_hz": 80.0, "n_lines": 10, "n_period": 1000, "ts_s": TS} | kw
    with pytest.raises(FreqRespArgumentError):
        multisine_lines(**args)
    with pytest.raises(ValueError):  # also a ValueError, and a PneuidError for the command line
        multisine_lines(**args)
    assert issubclass(FreqRespArgumentError, PneuidError)


@pytest.mark.parametrize("phases", ["schroeder", "random"])
def test_multisine_excites_exactly_its_lines_at_the_requested_peak(phases: str) -> None:
    n_period = 4000
    k = multisine_lines(1.0, 80.0, 40, n_period, TS, odd=True)
    u, phi = multisine(k, n_period, 3.0, phases=phases, seed=1)
    assert np.max(np.abs(u)) == pytest.approx(3.0)
    X = np.fft.rfft(u) * 2.0 / n_period
    amp = np.abs(X[k])
    assert_allclose(amp, amp[0], rtol=1e-9)  # flat amplitude spectrum
    others = np.ones(X.size, bool)
    others[k] = False
    assert np.max(np.abs(X[others])) < 1e-12 * amp[0]  # nothing elsewhere, no even bins
    assert_allclose(np.angle(X[k] * np.exp(-1j * phi)), 0.0, atol=1e-9)
    crest = np.max(np.abs(u)) / np.sqrt(np.mean(u**2))
    assert crest < 2.3  # the clipping iterations bring it well below a plain Schroeder's 3.4


def test_random_phases_follow_the_seed() -> None:
    k = np.arange(3, 60, 2)
    a, _ = multisine(k, 1000, 1.0, phases="random", seed=3)
    b, _ = multisine(k, 1000, 1.0, phases="random", seed=3)
    c, _ = multisine(k, 1000, 1.0, phases="random", seed=4)
    assert_array_equal(a, b)
    assert not np.allclose(a, c)


# ============================================================================ DFT on known linear systems
def _resonance_with_delay(delay_samples: int = 8) -> scipy.signal.dlti:
    wn, zeta = 2 * np.pi * 20.0, 0.1
    num, den, _ = scipy.signal.cont2discrete(([wn**2], [1.0, 2 * zeta * wn, wn**2]), TS, method="zoh")
    num = np.ravel(num)
    num = np.trim_zeros(np.where(np.abs(num) < 1e-12 * np.max(np.abs(num)), 0.0, num), "f")
    den = np.concatenate([np.ravel(den), np.zeros(delay_samples)])  # z^{-N}: N more poles at 0
    return scipy.signal.dlti(num, den, dt=TS)


def test_dft_at_the_lines_recovers_a_known_discrete_frf() -> None:
    sys = _resonance_with_delay()
    n_period, periods, settle = 2000, 3, 1500
    k = multisine_lines(1.0, 100.0, 40, n_period, TS)
    u1, _ = multisine(k, n_period, 1.0)
    u = np.tile(u1, 4)[: settle + periods * n_period]
    _, y = scipy.signal.dlsim(sys, u)
    U = line_spectra(u, k, n_period, periods, settle)
    Y = line_spectra(y[:, 0], k, n_period, periods, settle)
    H, std = ratio_estimate(Y, U)
    w = 2 * np.pi * k / (n_period * TS)
    _, truth = scipy.signal.dfreqresp(sys, w * TS)
    assert_allclose(H, truth, rtol=1e-7, atol=1e-9)
    assert np.all(std < 1e-8 * np.abs(H) + 1e-12)  # steady state: every period the same


def test_errors_in_variables_estimate_in_a_noisy_feedback_loop() -> None:
    # u = K (r − y_m), y = G u, y_m = y + v: the input is correlated with the noise, yet the ratio of
    # the period means Ȳ_m/Ū is consistent and its standard error is honest.
    rng = np.random.default_rng(7)
    a, b, K = 0.95, 0.05, 4.0  # G(z) = b z^{-1}/(1 − a z^{-1})
    n_period, periods, settle = 500, 40, 500
    k = multisine_lines(2.0, 200.0, 20, n_period, TS, odd=True)
    r1, _ = multisine(k, n_period, 1.0)
    n = settle + periods * n_period
    r = np.tile(r1, n // n_period + 1)[:n]
    v = rng.normal(0.0, 0.05, n)
    y = np.zeros(n)
    u = np.zeros(n)
    for i in range(n):
        y[i] = (a * y[i - 1] + b * u[i - 1]) if i else 0.0
        u[i] = K * (r[i] - (y[i] + v[i]))
    ym = y + v
    H, std = ratio_estimate(line_spectra(ym, k, n_period, periods, settle), line_spectra(u, k, n_period, periods, settle))
    z = np.exp(1j * 2 * np.pi * k / n_period)
    G = b / (z - a)
    z_scores = np.abs(H - G) / std
    assert np.max(np.abs(H / G - 1)) < 0.05
    assert np.median(z_scores) < 2.0 and np.max(z_scores) < 5.0
    # the naive mean of per-period ratios is worse (biased) than the ratio of the means
    naive = np.mean(line_spectra(ym, k, n_period, periods, settle) / line_spectra(u, k, n_period, periods, settle), axis=0)
    assert np.mean(np.abs(H - G)) <= np.mean(np.abs(naive - G))


# ============================================================================ crossings and margins
def _freqs(lo: float = 0.3, hi: float = 80.0, n: int = 300) -> np.ndarray:
    return np.logspace(math.log10(lo), math.log10(hi), n)


def test_phase_crossover_of_a_lag_with_delay() -> None:
    fc, tau = 8.0, 0.010
    f = _freqs()

    def H(x: np.ndarray) -> np.ndarray:
        s = 2j * np.pi * x
        return np.exp(-s * tau) / (1 + s / (2 * np.pi * fc))

    truth = scipy.optimize.brentq(lambda x: -np.arctan(x / fc) - 2 * np.pi * x * tau + np.pi / 2, 0.1, 100.0)
    assert phase_crossover_hz(f, H(f)) == pytest.approx(truth, rel=1e-3)
    assert math.isnan(phase_crossover_hz(f[f < 2.0], H(f[f < 2.0])))  # never reaches −90°


def test_minus_3db_of_a_second_order_loop() -> None:
    fn, zeta = 5.0, 0.3
    f = _freqs()
    s = 2j * np.pi * f
    wn = 2 * np.pi * fn
    T = wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)
    truth = fn * math.sqrt(1 - 2 * zeta**2 + math.sqrt((1 - 2 * zeta**2) ** 2 + 1))
    assert magnitude_crossover_hz(f, T, -20 * math.log10(math.sqrt(2))) == pytest.approx(truth, rel=1e-3)


def test_margins_of_a_rational_loop_match_python_control() -> None:
    import control

    L = control.tf([60.0], [1.0, 7.0, 10.0, 0.0])  # 60/(s(s+2)(s+5))
    f = _freqs(0.01, 10.0, 400)
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(L)
    m = loop_margins(f, L(2j * np.pi * f))
    assert m.gain_margin_db == pytest.approx(20 * math.log10(gm), abs=0.02)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.1)
    assert m.phase_crossover_omega == pytest.approx(wpc, rel=2e-3)
    assert m.gain_crossover_omega == pytest.approx(wgc, rel=2e-3)
    assert m.stability_margin == pytest.approx(np.min(np.abs(1 + L(2j * np.pi * f))))


def test_margins_of_a_position_like_loop_with_delay() -> None:
    # PI · lead / (M s²) · e^{−sτ}: the phase starts below −180° and is lifted above it by the lead.
    M, kp, ki, tau = 10.0, 3000.0, 6000.0, 0.012
    fz, fp = 2.0, 8.0

    def L(x: np.ndarray) -> np.ndarray:
        s = 2j * np.pi * np.asarray(x)
        return (kp + ki / s) * (1 + s / (2 * np.pi * fz)) / (1 + s / (2 * np.pi * fp)) / (M * s**2) * np.exp(-s * tau)

    f = _freqs(0.5, 60.0, 500)
    m = loop_margins(f, L(f))
    fgc = scipy.optimize.brentq(lambda x: abs(L(x)) - 1.0, 0.5, 60.0)
    pm = math.degrees(np.angle(L(fgc))) + 180.0
    # the phase crossovers: Im L = 0 with Re L < 0; keep the one with |L| < 1 (the lower one has |L| > 1)
    fpc = scipy.optimize.brentq(lambda x: np.imag(L(x)), fgc, 30.0)
    gm_db = -20 * math.log10(abs(L(fpc)))
    assert m.gain_crossover_hz == pytest.approx(fgc, rel=1e-3)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.1)
    assert m.phase_crossover_hz == pytest.approx(fpc, rel=1e-3)
    assert m.gain_margin_db == pytest.approx(gm_db, abs=0.02)


# ============================================================================ the result object
def _synthetic_frf() -> MeasuredFRF:
    f = _freqs(1.0, 80.0, 40)
    s = 2j * np.pi * f
    Hp = np.exp(-0.01 * s) / (1 + s / (2 * np.pi * 15.0))
    L = 6000 * (1 + 2.0 / s) / (10.0 * s**2) * np.exp(-0.012 * s)
    kw = {"pressure_loop": Hp, "position_open_loop": L, "position_closed_loop": L / (1 + L),
          "sensitivity": 1 / (1 + L), "position_plant": L / 6000}
    return MeasuredFRF(f_hz=f, **kw, **{f"{n}_std": 0.01 * np.abs(v) for n, v in kw.items()},
                       method="multisine", settings={"periods": 3, "amplitude_N": 2.0}, meta={"controller": "synthetic"})


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    frf = _synthetic_frf()
    paths = frf.save(tmp_path / "out")
    assert set(paths) == {"csv", "json"}
    info = json.loads(paths["json"].read_text())  # strict JSON: no NaN anywhere
    assert info["bandwidths"]["pressure_hz"] == pytest.approx(frf.bandwidths().pressure_hz)
    assert info["margins"]["phase_margin_deg"] == pytest.approx(frf.margins().phase_margin_deg)
    assert set(info["uncertainty"]) >= {"pressure_hz", "gain_margin_db", "phase_margin_deg"}
    back = MeasuredFRF.load(tmp_path / "out")
    for n in RESPONSES:
        assert_allclose(back.response(n), frf.response(n), rtol=1e-10)
        assert_allclose(back.std(n), frf.std(n), rtol=1e-10)
    frame = frf.to_frame()
    assert {"f_hz", "omega_rad_s", "pressure_loop_mag_db", "pressure_loop_phase_deg", "position_open_loop_std"} <= set(frame)
    assert not list((tmp_path / "out").glob(".*.tmp"))
    text = frf.report()
    assert "pressure bandwidth" in text and "phase margin" in text
    assert frf.to_frd("position_open_loop").omega.size == frf.f_hz.size


def test_bode_plots_with_a_linear_overlay(tmp_path: Path) -> None:
    frf = _synthetic_frf()

    def model(w: np.ndarray) -> np.ndarray:
        return np.exp(-0.01j * w) / (1 + 1j * w / (2 * np.pi * 15.0))

    p = plot_pressure_loop(frf, tmp_path / "p.png", models={"linear": model})
    q = plot_position_loop(frf, tmp_path / "x.png", models={"linear": lambda w: frf.position_open_loop[0] * w[0] / w})
    for path in (p, q):
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ============================================================================ the simulator
@pytest.fixture(scope="module")
def conventional_frf() -> MeasuredFRF:
    return measure_frequency_response(CascadeController(conventional()), seed=0, **FAST)


def test_pressure_loop_has_unit_gain_at_low_frequency(conventional_frf: MeasuredFRF) -> None:
    H0 = conventional_frf.pressure_loop[0]
    assert conventional_frf.f_hz[0] == pytest.approx(1.0)
    assert abs(H0) == pytest.approx(1.0, abs=0.05)
    assert abs(math.degrees(np.angle(H0))) < 5.0


def test_pressure_bandwidth_and_margins_are_plausible(conventional_frf: MeasuredFRF) -> None:
    bw = conventional_frf.bandwidths()
    m = conventional_frf.margins()
    assert 3.0 < bw.pressure_hz < 30.0
    assert 1.0 < bw.position_hz < 20.0
    assert m.gain_margin_db > 0 and m.phase_margin_deg > 0  # the default loop is stable
    assert m.phase_crossover_hz > m.gain_crossover_hz
    # the excitation stays small: 5–10 kPa per chamber is the aim
    assert all(3e3 < e < 12e3 for e in conventional_frf.meta["pressure_excursion_Pa"])


def test_position_loop_responses_are_consistent(conventional_frf: MeasuredFRF) -> None:
    frf = conventional_frf
    L = frf.position_open_loop
    assert_allclose(frf.position_closed_loop, L / (1 + L), rtol=1e-9)
    assert_allclose(frf.sensitivity, 1 / (1 + L), rtol=1e-9)
    spec = conventional()
    Cx = spec.position.block().discrete(TS).frequency_response(frf.omega)
    # with noise, non-periodic motion leaks a little into the lines
    assert_allclose(L / frf.position_plant, Cx, rtol=0.03)
    # without it, L_x = C_fb^x · G exactly: the position controller is linear and sees the logged x_m,
    # so this checks the bins, the settling and the signal bookkeeping of the measurement
    quiet = measure_frequency_response(CascadeController(spec), noise=False, **FAST)
    assert_allclose(quiet.position_open_loop / quiet.position_plant, Cx, rtol=1e-3)


def test_measurement_is_deterministic_for_a_seed(conventional_frf: MeasuredFRF) -> None:
    again = measure_frequency_response(CascadeController(conventional()), seed=0, **FAST)
    for n in RESPONSES:
        assert_array_equal(again.response(n), conventional_frf.response(n))
        assert_array_equal(again.std(n), conventional_frf.std(n))
    other = measure_frequency_response(CascadeController(conventional()), seed=1, **FAST)
    assert not np.array_equal(other.pressure_loop, conventional_frf.pressure_loop)
    # ... and the noise barely matters at this excitation
    assert_allclose(other.pressure_loop, conventional_frf.pressure_loop, rtol=0.2, atol=0.02)


def test_predictor_raises_the_pressure_bandwidth(conventional_frf: MeasuredFRF) -> None:
    spec = proposed(pressure=(LoopGains(150.0, 1500.0),) * 2)
    frf = measure_frequency_response(CascadeController(spec), **FAST)
    assert frf.bandwidths().pressure_hz > 1.2 * conventional_frf.bandwidths().pressure_hz


def test_bad_measurement_arguments_are_refused() -> None:
    from pneuid.sim.controllers import SimpleCascade

    c = CascadeController(conventional())
    with pytest.raises(FreqRespArgumentError, match="periods"):
        measure_frequency_response(c, periods=1)
    with pytest.raises(FreqRespArgumentError, match="method"):
        measure_frequency_response(c, method="chirp")
    with pytest.raises(FreqRespArgumentError, match="amplitude"):
        measure_frequency_response(c, amplitude_N=-1.0)
    with pytest.raises(FreqRespArgumentError, match="f_exc_N"):
        measure_frequency_response(SimpleCascade())


@pytest.mark.slow
def test_multisine_and_stepped_sine_agree() -> None:
    c = CascadeController(conventional())
    kw = {"n_lines": 16, "periods": 2, "settle_s": 5.0}
    ms = measure_frequency_response(c, **kw)
    st = measure_frequency_response(c, method="stepped", **kw)
    assert_array_equal(ms.f_hz, st.f_hz)
    for n in ("pressure_loop", "position_open_loop"):
        ratio = st.response(n) / ms.response(n)
        assert np.max(np.abs(np.abs(ratio) - 1)) < 0.06, n
        assert np.max(np.abs(np.degrees(np.angle(ratio)))) < 3.0, n
    assert st.bandwidths().pressure_hz == pytest.approx(ms.bandwidths().pressure_hz, rel=0.02)
    assert st.bandwidths().position_hz == pytest.approx(ms.bandwidths().position_hz, rel=0.02)
    assert st.margins().gain_margin_db == pytest.approx(ms.margins().gain_margin_db, abs=0.5)
    assert st.margins().phase_margin_deg == pytest.approx(ms.margins().phase_margin_deg, abs=2.0)


# ============================================================================ the command
def test_freqresp_command_writes_its_files(tmp_path: Path) -> None:
    ctrl = conventional().save(tmp_path / "controller.toml")
    out = tmp_path / "fr"
    r = CliRunner().invoke(freqresp_command, ["--controller", str(ctrl), "--out", str(out), "--quick"])
    assert r.exit_code == 0, r.output
    assert "pressure bandwidth" in r.output and "gain margin" in r.output
    for name in ("freqresp.csv", "freqresp.json", "bode_pressure.png", "bode_position.png"):
        assert (out / name).stat().st_size > 0, name
    info = json.loads((out / "freqresp.json").read_text())
    assert info["settings"]["periods"] == 3


def test_freqresp_command_reports_a_bad_file_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "controller.toml"
    bad.write_text("[controller]\nstructure = 'fancy'\nts_s = 0.001\n")
    r = CliRunner().invoke(freqresp_command, ["--controller", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 1
    assert r.output.startswith("Error:") and "structure" in r.output
    assert not (tmp_path / "o").exists()


def test_run_freqresp_overlays_the_linear_models(tmp_path: Path) -> None:
    from pneuid.config import PlantConfig
    from pneuid.sim.freqresp import run_freqresp

    called: list[str] = []

    def model(name: str):
        def fn(w: np.ndarray) -> np.ndarray:
            called.append(name)
            return np.ones_like(w, dtype=complex)
        return fn

    models = {n: {"linear": model(n)} for n in ("pressure_loop", "position_open_loop", "position_closed_loop")}
    frf, paths = run_freqresp(conventional(), PlantConfig(), tmp_path, quick=True, linear_models=models)
    assert sorted(set(called)) == sorted(models)
    assert set(paths) == {"csv", "json", "bode_pressure", "bode_position"}
    assert frf.method == "multisine"


def test_a_normal_excitation_reports_no_saturation(conventional_frf: MeasuredFRF) -> None:
    sat = conventional_frf.meta["saturation"]
    assert sat["samples"] > 0 and not conventional_frf.warnings
    assert "warning" not in conventional_frf.report()


def test_a_saturating_excitation_is_reported_with_a_warning(tmp_path: Path) -> None:
    # 300 N peak asks the chambers for several bar: the supply and exhaust valves run into saturation.
    frf = measure_frequency_response(CascadeController(conventional()), seed=0, **{**FAST, "amplitude_N": 300.0})
    sat = frf.meta["saturation"]
    assert max(sat["fraction"].values()) > 0.0
    assert len(frf.warnings) == 1 and "saturated" in frf.warnings[0]
    assert "warning: valve commands saturated" in frf.report()
    frf.save(tmp_path)
    assert MeasuredFRF.load(tmp_path).warnings == frf.warnings  # kept in the result files


def test_freqresp_command_prints_the_saturation_warning_on_stderr(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from pneuid.cli import main

    ctl = conventional().save(tmp_path / "ctl.toml")
    r = CliRunner().invoke(main, ["freqresp", "--controller", str(ctl), "--out", str(tmp_path / "fr"), "--quick",
                                  "--amplitude", "300"])
    assert r.exit_code == 0, r.output
    assert "Warning: valve commands saturated" in r.stderr
    assert "warning: valve commands saturated" in r.stdout
    saved = json.loads((tmp_path / "fr" / "freqresp.json").read_text())
    assert saved["meta"]["warnings"] and "saturated" in saved["meta"]["warnings"][0]
