"""Synthetic data for checking the fit: excitation commands, and runs simulated by a valve model itself.

``simulate_model_run`` simulates the *identification* model (the same compiled chamber model the
fit uses), so a fit of its output must give the model back exactly (to the solver's tolerance):
the check that the optimiser, the derivatives and the delay handling are right, separate from the
model mismatch a real (or the simulation plant's) log brings. ``plant_valve_model`` gives a valve
model close to the simulation plant's valves, a realistic truth for such checks.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
from scipy.optimize import nnls

from pneuid.config import R_AIR, VALVE_NAMES, PlantConfig
from pneuid.identify import basis
from pneuid.identify.chamber import Segment, kernel, segment_theta
from pneuid.identify.valve_model import U_MAX_V, ValveMap, ValveModel


def excitation(duration_s: float, dt: float, seed: int = 0, hold_s: tuple[float, float] = (0.02, 0.12),
               quiet_s: float = 0.06, p_full: float = 0.2, levels: int = 12) -> np.ndarray:
    """Valve commands (N, 4) [V] that excite every valve over its range, seeded.

    Each chamber runs its own random sequence of held segments (``hold_s`` long), mostly
    alternating fill (supply valve open, exhaust closed) and vent (the reverse), so that a valve
    opens with a pressure difference across it, sometimes both open or both closed. The levels of
    each valve are drawn without replacement from ``levels`` strata of 0.5–10 V (so a short run
    still covers the range), and a level is full scale with probability ``p_full`` (so the
    saturation is seen). All commands are zero for the first ``quiet_s`` (the run starts at rest).

    Parameters
    ----------
    duration_s, dt : float
        Length and sample time of the run [s].
    seed : int
        Seed of the random sequence.
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / dt))
    u = np.zeros((n, 4))
    k0 = int(round(quiet_s / dt))
    edges = np.linspace(0.5, U_MAX_V, levels + 1)
    queues: list[list[float]] = [[], [], [], []]

    def level(j: int) -> float:
        if rng.random() < p_full:
            return U_MAX_V
        if not queues[j]:
            queues[j] = list(rng.uniform(edges[:-1], edges[1:])[rng.permutation(levels)])
        return float(queues[j].pop())

    for c in range(2):
        k = k0
        mode = 1
        while k < n:
            hold = int(rng.integers(int(hold_s[0] / dt), int(hold_s[1] / dt) + 1))
            r = rng.random()
            # fill (0) and vent (1) alternate; now and then both open (2) or both closed (3)
            mode = 2 if r < 0.15 else 3 if r < 0.2 else (1 - mode if mode in (0, 1) else int(rng.integers(2)))
            u[k:k + hold, 2 * c] = level(2 * c) if mode in (0, 2) else 0.0
            u[k:k + hold, 2 * c + 1] = level(2 * c + 1) if mode in (1, 2) else 0.0
            k += hold
    return u


def _meta(p_supply: float, p_ambient: float, temperature: float, area: float, stroke: float, v0: float,
          blocked: bool) -> object:
    from pneuid.data import RunMeta

    return RunMeta(p_supply_Pa=p_supply, p_ambient_Pa=p_ambient, temperature_K=temperature, area_m2=area,
                   stroke_m=stroke, dead_volume_m3=v0, x_blocked_m=0.0 if blocked else None)


