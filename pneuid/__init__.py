"""pneuid: from logged data to a tuned, validated controller for a pneumatic scan stage."""

__version__ = "0.1.0"
