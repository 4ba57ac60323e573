"""The valve fit on the bundled bench logs (simulation plant: ISO valves, lag, noise, bias) and ``fit-valve``.

The plant is richer than the identification model (ISO 6358 flow with a pressure-ratio-dependent
critical ratio, polytropic chambers, per-valve lags, sensor lag, bias and noise), so these checks
compare the fitted map with the plant's true steady flow (``datasets/true_plant.toml``) where the
logs excite it, not parameter by parameter.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pneuid.config import VALVE_NAMES, load_plant
from pneuid.data import load_run
from pneuid.identify import fit_valve, load_valve
from pneuid.cli.fit_valve import fit_valve_command
from pneuid.identify.equation_error import delayed
from pneuid.models.plant import true_valve_flow

DATA = Path(__file__).resolve().parents[1] / "datasets"
PLANT = load_plant(DATA / "true_plant.toml")


def excited(run, valve: int, delay_s: float) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """(command, pressure) of the samples where ``valve`` is open with a pressure difference across it.

    The command is the logged one delayed by the plant's delay + lag: what the valve sees.
    """
    c = valve // 2 + 1
    u = delayed(run.data[f"{VALVE_NAMES[valve]}_V"].to_numpy(), np.arange(run.n_samples), delay_s / run.dt)
    p = run.data[f"p{c}_Pa"].to_numpy()
    span = PLANT.p_supply - PLANT.p_ambient
    drop = PLANT.p_supply - p if valve % 2 == 0 else p - PLANT.p_ambient
    sel = (u > PLANT.valves[valve].u_crack_V) & (drop > 0.02 * span) & (np.arange(run.n_samples) * run.dt > delay_s)
    return u[sel], p[sel]


def full_scale(valve: int, p: np.ndarray) -> float:
    """The valve's largest true flow at full command over the excited pressures [kg/s]."""
    grid = np.linspace(np.percentile(p, 1), np.percentile(p, 99), 100)
    return float(np.abs(true_valve_flow(PLANT, valve, 10.0, grid)).max())


def test_flow_map_matches_the_plant_where_excited(bench_fit) -> None:  # noqa: ANN001
    model = bench_fit.model
    runs = [load_run(DATA / f"{n}.csv") for n in ("bench_01", "bench_02")]
    for j in range(4):
        parts = [excited(r, j, PLANT.total_delay_s) for r in runs]
        u = np.concatenate([a for a, _ in parts])
        p = np.concatenate([b for _, b in parts])
        fs = full_scale(j, p)
        err = model.valve_flow(j, u, p) - true_valve_flow(PLANT, j, u, p)
        # Acceptance: normalised RMS error below 5 % of the valve's maximum flow over the excited
        # range (fitted and held-out run). Measured ≈0.1–0.3 %: the ISO-structured polynomial
        # fits the plant's flow law to well under 1 % (a plain polynomial in P would give 1–3 %).
        assert np.sqrt(np.mean(err**2)) / fs < 0.05, VALVE_NAMES[j]
        assert np.sqrt(np.mean(err**2)) / fs < 0.01, VALVE_NAMES[j]


def test_delay_is_the_plants_delay_plus_lag(bench_fit) -> None:  # noqa: ANN001
    # Acceptance: within 1.5 ms of the plant's delay + lag (8 + 2 ms). The fit sees 0.3 ms more:
    # the pressure sensors' lag, which the model has no other place for (measured 10.29 ms).
    assert abs(bench_fit.model.delay_s - PLANT.total_delay_s) < 1.5e-3
    # Delay and lag separately: τ absorbs the sensor lag, T is the valve lag.
    assert abs(bench_fit.model.transport_delay_s - PLANT.timing.valve_delay_s) < 0.6e-3
    assert abs(bench_fit.model.lag_s - 0.002) < 0.3e-3


def test_commands_round_trip_through_the_true_plant(bench_fit) -> None:  # noqa: ANN001
    model = bench_fit.model
    run = load_run(DATA / "bench_01.csv")
    for j in range(4):
        c, sign = j // 2 + 1, (1.0 if j % 2 == 0 else -1.0)
        u, p = excited(run, j, PLANT.total_delay_s)
        fs = full_scale(j, p)
        # Ask for the flow the plant passed at every excited sample; the plant's flow at the
        # returned command must be within 5 % of full scale of it (acceptance). Measured: worst
        # sample ≈3 %, 99th percentile < 1 %.
        ask = np.abs(true_valve_flow(PLANT, j, u, p))
        cmd = model.commands(c, sign * ask, p)
        got = np.abs(true_valve_flow(PLANT, j, cmd.u_in if j % 2 == 0 else cmd.u_out, p))
        err = np.abs(got - ask) / fs
        assert np.percentile(err, 99) < 0.05, VALVE_NAMES[j]
        assert err.max() < 0.05, VALVE_NAMES[j]
        # And on a grid over the central excited pressures, 5–95 % of what the model can reach.
        for pk in np.linspace(*np.percentile(p, [10, 90]), 9):
            asks = np.linspace(0.05, 0.95, 19) * abs(model.valve_flow(j, 10.0, pk))
            cmd = model.commands(c, sign * asks, np.full_like(asks, pk))
            got = np.abs(true_valve_flow(PLANT, j, cmd.u_in if j % 2 == 0 else cmd.u_out, pk))
            assert np.abs(got - asks).max() / fs < 0.05, (VALVE_NAMES[j], pk)


