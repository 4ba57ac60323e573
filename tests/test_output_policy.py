"""The output policy (issue 21, item 1): an output never replaces an input, a folder that cannot take
the outputs is refused before any work, nothing pneuid did not write is replaced or deleted, and a
set of outputs is committed together."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import pytest
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.runtime import compile as comp

ROOT = Path(__file__).resolve().parents[1]
needs_cc = pytest.mark.skipif(comp.compiler() is None, reason="no C compiler")


def _tiny(k: float) -> ca.Function:
    x = ca.SX.sym("x")
    return ca.Function("pneuid_policy_probe", [x], [x * x + k * x + 0.5 * k])


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("PNEUID_CACHE", str(d))
    monkeypatch.setattr(comp, "_LOADED", {})
    return d


def _foreign(d: Path) -> dict[str, bytes]:
    """A user's own files in the cache folder: a library, one with a sidecar of its own, a build folder."""
    d.mkdir(parents=True, exist_ok=True)
    files = {"libuser.so": b"\x7fELF the user's library", "tool.so": b"another",
             "tool.json": b'{"format": "not pneuid"}', ".build-mine/notes.txt": b"keep"}
    for name, data in files.items():
        (d / name).parent.mkdir(parents=True, exist_ok=True)
        (d / name).write_bytes(data)
    return files


@needs_cc
def test_cache_clear_and_info_keep_a_foreign_library(cache: Path) -> None:
    files = _foreign(cache)
    comp.compile_function(_tiny(1.0))
    r = CliRunner().invoke(main, ["cache", "info"])
    assert r.exit_code == 0 and ": 1 compiled libraries" in r.output, r.output
    r = CliRunner().invoke(main, ["cache", "clear"])
    assert r.exit_code == 0 and "removed 1 compiled library" in r.output, r.output
    for name, data in files.items():
        assert (cache / name).read_bytes() == data, name
    assert not [p for p in cache.glob("pneuid_policy_probe_*")]


