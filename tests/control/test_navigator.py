"""The navigation pipeline (control/navigator.py) and its paper-rules stage (control/rules.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.control import navigator
from fleet.control.driver import RobotDriver
from fleet.control.errors import ControlError
from fleet.control.escape import Route
from fleet.control.fuzzy import AvoidanceConfig, FuzzyContext, FuzzyInput, Rule, evaluate
from fleet.control.models import P3AT, P3DX, RobotLimits
from fleet.control.navigator import (
    FULL,
    NAVIGATORS,
    PAPER,
    Navigator,
    NavStatus,
    Pipeline,
    register_pipeline,
)
from fleet.control.neighbours import SENSING_RANGE_M, RobotSighting, extrapolate
from fleet.control.position import hand_to_unicycle
from fleet.control.robot_avoidance import mask_robot_echoes
from fleet.control.rules import PaperRules
from fleet.control.spec import fleet_spec
from fleet.control.stages import (
    Escape,
    Footprint,
    GoalCheck,
    Limits,
    MakeWay,
    NavContext,
    Others,
    PaperRulesStage,
    RobotAvoidanceStage,
    StageFactory,
)
from fleet.control.values import NavInput
from fleet.schemas.config import load_scenario

FREE_DX = (5.0,) * 16
FREE_AT = (5.0,) * 8


def test_unknown_pipeline_is_refused() -> None:
    with pytest.raises(ControlError, match="navigator"):
        Navigator(P3DX, 1, 0.1, pipeline="magic")


def test_paper_pipeline_is_the_bare_fig5_decision() -> None:
    nav = Navigator(P3DX, 2, 0.1, pipeline="paper")
    nav.set_goal(3.0, 1.0)
    cmd = nav.step(NavInput(0.0, 0.0, 0.0, FREE_DX))
    cfg = AvoidanceConfig()
    d = evaluate(FuzzyInput(FREE_DX, 0.0, 0.0, 0.0, 3.0, 1.0, 2, True), FuzzyContext.of(P3DX, cfg))
    assert (cmd.v_m_s, cmd.omega_rad_s) == P3DX.limits.clamp(d.v_m_s, d.omega_rad_s)
    assert cmd.rule is d.rule


def test_reached_is_held_until_the_goal_moves_away() -> None:
    nav = Navigator(P3DX, 1, 0.1)
    nav.set_goal(0.05, 0.0)
    assert nav.step(NavInput(0.0, 0.0, 0.0, FREE_DX)).status is NavStatus.REACHED
    assert (
        nav.step(NavInput(0.15, 0.0, 0.0, FREE_DX)).status is NavStatus.REACHED
    )  # within 2x tolerance
    nav.set_goal(2.0, 0.0)
    assert nav.step(NavInput(0.0, 0.0, 0.0, FREE_DX)).status is not NavStatus.REACHED


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-5, 5),
    y=st.floats(-5, 5),
    th=st.floats(-math.pi, math.pi),
    gx=st.floats(-5, 5),
    gy=st.floats(-5, 5),
    ranges=st.lists(st.floats(0.1, 5.0), min_size=16, max_size=16),
    hand=st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    pipeline=st.sampled_from(["full", "paper"]),
)
def test_commands_stay_within_the_robots_limits(x, y, th, gx, gy, ranges, hand, pipeline) -> None:
    """Whatever the scene, the online hand input or the other robots, (v, ω) obeys the limits
    the robot reports, not only its model's (a P3-DX configured to 100°/s)."""
    limits = RobotLimits(0.5, math.radians(100.0))
    nav = Navigator(P3DX, 1, 0.1, pipeline=pipeline, limits=limits)
    nav.set_goal(gx, gy)
    other = RobotSighting(2, x + 0.8, y, 0.0, -0.3, 0.5, 0.2, P3DX.radius_m, 2)
    for k in range(3):
        cmd = nav.step(
            NavInput(
                x, y, th, tuple(ranges), hand_input=hand, robot_time_s=0.1 * k, others=(other,)
            )
        )
        assert abs(cmd.v_m_s) <= limits.max_v_m_s + 1e-12
        assert abs(cmd.omega_rad_s) <= limits.max_omega_rad_s + 1e-12


