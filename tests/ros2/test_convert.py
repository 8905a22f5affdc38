"""The bridge's pure conversions (fleet.ros2.convert), without rclpy or Zenoh."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import pytest

from fleet.control.models import P3AT, P3AT_REAR, P3DX
from fleet.ros2 import convert
from fleet.ros2.errors import Ros2Error
from fleet.schemas.config import load_scenario
from fleet.schemas.messages import Goal, Pose, RobotStatus, SonarScan


def _pose(theta_rad: float = 0.0) -> Pose:
    return Pose(
        robot_id=2, seq=7, stamp_ns=5, x_m=1.5, y_m=-2.0, theta_rad=theta_rad, v_m_s=0.4,
        omega_rad_s=-0.2,
    )  # fmt: skip


def _scan(ranges_m: list[float], model: str = "p3dx") -> SonarScan:
    return SonarScan(
        robot_id=2, seq=1, stamp_ns=5, model=model, ranges_m=tuple(ranges_m),
        ages_s=tuple(0.1 for _ in ranges_m),
    )  # fmt: skip


@pytest.mark.parametrize("theta_rad", [0.0, 0.5, -2.0, math.pi])
def test_odometry_is_the_pose_with_a_yaw_quaternion(theta_rad: float) -> None:
    o = convert.odometry(_pose(theta_rad))
    assert (o.x_m, o.y_m, o.v_m_s, o.omega_rad_s) == (1.5, -2.0, 0.4, -0.2)
    assert math.isclose(o.qz**2 + o.qw**2, 1.0)
    yaw = 2.0 * math.atan2(o.qz, o.qw)
    assert abs(math.remainder(yaw - theta_rad, math.tau)) < 1e-12


def test_sonar_points_are_disc_position_plus_range_along_heading() -> None:
    ranges = [5.0] * 16
    ranges[3] = 1.0  # P3-DX disc 3: (0.166, 0.027) m, heading +10 deg
    ranges[12] = 0.5  # disc 12: (-0.255, 0.027) m, heading 170 deg
    points = convert.sonar_points(_scan(ranges), P3DX)
    assert len(points) == 2  # the discs reading 5 m (no echo) give none
    a3, a12 = math.radians(10.0), math.radians(170.0)
    assert points[0] == pytest.approx((0.166 + math.cos(a3), 0.027 + math.sin(a3), 0.0))
    assert points[1] == pytest.approx(
        (-0.255 + 0.5 * math.cos(a12), 0.027 + 0.5 * math.sin(a12), 0)
    )
    data = convert.pack_points(points)
    assert len(data) == 24
    assert struct.unpack("<fff", data[:12]) == pytest.approx(points[0], abs=1e-6)


def test_disc_ranges_report_no_echo_as_infinity() -> None:
    readings = convert.disc_ranges(_scan([1.2, 5.0, 0.0, 3.0, 5.0, 5.0, 5.0, 5.0], "p3at"), P3AT)
    assert [r.disc for r in readings] == list(range(8))
    assert [r.range_m for r in readings[:4]] == [1.2, math.inf, math.inf, 3.0]
    assert readings[0].field_of_view_rad == P3AT.sonar_beam_rad
    assert (readings[0].min_range_m, readings[0].max_range_m) == (0.1, 5.0)


def test_model_for_follows_the_disc_count() -> None:
    assert convert.model_for("p3at", 16) is P3AT_REAR
    assert convert.model_for("p3at", 8) is P3AT
    assert convert.model_for("p3at", 5) is None
    assert convert.model_for("turtlebot") is None
    # A model the scenario defines, once the bridge is given the scenario's models.
    root = Path(__file__).resolve().parents[2]
    defined = load_scenario(str(root / "deploy" / "turtlebot3.toml")).models
    assert convert.model_for("turtlebot3-burger", 8) is None
    burger = convert.model_for("turtlebot3-burger", 8, defined)
    assert burger is not None
    assert (burger.n_sonars, burger.max_v_m_s) == (8, 0.22)


def test_namespaces_and_frames() -> None:
    frames = convert.namespace_for("/lab/robot{id}", 4)
    assert frames.namespace == "/lab/robot4"
    assert (frames.odom, frames.base_link, frames.sonar(2)) == (
        "lab/robot4/odom",
        "lab/robot4/base_link",
        "lab/robot4/sonar2",
    )
    with pytest.raises(Ros2Error, match="must contain"):
        convert.namespace_for("/robot", 1)
    with pytest.raises(Ros2Error, match="namespace starts with"):
        convert.namespace_for("robot{id}", 1)
    with pytest.raises(Ros2Error, match="namespace starts with"):
        convert.namespace_for("/{id}", 1)  # a token may not start with a digit


def test_ros_time_splits_ns() -> None:
    assert convert.ros_time(1_700_000_000_123_456_789) == (1_700_000_000, 123_456_789)


def test_status_json_has_what_an_operator_needs() -> None:
    status = RobotStatus(
        robot_id=3, stamp_ns=1, model="p3dx", mode="centralized", phase="driving", link_up=True,
        motors_enabled=True, estopped=True, allow_teleop=True, has_goal=True, goal_x_m=1.0,
    )  # fmt: skip
    body = json.loads(convert.status_json(status))
    assert body["robot_id"] == 3
    assert body["estopped"] is True
    assert body["phase"] == "driving"
    assert body["goal_x_m"] == 1.0
    assert "latency_p50_ms" not in body


def test_markers_footprint_hand_point_and_goal() -> None:
    pose = _pose(math.pi / 2)
    goal = Goal(robot_id=2, x_m=4.0, y_m=1.0, tolerance_m=0.1)
    specs = {s.ns: s for s in convert.robot_markers(pose, P3DX, goal, hand_length_m=0.25)}
    assert specs["footprint"].kind == "cylinder"
    assert specs["footprint"].size_m[0] == pytest.approx(2 * P3DX.radius_m)
    # Eq. (3): h = r + L (cos theta, sin theta).
    assert (specs["hand"].x_m, specs["hand"].y_m) == pytest.approx((1.5, -1.75))
    assert (specs["goal"].x_m, specs["goal"].y_m) == (4.0, 1.0)
    assert all(s.marker_id == 2 for s in specs.values())
    assert len(convert.robot_markers(pose, P3DX, None, 0.1)) == 2
