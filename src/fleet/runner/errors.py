"""The one error class of the runner package."""

from fleet.errors import FleetError

__all__ = ["RunError"]


class RunError(FleetError):
    """A run could not be started or its processes failed."""
