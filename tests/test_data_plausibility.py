"""Plausibility of the data themselves (pneuid.plausibility's data checks, run by data.check_fit_runs at the
start of fit_valve and fit_stage): each case is a bundled run modified the way a real sensor or log goes
wrong, refused with one line naming the file, the column and the problem; the bundled runs pass.

Each test fails when its check is removed (the modified runs pass the loader's checks).
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pneuid import plausibility
from pneuid.data import Run, check_fit_runs, load_run
from pneuid.errors import InputError, PneuidError

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
PA = 101325.0


@pytest.fixture(scope="module")
def bundled() -> dict[str, Run]:
    return {n: load_run(DATASETS / n) for n in ("bench_01", "bench_02", "step_01", "free_01", "stage_01", "stage_02")}


def modified(run: Run, change, tag: str, meta=None) -> Run:
    return Run(Path(f"{run.path.stem}_{tag}.csv"), change(run.data.copy()), meta or run.meta)


def refused(runs, validate=None, fit: str = "valve") -> InputError:
    with pytest.raises(InputError) as err:
        check_fit_runs(runs, validate, fit=fit)
    return err.value


def test_the_bundled_runs_pass_every_check(bundled: dict[str, Run]) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tr, va = check_fit_runs([bundled["bench_01"], bundled["step_01"]], [bundled["bench_02"]], fit="valve")
        assert len(tr) == 2 and len(va) == 1
        check_fit_runs([bundled["stage_01"]], [bundled["stage_02"], bundled["free_01"]], fit="stage")
    for r in bundled.values():
        assert plausibility.bench_run_findings(r) == [] and plausibility.free_run_findings(r, 1e-3) == []


def test_a_pressure_offset_is_refused_with_its_size(bundled: dict[str, Run]) -> None:
    def offset(d: pd.DataFrame) -> pd.DataFrame:
        d["p1_Pa"] += 2.0e4
        return d
    err = refused([modified(bundled["bench_01"], offset, "offset")])
    assert err.source.endswith("bench_01_offset.csv") and err.field == "column p1_Pa"
    assert "+20.2 kPa" in err.problem and "sensor offset" in err.problem
    # the bundled run's own offsets are the sensor biases (+150 / -100 Pa): well below
    assert all(abs(v) < 500 for v in plausibility.pressure_offsets(bundled["bench_01"]).values())
    assert abs(plausibility.pressure_offsets(modified(bundled["bench_01"], offset, "o"))[1] - 2.0e4) < 1e3


def test_an_accepted_offset_passes(bundled: dict[str, Run]) -> None:
    def offset(d: pd.DataFrame) -> pd.DataFrame:
        d["p1_Pa"] += 2.0e4
        return d
    meta = dataclasses.replace(bundled["bench_01"].meta, accept=("offset",))
    check_fit_runs([modified(bundled["bench_01"], offset, "offset", meta)], fit="valve")


def test_a_clipping_sensor_is_refused(bundled: dict[str, Run]) -> None:
    def clip(d: pd.DataFrame) -> pd.DataFrame:
        d["p1_Pa"] = d["p1_Pa"].clip(upper=451000.0)
        return d
    err = refused([modified(bundled["bench_01"], clip, "clipped")])
    assert err.field == "column p1_Pa" and "451000 Pa" in err.problem and "saturates" in err.problem


def test_a_free_run_cut_mid_motion_is_refused(bundled: dict[str, Run]) -> None:
    st = bundled["stage_01"]
    v = np.gradient(st.data["x_m"].to_numpy(), st.dt)
    k = int(np.flatnonzero(np.abs(v) > 0.05)[0]) + 20

    def cut(d: pd.DataFrame) -> pd.DataFrame:
        d = d.iloc[k:].reset_index(drop=True)
        d["time_s"] -= d["time_s"].iloc[0]
        return d
    err = refused([modified(st, cut, "cut")], fit="stage")
    assert err.field == "column x_m" and "does not start at rest" in err.problem


def test_gauge_and_absolute_runs_mixed_are_refused(bundled: dict[str, Run]) -> None:
    def gauge(d: pd.DataFrame) -> pd.DataFrame:
        d[["p1_Pa", "p2_Pa"]] -= PA
        return d
    # free runs around P_set: the one run's pressures lie one ambient below the other's
    err = refused([bundled["stage_01"], modified(bundled["stage_02"], gauge, "gauge")], fit="stage")
    assert err.source.endswith("stage_02_gauge.csv") and "gauge and absolute" in err.problem
    # a bench run held on supply: it reads one ambient low where the other run reads right
    err = refused([bundled["bench_01"], modified(bundled["step_01"], gauge, "gauge")])
    assert err.source.endswith("step_01_gauge.csv") and "gauge and absolute" in err.problem


def test_a_valve_never_opened_is_not_identifiable(bundled: dict[str, Run]) -> None:
    def low(d: pd.DataFrame) -> pd.DataFrame:
        d["u1_out_V"] *= 0.15  # varies, but never above 1.5 V: never past cracking
        return d
    err = refused([modified(bundled["bench_01"], low, "low")])
    assert err.field == "column u1_out_V" and "not identifiable" in err.problem
    # opened in another run of the fit: identifiable from that one (the edited log's pressures still fall
    # with the exhaust "closed", which the motion check would name: accepted here)
    meta = dataclasses.replace(bundled["bench_01"].meta, accept=("blocked_motion",))
    check_fit_runs([modified(bundled["bench_01"], low, "low", meta), bundled["bench_02"]], fit="valve")


def test_a_valve_command_zeroed_is_refused_by_fit_valve(bundled: dict[str, Run]) -> None:
    def zero(d: pd.DataFrame) -> pd.DataFrame:
        d["u1_out_V"] = 0.0
        return d
    # The pressures still fall with the exhaust "closed", but a command that never varies explains
    # that better than motion: the plausibility checks leave it to fit-valve, which names the valve
    # (before any solve).
    run = modified(bundled["bench_01"], zero, "zero")
    check_fit_runs([run], fit="valve")
    from pneuid.identify.fit import fit_valve

    with pytest.raises(PneuidError, match="u1_out: its command never varies"):
        fit_valve([run])


def test_motion_in_a_blocked_run_is_refused(bundled: dict[str, Run]) -> None:
    b = bundled["bench_01"]
    area, v0, half = b.meta.area_m2, b.meta.dead_volume_m3, b.meta.stroke_m / 2

    def moving(d: pd.DataFrame) -> pd.DataFrame:
        # the chambers' pressures as a piston swinging ±20 mm at 2 Hz would make them (polytropic)
        x = 0.02 * np.sin(2 * np.pi * 2.0 * d["time_s"].to_numpy())
        d["p1_Pa"] *= ((v0 + area * half) / (v0 + area * (half + x))) ** 1.2
        d["p2_Pa"] *= ((v0 + area * half) / (v0 + area * (half - x))) ** 1.2
        return d
    err = refused([modified(b, moving, "moving")])
    assert "piston moves" in err.problem and "x_blocked_m" in err.problem
    # a closed-loop free run given as a blocked one
    st = bundled["stage_01"]
    err = refused([Run(Path("stage_01_blocked.csv"), st.data.drop(columns="x_m"), b.meta)])
    assert "piston moves" in err.problem


def test_a_sample_step_far_from_the_expected_is_refused(bundled: dict[str, Run]) -> None:
    err = refused([modified(bundled["bench_01"], lambda d: d.iloc[::20].reset_index(drop=True), "decimated")])
    assert err.field == "column time_s" and "4 ms" in err.problem
    err = refused([modified(bundled["stage_01"], lambda d: d.iloc[::5].reset_index(drop=True), "decimated")],
                  fit="stage")
    assert err.field == "column time_s" and "T_s" in err.problem


def test_a_tiled_log_is_refused_with_its_seams(bundled: dict[str, Run]) -> None:
    def tiled(d: pd.DataFrame) -> pd.DataFrame:
        d = pd.concat([d] * 4, ignore_index=True)
        d["time_s"] = np.arange(len(d)) * 2e-4
        return d
    err = refused([modified(bundled["bench_01"], tiled, "tiled")])
    assert err.field == "rows" and "3 seams" in err.problem


def test_wrong_run_types_are_one_line(bundled: dict[str, Run]) -> None:
    err = refused([[bundled["bench_01"]]])
    assert err.source == "runs" and err.field == "[0]" and "got list" in err.problem
    err = refused(bundled["bench_01"].data)
    assert "got DataFrame" in err.problem
