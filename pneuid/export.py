"""Export a tuned cascade for a real-time target: plain coefficients (JSON) and self-contained C.

``pneuid export controller.toml --out DIR`` (:func:`export_controller`) writes these files:

``controller.json``
    Every number the discrete controller uses, in a plain layout: the sample time; per loop
    (position, pressure1, pressure2) the discrete C_fb as second-order sections (and the
    state-space realisation the C code runs); the dead-time compensator (type, K, ε,
    a = e^{−εT_s}, K·b, buffer length N_n); the feedforward gains; the constants of the force
    split (7) and of (8); the velocity-filter coefficient; and the valve inverse NL⁻¹ (the plant's
    ISO 6358 valve parameters and the bisection count, or the fitted valve polynomial).
``pneuid_controller.c``, ``pneuid_controller.h``
    The whole discrete step of :meth:`pneuid.control.cascade.CascadeController.step_function`
    (with NL⁻¹ unrolled) as CasADi-generated C, plus a small hand-written wrapper with a fixed
    API (``pneuid_ctrl_init``, ``pneuid_ctrl_step``) that keeps the controller state in a struct,
    preallocates every work array there (no dynamic allocation) and clips the commands to
    0–10 V as the simulator does.
``README.md``
    How to compile and call it.
``vectors.csv``, ``main.c``, ``pneuid_controller.fmu``
    Test vectors of a scan, the C program that replays them against the exported step, and an
    FMI 2.0 co-simulation FMU of the same step (:mod:`pneuid.export_target`).

The generated C evaluates the same expression graph, operation by operation, as CasADi's
virtual machine evaluates the Python controller, so compiled with IEEE-conforming flags (no
``-ffast-math``, ``-ffp-contract=off``) it reproduces the Python controller's outputs to the last
bit or within a few units in the last place (``tests/test_export.py`` replays a logged scan).
"""

from __future__ import annotations

import inspect
import json
import math
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.signal

from pneuid import __version__
from pneuid import export_target as target
from pneuid.config import R_AIR, VALVE_NAMES, PlantConfig
from pneuid.control.blocks import DiscreteSS
from pneuid.control.cascade import (
    MASS_ESTIMATE_STATES,
    PREVIEW_COLUMNS,
    CascadeController,
    CascadeSpec,
    LoopGains,
    PredictorSpec,
    controller_for,
)
from pneuid.control.inverse import PlantValveInverse
from pneuid.control.predictors import DiscreteCompensator
from pneuid.errors import InputError, PneuidError
from pneuid.io import output_set, write_json, write_text
from pneuid.runtime.compile import compiler
from pneuid.sim.interface import MEASUREMENT_NAMES

__all__ = [
    "C_FUNCTION",
    "C_NAME",
    "EXPORT_FORMAT",
    "EXPORT_VERSION",
    "ExportResult",
    "U_MAX_V",
    "U_MIN_V",
    "describe_controller",
    "export_controller",
    "generate_c",
    "second_order_sections",
]

EXPORT_FORMAT = "pneuid.controller_export"
"""Value of the ``format`` key of ``controller.json``."""
EXPORT_VERSION = 1
"""Version of the ``controller.json`` layout."""
C_NAME = "pneuid_controller"
"""Base name of the generated C source and header."""
C_FUNCTION = "pneuid_cascade"
"""Name of the CasADi-generated step function inside the C source."""
U_MIN_V, U_MAX_V = 0.0, 10.0
"""Command range the wrapper clips to, as the simulator does [V]."""
COMMAND_NAMES = tuple(f"{n}_V" for n in VALVE_NAMES)

