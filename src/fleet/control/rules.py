"""Pipeline stage 4: the paper's rules (Fig. 5) with the state they need, as one robot's stage.

:func:`fleet.control.fuzzy.evaluate` is one memoryless decision. Driving a robot with it also
needs the paper's state: the start flag S (the first alignment toward the goal), and the
committed 180° rotation of the U-shape rule. :class:`PaperRules` holds exactly that when
``extras`` is False (``--navigator paper``). With ``extras`` (the full navigator) it adds four
refinements found necessary on random scenarios, each beyond the paper:

- the NewWay side is kept for a whole manoeuvre (else the robot swings back and forth);
- S re-arms when avoidance has left the goal behind, and one turn direction is kept per
  alignment phase (rules 1 and 6 turn opposite ways and their average can cancel to ω = 0);
- after a U-turn the robot leaves the trap before turning back toward the goal;
- the speed it drives at is a cap handed in each step (the full navigator's governor stage,
  :mod:`fleet.control.governor`), instead of the fixed cruise of the P controller's gains.

All timers are durations in seconds of robot time. Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fleet.control.fuzzy import Decision, FuzzyContext, FuzzyInput, Rule, evaluate
from fleet.control.position import hand_to_unicycle
from fleet.schemas.geometry import Pose2D, wrap_angle

__all__ = ["FREE_RULES", "PaperRules", "RulesOutput"]

# Rules whose output is the free-path P controller (Fig. 5 rows 1, 2 and 4).
FREE_RULES = (Rule.FREE_TURN, Rule.OBSTACLE_GOAL_VISIBLE, Rule.NO_TURN_VISIBLE)

# A committed turn is at least this fast (rad/s, tuned): slower ones stall on the deadband.
_DECISIVE_RAD_S = 0.3
# S ends once the goal is within this bearing (rad, tuned).
_ALIGNED_RAD = math.radians(15.0)
# S re-arms once the goal is this far behind (rad, tuned).
_BEHIND_RAD = math.radians(100.0)
# A U-turn ends within this heading error (rad, tuned).
_U_TURN_DONE_RAD = math.radians(10.0)
# A U-turn the filter keeps from turning (wedged in) is given up after this long (s, tuned).
_U_TURN_MAX_S = 8.0
# After a U-turn, drive on straight for this long while the front is clear (s, tuned).
_LEAVE_TRAP_S = 2.0
# A NewWay side is forgotten after the front has been clear this long (s, tuned).
_SIDE_MEMORY_S = 3.0


@dataclass(frozen=True)
class RulesOutput:
    """What the rules asked for: (v, ω) in m/s, rad/s, the rule and whether it is a U-turn."""

    v_m_s: float
    omega_rad_s: float
    rule: Rule
    u_turn: bool
    decision: Decision | None


class PaperRules:
    """The Fig. 5 controller of one robot with its S flag and U-turn (see the module docstring).

    ``fuzzy`` is the robot's model, tuning and regions; ``robot_number`` the 1-based rank
    (NewWay speed, speed offset); ``hand_length_m`` the L of eq. (5) that maps an online hand
    input to (v, ω), the navigator's own.
    """

    def __init__(
        self, fuzzy: FuzzyContext, robot_number: int, hand_length_m: float, extras: bool
    ) -> None:
        self.fuzzy = fuzzy
        self.config = fuzzy.config
        self.robot_number = robot_number
        self.hand_length_m = hand_length_m
        self.extras = extras
        self.start = True
        self._u_turn_target: float | None = None
        self._u_turn_s = 0.0
        self._leave_trap_s = 0.0
        self._side = 0
        self._clear_s = 0.0
        self._turn_dir = 0
        self.last_decision: Decision | None = None

    def step(
        self,
        pose: Pose2D,
        ranges: Sequence[float],
        goal: tuple[float, float],
        dt_s: float,
        hand_input: tuple[float, float] | None = None,
        allow_u_turn: bool = True,
        cruise_m_s: float | None = None,
    ) -> RulesOutput:
        """One decision from ``pose`` (m, rad) toward ``goal`` (m) after ``dt_s`` (s) of robot
        time since the last.

        ``allow_u_turn`` False keeps the U-shape rule from committing to a 180° rotation (the
        full navigator, while it follows a route out of the trap, has a better way out).
        ``cruise_m_s`` caps the forward speed (m/s, the governor's cap); None: the gains'
        fixed cruise (the paper's controller).
        """
        cfg = self.config
        cruise = cfg.gains.cruise_m_s if cruise_m_s is None else cruise_m_s
        x_m, y_m, theta_rad = pose
        if self._u_turn_target is not None:
            err = wrap_angle(self._u_turn_target - theta_rad)
            self._u_turn_s += dt_s
            if abs(err) > _U_TURN_DONE_RAD and self._u_turn_s < _U_TURN_MAX_S:
                w = math.copysign(cfg.u_turn_omega_rad_s, err)
                return RulesOutput(0.0, w, Rule.U_SHAPE, True, None)
            self._u_turn_target = None
            self._leave_trap_s = _LEAVE_TRAP_S if self.extras else 0.0
        if self._leave_trap_s > 0.0:
            self._leave_trap_s -= dt_s
            front = min(ranges[i] for i, _h, _t in self.fuzzy.regions.front)
            if front > cfg.front_near_m + cfg.band_m:
                v = 0.5 * cruise
                return RulesOutput(v, 0.0, Rule.U_SHAPE, True, None)
            self._leave_trap_s = 0.0

        inp = FuzzyInput(
            ranges,
            x_m,
            y_m,
            theta_rad,
            goal[0],
            goal[1],
            self.robot_number,
            self.start,
            self._side,
            cruise_m_s,
        )
        d = evaluate(inp, self.fuzzy)
        self.last_decision = d
        if self.extras:
            self._remember_side(d, dt_s)
        self._update_start(d)
        if allow_u_turn and d.rule is Rule.U_SHAPE and d.strengths[Rule.U_SHAPE] >= 0.5:
            self._u_turn_target = wrap_angle(theta_rad + math.pi)
            self._u_turn_s = 0.0
            return RulesOutput(d.v_m_s, d.omega_rad_s, d.rule, True, d)
        v, w = d.v_m_s, d.omega_rad_s
        if self.extras:
            w = self._commit_turn(d, w)
        if hand_input is not None and d.rule in FREE_RULES:
            v, w = hand_to_unicycle(theta_rad, hand_input[0], hand_input[1], self.hand_length_m)
            v, w = self.fuzzy.model.clamp(max(0.0, v), w)
            v = min(v, cruise)
        return RulesOutput(v, w, d.rule, False, d)

    def _update_start(self, d: Decision) -> None:
        """S: the first alignment toward the goal (paper); re-armed when the goal is behind."""
        if self.start and abs(d.goal_bearing_rad) < _ALIGNED_RAD:
            self.start = False
        elif self.extras and not self.start and abs(d.goal_bearing_rad) > _BEHIND_RAD:
            self.start = True

    def _remember_side(self, d: Decision, dt_s: float) -> None:
        """Keep the NewWay side for the whole manoeuvre: it ends once the front stays clear."""
        if d.new_way_side:
            self._side, self._clear_s = d.new_way_side, 0.0
        elif d.predicates.fo < 0.5:
            self._clear_s += dt_s
            if self._clear_s >= _SIDE_MEMORY_S:
                self._side = 0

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
            self._turn_dir = toward if d.predicates.tp >= 0.5 else -toward
        return self._turn_dir * max(abs(w), _DECISIVE_RAD_S)
