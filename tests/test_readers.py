"""DAQ readers and the sidecar's channel map (docs/design.md §3.1), and ``pneuid inspect``.

The bundled runs are written, by each library's own writer, as ``.mat`` v5 (scipy.io), ``.mat`` v7.3 (h5py,
MATLAB's layout), TDMS (npTDMS), MDF4 (asammdf) and as a CSV with other names and units, and each must give
the ``load_run`` result of the SI CSV. Tolerances: time and commands to 1e-12 (s, V) absolute, pressures and
positions to 1e-12 relative, what the unit conversions' float rounding leaves (a factor and back: a few ulp;
the values the tests write are exact in their units, e.g. positions are whole encoder counts of 1e-7 m).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from click.testing import CliRunner

from pneuid.cli import main
from pneuid.daq import channels as chmap
from pneuid.daq.readers import read_channels
from pneuid.data import COMMAND_COLUMNS, load_run, run_paths
from pneuid.errors import InputError

DATA = Path(__file__).resolve().parents[1] / "datasets"
COMMANDS = list(COMMAND_COLUMNS)
PSI = 6894.757293168361


@pytest.fixture(scope="module")
def bench():
    return load_run(DATA / "bench_01.csv")


@pytest.fixture(scope="module")
def stage():
    return load_run(DATA / "stage_01.csv")


def _meta_toml(name: str, channels: str) -> str:
    """The bundled run's sidecar with a [channels] table appended (its [notes] kept)."""
    return (DATA / f"{name}.toml").read_text(encoding="utf-8") + "\n[channels]\n" + channels


def _same(got, ref) -> None:
    """``got`` is ``ref`` within the conversions' rounding (see the module docstring)."""
    assert list(got.data.columns) == list(ref.data.columns)
    assert len(got.data) == len(ref.data)
    for c in ref.data.columns:
        a, b = got.data[c].to_numpy(), ref.data[c].to_numpy()
        if c.endswith("_Pa") or c == "x_m":
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=0, err_msg=c)
        else:
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=c)
    assert got.meta.x_blocked_m == ref.meta.x_blocked_m


def _gauge_bar(p: np.ndarray, pa: float = 101325.0) -> np.ndarray:
    return (p - pa) / 1e5


def _counts(x: np.ndarray) -> np.ndarray:
    c = np.round(x / 1e-7)
    assert np.max(np.abs(c * 1e-7 - x)) < 1e-15  # the bundled positions are whole counts
    return c


# ------------------------------------------------------------------------------------------- formats
def test_mat_v5_struct_of_signals_in_bar_gauge(tmp_path, bench):
    d = bench.data
    (tmp_path / "b.toml").write_text(_meta_toml("bench_01", """\
p1_Pa = { name = "P_A", unit = "bar", gauge = true }
p2_Pa = { name = "run.P_B", unit = "bar", gauge = true }
u1_in_V = "AO(1)"
u1_out_V = { name = "AO(2)" }
u2_in_V = { name = "AO(3)", unit = "V" }
u2_out_V = { name = "AO(4)", unit = "mV" }
"""), encoding="utf-8")
    scipy.io.savemat(tmp_path / "b.mat", {"run": {
        "t": d["time_s"].to_numpy(), "P_A": _gauge_bar(d["p1_Pa"].to_numpy()), "P_B": _gauge_bar(d["p2_Pa"].to_numpy()),
        "AO": np.column_stack([d[c].to_numpy() * (1e3 if c == "u2_out_V" else 1.0) for c in COMMANDS])}})
    run = load_run(tmp_path / "b.mat")
    _same(run, bench)
    notes = "\n".join(run.conversions)
    assert "p1_Pa <- 'run.P_A' in bar (unit from the sidecar), x 100000, gauge: + p_ambient_Pa 101325 Pa" in notes
    assert "time_s <- the file's own time base" in notes and "run.t" in notes
    assert "resampled" not in notes
    # the sidecar and the stem find the .mat beside them
    assert run_paths(tmp_path / "b.toml") == (tmp_path / "b.mat", tmp_path / "b.toml")
    assert run_paths(tmp_path / "b") == (tmp_path / "b.mat", tmp_path / "b.toml")


