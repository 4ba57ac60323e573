"""Tuning spec files: presets, overrides, and one clear line per bad file."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from pneuid.errors import InputError
from pneuid.tuning.spec import PRESETS, load_spec, preset


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(text)
    return p


def test_presets_are_the_papers_configurations() -> None:
    c1, c2, c3, b = (preset(n) for n in PRESETS)
    assert c1.structure == "conventional" and c1.pressure.predictor == "none"
    assert c1.pressure.phase_margin_deg == 35.0
    assert (c1.position.gain_margin_db, c1.position.phase_margin_deg) == (7.0, 22.0)
    assert c2.pressure.predictor == "msp" and c2.pressure.K == (0.3, 0.4)
    assert c2.pressure.eps_rad_s == pytest.approx(2 * math.pi) and c2.pressure.tau_n_s == 0.010
    assert c2.position.keep_from == "case1"
    assert c3.pressure == c2.pressure and c3.position.keep_from is None
    assert (c3.position.gain_margin_db, c3.position.phase_margin_deg) == (9.6, 26.0)
    assert b.pressure.K_free and b.pressure.eps_free and b.pressure.lead and b.position.notch
    assert b.position.gain_margin_db >= 9.6 and b.position.phase_margin_deg >= 26.0
    with pytest.raises(ValueError):
        preset("case4")


def test_no_file_gives_the_preset(tmp_path: Path) -> None:
    assert load_spec(None, "case1") == preset("case1")
    assert load_spec(None).preset == "case3"


def test_file_overrides_keep_the_rest(tmp_path: Path) -> None:
    p = _write(tmp_path, 'preset = "case2"\nname = "mine"\nn_starts = 3\n[pressure]\nphase_margin_deg = 40\n'
                         'K = "free"\neps_rad_s = 3.0\ngain_margin_db = false\n[position]\nkeep_from = false\n'
                         'phase_margin_deg = 30.0\nnotch = true\n')
    s = load_spec(p)
    assert s.name == "mine" and s.n_starts == 3 and s.preset == "case2"
    assert s.pressure.phase_margin_deg == 40.0 and s.pressure.K_free and s.pressure.eps_rad_s == 3.0
    assert s.pressure.gain_margin_db is None and s.pressure.tau_n_s == 0.010
    assert s.position.keep_from is None and s.position.notch and s.position.gain_margin_db == 7.0
    # --preset overrides the file's preset, the file's tables still apply
    p2 = _write(tmp_path, 'preset = "case3"\n[pressure]\nphase_margin_deg = 40\n')
    s2 = load_spec(p2, "case1")
    assert s2.preset == "case1" and s2.pressure.phase_margin_deg == 40.0 and s2.pressure.predictor == "none"
    k = load_spec(_write(tmp_path, "[pressure]\nK = 0.25\n"))
    assert k.pressure.K == (0.25, 0.25)


def test_starts_per_stage(tmp_path: Path) -> None:
    # each stage its own count; a top-level n_starts (and --starts) sets both
    s = load_spec(None, "case3")
    assert (s.n_starts, s.pressure_starts, s.position_starts) == (None, 4, 8)
    s = load_spec(_write(tmp_path, "[pressure]\nn_starts = 2\n[position]\nn_starts = 5\n"))
    assert (s.pressure_starts, s.position_starts) == (2, 5)
    s = load_spec(_write(tmp_path, "n_starts = 3\n[pressure]\nn_starts = 2\n"))
    assert (s.pressure_starts, s.position_starts) == (3, 3)


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [("[pressure]\nn_starts = 2.5\n", "pressure.n_starts", "whole number"),
     ("[position]\nn_starts = 65\n", "position.n_starts", "1..64")],
)
def test_bad_stage_starts(tmp_path: Path, text: str, key: str, words: str) -> None:
    with pytest.raises(InputError) as exc:
        load_spec(_write(tmp_path, text))
    assert exc.value.field == key and words in str(exc.value)


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ('preset = "case9"\n', "preset", "must be one of"),
        ("colour = 1\n", "colour", "unknown key"),
        ("[pressure]\nphase_margin = 35\n", "pressure.phase_margin", "unknown key"),
        ('[pressure]\nphase_margin_deg = "35"\n', "pressure.phase_margin_deg", "finite number"),
        ("[pressure]\nphase_margin_deg = -5\n", "pressure.phase_margin_deg", "must be positive, got -5"),
        ("[pressure]\nK = [0.3]\n", "pressure.K", "[K1, K2]"),
        ("[pressure]\nK = [0.3, -0.4]\n", "pressure.K[1]", "must be positive, got -0.4"),
        ("[pressure]\nintegral_ratio = 0.5\n", "pressure.integral_ratio", "must be >= 1, got 0.5"),
        ('[pressure]\npredictor = "imc"\n', "pressure.predictor", "must be one of"),
        ('preset = "case1"\n[pressure]\nK = [0.3, 0.4]\n', "pressure.K", "only applies"),
        ("[pressure]\nlead = 1\n", "pressure.lead", "true or false"),
        ("[pressure]\nK_bounds = [0.9, 0.2]\n", "pressure.K_bounds", "below high"),
        ("[pressure]\ngain_margin_db = true\n", "pressure.gain_margin_db", "number or false"),
        ('[position]\nkeep_from = "case7"\n', "position.keep_from", "must be one of"),
        ('[position]\nkeep_from = "case2"\n', "position.keep_from", "does not tune"),
        ('preset = "case1"\n[position]\nkeep_from = "case1"\n', "position.keep_from", "its own preset"),
        ("n_starts = 0\n", "n_starts", "1..64"),
        ("[position]\nlead_max_deg = 95\n", "position.lead_max_deg", "must be <"),
        ("pressure = 3\n", "pressure", "must be a table"),
    ],
)
def test_bad_spec_files_are_one_clear_line(tmp_path: Path, text: str, key: str, words: str) -> None:
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_spec(p)
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)) and exc.value.field == key and words in msg


def test_unreadable_spec_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        load_spec(tmp_path / "missing.toml")
    with pytest.raises(InputError, match="not valid TOML"):
        load_spec(_write(tmp_path, "[pressure\n"))
    with pytest.raises(InputError, match="--preset"):
        load_spec(None, "case5")
