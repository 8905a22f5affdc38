"""A ROS 2 robot node backed by the fleet's own world: "RosAria for ``fleet sim``", the robot
that a ``ros2:`` link drives in the tests.

``python ros_robot.py --port PORT --ns /robot2 [--scenario FILE] [--scan]`` is an ARCOS client of
one ``fleet sim`` robot port (of a model the scenario FILE defines, or a Pioneer) and a plain
rclpy node (a context of its own, no rclpy signal handlers):

- every SIP -> ``NS/odom`` (nav_msgs/Odometry, frame ``odom``, child ``base_link``: the SIP's
  odometry pose, and its v and omega as the twist), reliable depth 10 as a ROS base publishes it;
- the newest range of every disc -> ``NS/sonar/disc<i>`` (sensor_msgs/Range, +inf where the disc
  reads no echo), or with ``--scan`` one ``NS/scan`` (sensor_msgs/LaserScan from the model's
  scanner place, 360 beams from -pi, each ending on the nearest disc echo it meets inside that
  disc's cone, inf where none: :func:`scan_ranges`), best effort;
- ``NS/cmd_vel`` (geometry_msgs/Twist, reliable) -> the robot's velocity; a Twist with a
  non-finite field is dropped (logged once), and when no cmd_vel came for ``--cmd-timeout-s``
  (0.5 s) the robot is stopped, as a ROS base with a cmd_vel timeout does.

SIGTERM or SIGINT stops the robot and closes its ARCOS link; the exit code is then 143 or 130.
A link that fails or dies is one line on stderr and exit code 1.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import rclpy
import rclpy.node
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import LaserScan, Range

from fleet.agent.errors import AgentError
from fleet.agent.link import ArcosClient, RobotSample
from fleet.agent.transport import parse_link
from fleet.control.models import RobotModel
from fleet.schemas.config import load_scenario
from fleet.schemas.errors import SchemaError
from fleet.signals import StopEvent, stop_on_signals

SCAN_BEAMS = 360
CMD_TIMEOUT_S = 0.5
_NS = 1_000_000_000
_READ_S = 0.05  # a SIP read waits at most this (s) before the cmd_vel timeout is looked at
_SPIN_S = 0.05
_CONNECT_S = 20.0

log = logging.getLogger("ros_robot")


def echo_or_inf(range_m: float, model: RobotModel) -> float:
    """A disc's reading as ROS 2 reports it: the range (m) of an echo, +inf without one (ARCOS
    reports no echo as the model's maximum; REP 117)."""
    return range_m if 0.0 < range_m < model.sonar_max_m else math.inf


def beam_angles_rad(n_beams: int = SCAN_BEAMS) -> np.ndarray:
    """The scan's beam angles (rad): ``n_beams`` from -pi, evenly spread."""
    return -math.pi + np.arange(n_beams) * (math.tau / n_beams)


def scan_ranges(ranges_m: np.ndarray, model: RobotModel, n_beams: int = SCAN_BEAMS) -> list[float]:
    """The LaserScan ranges (m, from the model's ``scanner_xy_m``): every beam ends on the
    nearest disc echo it meets where that disc saw it, the arc at the disc's range around the
    disc within its cone (heading +- half the beam width); +inf where it meets none. So the
    ros2: link, which reads each disc back as the nearest beam end inside its cone, gets the
    discs' own ranges (where cones overlap, as a P3-DX's do, a neighbour's nearer echo)."""
    per_disc = np.array([echo_or_inf(float(r), model) for r in ranges_m[: model.n_sonars]])
    a = beam_angles_rad(n_beams)
    ux, uy = np.cos(a)[:, None], np.sin(a)[:, None]
    ox, oy = model.scanner_xy_m  # beams start at the scanner, discs are seen from there
    dx, dy = model.sonar_xy_m[None, :, 0] - ox, model.sonar_xy_m[None, :, 1] - oy
    # The beam t * u meets disc k's circle |t u - d| = r where t = u.d +- sqrt(root).
    ud = ux * dx + uy * dy
    root = ud**2 - (dx**2 + dy**2) + per_disc[None, :] ** 2
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(np.where(root >= 0.0, root, np.nan))  # NaN: the beam misses the circle
    half_cone_rad = 0.5 * model.sonar_beam_rad + 1e-9
    best = np.full(n_beams, np.inf)
    for t in (ud - sq, ud + sq):
        with np.errstate(invalid="ignore"):
            off = np.arctan2(t * uy - dy, t * ux - dx) - model.sonar_heading_rad[None, :]
            seen = (t > 0.0) & (np.abs(np.arctan2(np.sin(off), np.cos(off))) <= half_cone_rad)
        best = np.minimum(best, np.where(seen, t, np.inf).min(axis=1))
    return best.tolist()