def test_mat_v5_simulink_structure_with_time_in_mm(tmp_path, stage):
    d = stage.data
    labels = {"p1_Pa": "pA", "p2_Pa": "pB", "x_m": "x", **{c: f"cmd{i}" for i, c in enumerate(COMMANDS)}}
    signals = np.array([{"values": d[c].to_numpy() * (1e3 if c == "x_m" else 1.0), "label": labels[c], "dimensions": 1}
                        for c in labels], dtype=object)
    scipy.io.savemat(tmp_path / "s.mat", {"logs": {"time": d["time_s"].to_numpy(), "signals": signals}})
    (tmp_path / "s.toml").write_text(_meta_toml("stage_01", """\
p1_Pa = "pA"
p2_Pa = "pB"
x_m = { name = "x", unit = "mm" }
u1_in_V = "cmd0"
u1_out_V = "cmd1"
u2_in_V = "cmd2"
u2_out_V = "cmd3"
"""), encoding="utf-8")
    _same(load_run(tmp_path / "s.mat"), stage)
    # a Simulink.SimulationData.Dataset exported element by element as {Name, Values: {Time, Data}}
    elements = np.empty(len(labels), dtype=object)
    for i, c in enumerate(labels):
        elements[i] = {"Name": labels[c], "Values": {"Time": d["time_s"].to_numpy(),
                                                     "Data": d[c].to_numpy() * (1e3 if c == "x_m" else 1.0)}}
    scipy.io.savemat(tmp_path / "s.mat", {"logsout": elements})
    table = read_channels(tmp_path / "s.mat")
    assert table.find("pA").name == "pA" and table.find("x").time_base == "logsout(3).Values.Time"
    _same(load_run(tmp_path / "s.mat"), stage)


def _mat73_header(path: Path) -> None:
    """MATLAB's 512-byte user block of a v7.3 file: the text header, version 0x0200, endian 'IM'."""
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Tue Dec 22 12:00:00 2026 HDF5 schema 1.00 ."
    head = text.ljust(116, b" ") + b" " * 8 + b"\x00\x02" + b"IM"
    with open(path, "r+b") as fh:
        fh.write(head.ljust(512, b"\x00"))


def test_mat_v73_dataset_exported_to_arrays_in_kpa_and_um(tmp_path, stage):
    h5py = pytest.importorskip("h5py")
    d = stage.data
    path = tmp_path / "v73.mat"
    signals = {"P_A": ("p1_Pa", "kPa", 1e-3), "P_B": ("p2_Pa", "kPa", 1e-3), "pos": ("x_m", "um", 1e6),
               **{f"AO{i}": (c, "V", 1.0) for i, c in enumerate(COMMANDS)}}
    t = d["time_s"].to_numpy()
    with h5py.File(path, "w", userblock_size=512) as f:
        logs = f.create_group("logsout")  # a Dataset exported to a struct of {Name, Time, Data, Units}
        logs.attrs["MATLAB_class"] = np.bytes_("struct")
        for name, (col, unit, k) in signals.items():
            g = logs.create_group(name)
            g.attrs["MATLAB_class"] = np.bytes_("struct")
            for key, value in (("Time", t), ("Data", d[col].to_numpy() * k)):
                ds = g.create_dataset(key, data=value.reshape(1, -1))  # MATLAB's N×1 column, stored transposed
                ds.attrs["MATLAB_class"] = np.bytes_("double")
            for key, text in (("Name", name), ("Units", unit)):
                ds = g.create_dataset(key, data=np.array([[ord(ch)] for ch in text], dtype=np.uint16))
                ds.attrs["MATLAB_class"] = np.bytes_("char")
    _mat73_header(path)
    assert path.read_bytes()[:10] == b"MATLAB 7.3" and h5py.is_hdf5(path)
    table = read_channels(path)
    assert table.format == "MATLAB v7.3"
    assert table.find("P_A").unit == "kPa" and table.find("pos").time_s is not None
    (tmp_path / "v73.toml").write_text(_meta_toml("stage_01", """\
p1_Pa = "P_A"
p2_Pa = "P_B"
x_m = "pos"
u1_in_V = "AO0"
u1_out_V = "AO1"
u2_in_V = "AO2"
u2_out_V = "AO3"
"""), encoding="utf-8")
    run = load_run(path)
    _same(run, stage)
    assert any("x_m <- 'pos' in um (unit from the file)" in n for n in run.conversions)


