"""``pneuid inspect``: what a logged file holds, whether it is a usable run, and which command it is fit for.

:func:`inspect_run` reads the file's channels (:mod:`pneuid.daq.readers`), applies the sidecar's channel
map (:mod:`pneuid.daq.channels`) and loads the run as every command would (:func:`pneuid.data.load_run`,
with its contract and plausibility checks). It reports each channel (its name in the file, unit, rate,
range, NaNs, gaps, saturation and verdict), the conversions, the reason a run cannot be used, and which
identification command the run serves (docs/design.md §3.1):

* ``fit-valve``: a blocked piston (no ``x_m``), each valve opened (its command varies by at least
  :data:`VALVE_VARY_V` and reaches :data:`VALVE_OPEN_V`, the valve fit's own rules);
* ``fit-stage``: a free piston that starts at rest (its position spans at most :data:`REST_FRACTION` of
  the stroke over the first :data:`REST_S`) and then moves over at least :data:`MOTION_FRACTION` of it,
  with at least :data:`STAGE_MIN_SAMPLES` samples;
* ``learn``: the scan reference ``x_ref_m`` and the position ``x_m``.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid import data as run_data
from pneuid.daq import channels, readers, units
from pneuid.errors import InputError
from pneuid.io import read_toml

__all__ = ["ChannelReport", "FitFor", "Inspection", "inspect_run"]

GAP_FACTOR = 1.5
"""A step of a channel's time base longer than this multiple of its median step is a gap."""
SATURATION_SAMPLES = 10
"""A pressure or position sensor holding its extreme value for at least this many consecutive samples
(and 1 % of the run) looks clipped."""
VALVE_VARY_V = 0.5
"""A valve whose command spans less than this [V] never varies (the valve fit refuses it)."""
VALVE_OPEN_V = 3.0
"""A command above this [V] opens a valve (the valve fit's labelling threshold; cracking is near 1.5 V)."""
REST_S = 0.01
"""Span [s] at the start of a free-piston run over which the stage must be at rest."""
REST_FRACTION = 1e-3
"""Largest position span at rest, as a fraction of the stroke."""
MOTION_FRACTION = 0.1
"""Smallest position span of a free-piston run for fit-stage, as a fraction of the stroke."""
STAGE_MIN_SAMPLES = 500
"""Fewest samples fit-stage takes (two of its 250-sample chunks)."""
VERDICT_WIDTH = 70
"""Characters of a verdict the report's table shows (the whole error line follows the table)."""


@dataclass(frozen=True)
class ChannelReport:
    """One channel of the file as read.

    Parameters
    ----------
    name : str
        Its name in the file.
    column : str or None
        The contract column it is read into (``None``: not used).
    unit : str or None
        Its unit (the map's, else the file's; ``None``: none stated).
    samples : int
    rate_Hz : float or None
        1 / its median step (``None``: no time base).
    minimum, maximum : float
        Its finite range, in ``unit``.
    nans : int
        Samples that are NaN or infinite.
    gaps : int
        Steps longer than :data:`GAP_FACTOR` × the median step.
    saturated : int
        The longest run of consecutive samples at its minimum or maximum.
    verdict : str
        ``"ok"``, ``"not used"``, ``"warning: …"`` or ``"error: …"``.
    """

    name: str
    column: str | None
    unit: str | None
    samples: int
    rate_Hz: float | None
    minimum: float
    maximum: float
    nans: int
    gaps: int
    saturated: int
    verdict: str


@dataclass(frozen=True)
class FitFor:
    """Whether the run serves one command, and why."""

    command: str
    fit: bool
    why: str


