"""The one driver of a robot's navigator shared by master, decentralized agent and in-process
runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

import fleet.runner.inproc as inproc
from fleet.control.consensus import scenario_goals
from fleet.control.driver import (
    GOAL_PERIOD_NS,
    STALE_STATE_S,
    DriverGroup,
    RobotDriver,
    first_pose_goals,
)
from fleet.control.errors import ControlError
from fleet.control.models import RobotLimits
from fleet.control.neighbours import MAX_SIGHTING_AGE_S, SENSING_RANGE_M
from fleet.control.spec import STALE_SONAR_S, fleet_spec
from fleet.control.values import PoseSample, SonarSample
from fleet.schemas.config import load_scenario
from fleet.schemas.constants import SIP_PERIOD_S

S = 1_000_000_000  # ns per s
T0_NS = 50 * S  # an arbitrary local clock reading: nothing may assume the clock starts at 0


def _free(driver: RobotDriver) -> tuple[list[float], list[float]]:
    """Free sonar ranges (m) with every disc just read (ages in s)."""
    n = driver.model.n_sonars
    return [5.0] * n, [0.05] * n


def _pose(rid, seq, x, y, theta, v=0.0, omega=0.0, at_ns=T0_NS) -> PoseSample:
    return PoseSample(rid, seq, x, y, theta, v, omega, at_ns)


def _step(driver, seq, x, y, theta, ranges, ages, now_ns):
    """``driver``'s step on its own pose (x, y, theta) and this sonar, at ``now_ns``."""
    pose = _pose(driver.robot_id, seq, x, y, theta, at_ns=now_ns)
    return driver.step(pose, SonarSample(tuple(ranges), tuple(ages)), now_ns)


def test_stale_sonar_holds_the_robot_still():
    spec = fleet_spec(load_scenario("case1"))
    driver = RobotDriver(spec, 1)
    driver.set_goal(6.0, 0.0)
    ranges, ages = _free(driver)
    for stale in ([*ages[:-1], 1e9], [STALE_SONAR_S + 0.1] * len(ages), ages[:8]):
        res = _step(driver, 1, 0.0, 0.0, 0.0, ranges, stale, T0_NS)
        assert (res.v_m_s, res.omega_rad_s) == (0.0, 0.0)
        assert res.held
        assert res.status is None
        assert res.reason == "waiting for a full sonar sweep"
    res = _step(driver, 2, 0.0, 0.0, 0.0, ranges, ages, T0_NS)
    assert not res.held
    assert res.reason == ""
    assert res.v_m_s > 0.0


def test_goal_style_holds_still_until_a_goal_is_set():
    spec = fleet_spec(load_scenario("case1"))
    driver = RobotDriver(spec, 2)
    ranges, ages = _free(driver)
    res = _step(driver, 1, 6.0, 0.0, math.pi, ranges, ages, T0_NS)
    assert res.held
    assert res.reason == "waiting for a goal"
    assert (res.v_m_s, res.omega_rad_s) == (0.0, 0.0)


def _online_pair():
    """Robot 1 of fig4 (online style) and the fixed states of its neighbours (m)."""
    spec = fleet_spec(load_scenario("fig4"), style="online")
    driver = RobotDriver(spec, 1)
    start = load_scenario("fig4").robot(1)
    pose = (start.start_m[0], start.start_m[1], start.heading_rad)
    states = {j: np.array([1.0 + j, -2.0 * j]) for j in driver.neighbours}
    return spec, driver, pose, states