def test_tdms_groups_with_unit_strings_psi_and_encoder_counts(tmp_path, stage):
    nptdms = pytest.importorskip("nptdms")
    d = stage.data
    dt = float(d["time_s"].iloc[1] - d["time_s"].iloc[0])
    wf = {"wf_increment": dt, "wf_start_offset": 0.0}
    objs = [nptdms.ChannelObject("Pressures", name, d[col].to_numpy() / PSI, properties={"unit_string": "psi", **wf})
            for name, col in (("P_A", "p1_Pa"), ("P_B", "p2_Pa"))]
    objs += [nptdms.ChannelObject("Commands", f"AO{i}", d[c].to_numpy(), properties={"unit_string": "V", **wf})
             for i, c in enumerate(COMMANDS)]
    objs.append(nptdms.ChannelObject("Position", "enc", _counts(d["x_m"].to_numpy()),
                                     properties={"unit_string": "counts", **wf}))
    with nptdms.TdmsWriter(tmp_path / "s.tdms") as w:
        w.write_segment(objs)
    (tmp_path / "s.toml").write_text(_meta_toml("stage_01", """\
p1_Pa = "P_A"
p2_Pa = "Pressures/P_B"
x_m = { name = "enc", resolution_m = 1e-7 }
u1_in_V = "AO0"
u1_out_V = "AO1"
u2_in_V = "AO2"
u2_out_V = "AO3"
"""), encoding="utf-8")
    run = load_run(tmp_path / "s.tdms")
    # time from wf_increment: k·dt against the CSV's printed k·dt, within 1e-12 s
    _same(run, stage)
    assert "TDMS wf_increment" in run.conversions[0]
    assert any("x_m <- 'Position/enc' in counts (unit from the file), x 1e-07 m per count" in n for n in run.conversions)


def test_mdf4_units_and_a_linear_conversion(tmp_path, bench):
    asammdf = pytest.importorskip("asammdf")
    d = bench.data
    t = d["time_s"].to_numpy()
    raw = np.round(d["u1_in_V"].to_numpy() / 1e-4).astype(np.int32)  # the commands have 4 decimals at most
    sigs = [asammdf.Signal(raw, t, name="AO0", unit="V", conversion={"a": 1e-4, "b": 0.0})]
    sigs += [asammdf.Signal(d[c].to_numpy(), t, name=f"AO{i + 1}", unit="V") for i, c in enumerate(COMMANDS[1:])]
    sigs += [asammdf.Signal(d[c].to_numpy() / 100.0, t, name=n, unit="mbar") for n, c in (("PA", "p1_Pa"), ("PB", "p2_Pa"))]
    mdf = asammdf.MDF(version="4.10")
    mdf.append(sigs)
    mdf.save(tmp_path / "b.mf4", overwrite=True)
    mdf.close()
    (tmp_path / "b.toml").write_text(_meta_toml("bench_01", """\
p1_Pa = "PA"
p2_Pa = "PB"
u1_in_V = "AO0"
u1_out_V = "AO1"
u2_in_V = "AO2"
u2_out_V = "AO3"
"""), encoding="utf-8")
    run = load_run(tmp_path / "b.mf4")
    _same(run, bench)
    assert any("u1_in_V <- 'AO0'" in n and "MDF linear conversion 0.0001·raw + 0" in n for n in run.conversions)


