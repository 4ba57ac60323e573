"""The results of :func:`pneuid.tuning.tuner.tune`: one stage's outcome and the tuned controller, and their report.

Both follow the result contract of docs/design.md §12 (``report``, ``to_frame``, ``to_dict``,
``save``, ``plot``).  A :class:`TuneResult` carries the plant and the fitted valve model it was
tuned with, so :meth:`TuneResult.controller` and :meth:`TuneResult.save` need no file path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pneuid.config import PlantConfig
from pneuid.control.cascade import CascadeSpec, LoopGains
from pneuid.errors import InputError
from pneuid.io import to_plain
from pneuid.tuning.model import DesignModel
from pneuid.tuning.spec import TuneSpec

__all__ = ["StageResult", "TuneResult", "UNSAVED_VALVE", "PM_TOL_DEG", "DB_TOL"]

PM_TOL_DEG = 0.5
"""A verified phase margin may fall this far below its target [deg] (the NLP meets it on its own crossover exactly)."""
DB_TOL = 0.2
"""A verified gain margin / sensitivity peak may miss its target by this much [dB] (grid between samples)."""
UNSAVED_VALVE = "<fitted valve model, not yet saved>"
"""``valve_model`` of a tuned controller whose fitted valve model the result carries but no file holds yet."""


@dataclass
class StageResult:
    """Outcome of one tuning stage ("pressure" or "position").

    Attributes
    ----------
    stage : str
    status : str
        "ok" (every target met and the sampled loop proven stable), "infeasible" (no start met
        every target; the result is the best compromise), or "kept" (position gains taken from
        another preset and only evaluated).
    targets : dict
        What was asked.
    reached : dict
        What the verification measured (margins with their crossover frequencies [Hz], bandwidths
        [Hz], stability verdict and evidence, per loop).
    unmet : list of str
        The targets that are not met, each with the shortfall.
    starts_tried, starts_feasible : int
    solver_status : str
        IPOPT's return status of the kept solution.
    wall_time_s : float
    history : list of dict
        One entry per start (status, objective, shortfall, exchange rounds).
    notes : list of str
    """

    stage: str
    status: str
    targets: dict[str, Any]
    reached: dict[str, Any]
    unmet: list[str] = field(default_factory=list)
    starts_tried: int = 0
    starts_feasible: int = 0
    solver_status: str = ""
    wall_time_s: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """TOML-ready summary (no wall time: the same command on the same input writes the same file)."""
        out = {"status": self.status, "solver_status": self.solver_status, "starts_tried": self.starts_tried,
               "starts_feasible": self.starts_feasible,
               "targets": self.targets, "unmet": list(self.unmet), "notes": list(self.notes)}
        out.update(self.reached)
        return _clean(out)

    # ------------------------------------------------------------------ the result contract (docs/design.md §12)
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: :meth:`as_dict` with the stage, the wall time and the per-start history."""
        return to_plain({"stage": self.stage, **self.as_dict(), "wall_time_s": self.wall_time_s,
                         "history": self.history})

    def to_frame(self) -> Any:
        """One row per start: ``start``, ``status``, the objective, ``violation``, ``exchange_rounds``."""
        import pandas as pd

        return pd.DataFrame([to_plain(h) for h in self.history])

    def report(self) -> str:
        """The stage's verdict, starts, IPOPT status, the targets missed and the notes."""
        lines = [f"{self.stage}: {self.status}; starts {self.starts_feasible}/{self.starts_tried} feasible; "
                 f"IPOPT {self.solver_status or '-'}; {self.wall_time_s:.1f} s"]
        lines += [f"  not met: {u}" for u in self.unmet]
        lines += [f"  note: {u}" for u in self.notes]
        return "\n".join(lines)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_dict` as JSON, atomically (a stage reads no file; its folder is checked first)."""
        from pneuid.io import check_outputs, write_json

        check_outputs([], [path])
        return write_json(path, self.to_dict())

    def plot(self, out_dir: str | Path) -> dict[str, Path]:
        """``<stage>_starts.png``: each start's objective and shortfall (blue: verified feasible, red: not)."""
        plt = _pyplot()
        fig, (ax_o, ax_v) = plt.subplots(2, 1, figsize=(7.0, 5.0), sharex=True)
        key = _objective_key(self.history)
        ks = [h["start"] for h in self.history]
        ok = [h.get("status") != "failed" and h.get("violation", 1.0) == 0.0 for h in self.history]
        obj = [float(h.get(key, np.nan)) if key else np.nan for h in self.history]
        vio = [float(h.get("violation", np.nan)) for h in self.history]
        colors = ["tab:blue" if o else "tab:red" for o in ok]
        ax_o.bar(ks, obj, color=colors)
        ax_o.set_ylabel(key or "objective")
        ax_o.set_title(f"{self.stage} stage: {self.status} ({self.starts_feasible}/{self.starts_tried} starts feasible)")
        ax_v.bar(ks, vio, color=colors)
        ax_v.set_ylabel("normalised shortfall")
        ax_v.set_xlabel("start")
        return {"starts": _save_png(fig, Path(out_dir) / f"{self.stage}_starts.png")}


def _clean(v: Any) -> Any:
    """TOML-friendly (the ``[achieved]`` table): drop None and nan entries, keep inf, numpy → Python."""
    return to_plain(v, drop_none=True, nonfinite="drop")


@dataclass
class TuneResult:
    """What :func:`tune` produced.

    Attributes
    ----------
    spec : CascadeSpec
        The controller, with ``achieved`` holding targets and reached values per loop.
    tune_spec : TuneSpec
        The tuning spec it was asked for.
    model : DesignModel
        The linear design model used.
    pressure, position : StageResult
    wall_time_s : float
    plant : PlantConfig or None
        The plant configuration it was tuned for (None when :func:`tune` was given a design model).
    valve : ValveModel or None
        The fitted valve model it was tuned with, carried so that :meth:`controller` and
        :meth:`save` need no file path; None for the plant's own valve law (or a bare timing).
    """

    spec: CascadeSpec
    tune_spec: TuneSpec
    model: DesignModel
    pressure: StageResult
    position: StageResult
    wall_time_s: float
    plant: Any = None
    valve: Any = None

    @property
    def feasible(self) -> bool:
        """Every target of both stages met and both proven stable."""
        return self.pressure.status == "ok" and self.position.status in ("ok", "kept") and bool(
            self.position.reached.get("stable", False))

    @property
    def status(self) -> str:
        """"ok" or "infeasible"."""
        return "ok" if self.feasible else "infeasible"

    def to_frame(self) -> Any:
        """One row per (loop, quantity): target, reached, met."""
        import pandas as pd

        return pd.DataFrame(_rows(self), columns=["loop", "quantity", "target", "reached", "unit", "met"])

    def report(self) -> str:
        """Targets against what was reached, as text."""
        lines = [f"tune {self.tune_spec.name} (preset {self.tune_spec.preset}, {self.spec.structure} structure): "
                 f"{self.status.upper()}  [{self.wall_time_s:.1f} s]"]
        p = self.spec.predictor
        if p[0].type == "msp":
            lines.append(f"  predictor: MSP  K = {p[0].K:.3f} / {p[1].K:.3f}, eps = {p[0].eps_rad_s:.3f} / "
                         f"{p[1].eps_rad_s:.3f} rad/s, tau_n = {p[0].tau_n_s * 1e3:.1f} ms")
        elif p[0].type == "smith":
            lines.append(f"  predictor: Smith, tau_n = {p[0].tau_n_s * 1e3:.1f} ms")
        for i, g in enumerate(self.spec.pressure, 1):
            lines.append(f"  C_P{i}: {_gains_text(g, '1/s', '1/s^2')}")
        lines.append(f"  C_x : {_gains_text(self.spec.position, 'N/m', 'N/(m s)')}")
        lines.append(f"  {'loop':<10} {'quantity':<28} {'target':>10} {'reached':>10}  unit   ok")
        for loop, q, t, r, unit, met in _rows(self):
            ts = "" if t is None else (f"{t:10.2f}" if isinstance(t, float) else f"{t!s:>10}")
            rs = "" if r is None else (f"{r:10.2f}" if isinstance(r, float) else f"{r!s:>10}")
            flag = "" if met is None else ("yes" if met else "NO")
            lines.append(f"  {loop:<10} {q:<28} {ts:>10} {rs:>10}  {unit:<5}  {flag}")
        for st in (self.pressure, self.position):
            lines.append(f"  {st.stage}: {st.status}; starts {st.starts_feasible}/{st.starts_tried} feasible; "
                         f"IPOPT {st.solver_status or '-'}; {st.wall_time_s:.1f} s")
            for u in st.unmet:
                lines.append(f"    not met: {u}")
            for u in st.notes:
                lines.append(f"    note: {u}")
        return "\n".join(lines)

    # ------------------------------------------------------------------ the result contract (docs/design.md §12)
    def with_inputs(self, plant: Any, valve: Any) -> TuneResult:
        """This result carrying the plant configuration and the fitted valve model it was tuned with.

        :func:`~pneuid.tuning.tuner.tune` calls it.  A :class:`~pneuid.identify.valve_model.ValveModel`
        is kept (any other valve timing is not a model a controller can invert); when no file was named
        for it the controller's ``valve_model`` becomes :data:`UNSAVED_VALVE`, so that a controller
        built from ``spec`` alone fails loudly instead of falling back to the plant's valve law.
        """
        from pneuid.config import PlantConfig
        from pneuid.identify.valve_model import ValveModel

        vm = valve if isinstance(valve, ValveModel) else None
        spec = self.spec
        if vm is not None and spec.valve_model == "plant":
            spec = replace(spec, valve_model=UNSAVED_VALVE)
        return replace(self, spec=spec, plant=plant if isinstance(plant, PlantConfig) else None, valve=vm)

    def controller(self, plant: PlantConfig | None = None) -> Any:
        """The tuned :class:`~pneuid.control.cascade.CascadeController`, ready for ``simulate`` / ``run_scan``.

        Parameters
        ----------
        plant : PlantConfig, optional
            Default: the plant the result was tuned for.  Needed for the plant's own valve law and
            to check the sample time.

        Returns
        -------
        CascadeController
            With the carried fitted valve model's NL⁻¹, else the valve model the controller names
            (``"plant"``: the plant's law).

        Raises
        ------
        InputError
            No plant is known, or the sample times differ.
        """
        from pneuid.control.cascade import CascadeController, as_valve_inverse, controller_for

        cfg = plant if plant is not None else self.plant
        if self.valve is not None:
            if cfg is not None and abs(self.spec.ts_s - cfg.timing.ts_s) > 1e-12:
                raise InputError(self.spec.name, "controller.ts_s",
                                 f"{self.spec.ts_s} s differs from the plant's sample time {cfg.timing.ts_s} s")
            return CascadeController(self.spec, as_valve_inverse(self.valve))
        if cfg is None:
            raise InputError(self.spec.name, "plant", "the result carries no plant configuration (it was tuned "
                                                      "on a design model): pass plant=")
        return controller_for(self.spec, cfg)

    def save(self, path: str | Path) -> Path:
        """Write the controller file (TOML, atomically), as ``pneuid tune`` does.

        A carried fitted valve model that no file holds yet is written beside it as
        ``<stem>.valve.json`` (JSON, atomically) and the controller names it by that relative name.
        Neither file may be an input (the valve model file the controller names).

        Returns
        -------
        Path
            The controller file.
        """
        from pneuid.io import check_outputs, valve_model_file

        path = Path(path)
        spec = self.spec
        valve_out = None
        if self.valve is not None and spec.valve_model == UNSAVED_VALVE:
            valve_out = path.with_name(f"{path.stem}.valve.json")
            spec = replace(spec, valve_model=valve_out.name)
        check_outputs([valve_model_file(self.spec.valve_model, path) if valve_out is None else None],
                      [path] + ([valve_out] if valve_out is not None else []))
        if valve_out is not None:
            self.valve.save(valve_out)
        return spec.save(path)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: status, the controller file's tables, both stages and what the valve model is."""
        return to_plain({
            "format": "pneuid.tune", "name": self.tune_spec.name, "preset": self.tune_spec.preset,
            "status": self.status, "feasible": self.feasible, "structure": self.spec.structure,
            "wall_time_s": self.wall_time_s,
            "valve": "plant" if self.valve is None else "fitted model (carried)",
            "controller": self.spec.to_dict(),
            "pressure": self.pressure.to_dict(), "position": self.position.to_dict(),
        })

    def loop_responses(self, f_hz: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """The sampled design loops' frequency responses (docs/design.md §9.2) at ``f_hz``.

        Parameters
        ----------
        f_hz : array, optional
            Frequencies [Hz]; default 400 log-spaced from 0.1 Hz to just below the Nyquist frequency.

        Returns
        -------
        dict
            ``f_hz`` and the complex responses ``pressure1``, ``pressure2`` (L_i = C_i (G_i + M_i)),
            ``pressure_loop`` (f̂/f_ref), ``position_open_loop`` (L_x) and ``position_closed_loop``
            (L_x/(1 + L_x)).
        """
        from pneuid.tuning.sampled import sampled_loops

        ts = self.model.ts_s
        f = np.geomspace(0.1, 0.995 * 0.5 / ts, 400) if f_hz is None else np.asarray(f_hz, dtype=float)
        z = np.exp(1j * 2.0 * math.pi * f * ts)
        sl = sampled_loops(self.model, self.spec.pressure, self.spec.predictor)
        Lx = self.spec.position.block().discrete(ts)(z) * sl.position_plant(z)
        return {"f_hz": f, "pressure1": sl.loop_gain(0, z), "pressure2": sl.loop_gain(1, z),
                "pressure_loop": sl.force(z), "position_open_loop": Lx, "position_closed_loop": Lx / (1.0 + Lx)}

    def to_frd(self, name: str = "position_open_loop", f_hz: np.ndarray | None = None) -> Any:
        """A design loop's response (see :meth:`loop_responses`) as a discrete ``control.FrequencyResponseData``."""
        import control

        r = self.loop_responses(f_hz)
        if name not in r or name == "f_hz":
            raise InputError("tune result", "name", f"no design loop {name!r} (one of "
                                                    f"{', '.join(k for k in r if k != 'f_hz')})")
        return control.FrequencyResponseData(r[name], 2.0 * math.pi * r["f_hz"], dt=self.model.ts_s, name=name)

    def plot(self, out_dir: str | Path) -> dict[str, Path]:
        """``tune_loops.png``: Bode plot of the sampled design loops L_1, L_2 and L_x with their margins."""
        plt = _pyplot()
        r = self.loop_responses()
        f = r["f_hz"]
        fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 6.0), sharex=True)
        for key, label in (("pressure1", "L_1"), ("pressure2", "L_2"), ("position_open_loop", "L_x")):
            H = r[key]
            ax_m.semilogx(f, 20.0 * np.log10(np.abs(H)), label=label)
            ph = np.degrees(np.unwrap(np.angle(H)))
            ax_p.semilogx(f, ph - 360.0 * np.ceil(ph[0] / 360.0), label=label)  # first value in (−360°, 0°]
        ax_m.axhline(0.0, color="0.5", lw=0.8, ls=":")
        ax_p.axhline(-180.0, color="0.5", lw=0.8, ls=":")
        ax_m.set_ylabel("magnitude [dB]")
        ax_p.set_ylabel("phase [deg]")
        ax_p.set_xlabel("frequency [Hz]")
        ax_m.set_title(f"tune {self.tune_spec.name}: sampled design loops ({self.status})")
        ax_m.legend(loc="best", fontsize=8)
        for a in (ax_m, ax_p):
            a.grid(True, which="both", alpha=0.3)
        return {"loops": _save_png(fig, Path(out_dir) / "tune_loops.png")}


def _gains_text(g: LoopGains, up: str, ui: str) -> str:
    s = f"kp = {g.kp:.5g} {up}, ki = {g.ki:.5g} {ui}"
    if g.lead_f_hz:
        s += f", lead {g.lead_phase_deg:.1f} deg at {g.lead_f_hz:.2f} Hz"
    for f, d, z in g.notches:
        s += f", notch {d:.1f} dB at {f:.2f} Hz (zeta {z:.3f})"
    return s


def _rows(res: TuneResult) -> list[tuple[str, str, Any, Any, str, bool | None]]:
    rows: list[tuple[str, str, Any, Any, str, bool | None]] = []
    pt = res.pressure.targets
    pr = res.pressure.reached
    for i in (1, 2):
        r = pr.get(f"pressure{i}", {})
        rows.append((f"pressure{i}", "phase margin", pt.get("phase_margin_deg"), r.get("phase_margin_deg"), "deg",
                     _ge(r.get("phase_margin_deg"), pt.get("phase_margin_deg"), PM_TOL_DEG)))
        rows.append((f"pressure{i}", "  at gain crossover", None, r.get("gain_crossover_hz"), "Hz", None))
        rows.append((f"pressure{i}", "gain margin", pt.get("gain_margin_db"), r.get("gain_margin_db"), "dB",
                     _ge(r.get("gain_margin_db"), pt.get("gain_margin_db"), DB_TOL)))
        rows.append((f"pressure{i}", "  at phase crossover", None, r.get("phase_crossover_hz"), "Hz", None))
        ms = pt.get("max_sensitivity_db")
        rows.append((f"pressure{i}", "max sensitivity", ms, r.get("max_sensitivity_db"), "dB",
                     None if ms is None else (r.get("max_sensitivity_db", math.inf) <= ms + DB_TOL)))
        rows.append((f"pressure{i}", "stable (sampled loop)", None, r.get("stable"), "", r.get("stable")))
    rows.append(("f/f_ref", "-90 deg bandwidth (max)", None, pr.get("bandwidth_90_hz"), "Hz", None))
    rows.append(("f/f_ref", "-3 dB bandwidth", None, pr.get("bandwidth_3db_hz"), "Hz", None))
    rows.append(("f/f_ref", "peak gain", None, pr.get("peak_db"), "dB", None))
    xt = res.position.targets
    xr = res.position.reached
    rows.append(("position", "gain margin", xt.get("gain_margin_db"), xr.get("gain_margin_db"), "dB",
                 _ge(xr.get("gain_margin_db"), xt.get("gain_margin_db"), DB_TOL)))
    rows.append(("position", "  at phase crossover", None, xr.get("phase_crossover_hz"), "Hz", None))
    rows.append(("position", "phase margin", xt.get("phase_margin_deg"), xr.get("phase_margin_deg"), "deg",
                 _ge(xr.get("phase_margin_deg"), xt.get("phase_margin_deg"), PM_TOL_DEG)))
    rows.append(("position", "  at gain crossover", None, xr.get("gain_crossover_hz"), "Hz", None))
    ms = xt.get("max_sensitivity_db")
    rows.append(("position", "max sensitivity", ms, xr.get("max_sensitivity_db"), "dB",
                 None if ms is None else (xr.get("max_sensitivity_db", math.inf) <= ms + DB_TOL)))
    rows.append(("position", "-3 dB bandwidth (max)", None, xr.get("bandwidth_3db_hz"), "Hz", None))
    rows.append(("position", "stable (sampled cascade)", None, xr.get("stable"), "", xr.get("stable")))
    for stage, reached, targets in (("pressure", pr, pt), ("position", xr, xt)):
        rows += _robust_rows(stage, reached.get("robust"), targets)
    return rows


def _robust_rows(stage: str, rob: Any, targets: dict[str, Any]) -> list[tuple[str, str, Any, Any, str, bool | None]]:
    """The worst corner of a robust design (docs/design.md §9.7), one row per margin, named by its corner."""
    if not isinstance(rob, dict):
        return []
    name = "worst"
    out: list[tuple[str, str, Any, Any, str, bool | None]] = []
    for key, what, unit, tol in (("phase_margin_deg", "phase margin", "deg", PM_TOL_DEG),
                                 ("gain_margin_db", "gain margin", "dB", DB_TOL)):
        x = rob.get(f"worst_{key}")
        out.append((name, f"{stage} {what} [{rob.get(f'worst_{key}_corner')}]", targets.get(key), x, unit,
                    _ge(x, targets.get(key), tol)))
    ms = targets.get("max_sensitivity_db")
    x = rob.get("worst_max_sensitivity_db")
    out.append((name, f"{stage} max sensitivity [{rob.get('worst_max_sensitivity_db_corner')}]", ms, x, "dB",
                None if ms is None or x is None else bool(x <= ms + DB_TOL)))
    bw = "bandwidth_90_hz" if stage == "pressure" else "bandwidth_3db_hz"
    out.append((name, f"{stage} bandwidth [{rob.get(f'worst_{bw}_corner')}]", None, rob.get(f"worst_{bw}"), "Hz", None))
    stable = rob.get("all_stable")
    out.append((name, f"{stage} stable on every corner", None, stable, "", None if stable is None else bool(stable)))
    return out


def _ge(reached: Any, target: Any, tol: float) -> bool | None:
    if target is None:
        return None
    if reached is None or (isinstance(reached, float) and math.isnan(reached)):
        return False
    return bool(reached >= target - tol)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_png(fig: Any, path: Path) -> Path:
    from pneuid.report.plots import save_figure

    return save_figure(fig, path)


def _objective_key(history: list[dict[str, Any]]) -> str | None:
    for h in history:
        for k in h:
            if k not in ("start", "status", "violation", "exchange_rounds"):
                return k
    return None