def test_cracking_and_saturation_voltages_and_quality(bench_fit) -> None:  # noqa: ANN001
    for j, vm in enumerate(bench_fit.model.valves):
        truth = PLANT.valves[j]
        # Not an acceptance item; a check that the voltages mean what they say (measured within
        # 0.06 V of the plant's).
        assert abs(vm.u_crack_V - truth.u_crack_V) < 0.15, vm.name
        assert abs(vm.u_sat_V - truth.u_sat_V) < 0.15, vm.name
        assert np.isfinite(bench_fit.params[f"{vm.name}.u_crack"].stderr)
    # The residual is close to the sensors' 200 Pa noise; held out, the model predicts bench_02
    # to 0.12 % of its pressure range.
    assert bench_fit.stats["residual_std_Pa"] < 400.0
    assert bench_fit.validation["bench_02"]["all"] < 0.005
    assert not bench_fit.warnings


@pytest.mark.slow
def test_cli_fit_valve_writes_report_model_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "valve.json"
    plots = tmp_path / "plots"
    r = CliRunner().invoke(fit_valve_command, [str(DATA / "bench_01.csv"), "--validate", str(DATA / "bench_02.csv"),
                                               "--out", str(out), "--plot", str(plots)])
    assert r.exit_code == 0, r.output
    for text in ("delay τ", "lag T", "effective τ + T", "u_crack [V]", "Bernstein coefficients", "NRMSE",
                 "bench_01", "bench_02", "[held out]", "±"):
        assert text in r.output
    model = load_valve(out)
    assert abs(model.delay_s - PLANT.total_delay_s) < 1.5e-3
    data = json.loads(out.read_text())
    assert data["fit"]["nrmse"]["bench_01"]["all"] < 0.01
    for name in ("pressure_bench_01.png", "pressure_bench_02.png", "flow_map.png", "residuals.png"):
        assert (plots / name).stat().st_size > 10_000
    assert not list(tmp_path.rglob(".*.tmp"))
    # The verdict ends the output and is in the file (docs/design.md §5.6): the bundled bench logs
    # give coloured residuals independent of the commands, held out 0.10/0.12 % against 0.07/0.06 %.
    assert r.output.rstrip().rpartition("\n\n")[2].startswith("adequate = true")
    assert "residual analysis" in r.output and "independent of inputs" in r.output
    assert data["fit"]["adequate"] is True
    assert data["fit"]["adequacy"]["residuals"]["p1"] == {"white": False, "independent_of_inputs": True}


def test_cli_bad_run_is_one_line_and_exit_1(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    text = (DATA / "bench_01.csv").read_text().splitlines()
    bad.write_text("\n".join([text[0].replace("p2_Pa", "p3_Pa")] + text[1:50]) + "\n")
    (tmp_path / "bad.toml").write_text((DATA / "bench_01.toml").read_text())
    out = tmp_path / "never.json"
    r = CliRunner().invoke(fit_valve_command, [str(bad), "--out", str(out)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.csv" in lines[0] and "Traceback" not in r.output
    assert not out.exists()


def test_cli_unidentifiable_data_names_the_valve(tmp_path: Path) -> None:
    from pneuid.data import save_run

    run = load_run(DATA / "bench_02.csv")
    run.data["u2_out_V"] = 0.0  # never opened
    path = save_run(run, None, tmp_path / "no_u2_out.csv")
    out = tmp_path / "never.json"
    r = CliRunner().invoke(fit_valve_command, [str(path), "--out", str(out)])
    assert r.exit_code == 1
    assert "u2_out" in r.output and "never varies" in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_cli_solver_failure_is_reported_not_fitted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pneuid.identify.oe as oe

    def failing(prob, xi0, lb, ub, max_iter, tol, extra=None):  # noqa: ANN001, ANN202
        return xi0, {"status": "Restoration_Failed", "iterations": 3, "success": False}

    monkeypatch.setattr(oe, "solve_window", failing)
    out = tmp_path / "never.json"
    r = CliRunner().invoke(fit_valve_command, [str(DATA / "bench_02.csv"), "--out", str(out)])
    assert r.exit_code == 1
    assert "IPOPT failed" in r.output and "Restoration_Failed" in r.output
    assert "NRMSE" not in r.output and not out.exists()


def test_cli_usage_errors() -> None:
    r = CliRunner().invoke(fit_valve_command, [str(DATA / "bench_01.csv"), "--out", "x.json", "--degree", "a,b"])
    assert r.exit_code == 2 and "degree" in r.output
    r = CliRunner().invoke(fit_valve_command, [str(DATA / "bench_01.csv"), "--out", "x.json", "--fix", "lag"])
    assert r.exit_code == 2 and "NAME=VALUE" in r.output


@pytest.mark.slow
def test_pure_delay_absorbs_the_lag() -> None:
    fit = fit_valve([load_run(DATA / "bench_01.csv"), load_run(DATA / "bench_02.csv")], lag=False)
    assert fit.model.lag_s == 0.0
    # Without a lag the delay takes the plant's delay + lag (+ the sensor lag).
    assert abs(fit.model.delay_s - PLANT.total_delay_s) < 1.5e-3


@pytest.mark.slow
def test_plain_pressure_polynomial_also_meets_the_flow_map_bound() -> None:
    run = load_run(DATA / "bench_01.csv")
    fit = fit_valve([run], pressure_variable="pressure")
    for j in range(4):
        u, p = excited(run, j, PLANT.total_delay_s)
        err = fit.model.valve_flow(j, u, p) - true_valve_flow(PLANT, j, u, p)
        assert np.sqrt(np.mean(err**2)) / full_scale(j, p) < 0.05, VALVE_NAMES[j]


@pytest.mark.slow
def test_free_piston_log_alone_does_not_excite_the_valves() -> None:
    from pneuid.errors import IdentifiabilityError

    with pytest.raises(IdentifiabilityError, match="valve u1_in"):
        fit_valve([load_run(DATA / "free_01.csv")])