@needs_cc
def test_eviction_keeps_foreign_files(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = _foreign(cache)
    for name in files:  # older than every entry: the first to go if eviction looked at them
        os.utime(cache / name, (1.0, 1.0))
    monkeypatch.setenv("PNEUID_CACHE_MAX_ENTRIES", "1")
    for k in (1.0, 2.0, 3.0):
        comp.compile_function(_tiny(k))
    assert len(list(cache.glob("pneuid_policy_probe_*.so"))) == 1
    for name, data in files.items():
        assert (cache / name).read_bytes() == data, name


@needs_cc
@pytest.mark.parametrize("when", ["compiling", "moving into place"])
def test_an_interrupted_build_leaves_no_entry(cache: Path, monkeypatch: pytest.MonkeyPatch, when: str) -> None:
    # the command line turns SIGTERM into this KeyboardInterrupt (pneuid.runtime.workers)
    real_replace, real_run = os.replace, subprocess.run

    def interrupted_replace(src: str, dst: str) -> None:
        real_replace(src, dst)
        if str(dst).endswith(".so"):  # the library is in place, its sidecar not yet
            raise KeyboardInterrupt

    def interrupted_run(*a: object, **k: object) -> None:
        raise KeyboardInterrupt

    if when == "compiling":
        monkeypatch.setattr(comp.subprocess, "run", interrupted_run)
    else:
        monkeypatch.setattr(comp.os, "replace", interrupted_replace)
    with pytest.raises(KeyboardInterrupt):
        comp.compile_function(_tiny(4.0))
    monkeypatch.setattr(comp.os, "replace", real_replace)
    monkeypatch.setattr(comp.subprocess, "run", real_run)
    assert [p.name for p in cache.iterdir() if p.name != ".lock"] == []
    f, native = comp.compile_function(_tiny(4.0))  # and the next build is whole
    assert native and float(f(1.0)) == 7.0


# ---------------------------------------------------------------- learn: no output replaces an input

def _no_trials(monkeypatch: pytest.MonkeyPatch) -> None:
    import importlib

    learn_module = importlib.import_module("pneuid.learn")  # the module; pneuid.learn is the function

    def refuse(*_a: object, **_k: object) -> None:
        raise AssertionError("the trials started: the output check came too late")

    monkeypatch.setattr(learn_module, "learn", refuse)
    monkeypatch.setattr(learn_module, "learn_from_log", refuse)


def _learned_controller(folder: Path) -> Path:
    from pneuid.control.cascade import proposed

    folder.mkdir(parents=True, exist_ok=True)
    return proposed().save(folder / "controller_learned.toml")


@pytest.mark.parametrize("how", ["in place", "symlinked folder", "symlinked file", "hard link"])
def test_learn_refuses_to_replace_its_input_before_any_trial(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            how: str) -> None:
    _no_trials(monkeypatch)
    folder = tmp_path / "L"
    ctl = _learned_controller(folder)
    before = ctl.read_bytes()
    out, given = folder, ctl
    if how == "symlinked folder":  # --out is a link to the controller's folder
        out = tmp_path / "M"
        out.symlink_to(folder, target_is_directory=True)
    elif how == "symlinked file":  # the controller is given through a link into --out
        given = tmp_path / "mine.toml"
        given.symlink_to(ctl)
    elif how == "hard link":
        given = tmp_path / "mine.toml"
        os.link(ctl, given)
    r = CliRunner().invoke(main, ["learn", "--controller", str(given), "--out", str(out)])
    assert r.exit_code == 1, r.output
    assert "output is the same file as the input" in r.output and "Traceback" not in r.output
    assert ctl.read_bytes() == before
    assert sorted(p.name for p in folder.iterdir()) == ["controller_learned.toml"]


@pytest.fixture
def read_only_dir(tmp_path: Path) -> Path:
    """A folder that cannot be written: a read-only tmpfs (as root, who ignores permission bits), else mode 0555."""
    d = tmp_path / "ro"
    d.mkdir()
    mounted = False
    if os.geteuid() == 0:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=64k", "tmpfs", str(d)], capture_output=True)
        mounted = r.returncode == 0
        if not mounted:
            pytest.skip("root, but cannot mount a read-only tmpfs")
    else:
        d.chmod(0o555)
    yield d
    if mounted:
        subprocess.run(["umount", str(d)], check=True)
    else:
        d.chmod(0o755)


def test_a_read_only_out_is_refused_before_any_trial(tmp_path: Path, read_only_dir: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    _no_trials(monkeypatch)
    ctl = _learned_controller(tmp_path / "in")
    r = CliRunner().invoke(main, ["learn", "--controller", str(ctl), "--out", str(read_only_dir)])
    assert r.exit_code == 1, r.output
    assert f"{read_only_dir}: output folder cannot be written" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1


# ---------------------------------------------------------------- datasets generate: no foreign run replaced

def test_the_bundled_datasets_are_recognised_as_generated() -> None:
    from pneuid.sim.bench import default_dataset_dir, foreign_files

    assert foreign_files(default_dataset_dir()) == []


def _no_simulation(monkeypatch: pytest.MonkeyPatch) -> None:
    import pneuid.sim.bench as bench

    class Simulating(Exception):
        pass

    def refuse(*_a: object, **_k: object) -> None:
        raise Simulating("simulating")

    monkeypatch.setattr(bench, "simulate_commands", refuse)
    monkeypatch.setattr(bench, "simulate", refuse)


def test_datasets_generate_refuses_a_foreign_run_and_accepts_it_with_force(tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    _no_simulation(monkeypatch)
    mine = {"bench_01.csv": b"time_s,p1_Pa\n0,1\n", "bench_01.toml": b"[notes]\nmine = true\n"}
    for name, data in mine.items():
        (tmp_path / name).write_bytes(data)
    r = CliRunner().invoke(main, ["datasets", "generate", "--out", str(tmp_path)])
    assert r.exit_code == 1, r.output
    assert "did not write (bench_01.csv, bench_01.toml)" in r.output and "--force" in r.output
    assert "simulating" not in r.output  # refused before the runs are simulated
    for name, data in mine.items():
        assert (tmp_path / name).read_bytes() == data
    # --force goes past the check (to the simulation, stopped here)
    r = CliRunner().invoke(main, ["datasets", "generate", "--out", str(tmp_path), "--force"])
    assert r.exit_code != 0 and "did not write" not in r.output
    assert isinstance(r.exception, Exception) and "simulating" in str(r.exception)
    for name, data in mine.items():  # nothing was committed: the set is written together
        assert (tmp_path / name).read_bytes() == data
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(mine)


@pytest.mark.slow
def test_datasets_generate_with_force_replaces_a_foreign_run(tmp_path: Path) -> None:
    (tmp_path / "bench_01.csv").write_text("time_s,p1_Pa\n0,1\n")
    (tmp_path / "notes.txt").write_text("the user's")
    r = CliRunner().invoke(main, ["datasets", "generate", "--out", str(tmp_path), "--force"])
    assert r.exit_code == 0, r.output
    from pneuid.sim.bench import dataset_files, foreign_files

    assert all(p.is_file() for p in dataset_files(tmp_path)) and foreign_files(tmp_path) == []
    assert (tmp_path / "notes.txt").read_text() == "the user's"
    r = CliRunner().invoke(main, ["datasets", "generate", "--out", str(tmp_path)])  # its own: no --force needed
    assert r.exit_code == 0, r.output


# ---------------------------------------------------------------- export: a user's README stays

def _user_readme(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "README.md").write_text("# my notes on the rig\n")
    return folder / "README.md"


def test_export_keeps_a_readme_it_did_not_write(tmp_path: Path) -> None:
    from pneuid.control.cascade import proposed

    ctl = proposed().save(tmp_path / "controller.toml")
    user = tmp_path / "user"
    readme = _user_readme(user)
    r = CliRunner().invoke(main, ["export", str(ctl), "--out", str(user)])
    assert r.exit_code == 1, r.output
    assert f"{readme}: exists and was not written by pneuid export" in r.output
    assert readme.read_text() == "# my notes on the rig\n"
    assert sorted(p.name for p in user.iterdir()) == ["README.md"]


@pytest.mark.slow
def test_export_replaces_its_own_files_and_the_api_keeps_a_user_readme(tmp_path: Path) -> None:
    from pneuid.config import PlantConfig
    from pneuid.control.cascade import proposed
    from pneuid.errors import InputError
    from pneuid.export import EXPORT_FILES, export_controller

    ctl = proposed().save(tmp_path / "controller.toml")
    out = tmp_path / "export"
    for _ in range(2):  # the second time over its own files
        r = CliRunner().invoke(main, ["export", str(ctl), "--out", str(out)])
        assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == sorted(EXPORT_FILES)
    readme = _user_readme(tmp_path / "api")
    with pytest.raises(InputError, match="was not written by pneuid export"):
        export_controller(proposed(), PlantConfig(), readme.parent)
    assert sorted(p.name for p in readme.parent.iterdir()) == ["README.md"]


# ---------------------------------------------------------------- a full disk: the previous set, and the file named

@pytest.fixture
def small_disk(tmp_path: Path) -> Path | None:
    """A 6 MB tmpfs (root only), or None where none can be mounted."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=6m", "tmpfs", str(d)],
                                           capture_output=True).returncode != 0:
        yield None
        return
    yield d
    subprocess.run(["umount", str(d)], check=True)


FULL_DISK_LAUNCHER = r"""
import os, resource, signal, sys
from pathlib import Path
ballast = sys.argv[1]
if ballast == "-":  # no tmpfs: a file size limit instead (EFBIG rather than ENOSPC)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, resource.RLIM_INFINITY))
else:
    import pneuid.report.plots as plots
    real = plots.plot_scan
    def plot_on_a_full_disk(*a, **k):
        # another process fills the disk after the time series and the metrics were written
        with open(ballast, "wb") as fh:
            try:
                while True:
                    fh.write(b"\0" * (1 << 16))
                    fh.flush()
            except OSError:
                pass
        return real(*a, **k)
    plots.plot_scan = plot_on_a_full_disk
from pneuid.cli import main
sys.argv = ["pneuid", *sys.argv[2:]]
main()
"""

SIM_OUTPUTS = ("timeseries.csv", "scan_metrics.json", "scan.png", "run.csv", "run.toml")


def test_a_full_disk_leaves_the_previous_set_and_names_the_file(tmp_path: Path, small_disk: Path | None) -> None:
    # a tmpfs that fills up after two of the five files (root), else a file size limit (ulimit -f)
    disk = "tmpfs" if small_disk is not None else "ulimit"
    if small_disk is not None:
        out = small_disk / "run"
        ballast = str(small_disk / "ballast")
    else:
        out, ballast = tmp_path / "run", "-"
    out.mkdir()
    previous = {n: f"the previous run's {n}\n".encode() for n in SIM_OUTPUTS}
    for n, data in previous.items():
        (out / n).write_bytes(data)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", FULL_DISK_LAUNCHER, ballast, "simulate", "--out", str(out)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 1, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    failed = "scan.png" if disk == "tmpfs" else "timeseries.csv"
    reason = "No space left on device" if disk == "tmpfs" else "File too large"
    assert len(lines) == 1 and lines[0].startswith(f"Error: {out / failed}: cannot be written ({reason})"), r.stderr
    assert "wrote" not in r.stdout
    for n, data in previous.items():  # the whole previous set, not a mixture
        assert (out / n).read_bytes() == data, n
    assert sorted(p.name for p in out.iterdir()) == sorted(SIM_OUTPUTS)  # no staging folder left


def test_too_little_free_space_is_refused_before_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "tiny"
    d.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        import pneuid.sim.scan

        def refuse(*_a: object, **_k: object) -> None:
            raise AssertionError("the scan ran: the space check came too late")

        monkeypatch.setattr(pneuid.sim.scan, "run_scan", refuse)
        r = CliRunner().invoke(main, ["simulate", "--out", str(d / "run")])
        assert r.exit_code == 1, r.output
        assert f"{d / 'run'}: only" in r.output and "MB free on its file system" in r.output, r.output
        assert list(d.iterdir()) == []
    finally:
        subprocess.run(["umount", str(d)], check=True)