def test_robot_time_from_seq_drives_the_online_consensus():
    spec, driver, pose, states = _online_pair()
    ranges, ages = _free(driver)
    driver.observe_pose(_pose(1, 0, *pose, 0.0, 0.0, T0_NS))
    xi0 = driver.info_state()
    for j, xi in states.items():
        driver.observe_state(j, xi, T0_NS)
    first = _step(driver, 10, *pose, ranges, ages, T0_NS)
    assert first.robot_time_s == pytest.approx(10 * SIP_PERIOD_S)
    assert np.allclose(driver.info_state(), xi0)  # no previous step: no time elapsed yet
    # Three SIPs later on the robot's clock, whatever time passed on this process's clock.
    second = _step(driver, 13, *pose, ranges, ages, T0_NS + 1_000)
    assert second.robot_time_s == pytest.approx(13 * SIP_PERIOD_S)
    weights = spec.neighbours(1)
    rate = spec.online_gain * sum(a * (states[j] - xi0) for j, a in weights.items())
    assert np.allclose(driver.info_state(), xi0 + 3 * SIP_PERIOD_S * rate, atol=1e-12)
    assert set(second.neighbour_ages_s) == set(weights)
    assert all(age == pytest.approx(1e-6) for age in second.neighbour_ages_s.values())


def test_online_style_waits_for_missing_or_stale_neighbour_states():
    _spec, driver, pose, states = _online_pair()
    ranges, ages = _free(driver)
    first, *rest = driver.neighbours
    for j in rest:
        driver.observe_state(j, states[j], T0_NS)
    res = _step(driver, 1, *pose, ranges, ages, T0_NS)
    assert res.held
    assert res.waiting_for == (first,)
    assert res.reason == f"waiting for neighbours [{first}]"
    stale_ns = T0_NS - round((STALE_STATE_S + 0.1) * S)
    driver.observe_state(first, states[first], stale_ns)
    assert _step(driver, 2, *pose, ranges, ages, T0_NS).waiting_for == (first,)
    driver.observe_state(first, states[first], T0_NS)
    assert not _step(driver, 3, *pose, ranges, ages, T0_NS).held


def test_sightings_are_the_other_robots_in_range_and_young_aged_on_the_local_clock():
    spec = fleet_spec(load_scenario("crossing4"))
    driver = RobotDriver(spec, 1)
    driver.set_goal(6.0, 3.0)
    ranges, ages = _free(driver)
    far_m = SENSING_RANGE_M + 0.5
    old_ns = T0_NS - round((MAX_SIGHTING_AGE_S + 0.2) * S)
    driver.observe_pose(_pose(1, 7, 0.0, 3.0, 0.0, 0.3, 0.0, T0_NS))  # itself: never a sighting
    driver.observe_pose(_pose(2, 900, 3.0, 3.0, math.pi, 0.2, 0.1, T0_NS))
    driver.observe_pose(_pose(3, 5, 0.0, 3.0 + far_m, 0.0, 0.0, 0.0, T0_NS))  # out of range
    driver.observe_pose(_pose(4, 5, 1.0, 3.0, 0.0, 0.0, 0.0, old_ns))  # too old
    now_ns = T0_NS + 250_000_000
    res = _step(driver, 8, 0.0, 3.0, 0.0, ranges, ages, now_ns)
    assert [s.robot_id for s in res.others] == [2]
    (seen,) = res.others
    assert seen.age_s == pytest.approx(0.25)
    assert (seen.x_m, seen.y_m, seen.theta_rad) == (3.0, 3.0, math.pi)
    assert (seen.v_m_s, seen.omega_rad_s) == (0.2, 0.1)
    assert seen.radius_m == spec.models[1].radius_m
    assert seen.robot_number == 2
    # Robot 4 is seen again once a fresh pose of it arrives here.
    driver.observe_pose(_pose(4, 6, 1.0, 3.0, 0.0, 0.0, 0.0, now_ns))
    res = _step(driver, 9, 0.0, 3.0, 0.0, ranges, ages, now_ns)
    assert [s.robot_id for s in res.others] == [2, 4]
    assert res.others[1].age_s == 0.0


def test_a_navigator_that_reads_no_robot_is_handed_none():
    # The bare paper controller has no Others stage: the driver builds it no sightings, and
    # the step reports that it avoided no robot (the master's command lists none).
    spec = fleet_spec(load_scenario("crossing4"))
    driver = RobotDriver(spec, 1, "paper")
    assert not driver.navigator.sees_robots
    assert RobotDriver(spec, 1).navigator.sees_robots
    driver.set_goal(6.0, 3.0)
    ranges, ages = _free(driver)
    driver.observe_pose(_pose(2, 900, 1.0, 3.0, math.pi, 0.2, 0.1, T0_NS))
    res = _step(driver, 8, 0.0, 3.0, 0.0, ranges, ages, T0_NS)
    assert not res.held
    assert res.others == ()


