"""Iterative learning control (ILC) of a feedforward force table for a repeated scan.

Trial k runs the scan with the table f_k added to the force reference f_ref, measures the
position error e_k = x_ref − x_m and updates

    f_{k+1} = Q (f_k + L e_k),

with, per frequency ω of the trial's (zero-padded) discrete Fourier transform,

- L(ω) = α / (P·S)(ω): the inverse of the process sensitivity of the design model, from a force
  added to f_ref to the position, P·S = P_x/(1 + C_x P_x), P_x = T_f/(M s² + c s), T_f the force
  loop f̂/f_ref of the two pressure loops (each with its valve delay τ, lag T, sensor lag, C_fb^P
  and dead-time compensator); P·S carries e^{−jωτ}, so L carries e^{+jωτ}: the delay is a
  preview, possible because the whole previous trial is known;
- Q(ω) = 1/(1 + (ω/ω_Q)^{2n}): a zero-phase low-pass (the magnitude of an n-th order Butterworth
  applied forwards and backwards), which keeps the learning off the frequencies where the model
  is not trusted and off the noise.

Monotone convergence of the trial-to-trial error in the ℓ2 sense needs |Q(1 − L·P·S)| < 1 at every
frequency, with P·S the true process. :func:`convergence` evaluates it on the design model and on
perturbed versions of it; :func:`learn` refuses to start when it fails on the design model.

The first table runs twice; the two errors differ by noise only, which gives the noise floor, and
the verdict is judged against it (docs/design.md §10.3): ``converged`` when the error stays within
the floor's band (or stops falling above it, or the update no longer changes the table),
``diverging`` only when it grows beyond the band; either way the best table is kept.
:class:`Session` takes the decisions one trial at a time, so that trials on the simulator
(:func:`learn`) and trials logged on a rig (:func:`learn_from_log_state`, a state folder kept
between calls) are judged alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.control.cascade import LEARNED_COLUMN, CascadeSpec, LearnedFeedforward
from pneuid.errors import InputError

__all__ = [
    "DesignModel",
    "LearnOptions",
    "LearnResult",
    "convergence",
    "design_model",
    "ilc_update",
    "Session",
    "align_log",
    "learn",
    "learn_from_log",
    "learn_from_log_state",
    "log_table_sha",
    "read_state",
    "read_log",
    "update_from_log",
]


@dataclass(frozen=True)
class DesignModel:
    """Linear design model of the cascade for ILC: the process sensitivity P·S(ω).

    Parameters
    ----------
    spec : CascadeSpec
        The controller (its discrete C_fb and compensators are evaluated at z = e^{jωT_s}).
    ts_s : float
        Sample time T_s [s].
    delay_s : float
        Valve transport delay τ [s]; the command's zero-order hold adds T_s/2.
    lag_s : float
        Valve lag T [s].
    sensor_lag_s : float
        Pressure-sensor lag [s].
    mass_kg : float
        Moving mass M [kg].
    viscous_N_s_m : float
        Viscous friction c [N·s/m].
    valve_gain : float
        Ratio of the delivered to the commanded pressure rate [-] (1: NL⁻¹ exact).
    """

    spec: CascadeSpec
    ts_s: float
    delay_s: float
    lag_s: float
    sensor_lag_s: float
    mass_kg: float
    viscous_N_s_m: float
    valve_gain: float = 1.0

    def force_loop(self, omega: np.ndarray) -> np.ndarray:
        """T_f(ω) = f̂/f_ref of the two pressure loops [-]."""
        w = np.asarray(omega, dtype=float)
        s, z = 1j * w, np.exp(1j * w * self.ts_s)
        g = self.valve_gain * np.exp(-s * (self.delay_s + self.ts_s / 2)) / (s * (1 + self.lag_s * s))
        h = 1.0 / (1 + self.sensor_lag_s * s)
        tp = []
        for gains, pred in zip(self.spec.pressure, self.spec.predictor):
            c = gains.block().discrete(self.ts_s).frequency_response(w)
            comp = pred.compensator().discrete(self.ts_s)
            if comp.n_states:
                taps = sum(gj * z ** (-n) for n, gj in comp.taps)
                wc = comp.filter.frequency_response(w) * taps
            else:
                wc = 0.0
            # u = C (P_ref − H G u − W u): the learned force reaches the loop through P_ref only, so
            # the compensator (driven by Ṗ_fb, or by Ṗ_cmd whose feedforward part does not depend on
            # the table) sees the feedback command.
            tp.append(g * c / (1 + c * (h * g + wc)))
        return 0.5 * (tp[0] + tp[1])

    def process_sensitivity(self, omega: np.ndarray) -> np.ndarray:
        """P·S(ω): position [m] per force added to f_ref [N]."""
        w = np.asarray(omega, dtype=float)
        s = 1j * w
        px = self.force_loop(w) / (self.mass_kg * s * s + self.viscous_N_s_m * s)
        cx = self.spec.position.block().discrete(self.ts_s).frequency_response(w)
        return px / (1 + cx * px)

    def perturbed(self, delay_s: float = 0.0, mass_factor: float = 1.0, valve_gain: float = 1.0) -> DesignModel:
        """The model with the delay lengthened, the mass scaled and the valve gain scaled."""
        return replace(self, delay_s=self.delay_s + delay_s, mass_kg=self.mass_kg * mass_factor,
                       valve_gain=self.valve_gain * valve_gain)


def design_model(spec: CascadeSpec, plant: PlantConfig, valve_model: Any | None = None) -> DesignModel:
    """The design model of ``spec``: delay and lag from the fitted valve model (else the plant),
    M and c from the controller's model feedforward (else the plant)."""
    if valve_model is not None:
        delay, lag = float(valve_model.transport_delay_s), float(valve_model.lag_s)
    else:
        delay, lag = plant.timing.valve_delay_s, float(np.mean([v.lag_s for v in plant.valves]))
    ff = spec.model_feedforward
    mass = ff.mass_kg if ff is not None and "inertia" in ff.terms else plant.geometry.mass_kg
    visc = ff.viscous_N_s_m if ff is not None and "viscous" in ff.terms else plant.structure.viscous_N_s_m
    return DesignModel(spec, plant.timing.ts_s, delay, lag, plant.sensors.pressure_lag_s, mass, visc)


