"""Backends for writing a model once and evaluating it symbolically or numerically.

The plant equations in :mod:`pneuid.models.plant` call only the functions of an ops
namespace, so the same source builds the CasADi graph (``CASADI``), evaluates on numpy arrays
(``NUMPY``, vectorised) and on plain Python floats (``PYTHON``, the benchmark baseline).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import casadi as ca
import numpy as np

CASADI = SimpleNamespace(
    name="casadi",
    sqrt=ca.sqrt,
    exp=ca.exp,
    fabs=ca.fabs,
    where=ca.if_else,
    fmin=ca.fmin,
    fmax=ca.fmax,
    power=lambda a, b: a**b,
)

NUMPY = SimpleNamespace(
    name="numpy",
    sqrt=np.sqrt,
    exp=np.exp,
    fabs=np.abs,
    where=np.where,
    fmin=np.minimum,
    fmax=np.maximum,
    power=np.power,
)

PYTHON = SimpleNamespace(
    name="python",
    sqrt=math.sqrt,
    exp=math.exp,
    fabs=abs,
    where=lambda c, a, b: a if c else b,
    fmin=min,
    fmax=max,
    power=math.pow,
)
