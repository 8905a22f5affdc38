"""Per-robot navigation: goal tracking with fuzzy avoidance, the paper's cascaded controller (IV-C).

A :class:`Navigator` is the one controller object that the master (centralized and sequential),
the decentralized agent and the in-process runner all call, so the three paths cannot drift
apart. It holds the little state the rules need: the start flag S, a committed U-shape turn, and
whether the goal has been reached. Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from fleet.control.errors import ControlError
from fleet.control.fuzzy import AvoidanceConfig, Decision, Rule, build_regions, evaluate
from fleet.control.models import RobotModel
from fleet.control.neighbours import RobotSighting
from fleet.control.position import hand_to_unicycle, wrap_angle
from fleet.control.safety_filter import FootprintFilter

__all__ = ["NAVIGATORS", "NavCommand", "NavStatus", "Navigator"]

NAVIGATORS = ("full", "paper")


class NavStatus(StrEnum):
    """Outcome of a navigation step."""

    DRIVING = "driving"
    AVOIDING = "avoiding"
    U_TURN = "u_turn"
    REACHED = "reached"


@dataclass(frozen=True)
class NavCommand:
    """A velocity command (m/s, rad/s), the navigation status and the rule that drove it."""

    v_m_s: float
    omega_rad_s: float
    status: NavStatus
    rule: Rule | None
    goal_distance_m: float


_DECISIVE_RAD_S = 0.3
_STUCK_STEPS = 30  # 3 s of forward motion refused by the safety filter
_YIELD_STEPS_PER_NUMBER = 10  # then hold 1 s per robot number
_ESCAPE_STEPS = 20
_ALIGNED_RAD = math.radians(15.0)
_BEHIND_RAD = math.radians(100.0)
# Control steps (100 ms each) with a clear front after which a NewWay side is forgotten.
_SIDE_MEMORY_STEPS = 30
_FREE_RULES = (Rule.FREE_TURN, Rule.OBSTACLE_GOAL_VISIBLE, Rule.NO_TURN_VISIBLE)


class Navigator:
    """Drive one robot to a goal with the Fig. 5 rules.

    ``robot_number`` is the robot's 1-based rank in the scenario (NewWay speed, speed offset).
    ``tolerance_m`` is the goal tolerance; once reached the robot holds still until the goal
    moves more than twice the tolerance away.
    """

    def __init__(
        self,
        model: RobotModel,
        robot_number: int,
        tolerance_m: float,
        config: AvoidanceConfig | None = None,
        pipeline: str = "full",
    ) -> None:
        if pipeline not in NAVIGATORS:
            raise ControlError(f"navigator must be one of {NAVIGATORS}, not {pipeline!r}")
        self.pipeline = pipeline
        self.model = model
        self.robot_number = robot_number
        self.tolerance_m = tolerance_m
        self.config = config or AvoidanceConfig()
        self.regions = build_regions(model, self.config)
        self.footprint = FootprintFilter(model)
        self._governed = [
            i for i, h in enumerate(self.regions.headings) if abs(h) <= math.radians(60.0)
        ]
        self.goal: tuple[float, float] | None = None
        self.start = True
        self.reached = False
        self._u_turn_target: float | None = None
        self._side = 0
        self._clear_steps = 0
        self._turn_dir = 0
        self._escape_steps = 0
        self._stuck_steps = 0
        self._yield_steps = 0
        self.last_decision: Decision | None = None

    def set_goal(self, x_m: float, y_m: float) -> None:
        """Set or move the goal (m); :meth:`step` re-arms when it moves beyond the tolerance."""
        self.goal = (float(x_m), float(y_m))

    def step(
        self,
        x_m: float,
        y_m: float,
        theta_rad: float,
        ranges_m: Sequence[float],
        hand_input: tuple[float, float] | None = None,
        hand_length_m: float = 0.1,
        may_reach: bool = True,
        robot_time_s: float | None = None,
        others: Sequence[RobotSighting] = (),
    ) -> NavCommand:
        """One control step from the newest pose and sonar ranges.

        With ``hand_input`` (u_x, u_y in m/s, the online consensus style of section III-C) the
        free-path rules follow eq. (5) instead of the P controller; avoidance rules are unchanged.
        ``may_reach`` False (a goal that is still moving) keeps the robot from declaring it reached.
        """
        if self.goal is None:
            return NavCommand(0.0, 0.0, NavStatus.REACHED, None, 0.0)
        gx, gy = self.goal
        dist = math.hypot(gx - x_m, gy - y_m)
        if may_reach and (
            (self.reached and dist <= 2 * self.tolerance_m) or dist <= self.tolerance_m
        ):
            self.reached = True
            return NavCommand(0.0, 0.0, NavStatus.REACHED, None, dist)
        self.reached = False
        ranges = ranges_m.tolist() if isinstance(ranges_m, np.ndarray) else ranges_m
        self.footprint.observe(x_m, y_m, theta_rad, ranges)

        if self._u_turn_target is not None:
            err = wrap_angle(self._u_turn_target - theta_rad)
            if abs(err) > math.radians(10.0):
                v, w = self.footprint.filter(
                    0.0, math.copysign(self.config.u_turn_omega_rad_s, err)
                )
                return NavCommand(v, w, NavStatus.U_TURN, Rule.U_SHAPE, dist)
            self._u_turn_target = None
            self._escape_steps = _ESCAPE_STEPS
        if self._escape_steps > 0:
            # After a U-turn, leave the trap before the goal pulls the robot back into it.
            self._escape_steps -= 1
            front = min(ranges[i] for i, _h, _t in self.regions.front)
            if front > self.config.front_near_m + self.config.band_m:
                v = min(0.5 * self.config.gains.cruise_m_s, self._governor(ranges))
                v, w = self.footprint.filter(v, 0.0)
                return NavCommand(v, w, NavStatus.U_TURN, Rule.U_SHAPE, dist)
            self._escape_steps = 0

        d = evaluate(ranges, x_m, y_m, theta_rad, gx, gy, self.robot_number, self.start,
                     self.regions, self.model, self.config, self._side)  # fmt: skip
        self.last_decision = d
        # Keep the NewWay side for the whole manoeuvre: it ends once the front stays clear.
        if d.new_way_side:
            self._side, self._clear_steps = d.new_way_side, 0
        elif d.predicates.fo < 0.5:
            self._clear_steps += 1
            if self._clear_steps >= _SIDE_MEMORY_STEPS:
                self._side = 0
        # S marks an alignment phase: the first turn toward the goal, and a new one whenever
        # avoidance has left the goal behind the robot (else "cannot turn" and "goal behind"
        # would hold it still for ever: v = 0 from the P law and ω = 0 from rule 3).
        if self.start and abs(d.goal_bearing_rad) < _ALIGNED_RAD:
            self.start = False
        elif not self.start and abs(d.goal_bearing_rad) > _BEHIND_RAD:
            self.start = True
        if d.rule is Rule.U_SHAPE and d.strengths[Rule.U_SHAPE] >= 0.5:
            self._u_turn_target = wrap_angle(theta_rad + math.pi)
            v, w = self.footprint.filter(d.v_m_s, d.omega_rad_s)
            return NavCommand(v, w, NavStatus.U_TURN, d.rule, dist)
        v, w = d.v_m_s, d.omega_rad_s
        w = self._commit_turn(d, w)
        if hand_input is not None and d.rule in _FREE_RULES:
            v, w = hand_to_unicycle(theta_rad, hand_input[0], hand_input[1], hand_length_m)
            v, w = self.model.clamp(max(0.0, v), w)
        v = min(v, self._governor(ranges))
        asked = (v, w)
        v, w = self._yield_when_stuck(*self.footprint.filter(v, w), asked)
        status = NavStatus.DRIVING if d.rule in _FREE_RULES else NavStatus.AVOIDING
        return NavCommand(v, w, status, d.rule, dist)

    def _yield_when_stuck(
        self, v: float, w: float, asked: tuple[float, float]
    ) -> tuple[float, float]:
        """Robots boxed in by each other take turns, by robot number (beyond the paper).

        When the safety filter has cut this robot's forward motion for ``_STUCK_STEPS`` steps in
        a row, it holds still for 1 s x its robot number, so that robot 1 moves off first and the
        crowd unwinds instead of every robot backing and filling at once. The paper's per-robot
        speed offsets serve the same end between two robots.
        """
        if self._yield_steps > 0:
            self._yield_steps -= 1
            return 0.0, 0.0
        if asked[0] > 0.0 and v < 0.5 * asked[0]:
            self._stuck_steps += 1
            if self._stuck_steps >= _STUCK_STEPS:
                self._stuck_steps = 0
                self._yield_steps = _YIELD_STEPS_PER_NUMBER * self.robot_number
                return 0.0, 0.0
        else:
            self._stuck_steps = 0
        return v, w

    def _commit_turn(self, d: Decision, w: float) -> float:
        """Keep one rotation direction for a whole alignment phase (S).

        Rules 1 and 6 turn opposite ways (toward the goal, and the long way round); their
        weighted average can cancel to ω = 0 with the robot stuck in place. The direction of the
        phase's first step (toward the goal if the turn is possible, else the other way) is kept
        until the robot is aligned.
        """
        if not self.start or d.rule in (Rule.NEW_WAY, Rule.U_SHAPE):
            self._turn_dir = 0
            return w
        if self._turn_dir == 0:
            toward = 1 if d.goal_bearing_rad >= 0.0 else -1
            # Turn possible: toward the goal (rule 1); else the long way round (rule 6).
            self._turn_dir = toward if d.predicates.tp >= 0.5 else -toward
        return self._turn_dir * max(abs(w), _DECISIVE_RAD_S)

    def _governor(self, ranges: Sequence[float]) -> float:
        """Speed cap (m/s) from the nearest echo within 60° of forward (a layer beyond the paper).

        The paper's regions are static and its "P control" rules run at full speed beside an
        obstacle; another robot closing in from the side then has no time to be avoided. As in
        bubble rebound, where the bubble grows with speed, the cap falls linearly from the cruise
        speed at ``slow_distance_m`` to the NewWay creep speed at the bumper guard distance.
        """
        cfg = self.config
        near = min(ranges[i] for i in self._governed)
        span = cfg.slow_distance_m - cfg.stop_distance_m
        frac = min(1.0, max(0.0, (near - cfg.stop_distance_m) / span))
        creep = cfg.newway_speed_m_s * self.robot_number
        return max(creep, frac * cfg.gains.cruise_m_s)
