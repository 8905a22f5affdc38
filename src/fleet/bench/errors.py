"""The one error class of the benchmark package."""

from fleet.errors import FleetError

__all__ = ["BenchError"]


class BenchError(FleetError):
    """A benchmark cannot run as asked: a bad argument, a missing peer library."""
