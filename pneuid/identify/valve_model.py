"""The identified valve model: NL (commands, pressure → ṁ) and NL⁻¹ (ṁ, pressure → commands).

A :class:`ValveModel` holds one :class:`ValveMap` per valve (order u1_in, u1_out, u2_in, u2_out),
the valve delay and lag, and the conditions it was identified at. It evaluates on numpy arrays
(vectorised) and gives the same maps as ``casadi.Function`` objects for the controllers and the
tuner. It is saved as JSON (:meth:`ValveModel.save`) and read back by :func:`load_valve`.

Flows are *isothermal-equivalent*: the ṁ that the isothermal chamber equation (5),
Ṗ = (−P V̇ + ṁ R T)/V, needs to reproduce the logged pressures. That is what (8) computes, so the
controller's ṁ_ref and this model speak the same units.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

from pneuid import plausibility, tables
from pneuid.config import VALVE_NAMES
from pneuid.errors import InputError
from pneuid.identify import basis
from pneuid.io import write_json
from pneuid.models.ops import CASADI, NUMPY

FORMAT = "pneuid.valve_model"
"""Value of the ``format`` key of a saved valve model."""
VERSION = 1
"""Version of the JSON layout written by :meth:`ValveModel.save`."""
U_MAX_V = 10.0
"""Top of the command range [V] (the simulator and the valves accept 0–10 V)."""


@dataclass(frozen=True, eq=False)
class ValveMap:
    """Static flow map of one valve (see :mod:`pneuid.identify.basis` for the model family).

    Parameters
    ----------
    name : str
        ``u1_in``, ``u1_out``, ``u2_in`` or ``u2_out``.
    u_crack_V : float
        Cracking voltage u_c [V]: no flow at or below it.
    u_sat_V : float
        Saturation voltage u_s [V]: the flow no longer grows above it.
    p_lo_Pa, p_hi_Pa : float
        Chamber-pressure range of the identification data [Pa abs] (where the map was seen).
    coefficients : ndarray, shape (d+1, m+1)
        Bernstein coefficients a_ik [kg/s]; a_0k = 0 and non-decreasing in i (monotone map).
    variable : str
        Pressure variable of the polynomial: ``"sqrt_ratio"`` (σ = √(1 − P_down/P_up), flow
        scaled by P_up/P_s) or ``"pressure"`` (P itself).
    x_lo, x_hi : float, optional
        Range of the pressure variable (default: the pressure range, for ``"pressure"``).
    p_supply_Pa, p_ambient_Pa : float
        Supply and ambient pressure the map refers to [Pa abs] (P_ref = p_supply_Pa).
    """

    name: str
    u_crack_V: float
    u_sat_V: float
    p_lo_Pa: float
    p_hi_Pa: float
    coefficients: np.ndarray
    variable: str = "pressure"
    x_lo: float | None = None
    x_hi: float | None = None
    p_supply_Pa: float = 501325.0
    p_ambient_Pa: float = 101325.0

    def __post_init__(self) -> None:
        a = np.array(self.coefficients, dtype=float, copy=True)
        a.setflags(write=False)
        object.__setattr__(self, "coefficients", a)
        if self.variable not in basis.VARIABLES:
            raise ValueError(f"variable must be one of {basis.VARIABLES}, got {self.variable!r}")
        if self.x_lo is None:
            object.__setattr__(self, "x_lo", float(self.p_lo_Pa) if self.variable == "pressure" else 0.0)
        if self.x_hi is None:
            object.__setattr__(self, "x_hi", float(self.p_hi_Pa) if self.variable == "pressure" else 1.0)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ValveMap):
            return NotImplemented
        keys = ("name", "u_crack_V", "u_sat_V", "p_lo_Pa", "p_hi_Pa", "variable", "x_lo", "x_hi",
                "p_supply_Pa", "p_ambient_Pa")
        return all(getattr(self, k) == getattr(other, k) for k in keys) and np.array_equal(
            self.coefficients, other.coefficients)

    __hash__ = None  # type: ignore[assignment]

    @property
    def supply(self) -> bool:
        """True for a supply-side valve (flow into the chamber), False for an exhaust valve."""
        return self.name.endswith("_in")

    @property
    def degree(self) -> tuple[int, int]:
        """(d, m): degree in the command and in the pressure variable."""
        return self.coefficients.shape[0] - 1, self.coefficients.shape[1] - 1

    def _at_pressure(self, p: Any, ops: SimpleNamespace) -> list[Any]:
        """Univariate Bernstein coefficients in the command of the map at chamber pressure p."""
        d, m = self.degree
        fac, w = basis.pressure_feature(p, self.supply, self.variable, self.x_lo, self.x_hi, self.p_supply_Pa,
                                        self.p_ambient_Pa, self.p_supply_Pa, ops)
        return [fac * b for b in basis.command_coefficients(self.coefficients.tolist(), w, d, m)]

    def node_pressures(self) -> np.ndarray:
        """Chamber pressures [Pa] at the m+1 nodes of the pressure variable (σ nodes mapped back to P)."""
        x = np.linspace(self.x_lo, self.x_hi, self.degree[1] + 1)
        if self.variable == "pressure":
            return x
        r = 1.0 - x**2
        return self.p_supply_Pa * r if self.supply else self.p_ambient_Pa / np.maximum(r, 1e-9)

    def flow(self, u: Any, p: Any, ops: SimpleNamespace = NUMPY) -> Any:
        """Flow magnitude q(u, P) ≥ 0 [kg/s] at command u [V] and chamber pressure P [Pa]."""
        v = basis.unit_interval(u, self.u_crack_V, self.u_sat_V, ops)
        return basis.bernstein_eval(self._at_pressure(p, ops), v)

    def max_flow(self, p: Any, ops: SimpleNamespace = NUMPY) -> Any:
        """Flow at saturation q(u_s, P) [kg/s]: the most this valve can pass at pressure P."""
        return self._at_pressure(p, ops)[-1]

    def command(self, q: Any, p: Any, ops: SimpleNamespace = NUMPY, bisections: int = 16,
                newton: int = 3) -> tuple[Any, Any]:
        """Command u [V] with q(u, P) = q for 0 < q < max_flow(P); (u, saturated).

        Outside that range: q ≥ max_flow gives u = u_s and saturated = 1; q ≤ 0 gives u = u_c
        (the caller parks the valve).
        """
        b = self._at_pressure(p, ops)
        qmax = b[-1]
        sat = q >= qmax
        v = basis.invert_unit(b, ops.fmin(q, qmax), ops, bisections, newton)
        v = ops.where(sat, 1.0, ops.where(q <= 0, 0.0, v))
        u = self.u_crack_V + v * (self.u_sat_V - self.u_crack_V)
        return u, ops.where(sat, 1.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {"name": self.name, "kind": "supply" if self.supply else "exhaust",
                "u_crack_V": self.u_crack_V, "u_sat_V": self.u_sat_V,
                "p_range_Pa": [self.p_lo_Pa, self.p_hi_Pa],
                "pressure_variable": self.variable, "variable_range": [self.x_lo, self.x_hi],
                "coefficients_kg_s": self.coefficients.tolist()}


@dataclass(frozen=True)
class ValveCommands:
    """Result of NL⁻¹: the two commands of one chamber and whether the wanted flow was out of reach.

    Unpacks as ``u_in, u_out = model.commands(...)``.

    Attributes
    ----------
    u_in, u_out : ndarray
        Supply- and exhaust-valve commands [V].
    saturated : ndarray of bool
        True where the wanted |ṁ| exceeds what the open valve passes at that pressure (the
        valve is at its saturation voltage and the flow delivered is less than asked).
    """

    u_in: np.ndarray
    u_out: np.ndarray
    saturated: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter((self.u_in, self.u_out))


def _chamber_index(chamber: int) -> tuple[int, int]:
    if chamber not in (1, 2):
        raise ValueError(f"chamber must be 1 or 2, got {chamber!r}")
    return 2 * (chamber - 1), 2 * (chamber - 1) + 1


@dataclass(frozen=True)
class ValveModel:
    """The identified valve nonlinearity NL of both chambers, its inverse, delay and lag.

    Parameters
    ----------
    valves : tuple of 4 ValveMap
        In the order u1_in, u1_out, u2_in, u2_out.
    transport_delay_s : float
        Pure delay τ [s] from command to valve opening.
    lag_s : float
        First-order lag T [s] of the opening after the delay (0 when the fit had none).
    p_supply_Pa, p_ambient_Pa, temperature_K : float
        Conditions of the identification runs (the map is valid at this supply pressure).
    park : str
        Where NL⁻¹ puts the valve that should not flow: ``"crack"`` (default) parks it
        ``park_margin_V`` below its cracking voltage (zero flow, and it opens without dead band
        at the next sample, as the paper's NL⁻¹ needs); ``"zero"`` parks it at 0 V.
    park_margin_V : float
        Margin below cracking of a parked valve [V].
    fit : dict
        What the fit reported (parameters with standard errors, NRMSE per run, warnings);
        informative, not needed to evaluate the model.
    """

    valves: tuple[ValveMap, ValveMap, ValveMap, ValveMap]
    transport_delay_s: float
    lag_s: float = 0.0
    p_supply_Pa: float = 501325.0
    p_ambient_Pa: float = 101325.0
    temperature_K: float = 293.15
    park: str = "crack"
    park_margin_V: float = 0.1
    fit: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if len(self.valves) != 4 or [v.name for v in self.valves] != list(VALVE_NAMES):
            raise ValueError(f"valves must be 4 ValveMaps named {', '.join(VALVE_NAMES)}")
        if self.park not in ("crack", "zero"):
            raise ValueError("park must be 'crack' or 'zero'")
        object.__setattr__(self, "valves", tuple(self.valves))

    # -- delay -----------------------------------------------------------------------------------
    @property
    def delay_s(self) -> float:
        """Effective valve delay τ + T [s]: the dead time a Smith predictor should use (τ_n).

        A pure delay τ followed by a first-order lag T has its step-response centroid at τ + T;
        this is the "about 10 ms" of the paper's Fig. 4.
        """
        return self.transport_delay_s + self.lag_s

    @property
    def degree(self) -> tuple[int, int]:
        """(d, m): polynomial degree in the command and in the pressure."""
        return self.valves[0].degree

    # -- numpy -----------------------------------------------------------------------------------
    def parked_command(self, valve: int) -> float:
        """Command [V] of a parked valve (see ``park``)."""
        if self.park == "zero":
            return 0.0
        return max(self.valves[valve].u_crack_V - self.park_margin_V, 0.0)

    def valve_flow(self, valve: int | str, u: Any, p: Any) -> np.ndarray:
        """Flow of one valve into its chamber [kg/s]: ≥ 0 for a supply valve, ≤ 0 for an exhaust valve.

        Parameters
        ----------
        valve : int or str
            0..3 or its name (u1_in, u1_out, u2_in, u2_out).
        u : array_like
            Command [V].
        p : array_like
            Chamber pressure [Pa abs].
        """
        j = VALVE_NAMES.index(valve) if isinstance(valve, str) else int(valve)
        vm = self.valves[j]
        q = vm.flow(np.asarray(u, dtype=float), np.asarray(p, dtype=float), NUMPY)
        return np.asarray(q if vm.supply else -q, dtype=float)

    def mass_flow(self, chamber: int, u_in: Any, u_out: Any, p: Any) -> np.ndarray:
        """NL: net isothermal-equivalent mass flow into chamber 1 or 2 [kg/s].

        Parameters
        ----------
        chamber : int
            1 or 2.
        u_in, u_out : array_like
            Commands of the chamber's supply and exhaust valve [V] (broadcast together).
        p : array_like
            Chamber pressure P_i [Pa abs].

        Returns
        -------
        numpy.ndarray
            ṁ_i = q_in(u_in, P_i) − q_out(u_out, P_i) [kg/s].
        """
        i, o = _chamber_index(chamber)
        return self.valve_flow(i, u_in, p) + self.valve_flow(o, u_out, p)

    def commands(self, chamber: int, mdot: Any, p: Any) -> ValveCommands:
        """NL⁻¹: the commands (u_in, u_out) [V] that realise the wanted ṁ [kg/s] at pressure P [Pa].

        ṁ > 0 opens the supply valve (exhaust parked), ṁ < 0 the exhaust valve (supply parked),
        ṁ = 0 parks both. The map is strictly monotone in the command, so the command is
        unique; a wanted flow beyond the valve's reach at that pressure gives its saturation
        voltage and ``saturated = True``.

        Returns
        -------
        ValveCommands
            Unpacks as ``(u_in, u_out)``; ``.saturated`` flags unreachable flows.
        """
        i, o = _chamber_index(chamber)
        mdot = np.asarray(mdot, dtype=float)
        p = np.asarray(p, dtype=float)
        mdot, p = np.broadcast_arrays(mdot, p)
        u_fill, s_fill = self.valves[i].command(np.maximum(mdot, 0.0), p, NUMPY)
        u_vent, s_vent = self.valves[o].command(np.maximum(-mdot, 0.0), p, NUMPY)
        u_in = np.where(mdot > 0, u_fill, self.parked_command(i))
        u_out = np.where(mdot < 0, u_vent, self.parked_command(o))
        sat = np.where(mdot > 0, s_fill > 0, np.where(mdot < 0, s_vent > 0, False))
        return ValveCommands(np.asarray(u_in, float), np.asarray(u_out, float), np.asarray(sat, bool))

    # -- CasADi ----------------------------------------------------------------------------------
    def flow_function(self, valve: int | str) -> ca.Function:
        """``q(u, p) -> mdot``: one valve's signed flow into its chamber, as a CasADi Function."""
        j = VALVE_NAMES.index(valve) if isinstance(valve, str) else int(valve)
        vm = self.valves[j]
        u, p = ca.SX.sym("u"), ca.SX.sym("p")
        q = vm.flow(u, p, CASADI)
        return ca.Function(f"nl_{vm.name}", [u, p], [q if vm.supply else -q], ["u", "p"], ["mdot"])

    def mass_flow_function(self, chamber: int) -> ca.Function:
        """NL of chamber 1 or 2 as a CasADi Function ``(u_in, u_out, p) -> mdot`` (SX, scalar; use ``.map``)."""
        i, o = _chamber_index(chamber)
        u_in, u_out, p = ca.SX.sym("u_in"), ca.SX.sym("u_out"), ca.SX.sym("p")
        m = self.valves[i].flow(u_in, p, CASADI) - self.valves[o].flow(u_out, p, CASADI)
        return ca.Function(f"nl_{chamber}", [u_in, u_out, p], [m], ["u_in", "u_out", "p"], ["mdot"])

    def commands_function(self, chamber: int, with_saturation: bool = False, bisections: int = 16,
                          newton: int = 3) -> ca.Function:
        """NL⁻¹ of chamber 1 or 2 as a CasADi Function ``(mdot, p) -> (u_in, u_out[, saturated])``.

        The inverse is unrolled in the graph (``bisections`` halvings of the command interval,
        then ``newton`` Newton steps inside the last bracket), so it is exact to about
        (u_s − u_c)·2^−bisections before the Newton steps and differentiable; no solver runs
        inside. Same parking and saturation rules as :meth:`commands`; ``saturated`` is 1.0
        where the wanted flow is beyond reach.
        """
        i, o = _chamber_index(chamber)
        mdot, p = ca.SX.sym("mdot"), ca.SX.sym("p")
        u_fill, s_fill = self.valves[i].command(ca.fmax(mdot, 0.0), p, CASADI, bisections, newton)
        u_vent, s_vent = self.valves[o].command(ca.fmax(-mdot, 0.0), p, CASADI, bisections, newton)
        u_in = ca.if_else(mdot > 0, u_fill, self.parked_command(i))
        u_out = ca.if_else(mdot < 0, u_vent, self.parked_command(o))
        outs, names = [u_in, u_out], ["u_in", "u_out"]
        if with_saturation:
            outs.append(ca.if_else(mdot > 0, s_fill, ca.if_else(mdot < 0, s_vent, 0.0)))
            names.append("saturated")
        return ca.Function(f"nl_inv_{chamber}", [mdot, p], outs, ["mdot", "p"], names)

    # -- persistence -----------------------------------------------------------------------------
    def with_fit(self, fit: dict[str, Any]) -> ValveModel:
        """A copy carrying ``fit`` (the fit's report data)."""
        return replace(self, fit=dict(fit))

    def to_dict(self) -> dict[str, Any]:
        """The JSON layout (see :func:`load_valve`)."""
        d, m = self.degree
        return {
            "format": FORMAT, "version": VERSION,
            "model": ("per valve: tensor-product Bernstein polynomial in the command and a pressure variable "
                      "(see valves[].pressure_variable), monotone in the command; pneuid.identify.basis"),
            "flow": "isothermal-equivalent mass flow into the chamber, kg/s",
            "degree": {"command": d, "pressure": m},
            "delay": {"transport_s": self.transport_delay_s, "lag_s": self.lag_s, "effective_s": self.delay_s},
            "conditions": {"p_supply_Pa": self.p_supply_Pa, "p_ambient_Pa": self.p_ambient_Pa,
                           "temperature_K": self.temperature_K},
            "park": {"mode": self.park, "margin_V": self.park_margin_V},
            "valves": [v.to_dict() for v in self.valves],
            "fit": self.fit,
        }

    def save(self, path: str | Path) -> Path:
        """Write the model as JSON, atomically."""
        return write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, data: Any, source: str | Path = "<valve model>", warn: bool = True) -> ValveModel:
        """Check and build a model from its JSON layout; :class:`InputError` on any problem.

        Borderline values give a :class:`~pneuid.plausibility.PlausibilityWarning` (``warn``); an
        optional ``"plausibility": {"accept": [...]}`` object waives the checks of the keys it names.
        """
        return _from_dict(data, str(source), warn)


