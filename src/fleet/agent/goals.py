"""Every robot's newest goal as this agent heard it: :class:`GoalBook`.

Every agent keeps every robot's newest :class:`Goal` (``robot/*/goal``: the master's, or the
decentralized agents'), so the fleet's agreed goals outlive any one process: a starting master
adopts them, a restarted agent gets its own back, and the status says the distance to the goal
in every mode. Thread-safe: Zenoh's threads write it, the link and tick threads read it.
"""

from __future__ import annotations

import threading

import zenoh

from fleet.bus import DropCounter
from fleet.schemas import keys
from fleet.schemas.messages import Goal

__all__ = ["GoalBook"]


class GoalBook:
    """Robot id -> its newest goal; a goal on another robot's key is dropped and counted."""

    def __init__(self, fleet: str, drops: DropCounter) -> None:
        self._fleet = fleet
        self._drops = drops
        self._lock = threading.Lock()
        self._goals: dict[int, Goal] = {}

    def hear(self, goal: Goal, key: str) -> None:
        """A goal from ``key``, a subscriber's sample: the newest."""
        if self._own_key(goal, key):
            with self._lock:
                self._goals[goal.robot_id] = goal

    def recall(self, goal: Goal, key: str) -> None:
        """A goal from ``key``, a query's reply: kept only for a robot none was heard of. The
        subscription is declared before the query, so what it heard is newer; and goals
        resent unchanged are not handed on again (``skip_repeats``), so a stale reply put
        over it would stay until the goal changed."""
        if self._own_key(goal, key):
            with self._lock:
                self._goals.setdefault(goal.robot_id, goal)

    def _own_key(self, goal: Goal, key: str) -> bool:
        """Whether ``goal`` came on its robot's key; dropped and counted if not."""
        if keys.robot_id_from_key(key) != goal.robot_id:
            self._drops.drop(key, f"goal of robot {goal.robot_id} on {key}")
            return False
        return True

    def get(self, robot_id: int) -> Goal | None:
        """Robot ``robot_id``'s newest goal, None when none was heard."""
        with self._lock:
            return self._goals.get(robot_id)

    def matching(self, selector: zenoh.KeyExpr) -> list[tuple[str, Goal]]:
        """(key, goal) of every goal held whose key ``selector`` matches: a query's answers."""
        with self._lock:
            held = list(self._goals.values())
        found = []
        for goal in held:
            key = keys.goal(self._fleet, goal.robot_id)
            if selector.intersects(zenoh.KeyExpr(key)):
                found.append((key, goal))
        return found
