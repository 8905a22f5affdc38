"""PoseAnchor alone, with injected clocks: which pose an agent anchors on at each connection,
whether it may drive on it, and when a simulator's answer means the robot was moved."""

from __future__ import annotations

import math

import pytest

from fleet.agent.phase import GoalProgress, PhaseFacts, goal_progress, robot_phase
from fleet.agent.pose_anchor import PoseAnchor
from fleet.agent.statefile import PoseRecord
from fleet.control.models import P3DX
from fleet.schemas.config import PoseConfig
from fleet.schemas.geometry import wrap_angle
from fleet.schemas.messages import Goal, Pose, RobotPhase

S = 1_000_000_000
WALL = 1_800_000_000 * S  # an arbitrary wall-clock reading
MONO = 50 * S  # an arbitrary monotonic reading
START = (0.0, 0.0, 0.0)
GOAL_POSE = (5.905, 0.021, 0.1)
CFG = PoseConfig()  # resume 60 s, check 1 s, jump 0.3 m / 15 deg


def _record(age_s: float, pose=GOAL_POSE, twist=(0.0, 0.0)) -> PoseRecord:
    return PoseRecord(
        fleet="f",
        robot_id=1,
        x_m=pose[0],
        y_m=pose[1],
        theta_rad=pose[2],
        wall_ns=WALL - int(age_s * S),
        seq=7,
        v_m_s=twist[0],
        omega_rad_s=twist[1],
    )


def _anchor(record=None, *, source="scenario_start_assumed", asks_sim=False, **kw) -> PoseAnchor:
    return PoseAnchor(CFG, start=START, start_source=source, record=record, asks_sim=asks_sim, **kw)


def test_a_simulator_wins_over_any_pose_file():
    a = _anchor(_record(3600.0), asks_sim=True)
    got = a.on_connect((0.1, 0.2, 0.3), MONO, WALL)
    assert got.pose == (0.1, 0.2, 0.3)
    assert (got.source, got.verified) == ("simulator", True)
    assert "ANCHORED to the simulator" in got.why
    assert a.sim_link
    assert a.verified


def test_a_young_pose_file_is_a_crash_restart_even_away_from_the_start():
    a = _anchor(_record(3.0), source="initial_pose")
    got = a.on_connect(None, MONO, WALL)
    assert got.pose == GOAL_POSE
    assert (got.source, got.verified) == ("state_file", True)
    assert "RESUMING from pose file" in got.why
    assert "crash restart" in got.why
    assert "3.0 s ago" in got.why


def test_a_crash_restart_puts_a_moving_robot_where_its_stop_ended():
    # Killed at 1.2 m/s heading along x: the link stopped the robot, which braked at 0.8 m/s²
    # for 0.9 m; the restart resumes there, not where the last write found it.
    moving = _record(3.0, pose=(1.0, 2.0, 0.0), twist=(1.2, 0.0))
    got = _anchor(moving).on_connect(None, MONO, WALL, P3DX)
    assert got.pose == pytest.approx((1.0 + braking_distance(1.2), 2.0, 0.0), abs=1e-3)
    assert got.verified
    assert "0.90 m on from" in got.why
    # Without the robot's model (or standing still) the file's pose is the resumed one.
    assert _anchor(moving).on_connect(None, MONO, WALL).pose == (1.0, 2.0, 0.0)
    still = _anchor(_record(3.0)).on_connect(None, MONO, WALL, P3DX)
    assert still.pose == GOAL_POSE
    assert "on from" not in still.why


def test_an_unverified_pose_file_is_not_moved_on():
    # Only a crash restart predicts the stop: an old file's pose is a guess an operator checks.
    got = _anchor(_record(3600.0, twist=(1.2, 0.0))).on_connect(None, MONO, WALL, P3DX)
    assert got.pose == GOAL_POSE
    assert not got.verified


def braking_distance(v_m_s: float) -> float:
    return v_m_s**2 / (2 * P3DX.max_decel_m_s2)


