"""Controllers: linear blocks (PI, lead, notch, HPF) and dead-time compensators (Smith, modified Smith)."""

from pneuid.control.blocks import HPF, PI, Block, DiscreteSS, Gain, Lead, Notch, Series, discretize, series
from pneuid.control.predictors import (
    DelayCompensator,
    DiscreteCompensator,
    ModifiedSmithPredictor,
    NoPredictor,
    SmithPredictor,
    TappedFilter,
)

__all__ = [
    "Block",
    "DiscreteSS",
    "Gain",
    "PI",
    "Lead",
    "Notch",
    "HPF",
    "Series",
    "discretize",
    "series",
    "DelayCompensator",
    "DiscreteCompensator",
    "NoPredictor",
    "SmithPredictor",
    "ModifiedSmithPredictor",
    "TappedFilter",
]
