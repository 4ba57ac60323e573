"""Tests of the logged-run contract (docs/design.md §3.1): round trip, every broken-file case, properties."""

from __future__ import annotations

import copy
import re
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import pneuid.io
from pneuid.data import CSV_COLUMNS, REQUIRED_COLUMNS, Run, RunMeta, load_run, run_paths, save_run, validate_frame
from pneuid.errors import InputError

META = RunMeta(
    p_supply_Pa=501325.0,
    p_ambient_Pa=101325.0,
    temperature_K=293.15,
    area_m2=2.639e-4,
    stroke_m=0.1,
    dead_volume_m3=3.0e-6,
)


def make_frame(n: int = 8, free: bool = True, dt: float = 1e-3) -> pd.DataFrame:
    k = np.arange(n)
    cols = {
        "time_s": k * dt,
        "u1_in_V": 2.0 + 0.5 * np.sin(k),
        "u1_out_V": np.zeros(n),
        "u2_in_V": 1.0 + 0.1 * k,
        "u2_out_V": np.full(n, 3.3),
        "p1_Pa": 301325.0 + 1000.0 * np.cos(k) + 0.1,
        "p2_Pa": 250000.0 + 123.456 * k,
    }
    if free:
        cols["x_m"] = 0.01 * np.sin(0.3 * k)
    return pd.DataFrame(cols)


def assert_bits_equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert list(a.columns) == list(b.columns)
    for c in a.columns:
        x, y = a[c].to_numpy(dtype=np.float64), b[c].to_numpy(dtype=np.float64)
        assert x.dtype == y.dtype == np.float64
        np.testing.assert_array_equal(x.view(np.int64), y.view(np.int64), err_msg=c)


# --------------------------------------------------------------------------------------------------
# round trip
# --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("free", [True, False], ids=["free-piston", "blocked"])
def test_round_trip(tmp_path: Path, free: bool) -> None:
    meta = META if free else RunMeta(**{**META.to_dict()["conditions"], **META.to_dict()["geometry"]},
                                     x_blocked_m=0.0123, notes={"operator": "ab", "seed": 7, "gain": [1.5, 2.0],
                                                                "sub": {"k": True}})
    frame = make_frame(free=free)
    out = save_run(frame, meta, tmp_path / "bench_01")
    assert out == tmp_path / "bench_01.csv"
    assert (tmp_path / "bench_01.toml").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bench_01.csv", "bench_01.toml"]  # no temp files
    for how in (out, tmp_path / "bench_01", tmp_path / "bench_01.toml", str(out)):
        run = load_run(how)
        assert_bits_equal(run.data, frame)
        assert run.meta == meta
        assert run.path == out
    assert run.blocked is (not free)
    assert run.n_samples == 8
    assert run.dt == pytest.approx(1e-3, rel=1e-12)
    np.testing.assert_array_equal(run.time_s, frame["time_s"].to_numpy())
    expected_x = frame["x_m"].to_numpy() if free else np.full(8, 0.0123)
    np.testing.assert_array_equal(run.position(), expected_x)
    assert_bits_equal(run.to_frame(), frame)
    # saving the loaded run again gives the same files byte for byte
    first = (out.read_bytes(), out.with_suffix(".toml").read_bytes())
    save_run(run, None, tmp_path / "again.csv")
    assert ((tmp_path / "again.csv").read_bytes(), (tmp_path / "again.toml").read_bytes()) == first


def test_blocked_run_without_x_blocked_defaults_to_mid_stroke(tmp_path: Path) -> None:
    save_run(make_frame(free=False), META, tmp_path / "b")  # META has x_blocked_m = None
    run = load_run(tmp_path / "b")
    assert run.meta.x_blocked_m == 0.0
    np.testing.assert_array_equal(run.position(), np.zeros(8))
    # also when the sidecar simply lacks the key
    (tmp_path / "b.toml").write_text(tomli_w.dumps(META.to_dict()))
    assert load_run(tmp_path / "b").meta.x_blocked_m == 0.0


