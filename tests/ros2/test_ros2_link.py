"""A ``ros2:`` robot link in a scenario, and the ROS 2 robot node it drives, DDS kept on loopback.

``harness.py link`` runs ``fleet sim`` with three robots; robot 2 is a ROS 2 robot
(``ros_robot.py``: odometry and ranges from the fleet's own world, ``cmd_vel`` in) that its agent
drives over ``ros2:/robot2``, robots 1 and 3 are Pioneers on the simulator's ARCOS ports. As in
test_bridge.py, each harness runs in a network namespace that has only loopback, with discovery
range LOCALHOST, a fixed ROS_DOMAIN_ID and a loopback-only Fast DDS profile.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from roskit import in_namespace, run_harness

from fleet.control.models import P3DX, RobotModel, get_model
from fleet.schemas.config import load_scenario

_REPO = Path(__file__).resolve().parents[2]
needs_rclpy = pytest.mark.skipif(
    importlib.util.find_spec("rclpy") is None,
    reason="the ros2 extra is not installed (pip install 'fleet[ros2]')",
)


@pytest.mark.slow
@in_namespace
@pytest.mark.parametrize(
    ("model", "sensors", "domain_id"),
    [("p3dx", "ranges", 65), ("turtlebot3-burger", "scan", 67)],
)
def test_a_ros2_robot_reaches_its_consensus_goal_beside_two_pioneers(
    tmp_path: Path, model: str, sensors: str, domain_id: int
) -> None:
    # Robot 2 a P3-DX with a Range a disc, or deploy/turtlebot3.toml's TurtleBot3 with a scan.
    result = run_harness(tmp_path, domain_id, "link", model, sensors, timeout_s=240.0)
    assert result["ros_robot_up"], result["ros_robot_log"]
    assert result["linked"], result
    # Robot 2's agent drove it over ROS 2: its link is the ros2: one, of the scenario's model.
    assert f"link up to ros2:/robot2 ({model})" in result["agent2_log"], result["agent2_log"]
    assert result["reached"] == {"1": True, "2": True, "3": True}, result
    assert result["still"], result
    assert result["contacts_robot_robot"] == 0, result
    assert result["contacts_robot_obstacle"] == 0, result
    for rid, robot in result["robots"].items():
        # The master's goals are eq. (2)'s, and every robot rests within the scenario's goal
        # tolerance of its own in the simulator's truth (as tests/runner/test_inproc.py asks).
        assert robot["goal_vs_eq2_m"] < 0.01, (rid, robot)
        assert robot["goal_error_m"] <= result["tolerance_m"] + 1e-6, (rid, robot)
    assert result["ros_robot_exit"] == 143  # SIGTERM: the robot stopped, the link closed


@pytest.mark.slow
@in_namespace
def test_the_ros2_robot_stops_when_cmd_vel_stops(tmp_path: Path) -> None:
    result = run_harness(tmp_path, 66, "cmdvel")
    assert result["up"], result
    log = result["ros_robot_log"]
    # A Twist with a NaN never moves the robot: dropped, logged once.
    assert result["garbage_speed"] == 0.0, result
    assert log.count("cmd_vel not finite") == 1, log
    # 0.3 m/s while cmd_vel comes at 10 Hz; its odometry reaches ROS 2 in frame odom.
    assert result["max_speed_m_s"] == pytest.approx(0.3, abs=0.01), result
    assert result["odom_v_m_s"] == pytest.approx(0.3, abs=0.01), result
    assert result["odom_frames"] == ["odom", "base_link"]
    assert result["range"] == [pytest.approx(0.1), pytest.approx(5.0)]  # a P3-DX's sonar
    # Silent cmd_vel: stopped by the 0.5 s timeout (a generous bound on it: 2 s).
    assert result["stopped_after_s"] is not None, result
    assert result["stopped_after_s"] < 2.0, result
    assert "cmd_vel timeout: stopped (1)" in log, log
    assert result["ros_robot_exit"] == 143


def _turtlebot() -> RobotModel:
    scenario = load_scenario(_REPO / "deploy" / "turtlebot3.toml")
    return get_model("turtlebot3-burger", defined=scenario.models)


def _scan(model: RobotModel, ranges_m: np.ndarray) -> list[float]:
    import ros_robot  # the node imports rclpy (the ros2 extra)

    return ros_robot.scan_ranges(ranges_m, model)


def _reduced(model: RobotModel, scan: list[float]) -> np.ndarray:
    """The scan as the ros2: link reads it: one range per disc (fleet.ros2.face)."""
    import ros_robot

    from fleet.ros2.face import scan_to_discs

    low_m, high_m = ros_robot.scan_limits_m(model)
    return scan_to_discs(model, -math.pi, math.tau / len(scan), scan, low_m, high_m)


@needs_rclpy
def test_the_link_reads_a_turtlebots_scan_back_as_its_disc_ranges() -> None:
    model = _turtlebot()
    ranges_m = np.full(model.n_sonars, model.sonar_max_m)  # ARCOS: no echo reads the maximum
    ranges_m[0], ranges_m[2], ranges_m[5] = 1.25, 0.5, model.sonar_min_m
    scan = _scan(model, ranges_m)
    assert len(scan) == 360
    # From the scanner (base_scan, where its discs are): each echo at its disc's own range.
    assert model.scanner_xy_m == (-0.032, 0.0)
    assert scan[180] == pytest.approx(1.25)
    assert scan[180 + 90] == pytest.approx(0.5)
    assert scan[180 + 45] == math.inf  # disc 1 reads nothing
    expected = np.where(ranges_m < model.sonar_max_m, ranges_m, math.inf)
    np.testing.assert_allclose(_reduced(model, scan), expected, atol=1e-9)


@needs_rclpy
def test_a_p3dx_scan_is_read_back_within_its_overlapping_cones() -> None:
    # Every disc 2 m: each disc reads 2 m back, or a little less where a neighbour's cone
    # overlaps its own (discs 10 cm to 26 cm off the centre): never farther than it saw.
    ranges_m = np.full(P3DX.n_sonars, 2.0)
    reduced = _reduced(P3DX, _scan(P3DX, ranges_m))
    assert (reduced <= 2.0 + 1e-9).all(), reduced
    assert (reduced >= 2.0 - 0.1).all(), reduced
    # One echo: read back exactly by its disc; its neighbours, whose cones overlap it, at most
    # as near; every other disc nothing.
    ranges_m = np.full(P3DX.n_sonars, P3DX.sonar_max_m)
    ranges_m[3] = 1.5
    reduced = _reduced(P3DX, _scan(P3DX, ranges_m))
    assert reduced[3] == pytest.approx(1.5)
    assert np.isinf(np.delete(reduced, [2, 3, 4])).all(), reduced