@dataclass(frozen=True)
class LearnOptions:
    """Settings of the learning law.

    Parameters
    ----------
    gain : float
        Learning gain α ∈ (0, 1] of L = α/(P·S) [-].
    q_cutoff_hz : float
        Corner frequency f_Q = ω_Q/(2π) of the zero-phase low-pass Q [Hz].
    q_order : int
        Order n of Q.
    iterations : int
        Largest number of trials.
    tol : float
        Converged when the rms change of the table is below ``tol`` times its rms [-].
    growth : float
        Diverging when the rms error of a trial above the noise floor's band exceeds ``growth`` times
        the previous one twice in a row, or ``growth``² times the best so far once [-]; a trial
        within the band never counts as a rise (docs/design.md §10.3).
    plateau : float
        Converged when the rms error of a trial above the band is within ``plateau`` (relative) of
        the previous one (the error has reached what the model allows) [-].
    band : float
        Half-width β of the noise floor's band, relative to the floor F: a trial whose rms error is
        at most (1 + β)·F is at the floor [-].
    settle : int
        Converged when this many trials in a row are at the floor.
    seed : int
        Seed of the first trial's sensor noise (trial k uses seed + k).
    """

    gain: float = 0.5
    q_cutoff_hz: float = 15.0
    q_order: int = 2
    iterations: int = 10
    tol: float = 0.01
    growth: float = 1.1
    plateau: float = 0.05
    band: float = 0.5
    settle: int = 2
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"gain must lie in (0, 1], got {self.gain!r}")
        if not self.q_cutoff_hz > 0:
            raise ValueError("q_cutoff_hz must be positive")
        if self.q_order < 1 or self.iterations < 1 or self.settle < 1:
            raise ValueError("q_order, iterations and settle must be at least 1")
        if not self.band >= 0.0:
            raise ValueError(f"band must be non-negative, got {self.band!r}")


def _grid(n: int, ts: float) -> tuple[int, np.ndarray]:
    # At least twice the trial, so the circular convolution of the FFT does not wrap the
    # non-causal (previewing) part of L onto the trial's start.
    nfft = 1 << int(math.ceil(math.log2(max(2 * n, 2))))
    return nfft, 2 * np.pi * np.fft.rfftfreq(nfft, ts)


def _q(omega: np.ndarray, opts: LearnOptions) -> np.ndarray:
    return 1.0 / (1.0 + (omega / (2 * np.pi * opts.q_cutoff_hz)) ** (2 * opts.q_order))


def _l(model: DesignModel, omega: np.ndarray, opts: LearnOptions) -> np.ndarray:
    out = np.zeros(omega.shape, dtype=complex)
    pos = omega > 0  # P·S vanishes at DC (integral position control): nothing to learn there
    out[pos] = opts.gain / model.process_sensitivity(omega[pos])
    return out


def ilc_update(f: np.ndarray, e: np.ndarray, model: DesignModel, opts: LearnOptions) -> np.ndarray:
    """One update f_{k+1} = Q(f_k + L e_k) of the table.

    Parameters
    ----------
    f : ndarray
        Table f_k [N], one value per sample.
    e : ndarray
        Position error e_k = x_ref − x_m [m] of the trial, same length.
    model : DesignModel
    opts : LearnOptions

    Returns
    -------
    ndarray
        f_{k+1} [N].
    """
    f = np.asarray(f, dtype=float)
    e = np.asarray(e, dtype=float)
    if f.shape != e.shape or f.ndim != 1:
        raise ValueError(f"table and error must be equal-length vectors, got {f.shape} and {e.shape}")
    nfft, omega = _grid(len(f), model.ts_s)
    F = np.fft.rfft(f, nfft)
    E = np.fft.rfft(e, nfft)
    out = np.fft.irfft(_q(omega, opts) * (F + _l(model, omega, opts) * E), nfft)
    return out[: len(f)]


@dataclass(frozen=True)
class Convergence:
    """|Q(1 − L·P·S)| over frequency on the design model and perturbed models."""

    freq_hz: np.ndarray
    curves: dict[str, np.ndarray]

    def peak(self, name: str = "design") -> float:
        return float(np.max(self.curves[name]))

    def to_dict(self) -> dict[str, Any]:
        return {name: {"max": float(np.max(c)), "at_hz": float(self.freq_hz[int(np.argmax(c))])}
                for name, c in self.curves.items()}


PERTURBATIONS = {"delay +2 ms": {"delay_s": 0.002}, "mass +30 %": {"mass_factor": 1.3},
                 "valve gain -20 %": {"valve_gain": 0.8}}
"""Plants beside the design one on which the convergence condition is also shown."""


def convergence(model: DesignModel, opts: LearnOptions, n_freq: int = 600) -> Convergence:
    """|Q(1 − L·P·S)| with L from ``model``, on ``model`` and on :data:`PERTURBATIONS` of it."""
    f = np.geomspace(0.05, 0.5 / model.ts_s * 0.999, n_freq)
    w = 2 * np.pi * f
    q, lw = _q(w, opts), _l(model, w, opts)
    curves = {"design": np.abs(q * (1 - lw * model.process_sensitivity(w)))}
    for name, kw in PERTURBATIONS.items():
        curves[name] = np.abs(q * (1 - lw * model.perturbed(**kw).process_sensitivity(w)))
    return Convergence(f, curves)


def _errors(x_ref: np.ndarray, x_m: np.ndarray) -> tuple[np.ndarray, float, float]:
    e = np.asarray(x_ref, dtype=float) - np.asarray(x_m, dtype=float)
    return e, float(np.max(np.abs(e))), float(np.sqrt(np.mean(e * e)))