def test_column_order_in_file_does_not_matter(tmp_path: Path) -> None:
    frame = make_frame()
    save_run(frame, META, tmp_path / "r")
    shuffled = pd.read_csv(tmp_path / "r.csv", dtype=str)[list(reversed(CSV_COLUMNS))]
    shuffled.to_csv(tmp_path / "r.csv", index=False)
    assert_bits_equal(load_run(tmp_path / "r").data, frame)


def test_meta_helpers() -> None:
    v1, v2 = META.volumes(0.0)
    assert v1 == v2 == pytest.approx(3e-6 + 2.639e-4 * 0.05)
    v1, v2 = META.volumes(np.array([-0.05, 0.05]))
    np.testing.assert_allclose(v1, [3e-6, 3e-6 + 2.639e-4 * 0.1])
    np.testing.assert_allclose(v2, [3e-6 + 2.639e-4 * 0.1, 3e-6])
    d1, d2 = META.volume_rates(np.array([0.1, -0.2]))
    np.testing.assert_allclose(d1, [2.639e-5, -5.278e-5])
    np.testing.assert_allclose(d2, -d1)
    with pytest.raises(ValueError, match="area_m2"):
        RunMeta(501325.0, 101325.0, 293.15, -1.0, 0.1, 3e-6)
    with pytest.raises(ValueError, match="p_supply_Pa"):
        RunMeta(101325.0, 101325.0, 293.15, 2.639e-4, 0.1, 3e-6)


def test_run_construction_checks_columns() -> None:
    with pytest.raises(ValueError, match="p2_Pa"):
        Run(None, make_frame().drop(columns="p2_Pa"), META)
    with pytest.raises(ValueError, match="x_blocked_m"):
        Run(None, make_frame(), RunMeta(**{**META.to_dict()["conditions"], **META.to_dict()["geometry"]},
                                        x_blocked_m=0.0))
    run = Run(None, make_frame()[list(reversed(CSV_COLUMNS))], META)
    assert list(run.data.columns) == list(CSV_COLUMNS)


def test_run_paths() -> None:
    assert run_paths("d/x.csv") == (Path("d/x.csv"), Path("d/x.toml"))
    assert run_paths("d/x.toml") == (Path("d/x.csv"), Path("d/x.toml"))
    assert run_paths("d/x.v2") == (Path("d/x.v2.csv"), Path("d/x.v2.toml"))


# --------------------------------------------------------------------------------------------------
# atomic writing
# --------------------------------------------------------------------------------------------------
def _failing_replace(suffix: str) -> Callable:
    real = pneuid.io.os.replace

    def replace(src, dst):  # noqa: ANN001
        if str(dst).endswith(suffix):
            raise OSError("disk full (simulated)")
        return real(src, dst)

    return replace


@pytest.mark.parametrize("failing", [".toml", ".csv"])
def test_failed_write_leaves_nothing_new(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str) -> None:
    monkeypatch.setattr(pneuid.io.os, "replace", _failing_replace(failing))
    with pytest.raises(OSError, match="simulated"):
        save_run(make_frame(), META, tmp_path / "new")
    assert list(tmp_path.iterdir()) == []


def test_failed_overwrite_keeps_old_pair(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    save_run(make_frame(), META, tmp_path / "r")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    monkeypatch.setattr(pneuid.io.os, "replace", _failing_replace(".csv"))
    other = RunMeta(**{**META.to_dict()["conditions"], "p_supply_Pa": 6e5}, **META.to_dict()["geometry"])
    with pytest.raises(OSError):
        save_run(make_frame(n=5), other, tmp_path / "r")
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_save_rejects_invalid_run_and_writes_nothing(tmp_path: Path) -> None:
    bad = make_frame()
    bad.loc[3, "p2_Pa"] = -5.0
    with pytest.raises(InputError) as err:
        save_run(bad, META, tmp_path / "bad")
    assert err.value.field == "row 4 (line 5), column p2_Pa"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="notes"):
        save_run(make_frame(), RunMeta(**{**META.to_dict()["conditions"], **META.to_dict()["geometry"]},
                                       notes={"bad": {1, 2}}), tmp_path / "n")
    assert list(tmp_path.iterdir()) == []


