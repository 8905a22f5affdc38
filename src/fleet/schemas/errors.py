"""The one error class of the schemas package."""

from fleet.errors import FleetError

__all__ = ["SchemaError"]


class SchemaError(FleetError):
    """Not a valid message, packet, scenario or config (bytes or a file); the text says why."""