SOS_FORM = {
    "layout": "each row is [b0, b1, b2, a0, a1, a2] with a0 = 1 (scipy.signal 'sos' layout)",
    "transfer_function": "C(z) = prod_k (b0k + b1k z^-1 + b2k z^-2) / (a0k + a1k z^-1 + a2k z^-2); "
                         "the overall gain is in the first section",
    "structure": "direct form II transposed, sections in series in the listed order; per section: "
                 "y = b0*x + s1; s1 = b1*x - a1*y + s2; s2 = b2*x - a2*y (scipy.signal.sosfilt)",
    "note": "an equivalent realisation of the same C_fb(z); the C step function runs the state-space "
            "realisation given beside it (state_space), so its state is not the DF2T state",
}


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_controller` wrote.

    Attributes
    ----------
    out_dir : Path
        The target folder.
    json_path, c_path, h_path, readme_path : Path
        The four files.
    vectors_path, main_path, fmu_path : Path or None
        ``vectors.csv``, ``main.c`` and the FMU (:mod:`pneuid.export_target`), when written.
    notes : tuple of str
        What was not written and why (e.g. no C compiler for the FMU).
    n_state : int
        Length of the controller state (``PNEUID_CTRL_NX`` in the header).
    work : dict
        Work-array sizes of the generated step function (``sz_arg``, ``sz_res``, ``sz_iw``, ``sz_w``).
    description : dict
        The content of ``controller.json``.
    """

    out_dir: Path
    json_path: Path
    c_path: Path
    h_path: Path
    readme_path: Path
    n_state: int
    work: dict[str, int] = field(default_factory=dict)
    description: dict[str, Any] = field(default_factory=dict, repr=False)
    vectors_path: Path | None = None
    main_path: Path | None = None
    fmu_path: Path | None = None
    notes: tuple[str, ...] = ()

    @property
    def files(self) -> tuple[Path, ...]:
        """The written files: JSON, C source, header, README, then the test vectors, main.c and the FMU."""
        extra = tuple(p for p in (self.vectors_path, self.main_path, self.fmu_path) if p is not None)
        return (self.json_path, self.c_path, self.h_path, self.readme_path, *extra)


# --------------------------------------------------------------------------- coefficients
def second_order_sections(system: DiscreteSS) -> np.ndarray:
    """Second-order sections of a single-input single-output discrete system.

    Parameters
    ----------
    system : DiscreteSS
        The discrete C_fb (any order; proper).

    Returns
    -------
    numpy.ndarray, shape (n_sections, 6)
        Rows ``[b0, b1, b2, 1, a1, a2]`` in powers of z⁻¹ (scipy's ``sos`` layout, direct form II
        transposed in :func:`scipy.signal.sosfilt`); the overall gain sits in the first section.
        A static gain gives one section ``[D, 0, 0, 1, 0, 0]``.

    Raises
    ------
    ValueError
        If the system is not single-input single-output.
    """
    if system.n_inputs != 1 or system.n_outputs != 1:
        raise ValueError("second-order sections need a single-input single-output system")
    if system.n_states == 0:
        return np.array([[float(system.D[0, 0]), 0.0, 0.0, 1.0, 0.0, 0.0]])
    d = float(system.D[0, 0])
    if d != 0.0:
        # Poles and zeros straight from the realisation (eigenvalues of A and of A − B C/D): no
        # polynomial root finding, so the integrator pole stays at z = 1 and the sections match
        # C_fb to ~1e-12 even near DC.
        poles = np.linalg.eigvals(system.A)
        zeros = np.linalg.eigvals(system.A - system.B @ system.C / d)
        sos = scipy.signal.zpk2sos(zeros, poles, d)
    else:
        num, den = scipy.signal.ss2tf(system.A, system.B, system.C, system.D)
        num = np.atleast_1d(np.asarray(num, dtype=float).ravel())
        den = np.atleast_1d(np.asarray(den, dtype=float).ravel())
        # Same length, descending powers of z; dividing by z^n makes them powers of z^-1.
        num = np.concatenate([np.zeros(len(den) - len(num)), num])
        sos = scipy.signal.tf2sos(num / den[0], den / den[0])
    return np.asarray(sos, dtype=float)


def _ss_dict(d: DiscreteSS) -> dict[str, Any]:
    return {"A": d.A.tolist(), "B": d.B.tolist(), "C": d.C.tolist(), "D": d.D.tolist(),
            "equations": "x[k+1] = A x[k] + B e[k]; out[k] = C x[k] + D e[k]"}


def _gains_dict(g: LoopGains) -> dict[str, Any]:
    d: dict[str, Any] = {"kp": g.kp, "ki": g.ki}
    if g.lead_f_hz:
        d["lead"] = {"f_hz": g.lead_f_hz, "phase_deg": g.lead_phase_deg}
    if g.notches:
        d["notches"] = [{"f_hz": f, "depth_db": dd, "zeta": z} for f, dd, z in g.notches]
    return d


def _loop_dict(g: LoopGains, d: DiscreteSS, signal_in: str, signal_out: str) -> dict[str, Any]:
    sos = second_order_sections(d)
    return {
        "input": signal_in,
        "output": signal_out,
        "continuous": _gains_dict(g),
        "discretisation": "PI: zero-order hold; lead and notches: Tustin prewarped at their centre frequency",
        "n_sections": int(sos.shape[0]),
        "sos": sos.tolist(),
        "state_space": _ss_dict(d),
    }


def _predictor_dict(p: PredictorSpec, comp: DiscreteCompensator, ts: float) -> dict[str, Any]:
    out: dict[str, Any] = {"type": p.type, "buffer_length": int(comp.buffer_length)}
    if p.type == "none":
        out["equations"] = "y_fb[k] = P_m[k] (no correction)"
        return out
    f = comp.filter
    K, eps = (p.K, p.eps_rad_s) if p.type == "msp" else (1.0, 0.0)
    out.update({
        "K": K, "eps_rad_s": eps, "tau_n_s": p.tau_n_s,
        "taps": [[int(n), float(g)] for n, g in comp.taps],
        "filter": {"A": f.A.tolist(), "B": f.B.tolist(), "C": f.C.tolist()},
    })
    if f.n_states == 1:
        out["a"] = float(f.A[0, 0])
        out["K_b"] = float(f.B[0, 0] * f.C[0, 0])
        out["equations"] = ("w[k+1] = a*w[k] + K_b*(u[k] - u[k-N_n]); y_fb[k] = P_m[k] + w[k]; "
                            "u = Pdot_cmd (the whole pressure-derivative command; with a previewed model "
                            "feedforward its feedback part Pdot_fb, see feedforward.predictor_input); "
                            "a = exp(-eps*T_s), K_b = K*(-expm1(-eps*T_s)/eps) (K*T_s at eps = 0), "
                            "N_n = buffer_length = tau_n/T_s")
    return out


def _valve_inverse_dict(ctrl: CascadeController, spec: CascadeSpec, plant: PlantConfig,
                        source: str | Path | None) -> dict[str, Any]:
    inv = ctrl.valve_inverse
    common = {
        "function": "(mdot_ref [kg/s], P_m [Pa]) -> (u_in, u_out) [V] per chamber; mdot_ref > 0 opens the "
                    "supply valve (exhaust parked), mdot_ref < 0 the exhaust valve (supply parked)",
        "valve_order": list(VALVE_NAMES),
    }
    if inv is None or isinstance(inv, PlantValveInverse):
        inv = inv or PlantValveInverse(plant)
        cfg = inv.plant
        c = cfg.conditions
        return {
            **common,
            "model": "plant",
            "description": "the simulation plant's own ISO 6358 valve law (perfect knowledge of the valves), "
                           "inverted by bisection on [u_crack, u_sat] unrolled in the step function",
            "bisection_iterations": int(inv.iterations),
            "command_resolution_V": [(v.u_sat_V - v.u_crack_V) / 2 ** inv.iterations for v in cfg.valves],
            "law": {
                "opening": "lam = clip((u - u_crack)/(u_sat - u_crack), 0, 1); s = (1 - kappa)*lam + kappa*lam^2",
                "conductance": "C = c_max*s; critical ratio b = b0 - b1*s",
                "flow": "q = n * rho0*sqrt(T0/T) * C * p_up * phi(r), r = p_down/p_up; "
                        "phi = sqrt(1 - z^2) * min(1, (1 - r)/(1 - r_lam)), "
                        "z = max((min(r, r_lam) - b)/(1 - b), 0)",
                "supply_valve": "p_up = P_supply, p_down = P_m",
                "exhaust_valve": "p_up = P_m, p_down = P_ambient",
                "bisection": "lo = u_crack, hi = u_sat; repeat: mid = (lo+hi)/2; if q(mid) < q_wanted: lo = mid "
                             "else hi = mid; u = (lo+hi)/2",
                "saturation": "q_wanted >= q(u_sat) gives 10 V; q_wanted <= 0 gives u_crack",
                "parked_command": "u_crack of the valve that should not flow",
            },
            "constants": {"p_supply_Pa": cfg.p_supply, "p_ambient_Pa": cfg.p_ambient,
                          "temperature_K": c.temperature_K, "polytropic_n": c.polytropic_n,
                          "laminar_ratio": cfg.timing.laminar_ratio, "rho0_kg_m3": 1.185, "T0_K": 293.15},
            "valves": [{"name": n, "c_max_m3_s_Pa": v.c_max_m3_s_Pa, "u_crack_V": v.u_crack_V,
                        "u_sat_V": v.u_sat_V, "progressivity": v.progressivity, "b0": v.b0, "b1": v.b1}
                       for n, v in zip(VALVE_NAMES, cfg.valves)],
        }
    out: dict[str, Any] = {**common, "model": "fitted", "file": spec.valve_model}
    if source is not None and not Path(spec.valve_model).is_absolute():
        out["file"] = str(Path(source).parent / spec.valve_model)
    to_dict = getattr(inv, "to_dict", None)
    if callable(to_dict):
        data = dict(to_dict())
        data.pop("fit", None)
        out["description"] = ("the identified valve polynomial (pneuid fit-valve), inverted by bisection "
                              "then Newton steps, unrolled in the step function")
        out["polynomial"] = data
    try:
        params = inspect.signature(inv.commands_function).parameters
        for name in ("bisections", "newton"):
            if name in params and params[name].default is not inspect.Parameter.empty:
                out[name] = params[name].default
    except (TypeError, ValueError):  # pragma: no cover - builtins without a signature
        pass
    return out


def _feedforward_dict(spec: CascadeSpec, plant: PlantConfig) -> dict[str, Any]:
    """The feedforward section: the paper's (9), or the model feedforward with its preview."""
    A, M = plant.geometry.area_m2, plant.geometry.mass_kg
    ff = spec.model_feedforward
    if ff is None:
        return {
            "enabled": spec.feedforward,
            "model": "paper",
            "force_gain_kg": M,
            "pdot_gain_kg_m2": M / (2 * A),
            "equations": "f_ref = f_fb + M*a_ref + f_exc; Pdot1_ff = (M/(2A))*j_ref = -Pdot2_ff (9) "
                         "(the M terms only when enabled)",
        }
    ts = spec.ts_s
    return {
        "enabled": True,
        "model": "model",
        "terms": list(ff.terms),
        "preview_s": ff.preview_s,
        "preview_samples": ff.preview_samples(ts),
        "preview_inputs": list(PREVIEW_COLUMNS),
        "coefficients": {
            "M_kg": ff.mass_kg if "inertia" in ff.terms else 0.0,
            "c_N_s_m": ff.viscous_N_s_m if "viscous" in ff.terms else 0.0,
            "F_c_N": ff.coulomb_N if "coulomb" in ff.terms else 0.0,
            "v_c_m_s": ff.coulomb_velocity_m_s,
            "n": ff.polytropic_n if "air_spring" in ff.terms else 0.0,
            "air_spring": 1.0 if "air_spring" in ff.terms else 0.0,
            "p_set_Pa": plant.p_set, "A_m2": A,
        },
        "equations": (
            "r = (x_ref, v_ref, a_ref, j_ref) at t; r+ = the *_pre inputs, the reference preview_s ahead; "
            "f(r) = M*a + c*v + F_c*tanh(v/v_c); fdot(r) = M*j + c*a + F_c*(1 - tanh(v/v_c)^2)*a/v_c; "
            "f_ref = f_fb + f(r) + f_exc; s_i = +1, -1 for chamber 1, 2; "
            "Pd_i(r) = P_set + s_i*f(r)/(2A); V_i(x) as in mass_flow; "
            "Pdot_i_ff = s_i*fdot(r+)/(2A) + n*Pd_i(r+)*s_i*A*v+/V_i(x+) - air_spring*Pd_i(r)*s_i*A*v/V_i(x)"),
        "predictor_input": "Pdot_i_fb (the feedback part of Pdot_i_cmd) when preview_samples > 0, "
                           "else the whole Pdot_i_cmd",
        **({"mass_estimate": {**ff.mass_estimate.to_dict(),
                              "equations": "recursive least squares of M in H[A(P1_m - P2_m)] - c*sH[x_m] "
                                           "- F_c*tanh(sH[x_m]/v_c) = M*s^2H[x_m], H = w^2/(s + w)^2 "
                                           "(bilinear); M_hat replaces M in f(r) and fdot(r) "
                                           "(docs/design.md §9.7)"}} if ff.mass_estimate is not None else {}),
    }


def _state_layout(spec: CascadeSpec, ts: float) -> list[dict[str, Any]]:
    parts = [("position C_fb", spec.position.block().discrete(ts).n_states),
             ("pressure1 C_fb", spec.pressure[0].block().discrete(ts).n_states),
             ("pressure2 C_fb", spec.pressure[1].block().discrete(ts).n_states),
             ("pressure1 predictor [w, u[k-1] .. u[k-N_n]]", spec.predictor[0].compensator().discrete(ts).n_states),
             ("pressure2 predictor [w, u[k-1] .. u[k-N_n]]", spec.predictor[1].compensator().discrete(ts).n_states),
             ("previous encoder reading x_m[k-1] [m]", 1),
             ("filtered velocity v_est[k-1] [m/s]", 1)]
    if spec.model_feedforward is not None and spec.model_feedforward.mass_estimate is not None:
        parts.append(("mass estimate [filter of x_m (2), filter of f_hat (2), M_hat [kg], P [s^4/m^2]]",
                      MASS_ESTIMATE_STATES))
    out, off = [], 0
    for name, n in parts:
        out.append({"part": name, "offset": off, "size": int(n)})
        off += n
    return out


def _initial_map(ctrl: CascadeController, plant: PlantConfig) -> tuple[np.ndarray, np.ndarray]:
    """(x0, G) with initial_state(y0) = x0 + G y0; raises if the controller's initial state is not affine."""
    x0 = np.asarray(ctrl.initial_state(plant, np.zeros(3)), dtype=float).ravel()
    G = np.column_stack([np.asarray(ctrl.initial_state(plant, np.eye(3)[j]), dtype=float).ravel() - x0
                         for j in range(3)])
    probe = np.array([2.0e5, 3.0e5, 0.0123])
    want = np.asarray(ctrl.initial_state(plant, probe), dtype=float).ravel()
    if not np.allclose(x0 + G @ probe, want, rtol=1e-14, atol=0.0):
        raise PneuidError("the controller's initial state is not affine in the first measurement; "
                          "pneuid_ctrl_init cannot be generated")
    return x0, G


def describe_controller(spec: CascadeSpec, plant: PlantConfig, controller: CascadeController | None = None,
                        source: str | Path | None = None) -> dict[str, Any]:
    """The plain-coefficient description written to ``controller.json``.

    Parameters
    ----------
    spec : CascadeSpec
        The controller file's content.
    plant : PlantConfig
        Supplies M, A, P_set, R·T, V0, the stroke and (for ``valve_model = "plant"``) the valve law.
    controller : CascadeController, optional
        The resolved controller (default: :func:`~pneuid.control.cascade.controller_for`).
    source : path, optional
        The controller file (recorded; resolves a relative ``valve_model``).

    Returns
    -------
    dict
        JSON-ready; see the module docstring and the README the export writes.
    """
    ctrl = controller or controller_for(spec, plant, source)
    ts = spec.ts_s
    g, c = plant.geometry, plant.conditions
    A, M = g.area_m2, g.mass_kg
    cx = spec.position.block().discrete(ts)
    cp = [gp.block().discrete(ts) for gp in spec.pressure]
    pr = [p.compensator().discrete(ts) for p in spec.predictor]
    a_v = math.exp(-2 * math.pi * spec.velocity_filter_hz * ts)
    x0, G = _initial_map(ctrl, plant)
    loops: dict[str, Any] = {
        "position": _loop_dict(spec.position, cx, "e_x = x_ref - x_m [m]", "f_fb [N]"),
    }
    for i in (0, 1):
        d = _loop_dict(spec.pressure[i], cp[i], f"e_P{i + 1} = P{i + 1}_ref - y_fb{i + 1} [Pa]",
                       f"Pdot{i + 1}_fb [Pa/s]")
        d["predictor"] = _predictor_dict(spec.predictor[i], pr[i], ts)
        loops[f"pressure{i + 1}"] = d
    return {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "generator": {"pneuid": __version__, "casadi": ca.__version__},
        "controller": {"name": spec.name, "structure": spec.structure, "key": spec.key(),
                       "source": None if source is None else str(source), "valve_model": spec.valve_model},
        "sample_time_s": ts,
        "signals": {
            "y": list(MEASUREMENT_NAMES),
            "ext": list(ctrl.ext_names),
            "u": list(COMMAND_NAMES),
            "log": list(ctrl.log_names),
            "u_range_V": [U_MIN_V, U_MAX_V],
            "u_clipping": "u = min(max(u_raw, 0), 10) after the step, as the simulator does",
        },
        "sos_form": SOS_FORM,
        "loops": loops,
        "feedforward": _feedforward_dict(spec, plant),
        "learned_feedforward": None if spec.learned is None else {
            "file": spec.learned.file, "samples": len(spec.learned.values), "sha256": spec.learned.digest(),
            "rms_N": float(np.sqrt(np.mean(np.square(spec.learned.values)))),
            "equations": "f_exc_effective[k] = f_exc[k] + f_L[k] for k < samples (k counted from init); "
                         "the C wrapper holds the table (pneuid_ctrl_ff_table)"},
        "force_split": {
            "p_set_Pa": plant.p_set,
            "two_area_m2": 2 * A,
            "equations": "P1_ref = P_set + f_ref/(2A); P2_ref = P_set - f_ref/(2A) (7)",
        },
        "pressure_command": "Pdot_i_cmd = C_fb^Pi(P_i_ref - y_fb_i) + Pdot_i_ff",
        "mass_flow": {
            "RT_J_kg": R_AIR * c.temperature_K,
            "V0_m3": g.dead_volume_m3,
            "A_m2": A,
            "stroke_m": g.stroke_m,
            "equations": "V1 = V0 + A*(L/2 + x_m); V2 = V0 + A*(L/2 - x_m); dV1 = A*v_est = -dV2; "
                         "mdot_i_ref = (Pdot_i_cmd*V_i + P_i_m*dV_i)/(R*T) (8)",
        },
        "velocity_filter": {
            "f_hz": spec.velocity_filter_hz,
            "a": a_v,
            "equations": "v_est[k] = a*v_est[k-1] + (1 - a)*(x_m[k] - x_m[k-1])/T_s, a = exp(-2*pi*f*T_s)",
        },
        "valve_inverse": _valve_inverse_dict(ctrl, spec, plant, source),
        "state": {
            "size": int(ctrl.n_state(ts)),
            "layout": _state_layout(spec, ts),
            "initial": {"offset": x0.tolist(), "gain_from_y0": G.tolist(),
                        "equations": "x_c[0] = offset + gain_from_y0 @ y0 (y0 the first measurement)"},
        },
    }


# --------------------------------------------------------------------------- C code
def _c_float(v: float) -> str:
    if not math.isfinite(v):
        raise PneuidError(f"cannot write the non-finite constant {v!r} into C")
    s = repr(float(v))
    return s if any(ch in s for ch in ".eE") else s + ".0"


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def generate_c(controller: CascadeController, plant: PlantConfig) -> dict[str, Any]:
    """CasADi-generated C of the step function plus the hand-written wrapper.

    Parameters
    ----------
    controller : CascadeController
        The resolved controller.
    plant : PlantConfig

    Returns
    -------
    dict
        ``c`` and ``h`` (the file contents), ``n_state``, ``work`` (work-array sizes) and
        ``n_instructions`` of the step function.
    """
    ts = plant.timing.ts_s
    step = controller.step_function(plant)
    nx = int(controller.n_state(ts))
    n_ext, n_log = controller.n_ext, len(controller.log_names)
    # The same graph, renamed (a target links it with other code). Its parameters θ stay an input,
    # filled by the wrapper from a constant array: built into the graph they would be folded into
    # other constants, and the C would then round differently from the simulator in the last bit.
    theta = np.asarray(controller.parameters(plant), dtype=float).ravel()
    xc, y, ext = ca.SX.sym("xc", nx), ca.SX.sym("y", 3), ca.SX.sym("ext", n_ext)
    th = ca.SX.sym("theta", theta.size)
    xn, u, log = step(xc, y, ext, th)
    fun = ca.Function(C_FUNCTION, [xc, y, ext, th], [xn, u, log], ["xc", "y", "ext", "theta"],
                      ["xc_next", "u", "log"])
    work = {"sz_arg": int(fun.sz_arg()), "sz_res": int(fun.sz_res()), "sz_iw": int(fun.sz_iw()),
            "sz_w": int(fun.sz_w())}
    with tempfile.TemporaryDirectory(prefix="pneuid_export_") as tmp:
        cg = ca.CodeGenerator(f"{C_NAME}.c", {"with_header": True})
        cg.add(fun)
        cg.generate(str(Path(tmp)) + "/")
        gen_c = Path(tmp, f"{C_NAME}.c").read_text()
        gen_h = Path(tmp, f"{C_NAME}.h").read_text()
    x0, G = _initial_map(controller, plant)
    spec = controller.spec
    banner = (f"/* {C_NAME} -- controller '{spec.name}' ({spec.structure}), key {spec.key()}, "
              f"T_s = {ts} s.\n * Generated by pneuid {__version__} with CasADi {ca.__version__}; do not edit. "
              "See README.md. */\n")
    h = _header(banner, gen_h, nx, _ext_doc(controller), n_ext, n_log, ts, work)
    c = _source(banner, gen_c, controller, x0, G, theta)
    return {"c": c, "h": h, "n_state": nx, "work": work, "n_instructions": int(fun.n_instructions())}


def _ext_doc(controller: CascadeController) -> str:
    """The exogenous inputs of the step in order, with their units (the header's comment)."""
    shown = {"x_ref_m": "x_ref [m]", "v_ref_m_s": "v_ref [m/s]", "a_ref_m_s2": "a_ref [m/s^2]",
             "j_ref_m_s3": "j_ref [m/s^3]", "f_exc_N": "f_exc [N]", "x_ref_pre_m": "x_ref_pre [m]",
             "v_ref_pre_m_s": "v_ref_pre [m/s]", "a_ref_pre_m_s2": "a_ref_pre [m/s^2]",
             "j_ref_pre_m_s3": "j_ref_pre [m/s^3]"}
    doc = "(" + ", ".join(shown.get(n, n) for n in controller.ext_names) + ")"
    ff = controller.spec.model_feedforward
    if ff is not None:
        doc += f"; *_pre: the reference {ff.preview_s:g} s ahead"
    return doc


def _header(banner: str, gen_h: str, nx: int, ext_doc: str, n_ext: int, n_log: int, ts: float,
            work: dict[str, int]) -> str:
    alloc = {k: max(1, v) for k, v in work.items()}
    return f"""{banner}
#ifndef PNEUID_CONTROLLER_H
#define PNEUID_CONTROLLER_H

/* ---- CasADi-generated declarations of the step function {C_FUNCTION}() ---- */
{gen_h}
/* ---- pneuid wrapper API ---- */
#ifdef __cplusplus
extern "C" {{
#endif

#define PNEUID_CTRL_TS_S {_c_float(ts)}  /* sample time T_s [s]: call pneuid_ctrl_step once per T_s */
#define PNEUID_CTRL_NX {nx}      /* length of the controller state */
#define PNEUID_CTRL_NY 3         /* y = (p1_m [Pa abs], p2_m [Pa abs], x_m [m]) */
#define PNEUID_CTRL_NEXT {n_ext}       /* ext = {ext_doc} */
#define PNEUID_CTRL_NU 4         /* u = (u1_in, u1_out, u2_in, u2_out) [V] */
#define PNEUID_CTRL_NLOG {n_log}      /* logged signals, names from pneuid_ctrl_log_name() */
#define PNEUID_CTRL_U_MIN_V 0.0  /* commands are clipped to [U_MIN, U_MAX] */
#define PNEUID_CTRL_U_MAX_V 10.0

#define PNEUID_CTRL_SZ_ARG {alloc['sz_arg']}
#define PNEUID_CTRL_SZ_RES {alloc['sz_res']}
#define PNEUID_CTRL_SZ_IW {alloc['sz_iw']}
#define PNEUID_CTRL_SZ_W {alloc['sz_w']}

/* Return codes */
#define PNEUID_CTRL_OK 0
#define PNEUID_CTRL_ENULL (-1)       /* a required pointer is NULL */
#define PNEUID_CTRL_EINIT (-2)       /* pneuid_ctrl_step before a successful pneuid_ctrl_init */
#define PNEUID_CTRL_EWORK (-3)       /* the generated code needs more work memory than allocated */
#define PNEUID_CTRL_EEVAL (-4)       /* the generated step function reported an error */
#define PNEUID_CTRL_ENONFINITE (-5)  /* an input is NaN or infinite: nothing was changed */

/* Controller instance: state and every work array, no dynamic allocation.
 * Treat as opaque; one instance per controlled axis (instances are independent). */
typedef struct pneuid_ctrl {{
  double x[PNEUID_CTRL_NX];             /* state x_c[k] */
  double x_next[PNEUID_CTRL_NX];        /* state x_c[k+1] while stepping */
  double u_raw[PNEUID_CTRL_NU];         /* commands before clipping */
  double ext_ff[PNEUID_CTRL_NEXT];      /* ext with the learned table added (when there is one) */
  const casadi_real* arg[PNEUID_CTRL_SZ_ARG];
  casadi_real* res[PNEUID_CTRL_SZ_RES];
  casadi_int iw[PNEUID_CTRL_SZ_IW];
  casadi_real w[PNEUID_CTRL_SZ_W];
  unsigned long long k;                 /* samples stepped since pneuid_ctrl_init */
  unsigned int ready;                   /* set by pneuid_ctrl_init */
}} pneuid_ctrl_t;

/* Reset the controller to rest, given the first measurement y0 (the encoder reading seeds the
 * velocity estimate). Returns PNEUID_CTRL_OK or a negative code. */
int pneuid_ctrl_init(pneuid_ctrl_t* ctrl, const double y0[PNEUID_CTRL_NY]);

/* One sample: read y and ext, write the clipped commands u (0..10 V) and, unless log_out is NULL,
 * the logged signals; advance the state. On PNEUID_CTRL_ENONFINITE neither the state nor u changes
 * (hold your safe commands). Returns PNEUID_CTRL_OK or a negative code. */
int pneuid_ctrl_step(pneuid_ctrl_t* ctrl, const double y[PNEUID_CTRL_NY], const double ext[PNEUID_CTRL_NEXT],
                     double u[PNEUID_CTRL_NU], double log_out[PNEUID_CTRL_NLOG]);

/* Name of logged signal i (0 <= i < PNEUID_CTRL_NLOG), or NULL. */
const char* pneuid_ctrl_log_name(int i);

#ifdef __cplusplus
}} /* extern "C" */
#endif

#endif /* PNEUID_CONTROLLER_H */
"""


def _source(banner: str, gen_c: str, controller: CascadeController, x0: np.ndarray, G: np.ndarray,
            theta: np.ndarray) -> str:
    init_lines = []
    for i in range(len(x0)):
        terms = [] if x0[i] == 0.0 else [_c_float(x0[i])]
        for j in range(3):
            gij = G[i, j]
            if gij == 1.0:
                terms.append(f"y0[{j}]")
            elif gij != 0.0:
                terms.append(f"{_c_float(gij)}*y0[{j}]")
        if terms:
            init_lines.append(f"  ctrl->x[{i}] = {' + '.join(terms)};")
    init = "\n".join(init_lines) or "  /* the initial state is zero */"
    names = ",\n  ".join(_c_string(n) for n in controller.log_names)
    theta_c = ",\n  ".join(", ".join(_c_float(v) for v in theta[i:i + 4]) for i in range(0, len(theta), 4)) or "0.0"
    learned = controller.spec.learned
    if learned is not None:
        values = ",\n  ".join(", ".join(_c_float(v) for v in learned.values[i:i + 4])
                              for i in range(0, len(learned.values), 4))
        table = (f"/* The learned feedforward table (pneuid learn): f_L[k] [N] is added to the excitation input\n"
                 f" * f_exc at the k-th step after pneuid_ctrl_init, as the simulator adds it; nothing after its end. */\n"
                 f"#define PNEUID_CTRL_FF_N {len(learned.values)}\n"
                 f"#define PNEUID_CTRL_FF_EXT {controller.ext_names.index('f_exc_N')}\n"
                 f"static const double pneuid_ctrl_ff_table[PNEUID_CTRL_FF_N] = {{\n  {values}\n}};\n")
        play = ("  for (i = 0; i < PNEUID_CTRL_NEXT; ++i) ctrl->ext_ff[i] = ext[i];\n"
                "  if (ctrl->k < PNEUID_CTRL_FF_N) ctrl->ext_ff[PNEUID_CTRL_FF_EXT] += pneuid_ctrl_ff_table[ctrl->k];\n"
                "  ctrl->arg[2] = ctrl->ext_ff;")
    else:
        table, play = "", "  ctrl->arg[2] = ext;"
    return f"""{banner}
#include "{C_NAME}.h"

/* ==================================================================== CasADi-generated step function */
{gen_c}
/* ==================================================================== pneuid wrapper (hand-written) */
#include <math.h>
#include <stddef.h>

/* The generated code must compute in double, as the Python controller does. */
typedef char pneuid_ctrl_real_is_double[(sizeof(casadi_real) == sizeof(double)) ? 1 : -1];

#define PNEUID_CTRL_READY 0x70c7u

{table}
/* The controller's parameters (gains, filter and model constants), the step function's 4th input. */
static const double pneuid_ctrl_theta[{max(len(theta), 1)}] = {{
  {theta_c}
}};

static const char* const pneuid_ctrl_log_names[PNEUID_CTRL_NLOG] = {{
  {names}
}};

const char* pneuid_ctrl_log_name(int i) {{
  return (i >= 0 && i < PNEUID_CTRL_NLOG) ? pneuid_ctrl_log_names[i] : NULL;
}}

static int pneuid_ctrl_finite(const double* v, int n) {{
  int i;
  for (i = 0; i < n; ++i) {{
    if (!isfinite(v[i])) return 0;
  }}
  return 1;
}}

int pneuid_ctrl_init(pneuid_ctrl_t* ctrl, const double y0[PNEUID_CTRL_NY]) {{
  casadi_int sz_arg = 0, sz_res = 0, sz_iw = 0, sz_w = 0;
  int i;
  if (ctrl == NULL || y0 == NULL) return PNEUID_CTRL_ENULL;
  ctrl->ready = 0u;
  if ({C_FUNCTION}_work(&sz_arg, &sz_res, &sz_iw, &sz_w) != 0 || sz_arg > PNEUID_CTRL_SZ_ARG ||
      sz_res > PNEUID_CTRL_SZ_RES || sz_iw > PNEUID_CTRL_SZ_IW || sz_w > PNEUID_CTRL_SZ_W) {{
    return PNEUID_CTRL_EWORK;
  }}
  if (!pneuid_ctrl_finite(y0, PNEUID_CTRL_NY)) return PNEUID_CTRL_ENONFINITE;
  for (i = 0; i < PNEUID_CTRL_NX; ++i) {{
    ctrl->x[i] = 0.0;
    ctrl->x_next[i] = 0.0;
  }}
  for (i = 0; i < PNEUID_CTRL_NU; ++i) ctrl->u_raw[i] = 0.0;
  for (i = 0; i < PNEUID_CTRL_SZ_ARG; ++i) ctrl->arg[i] = NULL;
  for (i = 0; i < PNEUID_CTRL_SZ_RES; ++i) ctrl->res[i] = NULL;
{init}
  ctrl->k = 0u;
  ctrl->ready = PNEUID_CTRL_READY;
  return PNEUID_CTRL_OK;
}}

int pneuid_ctrl_step(pneuid_ctrl_t* ctrl, const double y[PNEUID_CTRL_NY], const double ext[PNEUID_CTRL_NEXT],
                     double u[PNEUID_CTRL_NU], double log_out[PNEUID_CTRL_NLOG]) {{
  int i;
  if (ctrl == NULL || y == NULL || ext == NULL || u == NULL) return PNEUID_CTRL_ENULL;
  if (ctrl->ready != PNEUID_CTRL_READY) return PNEUID_CTRL_EINIT;
  if (!pneuid_ctrl_finite(y, PNEUID_CTRL_NY) || !pneuid_ctrl_finite(ext, PNEUID_CTRL_NEXT)) {{
    return PNEUID_CTRL_ENONFINITE;
  }}
  ctrl->arg[0] = ctrl->x;
  ctrl->arg[1] = y;
{play}
  ctrl->arg[3] = pneuid_ctrl_theta;
  ctrl->res[0] = ctrl->x_next;
  ctrl->res[1] = ctrl->u_raw;
  ctrl->res[2] = log_out;  /* NULL: the generated code skips the log */
  if ({C_FUNCTION}(ctrl->arg, ctrl->res, ctrl->iw, ctrl->w, 0) != 0) return PNEUID_CTRL_EEVAL;
  for (i = 0; i < PNEUID_CTRL_NX; ++i) ctrl->x[i] = ctrl->x_next[i];
  for (i = 0; i < PNEUID_CTRL_NU; ++i) {{
    u[i] = fmin(fmax(ctrl->u_raw[i], PNEUID_CTRL_U_MIN_V), PNEUID_CTRL_U_MAX_V);
  }}
  ctrl->k += 1u;
  return PNEUID_CTRL_OK;
}}
"""


def _readme(desc: dict[str, Any], gen: dict[str, Any]) -> str:
    ctl = desc["controller"]
    sig = desc["signals"]
    logs = "\n".join(f"| {i} | `{n}` |" for i, n in enumerate(sig["log"]))
    ext_call = ", ".join(n.rsplit("_", 1)[0] if n.endswith(("_m", "_N")) else n.rsplit("_", 2)[0]
                         for n in sig["ext"])
    units = {"m": "m", "m_s": "m/s", "m_s2": "m/s^2", "m_s3": "m/s^3", "N": "N"}
    ext_units = ", ".join(units[n.split("_", 2)[-1] if "pre" not in n else n.split("_", 3)[-1]]
                          for n in sig["ext"])
    ff = desc["feedforward"]
    v_ref_note = ("`v_ref` is read\n  but unused." if ff.get("model") != "model" else
                  "`v_ref` feeds the\n  friction and air-spring terms of the model feedforward.")
    preview_note = ("" if ff.get("model") != "model" else
                    f"\n- The `*_pre` inputs are the reference {ff['preview_s']:g} s ({ff['preview_samples']} samples) "
                    "ahead: the trajectory is known in advance, and the model feedforward computes the "
                    "pressure-rate command from it so that the valves deliver it on time.")
    return f"""# Exported controller `{ctl['name']}` ({ctl['structure']})

Generated by pneuid {desc['generator']['pneuid']} (CasADi {desc['generator']['casadi']}) from
{ctl['source'] or 'an in-memory controller'} (key `{ctl['key']}`). Sample time T_s = {desc['sample_time_s']} s.

| file | content |
|---|---|
| `controller.json` | every coefficient: C_fb of each loop as second-order sections (and the state-space realisation the C code runs), the dead-time compensator (K, ε, a, K·b, N_n), feedforward gains, force split (7), the constants of (8), the velocity filter, the valve inverse NL⁻¹ |
| `{C_NAME}.c` | the whole discrete step (CasADi-generated, NL⁻¹ unrolled) and the wrapper below |
| `{C_NAME}.h` | the wrapper API |
| `vectors.csv` | inputs and expected outputs of every sample of a scan (the Python controller's, 17 digits) |
| `main.c` | replays `vectors.csv` through the wrapper and prints the largest difference (exit 0: bit for bit) |
| `pneuid_controller.fmu` | FMI 2.0 co-simulation FMU of the same step, compiled for this platform (one `fmi2DoStep` of T_s per sample) |

## Prove it on the target

```sh
cc -std=c99 -O2 -ffp-contract=off main.c {C_NAME}.c -lm -o replay && ./replay vectors.csv
```

## Compile

Plain C99 and `libm`, no other dependency, no dynamic allocation:

```sh
cc -std=c99 -O2 -ffp-contract=off -c {C_NAME}.c -o {C_NAME}.o
cc -std=c99 -O2 your_loop.c {C_NAME}.o -lm -o your_loop
```

`-ffp-contract=off` and no `-ffast-math` keep every floating-point operation as the Python
controller does it, so the outputs match pneuid's simulation to rounding (this is what
`tests/test_export.py` checks on a logged scan). Fast-math or fused multiply-adds change the
last bits; the valve-inverse bisection can then settle one step differently, a command
difference of at most the resolution given in `controller.json` (`valve_inverse`). The
generated code has {gen['n_instructions']} operations per sample.

## Call

```c
#include "{C_NAME}.h"

