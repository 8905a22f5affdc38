"""The one error class of the security package."""

from fleet.errors import FleetError

__all__ = ["SecurityError"]


class SecurityError(FleetError):
    """A key, certificate or access-control setting that cannot be made or used; the text says
    which file or name and why."""
