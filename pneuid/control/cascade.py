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

With a ``[feedforward]`` table (:class:`FeedforwardSpec`) steps 1 and 3 use the model feedforward
instead: the force of the stage model along the reference in f_ref, and a pressure-rate feedforward
(inertia, friction and the chambers' air spring) computed from the reference τ_p ahead, with the
compensator then driven by the feedback part of Ṗ_i,cmd only.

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

from pneuid import tables
from pneuid.config import R_AIR, PlantConfig
from pneuid.control.blocks import PI, Block, DiscreteSS, Lead, Notch, Series
from pneuid.control.interface import Controller
from pneuid.control.inverse import PlantValveInverse, ValveInverse, as_valve_inverse
from pneuid.control.predictors import DelayCompensator, ModifiedSmithPredictor, NoPredictor, SmithPredictor
from pneuid.errors import InputError
from pneuid.io import read_toml, write_toml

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
        "none", "smith" (Fig. 5 with P_n = 1/s) or "msp" (docs/design.md §7).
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


FEEDFORWARD_TERMS = ("inertia", "viscous", "coulomb", "air_spring")
"""Terms the model feedforward may hold (the ``terms`` of a ``[feedforward]`` table)."""
PREVIEW_COLUMNS = ("x_ref_pre_m", "v_ref_pre_m_s", "a_ref_pre_m_s2", "j_ref_pre_m_s3")
"""Exogenous inputs of a controller with a model feedforward: the reference at t + τ_p."""
PREVIEW_MAX_S = 0.1
"""Largest feedforward preview τ_p [s] a controller file may give (valve delays are milliseconds)."""


@dataclass(frozen=True)
class MassEstimate:
    """On-line estimate M̂ of the moving mass that scales the model feedforward's inertial terms.

    Recursive least squares on the force balance of the stage (6) with the nominal friction, every
    signal through one low-pass H(s) = ω_f²/(s + ω_f)² (bilinear at T_s), so that the acceleration is
    that of the filtered encoder reading and needs no raw double differentiation::

        y = H[f̂] − c·sH[x_m] − F_c·tanh(sH[x_m]/v_c),   φ = s²H[x_m],   y = M φ,   f̂ = A(P_1,m − P_2,m)

        k = P φ/(λ + φ² P),  M̂ ← clip(M̂ + k (y − φ M̂), M_lo, M_hi),  P ← min((P − k φ P)/λ, P_max)

    updated only while |φ| ≥ ``min_accel_m_s2`` (at rest the regressor carries no information and the
    forgetting would only inflate P).  It starts at the feedforward's ``mass_kg`` with P = P_max.
    The measured force f̂ is that of the true pressures whatever the valves and the chambers do, so
    the estimate does not depend on the pressure loops' model (docs/design.md §9.7).

    Parameters
    ----------
    bounds_kg : (float, float)
        M_lo, M_hi [kg]: the range M̂ is held in.
    forgetting : float
        Forgetting factor λ in (0, 1] per update (memory of about T_s/(1 − λ) of excitation).
    filter_hz : float
        Corner f_f = ω_f/2π of H [Hz], below the structural mode.
    min_accel_m_s2 : float
        Smallest |φ| [m/s²] that updates the estimate.
    p_max_s4_m2 : float
        P_max [s⁴/m²]: the initial and the largest covariance (P_max·φ² ≫ λ: fast adaptation).
    """

    bounds_kg: tuple[float, float]
    forgetting: float = 0.998
    filter_hz: float = 30.0
    min_accel_m_s2: float = 0.1
    p_max_s4_m2: float = 100.0

    def __post_init__(self) -> None:
        lo, hi = self.bounds_kg
        if not 0.0 < lo < hi:
            raise ValueError(f"mass estimate bounds_kg must be 0 < low < high, got {self.bounds_kg!r}")
        if not 0.0 < self.forgetting <= 1.0:
            raise ValueError(f"mass estimate forgetting must lie in (0, 1], got {self.forgetting!r}")
        if self.filter_hz <= 0 or self.min_accel_m_s2 < 0 or self.p_max_s4_m2 <= 0:
            raise ValueError("mass estimate filter_hz and p_max_s4_m2 must be positive, min_accel_m_s2 ≥ 0")

    def to_dict(self) -> dict[str, Any]:
        return {"bounds_kg": list(self.bounds_kg), "forgetting": self.forgetting, "filter_hz": self.filter_hz,
                "min_accel_m_s2": self.min_accel_m_s2, "p_max_s4_m2": self.p_max_s4_m2}

    def filter(self, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of H, sH, s²H at T_s (bilinear, prewarped at f_f); outputs (H, sH, s²H)."""
        import scipy.signal

        w = 2.0 * math.pi * self.filter_hz
        w = 2.0 / ts * math.tan(w * ts / 2.0)  # prewarped: the corner stays at f_f
        Ac = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
        Bc = np.array([[0.0], [w * w]])
        Cc = np.array([[1.0, 0.0], [0.0, 1.0], [-w * w, -2.0 * w]])
        Dc = np.array([[0.0], [0.0], [w * w]])
        Ad, Bd, Cd, Dd, _ = scipy.signal.cont2discrete((Ac, Bc, Cc, Dc), ts, method="bilinear")
        return Ad, Bd, Cd, Dd

    def rest_state(self, ts: float) -> np.ndarray:
        """Filter state for a constant unit input (the filter starts at rest at the first measurement)."""
        Ad, Bd, _, _ = self.filter(ts)
        return np.linalg.solve(np.eye(2) - Ad, Bd[:, 0])


MASS_ESTIMATE_STATES = 6
"""States of the mass estimate: the filters of x_m and f̂ (two each), M̂ and P."""


@dataclass(frozen=True)
class FeedforwardSpec:
    """Model-based feedforward with delay preview (the ``[feedforward]`` table of a controller file).

    The force the stage model asks for along the reference r = (x_ref, v_ref, a_ref) is

        f_ff(r) = M·a_ref + c·v_ref + F_c·tanh(v_ref/v_c)

    (each term only when named in ``terms``). It enters the force reference f_ref = f_fb + f_ff(r(t))
    and so, by (7), the pressure references P_i,ref of the feedback, which are compared with the
    pressures measured at t. The pressure-rate feedforward is computed from the reference at
    t + τ_p, so that the valves, a delay τ later, deliver it on time:

        Ṗ_i,ff(t) = ±ḟ_ff(r(t + τ_p))/(2A) + air spring,     ḟ_ff = M·j_ref + c·a_ref + F_c·tanh'(v/v_c)·a/v_c

    and, with ``air_spring``, the compression the chambers owe at the reference position:
    n·P_i,d·V̇_i/V_i at t + τ_p (what a polytropic chamber needs, with P_i,d = P_set ± f_ff/(2A) and
    V_i, V̇_i from x_ref, v_ref) less P_i,d·V̇_i/V_i at t (what (8) already supplies through the
    measured P_i and V̇_i). With a preview the dead-time compensator is driven by the feedback part of
    Ṗ_i,cmd only: the feedforward's pressure arrives when the reference asks for it, so it is no
    part of the prediction (driving the predictor with the previewed feedforward too would make it
    predict the pressure at t + τ and the feedback would cancel the preview).

    Parameters
    ----------
    terms : tuple of str
        Subset of :data:`FEEDFORWARD_TERMS`.
    preview_s : float
        Preview τ_p [s], a whole number of samples (the modelled valve delay; 0: none).
    mass_kg : float
        Moving mass M [kg] of the design model.
    viscous_N_s_m : float
        Viscous friction c [N·s/m].
    coulomb_N : float
        Coulomb friction F_c [N].
    coulomb_velocity_m_s : float
        Velocity v_c [m/s] over which the Coulomb force changes sign (a smooth sign).
    polytropic_n : float
        Polytropic index n [-] of the chambers (1: isothermal, what (8) assumes).
    mass_estimate : MassEstimate or None
        On-line estimate of M that replaces ``mass_kg`` in the inertial terms (None: off, the
        default; the ``[feedforward.mass_estimate]`` table).
    """

    terms: tuple[str, ...] = ("inertia", "viscous", "air_spring")
    preview_s: float = 0.0
    mass_kg: float = 10.0
    viscous_N_s_m: float = 0.0
    coulomb_N: float = 0.0
    coulomb_velocity_m_s: float = 1.0e-3
    polytropic_n: float = 1.0
    mass_estimate: MassEstimate | None = None

    def __post_init__(self) -> None:
        if self.mass_estimate is not None and "inertia" not in self.terms:
            raise ValueError("a mass estimate scales the inertia term: terms must hold \"inertia\"")
        bad = [t for t in self.terms if t not in FEEDFORWARD_TERMS]
        if bad:
            raise ValueError(f"feedforward terms must be among {FEEDFORWARD_TERMS}, got {bad[0]!r}")
        if not 0.0 <= self.preview_s <= PREVIEW_MAX_S:
            raise ValueError(f"preview_s must lie in [0, {PREVIEW_MAX_S}] s, got {self.preview_s!r}")
        if self.coulomb_velocity_m_s <= 0:
            raise ValueError("coulomb_velocity_m_s must be positive")

    def preview_samples(self, ts: float) -> int:
        """τ_p in whole samples of T_s."""
        return int(round(self.preview_s / ts))

    def to_dict(self) -> dict[str, Any]:
        out = {"terms": list(self.terms), "preview_s": self.preview_s, "mass_kg": self.mass_kg,
               "viscous_N_s_m": self.viscous_N_s_m, "coulomb_N": self.coulomb_N,
               "coulomb_velocity_m_s": self.coulomb_velocity_m_s, "polytropic_n": self.polytropic_n}
        if self.mass_estimate is not None:  # off: the table as before
            out["mass_estimate"] = self.mass_estimate.to_dict()
        return out

    def force(self, x: Any, v: Any, a: Any, j: Any) -> tuple[Any, Any]:
        """(f_ff [N], ḟ_ff [N/s]) along a reference (numpy or CasADi), with the terms not named left out."""
        del x  # no position-dependent force in the stage model (6)
        M = self.mass_kg if "inertia" in self.terms else 0.0
        c = self.viscous_N_s_m if "viscous" in self.terms else 0.0
        fc = self.coulomb_N if "coulomb" in self.terms else 0.0
        return _ff_force(M, c, fc, self.coulomb_velocity_m_s, v, a, j)


def _ff_force(M: Any, c: Any, fc: Any, vc: Any, v: Any, a: Any, j: Any) -> tuple[Any, Any]:
    th = ca.tanh(v / vc) if isinstance(v, (ca.SX, ca.MX)) else np.tanh(np.asarray(v) / vc)
    return M * a + c * v + fc * th, M * j + c * a + fc * (1 - th * th) * a / vc


LEARNED_COLUMN = "f_learn_N"
"""Column of a learned feedforward table (``feedforward.csv``): the force added to f_ref per sample [N]."""


@dataclass(frozen=True)
class LearnedFeedforward:
    """A feedforward force table learned for one repeated trajectory (``pneuid learn``).

    Sample k of the table is added to the force reference f_ref at the controller's k-th sample
    after start (the trajectory's sample k); after its end it adds nothing.

    Parameters
    ----------
    file : str
        The CSV (``time_s``, ``f_learn_N``), relative to the controller file or absolute.
    values : tuple of float
        f_L[k] [N].
    """

    file: str
    values: tuple[float, ...]

    def array(self, n: int) -> np.ndarray:
        """The first ``n`` samples of the table, zero past its end [N]."""
        out = np.zeros(n)
        m = min(n, len(self.values))
        out[:m] = self.values[:m]
        return out

    def digest(self) -> str:
        """SHA-256 of the values (part of the controller's key)."""
        return hashlib.sha256(np.asarray(self.values, dtype=float).tobytes()).hexdigest()[:16]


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
    model_feedforward : FeedforwardSpec or None
        The model feedforward with preview (the ``[feedforward]`` table); None: the paper's (9),
        M·a_ref in f_ref with the simulation plant's M.
    learned : LearnedFeedforward or None
        A learned force table added to f_ref (the ``[learned]`` table naming its CSV).
    valve_model_sha256 : str or None
        SHA-256 of the valve model file as it was when the controller file was written
        (``[controller] valve_model_sha256``, docs/design.md §9.8); :meth:`save` records it,
        :func:`load_controller` checks it.  None: not recorded (``"plant"``, or a file written before
        the checksum was recorded).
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
    model_feedforward: FeedforwardSpec | None = None
    learned: LearnedFeedforward | None = None
    valve_model_sha256: str | None = None

    def __post_init__(self) -> None:
        if self.model_feedforward is not None and not self.feedforward:
            raise ValueError("a model feedforward needs feedforward = true")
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
        if self.valve_model_sha256 is not None and self.valve_model != "plant":
            out["controller"]["valve_model_sha256"] = self.valve_model_sha256
        for i in (0, 1):
            d = loop(self.pressure[i], "1_s", "1_s2")
            d["predictor"] = asdict(self.predictor[i])
            out[f"pressure{i + 1}"] = d
        if self.model_feedforward is not None:
            out["feedforward"] = self.model_feedforward.to_dict()
        if self.learned is not None:
            out["learned"] = {"file": self.learned.file, "samples": len(self.learned.values),
                              "sha256": self.learned.digest()}
        if self.achieved:
            out["achieved"] = self.achieved
        return out

    def save(self, path: str | Path) -> Path:
        """Write the controller file (TOML), atomically.

        The valve model file it names (relative to ``path``'s folder) is recorded by its SHA-256
        (``valve_model_sha256``) as it is now, so that a later change of that file is found at load.
        """
        spec = self
        if self.valve_model != "plant":
            vm = _valve_path(self.valve_model, path)
            if vm.is_file():
                spec = replace(self, valve_model_sha256=file_sha256(vm))
        return write_toml(path, spec.to_dict())

    def key(self) -> str:
        """Content hash of everything compiled into the controller."""
        d = self.to_dict()
        d.pop("achieved", None)
        d["controller"].pop("valve_model_sha256", None)  # the valve model's values enter the compiled graph
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex), as ``[controller] valve_model_sha256`` records it."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _valve_path(valve_model: str, controller_path: str | Path | None) -> Path:
    """The valve model file a controller names, a relative name taken from the controller file's folder."""
    path = Path(valve_model)
    if not path.is_absolute() and controller_path is not None and str(controller_path) not in ("controller", ""):
        path = Path(controller_path).parent / path
    return path


# --------------------------------------------------------------------------- file reading
TAU_N_MAX_S = 1.0
"""Largest predictor delay τ_n [s] a controller file may give. Valve dead times are milliseconds
to tens of milliseconds; a τ_n of seconds is a value meant in ms, and its buffer (τ_n/T_s states)
would take minutes to compile."""
BUFFER_MAX_SAMPLES = 2000
"""Largest predictor buffer τ_n/T_s [samples] (the compiled step grows with it)."""
PREDICTOR_TYPES = ("none", "smith", "msp")
"""Values of a predictor table's ``type``."""
TS_RANGE_S = (1.0e-5, 0.1)
"""Sample times T_s [s] a controller file may give (10 µs to 100 ms)."""
K_MAX = 10.0
"""Largest predictor gain K [-]; K = 1 is the full Smith correction, the tuner uses 0.1–1."""
GAIN_LIMITS = {
    "position": (1.0e9, 1.0e12),
    "pressure": (1.0e5, 1.0e9),
}
"""Upper bounds of (k_p, k_i) per loop, beyond which a gain is refused as absurd.

Position loop, k_p [N/m] and k_i [N/(m·s)]: at 1e9 N/m a 1 µm error already asks for 1 kN, more
than a pneumatic cylinder of this kind delivers (A·(P_s − P_a) is a few hundred N), and the
1e12 bound puts the PI zero k_i/k_p at 1000 rad/s. Pressure loop, k_p [1/s] and k_i [1/s²]: the
loop around the integrating chamber crosses over near k_p rad/s, so 1e5 1/s is thirty times the
Nyquist rate of a 1 kHz controller, and 1e9 1/s² puts the PI zero at 1e4 rad/s."""


def _loop(table: Any, source: str, where: str, unit_p: str, unit_i: str, ts: float, kind: str) -> LoopGains:
    tables.table(table, source, where, required=True)
    allowed = {f"kp_{unit_p}", f"ki_{unit_i}", "lead_f_hz", "lead_phase_deg", "notches", "predictor"}
    tables.check_keys(table, allowed, source, where)
    kp_max, ki_max = GAIN_LIMITS[kind]
    kp = tables.take(table, f"kp_{unit_p}", source, where, gt=0.0, limit=kp_max)
    ki = tables.take(table, f"ki_{unit_i}", source, where, ge=0.0, limit=ki_max)
    nyquist = 0.5 / ts

    def frequency(t: dict[str, Any], name: str, w: str, **default: Any) -> Any:
        # A value past Nyquist is refused as implausible; one at Nyquist cannot be discretised either.
        f = tables.take(t, name, source, w, gt=0.0, limit=nyquist, **default)
        if f is not None and f >= nyquist:
            raise InputError(source, tables.key(w, name), f"must lie below the Nyquist frequency {nyquist:g} Hz")
        return f

    lead_f = frequency(table, "lead_f_hz", where, default=None)
    if "lead_phase_deg" in table and lead_f is None:
        raise InputError(source, f"{where}.lead_phase_deg", "given without lead_f_hz (the lead's centre)")
    lead_ph = tables.take(table, "lead_phase_deg", source, where, default=0.0)
    if lead_f is not None and not -90.0 < lead_ph < 90.0:
        raise InputError(source, f"{where}.lead_phase_deg", "must lie in (−90, 90) degrees")
    raw = table.get("notches", [])
    if not isinstance(raw, list):
        raise InputError(source, f"{where}.notches",
                         f"must be a list of tables (f_hz, depth_db, zeta), got {tables.shown(raw)}")
    notches = []
    for j, n in enumerate(raw):
        w = f"{where}.notches[{j}]"
        if not isinstance(n, dict):
            raise InputError(source, w, f"must be a table with f_hz, depth_db, zeta, got {tables.shown(n)}")
        tables.check_keys(n, {"f_hz", "depth_db", "zeta"}, source, w)
        notches.append((frequency(n, "f_hz", w),
                        tables.take(n, "depth_db", source, w, ge=0.0, limit=200.0),
                        tables.take(n, "zeta", source, w, default=0.3, gt=0.0, limit=100.0)))
    return LoopGains(kp, ki, lead_f, lead_ph, tuple(notches))


def _samples(delay_s: float, source: str, field: str, ts: float, most_s: float, what: str) -> int:
    """A delay [s] in whole samples of ``ts``; one beyond ``most_s`` is taken for a value meant in ms."""
    if delay_s > most_s:
        raise InputError(source, field, f"{delay_s:g} s is beyond {most_s:g} s: {what} is milliseconds "
                         f"(was {delay_s:g} ms meant, i.e. {delay_s / 1000:g} s?)")
    n = delay_s / ts
    if abs(n - round(n)) > 1e-6 * max(1.0, n):
        raise InputError(source, field, f"must be a whole number of samples of ts_s = {ts}")
    return round(n)


def _predictor(pt: Any, source: str, w: str, structure: str, ts: float) -> PredictorSpec:
    tables.table(pt, source, w)
    tables.check_keys(pt, {"type", "K", "eps_rad_s", "tau_n_s"}, source, w)
    kind = tables.take(pt, "type", source, w, tables.choice, default="none", options=PREDICTOR_TYPES)
    if structure == "conventional" and kind != "none":
        raise InputError(source, f"{w}.type", "the conventional structure (Fig. 10) has no predictor")
    need = kind == "msp"
    K = tables.take(pt, "K", source, w, default=tables.REQUIRED if need else 1.0, ge=0.0, limit=K_MAX)
    eps = tables.take(pt, "eps_rad_s", source, w, default=tables.REQUIRED if need else 0.0, ge=0.0)
    tau = tables.take(pt, "tau_n_s", source, w, default=tables.REQUIRED if kind != "none" else 0.010, gt=0.0)
    if kind != "none":
        n = _samples(tau, source, f"{w}.tau_n_s", ts, TAU_N_MAX_S, "a valve dead time")
        if n > BUFFER_MAX_SAMPLES:
            raise InputError(source, f"{w}.tau_n_s", f"{tau:g} s is {n} samples of ts_s = {ts:g} s "
                             f"(at most {BUFFER_MAX_SAMPLES} samples)")
    return PredictorSpec(kind, K, eps, tau)


def _feedforward(table: Any, source: str, ts: float) -> FeedforwardSpec:
    """The ``[feedforward]`` table: every value checked, one :class:`InputError` per problem."""
    w = "feedforward"
    tables.table(table, source, w)
    tables.check_keys(table, {"terms", "preview_s", "mass_kg", "viscous_N_s_m", "coulomb_N",
                              "coulomb_velocity_m_s", "polytropic_n", "mass_estimate"}, source, w)
    terms = table.get("terms", list(FeedforwardSpec.terms))
    if not isinstance(terms, list) or not all(isinstance(t, str) for t in terms):
        raise InputError(source, f"{w}.terms", f"must be a list of names among {', '.join(FEEDFORWARD_TERMS)}, "
                         f"got {tables.shown(terms)}")
    for t in terms:
        if t not in FEEDFORWARD_TERMS:
            raise InputError(source, f"{w}.terms", f"unknown term {t!r} (expected: {', '.join(FEEDFORWARD_TERMS)})")
    if len(set(terms)) != len(terms):
        raise InputError(source, f"{w}.terms", "names a term twice")
    preview = tables.take(table, "preview_s", source, w, default=0.0, ge=0.0)
    _samples(preview, source, f"{w}.preview_s", ts, PREVIEW_MAX_S, "a valve delay")
    mass = tables.take(table, "mass_kg", source, w, gt=0.0, limit=1.0e4,
                       default=tables.REQUIRED if "inertia" in terms else FeedforwardSpec.mass_kg)
    n_poly = tables.take(table, "polytropic_n", source, w, default=1.0)
    if not 1.0 <= n_poly <= 1.4:
        raise InputError(source, f"{w}.polytropic_n", f"must lie in [1, 1.4] (isothermal to adiabatic), got {n_poly:g}")
    return FeedforwardSpec(
        terms=tuple(terms), preview_s=preview, mass_kg=mass,
        viscous_N_s_m=tables.take(table, "viscous_N_s_m", source, w, default=0.0, ge=0.0, limit=1.0e6),
        coulomb_N=tables.take(table, "coulomb_N", source, w, default=0.0, ge=0.0, limit=1.0e5),
        coulomb_velocity_m_s=tables.take(table, "coulomb_velocity_m_s", source, w, default=1.0e-3, gt=0.0,
                                         limit=10.0),
        polytropic_n=n_poly,
        mass_estimate=_mass_estimate(table["mass_estimate"], source, ts, mass, terms) if "mass_estimate" in table
        else None,
    )


def _mass_estimate(table: Any, source: str, ts: float, mass: float, terms: list[str]) -> MassEstimate:
    """The ``[feedforward.mass_estimate]`` table, every value checked."""
    w = "feedforward.mass_estimate"
    tables.table(table, source, w)
    tables.check_keys(table, {"bounds_kg", "forgetting", "filter_hz", "min_accel_m_s2", "p_max_s4_m2"}, source, w)
    if "inertia" not in terms:
        raise InputError(source, w, "scales the inertia term, which feedforward.terms does not hold")
    if "bounds_kg" not in table:
        raise InputError(source, f"{w}.bounds_kg", "is missing ([low, high] of the moving mass in kg)")
    lo, hi = tables.bounds_pair(table["bounds_kg"], source, f"{w}.bounds_kg", gt=0.0)
    if not lo <= mass <= hi:
        raise InputError(source, f"{w}.bounds_kg", f"[{lo:g}, {hi:g}] does not hold feedforward.mass_kg = {mass:g}")
    lam = tables.take(table, "forgetting", source, w, default=MassEstimate.forgetting, gt=0.0)
    if lam > 1.0:
        raise InputError(source, f"{w}.forgetting", f"must lie in (0, 1], got {lam:g}")
    fh = tables.take(table, "filter_hz", source, w, default=MassEstimate.filter_hz, gt=0.0)
    if fh >= 0.25 / ts:
        raise InputError(source, f"{w}.filter_hz", f"{fh:g} Hz must lie below a quarter of the sample rate "
                         f"({0.25 / ts:g} Hz)")
    return MassEstimate((lo, hi), lam, fh,
                        tables.take(table, "min_accel_m_s2", source, w, default=MassEstimate.min_accel_m_s2,
                                    ge=0.0),
                        tables.take(table, "p_max_s4_m2", source, w, default=MassEstimate.p_max_s4_m2, gt=0.0))


def _learned(table: Any, source: str) -> LearnedFeedforward:
    """The ``[learned]`` table and its CSV (relative paths from the controller file's folder)."""
    w = "learned"
    tables.table(table, source, w)
    tables.check_keys(table, {"file", "samples", "sha256"}, source, w)
    name = tables.take(table, "file", source, w, tables.string, non_empty=True)
    path = Path(name)
    if not path.is_absolute() and source not in ("controller", ""):
        path = Path(source).parent / path
    if not path.is_file():
        raise InputError(source, f"{w}.file", f"feedforward table not found: {path}")
    import pandas as pd

    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot be read as CSV ({exc})") from None
    if LEARNED_COLUMN not in frame.columns:
        raise InputError(path, LEARNED_COLUMN, "missing column")
    values = pd.to_numeric(frame[LEARNED_COLUMN], errors="coerce").to_numpy(dtype=float)
    if len(values) == 0 or not np.all(np.isfinite(values)):
        bad = int(np.argmax(~np.isfinite(values))) if len(values) else 0
        raise InputError(path, f"{LEARNED_COLUMN} row {bad + 2}", "must be a finite number" if len(values) else "no rows")
    if np.max(np.abs(values)) > 1.0e4:
        raise InputError(path, LEARNED_COLUMN, f"{np.max(np.abs(values)):g} N is beyond the plausible 1e4 N")
    learned = LearnedFeedforward(name, tuple(float(v) for v in values))
    if "samples" in table and table["samples"] != len(values):
        raise InputError(source, f"{w}.samples", f"says {table['samples']!r}, the table has {len(values)} rows")
    if "sha256" in table:
        recorded = tables.take(table, "sha256", source, w, tables.string, non_empty=True)
        if recorded != learned.digest():
            raise InputError(source, f"{w}.sha256", f"{path} was changed since {source} was written "
                                                    f"(its values hash to {learned.digest()}, the file records {recorded})")
    return learned


def controller_from_dict(data: dict[str, Any], source: str = "controller") -> CascadeSpec:
    """Build a :class:`CascadeSpec` from the TOML layout of :meth:`CascadeSpec.to_dict`.

    Every malformed or implausible value (see :data:`GAIN_LIMITS`, :data:`TAU_N_MAX_S`,
    :data:`BUFFER_MAX_SAMPLES`, :data:`TS_RANGE_S`, :data:`K_MAX`) raises an :class:`InputError`
    naming ``source``, the key and the problem; nothing else escapes.
    """
    tables.document(data, source)
    tables.check_keys(data, {"controller", "position", "pressure1", "pressure2", "achieved", "feedforward", "learned"},
                      source, "")
    head = tables.table(data.get("controller"), source, "controller", required=True)
    tables.check_keys(head, {"name", "structure", "ts_s", "feedforward", "velocity_filter_hz", "valve_model",
                             "valve_model_sha256"}, source, "controller")
    structure = tables.take(head, "structure", source, "controller", tables.choice, options=STRUCTURES)
    ts = tables.take(head, "ts_s", source, "controller", gt=0.0)
    if not TS_RANGE_S[0] <= ts <= TS_RANGE_S[1]:
        hint = " (was a time in ms meant?)" if ts > TS_RANGE_S[1] else ""
        raise InputError(source, "controller.ts_s",
                         f"{ts:g} s is outside {TS_RANGE_S[0]:g}–{TS_RANGE_S[1]:g} s{hint}")
    position = _loop(data.get("position"), source, "position", "N_m", "N_m_s", ts, "position")
    pressures, predictors = [], []
    for i in (1, 2):
        where = f"pressure{i}"
        pressures.append(_loop(data.get(where), source, where, "1_s", "1_s2", ts, "pressure"))
        predictors.append(_predictor(data[where].get("predictor", {"type": "none"}), source, f"{where}.predictor",
                                     structure, ts))
    achieved = tables.table(data.get("achieved", {}), source, "achieved")
    spec = CascadeSpec(
        name=tables.take(head, "name", source, "controller", tables.string, default="cascade", non_empty=True),
        structure=structure, ts_s=ts, position=position,
        pressure=(pressures[0], pressures[1]), predictor=(predictors[0], predictors[1]),
        feedforward=tables.take(head, "feedforward", source, "controller", tables.boolean, default=True),
        velocity_filter_hz=tables.take(head, "velocity_filter_hz", source, "controller", default=200.0, gt=0.0),
        valve_model=tables.take(head, "valve_model", source, "controller", tables.string, default="plant",
                                non_empty=True),
        achieved=achieved,
        model_feedforward=None,
    )
    if "valve_model_sha256" in head:
        spec = replace(spec, valve_model_sha256=_checked_valve_sha(head, spec.valve_model, source))
    if "feedforward" in data:
        ff = _feedforward(data["feedforward"], source, ts)
        if not spec.feedforward:
            raise InputError(source, "controller.feedforward",
                             "is false, but the file has a [feedforward] table (set it true or drop the table)")
        spec = replace(spec, model_feedforward=ff)
    if "learned" in data:
        spec = replace(spec, learned=_learned(data["learned"], source))
    _check_realisable(spec, source)
    return spec


def _checked_valve_sha(head: dict[str, Any], valve_model: str, source: str) -> str:
    """``valve_model_sha256``, checked against the valve model file it names (when that file is there).

    A missing file is left to :func:`controller_for`, which names it; a file whose bytes no longer
    hash to the recorded value was changed after the controller was tuned on it (docs/design.md §9.8).
    """
    w = "controller.valve_model_sha256"
    recorded = tables.take(head, "valve_model_sha256", source, "controller", tables.string, non_empty=True)
    if len(recorded) != 64 or any(c not in "0123456789abcdef" for c in recorded):
        raise InputError(source, w, f"{recorded!r} is not a SHA-256 (64 lower-case hex digits)")
    if valve_model == "plant":
        raise InputError(source, w, 'is given, but valve_model = "plant" names no file')
    path = _valve_path(valve_model, source)
    if source not in ("controller", "") and path.is_file():
        actual = file_sha256(path)
        if actual != recorded:
            raise InputError(source, w, f"the valve model {path} was changed since {source} was written "
                                        f"(it hashes to {actual}, the controller records {recorded})")
    return recorded


def _check_realisable(spec: CascadeSpec, source: str) -> None:
    """Discretise every block now, so a value the blocks refuse is named here, not in a traceback later."""
    parts: list[tuple[str, Any]] = [("position", spec.position.block)]
    parts += [(f"pressure{i + 1}", g.block) for i, g in enumerate(spec.pressure)]
    parts += [(f"pressure{i + 1}.predictor", p.compensator) for i, p in enumerate(spec.predictor)]
    for where, make in parts:
        try:
            make().discrete(spec.ts_s)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise InputError(source, where, f"cannot be realised at ts_s = {spec.ts_s:g} s ({exc})") from None


def load_controller(path: str | Path) -> CascadeSpec:
    """Read a controller file; every problem is an :class:`InputError` naming the key."""
    from pneuid import checks  # the API refuses what the command line refuses
    checks.path(path)
    return controller_from_dict(read_toml(path), str(path))


# --------------------------------------------------------------------------- the simulator's controller
LAYOUT_VERSION = 2
"""Version of the run-time parameter layout of :class:`CascadeController` (part of its structure key)."""


@dataclass(frozen=True)
class _Params:
    """Builds θ: numeric values in order, each slot later read back symbolically by the same name."""

    slots: list[tuple[str, np.ndarray]] = field(default_factory=list)

    def add(self, name: str, value: Any) -> None:
        self.slots.append((name, np.atleast_1d(np.asarray(value, dtype=float)).ravel(order="F")))

    def values(self) -> np.ndarray:
        return np.concatenate([v for _, v in self.slots]) if self.slots else np.zeros(0)


class _Reader:
    """Reads consecutive slices of the symbolic θ in the order :class:`_Params` wrote them."""

    def __init__(self, theta: Any) -> None:
        self.theta, self.at = theta, 0

    def take(self, rows: int, cols: int = 1) -> Any:
        n = rows * cols
        part = self.theta[self.at:self.at + n]
        self.at += n
        return ca.reshape(part, rows, cols) if n else ca.SX(rows, cols)


def _ss_theta(params: _Params, name: str, sys: DiscreteSS) -> None:
    for m, mat in zip("ABCD", (sys.A, sys.B, sys.C, sys.D)):
        params.add(f"{name}.{m}", mat)


def _ss_symbols(r: _Reader, n: int) -> tuple[Any, Any, Any, Any]:
    return r.take(n, n), r.take(n, 1), r.take(1, n), r.take(1, 1)


def _ss_step(mats: tuple[Any, Any, Any, Any], x: Any, u: Any) -> tuple[Any, Any]:
    A, B, C, D = mats
    return ca.mtimes(A, x) + ca.mtimes(B, u), ca.mtimes(C, x) + ca.mtimes(D, u)


class _SymbolicValveMap:
    """A :class:`~pneuid.identify.valve_model.ValveMap` whose numbers are CasADi symbols.

    It borrows the map's own ``command`` code (so NL⁻¹ stays the identified model's formula) while
    the coefficients, voltages and pressure range are read from θ at run time.
    """

    def __init__(self, template: Any, r: _Reader) -> None:
        from pneuid.identify.valve_model import ValveMap

        d, m = template.degree
        self.name, self.variable = template.name, template.variable
        a = r.take(d + 1, m + 1)
        self.coefficients = _SymbolicArray([[a[i, k] for k in range(m + 1)] for i in range(d + 1)])
        (self.u_crack_V, self.u_sat_V, self.x_lo, self.x_hi, self.p_supply_Pa,
         self.p_ambient_Pa) = ca.vertsplit(r.take(6))
        self._command = ValveMap.command
        self._at_pressure_fn = ValveMap._at_pressure

    supply = property(lambda self: self.name.endswith("_in"))
    degree = property(lambda self: (self.coefficients.shape[0] - 1, self.coefficients.shape[1] - 1))

    def _at_pressure(self, p: Any, ops: Any) -> list[Any]:
        return self._at_pressure_fn(self, p, ops)

    def command(self, q: Any, p: Any, ops: Any, bisections: int, newton: int) -> tuple[Any, Any]:
        return self._command(self, q, p, ops, bisections, newton)


class _SymbolicArray:
    """Nested list of symbols with the ``shape``/``tolist`` a ValveMap reads from its coefficients."""

    def __init__(self, rows: list[list[Any]]) -> None:
        self.rows = rows

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.rows), len(self.rows[0])

    def tolist(self) -> list[list[Any]]:
        return self.rows


def _valve_map_theta(params: _Params, name: str, vm: Any) -> None:
    params.add(f"{name}.coefficients", vm.coefficients)
    params.add(f"{name}.scalars", [vm.u_crack_V, vm.u_sat_V, vm.x_lo, vm.x_hi, vm.p_supply_Pa, vm.p_ambient_Pa])


def _inverse_iterations(model: Any) -> tuple[int, int]:
    # NL⁻¹ as the fitted model builds it with its defaults (export reads the same defaults).
    import inspect

    sig = inspect.signature(model.commands_function).parameters
    return int(sig["bisections"].default), int(sig["newton"].default)


def _is_fitted(inv: Any) -> bool:
    from pneuid.identify.valve_model import ValveModel

    return isinstance(inv, ValveModel)


class CascadeController(Controller):
    """The cascade of :class:`CascadeSpec` as a :class:`~pneuid.control.interface.Controller`.

    The compiled step depends only on the controller's *structure* (which blocks exist, so the
    number of states of each loop; the predictors' buffer lengths; the fitted valve polynomial's
    degree and pressure variable). The gains, the predictors' K and ε, the velocity filter, the
    feedforward switch and the fitted valve coefficients are the run-time parameters θ
    (:meth:`parameters`), so one compiled simulator serves every controller of one structure.

    Parameters
    ----------
    spec : CascadeSpec
    valve_inverse : ValveInverse, optional
        NL⁻¹; default: the simulation plant's own law (:class:`PlantValveInverse`). A fitted
        :class:`~pneuid.identify.valve_model.ValveModel` enters θ; any other inverse is built
        into the graph with its constants.
    """

    ext_names = (*TRAJECTORY_COLUMNS, "f_exc_N")
    ext_defaults = {"f_exc_N": 0.0}
    log_names = ("f_ref_N", "p1_ref_Pa", "p2_ref_Pa", "pdot1_cmd_Pa_s", "pdot2_cmd_Pa_s",
                 "mdot1_ref_kg_s", "mdot2_ref_kg_s", "w1_Pa", "w2_Pa", "v_est_m_s")

    def __init__(self, spec: CascadeSpec, valve_inverse: ValveInverse | None = None) -> None:
        self.spec = spec
        self.valve_inverse = valve_inverse
        if spec.model_feedforward is not None:
            # The model feedforward reads the reference τ_p ahead as well (an instance attribute:
            # controllers without it keep the class's inputs, so their files and exports are unchanged).
            self.ext_names = (*type(self).ext_names, *PREVIEW_COLUMNS)
            if spec.model_feedforward.mass_estimate is not None:
                self.log_names = (*type(self).log_names, "mass_est_kg")

    def complete_ext(self, frame: Any, plant: PlantConfig) -> Any:
        """Add the previewed reference columns (the reference τ_p ahead) when they are missing,
        and add a learned table's force to ``f_exc_N`` (kept as ``f_learn_N``).

        The scan is known in advance, so the reference at t + τ_p is the trajectory shifted by
        τ_p/T_s samples; past its end the last sample is held (a scan ends at rest).
        """
        if self.spec.learned is not None and LEARNED_COLUMN not in frame.columns:
            # The learned table plays through the excitation input, which f_ref adds (the exported
            # C wrapper adds it there too).
            f_exc = frame["f_exc_N"].to_numpy(dtype=float) if "f_exc_N" in frame.columns else np.zeros(len(frame))
            f_l = self.spec.learned.array(len(frame))
            frame = frame.assign(f_exc_N=f_exc + f_l, **{LEARNED_COLUMN: f_l})
        ff = self.spec.model_feedforward
        if ff is None or all(c in frame.columns for c in PREVIEW_COLUMNS):
            return frame
        missing = [c for c in TRAJECTORY_COLUMNS if c not in frame.columns]
        if missing:
            return frame  # the simulator names the missing columns
        n = ff.preview_samples(plant.timing.ts_s)
        cols = {}
        for src, dst in zip(TRAJECTORY_COLUMNS, PREVIEW_COLUMNS):
            v = frame[src].to_numpy(dtype=float)
            cols[dst] = np.concatenate([v[n:], np.repeat(v[-1:], min(n, len(v)))]) if len(v) else v
        return frame.assign(**cols)

    def _parts(self, ts: float) -> tuple[Any, ...]:
        cx = self.spec.position.block().discrete(ts)
        cp = [g.block().discrete(ts) for g in self.spec.pressure]
        pr = [p.compensator().discrete(ts) for p in self.spec.predictor]
        return cx, cp, pr

    @property
    def _mass_estimate(self) -> MassEstimate | None:
        mff = self.spec.model_feedforward
        return mff.mass_estimate if mff is not None else None

    def n_state(self, ts: float) -> int:
        cx, cp, pr = self._parts(ts)
        n_est = MASS_ESTIMATE_STATES if self._mass_estimate is not None else 0
        return cx.n_states + sum(c.n_states for c in cp) + sum(p.n_states for p in pr) + 2 + n_est

    def _inverse(self, plant: PlantConfig) -> Any:
        return self.valve_inverse or PlantValveInverse(plant)

    def _structure(self, plant: PlantConfig) -> dict[str, Any]:
        """Everything that shapes the compiled graph (and nothing that θ carries)."""
        ts = plant.timing.ts_s
        cx, cp, pr = self._parts(ts)
        inv = self._inverse(plant)
        if _is_fitted(inv):
            valve: Any = {"fitted": [(v.name, v.variable, *v.degree) for v in inv.valves],
                          "iterations": _inverse_iterations(inv)}
        elif isinstance(inv, PlantValveInverse):
            # The plant's law is built in with its constants: the plant is compiled in anyway.
            valve = {"plant": hashlib.sha256(repr(inv).encode()).hexdigest()[:16]}
        else:
            valve = {"custom": f"{type(inv).__module__}.{type(inv).__qualname__}",
                     "instance": repr(inv) if _hashable(inv) else str(id(inv))}
        return {"layout": LAYOUT_VERSION, "ts_s": ts,
                "loops": [cx.n_states, cp[0].n_states, cp[1].n_states],
                "predictors": [(p.filter.n_states, [n for n, _ in p.taps]) for p in pr],
                "valve": valve, **({"model_feedforward": 1} if self.spec.model_feedforward else {}),
                **({"mass_estimate": 1} if self._mass_estimate is not None else {})}

    def structure_key(self, plant: PlantConfig) -> str:
        d = json.dumps(self._structure(plant), sort_keys=True, default=str)
        return f"cascade_{hashlib.sha256(d.encode()).hexdigest()[:16]}"

    def _theta(self, plant: PlantConfig) -> _Params:
        ts = plant.timing.ts_s
        cx, cp, pr = self._parts(ts)
        params = _Params()
        _ss_theta(params, "position", cx)
        for i in (0, 1):
            _ss_theta(params, f"pressure{i + 1}", cp[i])
        for i in (0, 1):
            f = pr[i].filter
            params.add(f"predictor{i + 1}.A", f.A)
            params.add(f"predictor{i + 1}.B", f.B)
            params.add(f"predictor{i + 1}.C", f.C)
            params.add(f"predictor{i + 1}.taps", [g for _, g in pr[i].taps])
        params.add("feedforward", 1.0 if self.spec.feedforward else 0.0)
        params.add("velocity_filter", math.exp(-2 * math.pi * self.spec.velocity_filter_hz * ts))
        mff = self.spec.model_feedforward
        if mff is not None:
            params.add("model_ff.coefficients", [
                mff.mass_kg if "inertia" in mff.terms else 0.0,
                mff.viscous_N_s_m if "viscous" in mff.terms else 0.0,
                mff.coulomb_N if "coulomb" in mff.terms else 0.0,
                mff.coulomb_velocity_m_s,
                mff.polytropic_n if "air_spring" in mff.terms else 0.0,
                1.0 if "air_spring" in mff.terms else 0.0,
            ])
            # Weight of Ṗ_ff in the compensator's input: 1 without a preview (the paper's loop, whose
            # prediction and unpreviewed references agree), 0 with one (see FeedforwardSpec).
            params.add("model_ff.predictor_weight", 0.0 if mff.preview_samples(ts) > 0 else 1.0)
            est = mff.mass_estimate
            if est is not None:
                for m, mat in zip("ABCD", est.filter(ts)):
                    params.add(f"mass_estimate.{m}", mat)
                params.add("mass_estimate.scalars", [est.forgetting, est.bounds_kg[0], est.bounds_kg[1],
                                                     est.min_accel_m_s2, est.p_max_s4_m2])
        inv = self._inverse(plant)
        if _is_fitted(inv):
            for j, vm in enumerate(inv.valves):
                _valve_map_theta(params, vm.name, vm)
                params.add(f"{vm.name}.parked", inv.parked_command(j))
        return params

    def parameters(self, plant: PlantConfig) -> np.ndarray:
        return self._theta(plant).values()

    def initial_state(self, plant: PlantConfig, y0: np.ndarray) -> np.ndarray:
        ts = plant.timing.ts_s
        x = np.zeros(self.n_state(ts))
        est = self._mass_estimate
        end = len(x) - (MASS_ESTIMATE_STATES if est is not None else 0)
        x[end - 2] = y0[2]  # previous encoder reading for the velocity estimate
        if est is not None:
            # the filters at rest at the first measurement, M̂ at the feedforward's mass, P at P_max
            rest = est.rest_state(ts)
            x[end:end + 2] = rest * y0[2]
            x[end + 2:end + 4] = rest * plant.geometry.area_m2 * (y0[0] - y0[1])
            x[end + 4] = self.spec.model_feedforward.mass_kg  # type: ignore[union-attr]
            x[end + 5] = est.p_max_s4_m2
        return x

    def _nl_inverse(self, plant: PlantConfig, r: _Reader) -> list[Any]:
        """Per chamber ``(mdot, p) -> (u_in, u_out)`` as Python callables on SX."""
        inv = self._inverse(plant)
        if not _is_fitted(inv):
            return [inv.commands_function(1), inv.commands_function(2)]
        from pneuid.models.ops import CASADI

        bisections, newton = _inverse_iterations(inv)
        maps, parked = [], []
        for vm in inv.valves:
            maps.append(_SymbolicValveMap(vm, r))
            parked.append(r.take(1))

        def chamber(i: int) -> Any:
            fill_map, vent_map = maps[2 * i], maps[2 * i + 1]

            # The same rules as ValveModel.commands_function: the idle valve is parked.
            def nl_inv(mdot: Any, p: Any) -> tuple[Any, Any]:
                u_fill, _ = fill_map.command(ca.fmax(mdot, 0.0), p, CASADI, bisections, newton)
                u_vent, _ = vent_map.command(ca.fmax(-mdot, 0.0), p, CASADI, bisections, newton)
                return (ca.if_else(mdot > 0, u_fill, parked[2 * i]),
                        ca.if_else(mdot < 0, u_vent, parked[2 * i + 1]))

            return nl_inv

        return [chamber(0), chamber(1)]

    def step_function(self, plant: PlantConfig) -> ca.Function:
        ts = plant.timing.ts_s
        if abs(ts - self.spec.ts_s) > 1e-12:
            raise ValueError(f"controller sample time {self.spec.ts_s} s differs from the plant's {ts} s")
        cx, cp, pr = self._parts(ts)
        g, c = plant.geometry, plant.conditions
        A, M, pset, RT = g.area_m2, g.mass_kg, plant.p_set, R_AIR * c.temperature_K

        nx = self.n_state(ts)
        n_theta = self.parameters(plant).size
        xc = ca.SX.sym("xc", nx)
        y = ca.SX.sym("y", 3)
        ext = ca.SX.sym("ext", len(self.ext_names))
        theta = ca.SX.sym("theta", n_theta)
        r = _Reader(theta)
        # θ is read in the order _theta wrote it.
        sx_mats = _ss_symbols(r, cx.n_states)
        sp_mats = [_ss_symbols(r, cp[i].n_states) for i in (0, 1)]
        pr_mats = []
        for i in (0, 1):
            nf = pr[i].filter.n_states
            pr_mats.append((r.take(nf, nf), r.take(nf, 1), r.take(1, nf), r.take(len(pr[i].taps))))
        ff, a_v = r.take(1), r.take(1)
        mff = None
        est_mats = None
        if self.spec.model_feedforward is not None:
            mff = ca.vertsplit(r.take(6)) + [r.take(1)]
            if self._mass_estimate is not None:
                est_mats = (r.take(2, 2), r.take(2, 1), r.take(3, 2), r.take(3, 1), ca.vertsplit(r.take(5)))
        nl_inv = self._nl_inverse(plant, r)
        if r.at != n_theta:  # pragma: no cover - a programming error, not a user's
            raise RuntimeError(f"theta layout mismatch: read {r.at} of {n_theta}")

        x_ref, v_ref, a_ref, j_ref, f_exc, *pre = ca.vertsplit(ext)
        sizes = [cx.n_states, cp[0].n_states, cp[1].n_states, pr[0].n_states, pr[1].n_states, 1, 1]
        if est_mats is not None:
            sizes.append(MASS_ESTIMATE_STATES)
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        part = [xc[offs[i]:offs[i + 1]] for i in range(len(sizes))]

        # 1–2: position loop and force split (7)
        sx_next, f_fb = _ss_step(sx_mats, part[0], x_ref - y[2])
        pred_w = None
        est_next, m_hat = None, None
        if est_mats is not None:
            est_next, m_hat = _mass_estimate_step(est_mats, part[7], A * (y[0] - y[1]), y[2], mff)
            mff = [m_hat, *mff[1:]]
        if mff is None:
            f_ref = f_fb + ff * M * a_ref + f_exc
            pdot_ff = [ff * M * j_ref / (2 * A), -ff * M * j_ref / (2 * A)]
        else:
            f_ref, pdot_ff, pred_w = self._model_feedforward(plant, mff, f_fb, f_exc, (x_ref, v_ref, a_ref, j_ref),
                                                             pre)
        p_ref = [pset + f_ref / (2 * A), pset - f_ref / (2 * A)]

        # velocity estimate for V̇ in (8): backward difference through a first-order low-pass
        x_prev, v_f = part[5], part[6]
        v_est = a_v * v_f + (1 - a_v) * (y[2] - x_prev) / ts
        V = g.volumes(y[2])
        dV = (A * v_est, -A * v_est)

        nexts, u_out, logs = [sx_next], [], {}
        for i in (0, 1):
            sp_next, w, spr_next, pdot_cmd = self._pressure_loop(
                pr[i], pr_mats[i], sp_mats[i], part[1 + i], part[3 + i], p_ref[i], y[i], pdot_ff[i], pred_w)
            mdot_ref = (pdot_cmd * V[i] + y[i] * dV[i]) / RT  # (8)
            u_in_i, u_out_i = nl_inv[i](mdot_ref, y[i])
            nexts += [sp_next]
            logs[i] = (pdot_cmd, mdot_ref, w, spr_next)
            u_out += [u_in_i, u_out_i]
        xc_next = ca.vertcat(nexts[0], nexts[1], nexts[2], logs[0][3], logs[1][3], y[2], v_est,
                             *([est_next] if est_next is not None else []))
        log = ca.vertcat(f_ref, p_ref[0], p_ref[1], logs[0][0], logs[1][0], logs[0][1], logs[1][1],
                         logs[0][2], logs[1][2], v_est, *([m_hat] if m_hat is not None else []))
        return ca.Function("cascade", [xc, y, ext, theta], [xc_next, ca.vertcat(*u_out), log])

    @staticmethod
    def _model_feedforward(plant: PlantConfig, mff: list[Any], f_fb: Any, f_exc: Any, now: tuple[Any, ...],
                           pre: list[Any]) -> tuple[Any, list[Any], Any]:
        """f_ref and Ṗ_i,ff of :class:`FeedforwardSpec` (θ holds M, c, F_c, v_c, n, the air-spring switch)."""
        g, A, pset = plant.geometry, plant.geometry.area_m2, plant.p_set
        M, c, fc, vc, n_poly, spring, pred_w = mff
        f_now, _ = _ff_force(M, c, fc, vc, now[1], now[2], now[3])
        f_pre, fdot_pre = _ff_force(M, c, fc, vc, pre[1], pre[2], pre[3])
        f_ref = f_fb + f_now + f_exc
        V_now, V_pre = g.volumes(now[0]), g.volumes(pre[0])
        pdot_ff = []
        for i, sign in ((0, 1.0), (1, -1.0)):
            # Air spring at the reference position: what a polytropic chamber needs τ_p ahead, less
            # what (8) supplies now from the measured P_i and V̇_i (approximated by the reference's).
            need = n_poly * (pset + sign * f_pre / (2 * A)) * sign * A * pre[1] / V_pre[i]
            given = (pset + sign * f_now / (2 * A)) * sign * A * now[1] / V_now[i]
            pdot_ff.append(sign * fdot_pre / (2 * A) + need - spring * given)
        return f_ref, pdot_ff, pred_w

    @staticmethod
    def _pressure_loop(pr: Any, pr_mats: tuple[Any, ...], sp_mats: tuple[Any, ...], xs: Any, xp: Any,
                       p_ref: Any, p_m: Any, pdot_ff: Any, pred_w: Any = None) -> tuple[Any, Any, Any, Any]:
        """One pressure loop with its dead-time compensator (the taps' delays are structure, weights θ).

        The compensator is driven by Ṗ_cmd, or with ``pred_w`` by Ṗ_fb + pred_w·Ṗ_ff.
        """
        Af, Bf, Cf, gains = pr_mats
        nf, nb = pr.filter.n_states, pr.buffer_length
        if pr.n_states:
            xf, buf = xp[:nf], xp[nf:]
            w = ca.mtimes(Cf, xf)
        else:
            xf, buf, w = xp, xp, ca.SX(0)
        sp_next, pdot_fb = _ss_step(sp_mats, xs, p_ref - (p_m + w))
        pdot_cmd = pdot_fb + pdot_ff
        if not pr.n_states:
            return sp_next, w, ca.SX(0, 1), pdot_cmd
        u_pred = pdot_cmd if pred_w is None else pdot_fb + pred_w * pdot_ff
        v = 0
        for j, (n, _) in enumerate(pr.taps):
            v = v + gains[j] * (u_pred if n == 0 else buf[n - 1])
        xf_next = ca.mtimes(Af, xf) + ca.mtimes(Bf, v)
        buf_next = ca.vertcat(u_pred, buf[: nb - 1]) if nb else buf
        return sp_next, w, ca.vertcat(xf_next, buf_next), pdot_cmd


def _mass_estimate_step(mats: tuple[Any, ...], xe: Any, f_hat: Any, x_m: Any, mff: list[Any]) -> tuple[Any, Any]:
    """One RLS step of :class:`MassEstimate`: (next estimator state, M̂ for this sample's feedforward).

    ``xe`` = [filter of x_m (2), filter of f̂ (2), M̂, P]; ``mff`` the feedforward's θ (c, F_c, v_c read).
    """
    Af, Bf, Cf, Df, (lam, m_lo, m_hi, a_min, p_max) = mats
    _m, c, fc, vc = mff[0], mff[1], mff[2], mff[3]
    sx, sf, m_prev, P = xe[0:2], xe[2:4], xe[4], xe[5]
    ox = ca.mtimes(Cf, sx) + Df * x_m  # (H, sH, s²H)[x_m]
    of = ca.mtimes(Cf, sf) + Df * f_hat
    phi = ox[2]
    y = of[0] - c * ox[1] - fc * ca.tanh(ox[1] / vc)
    k = P * phi / (lam + phi * phi * P)
    excited = ca.fabs(phi) >= a_min
    m_new = ca.if_else(excited, ca.fmin(ca.fmax(m_prev + k * (y - phi * m_prev), m_lo), m_hi), m_prev)
    p_new = ca.if_else(excited, ca.fmin((P - k * phi * P) / lam, p_max), P)
    nxt = ca.vertcat(ca.mtimes(Af, sx) + Bf * x_m, ca.mtimes(Af, sf) + Bf * f_hat, m_new, p_new)
    return nxt, m_new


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
    from pneuid import checks  # the API refuses what the command line refuses
    checks.instance(spec, CascadeSpec, "spec", "a CascadeSpec (pneuid.load_controller)"), checks.instance(plant, PlantConfig, "plant")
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


def model_feedforward(plant: PlantConfig, valve_model: Any | None = None,
                      terms: tuple[str, ...] | None = None) -> FeedforwardSpec:
    """The ``[feedforward]`` table of the model feedforward for ``plant`` and a fitted valve model.

    Parameters
    ----------
    plant : PlantConfig
        The design plant: M, c (``structure.viscous_N_s_m``), n (``conditions.polytropic_n``) and,
        where the configuration has one, a Coulomb force ``structure.coulomb_N`` [N].
    valve_model : ValveModel, optional
        The fitted valve model; its delay τ + T [s] (transport delay plus lag) sets the preview.
        Default: the plant's valve delay plus mean lag.
    terms : tuple of str, optional
        Default: inertia, viscous (when c > 0), coulomb (when F_c > 0) and air_spring.

    Returns
    -------
    FeedforwardSpec
        With the preview τ_p = τ + T + T_s/2 (the zero-order hold of the command adds half a sample
        on average) rounded to whole samples of T_s.
    """
    ts = plant.timing.ts_s
    delay = float(valve_model.delay_s) if valve_model is not None else plant.total_delay_s
    c = float(plant.structure.viscous_N_s_m)
    fc = float(getattr(plant.structure, "coulomb_N", 0.0))
    if terms is None:
        terms = ("inertia",) + (("viscous",) if c > 0 else ()) + (("coulomb",) if fc > 0 else ()) + ("air_spring",)
    preview = min(round((delay + ts / 2) / ts), int(PREVIEW_MAX_S / ts)) * ts
    return FeedforwardSpec(terms=tuple(terms), preview_s=float(preview), mass_kg=float(plant.geometry.mass_kg),
                           viscous_N_s_m=c, coulomb_N=fc, polytropic_n=float(plant.conditions.polytropic_n))


def with_model_feedforward(spec: CascadeSpec, plant: PlantConfig, valve_model: Any | None = None) -> CascadeSpec:
    """``spec`` with the model feedforward of :func:`model_feedforward` (``pneuid tune`` for ``beyond``)."""
    return replace(spec, feedforward=True, model_feedforward=model_feedforward(plant, valve_model))


def fitted_valve_model(controller: CascadeController) -> Any | None:
    """The fitted valve model ``controller`` inverts, or None when it uses the plant's own valve law.

    A fitted model carries its own transport delay and lag τ_v, which then enter the design model;
    with the plant's law the design model takes the plant's.
    """
    inv = controller.valve_inverse
    return inv if hasattr(inv, "transport_delay_s") else None
