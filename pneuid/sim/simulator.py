"""Fixed-step closed-loop simulation of the nonlinear plant.

Per controller sample T_s the simulator (i) measures (sensor lag, bias, noise, encoder
quantisation), (ii) runs the controller's discrete step, (iii) clips the commands to 0–10 V and
pushes them into the valve-delay ring buffer, and (iv) integrates the plant with ``substeps`` RK4
steps, applying each valve's command as it was τ_d earlier (resolved to one sub-step). All four
stages are one CasADi Function, run over the samples with ``mapaccum`` and, when a C compiler is
present, compiled to native code (:mod:`pneuid.runtime.compile`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pandas as pd

from pneuid.config import VALVE_NAMES, PlantConfig
from pneuid.models.plant import N_RUNTIME, STATE_NAMES, Plant, build_plant, runtime_values, state_names
from pneuid.runtime.compile import compile_function
from pneuid.sim.interface import MEASUREMENT_NAMES, CommandSequence, Controller

U_MAX_V = 10.0
"""Command range of the valves: 0 … U_MAX_V [V]."""

CHUNK = 250
"""Samples per compiled ``mapaccum`` call (a run calls it repeatedly and shows progress; a small chunk stays in cache)."""
TAIL = 25
"""Samples per call for the tail of a run that is not a whole number of chunks."""

COMMAND_COLUMNS = tuple(f"{n}_V" for n in VALVE_NAMES)
TRUE_COLUMNS = ("true_p1_Pa", "true_p2_Pa", "true_xp_m", "true_vp_m_s", "true_xt_m", "true_vt_m_s")
LOGGED_NAMES = ("P1", "P2", "xp", "vp", "xt", "vt")
"""The plant states a run logs as :data:`TRUE_COLUMNS`."""
LOGGED_STATES = tuple(STATE_NAMES.index(n) for n in LOGGED_NAMES)
"""Their positions in the base layout (an option's states follow it, so these hold for every plant)."""


def delay_split(plant: PlantConfig) -> tuple[int, int]:
    """Valve delay τ_d as (whole samples N, sub-steps frac): τ_d ≈ (N + frac/substeps)·T_s."""
    n_sub = plant.timing.substeps
    d = int(round(plant.timing.valve_delay_s / (plant.timing.ts_s / n_sub)))
    return d // n_sub, d % n_sub


def delay_weights(plant: PlantConfig, n_buf: int) -> np.ndarray:
    """One-hot selection (n_buf + 1, substeps) of the command each sub-step sees, for a run-time delay.

    Column j picks from the command history [u[k − n_buf] … u[k]] the command of τ_d earlier,
    as the constant-delay simulator does (:func:`delay_split`); a product with it is exact.
    """
    n_full, frac = delay_split(plant)
    if n_full > n_buf - 1:
        raise ValueError(f"valve delay {plant.timing.valve_delay_s:g} s is beyond the simulator's "
                         f"{n_buf - 1} samples of delay buffer")
    w = np.zeros((n_buf + 1, plant.timing.substeps))
    w[n_buf - n_full, frac:] = 1.0
    w[n_buf - n_full - 1, :frac] = 1.0
    return w


def measure(plant: PlantConfig, xs: Any, noise: Any) -> Any:
    """Sensor model: lagged pressure + bias + noise (quantised with ``pressure_quantization_Pa``),
    quantised encoder on the table position."""
    s = plant.sensors
    names = state_names(plant)
    i1, i2, ix = names.index("pm1"), names.index("pm2"), names.index("xt")
    q = s.encoder_resolution_m
    p1 = xs[i1] + s.pressure_bias_Pa[0] + noise[0]
    p2 = xs[i2] + s.pressure_bias_Pa[1] + noise[1]
    qp = s.pressure_quantization_Pa
    if qp > 0:
        p1, p2 = qp * ca.floor(p1 / qp + 0.5), qp * ca.floor(p2 / qp + 0.5)
    x = q * ca.floor((xs[ix] + noise[2]) / q + 0.5) if q > 0 else xs[ix] + noise[2]
    return ca.vertcat(p1, p2, x)


def build_step(plant_model: Plant, controller: Controller, max_delay_samples: int | None = None,
               controller_plant: PlantConfig | None = None) -> ca.Function:
    """The closed loop over one sample as a CasADi Function.

    ``step(z, ext, noise, theta) -> (z_next, out)`` with z = [plant state, delay buffer,
    controller state] and out = [y (3), u (4), the true P1, P2, xp, vp, xt, vt at the sample, log].
    A run-time plant (``plant_model.runtime``) adds the input q = [plant parameters
    (:func:`~pneuid.models.plant.runtime_values`), :func:`delay_weights` by columns] and keeps
    ``max_delay_samples`` + 1 past commands, so the delay is an input too; its ``cfg`` holds
    placeholders, so the controller is built for ``controller_plant``.
    """
    cfg = plant_model.cfg
    ts, n_sub = cfg.timing.ts_s, cfg.timing.substeps
    runtime = plant_model.runtime
    if runtime:
        if max_delay_samples is None or controller_plant is None:
            raise ValueError("a run-time plant needs max_delay_samples and controller_plant")
        n_full, frac = max_delay_samples, 0
    else:
        n_full, frac = delay_split(cfg)
    n_buf = n_full + 1
    nxc = controller.n_state(ts)
    ctrl = controller.step_function(controller_plant if runtime else cfg)
    n_theta = ctrl.size1_in(3)

    n_state = plant_model.n_state
    z = ca.MX.sym("z", n_state + 4 * n_buf + nxc)
    ext = ca.MX.sym("ext", controller.n_ext)
    noise = ca.MX.sym("noise", 3)
    theta = ca.MX.sym("theta", n_theta)
    q = ca.MX.sym("q", N_RUNTIME + (n_buf + 1) * n_sub if runtime else 0)
    xs = z[:n_state]
    buf = ca.reshape(z[n_state:n_state + 4 * n_buf], 4, n_buf)
    xc = z[n_state + 4 * n_buf:]

    y = measure(cfg, xs, noise)
    xc_next, u, log = ctrl(xc, y, ext, theta)
    u = ca.fmin(ca.fmax(u, 0.0), U_MAX_V)
    hist = ca.horzcat(buf, u)  # columns u[k-n_buf] … u[k]
    x = xs
    if runtime:
        qp = q[:N_RUNTIME]
        applied = ca.mtimes(hist, ca.reshape(q[N_RUNTIME:], n_buf + 1, n_sub))  # column j: sub-step j's command
        for j in range(n_sub):
            x = plant_model.substep(x, applied[:, j], qp)
    else:
        newer, older = hist[:, -1 - n_full], hist[:, -2 - n_full]
        for j in range(n_sub):
            x = plant_model.substep(x, newer if j >= frac else older)
    z_next = ca.vertcat(x, ca.vec(hist[:, 1:]), xc_next)
    out = ca.vertcat(y, u, xs[[plant_model.index(n) for n in LOGGED_NAMES]], log)
    if runtime:
        return ca.Function("closed_loop_step", [z, ext, noise, theta, q], [z_next, out])
    return ca.Function("closed_loop_step", [z, ext, noise, theta], [z_next, out])


_RUNS: dict[tuple[Plant, str, bool, int, int | None, PlantConfig | None], tuple[ca.Function, bool]] = {}


def _chunk_function(plant_model: Plant, controller_key: str, controller: Controller, compiled: bool,
                    length: int = CHUNK, max_delay_samples: int | None = None,
                    controller_plant: PlantConfig | None = None) -> tuple[ca.Function, bool]:
    # Keyed by Controller.structure_key, not the instance: everything compiled into the graph is in
    # the key (gains passed as theta are not), so equal keys may share one compiled function.
    key = (plant_model, controller_key, compiled, length, max_delay_samples, controller_plant)
    if key not in _RUNS:
        _RUNS[key] = _build_chunk_function(plant_model, controller_key, controller, compiled, length,
                                           max_delay_samples, controller_plant)
    return _RUNS[key]


def _build_chunk_function(plant_model: Plant, controller_key: str, controller: Controller, compiled: bool,
                          length: int, max_delay_samples: int | None = None,
                          controller_plant: PlantConfig | None = None) -> tuple[ca.Function, bool]:
    step = build_step(plant_model, controller, max_delay_samples, controller_plant)
    acc = step.mapaccum("closed_loop_run", length)
    # theta (and q) are the same at every sample: take them once and repeat them inside.
    z = ca.MX.sym("z", step.size1_in(0))
    ext = ca.MX.sym("ext", step.size1_in(1), length)
    noise = ca.MX.sym("noise", 3, length)
    theta = ca.MX.sym("theta", step.size1_in(3))
    if plant_model.runtime:
        q = ca.MX.sym("q", step.size1_in(4))
        zs, outs = acc(z, ext, noise, ca.repmat(theta, 1, length), ca.repmat(q, 1, length))
        run = ca.Function(f"pneuid_{controller_key}_q{max_delay_samples}_{length}", [z, ext, noise, theta, q],
                          [zs[:, -1], outs])
        return compile_function(run, compiled)
    zs, outs = acc(z, ext, noise, ca.repmat(theta, 1, length))
    name = f"pneuid_{controller_key}_{length}"
    run = ca.Function(name, [z, ext, noise, theta], [zs[:, -1], outs])
    return compile_function(run, compiled)


@dataclass
class SimResult:
    """Time series of one simulated run (at the controller rate).

    Attributes
    ----------
    frame : pandas.DataFrame
        ``time_s``; the exogenous inputs; measured ``p1_Pa``, ``p2_Pa``, ``x_m``; the commands
        ``u1_in_V`` … ``u2_out_V``; the true plant signals ``true_*``; the controller's logs.
    plant : PlantConfig
    blocked : bool
    native : bool
        Whether the compiled (native) simulator ran.
    meta : dict
    """

    frame: pd.DataFrame
    plant: PlantConfig
    blocked: bool
    native: bool
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def timepts(self) -> np.ndarray:
        return self.frame["time_s"].to_numpy()

    def to_frame(self) -> pd.DataFrame:
        return self.frame.copy()

    def to_run(self, decimate: int = 1) -> Any:
        """The measured signals as a logged :class:`pneuid.data.Run` (the file contract of docs/design.md §3.1).

        The contract has one piston area and dead volume: a single-rod plant (docs/design.md §4.7.6)
        writes the annulus π/4·(bore² − rod²) and chamber 1's dead volume.
        """
        from pneuid.data import Run, RunMeta

        cols = ["time_s", *COMMAND_COLUMNS, "p1_Pa", "p2_Pa"] + ([] if self.blocked else ["x_m"])
        df = self.frame[cols].iloc[::decimate].reset_index(drop=True)
        g, c = self.plant.geometry, self.plant.conditions
        meta = RunMeta(p_supply_Pa=self.plant.p_supply, p_ambient_Pa=self.plant.p_ambient,
                       temperature_K=c.temperature_K, area_m2=g.area_m2, stroke_m=g.stroke_m,
                       dead_volume_m3=g.dead_volume_m3,
                       x_blocked_m=float(self.meta.get("x0_m", 0.0)) if self.blocked else None)
        return Run(path=None, data=df, meta=meta)

    def save(self, path: str | Path) -> Path:
        """Write the whole frame as CSV, atomically."""
        from pneuid.io import atomic_open

        with atomic_open(path) as fh:
            self.frame.to_csv(fh, index=False, float_format="%.10g")
        return Path(path)


def simulate(
    controller: Controller,
    ext: np.ndarray | pd.DataFrame,
    plant: PlantConfig | None = None,
    *,
    blocked: bool = False,
    x0_m: float = 0.0,
    p0_Pa: tuple[float, float] | None = None,
    u0_V: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    seed: int = 0,
    noise: bool = True,
    compiled: bool = True,
    progress: Callable[[int, int], None] | None = None,
    max_delay_s: float | None = None,
) -> SimResult:
    """Simulate the plant in closed loop with ``controller`` for ``len(ext)`` samples.

    Parameters
    ----------
    controller : Controller
        The discrete controller (or :class:`CommandSequence` for open-loop commands).
    ext : array_like, shape (N, n_ext) or DataFrame with ``controller.ext_names`` columns
        Exogenous inputs per sample k (time k·T_s).
    plant : PlantConfig, optional
        The simulation plant (defaults of docs/design.md §4).
    blocked : bool
        Piston held at ``x0_m`` (valve-bench run).
    x0_m : float
        Initial piston and table position x(0) [m].
    p0_Pa : (float, float), optional
        Initial chamber pressures [Pa abs]; default P_set in both.
    u0_V : 4 floats
        Commands assumed before t = 0 (fill the delay buffer) [V].
    seed : int
        Seed of the sensor noise.
    noise : bool
        Sensor noise on (bias, lag and quantisation stay).
    compiled : bool
        Use the natively compiled simulator when a C compiler is present.
    progress : callable(done, total), optional
        Called after each chunk of samples.
    max_delay_s : float, optional
        Run the plant's parameters of :data:`~pneuid.models.plant.RUNTIME_FIELDS` (and each
        valve's C_max and lag) and the valve delay τ_d ≤ ``max_delay_s`` [s] as inputs of the
        compiled simulator instead of constants: every plant of one structure then shares one
        compiled function (a sweep over plants); the result is the same to rounding.

    Returns
    -------
    SimResult
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.controller(controller), checks.instance(plant, (PlantConfig, type(None)), "plant")
    checks.finite(x0_m, "x0_m"), checks.finite(p0_Pa, "p0_Pa", positive=True), checks.finite(u0_V, "u0_V")
    cfg = plant or PlantConfig()
    if isinstance(ext, pd.DataFrame):
        ext = controller.complete_ext(ext, cfg)
        fill = {k: v for k, v in controller.ext_defaults.items() if k not in ext.columns}
        ext = ext.assign(**fill) if fill else ext
        missing = [c for c in controller.ext_names if c not in ext.columns]
        if missing:
            raise ValueError(f"exogenous inputs lack columns {missing}")
        ext_frame = ext[list(controller.ext_names)]
        ext_arr = ext_frame.to_numpy(dtype=float)
    else:
        ext_arr = np.asarray(ext, dtype=float).reshape(len(ext), -1) if len(ext) else np.zeros((0, controller.n_ext))
    n = ext_arr.shape[0]
    if n < 1 or ext_arr.shape[1] != controller.n_ext:
        raise ValueError(f"ext must have shape (N >= 1, {controller.n_ext}), got {ext_arr.shape}")
    if not np.all(np.isfinite(ext_arr)):
        raise ValueError("ext contains NaN or infinite values")

    runtime = max_delay_s is not None
    model = build_plant(cfg, blocked, runtime)
    ts = cfg.timing.ts_s
    n_full, _ = delay_split(cfg)
    n_max = None
    q: tuple[np.ndarray, ...] = ()
    ctrl_plant = controller.step_plant(cfg) if runtime else None
    if runtime:
        n_max = delay_split(cfg.with_changes(timing={"valve_delay_s": max(float(max_delay_s), 0.0)}))[0]
        q = (np.concatenate([runtime_values(cfg), delay_weights(cfg, n_max + 1).ravel(order="F")]),)
        n_full = n_max
    p0 = p0_Pa if p0_Pa is not None else (cfg.p_set, cfg.p_set)
    xs0 = model.initial_state(p0[0], p0[1], x0_m, u0_V, plant=cfg)
    buf0 = np.tile(np.asarray(u0_V, dtype=float), n_full + 1)
    theta = controller.parameters(cfg)

    rng = np.random.default_rng(seed)
    s = cfg.sensors
    nz = np.zeros((3, n))
    if noise:
        nz[0] = rng.normal(0.0, s.pressure_noise_Pa, n)
        nz[1] = rng.normal(0.0, s.pressure_noise_Pa, n)
        if s.encoder_noise_m > 0:
            nz[2] = rng.normal(0.0, s.encoder_noise_m, n)
    y0 = np.array([xs0[model.index("pm1")] + s.pressure_bias_Pa[0] + nz[0, 0],
                   xs0[model.index("pm2")] + s.pressure_bias_Pa[1] + nz[1, 0], x0_m])
    if s.pressure_quantization_Pa > 0:
        y0[:2] = s.pressure_quantization_Pa * np.floor(y0[:2] / s.pressure_quantization_Pa + 0.5)
    xc0 = np.asarray(controller.initial_state(cfg, y0), dtype=float).ravel()
    z = np.concatenate([xs0, buf0, xc0])

    key = controller.structure_key(cfg)
    run, native = _chunk_function(model, key, controller, compiled, CHUNK, n_max, ctrl_plant)
    tail_run = None
    outs = []
    start = 0
    while start < n:
        # Whole chunks, then short ones for the tail, so at most TAIL − 1 samples are padding.
        length = CHUNK if n - start >= CHUNK else TAIL
        if length == TAIL and tail_run is None:
            tail_run, _ = _chunk_function(model, key, controller, compiled, TAIL, n_max, ctrl_plant)
        f = run if length == CHUNK else tail_run
        stop = min(start + length, n)
        m = stop - start
        e = np.empty((controller.n_ext, length))
        w = np.zeros((3, length))
        e[:, :m] = ext_arr[start:stop].T
        e[:, m:] = e[:, [m - 1]]  # padding repeats the last input; its samples are discarded
        w[:, :m] = nz[:, start:stop]
        z_end, out = f(z, e, w, theta, *q)
        outs.append(np.asarray(out)[:, :m])
        z = np.asarray(z_end).ravel()
        start = stop
        if progress is not None and (length == CHUNK or stop == n):
            progress(stop, n)
    out = np.hstack(outs).T
    # a diverged loop is an error naming the state, not a result (a FloatingPointError, as below)
    checks.simulation_state({"time_s": np.arange(n) * ts, **{c: out[:, 7 + i] for i, c in enumerate(TRUE_COLUMNS)}}, cfg)
    if not np.all(np.isfinite(out)):
        raise FloatingPointError("the simulation diverged (NaN or infinite values); check the plant and controller")

    cols: dict[str, Any] = {"time_s": np.arange(n) * ts}
    for i, name in enumerate(controller.ext_names):
        if name not in COMMAND_COLUMNS:
            cols[name] = ext_arr[:, i]
    for i, name in enumerate(MEASUREMENT_NAMES):
        cols[name] = out[:, i]
    for i, name in enumerate(COMMAND_COLUMNS):
        cols[name] = out[:, 3 + i]
    for i, col in enumerate(TRUE_COLUMNS):
        cols[col] = out[:, 7 + i]
    for i, name in enumerate(controller.log_names):
        cols[name] = out[:, 7 + len(TRUE_COLUMNS) + i]
    meta = {"seed": seed, "x0_m": x0_m, "p0_Pa": list(p0), "controller": type(controller).__name__}
    return SimResult(pd.DataFrame(cols), cfg, blocked, native, meta)


def simulate_commands(commands: np.ndarray, plant: PlantConfig | None = None, **kw: Any) -> SimResult:
    """Open-loop run: ``commands`` is (N, 4) valve commands [V] in the order u1_in, u1_out, u2_in, u2_out."""
    return simulate(CommandSequence(), commands, plant, **kw)