def update_from_log(run: pd.DataFrame, f: np.ndarray, model: DesignModel, opts: LearnOptions,
                    source: str = "log") -> np.ndarray:
    """The update of a logged trial: ``run`` has ``x_ref_m`` and ``x_m`` per sample, ``f`` the table it ran with."""
    for col in ("x_ref_m", "x_m"):
        if col not in run.columns:
            raise InputError(source, col, "missing column (a logged scan needs the reference and the encoder)")
    x_ref = pd.to_numeric(run["x_ref_m"], errors="coerce").to_numpy(dtype=float)
    x_m = pd.to_numeric(run["x_m"], errors="coerce").to_numpy(dtype=float)
    for col, v in (("x_ref_m", x_ref), ("x_m", x_m)):
        if not np.all(np.isfinite(v)):
            raise InputError(source, f"{col} row {int(np.argmax(~np.isfinite(v))) + 2}", "must be a finite number")
    f = np.asarray(f, dtype=float)
    n = len(x_ref)
    fk = np.zeros(n)
    fk[: min(n, len(f))] = f[:n]
    e, _, _ = _errors(x_ref, x_m)
    return ilc_update(fk, e, model, opts)


@dataclass
class LearnResult:
    """What :func:`learn` did: per trial the errors, the tables and the verdict.

    Attributes
    ----------
    iterations : list of dict
        Per trial (one per table, so ``len - 1`` updates): ``iteration``, ``max_position_error_m``,
        ``rms_position_error_m`` [m], ``at_floor``, ...; trial 0's also the errors of its repeat
        (``repeat_max_position_error_m``, ``repeat_rms_position_error_m``).
    table : numpy.ndarray
        The learned feedforward force f [N] per sample of the kept trial.
    status : str
        ``"converged"`` or why the learning stopped.
    convergence : Convergence
        |Q(1 − L·P·S)| on the design model and perturbed ones.
    first_error, last_error : numpy.ndarray
        x_ref − x_m [m] of the first and the last trial.
    time_s : numpy.ndarray
        Sample times [s].
    options : LearnOptions
    meta : dict
    """

    iterations: list[dict[str, Any]]
    table: np.ndarray
    status: str
    convergence: Convergence
    first_error: np.ndarray
    last_error: np.ndarray
    time_s: np.ndarray
    options: LearnOptions
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status == "converged"

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: status, per-trial errors, the options and the convergence condition (``learn.json``)."""
        from pneuid.io import to_plain

        return to_plain({"status": self.status, "converged": self.converged, "iterations": self.iterations,
                         "options": {k: getattr(self.options, k) for k in self.options.__dataclass_fields__},
                         "convergence_condition": self.convergence.to_dict(), **self.meta})

    def to_frame(self) -> pd.DataFrame:
        """One row per trial (the columns of ``iterations``)."""
        return pd.DataFrame(self.to_dict()["iterations"])

    def feedforward_frame(self) -> pd.DataFrame:
        """The learned table: ``time_s`` and :data:`LEARNED_COLUMN` [N] (``feedforward.csv``)."""
        table = np.asarray(self.table, dtype=float)
        return pd.DataFrame({"time_s": self.time_s[: len(table)], LEARNED_COLUMN: table})

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``learn.json`` (:meth:`to_dict`) and ``feedforward.csv`` (:meth:`feedforward_frame`), atomically.

        The learned controller file needs the controller it was learned on: :func:`write_outputs`.

        Returns
        -------
        dict
            ``{"json": path, "csv": path}``.
        """
        from pneuid.io import check_outputs, write_json, write_with

        out = Path(out_dir)
        paths = {"json": out / "learn.json", "csv": out / "feedforward.csv"}
        src = self.meta.get("controller")
        check_outputs([src] if isinstance(src, (str, Path)) else [], paths.values())
        write_with(paths["csv"], lambda fh: self.feedforward_frame().to_csv(fh, index=False, float_format="%.17g"))
        write_json(paths["json"], self.to_dict())
        return paths

    def plot(self, out_dir: str | Path) -> dict[str, Path]:
        """``learn.png``: the errors per trial, the first and last error, and the convergence condition."""
        path = Path(out_dir) / "learn.png"
        _plot(self, path)
        return {"learn": path}

    def to_timeresp(self) -> Any:
        """The first and the last trial's position error x_ref − x_m [m] as a ``control.TimeResponseData``."""
        import control

        n = min(len(self.first_error), len(self.last_error), len(self.time_s))
        return control.TimeResponseData(self.time_s[:n], np.vstack([self.first_error[:n], self.last_error[:n]]),
                                        output_labels=["first_error_m", "last_error_m"], title="ILC errors", issiso=False)

    def report(self) -> str:
        """Per trial the maximum and RMS error [µm], the convergence condition and the status."""
        lines = ["trial   max error [µm]   rms error [µm]"]
        for it in self.iterations:
            lines.append(f"{it['iteration']:5d}   {it['max_position_error_m'] * 1e6:14.1f}   "
                         f"{it['rms_position_error_m'] * 1e6:14.1f}" + ("   (at the floor)" if it.get("at_floor") else ""))
            if "repeat_rms_position_error_m" in it:
                lines.append(f"{it['iteration']:4d}'   {it['repeat_max_position_error_m'] * 1e6:14.1f}   "
                             f"{it['repeat_rms_position_error_m'] * 1e6:14.1f}   (the same table again)")
        floor = self.meta.get("floor")
        if floor:
            lines.append(f"noise floor (trial 0 run twice): sigma {floor['sigma_m'] * 1e6:.2f} µm rms, floor "
                         f"{floor['floor_rms_m'] * 1e6:.2f} µm rms, band up to {floor['band_rms_m'] * 1e6:.2f} µm rms")
        best = self.meta.get("best_trial")
        if best and self.status not in ("learning", "updated from log"):
            lines.append(f"kept the table of trial {best['iteration']} (max {best['max_position_error_m'] * 1e6:.1f} µm, "
                         f"rms {best['rms_position_error_m'] * 1e6:.1f} µm)")
        lines.append(f"|Q(1 - L·P·S)| max on the design model: {self.convergence.peak():.3f}")
        lines.append(f"status: {self.status}")
        return "\n".join(lines)


