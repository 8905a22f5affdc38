"""fleet: consensus with collision and obstacle avoidance for Pioneer robots over Zenoh.

Packages, imported one way only: ``schemas`` <- ``control`` <- {``sim_robot``, ``agent``,
``master``}.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
