"""Frequency- and time-domain analysis of loops with an exact time delay (see :mod:`pneuid.analysis.frequency`)."""

from pneuid.analysis.frequency import *  # noqa: F401,F403
from pneuid.analysis.frequency import __all__  # noqa: F401
