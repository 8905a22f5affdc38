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
        held = self._open.setdefault(robot_id, {})
        _old_pose, sonar = held.get(seq, (None, None))
        if sonar is not None:
            del held[seq]
            return pose, sonar
        self._hold(held, seq, (pose, None))
        return None

    def sonar(self, robot_id: int, seq: int, sonar: S) -> tuple[P, S] | None:
        """Add sample ``seq``'s sonar; the pair when its pose is already in."""
        held = self._open.setdefault(robot_id, {})
        pose, _old_sonar = held.get(seq, (None, None))
        if pose is not None:
            del held[seq]
            return pose, sonar
        self._hold(held, seq, (None, sonar))
        return None

    def forget(self, robot_id: int) -> None:
        """Drop robot ``robot_id``'s halves (its agent restarted: it counts from 1 again)."""
        self._open.pop(robot_id, None)

    def unmatched(self, robot_id: int) -> int:
        """How many of robot ``robot_id``'s samples wait for their other half."""
        return len(self._open.get(robot_id, ()))

    def _hold(
        self, held: dict[int, tuple[P | None, S | None]], seq: int, half: tuple[P | None, S | None]
    ) -> None:
        held[seq] = half
        for _ in range(len(held) - self._keep):
            del held[min(held)]
