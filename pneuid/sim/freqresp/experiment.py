"""The frequency-response experiment on the simulator: the measurement and the run that saves and plots it."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pneuid.config import PlantConfig
from pneuid.errors import InputError
from pneuid.sim.freqresp.estimation import line_spectra, ratio_estimate
from pneuid.sim.freqresp.excitation import PHASES, FreqRespArgumentError, multisine, multisine_lines
from pneuid.sim.freqresp.plots import ModelMap, plot_position_loop, plot_pressure_loop
from pneuid.sim.freqresp.result import CSV_NAME, JSON_NAME, SATURATION_TOL_V, MeasuredFRF, saturation_warning
from pneuid.sim.interface import Controller

if TYPE_CHECKING:
    from pneuid.control.cascade import CascadeSpec

__all__ = ["METHODS", "QUICK", "FULL", "OUTPUT_FILES", "LinearModels", "measure_frequency_response", "run_freqresp"]

METHODS = ("multisine", "stepped")


# ============================================================================ measurement
def _check_controller(controller: Controller) -> None:
    if "f_exc_N" not in controller.ext_names:
        raise FreqRespArgumentError("controller", f"{type(controller).__name__} has no f_exc_N input to excite")
    if "f_ref_N" not in controller.log_names:
        raise FreqRespArgumentError("controller", f"{type(controller).__name__} does not log f_ref_N")


def _ext_frame(controller: Controller, f_exc: np.ndarray, x_op_m: float) -> pd.DataFrame:
    n = f_exc.size
    cols: dict[str, Any] = {name: np.zeros(n) for name in controller.ext_names}
    if "x_ref_m" in cols:
        cols["x_ref_m"] = np.full(n, float(x_op_m))
    cols["f_exc_N"] = f_exc
    return pd.DataFrame(cols)


def _signals(frame: pd.DataFrame, area: float) -> dict[str, np.ndarray]:
    f_exc = frame["f_exc_N"].to_numpy(float)
    f_ref = frame["f_ref_N"].to_numpy(float)
    return {
        "r": f_exc,
        "f_ref": f_ref,
        "f_hat": area * (frame["p1_Pa"].to_numpy(float) - frame["p2_Pa"].to_numpy(float)),
        # f_ref = f_fb + M·a_ref + f_exc with a_ref = 0 during the measurement
        "f_fb": f_ref - f_exc,
        "x": frame["x_m"].to_numpy(float),
    }


def _responses(sp: Mapping[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    neg_fb = -sp["f_fb"]
    return {
        "pressure_loop": ratio_estimate(sp["f_hat"], sp["f_ref"]),
        "position_open_loop": ratio_estimate(neg_fb, sp["f_ref"]),
        "position_closed_loop": ratio_estimate(neg_fb, sp["r"]),
        "sensitivity": ratio_estimate(sp["f_ref"], sp["r"]),
        "position_plant": ratio_estimate(sp["x"], sp["f_ref"]),
    }


def measure_frequency_response(
    controller: Controller,
    plant: PlantConfig | None = None,
    *,
    f_min_hz: float = 1.0,
    f_max_hz: float = 80.0,
    n_lines: int = 50,
    amplitude_N: float = 2.0,
    periods: int = 5,
    settle_s: float = 5.0,
    resolution_hz: float | None = None,
    odd: bool = True,
    phases: str = "schroeder",
    method: str = "multisine",
    x_op_m: float = 0.0,
    seed: int = 0,
    noise: bool = True,
    compiled: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> MeasuredFRF:
    """Measure f̂/f_ref and the position loop on the nonlinear simulator around the operating point.

    The stage starts at rest at ``x_op_m`` with both chambers at P_set and is held there by the
    position loop (x_ref = ``x_op_m``); the excitation enters as ``f_exc_N`` on the force command.

    Parameters
    ----------
    controller : Controller
        A controller with the exogenous input ``f_exc_N`` that logs ``f_ref_N`` (the total force
        command), e.g. :class:`pneuid.control.cascade.CascadeController`.
    plant : PlantConfig, optional
        Simulation plant (default: the built-in plant).
    f_min_hz, f_max_hz : float
        Band of the excited lines [Hz].
    n_lines : int
        Wanted number of lines, log-spaced (see :func:`multisine_lines`).
    amplitude_N : float
        Peak of the excitation f_exc [N] (multisine: the peak of the sum; stepped: of each sine).
        A pressure excursion per chamber of about |S|·amplitude/(2A) follows; the default 2 N aims at
        the 5–10 kPa of docs/design.md §10.2 (the run reports it in ``meta["pressure_excursion_Pa"]``).
    periods : int
        Periods P ≥ 2 analysed (and averaged) after settling.
    settle_s : float
        Transient discarded before the analysed periods [s] (per line with ``method="stepped"``).
        The default 5 s is meant to let the slowest transient of the default cascades (the position
        integrator taking up the pressure sensor bias from the start at rest) die out, so that the
        measured L_x/G reproduces the discrete C_fb^x (``tests/test_freqresp.py`` checks it without
        noise).
    resolution_hz : float, optional
        Line spacing Δf = 1/(N_p T_s) [Hz] (rounded to a whole number of samples per period);
        default f_min_hz/5.
    odd : bool
        Odd bins only (odd multisine).
    phases : {"schroeder", "random"}
        Initial phases of the multisine (random ones from ``seed``); both refined to a low crest factor.
    method : {"multisine", "stepped"}
        One multisine run, or one single-sine run per line (slower cross-check).
    x_op_m : float
        Operating point (position reference and initial position) [m]; 0 is mid-stroke.
    seed : int
        Seed of the sensor noise (stepped: ``seed + i`` for line i) and of random phases.
    noise : bool
        Sensor noise on.
    compiled : bool
        Use the natively compiled simulator when a C compiler is present.
    progress : callable(done, total), optional
        Progress in simulated samples.

    Returns
    -------
    MeasuredFRF

    Raises
    ------
    FreqRespArgumentError
        On an argument out of range (also a ValueError).
    FloatingPointError
        If the simulation diverges (an unstable loop).
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.controller(controller), checks.instance(plant, (PlantConfig, type(None)), "plant")
    for _n, _v in (("f_min_hz", f_min_hz), ("f_max_hz", f_max_hz), ("amplitude_N", amplitude_N), ("settle_s", settle_s), ("x_op_m", x_op_m)):
        checks.finite(_v, _n)
    from pneuid.sim.simulator import COMMAND_COLUMNS, U_MAX_V, simulate

    cfg = plant or PlantConfig()
    _check_controller(controller)
    if method not in METHODS:
        raise FreqRespArgumentError("method", f"must be one of {', '.join(METHODS)}, got {method!r}")
    if isinstance(phases, str) and phases not in PHASES:
        raise FreqRespArgumentError("phases", f"must be one of {', '.join(PHASES)}, got {phases!r}")
    if not (math.isfinite(amplitude_N) and amplitude_N > 0):
        raise FreqRespArgumentError("amplitude_N", f"must be a positive number, got {amplitude_N}")
    if int(periods) != periods or periods < 2:
        raise FreqRespArgumentError("periods", f"must be a whole number ≥ 2 (the uncertainty needs two), got {periods}")
    if not (math.isfinite(settle_s) and settle_s >= 0):
        raise FreqRespArgumentError("settle_s", f"must not be negative, got {settle_s}")
    ts = cfg.timing.ts_s
    res = f_min_hz / 5.0 if resolution_hz is None else float(resolution_hz)
    if not (math.isfinite(res) and res > 0):
        raise FreqRespArgumentError("resolution_hz", f"must be positive, got {resolution_hz}")
    n_period = int(round(1.0 / (res * ts)))
    if n_period < 4:
        raise FreqRespArgumentError("resolution_hz", f"gives {n_period} samples per period; use a finer resolution")
    lines = multisine_lines(f_min_hz, f_max_hz, int(n_lines), n_period, ts, odd)
    n_settle = int(math.ceil(settle_s / ts - 1e-9))
    periods = int(periods)
    n_total = n_settle + periods * n_period
    area = cfg.area
    settings: dict[str, Any] = {
        "f_min_hz": f_min_hz, "f_max_hz": f_max_hz, "n_lines_requested": int(n_lines), "amplitude_N": amplitude_N,
        "periods": periods, "settle_s": n_settle * ts, "resolution_hz": 1.0 / (n_period * ts),
        "samples_per_period": n_period, "ts_s": ts, "odd": odd, "phases": phases if isinstance(phases, str) else "given",
        "x_op_m": x_op_m, "seed": seed, "noise": noise, "lines": lines.tolist(),
    }
    excursion = np.zeros(2)
    f_ref_peak = 0.0
    names = ("r", "f_ref", "f_hat", "f_fb", "x")
    # A valve commanded at or beyond its saturation voltage passes no more flow: the loop is no
    # longer the linear one whose response is being measured.
    u_sat = np.array([min(v.u_sat_V, U_MAX_V) for v in cfg.valves]) - SATURATION_TOL_V
    n_sat, n_seen = np.zeros(len(COMMAND_COLUMNS), dtype=int), 0

    def observe(frame: pd.DataFrame) -> None:
        nonlocal f_ref_peak, n_seen
        w = frame.iloc[n_settle:]
        for i, col in enumerate(("p1_Pa", "p2_Pa")):
            p = w[col].to_numpy(float)
            excursion[i] = max(excursion[i], float(np.max(np.abs(p - p.mean()))))
        f_ref_peak = max(f_ref_peak, float(np.max(np.abs(w["f_ref_N"].to_numpy(float)))))
        n_sat[:] += (w[list(COMMAND_COLUMNS)].to_numpy(float) >= u_sat).sum(axis=0)
        n_seen += len(w)

    if method == "multisine":
        u, phi = multisine(lines, n_period, amplitude_N, phases=phases, seed=seed)
        f_exc = np.tile(u, int(math.ceil(n_total / n_period)) + 1)[:n_total]
        sim = simulate(controller, _ext_frame(controller, f_exc, x_op_m), cfg, x0_m=x_op_m, seed=seed, noise=noise,
                       compiled=compiled, progress=progress)
        observe(sim.frame)
        sig = _signals(sim.frame, area)
        spectra = {n: line_spectra(sig[n], lines, n_period, periods, n_settle) for n in names}
        settings["crest_factor"] = float(np.max(np.abs(u)) / np.sqrt(np.mean(u**2)))
        settings["line_amplitude_N"] = float(np.abs(line_spectra(u, lines, n_period, 1)[0, 0]))
        native = sim.native
    else:
        spectra = {n: np.zeros((periods, lines.size), dtype=complex) for n in names}
        n_idx = np.arange(n_total)
        native = True
        for i, k in enumerate(lines):
            f_exc = amplitude_N * np.sin(2.0 * np.pi * k * n_idx / n_period)
            done = i * n_total

            def prog(d: int, t: int, done: int = done) -> None:
                if progress is not None:
                    progress(done + d, lines.size * n_total)

            sim = simulate(controller, _ext_frame(controller, f_exc, x_op_m), cfg, x0_m=x_op_m, seed=seed + i,
                           noise=noise, compiled=compiled, progress=prog)
            observe(sim.frame)
            native = native and sim.native
            sig = _signals(sim.frame, area)
            for n in names:
                spectra[n][:, i] = line_spectra(sig[n], [k], n_period, periods, n_settle)[:, 0]
        settings["line_amplitude_N"] = amplitude_N
    resp = _responses(spectra)
    meta = {
        "controller": getattr(getattr(controller, "spec", None), "name", type(controller).__name__),
        "pressure_excursion_Pa": excursion.tolist(),
        "f_ref_peak_N": f_ref_peak,
        "area_m2": area,
        "native": native,
        "saturation": {"samples": n_seen, "fraction": {c: float(k) / max(n_seen, 1) for c, k in zip(COMMAND_COLUMNS, n_sat)},
                       "threshold_V": (u_sat + SATURATION_TOL_V).tolist()},
        "warnings": [] if not n_sat.any() else [saturation_warning(dict(zip(COMMAND_COLUMNS, n_sat)), n_seen)],
    }
    kw = {}
    for n, (H, s) in resp.items():
        kw[n], kw[f"{n}_std"] = H, s
    return MeasuredFRF(f_hz=lines / (n_period * ts), **kw, method=method, settings=settings, meta=meta, spectra=spectra)


