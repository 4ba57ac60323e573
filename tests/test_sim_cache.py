"""The compile cache: one compiled simulator per controller structure, and entries that survive damage."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

import pneuid.runtime.compile as comp
import pneuid.sim.simulator as simmod
from pneuid.config import VALVE_NAMES, PlantConfig
from pneuid.control.cascade import CascadeController, LoopGains, PredictorSpec, conventional, proposed
from pneuid.sim.scan import run_scan

CFG = PlantConfig()
ROOT = Path(__file__).resolve().parents[1]
needs_cc = pytest.mark.skipif(comp.compiler() is None, reason="no C compiler: nothing is compiled or cached")


def _valve_model(scale: float = 1.0):  # noqa: ANN202
    import pneuid.identify.valve_model as vm

    coef = np.array([[0.0, 0.0], [2.0e-4, 3.0e-4], [6.0e-4, 8.0e-4], [1.1e-3, 1.4e-3]])
    maps = tuple(vm.ValveMap(n, 1.5 + 0.1 * j, 9.0, 1.2e5, 4.8e5, scale * coef * (1.0 + 0.05 * j))
                 for j, n in enumerate(VALVE_NAMES))
    return vm.ValveModel(maps, 0.008, 0.002)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("PNEUID_CACHE", str(d))
    monkeypatch.delenv("PNEUID_CACHE_MAX_ENTRIES", raising=False)
    monkeypatch.setattr(comp, "_LOADED", {})
    monkeypatch.setattr(simmod, "_RUNS", {})
    return d


# --------------------------------------------------------------------------- one function per structure
def test_gains_and_valve_coefficients_do_not_change_the_structure_key() -> None:
    a = CascadeController(proposed(), _valve_model())
    b = CascadeController(replace(proposed(K=(0.5, 0.6), eps_rad_s=3.0), position=LoopGains(5000.0, 9000.0, 6.0, 30.0),
                                  pressure=(LoopGains(90.0, 800.0), LoopGains(80.0, 700.0)), feedforward=False,
                                  velocity_filter_hz=150.0), _valve_model(1.7))
    assert a.structure_key(CFG) == b.structure_key(CFG)
    assert not np.array_equal(a.parameters(CFG), b.parameters(CFG))
    # The structure does change the key: a notch (two more states), a longer buffer, the plant's valve law.
    notch = replace(proposed(), position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((60.0, 10.0, 0.3),)))
    longer = proposed(tau_n_s=0.012)
    for other in (CascadeController(notch, _valve_model()), CascadeController(longer, _valve_model()),
                  CascadeController(proposed())):
        assert other.structure_key(CFG) != a.structure_key(CFG)


def test_parametric_valve_inverse_equals_the_fitted_models_own() -> None:
    model = _valve_model()
    ctl = CascadeController(conventional(), model)
    from pneuid.control.cascade import _Reader

    theta = ca.DM(ctl.parameters(CFG))
    assert ctl.step_function(CFG).size1_in(3) == theta.size1()
    # Read the valve part of θ as step_function does (it comes after the linear blocks).
    r = _Reader(ca.SX.sym("t", theta.size1()))
    n_linear = theta.size1() - sum(v.coefficients.size + 7 for v in model.valves)
    r.at = n_linear
    inv = ctl._nl_inverse(CFG, r)
    mdot, p = ca.SX.sym("mdot"), ca.SX.sym("p")
    mdots = np.linspace(-4e-3, 4e-3, 41)
    ps = np.linspace(1.1e5, 4.9e5, 13)
    M, P = np.meshgrid(mdots, ps)
    for chamber in (1, 2):
        f = ca.Function("f", [mdot, p, r.theta], list(inv[chamber - 1](mdot, p)))
        ref = model.commands_function(chamber)
        got = np.array([[float(v) for v in f(m, q, theta)] for m, q in zip(M.ravel(), P.ravel())])
        want = np.array([[float(v) for v in ref(m, q)] for m, q in zip(M.ravel(), P.ravel())])
        assert_allclose(got, want, rtol=0, atol=1e-12)


@needs_cc
def test_a_second_controller_of_the_same_structure_reuses_the_compiled_simulator(
        cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    built = []
    orig = comp._build
    monkeypatch.setattr(comp, "_build", lambda *a: (built.append(a[-1].name), orig(*a))[1])
    a = replace(proposed(), name="a")
    b = replace(proposed(K=(0.5, 0.2)), name="b", pressure=(LoopGains(70.0, 650.0), LoopGains(50.0, 550.0)))
    ra = run_scan(CascadeController(a, _valve_model()), CFG).sim
    n_after_a = len(built)
    rb = run_scan(CascadeController(b, _valve_model(1.3)), CFG).sim
    assert n_after_a >= 1 and len(built) == n_after_a  # b compiled nothing
    assert ra.native and rb.native
    # A new process (empty in-memory tables) finds the libraries on disk: still nothing compiled.
    monkeypatch.setattr(comp, "_LOADED", {})
    monkeypatch.setattr(simmod, "_RUNS", {})
    rb2 = run_scan(CascadeController(b, _valve_model(1.3)), CFG).sim
    assert len(built) == n_after_a
    assert_allclose(rb2.frame["x_m"], rb.frame["x_m"], rtol=0, atol=0)
    # θ really reaches the shared library: b's run is b's (the virtual machine builds b from scratch).
    vm = run_scan(CascadeController(b, _valve_model(1.3)), CFG, compiled=False).sim
    assert not np.allclose(ra.frame["u1_in_V"], rb.frame["u1_in_V"])
    assert_allclose(rb.frame["u1_in_V"], vm.frame["u1_in_V"], rtol=1e-9, atol=1e-9)
    assert_allclose(rb.frame["true_p1_Pa"], vm.frame["true_p1_Pa"], rtol=1e-9)


def test_parametric_step_matches_the_blocks_own_discretisation() -> None:
    # The position loop alone: θ-driven matrices against DiscreteSS.step of the spec's own block.
    spec = replace(conventional(), position=LoopGains(3000.0, 6000.0, 4.0, 40.0, ((60.0, 12.0, 0.3),)),
                   feedforward=False)
    ctl = CascadeController(spec)
    step = ctl.step_function(CFG)
    theta = ctl.parameters(CFG)
    cx = spec.position.block().discrete(CFG.timing.ts_s)
    rng = np.random.default_rng(1)
    x = np.zeros(ctl.n_state(CFG.timing.ts_s))
    xb = np.zeros(cx.n_states)
    for _ in range(50):
        e = rng.normal(0.0, 1e-3)
        y = np.array([CFG.p_set, CFG.p_set, -e])
        xn, _, log = step(x, y, np.zeros(5), theta)
        xb, f = cx.step(xb, e)
        assert float(log[0]) == pytest.approx(f, rel=1e-12, abs=1e-9)
        x = np.asarray(xn).ravel()


# --------------------------------------------------------------------------- robustness of entries
def _tiny(k: float) -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("pneuid_test_tiny", [x], [x * k + 1.0])


def _rewrite(path: Path, data: bytes) -> None:
    # A new file renamed over the entry: this process has the old library mapped, and writing
    # into a mapped library in place would crash this process, not test the cache.
    tmp = path.with_name(path.name + ".damaged")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _only_entry(d: Path) -> Path:
    libs = list(d.glob("*.so"))
    assert len(libs) == 1, libs
    return libs[0]


_RECOMPILE = """
import sys, casadi as ca
from pneuid.runtime.compile import compile_function
x = ca.SX.sym("x")
f, native = compile_function(ca.Function("pneuid_test_tiny", [x], [x * float(sys.argv[1]) + 1.0]))
print(native, float(f(2.0)))
"""


def _recompile_in_new_process(d: Path, k: float) -> subprocess.CompletedProcess[str]:
    # A fresh process: the damaged file was never loaded there, as after a crash or a full disk.
    env = dict(os.environ, PNEUID_CACHE=str(d), PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", _RECOMPILE, str(k)], capture_output=True, text=True, env=env,
                          timeout=120)


@needs_cc
@pytest.mark.parametrize("damage", ["flip_bytes", "truncate_library", "delete_sidecar", "truncate_sidecar",
                                    "sidecar_not_json"])
def test_a_corrupt_or_partial_entry_is_rebuilt(cache: Path, damage: str) -> None:
    f, native = comp.compile_function(_tiny(3.0))
    assert native and float(f(2.0)) == 7.0
    lib = _only_entry(cache)
    good = lib.read_bytes()
    side = lib.with_suffix(".json")
    assert json.loads(side.read_text())["size"] == len(good)
    if damage == "flip_bytes":  # same size, still an ELF file: only the checksum tells
        data = bytearray(good)
        mid = len(data) // 2
        data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])
        _rewrite(lib, bytes(data))
    elif damage == "truncate_library":
        _rewrite(lib, good[: len(good) // 3])
    elif damage == "delete_sidecar":
        side.unlink()
    elif damage == "truncate_sidecar":
        _rewrite(side, side.read_bytes()[:10])
    else:
        _rewrite(side, b"garbage")
    r = _recompile_in_new_process(cache, 3.0)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "7.0"]
    assert "Traceback" not in r.stderr and "rebuilding" in r.stderr
    assert _only_entry(cache).read_bytes() == good  # rebuilt whole (same source, same compiler)
    assert comp.entry_is_valid(lib)


@needs_cc
def test_a_sound_entry_is_reused_without_a_word(cache: Path) -> None:
    comp.compile_function(_tiny(3.0))
    lib = _only_entry(cache)
    before = lib.stat().st_mtime_ns
    r = _recompile_in_new_process(cache, 3.0)
    assert r.returncode == 0 and r.stdout.split() == ["True", "7.0"] and "rebuilding" not in r.stderr
    assert lib.stat().st_mtime_ns == before


@needs_cc
def test_entries_are_written_atomically_and_leave_no_build_folders(cache: Path) -> None:
    comp.compile_function(_tiny(5.0))
    names = sorted(p.name for p in cache.iterdir())
    assert [n for n in names if n.endswith(".so")] and [n for n in names if n.endswith(".json")]
    assert not [n for n in names if n.startswith(".build-") or n.endswith(".tmp")]


@needs_cc
def test_the_cache_keeps_only_the_most_recent_entries(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PNEUID_CACHE_MAX_ENTRIES", "2")
    for k in (1.0, 2.0, 3.0, 4.0):
        comp.compile_function(_tiny(k))
    assert len(list(cache.glob("*.so"))) == 2
    assert len(list(cache.glob("*.json"))) == 2
    f, native = comp.compile_function(_tiny(4.0))  # the newest is still there
    assert native and float(f(1.0)) == 5.0


@needs_cc
def test_cache_clear_empties_it(cache: Path) -> None:
    from click.testing import CliRunner

    from pneuid.cli import main

    comp.compile_function(_tiny(6.0))
    (cache / "notes.txt").write_text("not ours")
    r = CliRunner().invoke(main, ["cache", "clear"])
    assert r.exit_code == 0, r.output
    assert "removed 1 compiled library" in r.output
    assert sorted(p.name for p in cache.iterdir() if not p.name.startswith(".lock")) == ["notes.txt"]
    f, native = comp.compile_function(_tiny(6.0))  # rebuilt on demand
    assert native and float(f(1.0)) == 7.0


def test_cache_clear_on_a_missing_folder_says_so(cache: Path) -> None:
    from click.testing import CliRunner

    from pneuid.cli import main

    r = CliRunner().invoke(main, ["cache", "clear"])
    assert r.exit_code == 0 and "removed 0 compiled libraries" in r.output


def test_predictor_spec_still_builds_its_compensator() -> None:
    # The structure key reads the compensator's taps; a Smith predictor has the same two taps as msp.
    ctl = CascadeController(replace(proposed(), predictor=(PredictorSpec("smith", 1.0, 0.0, 0.010),
                                                           PredictorSpec("msp", 0.3, 6.28, 0.010))))
    assert ctl.structure_key(CFG).startswith("cascade_")


@needs_cc
def test_code_is_generated_without_changing_the_working_directory(cache: Path, tmp_path: Path,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """Generation writes into its own folder: the process's working directory is neither changed nor written."""
    def refuse(path: object) -> None:
        raise AssertionError(f"os.chdir({path!r}) called while generating code")

    here = tmp_path / "cwd"
    here.mkdir()
    monkeypatch.chdir(here)
    monkeypatch.setattr(os, "chdir", refuse)
    x = ca.SX.sym("x", 2)
    fun = ca.Function("pneuid_cwd_probe", [x], [ca.sin(x) * 3.0])
    native, compiled = comp.compile_function(fun)
    assert compiled
    assert_allclose(np.asarray(native([0.2, 0.4])).ravel(), 3.0 * np.sin([0.2, 0.4]), rtol=1e-12)
    assert Path.cwd() == here
    assert list(here.iterdir()) == []