def learn(spec: CascadeSpec, plant: PlantConfig, run_trial: Callable[[CascadeSpec, int], pd.DataFrame],
          model: DesignModel, opts: LearnOptions | None = None, table_file: str = "feedforward.csv",
          progress: Callable[[str], None] | None = None) -> LearnResult:
    """Learn the feedforward table over repeated trials.

    Parameters
    ----------
    spec : CascadeSpec
        The controller; a table it already has is the first f_0 (else zero).
    plant : PlantConfig
        Gives T_s.
    run_trial : callable(spec, seed) -> DataFrame
        Runs one trial with the controller ``spec`` (which carries the table) and returns the
        frame with ``time_s``, ``x_ref_m`` and ``x_m``.
    model : DesignModel
        Where L comes from.
    opts : LearnOptions, optional
    table_file : str
        The name the learned controller gives its table.
    progress : callable(str), optional
        Called with one line per trial.

    Returns
    -------
    LearnResult

    Raises
    ------
    InputError
        When |Q(1 − L·P·S)| ≥ 1 somewhere on the design model (the law would not converge).
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.instance(spec, CascadeSpec, "spec", "a CascadeSpec"), checks.instance(plant, PlantConfig, "plant")
    opts = opts or LearnOptions()
    conv = _checked_convergence(model, opts)
    session = Session(model, opts, None if spec.learned is None else np.asarray(spec.learned.values, dtype=float))
    run = 0
    while session.status is None:
        f = session.next_table
        trial = spec if f is None else replace(spec, learned=LearnedFeedforward(table_file, tuple(map(float, f))))
        frame = run_trial(trial, opts.seed + run)
        run += 1
        rec = session.observe(frame["x_ref_m"].to_numpy(dtype=float), frame["x_m"].to_numpy(dtype=float),
                              frame["time_s"].to_numpy(dtype=float))
        if progress is not None:
            progress(_progress_line(rec))
    return session.result(conv)


def _progress_line(rec: dict[str, Any]) -> str:
    k = f"{rec['iteration']}{chr(39) if rec.get('repeat') else ''}"
    return (f"trial {k}: max {rec['max_position_error_m'] * 1e6:.1f} µm, "
            f"rms {rec['rms_position_error_m'] * 1e6:.1f} µm" + (f" ({rec['note']})" if rec.get("note") else ""))


def _checked_convergence(model: DesignModel, opts: LearnOptions) -> Convergence:
    conv = convergence(model, opts)
    if conv.peak() >= 1.0:
        raise InputError("learn", "convergence", f"|Q(1 - L·P·S)| reaches {conv.peak():.3f} >= 1 at "
                         f"{conv.to_dict()['design']['at_hz']:.1f} Hz on the design model: lower the gain "
                         "or the Q cut-off")
    return conv


FLOOR_METHOD = ("trial-to-trial spread of the first table run twice: sigma = rms(e_0 - e_0')/sqrt(2), "
                "floor F = sigma*sqrt(2/(2 - gain)) (the noise a settled table carries, docs/design.md §10.3)")
"""How ``learn.json``'s ``floor`` was estimated."""