def test_validate_frame_nan() -> None:
    bad = make_frame()
    bad.loc[2, "u1_out_V"] = np.nan
    with pytest.raises(InputError, match=r"row 3 \(line 4\), column u1_out_V: NaN"):
        validate_frame(bad, META)


# --------------------------------------------------------------------------------------------------
# broken files: one test per case
# --------------------------------------------------------------------------------------------------
@dataclass
class Files:
    """A run as editable pieces: header, rows of cell strings, sidecar dict, or raw overrides."""

    header: list[str]
    rows: list[list[str]]
    sidecar: dict
    csv_raw: bytes | None = None
    toml_raw: bytes | None = None
    drop: set[str] = field(default_factory=set)

    def col(self, name: str) -> int:
        return self.header.index(name)

    def set(self, row: int, name: str, value: str) -> None:
        """Set a cell; ``row`` is the 1-based data row."""
        self.rows[row - 1][self.col(name)] = value

    def column(self, name: str, fn: Callable[[float], float]) -> None:
        j = self.col(name)
        for r in self.rows:
            r[j] = repr(fn(float(r[j])))

    def write(self, directory: Path, stem: str = "bench_01") -> Path:
        csv_path, toml_path = directory / f"{stem}.csv", directory / f"{stem}.toml"
        if "csv" not in self.drop:
            text = "\n".join(",".join(r) for r in [self.header, *self.rows]) + "\n"
            csv_path.write_bytes(self.csv_raw if self.csv_raw is not None else text.encode())
        if "toml" not in self.drop:
            toml_path.write_bytes(self.toml_raw if self.toml_raw is not None else tomli_w.dumps(self.sidecar).encode())
        return csv_path


def base(free: bool = True, n: int = 8) -> Files:
    frame = make_frame(n=n, free=free)
    rows = [[repr(float(v)) for v in rec] for rec in frame.itertuples(index=False)]
    sidecar = copy.deepcopy(META.to_dict())
    if not free:
        sidecar["geometry"]["x_blocked_m"] = 0.0
    return Files(list(frame.columns), rows, sidecar)


def _del(d: dict, table: str, key: str | None = None) -> None:
    if key is None:
        del d[table]
    else:
        del d[table][key]


def _drop_column(f: Files, name: str) -> None:
    j = f.col(name)
    del f.header[j]
    for r in f.rows:
        del r[j]


def _add_column(f: Files, name: str, value: str = "1.0") -> None:
    f.header.append(name)
    for r in f.rows:
        r.append(value)


def _shift_time(f: Files, row: int, new: float) -> None:
    f.set(row, "time_s", repr(new))


