"""The one error class of the sim_robot package."""

__all__ = ["SimError"]


class SimError(Exception):
    """The simulator was given something it cannot simulate or serve (bad robot id, bad option)."""
