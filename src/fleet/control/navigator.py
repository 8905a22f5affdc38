"""Per-robot navigation: the paper's cascaded controller (IV-C) as a pipeline of stages.

A :class:`Navigator` is the one controller object that the master (centralized and sequential),
the decentralized agent and the in-process runner all call (through
:class:`fleet.control.driver.RobotDriver`, which owns it), so the paths cannot drift apart.

A pipeline is a list of stages (:mod:`fleet.control.stages`: one
:class:`~fleet.control.stages.Stage` interface, one :class:`~fleet.control.stages.NavContext`
per step), named in
:data:`NAVIGATORS` (``--navigator``). ``"paper"`` is the bare paper controller: goal check, the
Fig. 5 rules with their start flag and U-turn (:class:`~fleet.control.rules.PaperRules` without
extras), the robot's limits. ``"full"`` (the default) runs, every step:

1. **goal check**: reached within the tolerance (held while the robot stays within twice it);
   before it, turn-taking's **make-way**: a robot at its goal moves aside for robots stuck
   beside it (then only stages 6-8 run);
2. **others** (:mod:`~fleet.control.neighbours`): the other robots' shared poses, extrapolated
   to now; their echoes are masked out of the scan for the static stages
   (:func:`~fleet.control.robot_avoidance.mask_robot_echoes`);
3. **escape** (:mod:`~fleet.control.escape`): the sonar memory and a route under the freespace
   assumption give the subgoal the rules head for (the goal itself when the way is clear);
   then the **progress** checker (:mod:`~fleet.control.progress`): unreachable when no route
   exists from close by, or the goal is walled in; then the **governor**
   (:mod:`~fleet.control.governor`): the speed cap of the stages after it, as fast as the
   robot can stop in the room ahead, before the robots it closes in on and at the goal;
4. **paper rules** (:mod:`~fleet.control.rules`, Fig. 5) toward the subgoal;
5. **turn-taking** (:mod:`~fleet.control.turn_taking`): a robot that makes no progress yields
   to the robots with right of way near it;
6. **robot-robot avoidance** (:mod:`~fleet.control.robot_avoidance`): ORCA on the hand points;
7. **footprint filter** (:mod:`~fleet.control.safety_filter`): the command is rolled out
   against every echo, robots' included, and scaled down until it is safe; a robot it would
   stop makes room instead, away from the echo nearest its body, where that is safe;
8. **limits**: clamped to the robot's limits.

A new pipeline is registered with :func:`register_pipeline`, e.g. the full one with one more
stage: ``register_pipeline("capped", replace(FULL, stages=(*FULL.stages[:-1], Cap,
FULL.stages[-1])))``. Units: m, rad, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleet.control.errors import ControlError
from fleet.control.escape import EscapeConfig, RoutePlanner
from fleet.control.fuzzy import AvoidanceConfig, Decision, FuzzyContext, Rule
from fleet.control.models import RobotLimits, RobotModel
from fleet.control.progress import ProgressChecker
from fleet.control.robot_avoidance import OrcaConfig, RobotAvoidance
from fleet.control.rules import PaperRules
from fleet.control.safety_filter import FootprintFilter
from fleet.control.stages import (
    Escape,
    Footprint,
    GoalCheck,
    Governor,
    Limits,
    MakeWay,
    NavContext,
    NavStatus,
    Others,
    PaperRulesStage,
    Progress,
    RobotAvoidanceStage,
    Stage,
    StageFactory,
    TurnTakingStage,
)
from fleet.control.turn_taking import TurnTaking, TurnTakingConfig
from fleet.control.values import NavInput

__all__ = [
    "FULL",
    "NAVIGATORS",
    "PAPER",
    "NavCommand",
    "NavStatus",
    "Navigator",
    "Pipeline",
    "register_pipeline",
]

# Robot time per step when the caller gives none (s): the SIP period.
_DEFAULT_DT_S = 0.1


@dataclass(frozen=True)
class Pipeline:
    """A named navigator: its stages in order, and whether the rules carry the refinements
    beyond the paper (:class:`~fleet.control.rules.PaperRules` ``extras``)."""

    stages: tuple[StageFactory, ...]
    rule_extras: bool = True

    def __post_init__(self) -> None:
        """A pipeline keeps the navigator's promises whatever stages a user adds: it ends with
        :class:`~fleet.control.stages.Limits` (every command within the robot's limits), and a
        stage that reads the robots seen comes after :class:`~fleet.control.stages.Others`
        (without it, avoidance would see no robot at all), and the
        :class:`~fleet.control.stages.Governor`'s speeds are followed by the
        :class:`~fleet.control.stages.Footprint` filter its law counts on.

        Raises:
            ControlError: a rule is broken.
        """
        if not self.stages or not _is(self.stages[-1], Limits):
            raise ControlError("a navigator pipeline must end with the Limits stage")
        others = next((k for k, f in enumerate(self.stages) if _is(f, Others)), None)
        for k, f in enumerate(self.stages):
            if any(_is(f, reader) for reader in _READ_SEEN) and (others is None or others > k):
                name = getattr(f, "__name__", repr(f))
                raise ControlError(f"navigator stage {name} reads the robots seen: Others first")
        governor = next((k for k, f in enumerate(self.stages) if _is(f, Governor)), None)
        if governor is not None and not any(_is(f, Footprint) for f in self.stages[governor + 1 :]):
            raise ControlError(
                "a navigator pipeline with the Governor stage needs the Footprint stage after "
                "it (the governor's speeds count on the footprint filter's roll-out)"
            )


# Stages that read ``NavContext.seen``, which the Others stage fills.
_READ_SEEN: tuple[type, ...] = (
    Escape,
    Progress,
    Governor,
    TurnTakingStage,
    RobotAvoidanceStage,
    Footprint,
)


def _is(factory: StageFactory, cls: type) -> bool:
    return isinstance(factory, type) and issubclass(factory, cls)


PAPER = Pipeline((GoalCheck, PaperRulesStage, Limits), rule_extras=False)
FULL = Pipeline(
    (
        MakeWay,
        GoalCheck,
        Others,
        Escape,
        Progress,
        Governor,
        PaperRulesStage,
        TurnTakingStage,
        RobotAvoidanceStage,
        Footprint,
        Limits,
    )
)
# The registry ``--navigator`` chooses from (name -> pipeline).
NAVIGATORS: dict[str, Pipeline] = {"full": FULL, "paper": PAPER}


def register_pipeline(name: str, pipeline: Pipeline) -> None:
    """Make ``pipeline`` a navigator by ``name`` (``Navigator(pipeline=name)``, ``--navigator``).

    Raises:
        ControlError: ``name`` is taken.
    """
    if name in NAVIGATORS:
        raise ControlError(f"navigator {name!r} exists already")
    NAVIGATORS[name] = pipeline


@dataclass(frozen=True)
class NavCommand:
    """A velocity command (m/s, rad/s), the navigation status and the rule that drove it."""

    v_m_s: float
    omega_rad_s: float
    status: NavStatus
    rule: Rule | None
    goal_distance_m: float


class Navigator:
    """Drive one robot to a goal (see the module docstring for the pipelines).

    ``robot_number`` is the robot's 1-based rank in the scenario (NewWay speed, speed offset,
    right of way). ``tolerance_m`` is the goal tolerance. ``pipeline`` names a registered
    pipeline (:data:`NAVIGATORS`). ``limits`` are the robot's speed limits (default: its
    model's); every command stays within them. ``hand_length_m`` is L of eq. (3), the same
    for every stage (the rules' eq. 5 mapping, yielding, ORCA).

    Its pieces (``rules``, ``escape``, ``avoidance``, ``turns``, ``footprint``, ``progress``)
    are built once whatever the pipeline; the stages drive them and share the judgements kept
    here (``reached``, ``subgoal``, the last turn rate).
    """

    def __init__(
        self,
        model: RobotModel,
        robot_number: int,
        tolerance_m: float,
        config: AvoidanceConfig | None = None,
        pipeline: str = "full",
        limits: RobotLimits | None = None,
        hand_length_m: float = 0.1,
    ) -> None:
        chosen = NAVIGATORS.get(pipeline)
        if chosen is None:
            raise ControlError(f"navigator must be one of {tuple(NAVIGATORS)}, not {pipeline!r}")
        self.pipeline = pipeline
        self.model = model
        self.robot_number = robot_number
        self.tolerance_m = tolerance_m
        self.hand_length_m = hand_length_m
        self.config = config or AvoidanceConfig()
        self.limits = model.limits if limits is None else model.limits.tighter(limits)
        fuzzy = FuzzyContext.of(model, self.config)
        self.rules = PaperRules(fuzzy, robot_number, hand_length_m, extras=chosen.rule_extras)
        self.escape = RoutePlanner(0.5 * model.width_m, model.radius_m, EscapeConfig())
        self.avoidance = RobotAvoidance(
            model, hand_length_m, OrcaConfig(), self.limits.max_v_m_s, self.limits.max_omega_rad_s
        )
        self.turns = TurnTaking(robot_number, model.radius_m, TurnTakingConfig())
        self.footprint = FootprintFilter(model)
        self.progress = ProgressChecker()
        self.goal: tuple[float, float] | None = None
        self.reached = False
        self.subgoal: tuple[float, float] | None = None
        self.last_omega_rad_s = 0.0
        self._t_s: float | None = None
        self._steps = 0
        self.stages: tuple[Stage, ...] = tuple(make(self) for make in chosen.stages)
        # The driver builds the other robots' sightings only for a pipeline that reads them
        # (the Stage protocol's ``reads_others``; a stage that does not say counts as reading).
        self.sees_robots = any(getattr(s, "reads_others", True) for s in self.stages)

    @property
    def unreachable(self) -> bool:
        """The progress checker found the goal unreachable (no route, or walled in)."""
        return self.progress.unreachable

    @property
    def cruise_m_s(self) -> float:
        """The top speed (m/s) an online hand target may ask for: the robot's where a governor
        stage caps the speed every step, else the gains' fixed cruise (the paper's)."""
        if any(isinstance(s, Governor) for s in self.stages):
            return self.limits.max_v_m_s
        return self.config.gains.cruise_m_s

    @property
    def start(self) -> bool:
        """The S flag of Fig. 5."""
        return self.rules.start

    @property
    def last_decision(self) -> Decision | None:
        """The last Fig. 5 decision."""
        return self.rules.last_decision

    def set_limits(self, limits: RobotLimits) -> None:
        """Use ``limits`` (the robot's own, e.g. from its CONFIG packet) where tighter than the
        model's; every later command stays within them."""
        self.limits = self.model.limits.tighter(limits)
        self.avoidance.set_limits(self.limits.max_v_m_s, self.limits.max_omega_rad_s)

    def set_goal(self, x_m: float, y_m: float) -> None:
        """Set or move the goal (m); a move of more than twice the tolerance re-arms the reached
        and unreachable judgements."""
        goal = (float(x_m), float(y_m))
        if self.goal is not None and math.dist(goal, self.goal) > 2 * self.tolerance_m:
            # A new goal: every judgement about the old one starts afresh.
            self.reached = False
            self.progress.reset()
            self.turns.reset(self._t_s or 0.0)
        self.goal = goal

    def _clock(self, robot_time_s: float | None) -> tuple[float, float]:
        """(now, time since the previous step) in s of robot time."""
        self._steps += 1
        now = robot_time_s if robot_time_s is not None else self._steps * _DEFAULT_DT_S
        dt = _DEFAULT_DT_S if self._t_s is None else min(max(now - self._t_s, 0.0), 1.0)
        self._t_s = now
        return now, dt

    def step(self, inp: NavInput) -> NavCommand:
        """One control step from the newest pose and sonar ranges (see :class:`NavInput`).

        With ``hand_input`` (the online consensus style of section III-C) the free-path rules
        follow eq. (5) instead of the P controller; avoidance rules are unchanged.
        """
        t_s, dt_s = self._clock(inp.robot_time_s)
        goal = self.goal
        if goal is None:
            return NavCommand(0.0, 0.0, NavStatus.REACHED, None, 0.0)
        dist = math.hypot(goal[0] - inp.x_m, goal[1] - inp.y_m)
        ranges = inp.ranges_m
        ctx = NavContext(
            (inp.x_m, inp.y_m, inp.theta_rad),
            ranges,
            ranges,
            t_s,
            dt_s,
            goal,
            dist,
            goal,
            inp.others,
            inp.hand_input,
            inp.may_reach,
            self.limits,
        )
        for stage in self.stages:
            if ctx.settled and not stage.guard:
                continue
            stage.run(ctx)
            if ctx.done:
                break
        return NavCommand(ctx.v_m_s, ctx.omega_rad_s, ctx.status, ctx.rule, dist)
