"""The ``ros2:`` link's emulated ARCOS firmware (fleet.ros2.face) against the agent's own
ArcosClient, without ROS: the handshake, CONFIG limits, SIPs from odometry, ranges, motion,
and the firmware's stops (watchdog, stale odometry, CLOSE)."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fleet.agent.errors import AgentError
from fleet.agent.link import ArcosClient
from fleet.control.models import P3DX, model_from
from fleet.ros2.errors import Ros2Error
from fleet.ros2.face import (
    WATCHDOG_NS,
    ArcosFace,
    FacePipe,
    Odometry,
    scan_to_discs,
)
from fleet.schemas import arcos
from fleet.schemas.arcos import Command
from fleet.schemas.config import load_scenario
from testkit import wait_for

_S = 1_000_000_000
_DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
_TURTLEBOT = next(iter(load_scenario(str(_DEPLOY / "turtlebot3.toml")).models))


class _Robot:
    """A robot behind a FacePipe: odometry at 20 Hz from a thread until stopped, and every
    velocity the pipe asks for."""

    def __init__(self, model=P3DX, pose=(2.0, 1.0, 0.5)) -> None:
        self.twists: list[tuple[float, float]] = []
        self.pose = pose
        self.pipe = FacePipe(ArcosFace(model, "test"), "ros2:/test", self._twist, time.monotonic_ns)
        self._stop = threading.Event()
        self.publishing = threading.Event()
        self.publishing.set()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _twist(self, v: float, w: float) -> None:
        self.twists.append((v, w))

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.pipe.tick()  # as the link's executor thread does
            if self.publishing.is_set():
                x, y, th = self.pose
                self.pipe.odometry(Odometry(x, y, th, 0.3, -0.1, time.monotonic_ns()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture
def robot():
    r = _Robot()
    yield r
    r.close()


def _reading(client: ArcosClient, pred) -> bool:
    """Read a SIP (as the agent's link thread does: the pipe publishes at its SIPs), then
    ``pred()``."""
    client.read_sip(0.05)
    return bool(pred())


def _client(robot: _Robot, **kw) -> ArcosClient:
    return ArcosClient(lambda: robot.pipe, switch_baud=None, **kw)


def test_client_connects_and_reads_odometry_since_open(robot: _Robot) -> None:
    assert robot.pipe.wait_fresh(2.0)
    client = _client(robot)
    client.connect(timeout_s=5.0)
    try:
        assert client.model.name == "p3dx"
        assert client.limits_source == "config"  # CONFIG answered with the model's limits
        assert client.limits.max_v_m_s == pytest.approx(P3DX.max_v_m_s, abs=1e-3)
        sample = wait_for(lambda: client.read_sip(0.3), 5.0)
        # Odometry reads 0 where the robot was at OPEN, as a Pioneer's does.
        assert (sample.x_m, sample.y_m, sample.theta_rad) == pytest.approx((0, 0, 0), abs=2e-3)
        assert sample.v_m_s == pytest.approx(0.3, abs=0.01)
        assert sample.omega_rad_s == pytest.approx(-0.1, abs=0.01)
        robot.pose = (2.0 + math.cos(0.5), 1.0 + math.sin(0.5), 0.5)  # 1 m straight ahead
        moved = wait_for(
            lambda: (s := client.read_sip(0.3)) is not None and s.x_m > 0.99 and s, 5.0
        )
        assert moved.y_m == pytest.approx(0.0, abs=2e-3)
    finally:
        client.close()


def test_ranges_reach_the_client_and_motion_reaches_the_robot(robot: _Robot) -> None:
    client = _client(robot)
    client.connect(timeout_s=5.0)
    try:
        robot.pipe.ranges([(3, 1.25), (4, math.inf), (40, 1.0)])  # disc 40: not a P3-DX's
        wait_for(lambda: client.read_sip(0.3) and client.sonar_ranges_m()[3] < 2.0, 5.0)
        ranges = client.sonar_ranges_m()
        assert ranges[3] == pytest.approx(1.25, abs=2e-3)
        assert ranges[4] == pytest.approx(P3DX.sonar_max_m)  # nothing seen: the maximum
        client.send_velocity(0.4, 0.2)  # RVEL is in whole deg/s: 0.2 rad/s goes as 11 deg/s
        asked = (0.4, math.radians(11))
        assert wait_for(
            lambda: _reading(client, lambda: robot.twists[-1] == pytest.approx(asked)), 5.0
        )
        client.send_velocity(9.0, 0.0)  # over the model's top speed: capped as firmware does
        assert wait_for(lambda: robot.twists[-1][0] <= P3DX.max_v_m_s + 1e-9, 3.0)
        client.stop()
        assert wait_for(lambda: robot.twists[-1] == (0.0, 0.0), 3.0)
    finally:
        client.close()
    assert robot.twists[-1] == (0.0, 0.0)


def test_a_robot_that_stops_publishing_odometry_is_stopped_and_goes_silent(robot: _Robot) -> None:
    client = _client(robot, dead_after_s=1.0)
    client.connect(timeout_s=5.0)
    try:
        client.send_velocity(0.3, 0.0)
        assert wait_for(lambda: _reading(client, lambda: robot.twists[-1][0] > 0.2), 5.0)
        robot.publishing.clear()
        # Stale odometry: the robot is asked to stop, and no SIP comes (the link goes down).
        assert wait_for(lambda: robot.twists[-1] == (0.0, 0.0), 3.0)

        def read_on() -> None:
            for _ in range(100):  # bounded: 1 s of silence ends it after ~10
                client.read_sip(0.1)

        with pytest.raises(AgentError, match="no SIP from ros2:/test"):
            read_on()
        assert not client.alive
    finally:
        client.close()


def _opened(t_ns: int) -> ArcosFace:
    face = ArcosFace(P3DX, "test")
    face.set_odometry(Odometry(0.0, 0.0, 0.0, 0.0, 0.0, t_ns))
    for cmd in (arcos.SYNC0, arcos.SYNC1, arcos.SYNC2, Command.OPEN):
        face.feed(arcos.encode_command(cmd), t_ns)
    assert face.is_open
    assert b"p3dx" in face.take_output(t_ns)  # the SYNC echoes and the SYNC2 reply
    return face


def test_firmware_rules_on_a_clock_of_its_own() -> None:
    t = 1_000_000_000
    face = _opened(t)
    face.feed(arcos.encode_vel(0.5), t)
    # Speeding up follows the model's acceleration: 0.1 s later at most a * 0.1.
    assert face.twist(t) == (0.0, 0.0)
    v, _ = face.twist(t + 100_000_000)
    assert v == pytest.approx(min(0.5, P3DX.max_accel_m_s2 * 0.1))
    # Called every 0.1 s (the link does, and more often), it reaches 0.5 m/s; never faster, and
    # no acceleration is saved up by calls far apart (at most one SIP period per call).
    speeds = []
    for k in range(2, 51):
        now = t + k * 100_000_000
        face.set_odometry(Odometry(0.0, 0.0, 0.0, 0.5, 0.0, now))
        face.feed(arcos.encode_command(Command.PULSE), now)
        speeds.append(face.twist(now)[0])
    steps = np.diff([v, *speeds])
    assert (steps <= P3DX.max_accel_m_s2 * 0.1 + 1e-9).all()
    assert speeds[-1] == 0.5  # up to speed
    up = now
    # Slowing down is passed at once.
    face.feed(arcos.encode_vel(0.1), up)
    assert face.twist(up) == (pytest.approx(0.1), 0.0)
    # The firmware watchdog: no packet for 2 s stops the robot and drops the command: a packet
    # after it (a PULSE) does not bring the old command back.
    late = up + WATCHDOG_NS + 1
    face.set_odometry(Odometry(0.0, 0.0, 0.0, 0.1, 0.0, late))
    assert face.twist(late) == (0.0, 0.0)
    face.feed(arcos.encode_command(Command.PULSE), late)
    assert face.twist(late + _S) == (0.0, 0.0)
    # Garbage odometry is not taken (counted); SIM_STAT is no simulator's: ignored.
    face.set_odometry(Odometry(math.nan, 0.0, 0.0, 0.0, 0.0, late))
    face.set_odometry(Odometry(1e306, 0.0, 0.0, 1e306, 0.0, late))  # finite, not a robot's
    assert face.odometry_rejected == 2
    face.feed(arcos.encode_command(Command.SIM_STAT), late)
    assert face.ignored == 1
    face.feed(arcos.encode_command(Command.CLOSE), late)
    assert face.twist(late) == (0.0, 0.0)
    assert face.take_output(late + _S) == b""  # closed: no SIP


def test_no_acceleration_is_saved_up_by_calls_far_apart() -> None:
    t = 1_000_000_000
    face = _opened(t)
    face.feed(arcos.encode_vel(0.5), t)
    face.twist(t)
    later = t + _S  # a second without a call: still one SIP period's acceleration at most
    face.set_odometry(Odometry(0.0, 0.0, 0.0, 0.0, 0.0, later))
    face.feed(arcos.encode_command(Command.PULSE), later)
    assert face.twist(later)[0] == pytest.approx(P3DX.max_accel_m_s2 * 0.1)


def test_ranges_read_as_rep_117_says() -> None:
    t = 1_000_000_000
    face = _opened(t)
    face.set_range(0, math.inf)  # no echo: the maximum
    face.set_range(1, -math.inf)  # too close to measure: the minimum
    face.set_range(2, math.nan)  # no reading at all: not taken, counted
    face.set_range(3, 0.01)  # below the minimum: the minimum
    sip = arcos.decode_sip(face.take_output(t + 200_000_000)[3:-2], arcos.factors_for("p3dx"))
    readings = dict(sip.sonars)
    assert sorted(readings) == [0, 1, 3]
    assert readings[0] == arcos.range_m_to_raw(P3DX.sonar_max_m, arcos.factors_for("p3dx"))
    assert (
        readings[1]
        == readings[3]
        == arcos.range_m_to_raw(P3DX.sonar_min_m, arcos.factors_for("p3dx"))
    )
    assert face.undecodable == 1


def test_a_stopped_open_robot_still_gets_zero_twists_at_the_sip_rate(robot: _Robot) -> None:
    # A base with a cmd_vel timeout of its own stops if this process dies: it hears zeros.
    client = _client(robot)
    client.connect(timeout_s=5.0)
    try:
        assert wait_for(lambda: client.read_sip(0.3) and robot.twists.count((0.0, 0.0)) >= 5, 5.0)
    finally:
        client.close()


def test_a_defined_model_is_announced_with_its_limits() -> None:
    model = model_from(_TURTLEBOT)
    robot = _Robot(model=model)
    client = ArcosClient(lambda: robot.pipe, switch_baud=None, models=(_TURTLEBOT,))
    try:
        client.connect(timeout_s=5.0)
        assert client.model.name == "turtlebot3-burger"
        assert client.model.n_sonars == 8
        assert client.limits.max_v_m_s == pytest.approx(0.22, abs=1e-3)
        sample = wait_for(lambda: client.read_sip(0.3), 5.0)
        assert sample.v_m_s == pytest.approx(0.3, abs=0.01)  # reported as measured
        assert sample.omega_rad_s == pytest.approx(-0.1, abs=0.01)
    finally:
        client.close()
        robot.close()
    with pytest.raises(Ros2Error, match="closed"):
        robot.pipe.read(0.0)


def test_a_laser_scan_reduces_to_the_model_discs() -> None:
    model = model_from(_TURTLEBOT)  # 8 discs, 45 deg apart, beam 45 deg, at x = -0.032
    ranges = np.full(360, np.inf)
    ranges[0] = 1.0  # straight ahead, 1 m from the scanner (at the discs' place, x = -0.032)
    ranges[90] = 0.05  # below range_min: no echo
    got = scan_to_discs(model, 0.0, math.radians(1.0), ranges, 0.12, 3.5)
    assert got[0] == pytest.approx(1.0)
    assert np.isinf(got[1:]).all()
    # A scanner at the robot's centre, 32 mm ahead of the discs: 32 mm farther from them.
    centred = dataclasses.replace(model, scanner_xy_m=(0.0, 0.0))
    got = scan_to_discs(centred, 0.0, math.radians(1.0), ranges, 0.12, 3.5)
    assert got[0] == pytest.approx(1.032)
    # A scanner mounted turned round (yaw 180 deg): its beam 0 looks backwards, to disc 4.
    turned = dataclasses.replace(model, scanner_yaw_rad=math.pi)
    got = scan_to_discs(turned, 0.0, math.radians(1.0), ranges, 0.12, 3.5)
    assert got[4] == pytest.approx(1.0)
    assert np.isinf(np.delete(got, 4)).all()
    assert np.isinf(scan_to_discs(model, 0.0, 0.1, [], 0.1, 3.5)).all()