@dataclass(frozen=True)
class Inspection:
    """What :func:`inspect_run` found.

    Parameters
    ----------
    path, sidecar : Path
        The logged file and its sidecar.
    format : str
        The reader that read it.
    channels : tuple of ChannelReport
    conversions : tuple of str
        How the run's columns were read (:attr:`pneuid.data.Run.conversions`).
    fit_for : tuple of FitFor
        ``fit-valve``, ``fit-stage``, ``learn``.
    error : str or None
        Why the run cannot be used (the loader's one line); ``None`` when it loads.
    warnings : tuple of str
        The loader's plausibility warnings.
    samples : int
        Samples of the loaded run (0 when it does not load).
    step_s : float
        Its uniform step [s] (0 when it does not load).
    """

    path: Path
    sidecar: Path
    format: str
    channels: tuple[ChannelReport, ...]
    conversions: tuple[str, ...]
    fit_for: tuple[FitFor, ...]
    error: str | None
    warnings: tuple[str, ...]
    samples: int
    step_s: float
    _table: readers.ChannelTable | None = field(default=None, repr=False, compare=False)
    _time: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def usable(self) -> bool:
        """True if the run loads (passes the contract and plausibility checks)."""
        return self.error is None

    def to_frame(self) -> pd.DataFrame:
        """One row per channel (the columns of :class:`ChannelReport`)."""
        return pd.DataFrame([asdict(c) for c in self.channels])

    def to_dict(self) -> dict[str, Any]:
        """Everything found, as plain values."""
        return {"path": str(self.path), "sidecar": str(self.sidecar), "format": self.format,
                "usable": self.usable, "error": self.error, "samples": self.samples, "step_s": self.step_s,
                "channels": [asdict(c) for c in self.channels], "conversions": list(self.conversions),
                "fit_for": [asdict(f) for f in self.fit_for], "warnings": list(self.warnings)}

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` as JSON, atomically."""
        from pneuid.io import write_json

        return write_json(path, self.to_dict())

    def report(self) -> str:
        """The table of channels, the conversions, the verdict and what the run is fit for."""
        lines = [f"{self.path} ({self.format}), sidecar {self.sidecar}"]
        if self.usable:
            lines.append(f"run: {self.samples} samples, uniform step {self.step_s * 1e3:.6g} ms "
                         f"({1.0 / self.step_s:.6g} Hz)")
        if self.channels:
            head = ("channel", "column", "unit", "samples", "rate_Hz", "min", "max", "NaN", "gaps", "sat", "verdict")
            rows = [(c.name, c.column or "-", c.unit or "-", str(c.samples),
                     f"{c.rate_Hz:.6g}" if c.rate_Hz is not None else "-", f"{c.minimum:.6g}", f"{c.maximum:.6g}",
                     str(c.nans), str(c.gaps), str(c.saturated),
                     c.verdict if len(c.verdict) <= VERDICT_WIDTH else c.verdict[:VERDICT_WIDTH - 3] + "...")
                    for c in self.channels]
            width = [max(len(r[j]) for r in (head, *rows)) for j in range(len(head))]
            left = {0, 1, 2, 10}  # names and verdicts read left-aligned, numbers right-aligned
            lines.append("")
            for r in (head, *rows):
                lines.append("  ".join(v.ljust(w) if j in left else v.rjust(w)
                                       for j, (v, w) in enumerate(zip(r, width))).rstrip())
        if self.conversions:
            lines += ["", "read as:"] + [f"  {c}" for c in self.conversions]
        if self.warnings:
            lines += [""] + [f"warning: {w}" for w in self.warnings]
        lines += ["", "fit for:"] + [f"  {f.command:<10} {'yes' if f.fit else 'no ':<4} {f.why}" for f in self.fit_for]
        if not self.usable:
            lines += ["", f"unusable: {self.error}"]
        return "\n".join(lines)

    def plot(self, out_dir: str | Path) -> Path:
        """Plot every channel against its time (in its own unit) into ``<out_dir>/<stem>_channels.png``."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from pneuid.io import write_with

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        chans = self._table.channels if self._table is not None else ()
        n = max(len(chans), 1)
        fig, axes = plt.subplots(n, 1, figsize=(9, 1.6 * n + 0.8), sharex=False, squeeze=False)
        for ax, ch, rep in zip(axes[:, 0], chans, self.channels):
            t = self._time.get(ch.name)
            x = t if t is not None else np.arange(len(ch.values))
            ax.plot(*_envelope(x, ch.values), lw=0.7)
            label = f"{ch.name} [{rep.unit or '-'}]" + (f" → {rep.column}" if rep.column else "")
            ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
            ax.tick_params(labelsize=7)
            if not rep.verdict.startswith(("ok", "not used")):
                ax.set_title(rep.verdict, fontsize=7, loc="left", color="tab:red")
            ax.set_xlabel("time [s]" if t is not None else "sample", fontsize=7)
        fig.suptitle(f"{self.path.name}: {'usable run' if self.usable else 'unusable: ' + (self.error or '')}"[:120],
                     fontsize=9)
        fig.tight_layout()
        path = out / f"{self.path.stem}_channels.png"
        write_with(path, lambda fh: fig.savefig(fh, format="png", dpi=100), binary=True)
        plt.close(fig)
        return path


PLOT_POINTS = 1500
"""Buckets a channel is drawn with: each bucket's minimum and maximum (the envelope a pixel column shows)."""


def _envelope(x: np.ndarray, y: np.ndarray, n: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` thinned to the minimum and maximum of ``n`` buckets (a long log draws in a fraction of the time)."""
    if len(y) <= 2 * n:
        return x, y
    edges = np.linspace(0, len(y), n + 1).astype(int)
    lo = np.minimum.reduceat(y, edges[:-1])
    hi = np.maximum.reduceat(y, edges[:-1])
    xs = np.repeat(x[edges[:-1]], 2)
    ys = np.column_stack([lo, hi]).ravel()
    return xs, ys


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return int(np.max(np.flatnonzero(d == -1) - np.flatnonzero(d == 1)))


def _stats(values: np.ndarray, t: np.ndarray | None) -> dict[str, Any]:
    ok = np.isfinite(values)
    fin = values[ok]
    out: dict[str, Any] = {"samples": len(values), "nans": int((~ok).sum()),
                           "minimum": float(fin.min()) if fin.size else float("nan"),
                           "maximum": float(fin.max()) if fin.size else float("nan"),
                           "rate_Hz": None, "gaps": 0, "saturated": 0}
    if fin.size:
        out["saturated"] = max(_longest_run(values == fin.max()), _longest_run(values == fin.min()))
    if t is not None and len(t) > 1:
        d = np.diff(t)
        med = float(np.median(d))
        if med > 0:
            out["rate_Hz"] = 1.0 / med
            out["gaps"] = int(np.sum(d > GAP_FACTOR * med))
    return out


def _mentions(text: str, col: str | None, name: str) -> bool:
    import re

    if col and re.search(rf"\b{re.escape(col)}\b", text):
        return True
    return f"{name!r}" in text


def _fit_for(run: run_data.Run, extras: set[str]) -> tuple[FitFor, ...]:
    d = run.data
    out = []
    if run.blocked:
        shut = []
        for c in run_data.COMMAND_COLUMNS:
            u = d[c].to_numpy()
            if float(np.ptp(u)) < VALVE_VARY_V or float(u.max()) < VALVE_OPEN_V:
                shut.append(f"{c} (spans {u.min():.3g}..{u.max():.3g} V)")
        if shut:
            out.append(FitFor("fit-valve", False, f"blocked piston, but not every valve opened: {', '.join(shut)}"))
        else:
            top = min(float(d[c].max()) for c in run_data.COMMAND_COLUMNS)
            out.append(FitFor("fit-valve", True, f"blocked piston; each valve opened (every command varies and reaches "
                                                 f"{top:.3g} V or more, above {VALVE_OPEN_V:g} V)"))
        out.append(FitFor("fit-stage", False, "a blocked-piston run (no x_m): fit-stage needs the stage moving"))
    else:
        out.append(FitFor("fit-valve", False, "a free-piston run (x_m logged): fit-valve needs a blocked piston"))
        x = d["x_m"].to_numpy()
        t = d["time_s"].to_numpy()
        stroke = run.meta.stroke_m
        head = x[t <= t[0] + REST_S]
        head = head if len(head) >= 2 else x[:2]
        rest = float(np.ptp(head))
        move = float(np.ptp(x))
        if run.n_samples < STAGE_MIN_SAMPLES:
            out.append(FitFor("fit-stage", False, f"{run.n_samples} samples; fit-stage needs {STAGE_MIN_SAMPLES}"))
        elif rest > REST_FRACTION * stroke:
            out.append(FitFor("fit-stage", False, f"not at rest at the start: the position spans {rest * 1e3:.3g} mm "
                                                  f"over the first {REST_S * 1e3:g} ms (at most "
                                                  f"{REST_FRACTION * stroke * 1e3:.3g} mm)"))
        elif move < MOTION_FRACTION * stroke:
            out.append(FitFor("fit-stage", False, f"moves over {move * 1e3:.3g} mm only (needs "
                                                  f"{MOTION_FRACTION:.0%} of the {stroke * 1e3:g} mm stroke)"))
        else:
            out.append(FitFor("fit-stage", True, f"at rest over the first {REST_S * 1e3:g} ms, then moves over "
                                                 f"{move * 1e3:.3g} mm of the {stroke * 1e3:g} mm stroke"))
    if "x_ref_m" in extras and not run.blocked:
        out.append(FitFor("learn", True, "reference x_ref_m and position x_m (learn --from-log reads time_s, x_ref_m, "
                                         "x_m as CSV at the controller's step)"))
    else:
        missing = [c for c, ok in (("x_ref_m", "x_ref_m" in extras), ("x_m", not run.blocked)) if not ok]
        out.append(FitFor("learn", False, f"no {' and no '.join(missing)} (learn needs the scan reference and the "
                                          "position; map [channels].x_ref_m)"))
    return tuple(out)


def inspect_run(path: str | Path, sidecar: str | Path | None = None) -> Inspection:
    """Read a logged file and say what it holds and what it is fit for.

    Parameters
    ----------
    path : str or Path
        The logged file (CSV, ``.mat``, ``.tdms``, ``.mf4``/``.mdf``), its sidecar or its stem.
    sidecar : str or Path, optional
        The sidecar TOML (default: the one of the same stem).

    Returns
    -------
    Inspection
        With ``error`` set when the run cannot be used (the loader's one line).

    Raises
    ------
    InputError
        The file, its sidecar or its channel map cannot be read at all (nothing to report).
    """
    data_path, toml_path = run_data.run_paths(path)
    toml_path = toml_path if sidecar is None else Path(sidecar)
    table = readers.read_channels(data_path)
    if not toml_path.is_file():
        raise InputError(toml_path, None, "sidecar file not found (every run needs a .toml of the same stem)")
    raw = read_toml(toml_path)
    cmap, rest = channels.split_sidecar(raw, str(toml_path), run_data.CSV_COLUMNS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        meta = run_data.RunMeta.from_dict(rest, source=toml_path)

    error: str | None = None
    problem = ""  # the error's problem alone, for the verdict of the channel it names
    mapped: channels.Mapped | None = None
    columns: dict[str, str] = {}  # channel name → column
    units_of: dict[str, str | None] = {c.name: c.unit for c in table.channels}
    specs = cmap.specs if cmap is not None else {}
    for col in (*run_data.CSV_COLUMNS, *channels.EXTRA_COLUMNS):  # which channel each column names, read or not
        spec = specs.get(col)
        try:
            ch = table.find(spec.name if spec is not None else col)
        except KeyError:
            continue
        columns[ch.name] = col
        if spec is not None and spec.unit is not None:
            units_of[ch.name] = spec.unit
    try:
        mapped = channels.apply_map(table, cmap, meta.p_ambient_Pa, run_data.REQUIRED_COLUMNS,
                                    run_data.OPTIONAL_COLUMNS, str(toml_path))
        for col, mc in mapped.columns.items():
            columns[mc.channel.name] = col
            units_of[mc.channel.name] = mc.unit
    except InputError as exc:
        error, problem = str(exc), exc.problem
    if mapped is None and data_path.suffix.lower() == ".csv" and cmap is None:
        error = None  # a contract CSV: the loader names its broken cell by row and line

    run = None
    caught: list[str] = []
    if error is None:
        with warnings.catch_warnings(record=True) as rec:
            warnings.simplefilter("always")
            try:
                run = run_data.load_run(data_path, sidecar=toml_path)
            except InputError as exc:
                error, problem = str(exc), exc.problem
        caught = [str(w.message) for w in rec if issubclass(w.category, Warning)]

    # each channel's time base, for its rate, gaps and plot
    times: dict[str, np.ndarray] = {}
    mapped_time = mapped.columns.get("time_s") if mapped is not None else None
    clock_s = None  # the mapped time channel in seconds
    if mapped_time is not None:
        clock_s = mapped_time.channel.values * float(units.factor(mapped_time.unit, "time") or 1.0)
    for ch in table.channels:
        if ch.time_s is not None:
            times[ch.name] = ch.time_s
        elif clock_s is not None and len(clock_s) == len(ch.values):
            times[ch.name] = clock_s  # the time channel itself (its rate and gaps) and those it times
        elif ch.short.lower() in readers.TIME_NAMES:
            times[ch.name] = ch.values
        elif mapped is None and "time_s" in table.names() and ch.name != "time_s":
            times[ch.name] = table.find("time_s").values

    reports = []
    flagged: set[bytes] = set()  # time bases whose gaps a channel's verdict already names
    for ch in table.channels:
        col = columns.get(ch.name)
        t = times.get(ch.name)
        st = _stats(ch.values, t)
        verdict = "ok" if col else "not used"
        key = t.tobytes() if t is not None else b""
        new_gaps = bool(st["gaps"]) and key not in flagged
        if st["gaps"]:
            flagged.add(key)
        if error and _mentions(error, col, ch.name):
            verdict = "error: " + problem
        elif any(_mentions(w, col, ch.name) for w in caught):
            verdict = "warning: " + next(w for w in caught if _mentions(w, col, ch.name)).rsplit(": ", 1)[-1]
        elif col and st["nans"]:
            verdict = f"error: {st['nans']} NaN samples"
        elif col and new_gaps:
            verdict = f"warning: {st['gaps']} gaps in its time base (steps over {GAP_FACTOR:g} x the median)"
        elif col in (*run_data.PRESSURE_COLUMNS, "x_m") and \
                st["saturated"] >= max(SATURATION_SAMPLES, 0.01 * st["samples"]):
            verdict = f"warning: at its extreme for {st['saturated']} samples in a row (clipped sensor or end stop?)"
        reports.append(ChannelReport(ch.name, col, units_of.get(ch.name), verdict=verdict, **st))

    extras = set(mapped.extras) if mapped is not None else set()
    if run is not None:
        fit = _fit_for(run, extras)
    else:
        fit = tuple(FitFor(c, False, "the run cannot be used") for c in ("fit-valve", "fit-stage", "learn"))
    return Inspection(data_path, toml_path, table.format, tuple(reports),
                      tuple(run.conversions) if run is not None else (mapped.notes if mapped is not None else ()),
                      fit, error, tuple(caught), run.n_samples if run is not None else 0,
                      run.dt if run is not None else 0.0, table, times)