# ====================================================================== the experiment with its files
LinearModels = Mapping[str, ModelMap]
"""Response name (``pressure_loop``, ``position_open_loop``, ``position_closed_loop``) → {label → callable ω [rad/s] ↦ complex response}."""

QUICK = {"n_lines": 25, "periods": 3, "settle_s": 4.0}
"""Measurement settings of a quick run (fewer lines, fewer periods, shorter settling)."""

FULL = {"n_lines": 50, "periods": 5, "settle_s": 5.0}
"""Measurement settings of a normal run."""

OUTPUT_FILES = (CSV_NAME, JSON_NAME, "bode_pressure.png", "bode_position.png")
"""The files :func:`run_freqresp` writes into its output folder."""


def run_freqresp(
    spec: CascadeSpec,
    plant: PlantConfig,
    out_dir: str | Path,
    *,
    quick: bool = False,
    method: str = "multisine",
    amplitude_N: float = 2.0,
    seed: int = 0,
    compiled: bool = True,
    controller: Controller | None = None,
    linear_models: LinearModels | None = None,
    progress: Callable[[int, int], None] | None = None,
    x_op_m: float = 0.0,
) -> tuple[MeasuredFRF, dict[str, Path]]:
    """Measure, save ``freqresp.csv``/``freqresp.json`` and plot ``bode_pressure.png``/``bode_position.png``.

    Parameters
    ----------
    spec : CascadeSpec
        The controller.
    plant : PlantConfig
        The simulation plant.
    out_dir : str or Path
        Output folder (created).
    quick : bool
        :data:`QUICK` settings instead of :data:`FULL`.
    method : {"multisine", "stepped"}
    amplitude_N : float
        Peak excitation on the force command [N].
    seed : int
        Seed of the sensor noise.
    compiled : bool
        Natively compiled simulator.
    controller : CascadeController, optional
        Use this controller instead of building one from ``spec``.
    linear_models : LinearModels, optional
        Linear predictions to overlay (keys ``pressure_loop``, ``position_open_loop``,
        ``position_closed_loop``), e.g. :func:`pneuid.tuning.sampled.predicted_responses`.
    progress : callable(done, total), optional
    x_op_m : float
        Operating point: the position the stage is held at [m] (0: mid-stroke).

    Returns
    -------
    (MeasuredFRF, dict of the written paths)

    Raises
    ------
    InputError
        The closed loop diverged on the simulator.
    """
    if controller is None:
        from pneuid.control.cascade import controller_for

        controller = controller_for(spec, plant)
    settings = QUICK if quick else FULL
    try:
        frf = measure_frequency_response(controller, plant, amplitude_N=amplitude_N, method=method, seed=seed,
                                         compiled=compiled, progress=progress, x_op_m=x_op_m, **settings)
    except FloatingPointError as exc:
        raise InputError(spec.name, None, f"the closed loop diverged on the simulator ({exc})") from None
    out = Path(out_dir)
    paths = dict(frf.save(out))
    models = linear_models or {}
    paths["bode_pressure"] = plot_pressure_loop(frf, out / "bode_pressure.png", models=models.get("pressure_loop"))
    paths["bode_position"] = plot_position_loop(frf, out / "bode_position.png", models=models.get("position_open_loop"),
                                                closed_loop_models=models.get("position_closed_loop"))
    return frf, paths
