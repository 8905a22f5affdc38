"""The one error class of the agent package."""

from fleet.errors import FleetError

__all__ = ["AgentError"]


class AgentError(FleetError):
    """The robot link or the agent process failed; the text names the link and what failed."""