def scan_limits_m(model: RobotModel) -> tuple[float, float]:
    """The scan's (range_min, range_max) (m): the model's sonar range, widened by the discs'
    distance from the scanner, so that every echo fits."""
    ox, oy = model.scanner_xy_m
    reach_m = float(np.hypot(model.sonar_xy_m[:, 0] - ox, model.sonar_xy_m[:, 1] - oy).max())
    return max(0.0, model.sonar_min_m - reach_m), model.sonar_max_m + reach_m


class CmdVelWatch:
    """``cmd_vel`` -> the robot's velocity; the robot stopped once ``timeout_s`` (s) pass without
    one. :meth:`on_twist` runs on the executor's thread, :meth:`check` on the reader's."""

    def __init__(self, client: ArcosClient, timeout_s: float) -> None:
        self._client = client
        self._timeout_ns = int(timeout_s * _NS)
        self._lock = threading.Lock()
        self._last_ns = 0
        self._driving = False
        self._garbage_logged = False
        self.timeouts = 0

    def on_twist(self, msg: Twist) -> None:
        v_m_s, omega_rad_s = float(msg.linear.x), float(msg.angular.z)
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            if not self._garbage_logged:
                self._garbage_logged = True
                log.warning(
                    "cmd_vel not finite (%r, %r): dropped (logged once)", v_m_s, omega_rad_s
                )
            return
        with self._lock:
            self._client.send_velocity(v_m_s, omega_rad_s)
            self._last_ns = time.monotonic_ns()
            self._driving = True

    def check(self, now_ns: int) -> None:
        with self._lock:
            if not self._driving or now_ns - self._last_ns <= self._timeout_ns:
                return
            self._driving = False
            self.timeouts += 1
            self._client.stop()
        log.info("cmd_vel timeout: stopped (%d)", self.timeouts)


class RosRobot:
    """The node's topics under namespace ``ns``: odometry and ranges (or a scan) out."""

    def __init__(self, node: rclpy.node.Node, model: RobotModel, ns: str, scan: bool) -> None:
        self._node = node
        self._model = model
        self._odom = node.create_publisher(Odometry, f"{ns}/odom", QoSProfile(depth=10))
        sensor = qos_profile_sensor_data
        self._scan = node.create_publisher(LaserScan, f"{ns}/scan", sensor) if scan else None
        self._ranges = (
            []
            if scan
            else [
                node.create_publisher(Range, f"{ns}/sonar/disc{k}", sensor)
                for k in range(model.n_sonars)
            ]
        )

    def publish(self, sample: RobotSample, ranges_m: np.ndarray) -> None:
        stamp = self._node.get_clock().now().to_msg()
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, "odom", "base_link"
        odom.pose.pose.position.x, odom.pose.pose.position.y = sample.x_m, sample.y_m
        odom.pose.pose.orientation.z = math.sin(sample.theta_rad / 2.0)
        odom.pose.pose.orientation.w = math.cos(sample.theta_rad / 2.0)
        odom.twist.twist.linear.x, odom.twist.twist.angular.z = sample.v_m_s, sample.omega_rad_s
        self._odom.publish(odom)
        if self._scan is not None:
            self._publish_scan(self._scan, stamp, ranges_m)
        m = self._model
        for k, pub in enumerate(self._ranges):
            msg = Range(
                radiation_type=Range.ULTRASOUND,
                field_of_view=m.sonar_beam_rad,
                min_range=m.sonar_min_m,
                max_range=m.sonar_max_m,
                range=echo_or_inf(float(ranges_m[k]), m),
            )
            msg.header.stamp, msg.header.frame_id = stamp, f"sonar{k}"
            pub.publish(msg)

    def _publish_scan(self, pub: Publisher, stamp: Time, ranges_m: np.ndarray) -> None:
        msg = LaserScan()
        msg.header.stamp, msg.header.frame_id = stamp, "base_link"
        msg.angle_increment = math.tau / SCAN_BEAMS
        msg.angle_min = -math.pi
        msg.angle_max = -math.pi + (SCAN_BEAMS - 1) * msg.angle_increment
        msg.range_min, msg.range_max = scan_limits_m(self._model)
        msg.ranges = scan_ranges(ranges_m, self._model)
        pub.publish(msg)