def _numbers(src: str, where: str, value: Any) -> None:
    """Every leaf of a nested list must be a real number (``np.array`` would turn "1.5" into 1.5)."""
    stack = [value]
    while stack:
        v = stack.pop()
        if isinstance(v, list):
            stack.extend(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(src, where, f"must be an array of numbers, found {tables.shown(v)}")


def _object(data: Any, src: str, where: str) -> dict[str, Any]:
    """``data`` if it is a JSON object."""
    return tables.table(data, src, where or None, what="object")


def _take(data: Any, name: str, src: str, where: str, check: Any = tables.number, **options: Any) -> Any:
    """``data[name]`` of the object ``data`` (a missing key is an error), passed through ``check``."""
    return tables.take(_object(data, src, where), name, src, where, check, **options)


def _from_dict(data: Any, src: str, warn: bool = True) -> ValveModel:
    if not isinstance(data, dict):
        raise InputError(src, None, "not a valve model (the top level must be a JSON object)")
    if data.get("format") != FORMAT:
        raise InputError(src, "format", f"not a pneuid valve model (expected format {FORMAT!r})")
    if data.get("version") != VERSION:
        raise InputError(src, "version", f"unsupported version {data.get('version')!r} (this pneuid reads {VERSION})")
    deg = _take(data, "degree", src, "", _object)
    d = _take(deg, "command", src, "degree", tables.whole, lo=1, hi=12)
    m = _take(deg, "pressure", src, "degree", tables.whole, lo=0, hi=12)
    delay = _take(data, "delay", src, "", _object)
    tau = _take(delay, "transport_s", src, "delay", ge=0.0)
    lag = _take(delay, "lag_s", src, "delay", ge=0.0)
    cond = _take(data, "conditions", src, "", _object)
    ps = _take(cond, "p_supply_Pa", src, "conditions", gt=0.0)
    pa = _take(cond, "p_ambient_Pa", src, "conditions", gt=0.0)
    temp = _take(cond, "temperature_K", src, "conditions", gt=0.0)
    park = data.get("park", {"mode": "crack", "margin_V": 0.1})
    mode = _take(park, "mode", src, "park", tables.choice, options=("crack", "zero"))
    margin = _take(park, "margin_V", src, "park")
    valves_raw = _take(data, "valves", src, "", lambda v, *_: v)
    if not isinstance(valves_raw, list) or len(valves_raw) != 4:
        raise InputError(src, "valves", "must be a list of 4 valves (u1_in, u1_out, u2_in, u2_out)")
    valves = []
    for j, (name, raw) in enumerate(zip(VALVE_NAMES, valves_raw)):
        where = tables.key("valves", j)
        if _take(raw, "name", src, where, lambda v, *_: v) != name:
            raise InputError(src, f"{where}.name", f"expected {name!r}, got {tables.shown(raw['name'])}")
        uc = _take(raw, "u_crack_V", src, where)
        us = _take(raw, "u_sat_V", src, where)
        if not us > uc:
            raise InputError(src, f"{where}.u_sat_V", f"must exceed u_crack_V ({us!r} ≤ {uc!r})")
        plo, phi = _take(raw, "p_range_Pa", src, where, tables.bounds_pair, gt=0.0)
        coef = _take(raw, "coefficients_kg_s", src, where, lambda v, *_: v)
        _numbers(src, f"{where}.coefficients_kg_s", coef)
        try:
            a = np.array(coef, dtype=float)
        except (TypeError, ValueError):
            raise InputError(src, f"{where}.coefficients_kg_s", "must be a (d+1) × (m+1) array of numbers") from None
        if a.shape != (d + 1, m + 1) or not np.all(np.isfinite(a)):
            raise InputError(src, f"{where}.coefficients_kg_s",
                             f"must be a finite {d + 1} × {m + 1} array (degree {d}, {m}), got shape {a.shape}")
        if np.any(a[0] != 0.0):
            raise InputError(src, f"{where}.coefficients_kg_s", "first row must be zero (no flow at cracking)")
        if np.any(np.diff(a, axis=0) < 0):
            raise InputError(src, f"{where}.coefficients_kg_s",
                             "must be non-decreasing down each column (the map must be monotone in the command)")
        var = tables.take(raw, "pressure_variable", src, where, tables.choice, default="pressure",
                          options=basis.VARIABLES)
        # a pressure-variable map spans its pressure range unless it says otherwise
        xlo, xhi = tables.take(raw, "variable_range", src, where, tables.bounds_pair,
                               default=(plo, phi) if var == "pressure" else tables.REQUIRED)
        valves.append(ValveMap(name, uc, us, plo, phi, a, var, xlo, xhi, ps, pa))
    fit = _object(data.get("fit", {}), src, "fit")
    accept = plausibility.parse_accept(data.get(plausibility.ACCEPT_TABLE), src, plausibility.VALVE_MODEL_KEYS,
                                       plausibility.ACCEPT_TABLE)
    model = ValveModel(tuple(valves), tau, lag, ps, pa, temp, mode, margin, fit)  # type: ignore[arg-type]
    plausibility.report(plausibility.valve_model_findings(model), src, accept, warn=warn)
    return model


def load_valve(path: str | Path) -> ValveModel:
    """Read a valve model written by ``pneuid fit-valve`` (or :meth:`ValveModel.save`).

    Parameters
    ----------
    path : str or Path
        The JSON file.

    Returns
    -------
    ValveModel

    Raises
    ------
    InputError
        Missing file, invalid JSON, or a layout that breaks the model's guarantees (wrong
        shapes, flow at cracking, a map that is not monotone in the command).
    """
    from pneuid import checks  # the API refuses what the command line refuses
    checks.path(path)
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, None, f"not valid JSON ({exc})") from None
    return _from_dict(data, str(path))