@pytest.mark.parametrize("age_s", [60.0, 3600.0, -60.0])
def test_an_old_or_future_pose_file_leaves_the_pose_unverified(age_s):
    a = _anchor(_record(age_s))
    got = a.on_connect(None, MONO, WALL)
    assert got.pose == GOAL_POSE  # the best guess, which `fleet pose confirm` keeps
    assert not got.verified
    assert not a.verified
    assert "unverified" in got.why
    assert ("future" in got.why) == (age_s < 0)


def test_a_clean_exits_pose_file_is_no_crash_restart():
    clean = _record(3.0).model_copy(update={"clean_exit": True})
    got = _anchor(clean).on_connect(None, MONO, WALL)
    assert (got.pose, got.verified) == (GOAL_POSE, False)
    assert "clean exit 3 s ago" in got.why
    got = _anchor(clean, assume_start=True).on_connect(None, MONO, WALL)
    assert (got.pose, got.verified) == (START, True)  # the operator placed it at its start


def test_an_old_file_that_disagrees_with_the_operators_start_says_so():
    got = _anchor(_record(600.0), source="initial_pose").on_connect(None, MONO, WALL)
    assert not got.verified
    assert "disagrees with initial_pose" in got.why
    near = _record(600.0, (0.05, 0.0, 0.0))
    got = _anchor(near, source="initial_pose").on_connect(None, MONO, WALL)
    assert not got.verified  # still old: only a crash restart is trusted
    assert "disagrees" not in got.why


def test_no_pose_file_is_unverified_unless_the_start_is_assumed():
    got = _anchor(file_note="pose file not used (bad JSON)").on_connect(None, MONO, WALL)
    assert (got.pose, got.verified) == (START, False)
    assert "bad JSON" in got.why
    crash = _anchor(_record(5.0), assume_start=True).on_connect(None, MONO, WALL)
    assert (crash.pose, crash.source, crash.verified) == (GOAL_POSE, "state_file", True)
    got = _anchor(_record(3600.0), assume_start=True).on_connect(None, MONO, WALL)
    assert (got.pose, got.source, got.verified) == (START, "scenario_start_assumed", True)
    assert "--assume-start" in got.why


def test_a_reconnect_keeps_the_belief_and_its_verification():
    a = _anchor(_record(3600.0))
    assert not a.on_connect(None, MONO, WALL).verified
    again = a.on_connect(None, MONO + 10 * S, WALL + 10 * S)
    assert again.pose is None  # the last published pose
    assert not again.verified
    a.confirm("op")
    again = a.on_connect(None, MONO + 20 * S, WALL + 20 * S)
    assert (again.pose, again.verified, again.source) == (None, True, "operator")


def test_confirm_and_set_end_pose_unverified():
    a = _anchor(_record(3600.0))
    a.on_connect(None, MONO, WALL)
    a.confirm("laptop")
    assert a.verified
    assert a.source == "operator"
    assert "laptop" in a.why
    b = _anchor(_record(3600.0))
    b.on_connect(None, MONO, WALL)
    b.request_set((1.0, 2.0, math.radians(370.0)))
    assert not b.verified  # until the link thread applies it
    target = b.take_reanchor()
    assert target == pytest.approx((1.0, 2.0, math.radians(10.0)))
    assert b.verified
    assert b.take_reanchor() is None
    with pytest.raises(ValueError, match="finite"):
        b.request_set((math.nan, 0.0, 0.0))