# id: (free-piston base?, mutation, file the error names ("csv"/"toml"), exact field (or None), problem words)
CASES: dict[str, tuple[bool, Callable[[Files], None], str, str | None, list[str]]] = {
    # files
    "missing-csv": (True, lambda f: f.drop.add("csv"), "csv", None, ["file not found"]),
    "missing-sidecar": (True, lambda f: f.drop.add("toml"), "toml", None, ["sidecar", "not found"]),
    "unreadable-csv-binary": (True, lambda f: setattr(f, "csv_raw", b"\xff\xfe\x00\x81garbage\n\x00\x9f"),
                              "csv", None, ["unreadable CSV"]),
    "unreadable-csv-empty": (True, lambda f: setattr(f, "csv_raw", b""), "csv", None, ["unreadable CSV", "empty"]),
    "unreadable-csv-ragged": (True, lambda f: f.rows[2].append("7.0"), "csv", "row 3 (line 4)",
                              ["9 fields", "header has 8"]),
    "blank-line-inside": (True, lambda f: f.rows.insert(3, []), "csv", "row 4 (line 5)", ["blank line"]),
    # columns
    "missing-column": (True, lambda f: _drop_column(f, "p2_Pa"), "csv", "column p2_Pa", ["missing required column"]),
    "missing-time-column": (True, lambda f: _drop_column(f, "time_s"), "csv", "column time_s",
                            ["missing required column"]),
    "misspelt-column": (True, lambda f: f.header.__setitem__(f.col("p1_Pa"), "p1_kPa"), "csv", "column p1_Pa",
                        ["missing required column", "'p1_kPa'"]),
    "unknown-columns": (True, lambda f: (_add_column(f, "temp_C"), _add_column(f, "flow_lpm")), "csv",
                        "columns 'temp_C', 'flow_lpm'", ["unknown columns", "allowed"]),
    "duplicate-column": (True, lambda f: _add_column(f, "p1_Pa", "2e5"), "csv", "column p1_Pa", ["2 times"]),
    # cells
    "non-numeric": (True, lambda f: f.set(3, "u1_in_V", "abc"), "csv", "row 3 (line 4), column u1_in_V",
                    ["not a number", "'abc'"]),
    "nan-cell": (True, lambda f: f.set(2, "p1_Pa", "nan"), "csv", "row 2 (line 3), column p1_Pa", ["NaN"]),
    "NaN-cell": (True, lambda f: f.set(5, "x_m", "NaN"), "csv", "row 5 (line 6), column x_m", ["NaN"]),
    "empty-cell": (True, lambda f: f.set(7, "u2_out_V", ""), "csv", "row 7 (line 8), column u2_out_V",
                   ["empty cell"]),
    "empty-last-cell": (True, lambda f: f.set(8, "x_m", ""), "csv", "row 8 (line 9), column x_m", ["empty cell"]),
    "infinite-cell": (True, lambda f: f.set(1, "time_s", "inf"), "csv", "row 1 (line 2), column time_s",
                      ["infinite"]),
    "first-bad-cell-wins": (True, lambda f: (f.set(6, "p1_Pa", "x"), f.set(4, "u2_in_V", "")), "csv",
                            "row 4 (line 5), column u2_in_V", ["empty cell"]),
    "one-row": (True, lambda f: f.rows.__delitem__(slice(1, None)), "csv", "data rows", ["at least 2"]),
    "no-rows": (True, lambda f: f.rows.clear(), "csv", "data rows", ["0 data row", "at least 2"]),
    # time
    "time-decreasing": (True, lambda f: _shift_time(f, 4, 0.0015), "csv", "row 4 (line 5), column time_s",
                        ["not strictly increasing"]),
    "time-repeated": (True, lambda f: _shift_time(f, 6, 0.004), "csv", "row 6 (line 7), column time_s",
                      ["not strictly increasing"]),
    "time-non-uniform": (True, lambda f: _shift_time(f, 5, 0.0041), "csv", "row 5 (line 6), column time_s",
                         ["non-uniform time step", "found 0.0011 s", "expected 0.001 s"]),
    "time-gap": (True, lambda f: f.rows.__delitem__(4), "csv", "row 5 (line 6), column time_s",
                 ["non-uniform time step", "found 0.002 s", "expected 0.001 s"]),
    # pressures
    "pressure-zero": (True, lambda f: f.set(3, "p2_Pa", "0.0"), "csv", "row 3 (line 4), column p2_Pa",
                      ["not positive", "looks like gauge pressure"]),
    "pressure-negative": (True, lambda f: f.set(2, "p1_Pa", "-2000.0"), "csv", "row 2 (line 3), column p1_Pa",
                          ["-2000 Pa", "not positive", "looks like gauge pressure"]),
    "pressure-gauge": (True, lambda f: f.column("p1_Pa", lambda p: p - 301325.0 + 2000.0), "csv",
                       "row 1 (line 2), column p1_Pa", ["looks like gauge pressure", "absolute"]),
    "pressure-bar": (True, lambda f: f.column("p2_Pa", lambda p: p / 1e5), "csv", "column p2_Pa",
                     ["looks like bar"]),
    "pressure-gauge-bar": (True, lambda f: f.column("p2_Pa", lambda p: (p - 101325.0) / 1e5), "csv",
                           "column p2_Pa", ["looks like bar"]),
    "pressure-kPa": (True, lambda f: f.column("p1_Pa", lambda p: p / 1e3), "csv", "column p1_Pa",
                     ["looks like kPa"]),
    "pressure-above-supply": (True, lambda f: f.set(6, "p2_Pa", "900000.0"), "csv",
                              "row 6 (line 7), column p2_Pa", ["above 1.5 x p_supply_Pa", "implausible"]),
    # commands and position
    "command-too-high": (True, lambda f: f.set(4, "u1_out_V", "24.0"), "csv", "row 4 (line 5), column u1_out_V",
                         ["command 24 V", "outside the sane range"]),
    "command-too-low": (True, lambda f: f.set(8, "u2_in_V", "-5.0"), "csv", "row 8 (line 9), column u2_in_V",
                        ["outside the sane range"]),
    "position-outside-stroke": (True, lambda f: f.set(2, "x_m", "0.051"), "csv", "row 2 (line 3), column x_m",
                                ["outside the stroke"]),
    "position-in-mm": (True, lambda f: f.column("x_m", lambda x: x * 1000 + 20.0), "csv",
                       "row 1 (line 2), column x_m", ["outside the stroke"]),
    # sidecar
    "sidecar-bad-toml": (True, lambda f: setattr(f, "toml_raw", b"[conditions\np_supply_Pa = 5e5\n"), "toml",
                         None, ["not valid TOML"]),
    "sidecar-missing-table": (True, lambda f: _del(f.sidecar, "geometry"), "toml", "[geometry]", ["missing table"]),
    "sidecar-missing-key": (True, lambda f: _del(f.sidecar, "conditions", "p_supply_Pa"), "toml",
                            "[conditions].p_supply_Pa", ["missing key"]),
    "sidecar-missing-geometry-key": (True, lambda f: _del(f.sidecar, "geometry", "dead_volume_m3"), "toml",
                                     "[geometry].dead_volume_m3", ["missing key"]),
    "sidecar-misspelt-key": (True, lambda f: f.sidecar["geometry"].update(strok_m=f.sidecar["geometry"].pop("stroke_m")),
                             "toml", "[geometry].stroke_m", ["missing key", "'strok_m'"]),
    "sidecar-unknown-key": (True, lambda f: f.sidecar["conditions"].update(humidity=0.4), "toml",
                            "[conditions].humidity", ["unknown key (expected one of: p_ambient_Pa, p_supply_Pa, temperature_K; put extra information in [notes])"]),
    "sidecar-unknown-table": (True, lambda f: f.sidecar.update(plant={"m": 10.0}), "toml", "[plant]",
                              ["unknown table"]),
    "sidecar-table-not-table": (True, lambda f: f.sidecar.update(conditions=5), "toml", "[conditions]",
                                ["must be a table, got 5"]),
    "sidecar-wrong-type-string": (True, lambda f: f.sidecar["conditions"].update(p_supply_Pa="5e5"), "toml",
                                  "[conditions].p_supply_Pa", ["must be a finite number, got '5e5'"]),
    "sidecar-wrong-type-bool": (True, lambda f: f.sidecar["geometry"].update(area_m2=True), "toml",
                                "[geometry].area_m2", ["must be a finite number, got True"]),
    "sidecar-not-finite": (True, lambda f: f.sidecar["conditions"].update(temperature_K=float("nan")), "toml",
                           "[conditions].temperature_K", ["must be a finite number, got nan"]),
    "sidecar-area-zero": (True, lambda f: f.sidecar["geometry"].update(area_m2=0.0), "toml", "[geometry].area_m2",
                          ["must be > 0"]),
    "sidecar-stroke-negative": (True, lambda f: f.sidecar["geometry"].update(stroke_m=-0.1), "toml",
                                "[geometry].stroke_m", ["must be > 0"]),
    "sidecar-dead-volume-zero": (True, lambda f: f.sidecar["geometry"].update(dead_volume_m3=0), "toml",
                                 "[geometry].dead_volume_m3", ["must be > 0"]),
    "sidecar-temperature-celsius": (True, lambda f: f.sidecar["conditions"].update(temperature_K=20.0), "toml",
                                    "[conditions].temperature_K", ["degrees Celsius"]),
    "sidecar-ambient-bar": (True, lambda f: f.sidecar["conditions"].update(p_ambient_Pa=1.01325), "toml",
                            "[conditions].p_ambient_Pa", ["looks like bar"]),
    "sidecar-supply-below-ambient": (True, lambda f: f.sidecar["conditions"].update(p_supply_Pa=4.0e4), "toml",
                                     "[conditions].p_supply_Pa", ["must exceed p_ambient_Pa", "contradictory"]),
    "sidecar-supply-equals-ambient": (True, lambda f: f.sidecar["conditions"].update(p_supply_Pa=101325.0),
                                      "toml", "[conditions].p_supply_Pa", ["must exceed p_ambient_Pa"]),
    "sidecar-x-blocked-with-x-column": (True, lambda f: f.sidecar["geometry"].update(x_blocked_m=0.0), "toml",
                                        "[geometry].x_blocked_m", ["x_m column", "contradictory"]),
    "sidecar-x-blocked-outside-stroke": (False, lambda f: f.sidecar["geometry"].update(x_blocked_m=0.06), "toml",
                                         "[geometry].x_blocked_m", ["outside the stroke"]),
    "sidecar-notes-not-table": (True, lambda f: f.sidecar.update(notes="hello"), "toml", "[notes]",
                                ["must be a table, got 'hello'"]),
    "sidecar-unknown-top-level-key": (True, lambda f: f.sidecar.update(operator="ab"), "toml", "operator",
                                      ["unknown top-level key"]),
    # blocked run: contract without x_m
    "blocked-missing-pressure": (False, lambda f: _drop_column(f, "p1_Pa"), "csv", "column p1_Pa",
                                 ["missing required column"]),
}


