"""The one error class of :mod:`fleet.observe`."""

from __future__ import annotations

__all__ = ["ObserveError"]


class ObserveError(Exception):
    """A recording could not be written, read, served or replayed."""