def simulate_model_run(model: ValveModel, commands: np.ndarray, dt: float, *, p0: tuple[float, float] | None = None,
                       area_m2: float = 2.6389378290154266e-4, stroke_m: float = 0.1, dead_volume_m3: float = 3.0e-6,
                       temperature_K: float | None = None, noise_Pa: float = 0.0, seed: int = 0,
                       x_m: np.ndarray | None = None, compiled: bool = True) -> object:
    """A logged run (:class:`pneuid.data.Run`) simulated by the identification model ``model`` itself.

    Parameters
    ----------
    model : ValveModel
        NL, delay and lag of the simulation.
    commands : ndarray (N, 4)
        Valve commands [V] (u1_in, u1_out, u2_in, u2_out).
    dt : float
        Sample time [s].
    p0 : (float, float), optional
        Initial chamber pressures [Pa]; default the ambient pressure of ``model``.
    area_m2, stroke_m, dead_volume_m3 : float
        Geometry written to the run's metadata and used for the volumes.
    temperature_K : float, optional
        Gas temperature (default: the model's).
    noise_Pa : float
        Standard deviation of white Gaussian noise added to the pressures [Pa].
    seed : int
        Seed of the noise.
    x_m : ndarray (N,), optional
        Piston position [m] for a free-piston run (the volumes follow it); None: blocked at 0.

    Returns
    -------
    pneuid.data.Run
    """
    from pneuid.data import Run

    commands = np.asarray(commands, dtype=float)
    n = commands.shape[0]
    temp = model.temperature_K if temperature_K is None else temperature_K
    meta = _meta(model.p_supply_Pa, model.p_ambient_Pa, temp, area_m2, stroke_m, dead_volume_m3, x_m is None)
    x = np.zeros(n) if x_m is None else np.asarray(x_m, dtype=float)
    v1, v2 = meta.volumes(x)  # type: ignore[attr-defined]
    dx = np.gradient(x, dt) if x_m is not None else np.zeros(n)
    p0 = p0 if p0 is not None else (model.p_ambient_Pa, model.p_ambient_Pa)
    d, m = model.degree
    kern = kernel(d, m, model.lag_s > 0, model.valves[0].variable, compiled)
    cols: dict[str, np.ndarray] = {"time_s": np.arange(n) * dt}
    for j, name in enumerate(VALVE_NAMES):
        cols[f"{name}_V"] = commands[:, j]
    rng = np.random.default_rng(seed)
    for c, vol, dvol in ((1, np.asarray(v1, float) * np.ones(n), area_m2 * dx), (2, np.asarray(v2, float) * np.ones(n), -area_m2 * dx)):
        seg = Segment(0, "sim", c, dt, commands[:, 2 * c - 2].copy(), commands[:, 2 * c - 1].copy(), np.zeros(n),
                      R_AIR * temp / vol, dvol / vol, vol, temp, model.p_supply_Pa, model.p_ambient_Pa)
        th, consts, nwin = segment_theta(model, seg, p0[c - 1])
        p = kern.residuals(seg, nwin, th, consts)
        if noise_Pa > 0:
            p = p + rng.normal(0.0, noise_Pa, n)
        cols[f"p{c}_Pa"] = p
    if x_m is not None:
        cols["x_m"] = x
    return Run(path=None, data=pd.DataFrame(cols), meta=meta)


