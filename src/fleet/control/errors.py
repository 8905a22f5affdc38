"""The one error class of the control package."""

__all__ = ["ControlError"]


class ControlError(Exception):
    """An algorithm was given inputs it cannot work with (bad graph, unknown model, ...)."""