static pneuid_ctrl_t ctrl;            /* {gen['n_state']} states and all work arrays inside */

/* once, at rest, with the first measurement */
double y0[PNEUID_CTRL_NY] = {{p1, p2, x}};
if (pneuid_ctrl_init(&ctrl, y0) != PNEUID_CTRL_OK) {{ /* handle */ }}

/* every T_s = PNEUID_CTRL_TS_S, right after sampling */
double y[PNEUID_CTRL_NY]     = {{p1_m, p2_m, x_m}};                   /* Pa abs, Pa abs, m */
double ext[PNEUID_CTRL_NEXT] = {{{ext_call}}}; /* {ext_units} */
double u[PNEUID_CTRL_NU];                                            /* u1_in, u1_out, u2_in, u2_out [V] */
double log_buf[PNEUID_CTRL_NLOG];                                    /* or pass NULL */
int rc = pneuid_ctrl_step(&ctrl, y, ext, u, log_buf);
if (rc != PNEUID_CTRL_OK) {{ /* e.g. PNEUID_CTRL_ENONFINITE: state and u unchanged, hold safe commands */ }}
/* write u to the valve amplifiers */
```

- `u` is clipped to {U_MIN_V:g}–{U_MAX_V:g} V, as pneuid's simulator clips it.
- `y` are the measured chamber pressures (absolute, Pa) and the encoder position (m, 0 = mid-stroke);
  `f_exc` is an optional excitation force added to f_ref (0 in normal operation); {v_ref_note}{preview_note}
- Return codes: `PNEUID_CTRL_OK` (0), `PNEUID_CTRL_ENULL`, `PNEUID_CTRL_EINIT` (step before init),
  `PNEUID_CTRL_EWORK`, `PNEUID_CTRL_EEVAL`, `PNEUID_CTRL_ENONFINITE` (a NaN or infinite input:
  nothing changed).
- Each `pneuid_ctrl_t` is independent; the step keeps no global state.

Logged signals (`log_buf[i]`, names also from `pneuid_ctrl_log_name(i)`):

| i | signal |
|---|---|
{logs}
"""


EXPORT_FILES = ("controller.json", f"{C_NAME}.c", f"{C_NAME}.h", "README.md", "vectors.csv", "main.c",
                f"{target.FMU_NAME}.fmu")
"""The files an export writes into its folder."""


def _written_by_export(path: Path) -> bool:
    """``path`` (one of :data:`EXPORT_FILES`) is what an export wrote: recognised by its own header."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4096).decode("utf-8", errors="replace")
    except OSError:
        return False
    if path.name == "controller.json":
        try:
            return json.loads(path.read_text(encoding="utf-8")).get("format") == EXPORT_FORMAT
        except (OSError, ValueError, AttributeError):
            return False
    if path.name == "README.md":
        return head.startswith("# Exported controller `")
    if path.name == "vectors.csv":
        return head.startswith("y.p1_Pa,y.p2_Pa,y.x_m,")
    if path.name == "main.c":
        return head.startswith("/* main.c -- replays vectors.csv through the exported controller")
    if path.suffix == ".fmu":
        try:
            with zipfile.ZipFile(path) as z:
                return 'generationTool="pneuid"' in z.read("modelDescription.xml").decode("utf-8", "replace")
        except (OSError, KeyError, zipfile.BadZipFile):
            return False
    return head.startswith(f"/* {C_NAME} -- controller '") and "Generated by pneuid" in head


