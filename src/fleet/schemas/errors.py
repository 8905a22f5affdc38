"""The one error class of the schemas package."""

from fleet.errors import FleetError

__all__ = ["SchemaError"]


class SchemaError(FleetError):
    """Bytes or a file that is not a valid message, packet, scenario or config;
    the text says why."""