def test_csv_with_other_names_bar_gauge_mm_and_encoder_counts(tmp_path, stage):
    d = stage.data
    cols = {"Zeit [ms]": d["time_s"].to_numpy() * 1e3, "P_A [bar]": _gauge_bar(d["p1_Pa"].to_numpy()),
            "P_B [bar]": _gauge_bar(d["p2_Pa"].to_numpy()), **{f"AO{i}": d[c].to_numpy() for i, c in enumerate(COMMANDS)},
            "enc": _counts(d["x_m"].to_numpy()), "pos (mm)": d["x_m"].to_numpy() * 1e3}
    lines = ["# logged by the rig's PLC", ";".join(cols)]
    lines += [";".join(repr(float(v)).replace(".", ",") for v in row) for row in zip(*cols.values())]
    (tmp_path / "plc.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    common = """\
time_s = { name = "Zeit" }
p1_Pa = { name = "P_A", gauge = true }
p2_Pa = { name = "P_B", gauge = true }
u1_in_V = "AO0"
u1_out_V = "AO1"
u2_in_V = "AO2"
u2_out_V = "AO3"
"""
    (tmp_path / "plc.toml").write_text(_meta_toml("stage_01", common + 'x_m = { name = "enc", unit = "counts", '
                                                  "resolution_m = 1e-7 }\n"), encoding="utf-8")
    (tmp_path / "mm.toml").write_text(_meta_toml("stage_01", common + 'x_m = "pos"\n'), encoding="utf-8")
    run = load_run(tmp_path / "plc.csv")
    _same(run, stage)
    assert "time_s <- 'Zeit' in ms, x 0.001" in run.conversions[0]
    assert any("p1_Pa <- 'P_A' in bar (unit from the file), x 100000, gauge" in n for n in run.conversions)
    _same(load_run(tmp_path / "plc.csv", sidecar=tmp_path / "mm.toml"), stage)
    # an encoder whose zero is the stroke's end: offset_m puts 0 at mid-stroke
    (tmp_path / "end.csv").write_text("\n".join(
        ["t [s],P_A,P_B," + ",".join(f"AO{i}" for i in range(4)) + ",enc"]
        + [",".join(repr(float(v)) for v in row) for row in zip(
            d["time_s"], d["p1_Pa"], d["p2_Pa"], *(d[c] for c in COMMANDS), _counts(d["x_m"].to_numpy() + 0.05))]),
        encoding="utf-8")
    (tmp_path / "end.toml").write_text(_meta_toml("stage_01", 'time_s = "t"\np1_Pa = "P_A"\np2_Pa = "P_B"\n'
                                                  'x_m = { name = "enc", unit = "counts", resolution_m = 1e-7, '
                                                  'offset_m = -0.05 }\n' + AO), encoding="utf-8")
    run = load_run(tmp_path / "end.csv")
    np.testing.assert_allclose(run.data["x_m"], d["x_m"], rtol=0, atol=1e-15)  # counts·1e-7 − 0.05: a few ulp of 0.05
    assert any("x 1e-07 m per count, + -0.05 m" in n for n in run.conversions)


def test_channels_at_different_rates_are_resampled_onto_the_fastest_or_the_stated_step(tmp_path):
    n = 2001
    t_fast = np.arange(n) * 1e-3
    t_slow = np.arange((n - 1) // 2 + 1) * 2e-3

    def ramp(t):  # linear signals: linear interpolation is exact on them
        return 0.01 * t - 0.005

    fields = {"t_fast": t_fast, "t_slow": t_slow, "x": ramp(t_slow),
              "pA": 2.0 + 0.5 * t_fast, "pB": 2.5 - 0.25 * t_fast, **{f"u{i}": 1.0 + t_fast for i in range(4)}}
    # each signal a {Time, Data} struct (timeseries exported to arrays); the position at half the rate
    mat = {k: {"Time": t_slow if k == "x" else t_fast, "Data": v} for k, v in fields.items() if not k.startswith("t_")}
    scipy.io.savemat(tmp_path / "r.mat", mat)
    sidecar = _meta_toml("stage_01", """\
p1_Pa = { name = "pA", unit = "bar" }
p2_Pa = { name = "pB", unit = "bar" }
x_m = "x"
u1_in_V = "u0"
u1_out_V = "u1"
u2_in_V = "u2"
u2_out_V = "u3"
""")
    (tmp_path / "r.toml").write_text(sidecar, encoding="utf-8")
    run = load_run(tmp_path / "r.mat")
    note = run.conversions[-1]
    assert "resampled by linear interpolation onto a uniform 0.001 s step (the step of the fastest channel" in note
    assert "x_m 500 Hz" in note and "p1_Pa 1000 Hz" in note
    np.testing.assert_allclose(run.data["time_s"], t_fast, atol=1e-15)
    np.testing.assert_allclose(run.data["x_m"], ramp(t_fast), rtol=0, atol=1e-15)
    np.testing.assert_allclose(run.data["p1_Pa"], (2.0 + 0.5 * t_fast) * 1e5, rtol=1e-14)
    # a stated step wins
    (tmp_path / "r.toml").write_text(sidecar + "step_s = 0.0015\n", encoding="utf-8")
    run = load_run(tmp_path / "r.mat")
    assert "uniform 0.0015 s step ([channels].step_s)" in run.conversions[-1]
    grid = np.arange(1334) * 1.5e-3
    np.testing.assert_allclose(run.data["time_s"], grid, atol=1e-14)
    np.testing.assert_allclose(run.data["x_m"], ramp(grid), atol=1e-15)
    np.testing.assert_allclose(run.data["p2_Pa"], (2.5 - 0.25 * grid) * 1e5, rtol=1e-14)


# ------------------------------------------------------------------------------------------- errors
def _bench_mat(tmp_path: Path, bench, channels: str, p_scale: float = 1e-5) -> Path:
    d = bench.data
    scipy.io.savemat(tmp_path / "b.mat", {"P_A": d["p1_Pa"].to_numpy() * p_scale, "P_B": d["p2_Pa"].to_numpy() * p_scale,
                                          "time": d["time_s"].to_numpy(), **{f"AO{i}": d[c].to_numpy()
                                                                           for i, c in enumerate(COMMANDS)}})
    (tmp_path / "b.toml").write_text(_meta_toml("bench_01", channels), encoding="utf-8")
    return tmp_path / "b.mat"


AO = 'u1_in_V = "AO0"\nu1_out_V = "AO1"\nu2_in_V = "AO2"\nu2_out_V = "AO3"\n'


@pytest.mark.parametrize("entry, field, problem", [
    ('{ name = "P_A", unit = "bars" }', "[channels].p1_Pa.unit",
     "unit 'bars' is not a known pressure unit (known: Pa, kPa, bar, mbar, psi, MPa) for p1_Pa"),
    ('{ name = "P_A", unit = "mm" }', "[channels].p1_Pa.unit",
     "unit 'mm' is a length unit, not a pressure one (known: Pa, kPa, bar, mbar, psi, MPa) for p1_Pa"),
    ('{ name = "P_A", resolution_m = 1e-7 }', "[channels].p1_Pa.resolution_m", "applies to a position, not p1_Pa"),
    ('{ name = "P_A", unit = "bar", colour = "red" }', "[channels].p1_Pa.colour", "unknown key"),
    ('{ name = "PA", unit = "bar" }', "[channels].p1_Pa.name",
     "no channel 'PA' in b.mat (its channels: P_A, P_B, time, AO0, AO1, AO2, AO3)"),
])
def test_a_wrong_map_entry_is_one_line_naming_the_sidecar_and_the_key(tmp_path, bench, entry, field, problem):
    path = _bench_mat(tmp_path, bench, f"p1_Pa = {entry}\np2_Pa = {{ name = \"P_B\", unit = \"bar\" }}\n" + AO)
    with pytest.raises(InputError) as exc:
        load_run(path)
    msg = str(exc.value)
    assert "\n" not in msg
    assert exc.value.source == str(tmp_path / "b.toml") and exc.value.field == field
    assert problem in exc.value.problem


def test_a_missing_required_channel_names_it_and_lists_the_files_channels(tmp_path, bench):
    path = _bench_mat(tmp_path, bench, 'p1_Pa = { name = "P_A", unit = "bar" }\np2_Pa = { name = "P_B", unit = "bar" }\n'
                      'u1_in_V = "AO0"\nu1_out_V = "AO1"\nu2_in_V = "AO2"\n')
    with pytest.raises(InputError, match=r"b\.toml: \[channels\]\.u2_out_V: missing required channel: the map does "
                                         r"not name it, and no channel 'u2_out_V' in b\.mat \(its channels: P_A, "):
        load_run(path)


def test_bar_logged_as_pa_is_still_caught_after_the_map(tmp_path, bench):
    path = _bench_mat(tmp_path, bench, 'p1_Pa = "P_A"\np2_Pa = "P_B"\n' + AO)  # bar values, no unit anywhere
    with pytest.raises(InputError) as exc:
        load_run(path)
    assert exc.value.source == str(path) and exc.value.field == "column p1_Pa"
    assert "looks like bar (or MPa)" in exc.value.problem
    assert "[read from channel 'P_A' in Pa, no unit stated]" in exc.value.problem
    # stated in the map, the same file loads
    (tmp_path / "b.toml").write_text(_meta_toml("bench_01", 'p1_Pa = { name = "P_A", unit = "bar" }\n'
                                                'p2_Pa = { name = "P_B", unit = "bar" }\n' + AO), encoding="utf-8")
    _same(load_run(path), bench)


@pytest.mark.parametrize("module, suffix, package", [("nptdms", ".tdms", "npTDMS"), ("asammdf", ".mf4", "asammdf"),
                                                      ("h5py", ".mat", "h5py")])
def test_a_missing_extra_is_one_line_naming_it(tmp_path, monkeypatch, module, suffix, package):
    path = tmp_path / f"run{suffix}"
    path.write_bytes(b"MATLAB 7.3 MAT-file" if suffix == ".mat" else b"\0" * 64)
    monkeypatch.setitem(sys.modules, module, None)  # import of it raises ImportError
    with pytest.raises(InputError) as exc:
        read_channels(path)
    assert str(exc.value) == (f"{path}: reading {'MATLAB v7.3 files' if suffix == '.mat' else suffix[1:].upper().replace('MF4', 'MDF') + ' files'} "
                              f"needs the optional package {package}: pip install \"pneuid[daq]\"")


def test_map_without_sidecar_step_or_time_is_refused(tmp_path):
    scipy.io.savemat(tmp_path / "n.mat", {"P_A": np.ones(10)})
    table = read_channels(tmp_path / "n.mat")
    with pytest.raises(InputError, match=r"\[channels\]\.time_s: not given, and channel 'P_A' \(p1_Pa\) has no time base"):
        chmap.apply_map(table, chmap.parse_map({"p1_Pa": "P_A"}, "s.toml", ["time_s", "p1_Pa"]), 101325.0,
                        ["time_s", "p1_Pa"], [], "s.toml")


# ------------------------------------------------------------------------------------------- inspect
def test_inspect_the_bundled_runs(tmp_path):
    r = CliRunner().invoke(main, ["inspect", str(DATA / "bench_01.csv"), "--plot", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "fit-valve  yes  blocked piston; each valve opened" in r.output
    assert "fit-stage  no" in r.output and "learn      no" in r.output
    assert re.search(r"\np1_Pa +p1_Pa +Pa +19600 +5000 +100896 +501985 +0 +0 +1 +ok\n", r.output)
    assert (tmp_path / "bench_01_channels.png").stat().st_size > 10_000
    r = CliRunner().invoke(main, ["inspect", str(DATA / "stage_01.csv")])
    assert r.exit_code == 0, r.output
    assert "fit-stage  yes  at rest over the first 10 ms, then moves over 63.4 mm of the 100 mm stroke" in r.output
    assert "fit-valve  no   a free-piston run" in r.output


def test_inspect_a_mapped_file_with_a_reference_and_a_bad_one(tmp_path, stage):
    d = stage.data
    scipy.io.savemat(tmp_path / "s.mat", {"t": d["time_s"].to_numpy(), "xr": d["x_m"].to_numpy(),
                                          **{c: d[c].to_numpy() for c in d.columns if c != "time_s"}})
    (tmp_path / "s.toml").write_text(_meta_toml("stage_01", 'x_ref_m = "xr"\n'), encoding="utf-8")
    r = CliRunner().invoke(main, ["inspect", str(tmp_path / "s.mat")])
    assert r.exit_code == 0, r.output
    assert "MATLAB v5" in r.output and "learn      yes  reference x_ref_m and position x_m" in r.output
    assert "time_s <- the file's own time base (the file's variables: vector 't')" in r.output
    # bar logged as Pa: exit 1, the table still printed, one line on stderr
    scipy.io.savemat(tmp_path / "s.mat", {"t": d["time_s"].to_numpy(), "xr": d["x_m"].to_numpy(),
                                          "p1_Pa": d["p1_Pa"].to_numpy() / 1e5,
                                          **{c: d[c].to_numpy() for c in d.columns if c not in ("time_s", "p1_Pa")}})
    r = CliRunner().invoke(main, ["inspect", str(tmp_path / "s.mat")])
    assert r.exit_code == 1
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"Error: {tmp_path / 's.mat'}: column p1_Pa: all values below 50")
    assert "error: all values below 50" in r.stdout and "fit-stage  no   the run cannot be used" in r.stdout
    # a wrong unit in the map: one line, nothing else
    (tmp_path / "s.toml").write_text(_meta_toml("stage_01", 'p1_Pa = { unit = "Bars" }\n'), encoding="utf-8")
    r = CliRunner().invoke(main, ["inspect", str(tmp_path / "s.mat")])
    assert r.exit_code == 1 and r.stdout == ""
    assert r.stderr.strip() == (f"Error: {tmp_path / 's.toml'}: [channels].p1_Pa.unit: unit 'Bars' is not a known "
                                "pressure unit (known: Pa, kPa, bar, mbar, psi, MPa) for p1_Pa")


def test_inspect_names_a_nan_a_gap_and_a_clipped_sensor(tmp_path, stage):
    from pneuid.daq.inspect import inspect_run

    base = {c: stage.data[c].to_numpy().copy() for c in stage.data.columns}
    cases = {"nan": ("p1_Pa", lambda v: np.where(np.arange(len(v)) == 100, np.nan, v)),
             "gap": ("time_s", lambda v: v + np.where(np.arange(len(v)) >= 2000, 0.05, 0.0)),
             "clip": ("p2_Pa", lambda v: np.minimum(v, 350000.0))}
    found = {}
    for name, (col, change) in cases.items():
        scipy.io.savemat(tmp_path / f"{name}.mat", {**base, col: change(base[col])})
        (tmp_path / f"{name}.toml").write_text((DATA / "stage_01.toml").read_text(encoding="utf-8"), encoding="utf-8")
        found[name] = inspect_run(tmp_path / f"{name}.mat")
    nan = {c.name: c for c in found["nan"].channels}
    assert not found["nan"].usable and nan["p1_Pa"].nans == 1
    assert found["nan"].error.endswith("nan.mat: channel 'p1_Pa' (p1_Pa), sample 101: NaN value (or not a number)")
    assert nan["p1_Pa"].verdict == "error: NaN value (or not a number)" and nan["p2_Pa"].verdict == "ok"
    gap = {c.name: c for c in found["gap"].channels}
    assert not found["gap"].usable and "sample 2001, column time_s: non-uniform time step" in found["gap"].error
    assert gap["time_s"].gaps == 1 and gap["time_s"].verdict.startswith("error: non-uniform time step")
    assert all(c.verdict == "ok" for n, c in gap.items() if n != "time_s")  # one time base, named once
    clip = {c.name: c for c in found["clip"].channels}
    assert found["clip"].usable and clip["p2_Pa"].saturated == 68
    assert clip["p2_Pa"].verdict == "warning: at its extreme for 68 samples in a row (clipped sensor or end stop?)"
    assert found["clip"].to_dict()["fit_for"][1] == {"command": "fit-stage", "fit": True,
                                                     "why": "at rest over the first 10 ms, then moves over 63.4 mm "
                                                            "of the 100 mm stroke"}
