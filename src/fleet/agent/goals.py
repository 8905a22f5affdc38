"""The goals this agent holds: :class:`GoalBook`.

Every agent keeps its own robot's newest :class:`Goal` as heard on ``robot/<k>/goal`` (the
master's, or its own agent's), and the others' as they answered its start-up query, so the
fleet's agreed goals outlive any one process: a starting master adopts them from the agents, a
restarted agent gets its own back from the others' (eq. 2: one centre plus each robot's offset,
:meth:`~fleet.control.spec.FleetSpec.goals_from_held`), and the status says the distance to
the goal in every mode. With ``[security]`` a goal is kept only
if its setter's signature verifies (:mod:`fleet.security.provenance`), and an agent answers a
goal query for its own robot alone, with a goal so signed. Thread-safe: Zenoh's threads write
it, the link and tick threads read it.
"""

from __future__ import annotations

import threading

import zenoh

from fleet.bus import DropCounter
from fleet.schemas import keys
from fleet.schemas.messages import Goal
from fleet.security.provenance import OPEN, GoalSeal

__all__ = ["GoalBook"]


class GoalBook:
    """Robot id -> its newest goal; a goal on another robot's key, or one whose signature does
    not verify, is dropped and counted; a robot-signed goal never replaces a master-signed one.

    Args:
        fleet: the fleet name (keys).
        robot_id: this agent's robot, the only one it answers for.
        drops: counts what is dropped.
        seal: checks goals (:data:`~fleet.security.provenance.OPEN` without ``[security]``).
    """

    def __init__(
        self, fleet: str, robot_id: int, drops: DropCounter, seal: GoalSeal = OPEN
    ) -> None:
        self._fleet = fleet
        self._robot_id = robot_id
        self._drops = drops
        self._seal = seal
        self._lock = threading.Lock()
        self._goals: dict[int, Goal] = {}

    def hear(self, goal: Goal, key: str) -> None:
        """A goal from ``key``, a subscriber's sample: the newest, once checked."""
        if keys.robot_id_from_key(key) != goal.robot_id:
            self._drops.drop(key, f"goal of robot {goal.robot_id} on {key}")
            return
        why = self._seal.check(goal)
        if why is not None:
            self._drops.drop(key, why)
            return
        with self._lock:
            held = self._goals.get(goal.robot_id)
            if held is None or not self._outranks(held, goal):
                self._goals[goal.robot_id] = goal

    def _outranks(self, held: Goal, new: Goal) -> bool:
        """A master's goal is never replaced by a robot's own (with failover a robot may sign
        its goal, and the master's stays the fleet's; the master's next goal replaces it)."""
        was, now = self._seal.setter(held), self._seal.setter(new)
        if was is None or now is None:
            return False
        return was.role == "master" and now.role != "master"

    def recall(self, goal: Goal) -> None:
        """A goal a query's answers gave (checked by the caller:
        :func:`~fleet.security.provenance.one_per_robot`), or one derived from them: kept only
        for a robot none was heard of. The subscription is declared before the query, so what
        it heard is newer; and goals resent unchanged are not handed on again
        (``skip_repeats``), so a stale reply put over it would stay until the goal changed."""
        with self._lock:
            self._goals.setdefault(goal.robot_id, goal)

    def get(self, robot_id: int) -> Goal | None:
        """Robot ``robot_id``'s newest goal, None when none was heard."""
        with self._lock:
            return self._goals.get(robot_id)

    def held(self) -> dict[int, Goal]:
        """Every goal held, by robot id (a copy)."""
        with self._lock:
            return dict(self._goals)

    def answer(self, selector: zenoh.KeyExpr) -> tuple[str, Goal] | None:
        """This agent's answer to a goal query on ``selector``: its own robot's goal, if the
        selector covers its key and the goal is its setter's (a goal derived after a restart
        is not: the setter's signed one replaces it soon)."""
        key = keys.goal(self._fleet, self._robot_id)
        goal = self.get(self._robot_id)
        if goal is None or not selector.intersects(zenoh.KeyExpr(key)):
            return None
        return (key, goal) if self._seal.check(goal) is None else None
