"""Frequency- and time-domain analysis of loops with an exact time delay.

Nothing here approximates a delay.  Continuous delays stay e^{−τs} (the objects evaluate the exact
function at s = jω); discrete delays are z^{−N}.  The package is split by concern; every name is
importable from ``pneuid.analysis``:

* :mod:`pneuid.lti` -- :class:`QuasiPolynomial`, :class:`DelayTF`, :class:`FrequencyFunction`
  (the layer below :mod:`pneuid.control`, re-exported here);
* :mod:`pneuid.analysis.frequency` -- :class:`DelayLoop`, :class:`DiscreteDelayLoop`,
  :func:`frequency_response`, :func:`margins`, :func:`phase_crossover_bandwidth`, :func:`bandwidth`;
* :mod:`pneuid.analysis.stability` -- :func:`is_stable` (argument principle), :func:`count_rhp_zeros`;
* :mod:`pneuid.analysis.time` -- :func:`step_response` (exact delay-differential simulation) and
  :func:`step_metrics`.

Conventions follow python-control: ``omega`` in rad/s, ``timepts`` in s, phase in degrees.
"""

from pneuid.analysis.frequency import (
    DelayLoop,
    DiscreteDelayLoop,
    FrequencyResponse,
    Margins,
    bandwidth,
    frequency_response,
    margins,
    phase_crossover_bandwidth,
)
from pneuid.analysis.stability import StabilityResult, count_rhp_zeros, is_stable
from pneuid.analysis.time import StepMetrics, TimeResponse, step_metrics, step_response
from pneuid.lti import DelayTF, FrequencyFunction, QuasiPolynomial, as_frequency_function, compensator_correction

__all__ = [
    "QuasiPolynomial",
    "DelayTF",
    "compensator_correction",
    "FrequencyFunction",
    "as_frequency_function",
    "DelayLoop",
    "DiscreteDelayLoop",
    "FrequencyResponse",
    "frequency_response",
    "Margins",
    "margins",
    "phase_crossover_bandwidth",
    "bandwidth",
    "StabilityResult",
    "is_stable",
    "count_rhp_zeros",
    "TimeResponse",
    "step_response",
    "StepMetrics",
    "step_metrics",
]