def test_full_pipeline_keeps_off_another_robot_the_sonar_cannot_see() -> None:
    """A P3-AT is blind behind and beside; another robot closing from the side is avoided
    through its shared pose."""
    nav = Navigator(P3AT, 2, 0.1)
    nav.set_goal(5.0, 0.0)
    other = RobotSighting(1, 1.2, -1.2, math.pi / 2, 0.4, 0.0, 0.0, P3DX.radius_m, 1)
    free = nav.step(NavInput(0.0, 0.0, 0.0, FREE_AT, robot_time_s=0.0))
    cmd = nav.step(NavInput(0.0, 0.0, 0.0, FREE_AT, robot_time_s=0.1, others=(other,)))
    alone = Navigator(P3AT, 2, 0.1)
    alone.set_goal(5.0, 0.0)
    alone.step(NavInput(0.0, 0.0, 0.0, FREE_AT, robot_time_s=0.0))
    blind = alone.step(NavInput(0.0, 0.0, 0.0, FREE_AT, robot_time_s=0.1))
    assert free.v_m_s > 0.0
    assert (cmd.v_m_s, cmd.omega_rad_s) != pytest.approx((blind.v_m_s, blind.omega_rad_s))


def test_echoes_of_other_robots_are_masked_for_the_static_stages() -> None:
    ranges = list(FREE_DX)
    ranges[3] = ranges[4] = 0.8  # front discs (±10°) see something 0.8 m ahead
    other = RobotSighting(2, 1.3, 0.0, 0.0, 0.0, 0.0, 0.0, P3DX.radius_m, 2)
    masked = mask_robot_echoes(ranges, 0.0, 0.0, 0.0, P3DX, [other])
    assert masked[3] == P3DX.sonar_max_m
    assert masked[4] == P3DX.sonar_max_m
    unexplained = mask_robot_echoes(ranges, 0.0, 0.0, 0.0, P3DX, [])
    assert unexplained[3] == 0.8


def test_timers_run_on_robot_time_not_on_step_counts() -> None:
    """The NewWay side memory (3 s) lasts 3 s whatever the control rate."""
    fuzzy = FuzzyContext.of(P3DX, AvoidanceConfig())
    blocked = list(FREE_DX)
    blocked[3] = blocked[4] = 0.5
    for dt in (0.05, 0.2):
        rules = PaperRules(fuzzy, 1, 0.1, extras=True)
        rules.start = False
        out = rules.step((0.0, 0.0, 0.0), blocked, (5.0, 0.0), dt)
        assert out.rule is Rule.NEW_WAY
        side = rules._side
        t = 0.0
        while t < 2.5:
            rules.step((0.0, 0.0, 0.0), FREE_DX, (5.0, 0.0), dt)
            t += dt
        assert rules._side == side  # still remembered before 3 s
        while t < 3.5:
            rules.step((0.0, 0.0, 0.0), FREE_DX, (5.0, 0.0), dt)
            t += dt
        assert rules._side == 0


def test_paper_rules_commit_to_the_u_turn() -> None:
    cfg = AvoidanceConfig()
    rules = PaperRules(FuzzyContext.of(P3DX, cfg), 1, 0.1, extras=False)
    pocket = [0.3] * 8 + [5.0] * 8  # front and both sides blocked
    out = rules.step((0.0, 0.0, 0.0), pocket, (5.0, 0.0), 0.1)
    assert out.u_turn
    assert out.rule is Rule.U_SHAPE
    # Afterwards the turn goes on even with a free scan, until the heading has turned round.
    nxt = rules.step((0.0, 0.0, 0.3), FREE_DX, (5.0, 0.0), 0.1)
    assert nxt.u_turn
    assert nxt.v_m_s == 0.0
    assert abs(nxt.omega_rad_s) == cfg.u_turn_omega_rad_s


def test_goal_inside_an_enclosure_is_reported_unreachable_not_reached() -> None:
    """A goal walled in on all sides: the robot comes close, finds no route, says so."""
    nav = Navigator(P3DX, 1, 0.1)
    nav.set_goal(2.0, 0.0)
    p = nav.escape
    for a, b in (
        ((1.4, -0.6), (2.6, -0.6)),
        ((2.6, -0.6), (2.6, 0.6)),
        ((2.6, 0.6), (1.4, 0.6)),
        ((1.4, 0.6), (1.4, -0.6)),
    ):
        n = 30
        cells = {
            p.memory.cell(a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n)
            for k in range(n + 1)
        }
        p.memory.add(cells, 0.0)
    cmds = [nav.step(NavInput(0.8, 0.0, 0.0, FREE_DX, robot_time_s=0.1 * k)) for k in range(300)]
    statuses = {cmd.status for cmd in cmds}
    assert NavStatus.UNREACHABLE in statuses
    assert NavStatus.REACHED not in statuses
    assert cmds[-1].v_m_s == 0.0
    assert nav.unreachable


