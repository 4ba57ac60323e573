"""The cascade of Fig. 10 (conventional) and Fig. 11 (proposed) as a discrete controller for the simulator.

Per sample T_s, with measurements y = (P1_m, P2_m, x_m) and the trajectory (x_ref, v_ref, a_ref, j_ref):

1. position loop: f_fb = C_fb^x(x_ref − x_m) with C_fb^x = PI · lead · notches [N];
   f_ref = f_fb + M·a_ref (when feedforward is on) + f_exc (an optional excitation input);
2. force split (7): P1_ref = P_set + f_ref/(2A), P2_ref = P_set − f_ref/(2A);
3. pressure loops: y_fb,i = P_i,m + w_i (w_i the dead-time compensator's correction, zero in the
   conventional system); Ṗ_i,cmd = C_fb^Pi(P_i,ref − y_fb,i) + Ṗ_i,ff with the feedforward (9),
   Ṗ1,ff = M·j_ref/(2A) = −Ṗ2,ff; the compensator is driven by the whole Ṗ_i,cmd, the input of its
   nominal plant P_n = 1/s;
4. (8): ṁ_i,ref = (Ṗ_i,cmd·V_i + P_i,m·V̇_i)/(R T) with V_i from x_m and V̇_i from a filtered
   backward difference of x_m;
5. NL⁻¹: (u_i,in, u_i,out) from ṁ_i,ref and P_i,m.

The feedforward force M·a_ref in f_ref is what (9) differentiates ((9) comes from (6) and (7), so the
pressure references carry the force M·ẍ_ref that the jerk feedforward builds up); without it the
pressure feedback would fight the feedforward.

The controller file (TOML) holds every gain; :func:`load_controller` reads it with one clear line per
problem, :meth:`CascadeSpec.save` writes it (``pneuid tune`` writes one).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from pneuid.config import R_AIR, PlantConfig
from pneuid.control.blocks import PI, Block, Lead, Notch, Series
from pneuid.control.inverse import PlantValveInverse, ValveInverse, as_valve_inverse
from pneuid.control.predictors import DelayCompensator, ModifiedSmithPredictor, NoPredictor, SmithPredictor
from pneuid.errors import InputError
from pneuid.io import read_toml, write_toml
from pneuid.sim.interface import Controller

TRAJECTORY_COLUMNS = ("x_ref_m", "v_ref_m_s", "a_ref_m_s2", "j_ref_m_s3")
STRUCTURES = ("conventional", "proposed")


@dataclass(frozen=True)
class LoopGains:
    """C_fb = PI · lead · notches of one loop.

    Parameters
    ----------
    kp : float
        Proportional gain k_p (position loop [N/m]; pressure loop [1/s], Pa → Pa/s).
    ki : float
        Integral gain k_i (position [N/(m·s)]; pressure [1/s²]).
    lead_f_hz : float or None
        Centre frequency of the phase lead [Hz] (None: no lead).
    lead_phase_deg : float
        Maximum phase of the lead [deg].
    notches : tuple of (f_hz, depth_db, zeta)
        Notch filters.
    """

    kp: float
    ki: float
    lead_f_hz: float | None = None
    lead_phase_deg: float = 0.0
    notches: tuple[tuple[float, float, float], ...] = ()

    def block(self) -> Block:
        """The continuous C_fb as a :class:`~pneuid.control.blocks.Series`."""
        parts: list[Block] = [PI(self.kp, self.ki)]
        if self.lead_f_hz:
            parts.append(Lead(self.lead_f_hz, self.lead_phase_deg))
        parts += [Notch(f, d, z) for f, d, z in self.notches]
        return Series(tuple(parts))

    def tf(self) -> Any:
        """python-control transfer function of C_fb."""
        return self.block().tf()


@dataclass(frozen=True)
class PredictorSpec:
    """Dead-time compensator of one pressure loop: ``type`` none | smith | msp.

    Parameters
    ----------
    type : str
        "none", "smith" (Fig. 5 with P_n = 1/s) or "msp" (DESIGN §5).
    K : float
        Predictor gain K [-] (msp).
    eps_rad_s : float
        HPF cut-off ε [rad/s] (msp).
    tau_n_s : float
        Predictor delay τ_n [s].
    """

    type: str = "none"
    K: float = 1.0
    eps_rad_s: float = 0.0
    tau_n_s: float = 0.010

    def compensator(self) -> DelayCompensator:
        import control

        if self.type == "none":
            return NoPredictor()
        if self.type == "smith":
            return SmithPredictor(control.tf([1.0], [1.0, 0.0]), self.tau_n_s)
        if self.type == "msp":
            return ModifiedSmithPredictor(self.K, self.eps_rad_s, self.tau_n_s)
        raise ValueError(f"predictor type must be none, smith or msp, got {self.type!r}")


@dataclass(frozen=True)
class CascadeSpec:
    """Everything that defines a cascade controller (the controller file).

    Parameters
    ----------
    name : str
    structure : str
        "conventional" (Fig. 10: no predictor) or "proposed" (Fig. 11).
    ts_s : float
        Sample time T_s [s].
    position : LoopGains
        C_fb^x (e in m → f in N).
    pressure : (LoopGains, LoopGains)
        C_fb^P1, C_fb^P2 (e in Pa → Ṗ in Pa/s).
    predictor : (PredictorSpec, PredictorSpec)
        Per chamber; must be "none" in the conventional structure.
    feedforward : bool
        Jerk feedforward (9) and the force M·a_ref in f_ref.
    velocity_filter_hz : float
        Low-pass of the backward-difference velocity used for V̇ in (8) [Hz].
    valve_model : str
        "plant" (the simulation plant's own law) or the path of a fitted valve JSON.
    achieved : dict
        Free-form results a tuner recorded (margins, bandwidths); kept through load/save.
    """

    name: str = "cascade"
    structure: str = "conventional"
    ts_s: float = 1.0e-3
    position: LoopGains = field(default_factory=lambda: LoopGains(3000.0, 6000.0, 4.0, 40.0))
    pressure: tuple[LoopGains, LoopGains] = field(default_factory=lambda: (LoopGains(60.0, 600.0),) * 2)
    predictor: tuple[PredictorSpec, PredictorSpec] = field(default_factory=lambda: (PredictorSpec(),) * 2)
    feedforward: bool = True
    velocity_filter_hz: float = 200.0
    valve_model: str = "plant"
    achieved: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if self.structure == "conventional" and any(p.type != "none" for p in self.predictor):
            raise ValueError("the conventional structure (Fig. 10) has no predictor")

    def to_dict(self) -> dict[str, Any]:
        def loop(g: LoopGains, unit_p: str, unit_i: str) -> dict[str, Any]:
            d: dict[str, Any] = {f"kp_{unit_p}": g.kp, f"ki_{unit_i}": g.ki}
            if g.lead_f_hz:
                d["lead_f_hz"], d["lead_phase_deg"] = g.lead_f_hz, g.lead_phase_deg
            if g.notches:
                d["notches"] = [{"f_hz": f, "depth_db": dd, "zeta": z} for f, dd, z in g.notches]
            return d

        out: dict[str, Any] = {
            "controller": {"name": self.name, "structure": self.structure, "ts_s": self.ts_s,
                           "feedforward": self.feedforward, "velocity_filter_hz": self.velocity_filter_hz,
                           "valve_model": self.valve_model},
            "position": loop(self.position, "N_m", "N_m_s"),
        }
        for i in (0, 1):
            d = loop(self.pressure[i], "1_s", "1_s2")
            d["predictor"] = asdict(self.predictor[i])
            out[f"pressure{i + 1}"] = d
        if self.achieved:
            out["achieved"] = self.achieved
        return out

    def save(self, path: str | Path) -> Path:
        """Write the controller file (TOML), atomically."""
        return write_toml(path, self.to_dict())

    def key(self) -> str:
        """Content hash of everything compiled into the controller."""
        d = self.to_dict()
        d.pop("achieved", None)
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- file reading
def _take(table: dict[str, Any], key: str, source: str, where: str, kind: type | tuple[type, ...] = float,
          default: Any = ..., positive: bool = False, non_negative: bool = False) -> Any:
    if key not in table:
        if default is ...:
            raise InputError(source, f"{where}.{key}", "missing")
        return default
    v = table[key]
    if kind is float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(source, f"{where}.{key}", f"must be a finite number, got {v!r}")
        v = float(v)
        if positive and v <= 0:
            raise InputError(source, f"{where}.{key}", "must be positive")
        if non_negative and v < 0:
            raise InputError(source, f"{where}.{key}", "must not be negative")
    elif not isinstance(v, kind):
        raise InputError(source, f"{where}.{key}", f"must be a {getattr(kind, '__name__', 'value')}")
    return v


def _check_keys(table: dict[str, Any], allowed: set[str], source: str, where: str) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise InputError(source, f"{where}.{extra[0]}", f"unknown key (expected: {', '.join(sorted(allowed))})")


def _loop(table: Any, source: str, where: str, unit_p: str, unit_i: str) -> LoopGains:
    if not isinstance(table, dict):
        raise InputError(source, where, "missing table" if table is None else "must be a table")
    allowed = {f"kp_{unit_p}", f"ki_{unit_i}", "lead_f_hz", "lead_phase_deg", "notches", "predictor"}
    _check_keys(table, allowed, source, where)
    kp = _take(table, f"kp_{unit_p}", source, where, positive=True)
    ki = _take(table, f"ki_{unit_i}", source, where, non_negative=True)
    lead_f = _take(table, "lead_f_hz", source, where, default=None, positive=True) if "lead_f_hz" in table else None
    lead_ph = _take(table, "lead_phase_deg", source, where, default=0.0)
    if lead_f is not None and not -90.0 < lead_ph < 90.0:
        raise InputError(source, f"{where}.lead_phase_deg", "must lie in (−90, 90) degrees")
    notches = []
    for j, n in enumerate(table.get("notches", [])):
        w = f"{where}.notches[{j}]"
        if not isinstance(n, dict):
            raise InputError(source, w, "must be a table with f_hz, depth_db, zeta")
        _check_keys(n, {"f_hz", "depth_db", "zeta"}, source, w)
        notches.append((_take(n, "f_hz", source, w, positive=True), _take(n, "depth_db", source, w, non_negative=True),
                        _take(n, "zeta", source, w, default=0.3, positive=True)))
    return LoopGains(kp, ki, lead_f, lead_ph, tuple(notches))


def controller_from_dict(data: dict[str, Any], source: str = "controller") -> CascadeSpec:
    """Build a :class:`CascadeSpec` from the TOML layout of :meth:`CascadeSpec.to_dict`."""
    _check_keys(data, {"controller", "position", "pressure1", "pressure2", "achieved"}, source, "file")
    head = data.get("controller")
    if not isinstance(head, dict):
        raise InputError(source, "controller", "missing table")
    _check_keys(head, {"name", "structure", "ts_s", "feedforward", "velocity_filter_hz", "valve_model"},
                source, "controller")
    structure = _take(head, "structure", source, "controller", str)
    if structure not in STRUCTURES:
        raise InputError(source, "controller.structure", f"must be one of {', '.join(STRUCTURES)}, got {structure!r}")
    ts = _take(head, "ts_s", source, "controller", positive=True)
    position = _loop(data.get("position"), source, "position", "N_m", "N_m_s")
    pressures, predictors = [], []
    for i in (1, 2):
        where = f"pressure{i}"
        pressures.append(_loop(data.get(where), source, where, "1_s", "1_s2"))
        pt = data[where].get("predictor", {"type": "none"})
        w = f"{where}.predictor"
        if not isinstance(pt, dict):
            raise InputError(source, w, "must be a table")
        _check_keys(pt, {"type", "K", "eps_rad_s", "tau_n_s"}, source, w)
        kind = _take(pt, "type", source, w, str, default="none")
        if kind not in ("none", "smith", "msp"):
            raise InputError(source, f"{w}.type", f"must be none, smith or msp, got {kind!r}")
        if structure == "conventional" and kind != "none":
            raise InputError(source, f"{w}.type", "the conventional structure (Fig. 10) has no predictor")
        spec = PredictorSpec(
            kind,
            _take(pt, "K", source, w, default=1.0) if kind != "msp" else _take(pt, "K", source, w),
            _take(pt, "eps_rad_s", source, w, default=0.0, non_negative=True) if kind != "msp"
            else _take(pt, "eps_rad_s", source, w, non_negative=True),
            _take(pt, "tau_n_s", source, w, default=0.010, positive=True) if kind == "none"
            else _take(pt, "tau_n_s", source, w, positive=True),
        )
        if kind != "none" and abs(spec.tau_n_s / ts - round(spec.tau_n_s / ts)) > 1e-6:
            raise InputError(source, f"{w}.tau_n_s", f"must be a whole number of samples of ts_s = {ts}")
        predictors.append(spec)
    achieved = data.get("achieved", {})
    return CascadeSpec(
        name=_take(head, "name", source, "controller", str, default="cascade"),
        structure=structure, ts_s=ts, position=position,
        pressure=(pressures[0], pressures[1]), predictor=(predictors[0], predictors[1]),
        feedforward=_take(head, "feedforward", source, "controller", bool, default=True),
        velocity_filter_hz=_take(head, "velocity_filter_hz", source, "controller", default=200.0, positive=True),
        valve_model=_take(head, "valve_model", source, "controller", str, default="plant"),
        achieved=achieved if isinstance(achieved, dict) else {},
    )


def load_controller(path: str | Path) -> CascadeSpec:
    """Read a controller file; every problem is an :class:`InputError` naming the key."""
    return controller_from_dict(read_toml(path), str(path))


# --------------------------------------------------------------------------- the simulator's controller
class CascadeController(Controller):
    """The cascade of :class:`CascadeSpec` as a :class:`~pneuid.sim.interface.Controller`.

    Parameters
    ----------
    spec : CascadeSpec
    valve_inverse : ValveInverse, optional
        NL⁻¹; default: the simulation plant's own law (:class:`PlantValveInverse`).
    """

    ext_names = (*TRAJECTORY_COLUMNS, "f_exc_N")
    ext_defaults = {"f_exc_N": 0.0}
    log_names = ("f_ref_N", "p1_ref_Pa", "p2_ref_Pa", "pdot1_cmd_Pa_s", "pdot2_cmd_Pa_s",
                 "mdot1_ref_kg_s", "mdot2_ref_kg_s", "w1_Pa", "w2_Pa", "v_est_m_s")

    def __init__(self, spec: CascadeSpec, valve_inverse: ValveInverse | None = None) -> None:
        self.spec = spec
        self.valve_inverse = valve_inverse

    def _parts(self, ts: float) -> tuple[Any, ...]:
        cx = self.spec.position.block().discrete(ts)
        cp = [g.block().discrete(ts) for g in self.spec.pressure]
        pr = [p.compensator().discrete(ts) for p in self.spec.predictor]
        return cx, cp, pr

    def n_state(self, ts: float) -> int:
        cx, cp, pr = self._parts(ts)
        return cx.n_states + sum(c.n_states for c in cp) + sum(p.n_states for p in pr) + 2

    def structure_key(self, plant: PlantConfig) -> str:
        inv = self.valve_inverse
        tag = "plant" if inv is None else f"{type(inv).__name__}_{abs(hash(inv)) if _hashable(inv) else id(inv)}"
        return f"cascade_{self.spec.key()}_{hashlib.sha256(tag.encode()).hexdigest()[:8]}"

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        return np.zeros(0)

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        x = np.zeros(self.n_state(plant.timing.ts_s))
        x[-2] = y0[2]  # previous encoder reading for the velocity estimate
        return x

    def step_function(self, plant: PlantConfig) -> ca.Function:
        ts = plant.timing.ts_s
        if abs(ts - self.spec.ts_s) > 1e-12:
            raise ValueError(f"controller sample time {self.spec.ts_s} s differs from the plant's {ts} s")
        cx, cp, pr = self._parts(ts)
        inv = self.valve_inverse or PlantValveInverse(plant)
        nl_inv = [inv.commands_function(1), inv.commands_function(2)]
        g, c = plant.geometry, plant.conditions
        A, M, pset, RT = g.area_m2, g.mass_kg, plant.p_set, R_AIR * c.temperature_K

        nx = self.n_state(ts)
        xc = ca.SX.sym("xc", nx)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", len(self.ext_names))
        theta = ca.SX.sym("theta", 0)
        x_ref, _v_ref, a_ref, j_ref, f_exc = ca.vertsplit(ext)
        sizes = [cx.n_states, cp[0].n_states, cp[1].n_states, pr[0].n_states, pr[1].n_states, 1, 1]
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        part = [xc[offs[i]:offs[i + 1]] for i in range(len(sizes))]
        ff = 1.0 if self.spec.feedforward else 0.0

        # 1–2: position loop and force split (7)
        sx_next, f_fb = cx.step(part[0], x_ref - y[2])
        f_ref = f_fb + ff * M * a_ref + f_exc
        p_ref = [pset + f_ref / (2 * A), pset - f_ref / (2 * A)]
        pdot_ff = [ff * M * j_ref / (2 * A), -ff * M * j_ref / (2 * A)]

        # velocity estimate for V̇ in (8): backward difference through a first-order low-pass
        x_prev, v_f = part[5], part[6]
        a_v = math.exp(-2 * math.pi * self.spec.velocity_filter_hz * ts)
        v_est = a_v * v_f + (1 - a_v) * (y[2] - x_prev) / ts
        V = g.volumes(y[2])
        dV = (A * v_est, -A * v_est)

        nexts, u_out, logs = [sx_next], [], {}
        for i in (0, 1):
            w = pr[i].output(part[3 + i]) if pr[i].n_states else ca.SX(0)
            sp_next, pdot_fb = cp[i].step(part[1 + i], p_ref[i] - (y[i] + w))
            pdot_cmd = pdot_fb + pdot_ff[i]
            spr_next, _ = pr[i].step(part[3 + i], pdot_cmd) if pr[i].n_states else (ca.SX(0, 1), None)
            mdot_ref = (pdot_cmd * V[i] + y[i] * dV[i]) / RT  # (8)
            u_in_i, u_out_i = nl_inv[i](mdot_ref, y[i])
            nexts += [sp_next]
            logs[i] = (pdot_cmd, mdot_ref, w, spr_next)
            u_out += [u_in_i, u_out_i]
        xc_next = ca.vertcat(nexts[0], nexts[1], nexts[2], logs[0][3], logs[1][3], y[2], v_est)
        log = ca.vertcat(f_ref, p_ref[0], p_ref[1], logs[0][0], logs[1][0], logs[0][1], logs[1][1],
                         logs[0][2], logs[1][2], v_est)
        return ca.Function("cascade", [xc, y, ext, theta], [xc_next, ca.vertcat(*u_out), log])


def _hashable(obj: Any) -> bool:
    try:
        hash(obj)
    except TypeError:
        return False
    return True


def conventional(name: str = "conventional", **kw: Any) -> CascadeSpec:
    """A Fig. 10 cascade (no predictor) with the given fields changed."""
    return replace(CascadeSpec(name=name, structure="conventional"), **kw)


def proposed(K: tuple[float, float] = (0.3, 0.4), eps_rad_s: float = 2 * math.pi, tau_n_s: float = 0.010,
             name: str = "proposed", **kw: Any) -> CascadeSpec:
    """A Fig. 11 cascade with the modified Smith predictor in both pressure loops (paper's K1, K2, ε, τ_n)."""
    pred = tuple(PredictorSpec("msp", k, eps_rad_s, tau_n_s) for k in K)
    return replace(CascadeSpec(name=name, structure="proposed", predictor=pred), **kw)  # type: ignore[arg-type]


def controller_for(spec: CascadeSpec, plant: PlantConfig, source: str | Path | None = None) -> CascadeController:
    """The simulator's controller for ``spec``, with its valve inverse resolved.

    Parameters
    ----------
    spec : CascadeSpec
    plant : PlantConfig
        Used for ``valve_model = "plant"`` (the plant's own valve law).
    source : path, optional
        The controller file; a relative ``valve_model`` path is taken from its folder.
    """
    if abs(spec.ts_s - plant.timing.ts_s) > 1e-12:
        raise InputError(source or spec.name, "controller.ts_s",
                         f"{spec.ts_s} s differs from the plant's sample time {plant.timing.ts_s} s")
    if spec.valve_model == "plant":
        return CascadeController(spec, PlantValveInverse(plant))
    path = Path(spec.valve_model)
    if not path.is_absolute() and source is not None:
        path = Path(source).parent / path
    if not path.is_file():
        raise InputError(source or "controller", "controller.valve_model", f"valve model file not found: {path}")
    from pneuid.identify.valve_model import load_valve

    return CascadeController(spec, as_valve_inverse(load_valve(path)))
