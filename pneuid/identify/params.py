"""Fit parameters in the style of lmfit: value, bounds, ``vary``, scale, and after a fit ``stderr``."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass
class Parameter:
    """One parameter of the fit.

    Parameters
    ----------
    name : str
        Unique name, e.g. ``u1_in.u_crack`` or ``delay``.
    value : float
        Current value, in ``unit``.
    min, max : float
        Bounds (±inf when free).
    vary : bool
        Fitted (True) or held at ``value``.
    unit : str
        Unit of value, bounds and stderr.
    scale : float
        Typical magnitude: the optimiser works on value/scale, which is O(1).
    stderr : float or None
        Standard error after a fit (None before, NaN when the parameter ends on a bound).
    doc : str
        One-line meaning, with the paper's symbol.
    """

    name: str
    value: float
    min: float = -math.inf
    max: float = math.inf
    vary: bool = True
    unit: str = ""
    scale: float = 1.0
    stderr: float | None = None
    doc: str = ""

    def at_bound(self, rtol: float = 1e-6) -> str | None:
        """``"min"`` or ``"max"`` when a varied parameter sits on that bound (within rtol·scale), else None."""
        if not self.vary:
            return None
        tol = rtol * self.scale
        if math.isfinite(self.min) and self.value - self.min <= tol:
            return "min"
        if math.isfinite(self.max) and self.max - self.value <= tol:
            return "max"
        return None


class Parameters:
    """An ordered collection of :class:`Parameter`, indexed by name."""

    def __init__(self) -> None:
        self._p: dict[str, Parameter] = {}

    def add(self, name: str, value: float, min: float = -math.inf, max: float = math.inf, vary: bool = True,
            unit: str = "", scale: float = 1.0, doc: str = "") -> Parameter:
        """Add a parameter and return it."""
        if name in self._p:
            raise ValueError(f"parameter {name!r} already exists")
        if not min <= value <= max:
            value = float(np.clip(value, min, max))
        p = Parameter(name, float(value), float(min), float(max), bool(vary), unit, float(scale), None, doc)
        self._p[name] = p
        return p

    def __getitem__(self, name: str) -> Parameter:
        return self._p[name]

    def __contains__(self, name: object) -> bool:
        return name in self._p

    def __iter__(self) -> Iterator[Parameter]:
        return iter(self._p.values())

    def __len__(self) -> int:
        return len(self._p)

    def names(self) -> list[str]:
        """All names, in order."""
        return list(self._p)

    def free(self) -> list[Parameter]:
        """The varied parameters, in order."""
        return [p for p in self._p.values() if p.vary]

    def valuesdict(self) -> dict[str, float]:
        """{name: value}."""
        return {k: p.value for k, p in self._p.items()}

    def copy(self) -> Parameters:
        """A deep copy."""
        out = Parameters()
        for p in self:
            out._p[p.name] = Parameter(**vars(p))
        return out

    def to_frame(self) -> pd.DataFrame:
        """One row per parameter: value, stderr, bounds, vary, unit, at_bound, doc."""
        rows = [{"name": p.name, "value": p.value, "stderr": p.stderr if p.stderr is not None else math.nan,
                 "min": p.min, "max": p.max, "vary": p.vary, "unit": p.unit, "at_bound": p.at_bound() or "",
                 "doc": p.doc} for p in self]
        return pd.DataFrame(rows).set_index("name")

    def fit_report(self, names: list[str] | None = None, show_fixed: bool = True) -> str:
        """A text table of values ± stderr; parameters on a bound are flagged ``[at min]``/``[at max]``."""
        lines = [f"  {'parameter':<20} {'value':>13} {'stderr':>11}  unit"]
        for p in self:
            if names is not None and p.name not in names:
                continue
            if not p.vary and not show_fixed:
                continue
            err = "fixed" if not p.vary else ("—" if p.stderr is None or not math.isfinite(p.stderr)
                                               else f"{p.stderr:.3g}")
            flag = p.at_bound()
            note = f"  [at {flag}]" if flag else ""
            lines.append(f"  {p.name:<20} {p.value:>13.6g} {err:>11}  {p.unit}{note}")
        return "\n".join(lines)


class ScaledProblem:
    """The optimiser's O(1) variables ξ of a fit problem and the model's parameter vector θ.

    θ[free] = ref + scale · ξ, the other entries at their values. A subclass sets ``params``
    (:class:`Parameters`), ``free`` (indices into θ), ``ref`` and ``scale`` (one entry per free index).
    """

    params: Parameters
    free: list[int]
    ref: np.ndarray
    scale: np.ndarray

    def theta(self, xi: np.ndarray) -> np.ndarray:
        th = np.array([p.value for p in self.params])
        th[self.free] = self.ref + self.scale * np.asarray(xi, dtype=float).ravel()
        return th

    def xi(self, theta: np.ndarray) -> np.ndarray:
        return (theta[self.free] - self.ref) / self.scale