@pytest.mark.parametrize("case", CASES)
def test_broken_file_is_rejected_with_a_clear_line(tmp_path: Path, case: str) -> None:
    free, mutate, which, field_, words = CASES[case]
    files = base(free=free)
    mutate(files)
    csv_path = files.write(tmp_path)
    with pytest.raises(InputError) as err:
        load_run(csv_path)
    exc = err.value
    message = str(exc)
    expected_file = csv_path if which == "csv" else csv_path.with_suffix(".toml")
    assert exc.source == str(expected_file)
    assert message.startswith(f"{expected_file}: ")
    assert "\n" not in message
    assert exc.field == field_, message
    for w in words:
        assert w in exc.problem, message


def test_every_contract_column_is_required(tmp_path: Path) -> None:
    for i, name in enumerate(REQUIRED_COLUMNS):
        files = base()
        _drop_column(files, name)
        with pytest.raises(InputError, match=re.escape(f"column {name}: missing required column")):
            load_run(files.write(tmp_path, stem=f"r{i}"))


def test_whitespace_and_bom_are_tolerated(tmp_path: Path) -> None:
    files = base()
    files.header = [f" {h} " for h in files.header]
    csv_path = files.write(tmp_path)
    csv_path.write_bytes(b"\xef\xbb\xbf" + csv_path.read_bytes() + b"\n\n")  # BOM and trailing blank lines
    assert_bits_equal(load_run(csv_path).data, make_frame())


