"""The speed governor: the highest forward speed that the clearance, the robot's limits and
the footprint filter allow (beyond the paper, whose robots cruised at one fixed speed).

The law. A robot that commands v now acts on an echo only after the echo's age (a sonar sweep
takes ~0.32 s, :data:`SONAR_AGE_S`) plus the command latency (one control period,
:data:`COMMAND_LATENCY_S`): the reaction time t. It then brakes at its model's deceleration a.
It stops within the room ``d`` ahead of it when

    v t + v² / (2 a) <= d,   i.e.   v <= S(d) = sqrt((a t)² + 2 a d) - a t.

For the static world ``d`` is the clearance ahead less the bumper guard; for another robot, the
gap between their enclosing circles, and the speed that must fit is the closing speed (this
robot's forward speed toward it plus the other's speed toward this one): v cos b + u <= S(gap).
The goal is room too: the cap brakes for it, S(goal distance) with the command latency and
one late command for t (:data:`GOAL_REACTION_S`; the goal is known, not sensed, but a robot
whose next command comes a period late coasts on at its speed, which at 1 m/s carries it a
tenth of a metre past a goal it was braking for), and within k_goal d (k_goal
about the turn gain, so that the heading error still shrinks as the goal nears, rather than
the robot circling it). The footprint filter is the last guard: it rolls each command out as
a constant twist for its horizon H, so it sees an obstacle in time only when v H covers the
same stop, v t + v²/(2 a) <= v H, i.e. v <= 2 a (H - t); the cap never exceeds that, nor the
model's top speed. Pure; units m, s.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from fleet.control.models import RobotModel

__all__ = [
    "COMMAND_LATENCY_S",
    "GOAL_REACTION_S",
    "REACTION_S",
    "SONAR_AGE_S",
    "RobotApproach",
    "SpeedGovernor",
    "covered_speed_m_s",
    "stopping_speed_m_s",
]

# Age of a disc's reading at worst: one sweep of the ring (ARCOS, ~20 ms a disc; s).
SONAR_AGE_S = 0.32
# From a pose and scan to the command acting at the wheels: one SIP period (s).
COMMAND_LATENCY_S = 0.1
REACTION_S = SONAR_AGE_S + COMMAND_LATENCY_S
# Braking for the goal: the command latency plus one command a SIP period late (s).
GOAL_REACTION_S = 2.0 * COMMAND_LATENCY_S


def stopping_speed_m_s(room_m: float, decel_m_s2: float, reaction_s: float) -> float:
    """The highest speed (m/s) from which a robot reacting after ``reaction_s`` (s) and then
    braking at ``decel_m_s2`` (m/s²) stops within ``room_m`` (m); 0 without room."""
    if room_m <= 0.0:
        return 0.0
    at = decel_m_s2 * reaction_s
    return math.sqrt(at * at + 2.0 * decel_m_s2 * room_m) - at


def covered_speed_m_s(decel_m_s2: float, horizon_s: float, reaction_s: float = REACTION_S) -> float:
    """The highest speed (m/s) whose stop (reacting after ``reaction_s``, braking at
    ``decel_m_s2``) a roll-out over ``horizon_s`` (s) at that speed still covers:
    v t + v²/(2 a) <= v H, i.e. v <= 2 a (H - t); 0 when the horizon is shorter."""
    return max(0.0, 2.0 * decel_m_s2 * (horizon_s - reaction_s))


@dataclass(frozen=True, slots=True)
class RobotApproach:
    """Another robot as the governor sees it.

    Attributes:
        gap_m: the gap between both robots' enclosing circles (m).
        closing_m_s: its own speed toward this robot (m/s; negative when it moves away).
        cos_bearing: cosine of its bearing from this robot's heading: how much of this robot's
            forward speed closes the gap (<= 0: driving forward opens it).
    """

    gap_m: float
    closing_m_s: float
    cos_bearing: float


@dataclass(frozen=True)
class SpeedGovernor:
    """The speed cap of one robot (see the module docstring for the law and why).

    Attributes:
        max_v_m_s: the robot's top speed (m/s).
        decel_m_s2: its deceleration limit (m/s²).
        horizon_s: the footprint filter's roll-out horizon (s).
        goal_gain_per_s: k_goal (1/s): the cap is at most k_goal times the goal distance.
        floor_m_s: the cap never falls below this creep (m/s) away from the goal: the
            governor slows, the footprint filter and ORCA stop.
        reaction_s: reaction time t (s).
    """

    max_v_m_s: float
    decel_m_s2: float
    horizon_s: float
    goal_gain_per_s: float
    floor_m_s: float = 0.0
    reaction_s: float = REACTION_S

    @classmethod
    def of(
        cls, model: RobotModel, max_v_m_s: float, horizon_s: float, gain_per_s: float, floor: float
    ) -> SpeedGovernor:
        """The governor of ``model`` within ``max_v_m_s`` (m/s, its limits), a filter horizon
        (s), a goal gain (1/s) and a floor (m/s)."""
        top = min(max_v_m_s, model.max_v_m_s)
        return cls(top, model.max_decel_m_s2, horizon_s, gain_per_s, floor)

    @property
    def top_m_s(self) -> float:
        """The cap in the open (m/s): the top speed, or what the filter's horizon covers."""
        covered = covered_speed_m_s(self.decel_m_s2, self.horizon_s, self.reaction_s)
        return min(self.max_v_m_s, covered)

    def cap_m_s(
        self, room_m: float, goal_m: float = math.inf, robots: Iterable[RobotApproach] = ()
    ) -> float:
        """The speed cap (m/s) with ``room_m`` (m) of static room ahead, the goal ``goal_m``
        (m) away and ``robots`` near."""
        a, t = self.decel_m_s2, self.reaction_s
        cap = min(self.top_m_s, stopping_speed_m_s(room_m, a, t))
        for r in robots:
            if r.cos_bearing > 0.0:
                cap = min(cap, (stopping_speed_m_s(r.gap_m, a, t) - r.closing_m_s) / r.cos_bearing)
        # The floor never lifts the cap above the top speed (a high robot number's floor).
        cap = min(self.top_m_s, max(self.floor_m_s, cap))
        # The goal is known, not sensed: only the command chain delays the braking for it.
        goal = min(stopping_speed_m_s(goal_m, a, GOAL_REACTION_S), self.goal_gain_per_s * goal_m)
        return min(cap, goal)