class NearGoalCap:
    """At most cap_m_s within slow_m of the goal: a gentle arrival (docs/design.md's example)."""

    name = "near-goal cap"
    guard = False  # skipped once make-way has settled the command

    def __init__(self, nav: Navigator, cap_m_s: float = 0.05, slow_m: float = 1.0) -> None:
        self.cap_m_s, self.slow_m = cap_m_s, slow_m

    def run(self, ctx: NavContext) -> None:
        if ctx.goal_distance_m <= self.slow_m and ctx.v_m_s > self.cap_m_s:
            # v and ω scaled together: the same arc, slower, for the filters after it to check.
            scale = self.cap_m_s / ctx.v_m_s
            ctx.v_m_s, ctx.omega_rad_s = self.cap_m_s, ctx.omega_rad_s * scale


class Probe:
    """A stage that keeps what it saw: the command so far and the robots seen."""

    name = "probe"
    guard = False

    def __init__(self, nav: Navigator) -> None:
        self.commands: list[tuple[float, float, NavStatus]] = []
        self.seen: list[list[RobotSighting]] = []

    def run(self, ctx: NavContext) -> None:
        self.commands.append((ctx.v_m_s, ctx.omega_rad_s, ctx.status))
        self.seen.append(list(ctx.seen))


@pytest.fixture
def registry(monkeypatch: pytest.MonkeyPatch) -> dict[str, Pipeline]:
    """A private copy of the registry: what a test registers does not leak into the CLI."""
    monkeypatch.setattr(navigator, "NAVIGATORS", dict(NAVIGATORS))
    return navigator.NAVIGATORS


def _full_with(stage: StageFactory, before: StageFactory) -> Pipeline:
    """The full pipeline with ``stage`` inserted before the stage ``before``."""
    stages = list(FULL.stages)
    stages.insert(stages.index(before), stage)
    return replace(FULL, stages=tuple(stages))


def _probe(nav: Navigator) -> Probe:
    return next(s for s in nav.stages if isinstance(s, Probe))


def test_a_user_stage_joins_a_pipeline_without_editing_the_navigator(registry) -> None:
    register_pipeline("capped", _full_with(NearGoalCap, before=RobotAvoidanceStage))
    assert "capped" in registry
    capped, full = Navigator(P3DX, 1, 0.1, pipeline="capped"), Navigator(P3DX, 1, 0.1)
    for nav in (capped, full):
        nav.set_goal(0.9, 0.0)
    inp = NavInput(0.0, 0.0, 0.0, FREE_DX, robot_time_s=0.0)
    assert full.step(inp).v_m_s > 0.05
    assert capped.step(inp).v_m_s == 0.05
    with pytest.raises(ControlError, match="exists"):
        register_pipeline("full", FULL)


def test_a_pipeline_must_end_with_the_limits() -> None:
    """A user's pipeline cannot drop the clamp: every command stays within the robot's limits."""
    with pytest.raises(ControlError, match="end with the Limits"):
        Pipeline(FULL.stages[:-1])
    with pytest.raises(ControlError, match="end with the Limits"):
        Pipeline(())


def test_a_stage_reading_the_robots_seen_needs_others_before_it() -> None:
    """Without Others first, avoidance would see no robot at all: refused, naming the stage."""
    with pytest.raises(ControlError, match="RobotAvoidanceStage reads the robots seen"):
        Pipeline((GoalCheck, PaperRulesStage, RobotAvoidanceStage, Limits))
    stages = [f for f in FULL.stages if f is not Others]
    stages.insert(stages.index(Footprint), Others)  # after Escape, Progress and the others
    with pytest.raises(ControlError, match="Escape reads the robots seen"):
        Pipeline(tuple(stages))
    assert Pipeline(PAPER.stages).stages == PAPER.stages


def test_a_governed_pipeline_needs_the_footprint_filter_after_the_governor() -> None:
    """The governor's top speed counts on the filter's roll-out: without it, refused."""
    with pytest.raises(ControlError, match="Governor stage needs the Footprint"):
        Pipeline(tuple(f for f in FULL.stages if f is not Footprint))
    assert Pipeline(FULL.stages).stages == FULL.stages


def test_the_others_stage_uses_the_sightings_it_is_handed(registry) -> None:
    """The pose book filters stale and far sightings; the navigator only extrapolates."""
    register_pipeline("probed", _full_with(Probe, before=Escape))
    nav = Navigator(P3DX, 2, 0.1, pipeline="probed")
    nav.set_goal(5.0, 0.0)
    far_and_old = RobotSighting(1, 9.0, 0.0, 0.0, 0.2, 0.0, 3.0, P3DX.radius_m, 1)
    nav.step(NavInput(0.0, 0.0, 0.0, FREE_DX, robot_time_s=0.0, others=(far_and_old,)))
    assert _probe(nav).seen == [[extrapolate(far_and_old)]]