def _spin(executor: SingleThreadedExecutor, stop: threading.Event) -> None:
    while not stop.is_set():
        executor.spin_once(timeout_sec=_SPIN_S)


def _drive(client: ArcosClient, args: argparse.Namespace, stop: StopEvent) -> None:
    """The node's life on a connected robot, until ``stop``; the robot stopped at the end."""
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    spinning = threading.Event()
    try:
        node = rclpy.node.Node(f"ros_robot_{args.ns.strip('/').replace('/', '_')}", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        robot = RosRobot(node, client.model, args.ns, args.scan)
        watch = CmdVelWatch(client, args.cmd_timeout_s)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(Twist, f"{args.ns}/cmd_vel", watch.on_twist, reliable)
        spinner = threading.Thread(target=_spin, args=(executor, spinning), daemon=True)
        spinner.start()
        log.info("up: %s on port %d as %s", client.model_name, args.port, args.ns)
        try:
            while not stop.is_set():
                sample = client.read_sip(_READ_S)
                now_ns = time.monotonic_ns()
                client.keepalive(now_ns)
                watch.check(now_ns)
                if sample is not None:
                    robot.publish(sample, client.sonar_ranges_m())
        finally:
            spinning.set()
            spinner.join(timeout=5.0)
            with contextlib.suppress(AgentError):  # a dead link has nothing left to stop
                client.stop()
            executor.shutdown()
            node.destroy_node()
    finally:
        context.try_shutdown()


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros_robot.py", description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, required=True, help="the fleet sim robot's TCP port")
    p.add_argument("--ns", required=True, help="ROS 2 namespace of the topics, e.g. /robot2")
    p.add_argument("--scenario", type=Path, help="scenario whose [[models]] the robot may be")
    p.add_argument("--scan", action="store_true", help="a LaserScan instead of one Range a disc")
    p.add_argument(
        "--cmd-timeout-s", type=float, default=CMD_TIMEOUT_S, help="stop after this without cmd_vel"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    with stop_on_signals() as stop:
        args = _parser().parse_args(argv)
        logging.basicConfig(level=logging.INFO, format="ros_robot: %(message)s", stream=sys.stderr)
        models = load_scenario(args.scenario).models if args.scenario else ()
        client = ArcosClient(parse_link(f"tcp:127.0.0.1:{args.port}").open, models=models)
        try:
            client.connect(timeout_s=_CONNECT_S, abort=stop)
            _drive(client, args, stop)
        except (AgentError, SchemaError) as exc:
            if stop.is_set():
                return stop.exit_code()
            log.error("%s", exc)  # one line, no traceback
            return 1
        finally:
            client.close()
        return stop.exit_code()


if __name__ == "__main__":
    sys.exit(main())
