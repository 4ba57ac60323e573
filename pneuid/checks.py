"""Argument checks of the public functions: the Python API refuses what the command line refuses.

Each check raises :class:`~pneuid.errors.InputError` with one line naming the argument and the problem
(the line the command line prints after ``error:``), instead of an AttributeError deep inside or a
result computed from NaN. The module imports nothing of pneuid but :mod:`pneuid.errors`, so any
layer can use it; the classes a check expects are passed in by the caller.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from pneuid.errors import InputError, SolverError

__all__ = ["ArgumentError", "SimulationDiverged", "controller", "finite", "instance", "json_nonfinite", "path",
           "simulation_state", "valve_model", "valve_timing"]


class ArgumentError(InputError, ValueError, TypeError):
    """A bad argument of a public function: an :class:`~pneuid.errors.InputError` (one line, what the command
    line prints), and a ``ValueError``/``TypeError`` as Python code expects of a bad argument."""


def _names(types: type | tuple[type, ...]) -> str:
    ts = types if isinstance(types, tuple) else (types,)
    return " or ".join("None" if t is type(None) else t.__name__ for t in ts)


def instance(value: Any, types: type | tuple[type, ...], name: str, what: str | None = None) -> Any:
    """``value`` if it is one of ``types`` (``type(None)`` allowed among them), else InputError naming ``name``."""
    allowed = types if isinstance(types, tuple) else (types,)
    # a bool is an int to isinstance, never a number to a user
    if not isinstance(value, allowed) or (isinstance(value, bool) and bool not in allowed):
        raise ArgumentError(name, None, f"expected {what or _names(types)}, got {type(value).__name__} "
                                        f"{_short(value)}")
    return value


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def controller(value: Any, name: str = "controller") -> Any:
    """Anything the simulator can close the loop with (it has ``ext_names``, ``step_function``,
    ``initial_state`` and ``parameters``, as a :class:`~pneuid.control.interface.Controller` does)."""
    need = ("ext_names", "step_function", "initial_state", "parameters")
    if isinstance(value, (str, os.PathLike)) or not all(hasattr(value, a) for a in need):
        raise ArgumentError(name, None, f"expected a Controller (pneuid.controller_for(spec, plant)), got "
                                     f"{type(value).__name__} {_short(value)}")
    return value


def path(value: Any, name: str = "path") -> Any:
    """A file path: a str or an ``os.PathLike`` (not a Run, a dict, a number ...)."""
    if not isinstance(value, (str, os.PathLike)):
        raise ArgumentError(name, None, f"expected a path (str or pathlib.Path), got {type(value).__name__} "
                                        f"{_short(value)}")
    return value


def finite(value: Any, name: str, *, positive: bool = False, nonnegative: bool = False) -> Any:
    """A number or an array of numbers, every one finite (and > 0 or ≥ 0 if asked); ``None`` passes."""
    if value is None:
        return value
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ArgumentError(name, None, f"expected a number, got {type(value).__name__} {_short(value)}") from None
    if isinstance(value, bool) or a.dtype == object:
        raise ArgumentError(name, None, f"expected a number, got {type(value).__name__} {_short(value)}")
    bad = np.flatnonzero(~np.isfinite(a.ravel()))
    if bad.size:
        where = f" (element {int(bad[0])})" if a.ndim else ""
        raise ArgumentError(name, None, f"must be finite, got {float(a.ravel()[bad[0]])!r}{where}")
    if positive and np.any(a <= 0):
        raise ArgumentError(name, None, f"must be > 0, got {_short(value)}")
    if nonnegative and np.any(a < 0):
        raise ArgumentError(name, None, f"must be ≥ 0, got {_short(value)}")
    return value


def valve_model(model: Any, name: str = "valve model") -> Any:
    """A fitted valve model with finite numbers only: a model with NaN coefficients (a fit that diverged)
    must not reach a tuning or a simulation."""
    for field in ("p_supply_Pa", "p_ambient_Pa", "temperature_K", "transport_delay_s", "lag_s"):
        v = getattr(model, field, None)
        if v is not None and not (isinstance(v, (int, float, np.floating)) and math.isfinite(float(v))):
            raise ArgumentError(name, field, f"{v!r} is not finite: a failed fit's model? fit the valves again")
    for i, vm in enumerate(getattr(model, "valves", ()) or ()):
        for field in ("u_crack_V", "u_sat_V", "p_lo_Pa", "p_hi_Pa"):
            v = getattr(vm, field, None)
            if v is not None and not math.isfinite(float(v)):
                raise ArgumentError(name, f"valves[{i}].{field}", f"{v!r} is not finite: a failed fit's model? fit the "
                                                               "valves again")
        c = np.asarray(getattr(vm, "coefficients", np.zeros(0)), dtype=float)
        if not np.all(np.isfinite(c)):
            raise ArgumentError(name, f"valves[{i}].coefficients_kg_s",
                             f"{int(np.sum(~np.isfinite(c)))} of {c.size} coefficients are not finite (NaN or "
                             "infinite): a failed fit's model (the fit diverged); fit the valves again")
    return model


def valve_timing(timing: Any, name: str = "valve_timing") -> Any:
    """``None``, a valve model (checked whole), or one or two objects with a finite ``delay_s`` (or
    ``transport_delay_s``) and ``lag_s`` ≥ 0 (what :func:`pneuid.tuning.model.as_valve_timing` reads)."""
    if timing is None:
        return timing
    if hasattr(timing, "valves") and hasattr(timing, "transport_delay_s"):
        return valve_model(timing, name)
    items = timing if isinstance(timing, (list, tuple)) else (timing,)
    for i, t in enumerate(items):
        where = f"{name}[{i}]" if items is timing else name
        if hasattr(t, "valves") and hasattr(t, "transport_delay_s"):
            valve_model(t, where)
            continue
        if not (hasattr(t, "transport_delay_s") or hasattr(t, "delay_s")):
            raise ArgumentError(where, None, f"expected a valve model or an object with delay_s (and lag_s), got "
                                             f"{type(t).__name__} {_short(t)}")
        for field in ("transport_delay_s", "delay_s", "lag_s"):
            if getattr(t, field, None) is not None:
                finite(getattr(t, field), f"{where}.{field}", nonnegative=True)
    return timing


class SimulationDiverged(SolverError, FloatingPointError):
    """A simulated state left the physical range: a :class:`~pneuid.errors.SolverError` (one line) and a
    ``FloatingPointError`` (what the simulator raised for a NaN state, which callers catch)."""


PRESSURE_LIMITS = (0.05, 3.0)
"""A simulated chamber below this fraction of ambient or above this multiple of the supply has diverged (a free
piston can compress a closed chamber well above the supply in a saturating experiment: 1.5 × is reached)."""
POSITION_LIMIT = 1.5
"""... and so has a piston beyond this multiple of half the stroke."""


def simulation_state(frame: Any, plant: Any) -> None:
    """Raise :class:`SimulationDiverged` naming the signal, the sample and the limit when a simulated
    state left the physical range (a diverged plant or controller), instead of returning it as a result.

    Parameters
    ----------
    frame : pandas.DataFrame
        The simulation's samples (``time_s``, ``true_p1_Pa``, ``true_p2_Pa``, ``true_xp_m`` are used).
    plant : PlantConfig
        Its ``p_ambient``, ``p_supply`` [Pa abs] and ``geometry.stroke_m`` [m].
    """
    pa, ps = float(plant.p_ambient), float(plant.p_supply)
    half = float(plant.geometry.stroke_m) / 2
    lo, hi = PRESSURE_LIMITS
    limits = {"true_p1_Pa": (lo * pa, hi * ps, "Pa"), "true_p2_Pa": (lo * pa, hi * ps, "Pa"),
              "true_xp_m": (-POSITION_LIMIT * half, POSITION_LIMIT * half, "m")}
    t = np.asarray(frame["time_s"], dtype=float) if "time_s" in frame else None
    for col, (a, b, unit) in limits.items():
        if col not in frame:
            continue
        v = np.asarray(frame[col], dtype=float)
        bad = np.flatnonzero(~np.isfinite(v) | (v < a) | (v > b))
        if bad.size:
            k = int(bad[0])
            when = f" at t = {t[k]:.4g} s" if t is not None else ""
            raise SimulationDiverged(
                f"the simulation diverged: {col[5:]} reached {v[k]:.4g} {unit}{when} (sample {k}), outside the "
                f"physical range {a:.4g}..{b:.4g} {unit}: the closed loop is unstable on this plant, or the "
                "controller's valve model or gains are broken")


def json_nonfinite(data: Any, where: str = "") -> str | None:
    """The field (``a.b[3]``) of the first non-finite float in nested dicts and lists, or ``None``."""
    if isinstance(data, float) or isinstance(data, np.floating):
        return where or "value" if not math.isfinite(float(data)) else None
    if isinstance(data, np.ndarray):
        bad = np.flatnonzero(~np.isfinite(data.astype(float, copy=False).ravel())) if data.dtype.kind in "fc" else []
        return f"{where}[{int(bad[0])}]" if len(bad) else None
    if isinstance(data, Mapping):
        for k, v in data.items():
            found = json_nonfinite(v, f"{where}.{k}" if where else str(k))
            if found:
                return found
        return None
    if isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            found = json_nonfinite(v, f"{where}[{i}]")
            if found:
                return found
    return None
