"""The one error class of the schemas package."""

__all__ = ["SchemaError"]


class SchemaError(Exception):
    """Bytes or a file that is not a valid message, packet, scenario or config; the text says why."""
