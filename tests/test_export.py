"""Export for the real-time target: coefficients (JSON) and C that reproduces the Python controller.

The C check compiles the exported ``pneuid_controller.c`` with the system C compiler together with
a small driver, replays a logged scan through it (the measured y and the trajectory of a simulated
run) and compares u and the logged signals with the Python controller (its CasADi step function
evaluated sample by sample from ``initial_state``).

Tolerance. The generated C evaluates the same SX expression graph, in the same order, as CasADi's
virtual machine, and both call the same libm; compiled without ``-ffast-math`` and with
``-ffp-contract=off`` (no fused multiply-add) every operation rounds identically, so the outputs
are expected to agree bit for bit. We allow 1e-9 relative (plus 1e-9 of each signal's range as an
absolute floor for zero crossings): far above a few ulp of reordering a libm implementation might
introduce, far below any control-relevant difference. The one thing that could exceed it is a
comparison in the valve-inverse bisection flipping on a last-bit difference, which would show up
as a step of the bisection resolution (~3e-5 V), i.e. a real mismatch.
"""

from __future__ import annotations

import json
import subprocess
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from click.testing import CliRunner
from numpy.testing import assert_allclose

from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, LoopGains, controller_for, conventional, proposed
from pneuid.export import export_controller
from pneuid.runtime.compile import compiler
from pneuid.cli.export import export_command
from pneuid.sim.scan import run_scan
from pneuid.sim.simulator import COMMAND_COLUMNS

CFG = PlantConfig()
TS = CFG.timing.ts_s
RTOL = 1e-9

SPECS = {
    "proposed": proposed(pressure=(LoopGains(150.0, 1500.0),) * 2,
                         position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((80.0, 20.0, 0.3),))),
    "conventional": conventional(),
}

DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "pneuid_controller.h"

/* Reads rows "y0 y1 y2 e0 .. e4" from argv[1]; prints rc, u[4] and log[NLOG] per row.
 * Before the first row it checks the error paths: a step before init, and a NaN input after
 * init (which must leave the state and u alone, or the replay would not match). */
int main(int argc, char** argv) {
  static pneuid_ctrl_t ctrl;  /* static: zeroed, so not "ready" */
  double y[PNEUID_CTRL_NY], ext[PNEUID_CTRL_NEXT], u[PNEUID_CTRL_NU], lg[PNEUID_CTRL_NLOG];
  double bad[PNEUID_CTRL_NY];
  int i, rc, first = 1;
  FILE* f;
  if (argc != 2 || (f = fopen(argv[1], "r")) == NULL) return 2;
  for (;;) {
    for (i = 0; i < PNEUID_CTRL_NY; ++i) if (fscanf(f, "%lf", &y[i]) != 1) goto done;
    for (i = 0; i < PNEUID_CTRL_NEXT; ++i) if (fscanf(f, "%lf", &ext[i]) != 1) return 3;
    if (first) {
      if (pneuid_ctrl_step(&ctrl, y, ext, u, lg) != PNEUID_CTRL_EINIT) return 5;
      if (pneuid_ctrl_init(NULL, y) != PNEUID_CTRL_ENULL) return 6;
      if (pneuid_ctrl_init(&ctrl, y) != PNEUID_CTRL_OK) return 4;
      for (i = 0; i < PNEUID_CTRL_NU; ++i) u[i] = -1.0;
      bad[0] = y[0]; bad[1] = NAN; bad[2] = y[2];
      if (pneuid_ctrl_step(&ctrl, bad, ext, u, lg) != PNEUID_CTRL_ENONFINITE) return 7;
      for (i = 0; i < PNEUID_CTRL_NU; ++i) if (u[i] != -1.0) return 8;
      if (pneuid_ctrl_log_name(0) == NULL || pneuid_ctrl_log_name(PNEUID_CTRL_NLOG) != NULL) return 9;
      first = 0;
    }
    rc = pneuid_ctrl_step(&ctrl, y, ext, u, lg);
    printf("%d", rc);
    for (i = 0; i < PNEUID_CTRL_NU; ++i) printf(" %.17g", u[i]);
    for (i = 0; i < PNEUID_CTRL_NLOG; ++i) printf(" %.17g", lg[i]);
    printf("\n");
  }
done:
  fclose(f);
  return 0;
}
"""


@lru_cache(maxsize=None)
def _logged_scan(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(y, ext, u_logged) of a simulated scan with controller ``name`` — the log to replay."""
    spec = SPECS[name]
    f = run_scan(controller_for(spec, CFG), CFG).sim.frame
    y = f[["p1_Pa", "p2_Pa", "x_m"]].to_numpy()
    ext = np.column_stack([f[c].to_numpy() for c in ("x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3")]
                          + [np.zeros(len(f))])
    return y, ext, f[list(COMMAND_COLUMNS)].to_numpy()


