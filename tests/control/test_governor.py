"""The speed governor's law (control/governor.py), on injected inputs."""

from __future__ import annotations

import math

import pytest

from fleet.control.fuzzy import AvoidanceConfig
from fleet.control.governor import (
    COMMAND_LATENCY_S,
    GOAL_REACTION_S,
    REACTION_S,
    RobotApproach,
    SpeedGovernor,
    stopping_speed_m_s,
)
from fleet.control.models import P3AT, P3DX
from fleet.control.navigator import Navigator
from fleet.control.neighbours import RobotSighting
from fleet.control.position import PGains
from fleet.control.safety_filter import FootprintFilter
from fleet.control.stages import Governor, NavContext
from fleet.control.values import NavInput

HORIZON_S = FootprintFilter(P3DX).horizon_s
FREE = (P3DX.sonar_max_m,) * P3DX.n_sonars


def _governor(model=P3DX, floor_m_s: float = 0.0) -> SpeedGovernor:
    return SpeedGovernor.of(model, model.max_v_m_s, HORIZON_S, 1.5, floor_m_s)


def _stop_distance_m(v_m_s: float, decel_m_s2: float, reaction_s: float) -> float:
    """How far a robot at v goes before it stands: the reaction, then braking."""
    return v_m_s * reaction_s + v_m_s * v_m_s / (2.0 * decel_m_s2)


@pytest.mark.parametrize("model", [P3DX, P3AT], ids=lambda m: m.name)
def test_open_space_gives_the_models_top_speed(model):
    assert _governor(model).cap_m_s(room_m=4.8) == model.max_v_m_s


def test_the_filter_horizon_covers_the_stop_from_every_speed_it_allows():
    """The footprint filter sees an obstacle in time only if its roll-out at v reaches past the
    robot's stop from v; the governor never allows more than that."""
    for model in (P3DX, P3AT):
        top = _governor(model).top_m_s
        assert top == model.max_v_m_s
        stop = _stop_distance_m(top, model.max_decel_m_s2, REACTION_S)
        assert top * HORIZON_S >= stop
    short = SpeedGovernor.of(P3DX, P3DX.max_v_m_s, 0.8, 1.5, 0.0)
    assert short.top_m_s < P3DX.max_v_m_s
    stop = _stop_distance_m(short.top_m_s, P3DX.max_decel_m_s2, REACTION_S)
    assert short.top_m_s * 0.8 == pytest.approx(stop)


@pytest.mark.parametrize("room_m", [0.05, 0.2, 0.5, 1.0])
def test_an_echo_close_ahead_gives_a_speed_whose_stop_fits(room_m):
    cap = _governor().cap_m_s(room_m=room_m)
    assert 0.0 < cap < P3DX.max_v_m_s
    # The highest such speed: the stop fills the room exactly.
    stop = _stop_distance_m(cap, P3DX.max_decel_m_s2, REACTION_S)
    assert stop == pytest.approx(room_m)


def test_the_cap_falls_as_the_echo_nears_and_no_room_stops():
    gov = _governor()
    caps = [gov.cap_m_s(room_m=r) for r in (2.0, 1.0, 0.5, 0.2, 0.0)]
    assert caps == sorted(caps, reverse=True)
    assert caps[-1] == 0.0
    assert stopping_speed_m_s(-0.1, 0.8, REACTION_S) == 0.0


def test_the_floor_keeps_a_creep_but_not_past_the_goal():
    gov = _governor(floor_m_s=0.03)
    assert gov.cap_m_s(room_m=0.0) == 0.03
    assert gov.cap_m_s(room_m=0.0, goal_m=0.0) == 0.0


def test_a_floor_above_the_top_speed_never_lifts_the_cap_past_it():
    # A high robot number's creep floor (NewWay speed x robot number) beyond a P3-AT's top.
    gov = _governor(P3AT, floor_m_s=0.72)
    assert gov.cap_m_s(room_m=0.0) == gov.top_m_s
    assert gov.top_m_s <= P3AT.max_v_m_s