def model_from_increments(deltas: Sequence[np.ndarray], cracks: Sequence[float], sats: Sequence[float],
                          p_ranges: Sequence[tuple[float, float]], degree: tuple[int, int], variable: str = "sqrt_ratio",
                          x_ranges: Sequence[tuple[float, float]] | None = None, **kw: Any) -> ValveModel:
    """Build a :class:`ValveModel` from per-valve increments δ (d·(m+1),) and the other parameters.

    Keyword arguments go to :class:`ValveModel` (``transport_delay_s``, ``lag_s``, ``p_supply_Pa`` …).
    """
    d, m = degree
    ps = float(kw.get("p_supply_Pa", 501325.0))
    pa = float(kw.get("p_ambient_Pa", 101325.0))
    xr = list(x_ranges) if x_ranges is not None else [None] * 4
    maps = tuple(ValveMap(name, float(uc), float(us), float(pr[0]), float(pr[1]),
                          basis.increments_to_coefficients(np.maximum(np.asarray(dl, float), 0.0), d, m),
                          variable, None if x is None else float(x[0]), None if x is None else float(x[1]), ps, pa)
                 for name, dl, uc, us, pr, x in zip(VALVE_NAMES, deltas, cracks, sats, p_ranges, xr))
    return ValveModel(maps, **kw)  # type: ignore[arg-type]
