"""The ``ros2:`` robot link: a ROS 2 differential-drive robot as an agent's ARCOS robot.

``link = "ros2:/robot2"`` in a fleet config's ``[[robots]]`` entry makes that robot's agent open
a :class:`Ros2Transport` instead of a TCP or serial one. The transport is a byte pipe like those
(:class:`fleet.agent.transport.Transport`), with the robot's firmware emulated behind it
(:class:`fleet.ros2.face.ArcosFace`), so the agent's :class:`~fleet.agent.link.ArcosClient` and
every safety rule (clamps, command timeout, e-stop latch, stale input, link down) run unchanged.

Topics, for namespace ``NS`` (QoS in brackets):

- subscribed ``NS/odom`` (nav_msgs/Odometry [best effort, depth 5: matches a reliable or a
  best-effort publisher]): pose in the robot's odom frame, twist ``linear.x``/``angular.z``;
- subscribed ``NS/sonar/disc<i>`` (sensor_msgs/Range, one per disc i of the model [best
  effort]) and ``NS/scan`` (sensor_msgs/LaserScan [best effort], from the robot's centre,
  reduced to the model's discs by :func:`fleet.ros2.face.scan_to_discs`);
- published ``NS/cmd_vel`` (geometry_msgs/Twist [reliable, depth 10]) at every SIP (10 Hz)
  while the link is open, zeros included, and at once when a command changes it or a stop
  for silence slows it. The robot should have a cmd_vel timeout of its own (under 1 s): if
  this process dies, nothing else stops it.

The robot's model (footprint, limits, discs) is the scenario's (``[[models]]`` for a robot that
is not a Pioneer); opening waits up to ``first_odometry_s`` for the robot's odometry and fails
with a one-line error naming the topic, so the agent retries as for a robot that is off.

rclpy runs in its own context (no signal handlers: the agent's stop handling stays) on one
executor thread; ``ROS_DOMAIN_ID`` and the discovery settings come from the environment.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import rclpy
import rclpy.executors
import rclpy.node
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry as OdometryMsg
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import LaserScan, Range

from fleet.control.models import RobotModel
from fleet.ros2.errors import Ros2Error
from fleet.ros2.face import ArcosFace, FacePipe, Odometry, scan_to_discs

__all__ = ["Ros2Transport"]

log = logging.getLogger("fleet.ros2.link")

_SPIN_S = 0.05


def _sensor_qos() -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT
    )


def _command_qos() -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE
    )


def _yaw(msg: OdometryMsg) -> float:
    q = msg.pose.pose.orientation
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class Ros2Transport:
    """A ROS 2 robot's topics behind an emulated ARCOS firmware (see the module docstring)."""

    def __init__(
        self,
        namespace: str,
        model: RobotModel,
        *,
        first_odometry_s: float = 3.0,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        """Start the node and wait for the robot's first odometry.

        Raises:
            Ros2Error: rclpy cannot start, or no odometry on ``NS/odom`` within
                ``first_odometry_s`` (s).
        """
        self._ns = namespace.rstrip("/")
        self._clock = clock
        self._context = Context()
        try:
            rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
            node_name = "fleet_link" + self._ns.replace("/", "_")
            self._node = rclpy.node.Node(node_name, context=self._context)
        except (RuntimeError, ValueError) as exc:  # RCLError is a RuntimeError
            self._context.try_shutdown()
            raise Ros2Error(f"ros2:{self._ns}: cannot start a ROS 2 node: {exc}") from None
        self._cmd_pub = self._node.create_publisher(Twist, f"{self._ns}/cmd_vel", _command_qos())
        face = ArcosFace(model, robot_name=f"ros2{self._ns}")
        self._pipe = FacePipe(face, f"ros2:{self._ns}", self._publish_twist, clock)
        self._subscribe(model)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._closed = threading.Event()
        self._close_lock = threading.Lock()
        self._rejection_logged = False
        self._spinner = threading.Thread(target=self._spin, name="ros2-link", daemon=True)
        self._spinner.start()
        if not self._pipe.wait_fresh(first_odometry_s):
            self.close()
            rejected = self._pipe.face.odometry_rejected
            what = f"{rejected} messages, none a robot's odometry" if rejected else "none"
            raise Ros2Error(
                f"ros2:{self._ns}: no odometry on {self._ns}/odom within "
                f"{first_odometry_s:g} s ({what})"
            )

    @property
    def name(self) -> str:
        """``ros2:NAMESPACE``."""
        return self._pipe.name

    def _subscribe(self, model: RobotModel) -> None:
        node, qos = self._node, _sensor_qos()
        node.create_subscription(OdometryMsg, f"{self._ns}/odom", self._on_odometry, qos)
        node.create_subscription(LaserScan, f"{self._ns}/scan", self._on_scan, qos)
        for disc in range(model.n_sonars):
            node.create_subscription(
                Range, f"{self._ns}/sonar/disc{disc}", self._on_range(disc), qos
            )

    def _spin(self) -> None:
        try:
            while not self._closed.is_set():
                self._executor.spin_once(timeout_sec=_SPIN_S)
                self._pipe.tick()
        except rclpy.executors.ExternalShutdownException:
            log.debug("%s: the ROS 2 context shut down", self.name)
        except Exception:  # a dead executor must not leave a robot driven blind
            log.exception("%s: the ROS 2 executor failed; the link closes", self.name)
        finally:
            self._pipe.close()  # the client's next read or write fails: link down

    # --- ROS 2 callbacks (executor thread) ------------------------------------------------

    def _on_odometry(self, msg: OdometryMsg) -> None:
        t = msg.twist.twist
        p = msg.pose.pose.position
        odom = Odometry(p.x, p.y, _yaw(msg), t.linear.x, t.angular.z, self._clock())
        self._pipe.odometry(odom)
        if self._pipe.face.odometry_rejected == 1 and not self._rejection_logged:
            self._rejection_logged = True
            log.warning("%s: odometry that is no robot's dropped (counted): %s", self.name, odom)

    def _on_range(self, disc: int) -> Callable[[Range], None]:
        def on_range(msg: Range) -> None:
            beyond = msg.max_range > 0.0 and msg.range > msg.max_range  # REP 117: no echo
            self._pipe.ranges([(disc, math.inf if beyond else msg.range)])

        return on_range

    def _on_scan(self, msg: LaserScan) -> None:
        ranges = scan_to_discs(
            self._pipe.face.model,
            msg.angle_min,
            msg.angle_increment,
            msg.ranges,
            msg.range_min,
            msg.range_max,
        )
        self._pipe.ranges(enumerate(ranges.tolist()))

    def _publish_twist(self, v_m_s: float, omega_rad_s: float) -> None:
        msg = Twist()
        msg.linear.x, msg.angular.z = v_m_s, omega_rad_s
        try:
            self._cmd_pub.publish(msg)
        except RuntimeError as exc:  # the context is shutting down
            log.warning("%s: cmd_vel not published: %s", self.name, exc)

    # --- the client's side (ArcosClient's threads) ---------------------------------------

    def write(self, data: bytes) -> None:
        """Packets from the client: acted on at once (a motion command is published now)."""
        self._pipe.write(data)

    def read(self, timeout_s: float) -> bytes:
        """Replies and SIPs within ``timeout_s`` (s), ``b""`` on timeout."""
        return self._pipe.read(timeout_s)

    def read_available(self) -> bytes:
        """What is there now, without waiting."""
        return self._pipe.read_available()

    def close(self) -> None:
        """Stop the robot (one zero Twist if it was asked to move), then the node; idempotent,
        never raises."""
        with self._close_lock:
            if self._closed.is_set():
                return
            self._closed.set()
        self._pipe.close()
        self._spinner.join(timeout=1.0)
        self._executor.shutdown()
        try:
            self._node.destroy_node()
        except RuntimeError as exc:
            log.debug("%s: destroying the node: %s", self.name, exc)
        self._context.try_shutdown()
