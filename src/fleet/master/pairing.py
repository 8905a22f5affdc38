"""Pairs each robot's pose and sonar messages of one sample (the same ``seq``) for the
centralized master, whichever half arrives first.

Zenoh hands each subscriber's samples to a thread of its own, so a robot's sonar may be handed
over before its pose, and under load its next pose before this sonar. Keeping only the newest
of each (as the master did) then loses that sample: at N = 48 one sample in twenty went
unanswered, and the robot's cycle doubled to 200 ms. :class:`SamplePairs` keeps the newest few
unmatched halves per robot instead. Not thread-safe: the caller holds its lock.
"""

from __future__ import annotations

from typing import Generic, TypeVar

__all__ = ["SamplePairs"]

P = TypeVar("P")
S = TypeVar("S")


class SamplePairs(Generic[P, S]):
    """The halves of each robot's samples not yet paired: robot id -> seq -> (pose, sonar).

    Args:
        keep: unmatched samples kept per robot (the oldest is dropped beyond it).
    """

    def __init__(self, keep: int = 4) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self._keep = keep
        self._open: dict[int, dict[int, tuple[P | None, S | None]]] = {}

    def pose(self, robot_id: int, seq: int, pose: P) -> tuple[P, S] | None:
        """Add sample ``seq``'s pose; the pair when its sonar is already in."""
        return self._add(robot_id, seq, pose, None)

    def sonar(self, robot_id: int, seq: int, sonar: S) -> tuple[P, S] | None:
        """Add sample ``seq``'s sonar; the pair when its pose is already in."""
        return self._add(robot_id, seq, None, sonar)

    def forget(self, robot_id: int) -> None:
        """Drop robot ``robot_id``'s halves (its agent restarted: it counts from 1 again)."""
        self._open.pop(robot_id, None)

    def unmatched(self, robot_id: int) -> int:
        """How many of robot ``robot_id``'s samples wait for their other half."""
        return len(self._open.get(robot_id, ()))

    def _add(self, robot_id: int, seq: int, pose: P | None, sonar: S | None) -> tuple[P, S] | None:
        """Add one half of sample ``seq`` (the other None); the pair once both are in. A half
        that comes again replaces the one held."""
        held = self._open.setdefault(robot_id, {})
        held_pose, held_sonar = held.get(seq, (None, None))
        pose = held_pose if pose is None else pose
        sonar = held_sonar if sonar is None else sonar
        if pose is not None and sonar is not None:
            held.pop(seq, None)
            return pose, sonar
        held[seq] = (pose, sonar)
        for _ in range(len(held) - self._keep):
            del held[min(held)]
        return None
