"""Iterative learning of the feedforward table: the update law, the convergence check, --from-log
against the online loop, the learned controller file, and the exported C playing the table."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from numpy.testing import assert_allclose

from pneuid.cli import main
from pneuid.config import PlantConfig
from pneuid.control.cascade import (
    LEARNED_COLUMN,
    LearnedFeedforward,
    LoopGains,
    controller_for,
    load_controller,
    proposed,
    with_model_feedforward,
)
from pneuid.errors import InputError
from pneuid.learn import LearnOptions, convergence, design_model, ilc_update, learn, update_from_log
from pneuid.sim.scan import run_scan
from pneuid.trajectory import scan_trajectory

CFG = PlantConfig()
TS = CFG.timing.ts_s
BASE = with_model_feedforward(proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                                       position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((80.0, 20.0, 0.3),))), CFG)
SHORT = scan_trajectory(ts=TS, stroke_m=0.02, dwell_s=0.05)


def _trial(spec, seed):  # type: ignore[no-untyped-def]
    return run_scan(controller_for(spec, CFG), CFG, trajectory=SHORT, seed=seed).sim.frame


def test_one_update_inverts_the_design_model_within_q() -> None:
    """e = −P·S·(f − f*) on the design model: with α = 1, one update gives Q·f*."""
    model = design_model(BASE, CFG)
    opts = LearnOptions(gain=1.0, q_cutoff_hz=30.0, q_order=2)
    n = 4096
    t = np.arange(n) * TS
    # M·a of a smooth bump: zero net impulse, so the response has died out long before the end.
    u = (t - 0.5) / 0.05
    f_star = 20.0 * (2 * u * u - 1) * np.exp(-u * u)
    nfft = 8192
    w = 2 * np.pi * np.fft.rfftfreq(nfft, TS)
    ps = np.zeros_like(w, dtype=complex)
    ps[1:] = model.process_sensitivity(w[1:])
    e = np.fft.irfft(ps * np.fft.rfft(f_star, nfft), nfft)[:n]
    f1 = ilc_update(np.zeros(n), e, model, opts)
    q = 1 / (1 + (w / (2 * np.pi * 30.0)) ** 4)
    want = np.fft.irfft(q * np.fft.rfft(f_star, nfft), nfft)[:n]
    # (the last samples see the end of the finite trial)
    assert_allclose(f1[:4000], want[:4000], atol=1e-4 * np.max(f_star))
    assert np.max(np.abs(f1 - f_star)) < 0.05 * np.max(f_star)


def test_convergence_condition_on_the_design_model() -> None:
    model = design_model(BASE, CFG)
    opts = LearnOptions(gain=0.5, q_cutoff_hz=15.0)
    c = convergence(model, opts)
    q = 1 / (1 + (c.freq_hz / 15.0) ** 4)
    assert_allclose(c.curves["design"], 0.5 * q, rtol=1e-9)  # L is the design model's inverse
    assert c.peak() < 1 and set(c.curves) >= {"design", "delay +2 ms", "mass +30 %", "valve gain -20 %"}


def test_learning_lowers_the_error_and_from_log_gives_the_online_update(tmp_path: Path) -> None:
    model = design_model(BASE, CFG)
    opts = LearnOptions(iterations=1)
    frames = []

    def trial(spec, seed):  # type: ignore[no-untyped-def]
        frames.append(_trial(spec, seed))
        return frames[-1]

    res = learn(BASE, CFG, trial, model, opts)
    # trial 0 runs twice (the noise floor), then one update
    assert len(frames) == 3 and [r["iteration"] for r in res.iterations] == [0, 1]
    assert res.iterations[0]["repeat_rms_position_error_m"] > 0 and res.meta["floor"]["sigma_m"] > 0
    assert res.iterations[1]["rms_position_error_m"] < res.iterations[0]["rms_position_error_m"]
    online = frames[2]["f_exc_N"].to_numpy()  # the table trial 1 ran with (played through f_exc)
    e0 = [f["x_ref_m"].to_numpy() - f["x_m"].to_numpy() for f in frames[:2]]
    want = ilc_update(np.zeros(len(e0[0])), 0.5 * (e0[0] + e0[1]), model, opts)  # the mean of the pair
    assert_allclose(want, online, rtol=0, atol=1e-12)
    # The command line's --from-log on one run, saved as a logged CSV, writes that run's update.
    offline = update_from_log(frames[0], np.zeros(len(frames[0])), model, opts)
    ctl = BASE.save(tmp_path / "ctl.toml")
    log = tmp_path / "run.csv"
    frames[0][["time_s", "x_ref_m", "x_m"]].to_csv(log, index=False, float_format="%.17g")
    r = CliRunner().invoke(main, ["learn", "--controller", str(ctl), "--from-log", str(log), "--out",
                                  str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    table = pd.read_csv(tmp_path / "out" / "feedforward.csv")[LEARNED_COLUMN].to_numpy()
    assert_allclose(table, offline, rtol=0, atol=1e-9 * np.max(np.abs(offline)))
    learned = load_controller(tmp_path / "out" / "controller_learned.toml")
    assert learned.learned is not None and len(learned.learned.values) == len(online)


def _offset_trials(errors):  # type: ignore[no-untyped-def]
    """Synthetic trials whose error is the next array of ``errors`` (whatever the table)."""
    it = iter(errors)

    def trial(spec, seed):  # type: ignore[no-untyped-def]
        e = next(it)
        x_ref = 0.01 * np.sin(np.arange(len(e)) * TS * 20)
        return pd.DataFrame({"time_s": np.arange(len(e)) * TS, "x_ref_m": x_ref, "x_m": x_ref - e})

    return trial


def test_learning_stops_when_the_error_grows_beyond_the_floor() -> None:
    model = design_model(BASE, CFG)
    # no noise (the pair agrees): the floor is zero, and a threefold rise is divergence
    res = learn(BASE, CFG, _offset_trials([np.full(500, v) for v in (1e-5, 1e-5, 3e-5, 9e-5)]), model,
                LearnOptions(iterations=5))
    assert res.status == "diverging" and len(res.iterations) == 2
    assert res.meta["floor"]["sigma_m"] == 0.0
    assert np.all(res.table == 0)  # the best table is the first one


def test_learning_at_the_noise_floor_is_converged_and_keeps_the_best_table() -> None:
    """The trials of the issue: the error falls to the floor and wanders there: converged, not diverging."""
    model = design_model(BASE, CFG)
    rng = np.random.default_rng(5)
    n = 2000
    shape = np.sin(np.arange(n) * TS * 2 * np.pi * 1.5)
    sigma = 1.1e-6

    def errors():  # type: ignore[no-untyped-def]
        # a deterministic part halving per trial on top of white noise of sigma (trial 0 twice)
        for d in (3.0e-6, 3.0e-6, 1.5e-6, 0.7e-6, 0.35e-6, 0.2e-6, 0.1e-6):
            yield d * np.sqrt(2) * shape + rng.normal(0.0, sigma, n)

    run = _offset_trials(list(errors()))
    tables = []

    def trial(spec, seed):  # type: ignore[no-untyped-def]
        tables.append(np.zeros(n) if spec.learned is None else np.array(spec.learned.values))
        return run(spec, seed)

    res = learn(BASE, CFG, trial, model, LearnOptions(iterations=10))
    floor = res.meta["floor"]
    assert floor["sigma_m"] == pytest.approx(sigma, rel=0.05)  # σ of the pair's difference, over 2000 samples
    assert floor["floor_rms_m"] == pytest.approx(sigma * np.sqrt(2 / 1.5), rel=0.05)
    assert res.status == "converged" and res.converged
    runs = [res.iterations[0]["rms_position_error_m"], res.iterations[0]["repeat_rms_position_error_m"]]
    rms = runs + [r["rms_position_error_m"] for r in res.iterations[1:]]  # per run, as the tables list
    assert res.iterations[-1]["at_floor"] and res.iterations[-2]["at_floor"]  # two trials in the band
    best = int(np.argmin(rms))
    assert res.meta["best_trial"]["iteration"] == max(best - 1, 0)
    assert len(rms) < 9 and "noise floor" in res.report()
    assert_allclose(res.table, tables[best], rtol=0, atol=0)  # the table the best trial ran with
    assert np.any(tables[best] != tables[-1]) or best == len(rms) - 1


def test_learned_controller_file_checks_its_table(tmp_path: Path) -> None:
    (tmp_path / "ff.csv").write_text("time_s,f_learn_N\n0,1.5\n0.001,2.5\n")
    spec = replace(BASE, learned=LearnedFeedforward("ff.csv", (1.5, 2.5)))
    path = spec.save(tmp_path / "ctl.toml")
    assert load_controller(path) == spec
    frame = controller_for(spec, CFG).complete_ext(SHORT.to_frame(), CFG)
    assert frame["f_exc_N"].iloc[:3].tolist() == [1.5, 2.5, 0.0]
    (tmp_path / "ff.csv").write_text("time_s,f_learn_N\n0,1.5\n0.001,2.6\n")
    with pytest.raises(InputError, match="learned.sha256"):
        load_controller(path)
    (tmp_path / "ff.csv").write_text("time_s,f_learn_N\n0,1.5\n0.001,nan\n")
    with pytest.raises(InputError, match="row 3"):
        load_controller(path)
    (tmp_path / "ff.csv").unlink()
    r = CliRunner().invoke(main, ["simulate", "--controller", str(path)])
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert r.exit_code == 1 and len(lines) == 1 and "learned.file" in lines[0], r.output


def test_learn_cli_writes_its_files_and_simulate_reads_the_result(tmp_path: Path) -> None:
    ctl = BASE.save(tmp_path / "ctl.toml")
    out = tmp_path / "learn"
    r = CliRunner().invoke(main, ["learn", "--controller", str(ctl), "--iterations", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    for name in ("learn.json", "feedforward.csv", "controller_learned.toml", "learn.png"):
        assert (out / name).is_file()
    d = json.loads((out / "learn.json").read_text())
    assert {"max_position_error_m", "rms_position_error_m", "converged"} <= set(d["iterations"][0])
    assert d["convergence_condition"]["design"]["max"] < 1
    r = CliRunner().invoke(main, ["simulate", "--controller", str(out / "controller_learned.toml")])
    assert r.exit_code == 0, r.output


def test_exported_c_plays_the_learned_table(tmp_path: Path) -> None:
    from test_export import _c_replay, _compare, _python_replay

    from pneuid.export import export_controller

    rng = np.random.default_rng(3)
    n = len(SHORT.timepts)
    values = tuple(float(v) for v in 5.0 * np.sin(np.arange(n - 100) * 0.01) + rng.normal(0, 0.1, n - 100))
    (tmp_path / "ff.csv").write_text("f_learn_N\n" + "\n".join(repr(v) for v in values) + "\n")
    spec = replace(BASE, learned=LearnedFeedforward("ff.csv", values))
    ctl = spec.save(tmp_path / "ctl.toml")
    ctrl = controller_for(spec, CFG)
    f = run_scan(ctrl, CFG, trajectory=SHORT).sim.frame
    y = f[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
    plain = ctrl.complete_ext(SHORT.to_frame().assign(f_exc_N=0.0, f_learn_N=0.0), CFG)
    ext_c = plain[list(ctrl.ext_names)].to_numpy()  # the C wrapper adds the table itself
    ext_py = ctrl.complete_ext(SHORT.to_frame(), CFG)[list(ctrl.ext_names)].to_numpy()
    res = export_controller(spec, CFG, tmp_path / "export", source=ctl, vectors=False, fmu=False)
    assert json.loads(res.json_path.read_text())["learned_feedforward"]["samples"] == len(values)
    u_py, log_py = _python_replay(spec, y, ext_py, ctl)
    u_c, log_c = _c_replay(res.out_dir, tmp_path, y, ext_c)
    _compare(u_c, log_c, u_py, log_py)


def test_read_log_and_learn_from_log(tmp_path: Path) -> None:
    from pneuid.learn import learn_from_log, read_log

    log = tmp_path / "log.csv"
    log.write_text("time_s,x_ref_m\n0,0\n0.001,0\n")
    with pytest.raises(InputError, match=r"log\.csv: x_m: missing column"):
        read_log(log, TS)
    log.write_text("time_s,x_ref_m,x_m\n0,0,0\n0.002,0,0\n")
    with pytest.raises(InputError, match=r"log\.csv: time_s: must step uniformly"):
        read_log(log, TS)
    n = 400
    t = np.arange(n) * TS
    x_ref = 0.01 * np.sin(2 * np.pi * 2.0 * t)
    pd.DataFrame({"time_s": t, "x_ref_m": x_ref, "x_m": x_ref - 2e-6}).to_csv(log, index=False, float_format="%.17g")
    model = design_model(BASE, CFG)
    opts = LearnOptions(iterations=1)
    res = learn_from_log(BASE, log, model, opts)
    assert res.status == "updated from log" and res.meta == {"from_log": str(log)}
    assert res.iterations[0]["max_position_error_m"] == pytest.approx(2e-6, rel=1e-9)
    assert_allclose(res.table, update_from_log(read_log(log, TS), np.zeros(n), model, opts), rtol=0, atol=0)


def _log(frame: pd.DataFrame, path: Path, table_sha: str | None) -> Path:
    """A logged trial as a rig script writes it: the CSV and a sidecar naming the table it ran with."""
    frame[["time_s", "x_ref_m", "x_m"]].to_csv(path, index=False, float_format="%.17g")
    if table_sha is not None:
        path.with_suffix(".toml").write_text(f'[notes]\nlearned_sha256 = "{table_sha}"\n')
    return path


def test_from_log_with_a_state_folder_gives_the_tables_of_online_learning(tmp_path: Path) -> None:
    """run → log → learn --from-log --state → run …: five logged trials, the tables of five online trials."""
    from pneuid.learn import learn_from_log_state, read_state

    model = design_model(BASE, CFG)
    opts = LearnOptions(iterations=3, settle=10)  # five trials: 0, 0', 1, 2, 3
    online_tables, frames = [], []

    def trial(spec, seed):  # type: ignore[no-untyped-def]
        online_tables.append(np.zeros(len(SHORT.timepts)) if spec.learned is None else np.array(spec.learned.values))
        frames.append(_trial(spec, seed))
        return frames[-1]

    res = learn(BASE, CFG, trial, model, opts)
    assert len(online_tables) == 5 and res.status == "iterations exhausted"
    ctl = BASE.save(tmp_path / "ctl.toml")
    state = tmp_path / "state"
    spec = BASE
    for j in range(5):
        # The rig runs the state's controller: its trial j is the online trial j (same seed) exactly when
        # the table is the same, which the sidecar's sha256 of the online table proves to the state.
        sha = None if j == 0 else LearnedFeedforward("t", tuple(map(float, online_tables[j]))).digest()
        assert sha is None or sha == spec.learned.digest()
        log = _log(frames[j], tmp_path / f"run{j}.csv", sha)
        out, paths = learn_from_log_state(BASE, log, model, opts, state, ctl, plot=False)
        spec = load_controller(paths["toml"])  # what the rig runs next
    st = read_state(state)
    assert [r["iteration"] for r in st["records"]] == [0, 0, 1, 2, 3] and st["status"] == "iterations exhausted"
    for i, want in enumerate(online_tables):
        got = pd.read_csv(state / "tables" / f"table_{i:03d}.csv")[LEARNED_COLUMN].to_numpy()
        assert_allclose(got, want, rtol=0, atol=1e-12 * max(1.0, np.max(np.abs(want))))
    assert_allclose(np.array(spec.learned.values), res.table, rtol=0, atol=1e-12 * np.max(np.abs(res.table)))
    for a, b in zip([r for r in st["records"] if not r.get("repeat")], res.iterations):
        assert a["rms_position_error_m"] == pytest.approx(b["rms_position_error_m"], rel=1e-12)
    assert st["floor"]["sigma_m"] == pytest.approx(res.meta["floor"]["sigma_m"], rel=1e-12)
    with pytest.raises(InputError, match="learning has ended"):
        learn_from_log_state(BASE, log, model, opts, state, ctl)


def test_from_log_state_refuses_the_wrong_table_and_logs_it_cannot_align(tmp_path: Path) -> None:
    from pneuid.learn import learn_from_log_state

    ctl = BASE.save(tmp_path / "ctl.toml")
    state = tmp_path / "state"
    frame = _trial(BASE, 0)
    run = CliRunner().invoke
    log0 = _log(frame, tmp_path / "run0.csv", None)
    model, opts = design_model(BASE, CFG), LearnOptions()  # the command line's defaults
    learn_from_log_state(BASE, log0, model, opts, state, ctl, plot=False)
    expected = load_controller(state / "controller_learned.toml").learned.digest()
    before = (state / "state.json").read_text()

    def refused(log: Path, *match: str) -> None:
        r = run(main, ["learn", "--from-log", str(log), "--state", str(state)])
        assert r.exit_code == 1 and "Traceback" not in r.output, r.output
        for m in match:
            assert m in r.output, r.output
        assert (state / "state.json").read_text() == before  # nothing taken

    refused(_log(frame, tmp_path / "nosidecar.csv", None), "names no table", expected)
    refused(_log(frame, tmp_path / "wrong.csv", "0123456789abcdef"), "made with the table 0123456789abcdef",
            f"expects {expected}")
    n, cols = len(frame), ["time_s", "x_ref_m", "x_m"]
    late = frame[cols].copy()
    for c in ("x_ref_m", "x_m"):  # 50 samples late, same length: the end is missing
        late[c] = np.concatenate([np.full(50, frame[c].iloc[0]), frame[c].to_numpy()[:-50]])
    refused(_log(late, tmp_path / "late.csv", expected), "ends 50 samples", "the reference starts 50 samples, 0.050 s, into the log")
    refused(_log(frame.iloc[: n - 200], tmp_path / "short.csv", expected), "ends 200 samples", "truncated")
    i = int(np.argmax(np.abs(np.diff(frame["x_ref_m"].to_numpy())) > 0)) + n // 4  # in the middle of the motion
    hold = pd.concat([frame[cols].iloc[:i]] + [frame[cols].iloc[i:i + 1]] * 1000 + [frame[cols].iloc[i:]],
                     ignore_index=True).assign(time_s=lambda d: np.arange(len(d)) * TS)
    refused(_log(hold, tmp_path / "hold.csv", expected), "does not match the state's reference")
    # a log that starts the scan 50 samples in and runs long is cut to the reference
    longer = pd.concat([frame[cols].iloc[:1]] * 50 + [frame[cols]] + [frame[cols].iloc[-1:]] * 30,
                       ignore_index=True).assign(time_s=lambda d: np.arange(len(d)) * TS)
    learn_from_log_state(BASE, _log(longer, tmp_path / "longer.csv", expected), model, opts, state, ctl, plot=False)
    st = json.loads((state / "state.json").read_text())
    assert st["records"][1]["aligned_offset_samples"] == 50 and st["records"][1]["repeat"]
    assert st["floor"]["sigma_m"] == 0.0  # the same trial twice: no noise between them


@pytest.mark.slow
def test_beyond_on_the_true_plant_learns_to_the_floor_and_exits_0(bench_fit, tmp_path: Path) -> None:  # noqa: ANN001
    """The issue's run: beyond (model feedforward) tuned on the bench_01 valve fit, `learn --plant
    datasets/true_plant.toml --iterations 10`: the error falls to the noise floor and learning is
    converged (exit 0), the best table kept; measured: converged at trial 3, 4.9 µm max."""
    from pneuid.tuning import tuner

    valve = bench_fit.model.save(tmp_path / "valve.json")
    ctl = tuner.tune(CFG, bench_fit.model, "beyond", valve_model="valve.json").save(tmp_path / "beyond.toml")
    true_plant = Path(__file__).resolve().parents[1] / "datasets" / "true_plant.toml"
    out = tmp_path / "learn"
    r = CliRunner().invoke(main, ["learn", "--controller", str(ctl), "--plant", str(true_plant), "--iterations", "10",
                                  "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "learn.json").read_text())
    assert d["status"] == "converged" and d["floor"]["sigma_m"] > 0
    best = d["best_trial"]
    assert best["max_position_error_m"] < 0.5 * d["iterations"][0]["max_position_error_m"]
    assert all(r["rms_position_error_m"] <= d["floor"]["band_rms_m"] for r in d["iterations"][-2:])
    assert valve.is_file()