def test_a_robot_outside_the_fleet_is_rejected():
    spec = fleet_spec(load_scenario("case1"))
    with pytest.raises(ControlError):
        RobotDriver(spec, 1).observe_pose(_pose(9, 1, 0.0, 0.0, 0.0, 0.0, 0.0, T0_NS))
    with pytest.raises(ControlError):
        DriverGroup(spec).observe_pose(_pose(9, 1, 0.0, 0.0, 0.0, 0.0, 0.0, T0_NS))
    with pytest.raises(ControlError):
        RobotDriver(spec, 1).info_state()  # no pose of robot 1 yet


def test_goal_publication_every_half_second_and_when_reached_changes():
    spec = fleet_spec(load_scenario("case1"))
    driver = RobotDriver(spec, 1)
    assert driver.goal_due(T0_NS) is None  # no goal yet
    driver.set_goal(6.0, 0.0)
    first = driver.goal_due(T0_NS)
    assert first is not None
    assert (first.x_m, first.y_m, first.tolerance_m) == (6.0, 0.0, spec.tolerance_m)
    assert (first.reached, first.reached_changed) == (False, False)
    assert driver.goal_due(T0_NS + GOAL_PERIOD_NS - 1) is None
    later = driver.goal_due(T0_NS + GOAL_PERIOD_NS)
    assert later is not None
    assert not later.reached
    ranges, ages = _free(driver)
    _step(driver, 1, 6.0, 0.0, 0.0, ranges, ages, T0_NS + GOAL_PERIOD_NS + 1)  # on the goal
    assert driver.reached
    flip = driver.goal_due(T0_NS + GOAL_PERIOD_NS + 2)
    assert flip is not None
    assert (flip.reached, flip.reached_changed) == (True, True)
    assert driver.goal_due(T0_NS + GOAL_PERIOD_NS + 3) is None


@pytest.mark.parametrize("name", ["fig2", "case3", "crossing4"])
def test_first_pose_goals_are_the_closed_form(name):
    scenario = load_scenario(name)
    spec = fleet_spec(scenario)
    starts = {r.id: r.start_m for r in scenario.robots}
    expected = scenario_goals(scenario)
    goals = first_pose_goals(spec, starts)
    assert list(goals) == list(spec.ids)
    assert np.allclose([goals[rid] for rid in spec.ids], expected, atol=1e-12)
    group = DriverGroup(spec)
    for r in scenario.robots:
        group.observe_pose(_pose(r.id, 1, *r.start_m, r.heading_rad, 0.0, 0.0, T0_NS))
    assert group.fix_goals() == goals
    assert {rid: d.goal for rid, d in group.drivers.items()} == goals
    with pytest.raises(ControlError):
        first_pose_goals(spec, {rid: xy for rid, xy in starts.items() if rid != spec.ids[0]})