def test_only_a_pipeline_none_of_whose_stages_reads_the_others_is_handed_none(registry) -> None:
    """``sees_robots`` (the driver builds sightings only then): the paper pipeline reads no
    robot; make-way reads them without Others; a user stage that does not say counts as
    reading them."""
    assert not Navigator(P3DX, 1, 0.1, pipeline="paper").sees_robots
    assert Navigator(P3DX, 1, 0.1).sees_robots
    register_pipeline("making way", Pipeline((MakeWay, GoalCheck, PaperRulesStage, Limits)))
    assert Navigator(P3DX, 1, 0.1, pipeline="making way").sees_robots
    register_pipeline("probed paper", Pipeline((GoalCheck, Probe, PaperRulesStage, Limits)))
    assert Navigator(P3DX, 1, 0.1, pipeline="probed paper").sees_robots


def test_a_scenarios_hand_length_is_every_stages(registry) -> None:
    """hand_length_m = 0.3: the rules' eq. (5), the yielding and ORCA all use L = 0.3, and a
    yielding command is the away velocity mapped through it."""
    scenario = load_scenario("fig4").model_copy(update={"hand_length_m": 0.3, "consensus": "goal"})
    register_pipeline("probed", _full_with(Probe, before=RobotAvoidanceStage))
    driver = RobotDriver(fleet_spec(scenario), scenario.robots[1].id, navigator="probed")
    nav = driver.navigator
    assert nav.hand_length_m == nav.rules.hand_length_m == nav.avoidance.hand_length_m == 0.3
    # Robot 2, stalled beside robot 1 (right of way), yields straight away from it (-y).
    driver.set_goal(5.0, 0.0)
    parked = RobotSighting(1, 0.0, 1.2, 0.0, 0.0, 0.0, 0.0, P3DX.radius_m, 1)
    free = (5.0,) * nav.model.n_sonars
    statuses = [
        nav.step(NavInput(0.0, 0.0, 0.0, free, robot_time_s=0.1 * k, others=(parked,))).status
        for k in range(100)
    ]
    assert statuses[-1] is NavStatus.YIELDING
    v, w, status = _probe(nav).commands[-1]
    speed = nav.turns.config.yield_speed_m_s
    assert status is NavStatus.YIELDING
    assert (v, w) == hand_to_unicycle(0.0, 0.0, -speed, 0.3)
    assert (v, w) != pytest.approx(hand_to_unicycle(0.0, 0.0, -speed, 0.1))


def test_a_parked_robot_stays_in_the_way_out_of_sight_until_seen_moving_or_forgotten() -> None:
    """The escape stage remembers robots seen standing still: a crowd parked round a goal
    walls it in on the far side too, beyond sensing range (the route round to that side used
    to look open, and a formation's last robot circled the crowd)."""
    nav = Navigator(P3DX, 1, 0.1)
    nav.set_goal(6.0, 0.0)
    parked = RobotSighting(2, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, P3DX.radius_m, 2)
    far_x = 3.0 - SENSING_RANGE_M - 1.0  # from here the parked robot's spot is out of range

    def route_at(t_s: float, x_m: float, *others: RobotSighting) -> Route | None:
        nav.step(NavInput(x_m, 0.0, 0.0, FREE_DX, robot_time_s=t_s, others=others))
        return nav.escape.route

    seen = route_at(0.0, 0.0, parked)
    assert seen is not None  # round the parked robot, not through it
    assert min(math.dist(p, (3.0, 0.0)) for p in seen.points) > P3DX.radius_m
    assert route_at(0.1, far_x) is not None  # out of range: still in the way
    assert route_at(0.2, far_x, replace(parked, v_m_s=0.5)) is None  # seen moving
    route_at(0.3, 0.0, parked)
    assert route_at(0.4, far_x) is not None
    # Its spot back in range without it: it has gone (the pose book would hand it in).
    assert route_at(0.5, 0.0) is None
    route_at(0.6, 0.0, parked)
    memory_s = nav.escape.memory.memory_s
    assert route_at(0.6 + memory_s - 0.05, far_x) is not None
    assert route_at(0.6 + memory_s + 0.05, far_x) is None  # forgotten like an echo
    route_at(100.0, 0.0, parked)
    # Samples numbered from 1 again (a restarted agent's link): the old sighting goes.
    assert route_at(1.0, far_x) is None
