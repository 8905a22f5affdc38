"""The one error class of the runner package."""

__all__ = ["RunError"]


class RunError(Exception):
    """A run could not be started or its processes failed."""