def test_a_robot_closing_in_slows_the_robot():
    gov = _governor()
    alone = gov.cap_m_s(room_m=5.0)
    ahead_still = gov.cap_m_s(5.0, robots=[RobotApproach(1.0, 0.0, 1.0)])
    ahead_coming = gov.cap_m_s(5.0, robots=[RobotApproach(1.0, 0.5, 1.0)])
    assert alone > ahead_still > ahead_coming
    # This robot's speed plus the other's toward it stops within the gap.
    stop = _stop_distance_m(ahead_coming + 0.5, P3DX.max_decel_m_s2, REACTION_S)
    assert stop == pytest.approx(1.0)


def test_a_robot_behind_or_moving_away_does_not_slow_it():
    gov = _governor()
    behind = RobotApproach(0.3, 0.5, -0.7)  # driving forward opens the gap
    leaving = RobotApproach(1.5, -1.2, 1.0)  # ahead, driving away as fast
    assert gov.cap_m_s(5.0, robots=[behind, leaving]) == P3DX.max_v_m_s


def test_abeam_a_robot_only_the_closing_share_of_the_speed_counts():
    gov = _governor()
    ahead = gov.cap_m_s(5.0, robots=[RobotApproach(0.5, 0.0, 1.0)])
    oblique = gov.cap_m_s(5.0, robots=[RobotApproach(0.5, 0.0, 0.5)])
    assert oblique == pytest.approx(min(P3DX.max_v_m_s, 2.0 * ahead))


def test_it_brakes_for_the_goal():
    gov = _governor()
    assert gov.cap_m_s(5.0, goal_m=10.0) == P3DX.max_v_m_s
    far = gov.cap_m_s(5.0, goal_m=1.0)
    assert far == pytest.approx(stopping_speed_m_s(1.0, P3DX.max_decel_m_s2, GOAL_REACTION_S))
    a = P3DX.max_decel_m_s2
    # It stops at the goal though its next command comes a period late: it coasts on at its
    # speed for that period, then stops as one command period of latency allows ...
    late = far * COMMAND_LATENCY_S + _stop_distance_m(far, a, COMMAND_LATENCY_S)
    assert late == pytest.approx(1.0)
    # ... where the speed that allows for the latency alone carries it over 0.1 m past.
    latency_only = stopping_speed_m_s(1.0, a, COMMAND_LATENCY_S)
    assert (
        latency_only * COMMAND_LATENCY_S + _stop_distance_m(latency_only, a, COMMAND_LATENCY_S)
        > 1.0 + 0.1
    )
    # Close to it, the goal gain: the heading error still shrinks as the goal nears.
    assert gov.cap_m_s(5.0, goal_m=0.1) == pytest.approx(0.15)
    assert gov.cap_m_s(5.0, goal_m=0.0) == 0.0


def test_lower_limits_than_the_models_cap_the_speed():
    gov = SpeedGovernor.of(P3DX, 0.5, HORIZON_S, 1.5, 0.0)
    assert gov.cap_m_s(5.0) == 0.5
    assert math.isclose(gov.max_v_m_s, 0.5)


def _drive(pipeline: str, ranges: tuple[float, ...], goal_x_m: float = 8.0) -> list[float]:
    """Forward speeds (m/s) of 30 steps of ``pipeline`` from rest at the origin, facing the
    goal on the x axis, with the same ``ranges`` every step (the command is not executed)."""
    nav = Navigator(P3DX, 1, 0.1, pipeline=pipeline)
    nav.set_goal(goal_x_m, 0.0)
    return [
        nav.step(NavInput(0.0, 0.0, 0.0, ranges, robot_time_s=0.1 * k)).v_m_s for k in range(30)
    ]


def test_the_full_navigator_drives_at_top_speed_in_the_open_the_paper_one_at_its_cruise():
    assert max(_drive("full", FREE)) == P3DX.max_v_m_s
    assert max(_drive("paper", FREE)) == PGains().cruise_m_s


def test_the_full_navigator_slows_for_an_echo_ahead_within_its_stop():
    wall = tuple(1.0 if abs(h) <= math.radians(35.0) else 5.0 for h in P3DX.sonar_heading_rad)
    speeds = _drive("full", wall)
    room_m = 1.0 - AvoidanceConfig().stop_distance_m
    assert 0.0 < max(speeds) <= stopping_speed_m_s(room_m, P3DX.max_decel_m_s2, REACTION_S)
    assert max(speeds) < max(_drive("full", FREE))