def check_export_folder(out_dir: str | Path) -> None:
    """Refuse an export folder holding a file of an export's name that no export wrote.

    Raises
    ------
    InputError
        Names the first such file (the user's own README.md, say); nothing is written.
    """
    for name in EXPORT_FILES:
        path = Path(out_dir) / name
        if (path.exists() or path.is_symlink()) and not _written_by_export(path):
            raise InputError(path, None, "exists and was not written by pneuid export; refusing to replace it "
                                         "(move it, or choose another --out)")


def export_controller(spec: CascadeSpec, plant: PlantConfig, out_dir: str | Path,
                      source: str | Path | None = None, *, vectors: bool = True, fmu: bool = True,
                      trajectory: Any = None) -> ExportResult:
    """Write the tuned discrete controller as coefficients (JSON), C source and header, and a README;
    and what proves it on a target: test vectors, their replay program and an FMU (:mod:`pneuid.export_target`).

    Everything is computed before the first file is written, and each file is written atomically,
    so a bad controller leaves ``out_dir`` untouched (not even created).

    Parameters
    ----------
    spec : CascadeSpec
        The controller (e.g. :func:`~pneuid.control.cascade.load_controller`).
    plant : PlantConfig
        The plant the controller runs on (its sample time must equal ``spec.ts_s``).
    out_dir : str or Path
        Target folder; created if missing; files an earlier export wrote there are replaced, any
        other file of the same name (a README.md of the user's) is refused (:func:`check_export_folder`).
    source : path, optional
        The controller file: recorded in the output and used to resolve a relative ``valve_model``.
    vectors : bool
        Write ``vectors.csv`` (a scan on the nonlinear simulator replayed through the Python step)
        and ``main.c`` (its replay in C).
    fmu : bool
        Write ``pneuid_controller.fmu`` (FMI 2.0 co-simulation, compiled for this platform; skipped
        with a note when there is no C compiler).
    trajectory : Trajectory, optional
        The scan of the vectors (default docs/design.md §10.1).

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        Sample times differ, a block cannot be discretised at T_s, the valve model is missing or bad,
        or ``out_dir`` holds a file of an export's name that no export wrote.
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.instance(spec, CascadeSpec, "spec", "a CascadeSpec"), checks.instance(plant, PlantConfig, "plant")
    src = str(source) if source is not None else "controller"
    try:
        ctrl = controller_for(spec, plant, source)
        desc = describe_controller(spec, plant, ctrl, source)
        gen = generate_c(ctrl, plant)
        json.dumps(desc, allow_nan=False)  # fail before writing anything if a value is not finite
    except (ValueError, TypeError) as exc:
        raise InputError(src, None, f"cannot export this controller ({exc})") from None
    desc["c_code"] = {
        "files": [f"{C_NAME}.c", f"{C_NAME}.h"],
        "step_function": C_FUNCTION,
        "wrapper": ["pneuid_ctrl_init", "pneuid_ctrl_step", "pneuid_ctrl_log_name"],
        "n_instructions": gen["n_instructions"],
        "work": gen["work"],
    }
    out = Path(out_dir)
    paths = {"json": out / "controller.json", "c": out / f"{C_NAME}.c", "h": out / f"{C_NAME}.h",
             "readme": out / "README.md"}
    check_export_folder(out)
    readme = _readme(desc, gen)
    vec = target.scan_vectors(ctrl, plant, trajectory) if vectors else None
    notes: list[str] = []
    cc = compiler() if fmu else None
    if fmu and cc is None:
        notes.append("no FMU: no C compiler ($CC, cc, gcc or clang) on PATH")
    vpath = mpath = fpath = None
    with output_set(out) as new:  # every file together: a failure leaves the previous export whole
        write_text(new.path(paths["h"].name), gen["h"])
        write_text(new.path(paths["c"].name), gen["c"])
        write_text(new.path(paths["readme"].name), readme)
        write_json(new.path(paths["json"].name), desc)
        if vec is not None:
            target.write_vectors(vec, new.path("vectors.csv"))
            write_text(new.path("main.c"), target.replay_main(f"{C_NAME}.h"))
            vpath, mpath = out / "vectors.csv", out / "main.c"
        if cc is not None:
            target.build_fmu(ctrl, plant.timing.ts_s, gen["c"], gen["h"], new.path(f"{target.FMU_NAME}.fmu"), cc)
            fpath = out / f"{target.FMU_NAME}.fmu"
    return ExportResult(out, paths["json"], paths["c"], paths["h"], paths["readme"], gen["n_state"],
                        gen["work"], desc, vpath, mpath, fpath, tuple(notes))