class Session:
    """Where learning stands between trials: the tables, the per-trial record, the noise floor, the verdict.

    One trial at a time (:meth:`observe`), so that the same decisions are taken for trials on the
    simulator (:func:`learn`) and for trials logged on a rig (:func:`learn_from_log` with a state
    folder).  The first table runs twice: the two errors differ by noise only, which gives the noise
    floor (docs/design.md §10.3), and their mean makes the first update.

    Parameters
    ----------
    model : DesignModel
        Where L comes from.
    opts : LearnOptions
    table : ndarray or None
        f_0 [N] (None: no table, zero once the trial length is known).
    """

    def __init__(self, model: DesignModel, opts: LearnOptions, table: np.ndarray | None = None) -> None:
        self.model, self.opts = model, opts
        self.next_table: np.ndarray | None = None if table is None else np.asarray(table, dtype=float)
        self.records: list[dict[str, Any]] = []
        self.tables: list[np.ndarray] = []  # the table of each record's trial
        self.floor: dict[str, Any] | None = None
        self.status: str | None = None
        self.first_error: np.ndarray | None = None
        self.last_error: np.ndarray | None = None
        self.time_s: np.ndarray | None = None
        self.at_floor_run = 0
        self.rose_before = False

    # ------------------------------------------------------------------ one trial
    def observe(self, x_ref: np.ndarray, x_m: np.ndarray, time_s: np.ndarray) -> dict[str, Any]:
        """Take the trial that ran with :attr:`next_table`; set the next table or the verdict (:attr:`status`).

        Returns
        -------
        dict
            The trial's record (also appended to :attr:`records`).
        """
        if self.status is not None:
            raise ValueError(f"learning has ended ({self.status})")
        e, emax, erms = _errors(x_ref, x_m)
        n = len(e)
        if self.first_error is None:
            f = np.zeros(n)
            if self.next_table is not None:  # what the controller plays: the table, zero past its end
                m = min(n, len(self.next_table))
                f[:m] = self.next_table[:m]
            self.next_table = f
            self.time_s = np.asarray(time_s, dtype=float)
        elif n != len(self.first_error):
            raise ValueError(f"a trial of {n} samples after one of {len(self.first_error)}")
        f = self.next_table if self.next_table is not None else np.zeros(n)
        repeat = len(self.records) == 1
        k = 0 if len(self.records) <= 1 else len(self.records) - 1
        rec: dict[str, Any] = {"iteration": k, "max_position_error_m": emax, "rms_position_error_m": erms,
                               "converged": False}
        if repeat:
            rec["repeat"] = True
        prev = [r["rms_position_error_m"] for r in self.records]
        self.records.append(rec)
        self.tables.append(f)
        self.last_error = e
        if self.first_error is None:  # trial 0: run its table again, for the noise floor
            self.first_error = e
            return rec
        if repeat:
            d = e - self.first_error
            sigma = float(np.sqrt(np.mean(d * d) / 2.0))
            floor = sigma * math.sqrt(2.0 / (2.0 - self.opts.gain))
            self.floor = {"method": FLOOR_METHOD, "sigma_m": sigma, "floor_rms_m": floor,
                          "band_rms_m": (1.0 + self.opts.band) * floor, "band": self.opts.band}
            return self._update(rec, 0.5 * (self.first_error + e), first=True)
        # trial k >= 1
        best_before = min(prev)
        band = self.floor["band_rms_m"] if self.floor is not None else 0.0
        if erms <= band:
            self.at_floor_run += 1
            self.rose_before = False
            rec["at_floor"] = True
            if self.at_floor_run >= self.opts.settle:
                rec["converged"] = True
                rec["note"] = f"at the noise floor ({self.at_floor_run} trials within its band)"
                return self._finish(rec, "converged")
        else:
            self.at_floor_run = 0
            last = prev[-1]
            rising = erms > self.opts.growth * last
            # one rise is taken as noise; a second in a row, or one beyond growth² of the best, is divergence
            if rising and (self.rose_before or erms > self.opts.growth ** 2 * best_before):
                rec["note"] = "the rms error grew beyond the noise floor's band"
                return self._finish(rec, "diverging")
            self.rose_before = rising
            if rising:
                rec["note"] = "rms error rose above the noise floor's band; one more trial decides"
            elif erms >= (1 - self.opts.plateau) * last and k > 1:
                rec["converged"] = True
                rec["note"] = "the error stopped falling above the noise floor's band (a plateau)"
                return self._finish(rec, "converged")
        if k >= self.opts.iterations:
            return self._finish(rec, "iterations exhausted")
        return self._update(rec, e)

    def _update(self, rec: dict[str, Any], e: np.ndarray, first: bool = False) -> dict[str, Any]:
        f = self.next_table if self.next_table is not None else np.zeros(len(e))
        f_next = ilc_update(f, e, self.model, self.opts)
        change = float(np.sqrt(np.mean((f_next - f) ** 2)))
        size = float(np.sqrt(np.mean(f_next ** 2)))
        rec["update_rms_N"] = change
        if not first and change <= self.opts.tol * max(size, 1e-12):
            rec["converged"] = True
            return self._finish(rec, "converged")
        self.next_table = f_next
        return rec

    def _finish(self, rec: dict[str, Any], status: str) -> dict[str, Any]:
        self.status = status
        self.next_table = self.best_table()
        return rec

    # ------------------------------------------------------------------ the outcome
    def best_index(self) -> int:
        """The record with the lowest rms error (the first of equals)."""
        rms = [r["rms_position_error_m"] for r in self.records]
        return int(np.argmin(rms))

    def best_table(self) -> np.ndarray:
        """The table of the best trial so far [N]."""
        return self.tables[self.best_index()]

    def meta(self) -> dict[str, Any]:
        """What ``learn.json`` adds: the floor and the best trial."""
        if not self.records:
            return {}
        b = self.records[self.best_index()]
        return {"floor": self.floor, "best_trial": {"iteration": b["iteration"], "repeat": bool(b.get("repeat")),
                                                    "rms_position_error_m": b["rms_position_error_m"],
                                                    "max_position_error_m": b["max_position_error_m"]}}

    def iterations(self) -> list[dict[str, Any]]:
        """One record per table (trial 0, 1, …): the repeat of trial 0 goes into trial 0's record (``repeat_…``)."""
        out = [dict(r) for r in self.records if not r.get("repeat")]
        rep = [r for r in self.records if r.get("repeat")]
        if rep and out:
            out[0]["repeat_max_position_error_m"] = rep[0]["max_position_error_m"]
            out[0]["repeat_rms_position_error_m"] = rep[0]["rms_position_error_m"]
            for key in ("update_rms_N", "log", "aligned_offset_samples"):
                if key in rep[0]:
                    out[0][f"repeat_{key}" if key != "update_rms_N" else key] = rep[0][key]
        return out

    def result(self, conv: Convergence, meta: dict[str, Any] | None = None) -> LearnResult:
        """The :class:`LearnResult`: the best table when learning ended, else the next table to run."""
        if self.first_error is None or self.last_error is None or self.time_s is None:
            raise ValueError("no trial has been observed")
        table = self.best_table() if self.status is not None else self.next_table
        return LearnResult(self.iterations(), np.asarray(table, dtype=float), self.status or "learning", conv,
                           self.first_error, self.last_error, self.time_s, self.opts, {**self.meta(), **(meta or {})})


def write_outputs(result: LearnResult, spec: CascadeSpec, out_dir: str | Path, source: str | Path | None = None,
                  plot: bool = True) -> dict[str, Path]:
    """Write ``learn.json``, ``feedforward.csv``, ``controller_learned.toml`` and ``learn.png`` into ``out_dir``.

    The learned controller's ``valve_model`` path is made absolute when it was relative to ``source``,
    so the controller works from ``out_dir``.  ``plot=False`` leaves ``learn.png`` out.
    """
    from pneuid.io import atomic_open, write_json

    out = Path(out_dir)
    paths = {"json": out / "learn.json", "csv": out / "feedforward.csv", "toml": out / "controller_learned.toml",
             "png": out / "learn.png"}
    with atomic_open(paths["csv"]) as fh:
        result.feedforward_frame().to_csv(fh, index=False, float_format="%.17g")
    # Read back what was written, so the controller's checksum is that of the file's numbers.
    values = tuple(float(v) for v in pd.read_csv(paths["csv"])[LEARNED_COLUMN])
    vm = spec.valve_model
    if vm != "plant" and source is not None and not Path(vm).is_absolute():
        vm = str((Path(source).parent / vm).resolve())
    learned = replace(spec, name=f"{spec.name}_learned", valve_model=vm,
                      learned=LearnedFeedforward(paths["csv"].name, values))
    learned.save(paths["toml"])
    write_json(paths["json"], result.to_dict())
    if plot:
        _plot(result, paths["png"])
    else:
        del paths["png"]
    return paths


