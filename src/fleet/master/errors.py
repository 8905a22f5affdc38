"""The one error class of the master package."""

from fleet.errors import FleetError

__all__ = ["MasterError"]


class MasterError(FleetError):
    """The master cannot start (bad config, no robots)."""