def _python_replay(spec: CascadeSpec, y: np.ndarray, ext: np.ndarray, source: Path | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The Python controller, one step_function call per sample; u clipped to 0–10 V as the simulator does."""
    ctrl = controller_for(spec, CFG, source)
    step = ctrl.step_function(CFG)
    theta = ctrl.parameters(CFG)
    x = np.asarray(ctrl.initial_state(CFG, y[0]), dtype=float)
    us, logs = [], []
    for yk, ek in zip(y, ext):
        xn, u, lg = step(x, yk, ek, theta)
        x = np.asarray(xn, dtype=float).ravel()
        us.append(np.clip(np.asarray(u, dtype=float).ravel(), 0.0, 10.0))
        logs.append(np.asarray(lg, dtype=float).ravel())
    return np.array(us), np.array(logs)


def _c_replay(out: Path, tmp: Path, y: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cc = compiler()
    if cc is None:
        pytest.skip("no C compiler ($CC, cc, gcc or clang) on PATH: cannot check the exported C")
    (tmp / "driver.c").write_text(DRIVER)
    exe = tmp / "replay"
    build = subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", f"-I{out}",
                            str(tmp / "driver.c"), str(out / "pneuid_controller.c"), "-o", str(exe), "-lm"],
                           capture_output=True, text=True, timeout=240)
    assert build.returncode == 0 and not build.stderr.strip(), build.stderr[-3000:]
    rows = tmp / "rows.txt"
    np.savetxt(rows, np.column_stack([y, ext]), fmt="%.17g")
    run = subprocess.run([str(exe), str(rows)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, f"driver failed its API checks (exit {run.returncode})"
    res = np.loadtxt(run.stdout.splitlines(), ndmin=2)
    assert np.all(res[:, 0] == 0), "pneuid_ctrl_step returned an error code"
    return res[:, 1:5], res[:, 5:]


def _compare(u_c: np.ndarray, log_c: np.ndarray, u_py: np.ndarray, log_py: np.ndarray) -> float:
    """Assert C = Python within RTOL; return the largest relative deviation seen."""
    assert u_c.shape == u_py.shape and log_c.shape == log_py.shape
    worst = 0.0
    for c, p in ((u_c, u_py), (log_c, log_py)):
        scale = np.max(np.abs(p), axis=0)
        atol = RTOL * np.where(scale > 0, scale, 1.0)
        for j in range(p.shape[1]):
            assert_allclose(c[:, j], p[:, j], rtol=RTOL, atol=atol[j])
        worst = max(worst, float(np.max(np.abs(c - p) / np.maximum(np.abs(p), atol))))
    return worst


@pytest.mark.parametrize("name", list(SPECS))
def test_exported_c_reproduces_the_python_controller_on_a_logged_scan(name: str, tmp_path: Path) -> None:
    spec = SPECS[name]
    y, ext, u_logged = _logged_scan(name)
    res = export_controller(spec, CFG, tmp_path / "export", vectors=False, fmu=False)
    assert {p.name for p in res.files} == {"controller.json", "pneuid_controller.c", "pneuid_controller.h",
                                           "README.md"}
    u_py, log_py = _python_replay(spec, y, ext)
    # The replay is the controller that ran: it gives the logged commands (the simulator ran the same
    # graph compiled with -ffast-math, so allow a bisection step, (u_sat − u_crack)/2^18 ≈ 3e-5 V).
    assert np.quantile(np.abs(u_py - u_logged), 0.99) < 1e-4
    u_c, log_c = _c_replay(res.out_dir, tmp_path, y, ext)
    worst = _compare(u_c, log_c, u_py, log_py)
    print(f"{name}: max relative deviation C vs Python {worst:.3g} over {len(y)} samples")
    # The scan exercised the valve inverse on both valves of both chambers.
    assert np.ptp(u_c, axis=0).min() > 0.5


@pytest.mark.parametrize("name", list(SPECS))
def test_json_sections_reproduce_each_loop(name: str, tmp_path: Path) -> None:
    spec = SPECS[name]
    res = export_controller(spec, CFG, tmp_path, vectors=False, fmu=False)
    d = json.loads(res.json_path.read_text())
    assert d["sample_time_s"] == TS
    omega = 2 * np.pi * np.array([0.01, 0.1, 1.0, 7.0, 30.0, 80.0, 150.0, 400.0])
    rng = np.random.default_rng(1)
    e = rng.normal(size=400)
    loops = {"position": spec.position, "pressure1": spec.pressure[0], "pressure2": spec.pressure[1]}
    for key, gains in loops.items():
        dss = gains.block().discrete(TS)
        sos = np.array(d["loops"][key]["sos"])
        assert sos.shape[1] == 6 and np.all(sos[:, 3] == 1.0)
        _, h = scipy.signal.sosfreqz(sos, worN=omega * TS)
        assert_allclose(h, dss.frequency_response(omega), rtol=1e-9)
        # Direct form II transposed, sample by sample (scipy.signal.sosfilt is DF2T).
        ref = dss.simulate(e)
        assert_allclose(scipy.signal.sosfilt(sos, e), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    for i, p in enumerate(spec.predictor):
        pr = d["loops"][f"pressure{i + 1}"]["predictor"]
        assert pr["type"] == p.type
        if p.type == "msp":
            assert pr["buffer_length"] == round(p.tau_n_s / TS)
            assert pr["a"] == pytest.approx(np.exp(-p.eps_rad_s * TS), rel=1e-15)
            assert pr["K_b"] == pytest.approx(p.K * -np.expm1(-p.eps_rad_s * TS) / p.eps_rad_s, rel=1e-15)
    A, M = CFG.geometry.area_m2, CFG.geometry.mass_kg
    assert d["feedforward"]["pdot_gain_kg_m2"] == pytest.approx(M / (2 * A))
    assert d["feedforward"]["force_gain_kg"] == M
    assert d["force_split"] == {**d["force_split"], "p_set_Pa": CFG.p_set, "two_area_m2": 2 * A}
    assert d["velocity_filter"]["a"] == pytest.approx(np.exp(-2 * np.pi * spec.velocity_filter_hz * TS))
    inv = d["valve_inverse"]
    assert inv["model"] == "plant" and inv["bisection_iterations"] == 18 and len(inv["valves"]) == 4
    assert d["state"]["size"] == sum(p["size"] for p in d["state"]["layout"]) == res.n_state
    h_text = res.h_path.read_text()
    assert f"#define PNEUID_CTRL_NX {res.n_state}" in h_text
    assert "pneuid_ctrl_step" in h_text and "malloc" not in res.c_path.read_text()
    assert "pneuid_ctrl_init" in res.readme_path.read_text()


def test_cli_exports_and_reports_what_it_wrote(tmp_path: Path) -> None:
    ctl = SPECS["proposed"].save(tmp_path / "ctl.toml")
    out = tmp_path / "target"
    r = CliRunner().invoke(export_command, [str(ctl), "--out", str(out), "--no-vectors", "--no-fmu"])
    assert r.exit_code == 0, r.output
    for name in ("controller.json", "pneuid_controller.c", "pneuid_controller.h", "README.md"):
        assert (out / name).is_file() and name in r.output
    assert not list(out.glob(".*.tmp"))
    assert json.loads((out / "controller.json").read_text())["controller"]["source"] == str(ctl)


@pytest.mark.parametrize(
    ("content", "words"),
    [
        ("[controller]\nstructure = 'proposed'\n", "controller.ts_s"),
        ("not toml [", "not valid TOML"),
    ],
)
def test_bad_controller_file_is_one_line_and_writes_nothing(tmp_path: Path, content: str, words: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(content)
    out = tmp_path / "target"
    out.mkdir()
    (out / "keep.txt").write_text("an earlier file")
    r = CliRunner().invoke(export_command, [str(bad), "--out", str(out)])
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.toml" in lines[0] and words in lines[0], r.output
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_sample_time_mismatch_is_refused_before_writing(tmp_path: Path) -> None:
    ctl = conventional(ts_s=2e-3).save(tmp_path / "slow.toml")
    out = tmp_path / "never"
    r = CliRunner().invoke(export_command, [str(ctl), "--out", str(out)])
    assert r.exit_code == 1 and "controller.ts_s" in r.output and "differs" in r.output
    assert not out.exists()


def test_fitted_valve_model_is_described_and_exported_exactly(tmp_path: Path) -> None:
    from dataclasses import replace

    import pneuid.identify.valve_model as vm

    from pneuid.config import VALVE_NAMES

    coef = np.array([[0.0, 0.0], [2.0e-4, 3.0e-4], [6.0e-4, 8.0e-4], [1.1e-3, 1.4e-3]])
    maps = tuple(vm.ValveMap(n, 1.5, 9.0, 1.2e5, 4.8e5, coef * (1.0 + 0.05 * j))
                 for j, n in enumerate(VALVE_NAMES))
    vm.ValveModel(maps, 0.008, 0.002).save(tmp_path / "valve.json")
    spec = replace(SPECS["proposed"], valve_model="valve.json")
    ctl = spec.save(tmp_path / "ctl.toml")
    res = export_controller(spec, CFG, tmp_path / "export", source=ctl, vectors=False, fmu=False)
    inv = json.loads(res.json_path.read_text())["valve_inverse"]
    assert inv["model"] == "fitted" and inv["file"] == str(tmp_path / "valve.json")
    assert inv["polynomial"]["valves"][3]["coefficients_kg_s"] == (coef * 1.15).tolist()
    assert inv["bisections"] > 0 and "fit" not in inv["polynomial"]
    y, ext, _ = _logged_scan("proposed")  # any logged y/ext will do: the replay is open loop
    u_py, log_py = _python_replay(spec, y, ext, ctl)
    u_c, log_c = _c_replay(res.out_dir, tmp_path, y, ext)
    worst = _compare(u_c, log_c, u_py, log_py)
    assert np.ptp(u_c, axis=0).min() > 0.5
    print(f"fitted valve model: max relative deviation C vs Python {worst:.3g} over {len(y)} samples")
