"""The one error class of the operator tools package."""

from fleet.errors import FleetError

__all__ = ["ToolError"]


class ToolError(FleetError):
    """An operator tool was given a bad option; the text names the option and what is wrong."""
