"""The one error class of the master package."""

__all__ = ["MasterError"]


class MasterError(Exception):
    """The master cannot start (bad config, no robots)."""
