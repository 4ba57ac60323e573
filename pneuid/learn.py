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
perturbed versions of it; :func:`learn` refuses to start when it fails on the design model, stops
when the update no longer changes the table, and stops (keeping the best table) when the error
grows from one trial to the next.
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
    "learn",
    "learn_from_log",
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
        Diverging when the rms error of a trial exceeds ``growth`` times the previous one twice in a
        row, or ``growth``² times the best so far once [-] (a single small rise is noise at the floor).
    plateau : float
        Converged when the rms error of a trial is within ``plateau`` (relative) of the previous
        one (the error has reached what noise and the model allow) [-].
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
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"gain must lie in (0, 1], got {self.gain!r}")
        if not self.q_cutoff_hz > 0:
            raise ValueError("q_cutoff_hz must be positive")
        if self.q_order < 1 or self.iterations < 1:
            raise ValueError("q_order and iterations must be at least 1")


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
        Per trial: ``iteration``, ``max_position_error_m``, ``rms_position_error_m`` [m], ...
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
                         f"{it['rms_position_error_m'] * 1e6:14.1f}")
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
    conv = convergence(model, opts)
    if conv.peak() >= 1.0:
        raise InputError("learn", "convergence", f"|Q(1 - L·P·S)| reaches {conv.peak():.3f} >= 1 at "
                         f"{conv.to_dict()['design']['at_hz']:.1f} Hz on the design model: lower the gain "
                         "or the Q cut-off")
    f = None if spec.learned is None else np.asarray(spec.learned.values, dtype=float)
    iterations: list[dict[str, Any]] = []
    best: tuple[float, np.ndarray] | None = None
    first_e = last_e = time_s = None
    status = "iterations exhausted"
    rose_before = False
    for k in range(opts.iterations + 1):
        trial = spec if f is None else replace(spec, learned=LearnedFeedforward(table_file, tuple(map(float, f))))
        frame = run_trial(trial, opts.seed + k)
        e, emax, erms = _errors(frame["x_ref_m"].to_numpy(), frame["x_m"].to_numpy())
        if f is None:
            f = np.zeros(len(e))
        f = np.resize(f, len(e)) if len(f) != len(e) else f
        time_s = frame["time_s"].to_numpy(dtype=float)
        first_e = e if first_e is None else first_e
        last_e = e
        rec: dict[str, Any] = {"iteration": k, "max_position_error_m": emax, "rms_position_error_m": erms,
                               "converged": False}
        iterations.append(rec)
        if progress is not None:
            progress(f"trial {k}: max {emax * 1e6:.1f} µm, rms {erms * 1e6:.1f} µm")
        best_before = best[0] if best is not None else erms
        if best is None or erms < best[0]:
            best = (erms, f.copy())
        if k > 0:
            prev = iterations[-2]["rms_position_error_m"]
            rising = erms > opts.growth * prev
            # one rise within growth² of the best trial is taken as sensor noise at the error floor;
            # a second rise in a row, or a larger one, is divergence
            if rising and (rose_before or erms > opts.growth ** 2 * best_before):
                status = "diverging"
                break
            rose_before = rising
            if rising:
                rec["note"] = "rms error rose (noise at the floor?); one more trial decides"
            elif erms >= (1 - opts.plateau) * prev:
                rec["converged"] = True
                status = "converged"
                break
        if k == opts.iterations:
            break
        f_next = ilc_update(f, e, model, opts)
        change = float(np.sqrt(np.mean((f_next - f) ** 2)))
        size = float(np.sqrt(np.mean(f_next ** 2)))
        rec["update_rms_N"] = change
        if k > 0 and change <= opts.tol * max(size, 1e-12):
            rec["converged"] = True
            status = "converged"
            break
        f = f_next
    if best is None or first_e is None or last_e is None or time_s is None:  # pragma: no cover - iterations >= 1
        raise RuntimeError("no trial ran")
    return LearnResult(iterations, best[1], status, conv, first_e, last_e, time_s, opts)


def write_outputs(result: LearnResult, spec: CascadeSpec, out_dir: str | Path, source: str | Path | None = None
                  ) -> dict[str, Path]:
    """Write ``learn.json``, ``feedforward.csv``, ``controller_learned.toml`` and ``learn.png`` into ``out_dir``.

    The learned controller's ``valve_model`` path is made absolute when it was relative to ``source``,
    so the controller works from ``out_dir``.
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
    _plot(result, paths["png"])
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
