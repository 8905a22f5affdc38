"""The one error class of the sim_robot package."""

from fleet.errors import FleetError

__all__ = ["SimError"]


class SimError(FleetError):
    """The simulator was given something it cannot simulate or serve (bad robot id, bad option)."""
