"""The one error class of the agent package."""

__all__ = ["AgentError"]


class AgentError(Exception):
    """The robot link or the agent process failed; the text names the link and what failed."""