def _cap_m_s(others: tuple[RobotSighting, ...]) -> float | None:
    """The governor's cap of a full navigator at rest at the origin, facing its goal (8, 0)
    in the open, with ``others`` about: its stages run up to the governor."""
    nav = Navigator(P3DX, 1, 0.1)
    nav.set_goal(8.0, 0.0)
    ctx = NavContext(
        (0.0, 0.0, 0.0), FREE, FREE, 0.0, 0.1, (8.0, 0.0), 8.0, (8.0, 0.0), others, None, True,
        nav.limits,
    )  # fmt: skip
    for stage in nav.stages:
        stage.run(ctx)
        if isinstance(stage, Governor):
            break
    return ctx.speed_cap_m_s


def test_the_full_navigator_slows_for_a_robot_coming_head_on():
    assert _cap_m_s(()) == P3DX.max_v_m_s
    coming = RobotSighting(2, 2.0, 0.0, math.pi, 1.0, 0.0, 0.0, P3DX.radius_m, 2)
    parked = RobotSighting(2, 2.0, 0.0, math.pi, 0.0, 0.0, 0.0, P3DX.radius_m, 2)
    gap_m = 2.0 - 2 * P3DX.radius_m
    stop = stopping_speed_m_s(gap_m, P3DX.max_decel_m_s2, REACTION_S)
    assert _cap_m_s((parked,)) == pytest.approx(stop)
    assert _cap_m_s((coming,)) == pytest.approx(stop - 1.0)


def _cap_with_echo_m_s(disc_deg: float, last_omega_rad_s: float) -> float | None:
    """The cap with an echo 0.5 m off the disc heading ``disc_deg``, after a step that turned
    at ``last_omega_rad_s``."""
    ranges = tuple(
        0.5 if math.isclose(h, math.radians(disc_deg)) else P3DX.sonar_max_m
        for h in P3DX.sonar_heading_rad
    )
    nav = Navigator(P3DX, 1, 0.1)
    nav.set_goal(8.0, 0.0)
    nav.last_omega_rad_s = last_omega_rad_s
    ctx = NavContext(
        (0.0, 0.0, 0.0), ranges, ranges, 0.0, 0.1, (8.0, 0.0), 8.0, (8.0, 0.0), (), None, True,
        nav.limits,
    )  # fmt: skip
    next(s for s in nav.stages if isinstance(s, Governor)).run(ctx)
    return ctx.speed_cap_m_s


def test_a_side_echo_slows_a_robot_only_when_its_turn_brings_it_ahead():
    room_m = 0.5 - AvoidanceConfig().stop_distance_m
    slow = stopping_speed_m_s(room_m, P3DX.max_decel_m_s2, REACTION_S)
    assert _cap_with_echo_m_s(10.0, 0.0) == pytest.approx(slow)  # ahead
    assert _cap_with_echo_m_s(50.0, 0.0) == P3DX.max_v_m_s  # driving straight past it
    assert _cap_with_echo_m_s(50.0, -1.0) == P3DX.max_v_m_s  # turning away from it
    assert _cap_with_echo_m_s(50.0, 1.0) == pytest.approx(slow)  # turning toward it
    # Sweep = |ω| (t + v/2a) = 1.17 s |ω|: the right rear disc (-130°) is 95° beyond the front
    # region, so a right turn brings it ahead from 1.42 rad/s on.
    assert _cap_with_echo_m_s(-130.0, -1.0) == P3DX.max_v_m_s
    assert _cap_with_echo_m_s(-130.0, -2.0) == pytest.approx(slow)


def test_the_footprint_filter_refuses_top_speed_toward_an_echo_within_the_stop():
    """An echo 1.3 m off the front discs is nearer than the stop from 1.2 m/s (1.4 m with the
    reaction): the filter's roll-out reaches it and scales the command down."""
    ranges = tuple(
        1.3 if abs(h) <= math.radians(10.0) else P3DX.sonar_max_m for h in P3DX.sonar_heading_rad
    )
    ahead_m = 0.166 + 1.3 * math.cos(math.radians(10.0)) - 0.5 * P3DX.length_m
    assert ahead_m < _stop_distance_m(P3DX.max_v_m_s, P3DX.max_decel_m_s2, REACTION_S)
    footprint = FootprintFilter(P3DX)
    footprint.observe(0.0, 0.0, 0.0, ranges)
    v, _w = footprint.filter(P3DX.max_v_m_s, 0.0)
    assert v < P3DX.max_v_m_s
