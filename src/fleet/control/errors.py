"""The one error class of the control package."""

from fleet.errors import FleetError

__all__ = ["ControlError"]


class ControlError(FleetError):
    """An algorithm was given inputs it cannot work with (bad graph, unknown model, ...)."""
