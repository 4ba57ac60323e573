"""Plant configuration: defaults of docs/design.md §4, TOML round trip, clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from pneuid.config import PlantConfig, load_plant
from pneuid.errors import InputError


def test_defaults_are_design_values() -> None:
    c = PlantConfig()
    assert c.area == pytest.approx(2.639e-4, rel=1e-3)
    assert c.p_supply == pytest.approx(501325.0)
    assert c.p_set == pytest.approx(301325.0)
    assert c.total_delay_s == pytest.approx(0.010, abs=2e-4)
    absolute = c.with_changes(conditions={"paper_pressures_are": "absolute"})
    assert absolute.p_supply == pytest.approx(4.0e5) and absolute.p_set == pytest.approx(2.0e5)


def test_toml_round_trip(tmp_path: Path) -> None:
    c = PlantConfig().with_changes(geometry={"mass_kg": 12.5}, timing={"valve_delay_s": 0.012})
    p = c.save(tmp_path / "plant.toml")
    assert load_plant(p) == c


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("[geometry]\nmass_kg = -1.0\n", "geometry.mass_kg", "positive"),
        ("[geometry]\nmas_kg = 1.0\n", "geometry.mas_kg", "unknown key"),
        ("[gemetry]\nmass_kg = 1.0\n", "gemetry", "unknown section"),
        ("[geometry]\nmass_kg = 'ten'\n", "geometry.mass_kg", "must be a finite number, got 'ten'"),
        ("[timing]\nsubsteps = 2.5\n", "timing.substeps", "whole number"),
        ("[conditions]\npaper_pressures_are = 'bar'\n", "conditions.paper_pressures_are", "gauge"),
        ("[[valves]]\nu_crack_V = 1.0\n", "valves", "list of 4"),
        ("[geometry\n", None, "not valid TOML"),
    ],
)
def test_bad_plant_files_get_one_clear_line(tmp_path: Path, text: str, field: str | None, words: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as exc:
        load_plant(p)
    msg = str(exc.value)
    assert "bad.toml" in msg and words in msg and "\n" not in msg
    if field:
        assert field in msg


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        load_plant(tmp_path / "nope.toml")
