"""A hand-edited controller whose loops are unstable on the design model is refused before it is simulated or exported.

``--allow-unstable`` runs it with one warning per unstable loop (docs/design.md §9.8)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from click.testing import CliRunner

from pneuid.cli import main
from pneuid.config import PlantConfig
from pneuid.tuning.check import unstable_loops


def test_stable_and_unstable_controllers(tuned_presets: dict, tmp_path: Path) -> None:
    spec = tuned_presets["case3"].spec
    assert unstable_loops(spec, PlantConfig()) == []
    g = spec.pressure[0]
    bad = replace(spec, pressure=(replace(g, kp=4 * g.kp, ki=4 * g.ki), spec.pressure[1]))
    msgs = unstable_loops(bad, PlantConfig())
    assert any("pressure loop 1 is unstable" in m for m in msgs) and any("cascade" in m for m in msgs)
    path = replace(bad, achieved={}).save(tmp_path / "edited.toml")  # no claims: only stability is checked
    for args in (["simulate", "--controller", str(path)], ["export", str(path), "--out", str(tmp_path / "x")]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 1, r.output
        assert f"Error: {path}: pressure loop 1 is unstable" in r.output and "--allow-unstable" in r.output
        assert not (tmp_path / "x").exists()
        r = CliRunner().invoke(main, args + ["--allow-unstable"])
        assert r.exit_code == 0, r.output
        assert f"warning: {path}: pressure loop 1 is unstable" in r.output
    r = CliRunner().invoke(main, ["simulate", "--controller", str(spec.save(tmp_path / "ok.toml"))])
    assert r.exit_code == 0 and "unstable" not in r.output