# --------------------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------------------
finite = {"allow_nan": False, "allow_infinity": False}


@st.composite
def valid_runs(draw: st.DrawFn) -> tuple[pd.DataFrame, RunMeta]:
    pa = draw(st.floats(8.0e4, 1.1e5, **finite))
    # Inside the typical plausibility bands (pneuid.plausibility), so that nothing is warned about.
    ps = draw(st.floats(max(1.5e5, 1.1 * pa), 1.0e6, **finite))
    stroke = draw(st.floats(0.01, 1.0, **finite))
    free = draw(st.booleans())
    notes = draw(st.dictionaries(st.text("abcxyz_", min_size=1, max_size=5),
                                 st.one_of(st.integers(-1000, 1000), st.text(max_size=8), st.floats(**finite),
                                           st.booleans()), max_size=3))
    meta = RunMeta(
        p_supply_Pa=ps,
        p_ambient_Pa=pa,
        temperature_K=draw(st.floats(270.0, 320.0, **finite)),
        area_m2=draw(st.floats(1e-5, 1e-2, **finite)),
        stroke_m=stroke,
        dead_volume_m3=draw(st.floats(1e-7, 1e-4, **finite)),
        x_blocked_m=None if free else draw(st.floats(-stroke / 2, stroke / 2, **finite)),
        notes=notes,
    )
    n = draw(st.integers(2, 40))
    dt = draw(st.floats(1.1e-5, 1.9e-3, **finite))
    t0 = draw(st.floats(0.0, 100.0, **finite))
    cols = {"time_s": t0 + dt * np.arange(n)}
    for c in ("u1_in_V", "u1_out_V", "u2_in_V", "u2_out_V"):
        cols[c] = draw(arrays(np.float64, n, elements=st.floats(-1.0, 12.0, **finite)))
    for c in ("p1_Pa", "p2_Pa"):
        # A chamber lies between ambient and supply (beyond them only by sensor noise).
        cols[c] = draw(arrays(np.float64, n, elements=st.floats(pa, ps, **finite)))
    if free:
        cols["x_m"] = draw(arrays(np.float64, n, elements=st.floats(-stroke / 2, stroke / 2, **finite)))
    return pd.DataFrame(cols), meta


PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@PROPERTY
@given(valid_runs())
def test_property_round_trip_is_exact(run: tuple[pd.DataFrame, RunMeta]) -> None:
    frame, meta = run
    with tempfile.TemporaryDirectory() as d:
        loaded = load_run(save_run(frame, meta, Path(d) / "run"))
    assert_bits_equal(loaded.data, frame)
    assert loaded.meta == meta


@PROPERTY
@given(valid_runs(), st.data())
def test_property_single_corruption_is_rejected(run: tuple[pd.DataFrame, RunMeta], data: st.DataObject) -> None:
    frame, meta = run
    n = len(frame)
    row = data.draw(st.integers(0, n - 1), label="row")
    kind = data.draw(st.sampled_from(["nan", "empty", "negative-pressure"]), label="kind")
    if kind == "negative-pressure":
        col = data.draw(st.sampled_from(["p1_Pa", "p2_Pa"]), label="column")
        value = repr(data.draw(st.floats(-2e6, -1e-6, **finite), label="value"))
    else:
        col = data.draw(st.sampled_from(list(frame.columns)), label="column")
        value = {"nan": data.draw(st.sampled_from(["nan", "NaN", "-nan"])), "empty": ""}[kind]
    with tempfile.TemporaryDirectory() as d:
        csv_path = save_run(frame, meta, Path(d) / "run")
        lines = csv_path.read_text().splitlines()
        header = lines[0].split(",")
        cells = lines[row + 1].split(",")
        cells[header.index(col)] = value
        lines[row + 1] = ",".join(cells)
        csv_path.write_text("\n".join(lines) + "\n")
        with pytest.raises(InputError) as err:
            load_run(csv_path)
    assert err.value.source == str(csv_path)
    assert err.value.field == f"row {row + 1} (line {row + 2}), column {col}"
    assert {"nan": "NaN", "empty": "empty cell", "negative-pressure": "not positive"}[kind] in err.value.problem