def _plot(result: LearnResult, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pneuid.io import atomic_open

    fig, ax = plt.subplots(3, 1, figsize=(8, 9))
    it = [r["iteration"] for r in result.iterations]
    ax[0].semilogy(it, [r["max_position_error_m"] * 1e6 for r in result.iterations], "o-", label="max")
    ax[0].semilogy(it, [r["rms_position_error_m"] * 1e6 for r in result.iterations], "s-", label="rms")
    ax[0].set(xlabel="trial", ylabel="position error [µm]", title=f"ILC: {result.status}")
    ax[0].legend()
    n = len(result.first_error)
    t = result.time_s[:n]
    ax[1].plot(t, result.first_error * 1e6, label="first trial")
    ax[1].plot(t[: len(result.last_error)], result.last_error * 1e6, label="last trial")
    ax[1].set(xlabel="time [s]", ylabel="x_ref − x_m [µm]")
    ax[1].legend()
    c = result.convergence
    for name, curve in c.curves.items():
        ax[2].loglog(c.freq_hz, curve, label=name)
    ax[2].axhline(1.0, color="k", ls="--", lw=0.8)
    ax[2].set(xlabel="frequency [Hz]", ylabel="|Q(1 − L·P·S)|", title="monotone convergence: below 1")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    with atomic_open(path, "wb", encoding=None) as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)


def read_log(path: str | Path, ts_s: float) -> pd.DataFrame:
    """A logged scan (CSV with ``time_s``, the reference ``x_ref_m`` and ``x_m``) sampled at the controller's T_s.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    ts_s : float
        The controller's sample time T_s [s]; ``time_s`` must step uniformly by it.

    Raises
    ------
    InputError
        The file cannot be read, a column is missing, or the time steps are not T_s.
    """
    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot be read as CSV ({exc})") from None
    for col in ("time_s", "x_ref_m", "x_m"):
        if col not in frame.columns:
            raise InputError(path, col, "missing column (a logged scan needs time_s, the reference x_ref_m and x_m)")
    t = pd.to_numeric(frame["time_s"], errors="coerce").to_numpy(dtype=float)
    if len(t) < 2 or not np.all(np.isfinite(t)):
        raise InputError(path, "time_s", "needs at least two finite samples")
    if np.max(np.abs(np.diff(t) - ts_s)) > 1e-6 * ts_s + 1e-9:
        raise InputError(path, "time_s", f"must step uniformly by the controller's ts_s = {ts_s} s")
    return frame


def learn_from_log(spec: CascadeSpec, log_path: str | Path, model: DesignModel,
                   opts: LearnOptions | None = None) -> LearnResult:
    """One learning update from a logged run of ``spec`` instead of trials on the simulator.

    Parameters
    ----------
    spec : CascadeSpec
        The controller that ran the log; its ``[learned]`` table (else zero) is the table it ran with.
    log_path : str or Path
        The logged scan (:func:`read_log`).
    model : DesignModel
        The design model of ``spec`` (:func:`design_model`).
    opts : LearnOptions, optional

    Returns
    -------
    LearnResult
        Status ``"updated from log"``, the new table, the logged error as trial 0.
    """
    opts = opts or LearnOptions()
    frame = read_log(log_path, spec.ts_s)
    conv = convergence(model, opts)
    f0 = np.zeros(len(frame)) if spec.learned is None else spec.learned.array(len(frame))
    table = update_from_log(frame, f0, model, opts, str(log_path))
    e, e_max, e_rms = _errors(frame["x_ref_m"].to_numpy(dtype=float), frame["x_m"].to_numpy(dtype=float))
    rec = {"iteration": 0, "max_position_error_m": e_max, "rms_position_error_m": e_rms, "converged": False}
    return LearnResult([rec], table, "updated from log", conv, e, e, frame["time_s"].to_numpy(dtype=float),
                       opts, {"from_log": str(log_path)})


# ====================================================================== learning on a rig: one logged trial per call
STATE_FILE = "state.json"
"""The state folder's record of where learning stands (docs/design.md §10.3)."""
NO_TABLE = "none"
"""``learned_sha256`` of a run made without a learned table."""
REFERENCE_TOL_M = 1.0e-7
"""Largest difference [m] between a log's reference and the state's (after alignment) that is the same reference."""


def log_table_sha(log_path: str | Path) -> str | None:
    """``[notes] learned_sha256`` of a log's sidecar ``<stem>.toml`` (None: no sidecar or no such key).

    The value is the ``[learned] sha256`` of the controller file that ran the log (:data:`NO_TABLE`
    for a controller without a table); a rig script copies it from the controller it exported.
    """
    from pneuid.io import read_toml

    side = Path(log_path).with_suffix(".toml")
    if not side.is_file():
        return None
    notes = read_toml(side).get("notes", {})
    if not isinstance(notes, dict) or "learned_sha256" not in notes:
        return None
    v = notes["learned_sha256"]
    if not isinstance(v, str) or not v:
        raise InputError(side, "notes.learned_sha256", f"must be the table's sha256 as a string, got {v!r}")
    return v