class _RecordingGroup(DriverGroup):
    """A DriverGroup that logs every call the in-process runner makes (its inputs are values)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls: list[tuple] = []

    def observe_pose(self, sample):
        self.calls.append(("pose", sample))
        super().observe_pose(sample)

    def share_states(self, now_ns, to=None):
        self.calls.append(("share", now_ns))
        super().share_states(now_ns, to)

    def fix_goals(self):
        goals = super().fix_goals()
        self.calls.append(("goals", goals))
        return goals

    def step(self, pose, scan, now_ns):
        res = super().step(pose, scan, now_ns)
        self.calls.append(("step", pose.robot_id, (pose, scan, now_ns), res))
        return res


@pytest.mark.parametrize("style", ["goal", "online"])
def test_inproc_commands_equal_those_of_one_driver_per_robot(monkeypatch, style):
    # The in-process runner (one DriverGroup, as the master) and one RobotDriver per robot fed
    # as decentralized agents are (every pose observed by each, neighbour states received as
    # messages, goals from the first poses) give the same commands for the same inputs.
    groups: list[_RecordingGroup] = []

    def recording(*args, **kwargs):
        groups.append(_RecordingGroup(*args, **kwargs))
        return groups[-1]

    monkeypatch.setattr(inproc, "DriverGroup", recording)
    scenario = load_scenario("case3")
    # 8 s: before the first robot reaches its goal (robot 2 at 8.9 s in the goal style), as
    # the replay below carries no goal messages, so the drivers fed as agents would not hear
    # of it.
    inproc.run_inproc(scenario, inproc.InprocOptions(style=style, time_limit_s=8.0))
    (group,) = groups
    calls = group.calls
    steps = [c for c in calls if c[0] == "step"]
    assert len(steps) > 75 * len(scenario.robots)
    assert any(not c[3].held and c[3].others for c in steps)

    spec = fleet_spec(scenario, style=style)
    drivers = {rid: RobotDriver(spec, rid) for rid in spec.ids}
    first: dict[int, tuple[float, float]] = {}
    for call in calls:
        if call[0] == "pose":
            sample = call[1]
            first.setdefault(sample.robot_id, (sample.x_m, sample.y_m))
            for d in drivers.values():
                d.observe_pose(sample)
        elif call[0] == "goals":
            for rid, (gx, gy) in first_pose_goals(spec, first).items():
                drivers[rid].set_goal(gx, gy)
        elif call[0] == "share":
            sent = {rid: d.info_state() for rid, d in drivers.items()}
            for d in drivers.values():
                for j in d.neighbours:
                    d.observe_state(j, sent[j], call[1])
        else:
            _, rid, inputs, expected = call
            assert drivers[rid].step(*inputs) == expected


def test_the_robots_own_limits_bound_every_command() -> None:
    """A P3-DX whose CONFIG allows 100 deg/s is never asked for more, whatever the controller."""
    spec = fleet_spec(load_scenario("case1"))
    driver = RobotDriver(spec, spec.ids[0])
    limits = RobotLimits(0.3, math.radians(100.0))
    driver.set_limits(limits)
    driver.set_goal(-3.0, 2.0)  # behind and to the left: a hard turn first
    driver.observe_pose(_pose(spec.ids[0], 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0))
    for k in range(1, 30):
        res = _step(driver, k, 0.0, 0.0, 0.0, [5.0] * 16, [0.0] * 16, k * 100_000_000)
        assert abs(res.v_m_s) <= limits.max_v_m_s + 1e-12
        assert abs(res.omega_rad_s) <= limits.max_omega_rad_s + 1e-12


def test_undeclared_rear_ring_is_cut_to_the_model_and_a_declared_one_is_used() -> None:
    scenario = load_scenario("case3")
    spec = fleet_spec(scenario)
    assert spec.models[spec.index(2)].n_sonars == 8  # the P3-AT, no rear ring declared
    plain, wide = RobotDriver(spec, 2), RobotDriver(spec, 2)
    for d in (plain, wide):
        d.set_goal(6.0, 2.0)
    front = [5.0, 5.0, 5.0, 0.6, 0.6, 5.0, 5.0, 5.0]
    for seq in range(1, 4):
        a = _step(plain, seq, 0.0, 0.0, 0.0, front, [0.05] * 8, T0_NS + seq * S // 10)
        b = _step(wide, seq, 0.0, 0.0, 0.0, front + [0.3] * 8, [0.05] * 16, T0_NS + seq * S // 10)
        assert (a.v_m_s, a.omega_rad_s) == (b.v_m_s, b.omega_rad_s)
    assert (plain.scans_truncated, wide.scans_truncated) == (0, 3)
    rear = scenario.model_copy(
        update={
            "robots": tuple(r.model_copy(update={"rear_sonar": r.id == 2}) for r in scenario.robots)
        }
    )
    assert fleet_spec(rear).models[1].n_sonars == 16
