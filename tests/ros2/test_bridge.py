"""``fleet ros2`` against real processes and a third-party rclpy node, DDS kept on loopback.

Each test runs ``harness.py`` (the fleet's processes, the bridge, the ROS 2 client and a plain
Zenoh session) inside a network namespace that has only loopback, with discovery range
LOCALHOST, a fixed ROS_DOMAIN_ID and a loopback-only Fast DDS profile, and asserts on the JSON
it prints. One fleet run serves several checks.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from roskit import in_namespace, run_harness

pytestmark = [pytest.mark.slow, in_namespace]


def test_case3_odometry_sonar_and_estop_reach_ros2(tmp_path: Path) -> None:
    result = run_harness(tmp_path, 61, "stream")
    assert result["started"], result
    for rid, robot in result["robots"].items():
        # Every robot's Odometry and sonar at >= 9 Hz of the robots' clock (the agents publish
        # one of each per 100 ms SIP).
        assert robot["odom_hz"] >= 9.0, (rid, robot)
        assert robot["sonar_hz"] >= 9.0, (rid, robot)
        # Every odometry message is one of the fleet's own poses, field for field.
        assert robot["matched"] == robot["odom"], (rid, robot)
        assert robot["worst"] < 1e-9
        assert (robot["frame"], robot["child"]) == (f"robot{rid}/odom", f"robot{rid}/base_link")
        assert robot["sonar_frame"] == f"robot{rid}/base_link"
        assert robot["sonar_points"] > 0  # case3 has walls and robots within 5 m
    extras = result["extras"]
    frame, gx, gy = extras["goal"]  # the consensus goal, latched, in the world frame
    assert frame == "map"
    assert [gx, gy] == pytest.approx(extras["status_goal"])
    assert {"robot_id", "phase", "estopped", "allow_teleop", "reached"} <= set(
        extras["status_keys"]
    )
    assert extras["range"] == ["robot1/sonar3", pytest.approx(0.1), pytest.approx(5.0)]
    # Every robot's footprint, hand point and goal, in the world frame.
    assert extras["markers"] == [[ns, r] for ns in ("footprint", "goal", "hand") for r in (1, 2, 3)]
    assert extras["marker_frames"] == ["map"]
    estop = result["estop"]
    assert estop["engaged"], estop  # /fleet/estop True from ROS 2: every agent e-stopped
    assert estop["stopped"], estop  # and every robot still in the simulator's truth
    assert estop["latched"] == [True]  # a late subscriber gets the latch (transient local)
    assert estop["released"], estop  # False from ROS 2 releases it (operator certificate)
    assert result["bridge_exit"] == 143  # SIGTERM: stopped quietly


def test_twist_from_ros2_drives_only_an_agent_that_allows_teleop(tmp_path: Path) -> None:
    result = run_harness(tmp_path, 62, "teleop")
    allow, deny = result["allow"], result["deny"]
    assert allow["moved_m"] > 0.5, result  # 0.3 m/s for 2 s at time scale 5
    assert allow["teleop_accepted"] > 0
    assert deny["moved_m"] < 1e-3, result
    assert deny["teleop_accepted"] == 0
    assert deny["teleop_rejected"] > 0
    assert result["garbage_logged"], result  # a NaN cmd_vel is dropped (logged once)
    assert result["bridge_exit"] == 130  # SIGINT: rclpy installed no handler of its own


def test_release_from_a_non_operator_bridge_is_refused(tmp_path: Path) -> None:
    result = run_harness(tmp_path, 63, "secure")  # and 64 for the non-operator bridge
    assert result["up"], result
    assert result["engaged"], result  # True from the operator bridge's ROS 2 side
    # False through a bridge with the simulator's certificate: the router refuses the release,
    # the bridge logs it as denied and every robot stays e-stopped.
    assert result["denied_logged"], result
    assert result["still_estopped"], result
    assert result["released"], result  # False through the operator's bridge releases it
    assert result["bridge_exits"] == {"operator": 143, "sim": 143}
