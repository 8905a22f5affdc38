"""The navigator's stages: one small interface, one context struct (nav2 style).

A :class:`Stage` reads and amends one :class:`NavContext` per control step: the pose, the scan
(raw, and masked of the other robots' echoes), the robots seen, the goal and the subgoal, the
time, the limits, the command so far and its status. A pipeline
(:data:`fleet.control.navigator.NAVIGATORS`) is a list of stage factories, each called once
with the navigator whose pieces (its rules, route planner, turn-taking, ...) the stage drives;
:class:`~fleet.control.navigator.Navigator` runs the stages in order every step.

Two flags steer the run: ``settled`` (a stage has chosen the command: from then on only the
stages with ``guard`` True run, the ones that keep every command safe) and ``done`` (the
command is final: no stage runs after it). Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, NamedTuple, Protocol

from fleet.control.escape import Route
from fleet.control.fuzzy import Rule
from fleet.control.governor import RobotApproach, SpeedGovernor
from fleet.control.models import RobotLimits, RobotModel
from fleet.control.neighbours import SENSING_RANGE_M, RobotSighting, extrapolate
from fleet.control.position import hand_to_unicycle
from fleet.control.robot_avoidance import EchoMask
from fleet.control.rules import FREE_RULES
from fleet.control.turn_taking import Yield
from fleet.schemas.geometry import Pose2D, wrap_angle

if TYPE_CHECKING:  # the navigator builds the stages; a stage only reads its pieces
    from fleet.control.navigator import Navigator

__all__ = [
    "Escape",
    "Footprint",
    "GoalCheck",
    "Governor",
    "Limits",
    "MakeWay",
    "NavContext",
    "NavStatus",
    "Others",
    "PaperRulesStage",
    "Progress",
    "RobotAvoidanceStage",
    "Stage",
    "StageFactory",
    "TurnTakingStage",
]

# Scans taken while turning faster than this are not put into the memory (rad/s, tuned): a
# disc's reading is up to 0.3 s old, so a turning robot would place its echoes wrongly.
_MEMORY_MAX_TURN_RAD_S = 0.4
# Remembered echoes this close to another robot's enclosing circle were that robot (m, tuned).
_PHANTOM_SLACK_M = 0.15
# Clearance (m) routes keep from a robot standing still beyond what ORCA keeps (tuned): tight
# enough to pass between robots parked 1.6 m apart (a formation's slots); a robot that gets
# wedged there is let through by them (turn-taking's make-way).
_STILL_CLEARANCE_M = 0.05
# A robot without rear discs backs off this fast (m/s) when the strip this long (m) behind it
# and this much wider than it each side (m) is clear in memory and of robots (tuned).
_BACK_OFF_M_S = 0.08
_BACK_OFF_STRIP_M = 0.3
_BACK_OFF_SIDE_M = 0.05
# The governor reads the discs within this bearing of forward (rad, tuned: the front region),
# and toward the side the robot turns to, as far as its turn rate sweeps the heading while it
# reacts and stops from its top speed.
_GOVERNED_RAD = math.radians(35.0)


class NavStatus(StrEnum):
    """Outcome of a navigation step."""

    DRIVING = "driving"
    AVOIDING = "avoiding"
    U_TURN = "u_turn"
    YIELDING = "yielding"
    REACHED = "reached"
    UNREACHABLE = "unreachable"


@dataclass(slots=True)
class NavContext:
    """One control step as it passes through the stages (built afresh every step).

    Attributes:
        pose: the robot's pose (m, rad).
        ranges_m: its raw sonar ranges (m), in disc order: what the footprint filter guards.
        static_ranges_m: the same with the other robots' echoes masked (:class:`Others`): what
            the static stages (escape, rules) see; the raw scan until that stage runs.
        t_s, dt_s: the step's robot time and the time since the previous step (s).
        goal, goal_distance_m: the goal (m) and the distance to it (m).
        subgoal: where the rules head (m): the goal until the escape stage picks a route point.
        route: the escape stage's route, None for the straight line.
        others: the other robots as handed in (fresh and within sensing range: the pose book
            filters them), as last seen.
        seen: the same extrapolated to now (:class:`Others`, :class:`MakeWay`).
        hand_input, may_reach: as :class:`~fleet.control.values.NavInput`'s.
        limits: the robot's speed limits.
        v_m_s, omega_rad_s, status, rule: the command so far, its status and the Fig. 5 rule
            that drove it.
        full_share: robots this one takes the whole avoidance for (it yields to them).
        speed_cap_m_s: the forward speed the governor allows (:class:`Governor`); None
            without one: the rules' fixed cruise.
        settled: the command is chosen; only guard stages run on.
        done: the command is final; no stage runs on.
    """

    pose: Pose2D
    ranges_m: Sequence[float]
    static_ranges_m: Sequence[float]
    t_s: float
    dt_s: float
    goal: tuple[float, float]
    goal_distance_m: float
    subgoal: tuple[float, float]
    others: Sequence[RobotSighting]
    hand_input: tuple[float, float] | None
    may_reach: bool
    limits: RobotLimits
    route: Route | None = None
    seen: Sequence[RobotSighting] = ()
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0
    status: NavStatus = NavStatus.DRIVING
    rule: Rule | None = None
    full_share: frozenset[int] = frozenset()
    speed_cap_m_s: float | None = None
    settled: bool = False
    done: bool = False

    def stop(self, status: NavStatus) -> None:
        """End the step standing still with ``status`` (reached, unreachable)."""
        self.v_m_s = self.omega_rad_s = 0.0
        self.status, self.rule, self.done = status, None, True


class Stage(Protocol):
    """One step of the pipeline: amends the context in place.

    ``guard`` True: the stage keeps every command safe, so it runs even after an earlier stage
    has settled the command (robot avoidance, the footprint filter, the limits).

    A stage may also say ``reads_others = False``: it never reads ``ctx.others``. A navigator
    none of whose stages reads them is handed no sightings (``Navigator.sees_robots``); a
    stage without the attribute counts as reading them.
    """

    name: str
    guard: bool

    def run(self, ctx: NavContext) -> None:
        """Read and amend ``ctx`` for this step."""
        ...


# Builds a stage for a navigator, once, when the navigator is built (a stage class is one).
StageFactory = Callable[["Navigator"], Stage]


def disc_geometry(model: RobotModel) -> tuple[tuple[float, float, float], ...]:
    """(x m, y m, heading rad) of every disc of ``model``, in the robot frame, in disc order."""
    return tuple(
        (
            float(model.sonar_xy_m[i, 0]),
            float(model.sonar_xy_m[i, 1]),
            float(model.sonar_heading_rad[i]),
        )
        for i in range(model.n_sonars)
    )


def _move_away(nav: Navigator, ctx: NavContext, way: Yield) -> None:
    """Command the hand away along ``way`` at the yielding speed (eq. 5 with the nav's L)."""
    speed = nav.turns.config.yield_speed_m_s
    ux, uy = way.away[0] * speed, way.away[1] * speed
    ctx.v_m_s, ctx.omega_rad_s = hand_to_unicycle(ctx.pose[2], ux, uy, nav.hand_length_m)
    ctx.status = NavStatus.YIELDING
    ctx.full_share = way.to


class MakeWay:
    """Turn-taking's make-way, run before the goal check: a robot at its goal (or already making
    way) moves aside for robots stuck beside it; the command is settled, only guards follow."""

    name = "make way"
    guard = False
    reads_others = True

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav

    def run(self, ctx: NavContext) -> None:
        nav, turns = self.nav, self.nav.turns
        if not (nav.reached or turns.making_way(ctx.t_s)):
            return
        # Raw sightings: cheap for the many robots parked at their goals; extrapolated only
        # if there is a way to make.
        way = turns.make_way(ctx.t_s, ctx.pose[0], ctx.pose[1], ctx.others)
        if way is None:
            return
        ctx.seen = [extrapolate(o) for o in ctx.others]
        _move_away(nav, ctx, way)
        ctx.settled = True
        nav.reached = False


class GoalCheck:
    """Stage 1: reached within the tolerance (held while the robot stays within twice it)."""

    name = "goal check"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav

    def run(self, ctx: NavContext) -> None:
        nav, dist = self.nav, ctx.goal_distance_m
        if ctx.may_reach and (
            (nav.reached and dist <= 2 * nav.tolerance_m) or dist <= nav.tolerance_m
        ):
            nav.reached = True
            nav.progress.at_goal()
            ctx.stop(NavStatus.REACHED)
            return
        nav.reached = False


class Others:
    """Stage 2: the other robots extrapolated to now, their echoes masked for the static stages.

    It only extrapolates what it is handed: ``ctx.others`` are already the fresh sightings
    within sensing range (the pose book's filter, :meth:`fleet.control.driver.PoseBook.sightings`).
    """

    name = "others"
    guard = False
    reads_others = True

    def __init__(self, nav: Navigator) -> None:
        self.echoes = EchoMask(nav.model)

    def run(self, ctx: NavContext) -> None:
        x, y, th = ctx.pose
        seen = [extrapolate(o) for o in ctx.others]
        ctx.seen = seen
        ctx.static_ranges_m = self.echoes.mask(ctx.ranges_m, x, y, th, seen)


class _Parked(NamedTuple):
    """A robot last seen standing still: where, its disc's radius about there, and when."""

    x_m: float
    y_m: float
    radius_m: float
    t_s: float


class Escape:
    """Stage 3: the sonar memory and a route give the subgoal; robots standing still are in
    the way like obstacles, and remembered like echoes.

    A robot seen standing still stays in the way once it is out of sensing range, until it is
    seen moving, its spot comes into range without it, or the memory's ``memory_s`` passes.
    Without that, robots parked round a goal (a formation's last robot arriving) wall it in
    only as far as the robot can see: the far side looked open, the route went round to it,
    and there the near side had gone out of range. The robot circled the crowd until the time
    limit. With the whole crowd in the way the planner heads through it (its walled-in rule),
    and the parked robots make way.
    """

    name = "escape"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self._discs = disc_geometry(nav.model)
        self._parked: dict[int, _Parked] = {}

    def run(self, ctx: NavContext) -> None:
        nav, escape, seen = self.nav, self.nav.escape, ctx.seen
        x, y, th = ctx.pose
        self._remember_parked(x, y, ctx.t_s, seen)
        escape.set_discs([(p.x_m, p.y_m, p.radius_m) for p in self._parked.values()])
        if abs(nav.last_omega_rad_s) <= _MEMORY_MAX_TURN_RAD_S:
            escape.observe(
                x, y, th, ctx.static_ranges_m, self._discs, nav.model.sonar_max_m, ctx.t_s
            )
        escape.clear_around([(o.x_m, o.y_m, o.radius_m + _PHANTOM_SLACK_M) for o in seen])
        ctx.subgoal, ctx.route = escape.subgoal((x, y), ctx.goal, ctx.t_s)
        nav.subgoal = ctx.subgoal

    def _remember_parked(
        self, x_m: float, y_m: float, t_s: float, seen: Sequence[RobotSighting]
    ) -> None:
        """Update the parked robots from this step's sightings (see the class docstring)."""
        parked, avoidance = self._parked, self.nav.avoidance
        for o in seen:
            if avoidance.still(o):
                radius_m = avoidance.combined_radius(o) + _STILL_CLEARANCE_M
                parked[o.robot_id] = _Parked(o.x_m, o.y_m, radius_m, t_s)
            else:
                parked.pop(o.robot_id, None)
        forget_before_s = t_s - self.nav.escape.memory.memory_s
        present = {o.robot_id for o in seen}
        range2 = SENSING_RANGE_M * SENSING_RANGE_M
        gone = [
            rid
            for rid, p in parked.items()
            # Forgotten; stamped on a robot clock that has since restarted (an agent's new
            # link numbers its samples from 1); or its spot is in sensing range without it,
            # where the pose book would have handed it in, had it stayed.
            if not forget_before_s <= p.t_s <= t_s
            or (rid not in present and (p.x_m - x_m) ** 2 + (p.y_m - y_m) ** 2 <= range2)
        ]
        for rid in gone:
            del parked[rid]


class Progress:
    """The progress checker (:class:`~fleet.control.progress.ProgressChecker`) as a stage:
    no route from close by for long, or a goal walled in, ends the step unreachable."""

    name = "progress"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self._discs = disc_geometry(nav.model)
        self._half_beam_rad = 0.5 * nav.model.sonar_beam_rad

    def run(self, ctx: NavContext) -> None:
        nav, checker, route, dist = self.nav, self.nav.progress, ctx.route, ctx.goal_distance_m
        checker.update(ctx.t_s, ctx.dt_s, dist, route is not None and not route.reachable)
        # Walled in: no robot in conflict and an echo between robot and goal.
        walled = (
            checker.stalled_near(ctx.t_s, dist)
            and not nav.turns.in_conflict(ctx.pose[0], ctx.pose[1], ctx.seen)
            and self._echo_toward(ctx)
        )
        if checker.judge(walled):
            nav.last_omega_rad_s = 0.0
            ctx.stop(NavStatus.UNREACHABLE)

    def _echo_toward(self, ctx: NavContext) -> bool:
        """A disc whose beam covers the goal direction reads short of the goal."""
        x, y, th = ctx.pose
        goal, dist = ctx.goal, ctx.goal_distance_m
        bearing = math.atan2(goal[1] - y, goal[0] - x) - th
        half = self._half_beam_rad
        return any(
            abs(wrap_angle(h - bearing)) <= half and r < dist
            for (_dx, _dy, h), r in zip(self._discs, ctx.static_ranges_m, strict=False)
        )


class Governor:
    """The speed cap (:class:`~fleet.control.governor.SpeedGovernor`) for the stages after it:
    full speed in the open, slower near echoes ahead (the static scan) and near robots that
    the robot closes in on (the robots seen), never beyond what the footprint filter covers."""

    name = "governor"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self._headings = [float(h) for h in nav.model.sonar_heading_rad]
        self._front = [i for i, h in enumerate(self._headings) if abs(h) <= _GOVERNED_RAD]
        self._bumper_m = nav.config.stop_distance_m
        self._floor_m_s = nav.config.newway_speed_m_s * nav.robot_number
        self._governor: SpeedGovernor | None = None

    def run(self, ctx: NavContext) -> None:
        nav, (x, y, th) = self.nav, ctx.pose
        governor = self._governor
        if governor is None or governor.max_v_m_s != min(ctx.limits.max_v_m_s, nav.model.max_v_m_s):
            governor = SpeedGovernor.of(
                nav.model,
                ctx.limits.max_v_m_s,
                nav.footprint.horizon_s,
                nav.config.gains.k_omega,
                self._floor_m_s,
            )
            self._governor = governor
        room = self._near_m(ctx.static_ranges_m, governor) - self._bumper_m
        c, s = math.cos(th), math.sin(th)
        own = nav.model.radius_m
        robots = []
        for o in ctx.seen:
            dx, dy = o.x_m - x, o.y_m - y
            dist = math.hypot(dx, dy) or 1e-9
            ux, uy = dx / dist, dy / dist
            toward = -o.v_m_s * (math.cos(o.theta_rad) * ux + math.sin(o.theta_rad) * uy)
            gap = dist - own - o.radius_m - o.margin_m
            robots.append(RobotApproach(gap, toward, c * ux + s * uy))
        ctx.speed_cap_m_s = governor.cap_m_s(room, ctx.goal_distance_m, robots)

    def _near_m(self, ranges: Sequence[float], governor: SpeedGovernor) -> float:
        """The nearest reading (m) ahead: of the front discs, and of the discs the last turn
        rate sweeps ahead while the robot reacts and stops from its top speed (a robot
        turning hard brings its side discs' echoes ahead faster than it can brake)."""
        w = self.nav.last_omega_rad_s
        near = min(ranges[i] for i in self._front)
        if abs(w) < 1e-9:
            return near
        top = governor.max_v_m_s
        sweep = abs(w) * (governor.reaction_s + top / (2.0 * governor.decel_m_s2))
        # Bearings from the front region's far edge on the other side, the way the robot turns.
        side = 1.0 if w > 0 else -1.0
        reach = 2.0 * _GOVERNED_RAD + sweep
        for i, h in enumerate(self._headings):
            if (side * h + _GOVERNED_RAD) % math.tau <= reach and ranges[i] < near:
                near = ranges[i]
        return near


class PaperRulesStage:
    """Stage 4: the paper's rules (Fig. 5, :class:`~fleet.control.rules.PaperRules`) toward the
    subgoal; the online hand input and the U-turn only while no route is followed."""

    name = "paper rules"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.rules = nav.rules

    def run(self, ctx: NavContext) -> None:
        route = ctx.route
        hand = ctx.hand_input if route is None else None
        out = self.rules.step(
            ctx.pose,
            ctx.static_ranges_m,
            ctx.subgoal,
            ctx.dt_s,
            hand,
            allow_u_turn=route is None,
            cruise_m_s=ctx.speed_cap_m_s,
        )
        ctx.v_m_s, ctx.omega_rad_s, ctx.rule = out.v_m_s, out.omega_rad_s, out.rule
        if out.u_turn:
            ctx.status = NavStatus.U_TURN
        else:
            ctx.status = NavStatus.DRIVING if out.rule in FREE_RULES else NavStatus.AVOIDING


class TurnTakingStage:
    """Stage 5: a robot making no progress yields to the robots with right of way near it."""

    name = "turn-taking"
    guard = False
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav

    def run(self, ctx: NavContext) -> None:
        x, y, _th = ctx.pose
        yielding = self.nav.turns.update(ctx.t_s, x, y, ctx.goal_distance_m, ctx.seen)
        if yielding is not None:
            _move_away(self.nav, ctx, yielding)


class RobotAvoidanceStage:
    """Stage 6: ORCA on the hand points (:class:`~fleet.control.robot_avoidance.RobotAvoidance`)
    within the governor's speed cap (the fixed cruise without a governor)."""

    name = "robot avoidance"
    guard = True
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.avoidance = nav.avoidance
        self.cruise_m_s = nav.config.gains.cruise_m_s

    def run(self, ctx: NavContext) -> None:
        cap = self.cruise_m_s if ctx.speed_cap_m_s is None else ctx.speed_cap_m_s
        ctx.v_m_s, ctx.omega_rad_s = self.avoidance.step(
            ctx.pose, ctx.v_m_s, ctx.omega_rad_s, ctx.seen, cap, ctx.full_share
        )


class Footprint:
    """Stage 7: the (clamped) command rolled out against every echo, robots' included, and
    scaled down until safe; a robot without rear discs that it stops backs off where clear."""

    name = "footprint filter"
    guard = True
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav
        self._rear_view = any(
            abs(float(h)) > math.radians(120.0) for h in nav.model.sonar_heading_rad
        )

    def run(self, ctx: NavContext) -> None:
        footprint = self.nav.footprint
        v, w = ctx.limits.clamp(ctx.v_m_s, ctx.omega_rad_s)
        footprint.observe(*ctx.pose, ctx.ranges_m)
        asked = (v, w)
        v, w = footprint.filter(v, w)
        if v == 0.0 and w == 0.0 and asked != (0.0, 0.0) and not self._rear_view:
            v = self._blind_back_off(ctx.pose, ctx.seen)
        ctx.v_m_s, ctx.omega_rad_s = v, w

    def _blind_back_off(self, pose: Pose2D, seen: Sequence[RobotSighting]) -> float:
        """Reverse speed (m/s) for a robot without rear discs that the filter has stopped.

        A P3-AT wedged between a wall and another robot may neither turn nor go on, and cannot
        see behind it. The escape memory remembers what was there as it drove in, and the
        other robots are known from their poses: if neither puts anything in the strip behind
        the body, it backs off slowly; else it waits.
        """
        x_m, y_m, theta_rad = pose
        model = self.nav.model
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        rear = 0.5 * model.length_m
        half = 0.5 * model.width_m + _BACK_OFF_SIDE_M
        for px, py in self.nav.escape.cells_near(x_m, y_m, rear + _BACK_OFF_STRIP_M + 0.1):
            qx, qy = px - x_m, py - y_m
            fwd, lat = c * qx + s * qy, -s * qx + c * qy
            if -rear - _BACK_OFF_STRIP_M <= fwd <= 0.0 and abs(lat) <= half:
                return 0.0
        bx, by = (
            x_m - c * (rear + 0.5 * _BACK_OFF_STRIP_M),
            y_m - s * (rear + 0.5 * _BACK_OFF_STRIP_M),
        )
        for o in seen:
            if math.hypot(o.x_m - bx, o.y_m - by) <= o.radius_m + o.margin_m + half:
                return 0.0
        return -_BACK_OFF_M_S


class Limits:
    """Stage 8: the command clamped to the robot's limits (the last word on every command)."""

    name = "limits"
    guard = True
    reads_others = False

    def __init__(self, nav: Navigator) -> None:
        self.nav = nav

    def run(self, ctx: NavContext) -> None:
        ctx.v_m_s, ctx.omega_rad_s = ctx.limits.clamp(ctx.v_m_s, ctx.omega_rad_s)
        # The escape stage skips the scans taken while turning fast.
        self.nav.last_omega_rad_s = ctx.omega_rad_s