def plant_valve_model(plant: PlantConfig, degree: tuple[int, int] = (3, 3), variable: str = "sqrt_ratio",
                      x_range: tuple[float, float] | None = None, grid: int = 81) -> ValveModel:
    """A valve model fitted (least squares on a grid, non-negative increments) to a plant's true steady flow.

    The maps use the plant's cracking and saturation voltages and its isothermal-equivalent flow
    (:func:`pneuid.models.plant.true_valve_flow`) between ambient and supply pressure; the delay
    is the plant's valve delay and the lag the mean valve lag. The model's ``fit`` record carries
    each map's error on the grid, RMS(q_map − q)/RMS(q) (``flow_error_rel``, relative), which
    ``fit-stage`` takes as the valve model's flow uncertainty.

    Parameters
    ----------
    plant : PlantConfig
    degree : (d, m)
    variable : str
        Pressure variable (see :mod:`pneuid.identify.basis`).
    x_range : (float, float), optional
        Range of the pressure variable (default: [0, σ at ambient/supply], or ambient to supply in Pa).
    grid : int
        Grid points per axis.
    """
    from pneuid.models.plant import true_valve_flow

    d, m = degree
    ps, pa = plant.p_supply, plant.p_ambient
    if x_range is None:
        x_range = (pa, ps) if variable == "pressure" else (0.0, float(np.sqrt(1.0 - pa / ps)))
    keep = np.array([not (variable == "sqrt_ratio" and k == 0) for i in range(d) for k in range(m + 1)])
    maps, errors = [], []
    for j, name in enumerate(VALVE_NAMES):
        v = plant.valves[j]
        supply = j % 2 == 0
        U, P = np.meshgrid(np.linspace(v.u_crack_V, v.u_sat_V, grid), np.linspace(pa * 1.001, ps * 0.999, grid))
        U, P = U.ravel(), P.ravel()
        q = np.abs(true_valve_flow(plant, j, U, P))
        fac, w = basis.pressure_feature(P, supply, variable, x_range[0], x_range[1], ps, pa, ps)
        X = basis.increment_columns(basis.unit_interval(U, v.u_crack_V, v.u_sat_V), w, d, m)
        X = X * np.broadcast_to(fac, P.shape)[:, None]
        scale = max(float(q.max()), 1e-12)
        coef = np.zeros(keep.size)
        coef[keep] = nnls(X[:, keep], q / scale)[0] * scale
        errors.append(float(np.sqrt(np.mean((X @ coef - q) ** 2)) / max(np.sqrt(np.mean(q * q)), 1e-300)))
        maps.append(ValveMap(name, v.u_crack_V, v.u_sat_V, pa, ps, basis.increments_to_coefficients(coef, d, m),
                             variable, x_range[0], x_range[1], ps, pa))
    lag = float(np.mean([v.lag_s for v in plant.valves]))
    return ValveModel(tuple(maps), plant.timing.valve_delay_s, lag, ps, pa,  # type: ignore[arg-type]
                      plant.conditions.temperature_K, fit={"flow_error_rel": errors})


def perturbed(model: ValveModel, seed: int = 0, floor: float = 0.15, transport_delay_s: float | None = None,
              lag_s: float | None = None) -> ValveModel:
    """A copy of ``model`` whose free increments are all at least ``floor`` × their mean (none on a bound).

    For recovery checks: a parameter on its bound cannot be recovered to a relative tolerance.
    The increments at σ = 0 of a ``sqrt_ratio`` map stay zero (they are fixed in a fit).
    """
    rng = np.random.default_rng(seed)
    d, m = model.degree
    maps = []
    for vm in model.valves:
        dl = basis.coefficients_to_increments(vm.coefficients).reshape(d, m + 1)
        free = np.ones_like(dl, dtype=bool)
        if vm.variable == "sqrt_ratio":
            free[:, 0] = False
        mean = float(dl[free].mean())
        dl = np.where(free, np.maximum(dl, floor * mean) * rng.uniform(0.9, 1.1, dl.shape), 0.0)
        maps.append(replace(vm, coefficients=basis.increments_to_coefficients(dl.ravel(), d, m)))
    return replace(model, valves=tuple(maps),
                   transport_delay_s=model.transport_delay_s if transport_delay_s is None else transport_delay_s,
                   lag_s=model.lag_s if lag_s is None else lag_s)


# --------------------------------------------------------------------------------------------------
# A free-piston run made by fit-stage's own model (docs/design.md §5.5)


