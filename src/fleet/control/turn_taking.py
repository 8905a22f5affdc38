"""Pipeline stage: turn-taking, right of way by robot number with progress monitoring.

Beyond the paper, whose per-robot speed offsets only break the symmetry of two robots. Robots
that block each other (a crowd at a goal, two robots at a gap) wait on each other for ever if
every one of them keeps trying. Here each robot monitors its own progress: the best distance to
its goal must improve by ``progress_m``, or the robot must move ``moved_m`` away from where it
last did (a detour), within ``stall_s``. A robot that has made no progress
and has a robot with a *lower* number (right of way) near it yields to those robots for
``yield_s``: it takes the whole of the avoidance toward them and moves out of their way. The
robot with right of way never yields to a higher number, so the outcome depends on the robot
numbers and the geometry only, never on which robot happened to move first or on process
timing. Units: m, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fleet.control.neighbours import RobotSighting

__all__ = ["TurnTaking", "TurnTakingConfig", "Yield"]


@dataclass(frozen=True)
class TurnTakingConfig:
    """Tuning (all tuned on `fleet bench nav` scenarios).

    Attributes:
        progress_m: improvement of the best goal distance that counts as progress (m).
        moved_m: moving this far from where the robot last made progress counts too (m).
        stall_s: neither for this long is a stall (s).
        conflict_m: robots within this gap between enclosing circles are in conflict (m).
        yield_s: how long a robot yields (s).
        yield_speed_m_s: speed at which a yielding robot moves away (m/s).
        make_way_m: a robot at its goal makes way for robots stuck within this gap (m) ...
        make_way_after_s: ... once they have stood still there this long (s).
    """

    progress_m: float = 0.3
    moved_m: float = 0.5
    stall_s: float = 6.0
    conflict_m: float = 1.5
    yield_s: float = 5.0
    yield_speed_m_s: float = 0.15
    make_way_m: float = 1.0
    make_way_after_s: float = 8.0


@dataclass(frozen=True)
class Yield:
    """A robot yielding: to whom, and the direction (unit vector) it moves away in."""

    to: frozenset[int]
    away: tuple[float, float]


class TurnTaking:
    """Progress monitor and right of way of one robot (see the module docstring)."""

    def __init__(self, robot_number: int, radius_m: float, config: TurnTakingConfig) -> None:
        self.robot_number = robot_number
        self.radius_m = radius_m
        self.config = config
        self._best_m = math.inf
        self._best_t_s = 0.0
        self._anchor = (math.inf, math.inf)
        self._yield_until_s = -math.inf
        self._yield: Yield | None = None
        self._waiting_since: dict[int, tuple[float, float, float]] = {}

    def reset(self, t_s: float) -> None:
        """Start monitoring afresh (new goal)."""
        self._best_m = math.inf
        self._best_t_s = t_s
        self._yield = None
        self._yield_until_s = -math.inf

    def stalled(self, t_s: float) -> bool:
        """No progress for ``stall_s``."""
        return t_s - self._best_t_s >= self.config.stall_s

    def making_way(self, t_s: float) -> bool:
        """Whether this robot is yielding or making way at ``t_s``."""
        return self._yield is not None and t_s < self._yield_until_s

    def make_way(
        self, t_s: float, x_m: float, y_m: float, others: Sequence[RobotSighting]
    ) -> Yield | None:
        """For a robot at its goal: the way it makes for robots stuck beside it, if any.

        A robot parked at its goal is an obstacle to the others, and a crowd of parked robots
        can wall a goal in. A robot not at its goal that has stayed within ``moved_m`` of one
        spot, within ``make_way_m`` of this one, for ``make_way_after_s`` is let through: this
        one moves away from it for ``yield_s``, then drives back to its goal. Whatever the
        numbers.
        """
        cfg = self.config
        if self._yield is not None and t_s < self._yield_until_s:
            return self._yield
        self._yield = None
        near = {
            o.robot_id: o
            for o in others
            if not o.reached
            and math.hypot(o.x_m - x_m, o.y_m - y_m) - o.radius_m - self.radius_m <= cfg.make_way_m
        }
        # Each one's wait: since when it has stayed within ``moved_m`` of one spot (stopped, or
        # dithering in front of this robot).
        waits = {}
        for k, o in near.items():
            t0, x0, y0 = self._waiting_since.get(k, (t_s, o.x_m, o.y_m))
            if math.hypot(o.x_m - x0, o.y_m - y0) > cfg.moved_m:
                t0, x0, y0 = t_s, o.x_m, o.y_m
            waits[k] = (t0, x0, y0)
        self._waiting_since = waits
        due = [o for k, o in near.items() if t_s - waits[k][0] >= cfg.make_way_after_s]
        if not due:
            return None
        self._yield = _yield_from(x_m, y_m, due)
        self._yield_until_s = t_s + cfg.yield_s
        # They get a whole new wait before this robot makes way again.
        for o in due:
            self._waiting_since[o.robot_id] = (t_s + cfg.yield_s, o.x_m, o.y_m)
        return self._yield

    def in_conflict(self, x_m: float, y_m: float, others: Sequence[RobotSighting]) -> bool:
        """Whether any robot is within ``conflict_m`` (gap between enclosing circles)."""
        gap = self.config.conflict_m
        return any(
            math.hypot(o.x_m - x_m, o.y_m - y_m) - o.radius_m - self.radius_m <= gap for o in others
        )

    def update(
        self,
        t_s: float,
        x_m: float,
        y_m: float,
        goal_distance_m: float,
        others: Sequence[RobotSighting],
    ) -> Yield | None:
        """The current yield, if any, after a step at ``t_s`` (s), ``goal_distance_m`` out."""
        cfg = self.config
        if goal_distance_m < self._best_m - cfg.progress_m or not math.isfinite(self._best_m):
            self._best_m, self._best_t_s = goal_distance_m, t_s
            self._anchor = (x_m, y_m)
        elif math.hypot(x_m - self._anchor[0], y_m - self._anchor[1]) >= cfg.moved_m:
            # Going round something (a route's detour): moving on is not a stall.
            self._anchor, self._best_t_s = (x_m, y_m), t_s
        if self._yield is not None:
            if t_s < self._yield_until_s:
                return self._yield
            # Yield over: a fresh chance to make progress before yielding again.
            self._yield = None
            self._best_m, self._best_t_s = goal_distance_m, t_s
            return None
        if not self.stalled(t_s):
            return None
        ahead = [
            o
            for o in others
            if o.robot_number < self.robot_number
            and math.hypot(o.x_m - x_m, o.y_m - y_m) - o.radius_m - self.radius_m <= cfg.conflict_m
        ]
        if not ahead:
            return None
        self._yield = _yield_from(x_m, y_m, ahead)
        self._yield_until_s = t_s + cfg.yield_s
        return self._yield


def _yield_from(x_m: float, y_m: float, robots: Sequence[RobotSighting]) -> Yield:
    """Yielding to ``robots``: away from their centroid as seen from (x, y) (m)."""
    ax = sum(x_m - o.x_m for o in robots)
    ay = sum(y_m - o.y_m for o in robots)
    norm = math.hypot(ax, ay)
    away = (ax / norm, ay / norm) if norm > 1e-9 else (0.0, 0.0)
    return Yield(frozenset(o.robot_id for o in robots), away)