def align_log(frame: pd.DataFrame, reference: np.ndarray, source: str | Path) -> tuple[pd.DataFrame, int]:
    """The samples of a logged trial that match ``reference`` (x_ref [m] per sample), and where they start.

    A log whose reference equals ``reference`` sample by sample is taken as it is (offset 0).  Otherwise
    the offset is found by cross-correlating the two reference velocities; a log that starts the scan
    late (extra samples before it) or runs long (extra samples after it) is cut to the reference.
    A log that lacks samples of the reference (it starts too late or ends too early, is truncated) or
    whose reference differs from the state's after the best shift (a hold in the middle, another
    trajectory) is refused with the offset found.

    Returns
    -------
    (DataFrame, int)
        The aligned rows (``len(reference)`` of them, ``time_s`` from 0) and the offset [samples]
        of the reference's first sample in the log.

    Raises
    ------
    InputError
        Naming the log, the offset and what does not match.
    """
    import scipy.signal

    x = pd.to_numeric(frame["x_ref_m"], errors="coerce").to_numpy(dtype=float)
    r = np.asarray(reference, dtype=float)
    n, m = len(r), len(x)
    if m == n and np.max(np.abs(x - r)) <= REFERENCE_TOL_M:
        return frame.reset_index(drop=True), 0
    vx, vr = np.diff(x), np.diff(r)
    if not (np.any(vx) and np.any(vr)):
        raise InputError(source, "x_ref_m", "the reference does not move: it cannot be aligned to the state's")
    corr = scipy.signal.correlate(vx, vr, mode="full", method="fft")
    lags = scipy.signal.correlation_lags(len(vx), len(vr), mode="full")
    # The highest correlation can sit a few samples off when the log is cut short (the overlap
    # changes with the shift): of the best-correlated shifts (and 0), take the first whose overlap
    # is the reference, sample by sample.
    order = [0] + [int(lags[i]) for i in np.argsort(corr)[::-1][:20]]
    found = None
    for cand in order:
        lo, hi = max(0, -cand), min(n, m - cand)
        if hi - lo >= n // 2 and np.max(np.abs(x[lo + cand:hi + cand] - r[lo:hi])) <= REFERENCE_TOL_M:
            found = cand
            break
    ts = float(np.median(np.diff(pd.to_numeric(frame["time_s"]).to_numpy(dtype=float))))
    if found is None:
        lag = int(lags[int(np.argmax(corr))])
        lo, hi = max(0, -lag), min(n, m - lag)
        d = np.abs(x[lo + lag:hi + lag] - r[lo:hi])
        i = lo + int(np.argmax(d > REFERENCE_TOL_M))
        raise InputError(source, "x_ref_m", f"does not match the state's reference at any shift: at the best-"
                                            f"correlated one (the reference starting {lag} samples, {lag * ts:.3f} s, "
                                            f"into the log) it is {d[i - lo]:.3g} m off at sample {i} of the "
                                            "reference; a hold, or another trajectory?")
    lag = found
    where = f"(the reference starts {lag} samples, {lag * ts:.3f} s, into the log)"
    if lag < 0:
        raise InputError(source, "x_ref_m", f"starts {-lag} samples ({-lag * ts:.3f} s) after the reference: "
                                            f"the reference's first {-lag} samples are missing {where}")
    if lag + n > m:
        raise InputError(source, "x_ref_m", f"ends {lag + n - m} samples ({(lag + n - m) * ts:.3f} s) before the "
                                            f"reference ({m} samples for {n}; truncated?) {where}")
    out = frame.iloc[lag:lag + n].reset_index(drop=True)
    out = out.assign(time_s=np.arange(n) * ts)
    return out, lag


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    from pneuid.io import write_with

    write_with(path, lambda fh: pd.DataFrame(columns).to_csv(fh, index=False, float_format="%.17g"))


def _read_column(path: Path, column: str) -> np.ndarray:
    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot be read as CSV ({exc}): the state folder is damaged") from None
    if column not in frame.columns:
        raise InputError(path, column, "missing column: the state folder is damaged")
    return frame[column].to_numpy(dtype=float)


def _options_dict(opts: LearnOptions) -> dict[str, Any]:
    return {k: getattr(opts, k) for k in opts.__dataclass_fields__ if k != "seed"}


def read_state(state_dir: str | Path) -> dict[str, Any] | None:
    """The state folder's ``state.json`` (None when the folder has none yet)."""
    import json

    path = Path(state_dir) / STATE_FILE
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(path, None, f"cannot be read ({exc})") from None
    if not isinstance(d, dict) or d.get("format") != "pneuid.learn_state":
        raise InputError(path, "format", "is not a pneuid learning state (format = \"pneuid.learn_state\")")
    return d