def simulate_stage_model_run(valve: ValveModel, truth: dict[str, float], ext: pd.DataFrame, plant: PlantConfig,
                             *, p0: tuple[float, float] | None = None, noise_Pa: float = 0.0, noise_m: float = 0.0,
                             seed: int = 0, substeps: int = 4, controller: object,
                             x0_m: float | None = None) -> object:
    """A free-piston run simulated in closed loop by fit-stage's own model (:mod:`pneuid.identify.stage`).

    The check of ``fit_stage`` apart from model mismatch: fitting its output must give ``truth`` back.

    Parameters
    ----------
    valve : ValveModel
        The valve model (NL, delay τ, lag T) of the simulation, also the one the fit holds.
    truth : dict
        Every name of :data:`pneuid.identify.stage.GLOBAL_NAMES` → value (SI).
    ext : DataFrame
        The controller's exogenous inputs per sample (:func:`pneuid.sim.excite.stage_excitation`).
    plant : PlantConfig
        Geometry, conditions and sample time of the run, and what the controller is told.
    p0 : (float, float), optional
        Initial chamber pressures [Pa] (default: P_set in both).
    noise_Pa, noise_m : float
        Standard deviation of white noise on the pressures [Pa] and the position [m].
    seed : int
        Seed of the noise.
    substeps : int
        RK4 steps per sample (the fit must use the same).
    controller : Controller
        The closed loop's controller, e.g. :class:`pneuid.sim.excite.ExcitedCascade` (the identify
        layer does not import the simulator's controllers).
    x0_m : float, optional
        Initial position [m] (default: the first ``x_ref_m`` of ``ext``, else 0).

    Returns
    -------
    pneuid.data.Run
    """
    from pneuid.data import Run
    from pneuid.identify.stage import GLOBAL_NAMES, run_constants, stage_kernel

    ctrl = controller
    ts = plant.timing.ts_s
    n = len(ext)
    E = ext[list(ctrl.ext_names)].to_numpy(dtype=float)  # type: ignore[attr-defined]
    meta = _meta(valve.p_supply_Pa, valve.p_ambient_Pa, plant.conditions.temperature_K, plant.area,
                 plant.geometry.stroke_m, plant.geometry.dead_volume_m3, False)
    kern = stage_kernel(valve, substeps)
    step = kern.step_function()
    consts = run_constants(valve, meta, ts, substeps)
    p0 = p0 if p0 is not None else (plant.p_set, plant.p_set)
    # The step ignores the initial-state entries of θ (they set the state in StageKernel.run).
    if x0_m is None:
        x0_m = float(ext["x_ref_m"].iloc[0]) if "x_ref_m" in ext else 0.0
    th = np.array([truth[k] for k in GLOBAL_NAMES] + [*p0, x0_m, 0.0, 0.0, 0.0], dtype=float)
    f = ctrl.step_function(plant)  # type: ignore[attr-defined]
    thc = ctrl.parameters(plant)  # type: ignore[attr-defined]
    rng = np.random.default_rng(seed)
    z = np.zeros(10)
    z[0], z[1] = p0
    z[2] = z[4] = x0_m
    xc = np.asarray(ctrl.initial_state(plant, np.zeros(3)), dtype=float)  # type: ignore[attr-defined]
    shift = int(round(valve.transport_delay_s / (ts / substeps)))
    U = np.zeros((n, 4))
    Y = np.zeros((n, 3))
    for k in range(n):
        y = np.array([z[0] + truth["bias1_Pa"], z[1] + truth["bias2_Pa"], z[4]])
        y += np.r_[rng.normal(0.0, noise_Pa, 2) if noise_Pa > 0 else np.zeros(2),
                   rng.normal(0.0, noise_m) if noise_m > 0 else 0.0]
        Y[k] = y
        xcn, u, _ = f(xc, y, E[k], thc)
        xc = np.asarray(xcn).ravel()
        U[k] = np.clip(np.asarray(u).ravel(), 0.0, 10.0)
        if k == 0 and valve.lag_s > 0:
            z[6:10] = U[0]
        inp = np.zeros(kern.n_in)
        for j in range(substeps):
            src = (k * substeps + j - shift) // substeps
            inp[4 * j:4 * j + 4] = U[max(src, 0)]
        z = np.asarray(step(z, inp, th, consts)).ravel()
    cols: dict[str, np.ndarray] = {"time_s": np.arange(n) * ts}
    for j, name in enumerate(VALVE_NAMES):
        cols[f"{name}_V"] = U[:, j]
    cols["p1_Pa"], cols["p2_Pa"], cols["x_m"] = Y[:, 0], Y[:, 1], Y[:, 2]
    return Run(path=None, data=pd.DataFrame(cols), meta=meta)