def test_the_simulator_is_asked_once_per_period_and_only_on_its_link():
    real = _anchor(_record(1.0))
    real.on_connect(None, MONO, WALL)
    assert not real.check_due(MONO + 100 * S)
    sim = _anchor(asks_sim=True)
    sim.on_connect(START, MONO, WALL)
    assert not sim.check_due(MONO + S // 2)
    assert sim.check_due(MONO + S)
    assert not sim.check_due(MONO + S + S // 2)
    assert sim.check_due(MONO + 2 * S + 1)


def test_a_jump_beyond_either_threshold_is_counted():
    a = _anchor(asks_sim=True)
    a.on_connect(START, MONO, WALL)
    # Standing still since the anchor: 0.29 m and 14 deg are within the thresholds.
    assert a.on_sim_pose((0.29, 0.0, math.radians(14.0)), START) is None
    assert a.jumps == 0
    # Carried: the truth moved 2.2 m, the odometry not at all.
    far = a.on_sim_pose((2.0, -1.0, 0.0), START)
    assert far is not None
    assert far.truth == (2.0, -1.0, 0.0)
    assert far.belief == START
    assert a.jumps == 1
    assert "re-anchored to the simulator" in a.why
    # Re-anchored there (belief = truth); then turned 16 deg by hand.
    turned = a.on_sim_pose((2.0, -1.0, math.radians(16.0)), (2.0, -1.0, 0.0))
    assert turned is not None
    assert turned.distance_m == pytest.approx(0.0)
    assert math.degrees(turned.angle_rad) == pytest.approx(16.0)
    assert a.jumps == 2


def test_odometry_drift_while_driving_is_no_jump_but_a_move_is():
    a = _anchor(asks_sim=True)
    a.on_connect(START, MONO, WALL)
    # A 4 % wheel mismatch: a 1.5 m leg by odometry ends 9.6 deg and 0.13 m off by the truth.
    drift = math.radians(9.6)
    truth = (1.5 * math.cos(drift / 2), 1.5 * math.sin(drift / 2), drift)
    a.travel(START)
    a.travel((1.5, 0.0, 0.0))
    assert a.on_sim_pose(truth, (1.5, 0.0, 0.0)) is None
    # Twenty such legs in a row, the headings apart by 190 deg by then: still no jump (each
    # check compares the motion since the one before, in each pose's own frame).
    belief = (1.5, 0.0, 0.0)
    for _ in range(20):
        truth = (
            truth[0] + 1.5 * math.cos(truth[2] + drift / 2),
            truth[1] + 1.5 * math.sin(truth[2] + drift / 2),
            truth[2] + drift,
        )
        belief = (belief[0] + 1.5, 0.0, 0.0)
        a.travel(belief)
        assert a.on_sim_pose(truth, belief) is None
    assert a.jumps == 0
    # Carried 0.5 m sideways at a stop, no driving: a jump.
    moved = (truth[0] - 0.5 * math.sin(truth[2]), truth[1] + 0.5 * math.cos(truth[2]), truth[2])
    jump = a.on_sim_pose(moved, belief)
    assert jump is not None
    assert jump.distance_m == pytest.approx(0.5)


def test_the_first_check_allows_the_drift_of_the_path_since_the_connection():
    a = _anchor(asks_sim=True)
    a.on_connect(START, MONO, WALL)
    # A whole 1.5 m leg and a turn without a stop in between: 0.26 m and 17 deg of drift.
    truth, belief = (1.45, -0.15, math.radians(107.0)), (1.5, 0.0, math.radians(90.0))
    a.travel(START)
    a.travel((1.5, 0.0, 0.0))
    a.travel(belief)
    assert a.on_sim_pose(truth, belief) is None
    assert a.jumps == 0


def test_turning_on_the_spot_allows_the_slip_of_the_turn():
    a = _anchor(asks_sim=True)
    a.on_connect(START, MONO, WALL)
    # A P3-AT turning 360 deg by odometry that slips 8 %: 29 deg short, no distance driven.
    for k in range(1, 37):
        a.travel((0.0, 0.0, wrap_angle(math.radians(10.0 * k))))
    assert a.on_sim_pose((0.0, 0.0, math.radians(-29.0)), START) is None
    assert a.jumps == 0


def test_a_reconnect_the_simulator_answers_late_is_checked_against_the_belief():
    a = _anchor(asks_sim=True)
    a.on_connect(GOAL_POSE, MONO, WALL)
    # The simulator restarted (robot back at its start); its answer misses the connection.
    again = a.on_connect(None, MONO + 10 * S, WALL)
    assert again.pose is None
    assert a.check_due(MONO + 11 * S)
    jump = a.on_sim_pose(START, GOAL_POSE)
    assert jump is not None
    assert a.jumps == 1
    assert a.verified


def test_headings_are_compared_across_the_wrap():
    a = _anchor(asks_sim=True)
    a.on_connect((0.0, 0.0, math.radians(-170.0)), MONO, WALL)
    # Turned from -170 to 170 deg by hand: 20 deg, beyond 15 deg.
    jump = a.on_sim_pose((0.0, 0.0, math.radians(170.0)), (0.0, 0.0, math.radians(-170.0)))
    assert jump is not None
    assert math.degrees(jump.angle_rad) == pytest.approx(20.0)
    # Re-anchored at 170 deg; the truth at 179 deg and the belief at -179 deg... 2 deg apart
    # after a turn both saw: no jump.
    assert a.on_sim_pose((0.0, 0.0, math.radians(179.0)), (0.0, 0.0, math.radians(-179.0))) is None
    assert a.jumps == 1


def _pose(x: float, y: float) -> Pose:
    return Pose(
        robot_id=1, seq=1, stamp_ns=1, x_m=x, y_m=y, theta_rad=0.0, v_m_s=0.0, omega_rad_s=0.0
    )


def test_goal_progress_from_the_published_pose():
    goal = Goal(robot_id=1, x_m=6.0, y_m=0.0, tolerance_m=0.1)
    assert goal_progress(None, _pose(0, 0)) == GoalProgress()
    far = goal_progress(goal, _pose(0.0, 0.0))
    assert (far.has_goal, far.distance_m, far.reached) == (True, 6.0, False)
    assert goal_progress(goal, _pose(5.95, 0.0)).reached
    flagged = goal.model_copy(update={"reached": True})
    assert goal_progress(flagged, _pose(0.0, 0.0)).reached


_BASE = {
    "stopping": False,
    "link_up": True,
    "ever_connected": True,
    "estopped": False,
    "pose_verified": True,
    "controller_phase": None,
    "progress": GoalProgress(),
    "moving": False,
    "told_to_hold": False,
}
_GOAL = GoalProgress(True, 6.0, 0.0, 3.0, False)
_REACHED = GoalProgress(True, 6.0, 0.0, 0.05, True)
_NO_ROUTE = GoalProgress(True, 6.0, 0.0, 3.0, False, unreachable=True)


@pytest.mark.parametrize(
    ("change", "phase"),
    [
        ({}, RobotPhase.IDLE),
        ({"progress": _GOAL, "moving": True}, RobotPhase.DRIVING),
        ({"progress": _GOAL}, RobotPhase.HOLDING),
        ({"told_to_hold": True}, RobotPhase.HOLDING),
        ({"progress": _REACHED}, RobotPhase.REACHED),
        ({"progress": _REACHED, "moving": True}, RobotPhase.REACHED),
        ({"controller_phase": RobotPhase.UNREACHABLE, "progress": _GOAL}, RobotPhase.UNREACHABLE),
        # Centralized: the master's goal says its controller found no route.
        ({"progress": _NO_ROUTE}, RobotPhase.UNREACHABLE),
        ({"pose_verified": False, "progress": _REACHED}, RobotPhase.POSE_UNVERIFIED),
        ({"estopped": True, "pose_verified": False}, RobotPhase.ESTOPPED),
        ({"link_up": False, "estopped": True}, RobotPhase.LINK_DOWN),
        ({"link_up": False, "ever_connected": False}, RobotPhase.CONNECTING),
        ({"stopping": True, "link_up": False}, RobotPhase.STOPPED),
    ],
)
def test_the_phase_in_every_mode(change, phase):
    assert robot_phase(PhaseFacts(**{**_BASE, **change})) is phase