def learn_from_log_state(spec: CascadeSpec, log_path: str | Path, model: DesignModel, opts: LearnOptions,
                         state_dir: str | Path, controller_path: str | Path,
                         plant_path: str | Path | None = None, plot: bool = True) -> tuple[LearnResult, dict[str, Path]]:
    """One logged trial into the learning state kept in ``state_dir`` (``pneuid learn --from-log RUN --state DIR``).

    The state folder holds ``state.json`` (per trial its record and the table's sha256, the noise
    floor, the verdict, the table the next log must be made with), ``reference.csv`` (the reference
    of the first log), ``tables/table_<i>.csv`` (the table trial record i ran with),
    ``first_error.csv``/``last_error.csv``, and the current ``feedforward.csv``,
    ``controller_learned.toml``, ``learn.json`` and ``learn.png``: the rig runs (or exports)
    ``controller_learned.toml`` next.  Decisions are those of :func:`learn` (:class:`Session`): the
    first table is run twice (the noise floor), then each log is one trial.

    Parameters
    ----------
    spec : CascadeSpec
        The controller learning started from (its table, if any, is f_0).
    log_path : str or Path
        The logged trial (:func:`read_log`) with its sidecar ``<stem>.toml`` naming the table it
        ran with (``[notes] learned_sha256``, see :func:`log_table_sha`).
    model : DesignModel
    opts : LearnOptions
        Must be those the state was started with.
    state_dir : str or Path
    controller_path : str or Path
        ``spec``'s file (recorded by its sha256; a later call must name the same file content).
    plant_path : str or Path, optional
        The plant configuration the design model came from (recorded likewise).
    plot : bool
        Write ``learn.png`` too.

    Returns
    -------
    (LearnResult, dict)
        The learning so far (its table: the next table to run, or the best one once learning ended)
        and the files written.

    Raises
    ------
    InputError
        A log made with another table than the one the state expects, a log that cannot be aligned to
        the state's reference, other options or another controller than the state was started with,
        or a state whose learning has ended.
    """
    from pneuid.control.cascade import file_sha256, load_controller
    from pneuid.io import write_json

    out = Path(state_dir)
    conv = _checked_convergence(model, opts)
    state = read_state(out)
    ctl_sha = file_sha256(controller_path)
    plant_sha = None if plant_path is None else file_sha256(plant_path)
    if state is None:
        session = Session(model, opts, None if spec.learned is None else np.asarray(spec.learned.values, dtype=float))
        expected = NO_TABLE if spec.learned is None else spec.learned.digest()
        reference = None
        logs: list[str] = []
    else:
        if state.get("controller_sha256") != ctl_sha:
            raise InputError(controller_path, None, f"is not the controller {out} was started with "
                                                    f"({state.get('controller')}, sha256 {state.get('controller_sha256')})")
        if state.get("plant_sha256") != plant_sha:
            raise InputError(plant_path or "--plant", None, f"is not the plant {out} was started with "
                                                            f"({state.get('plant') or 'the built-in plant'})")
        if state.get("options") != _options_dict(opts):
            raise InputError(out / STATE_FILE, "options", f"{out} was started with {state.get('options')}; "
                                                          f"this call gives {_options_dict(opts)}")
        if state.get("status") is not None:
            raise InputError(out / STATE_FILE, "status", f"learning has ended ({state['status']}); "
                             f"{out / 'controller_learned.toml'} holds the best table (start a new state folder "
                             "to learn again)")
        session, reference = _restore(out, state, model, opts)
        expected = state["expected_table_sha256"]
        logs = list(state.get("logs", []))
    named = log_table_sha(log_path)
    if named is None and expected != NO_TABLE:
        raise InputError(log_path, "notes.learned_sha256", f"the log names no table (no {Path(log_path).stem}.toml "
                                                           f"sidecar with [notes] learned_sha256); {out} expects "
                                                           f"the table {expected} of {out / 'controller_learned.toml'}")
    if named is not None and named != expected:
        raise InputError(Path(log_path).with_suffix(".toml"), "notes.learned_sha256",
                         f"the log was made with the table {named}; {out} expects {expected}"
                         + ("" if expected == NO_TABLE else f" ({out / 'controller_learned.toml'})"))
    frame = read_log(log_path, spec.ts_s)
    offset = 0
    if reference is not None:
        frame, offset = align_log(frame, reference, log_path)
    rec = session.observe(pd.to_numeric(frame["x_ref_m"]).to_numpy(dtype=float),
                          pd.to_numeric(frame["x_m"]).to_numpy(dtype=float),
                          pd.to_numeric(frame["time_s"]).to_numpy(dtype=float))
    rec["log"] = str(log_path)
    if offset:
        rec["aligned_offset_samples"] = offset
    logs.append(str(log_path))
    # Every file but state.json first: state.json is the commit (a failure before it leaves the last state).
    out.mkdir(parents=True, exist_ok=True)
    (out / "tables").mkdir(exist_ok=True)
    i = len(session.records) - 1
    _write_csv(out / "tables" / f"table_{i:03d}.csv",
               {"time_s": session.time_s, LEARNED_COLUMN: session.tables[i]})
    if i == 0:
        _write_csv(out / "reference.csv", {"time_s": session.time_s, "x_ref_m": frame["x_ref_m"].to_numpy(dtype=float)})
        _write_csv(out / "first_error.csv", {"time_s": session.time_s, "e_m": session.first_error})
    _write_csv(out / "last_error.csv", {"time_s": session.time_s, "e_m": session.last_error})
    result = session.result(conv, {"state": str(out), "from_log": str(log_path)})
    paths = write_outputs(result, spec, out, controller_path, plot=plot)
    nxt = load_controller(paths["toml"])
    record = {
        "format": "pneuid.learn_state", "version": 1,
        "controller": str(Path(controller_path).resolve()), "controller_sha256": ctl_sha,
        "plant": None if plant_path is None else str(Path(plant_path).resolve()), "plant_sha256": plant_sha,
        "options": _options_dict(opts), "records": session.records,
        "table_sha256": [LearnedFeedforward("t", tuple(map(float, t))).digest() for t in session.tables],
        "floor": session.floor, "status": session.status, "at_floor_run": session.at_floor_run,
        "rose_before": session.rose_before, "logs": logs,
        "expected_table_sha256": nxt.learned.digest() if nxt.learned is not None else NO_TABLE,
        "next_controller": str(paths["toml"]),
    }
    write_json(out / STATE_FILE, record)
    paths["state"] = out / STATE_FILE
    return result, paths


def _restore(out: Path, state: dict[str, Any], model: DesignModel, opts: LearnOptions) -> tuple[Session, np.ndarray]:
    """The :class:`Session` and the reference a state folder holds."""
    s = Session(model, opts)
    s.records = [dict(r) for r in state["records"]]
    s.tables = [_read_column(out / "tables" / f"table_{i:03d}.csv", LEARNED_COLUMN) for i in range(len(s.records))]
    s.floor = state.get("floor")
    s.status = state.get("status")
    s.at_floor_run = int(state.get("at_floor_run", 0))
    s.rose_before = bool(state.get("rose_before", False))
    s.time_s = _read_column(out / "reference.csv", "time_s")
    reference = _read_column(out / "reference.csv", "x_ref_m")
    s.first_error = _read_column(out / "first_error.csv", "e_m")
    s.last_error = _read_column(out / "last_error.csv", "e_m")
    # the table the next log ran with: the one the rig played, read as the controller file reads it
    try:
        s.next_table = pd.read_csv(out / "feedforward.csv")[LEARNED_COLUMN].to_numpy(dtype=float)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(out / "feedforward.csv", None, f"cannot be read ({exc}): the state folder is damaged") from None
    return s, reference
