"""The one error class of :mod:`fleet.observe`."""

from __future__ import annotations

from fleet.errors import FleetError

__all__ = ["ObserveError"]


class ObserveError(FleetError):
    """A recording could not be written, read, served or replayed."""
