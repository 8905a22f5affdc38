"""The rclpy side of ``fleet ros2``: one node that mirrors the fleet's Zenoh keys as ROS 2 topics.

Per robot (namespace ``/robot<k>`` by default): ``RosAria/pose`` (nav_msgs/Odometry),
``RosAria/sonar`` (sensor_msgs/PointCloud2) and, with ``sonar_ranges``,
``RosAria/sonar/disc<i>`` (sensor_msgs/Range), ``goal`` (geometry_msgs/PointStamped) and
``status`` (std_msgs/String, JSON); fleet-wide ``/fleet/estop`` (std_msgs/Bool) and
``/fleet/markers`` (visualization_msgs/MarkerArray). Subscribed: ``RosAria/cmd_vel`` per robot
(teleop, as ``fleet drive`` sends it) and ``/fleet/estop`` (engage / release).

Threads: pose, sonar, goal and status samples are published from Zenoh's callback threads as
they arrive (rclpy publishers may be used from any thread), so the bridge adds no queueing; the
ROS subscriptions and the markers timer run in the caller's executor; e-stop puts and their
confirmation (up to ``release_confirm_s``) run on one worker thread, in order, so that neither
blocks the executor.

Stamps: a header's stamp is this host's wall clock when the fleet's sample arrived. The fleet's
own stamps are the agent's monotonic clock, meaningless on another host; the sample's age on the
bus (well under a millisecond on a LAN, ``fleet bench ros2``) is not subtracted.
"""

from __future__ import annotations

import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import rclpy
import rclpy.node
import rclpy.publisher
import zenoh
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import MessageInfo
from sensor_msgs.msg import PointCloud2, PointField, Range
from std_msgs.msg import Bool, String
from visualization_msgs.msg import Marker, MarkerArray

from fleet.bus.session import DropCounter, SessionSettings, open_session, subscribe_typed
from fleet.control.models import RobotModel
from fleet.ros2 import convert
from fleet.ros2.convert import WORLD_FRAME, RobotFrames
from fleet.schemas import keys
from fleet.schemas.config import ModelSpec
from fleet.schemas.messages import Goal, Pose, RobotStatus, SonarScan
from fleet.tools.estop import estop_confirmed, put_estop
from fleet.tools.ops import teleop_command, teleop_publisher, teleop_sender

__all__ = ["ESTOP_TOPIC", "MARKERS_TOPIC", "Bridge", "BridgeOptions", "qos_profiles", "serve"]

log = logging.getLogger("fleet.ros2")

ESTOP_TOPIC = "/fleet/estop"
# Every bridge's node name starts so (``fleet_ros2_<pid>``): its /fleet/estop is a report.
BRIDGE_NODE_PREFIX = "fleet_ros2_"
MARKERS_TOPIC = "/fleet/markers"
_NS = 1_000_000_000
# A status older than this (s; agents publish at 2 Hz) no longer counts for /fleet/estop.
_STATUS_FRESH_S = 2.0
# E-stop requests waiting for the worker; more than this and the newest is dropped (logged).
_ESTOP_QUEUE = 16
# The executor's wait per turn (s): how soon a stop is seen.
_SPIN_S = 0.1


@dataclass(frozen=True)
class _Qos:
    """The bridge's QoS profiles (:func:`qos_profiles`)."""

    sensor: QoSProfile
    latched: QoSProfile
    command: QoSProfile
    teleop: QoSProfile


def qos_profiles() -> _Qos:
    """Sensor data: best effort, keep last 1. Latched state (``/fleet/estop``, goals): reliable,
    transient local, depth 1, so a late subscriber gets the current value. E-stop requests
    taken in (``/fleet/estop``): reliable, volatile, depth 10, which matches any publisher's
    durability and never acts on a value latched before the bridge started. Teleop taken in
    (``cmd_vel``): best effort, keep last 1, which matches reliable and best-effort publishers
    alike and never forwards a backlog of old commands as fresh ones."""
    best_effort, reliable = ReliabilityPolicy.BEST_EFFORT, ReliabilityPolicy.RELIABLE
    volatile, latched = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL
    return _Qos(
        sensor=_keep_last(1, best_effort, volatile),
        latched=_keep_last(1, reliable, latched),
        command=_keep_last(10, reliable, volatile),
        teleop=_keep_last(1, best_effort, volatile),
    )


def _keep_last(
    depth: int, reliability: ReliabilityPolicy, durability: DurabilityPolicy
) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability
    )


@dataclass(frozen=True)
class BridgeOptions:
    """What the bridge mirrors: ``fleet``'s robots ``robot_ids`` in namespaces ``namespace``
    (``{id}`` replaced); ``sonar_ranges`` adds a Range per disc; ``hand_length_m`` (m) places
    the hand-point markers (the scenario's L); teleop commands are valid ``teleop_valid_s`` (s);
    a release not confirmed within ``release_confirm_s`` (s) is logged as denied; markers go
    out at ``markers_hz``; ``models``: the scenario's own robot models (``[[models]]``)."""

    fleet: str
    robot_ids: tuple[int, ...]
    namespace: str = "/robot{id}"
    sonar_ranges: bool = False
    hand_length_m: float = 0.1
    teleop_valid_s: float = 0.5
    release_confirm_s: float = 2.0
    markers_hz: float = 5.0
    models: tuple[ModelSpec, ...] = ()


def _stamp(wall_ns: int) -> Time:
    sec, nanosec = convert.ros_time(wall_ns)
    return Time(sec=sec, nanosec=nanosec)


class _Robot:
    """One robot's ROS 2 publishers, its teleop publisher on Zenoh, and what markers need."""

    def __init__(
        self, node: rclpy.node.Node, session: zenoh.Session, fleet: str, frames: RobotFrames
    ) -> None:
        qos = qos_profiles()
        ns = frames.namespace
        self.frames = frames
        self.pose_pub = node.create_publisher(Odometry, f"{ns}/RosAria/pose", qos.sensor)
        self.sonar_pub = node.create_publisher(PointCloud2, f"{ns}/RosAria/sonar", qos.sensor)
        self.range_pubs: dict[int, rclpy.publisher.Publisher] = {}
        self._range_lock = threading.Lock()
        self.goal_pub = node.create_publisher(PointStamped, f"{ns}/goal", qos.latched)
        self.status_pub = node.create_publisher(String, f"{ns}/status", qos.command)
        self.teleop = teleop_publisher(session, fleet, frames.robot_id)
        self.teleop_seq = 0
        self.pose: Pose | None = None
        self.goal: Goal | None = None
        self.model: RobotModel | None = None
        self.status: tuple[RobotStatus, int] | None = None

    def range_pub(self, node: rclpy.node.Node, disc: int) -> rclpy.publisher.Publisher:
        """Disc ``disc``'s Range publisher, made at its first reading (a model's disc count is
        known from its first scan)."""
        with self._range_lock:  # Zenoh may call back on more than one thread
            pub = self.range_pubs.get(disc)
            if pub is None:
                topic = f"{self.frames.namespace}/RosAria/sonar/disc{disc}"
                pub = node.create_publisher(Range, topic, qos_profiles().sensor)
                self.range_pubs[disc] = pub
        return pub


class Bridge:
    """The fleet on ROS 2, on an rclpy ``node`` and an open Zenoh ``session``.

    The caller spins the node (its subscriptions and timer) and calls :meth:`close` at the end.
    """

    def __init__(
        self, node: rclpy.node.Node, session: zenoh.Session, options: BridgeOptions
    ) -> None:
        self._node = node
        self._session = session
        self._options = options
        self._lock = threading.Lock()
        self._robots = {
            rid: _Robot(node, session, options.fleet, convert.namespace_for(options.namespace, rid))
            for rid in options.robot_ids
        }
        self._sender = teleop_sender("ros2")
        self._drops = DropCounter()
        self._bad_twist_logged: set[int] = set()
        qos = qos_profiles()
        self._estop_pub = node.create_publisher(Bool, ESTOP_TOPIC, qos.latched)
        self._estop_state: bool | None = None
        # GIDs of every fleet bridge's /fleet/estop publisher: their reports of the latch are
        # no requests (one bridge's "not engaged" must not release what another engaged).
        self._bridge_gids: set[bytes] = set()
        # Serialises an engage's put with a release's check-and-put: a release queued before
        # an engage is never put after it.
        self._order = threading.Lock()
        self._requests = 0  # e-stop requests heard (the executor thread only, under _order)
        self._engaged_at = 0  # the request number of the newest engage
        self._markers_pub = node.create_publisher(MarkerArray, MARKERS_TOPIC, qos.latched)
        for rid, robot in self._robots.items():
            node.create_subscription(
                Twist, f"{robot.frames.namespace}/RosAria/cmd_vel", self._on_twist(rid), qos.teleop
            )
        node.create_subscription(Bool, ESTOP_TOPIC, self._on_estop_msg, qos.command)
        node.create_timer(1.0 / options.markers_hz, self._publish_markers)
        self._estop_requests: queue.Queue[tuple[bool, int] | None] = queue.Queue(
            maxsize=_ESTOP_QUEUE
        )
        self._worker = threading.Thread(target=self._estop_worker, name="ros2-estop", daemon=True)
        self._worker.start()
        self._subs = self._subscribe_fleet()

    def _subscribe_fleet(self) -> list[zenoh.Subscriber]:
        f, d = self._options.fleet, self._drops
        return [
            subscribe_typed(self._session, keys.all_robots(f, "pose"), Pose, self._on_pose, d),
            subscribe_typed(
                self._session, keys.all_robots(f, "sonar"), SonarScan, self._on_sonar, d
            ),
            subscribe_typed(
                self._session, keys.all_robots(f, "goal"), Goal, self._on_goal, d, skip_repeats=True
            ),
            subscribe_typed(
                self._session, keys.all_robots(f, "status"), RobotStatus, self._on_status, d
            ),
        ]

    def _is_bridge(self, gid: bytes) -> bool:
        """Whether ``gid`` is a fleet bridge's /fleet/estop publisher (this one's or another's);
        the graph is asked again for a GID not seen yet."""
        if gid in self._bridge_gids:
            return True
        for info in self._node.get_publishers_info_by_topic(ESTOP_TOPIC):
            if info.node_name.startswith(BRIDGE_NODE_PREFIX):
                self._bridge_gids.add(bytes(info.endpoint_gid)[:16])
        return gid in self._bridge_gids

    # --- fleet -> ROS 2 (Zenoh callback threads) ---------------------------------------------

    def _on_pose(self, pose: Pose, _key: str) -> None:
        robot = self._robots.get(pose.robot_id)
        if robot is None:
            return
        wall_ns = time.time_ns()
        o = convert.odometry(pose)
        msg = Odometry()
        msg.header.stamp = _stamp(wall_ns)
        msg.header.frame_id = robot.frames.odom
        msg.child_frame_id = robot.frames.base_link
        msg.pose.pose.position.x, msg.pose.pose.position.y = o.x_m, o.y_m
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = o.qz, o.qw
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = o.v_m_s, o.omega_rad_s
        robot.pose_pub.publish(msg)
        with self._lock:
            robot.pose = pose

    def _on_sonar(self, scan: SonarScan, _key: str) -> None:
        robot = self._robots.get(scan.robot_id)
        model = convert.model_for(scan.model, len(scan.ranges_m), self._options.models)
        if robot is None or model is None:
            return
        stamp = _stamp(time.time_ns())
        points = convert.sonar_points(scan, model)
        cloud = PointCloud2()
        cloud.header.stamp = stamp
        cloud.header.frame_id = robot.frames.base_link
        cloud.height, cloud.width = 1, len(points)
        cloud.fields = [
            PointField(name=axis, offset=4 * i, datatype=PointField.FLOAT32, count=1)
            for i, axis in enumerate("xyz")
        ]
        cloud.is_bigendian, cloud.is_dense = False, True
        cloud.point_step, cloud.row_step = 12, 12 * len(points)
        cloud.data = convert.pack_points(points)
        robot.sonar_pub.publish(cloud)
        with self._lock:
            robot.model = model
        if self._options.sonar_ranges:
            for reading in convert.disc_ranges(scan, model):
                msg = Range(
                    radiation_type=Range.ULTRASOUND,
                    field_of_view=reading.field_of_view_rad,
                    min_range=reading.min_range_m,
                    max_range=reading.max_range_m,
                    range=reading.range_m,
                )
                msg.header.stamp = stamp
                msg.header.frame_id = robot.frames.sonar(reading.disc)
                robot.range_pub(self._node, reading.disc).publish(msg)

    def _on_goal(self, goal: Goal, _key: str) -> None:
        robot = self._robots.get(goal.robot_id)
        if robot is None:
            return
        msg = PointStamped()
        msg.header.stamp = _stamp(time.time_ns())
        msg.header.frame_id = WORLD_FRAME
        msg.point.x, msg.point.y = goal.x_m, goal.y_m
        robot.goal_pub.publish(msg)
        with self._lock:
            robot.goal = goal

    def _on_status(self, status: RobotStatus, _key: str) -> None:
        robot = self._robots.get(status.robot_id)
        if robot is None:
            return
        robot.status_pub.publish(String(data=convert.status_json(status)))
        now_ns = time.monotonic_ns()
        with self._lock:
            robot.status = (status, now_ns)
            if robot.model is None:
                robot.model = convert.model_for(status.model, defined=self._options.models)
            fresh = [
                st.estopped
                for st, at_ns in (r.status for r in self._robots.values() if r.status)
                if now_ns - at_ns <= _STATUS_FRESH_S * _NS
            ]
            engaged = any(fresh)
            changed = engaged != self._estop_state
            self._estop_state = engaged
        if changed:
            self._estop_pub.publish(Bool(data=engaged))

    def _publish_markers(self) -> None:
        with self._lock:
            specs = [
                spec
                for r in self._robots.values()
                if r.pose is not None and r.model is not None
                for spec in convert.robot_markers(
                    r.pose, r.model, r.goal, self._options.hand_length_m
                )
            ]
        if not specs:
            return
        stamp = _stamp(time.time_ns())
        out = MarkerArray()
        out.markers = [_marker(spec, stamp) for spec in specs]
        self._markers_pub.publish(out)

    # --- ROS 2 -> fleet (executor thread, e-stop worker) ---------------------------------------

    def _on_twist(self, robot_id: int) -> Callable[[Twist], None]:
        robot = self._robots[robot_id]

        def forward(msg: Twist) -> None:
            v, w = float(msg.linear.x), float(msg.angular.z)
            if not (math.isfinite(v) and math.isfinite(w)):  # a robot never moves on garbage
                if robot_id not in self._bad_twist_logged:  # once a robot: a flood stays quiet
                    self._bad_twist_logged.add(robot_id)
                    log.warning("robot %d: cmd_vel not finite (%r, %r), dropped", robot_id, v, w)
                return
            robot.teleop_seq += 1
            robot.teleop.put(
                teleop_command(
                    robot_id,
                    v,
                    w,
                    robot.teleop_seq,
                    sender=self._sender,
                    valid_s=self._options.teleop_valid_s,
                )
            )

        return forward

    def _on_estop_msg(self, msg: Bool, info: MessageInfo) -> None:
        """A ROS 2 node's request: an engage is put at once (never behind a release); a release
        is queued for the worker, which puts it only if no engage came after it."""
        gid = info["publisher_gid"]
        if gid is None or self._is_bridge(bytes(gid["data"])[:16]):
            return  # a bridge's report of the fleet's latch (or no sender): not a request
        engaged = bool(msg.data)
        with self._order:
            self._requests += 1
            number = self._requests
            if engaged:
                self._engaged_at = number
                put_estop(self._session, self._options.fleet, True, "ros2")
        try:
            self._estop_requests.put_nowait((engaged, number))
        except queue.Full:
            what = "engage (put, not confirmed)" if engaged else "release"
            log.warning("e-stop requests pile up: %s dropped", what)

    def _estop_worker(self) -> None:
        """Confirms engages and puts releases, in order; an error is logged, never fatal (every
        later request still needs it)."""
        while (request := self._estop_requests.get()) is not None:
            try:
                self._estop_request(*request)
            except Exception:  # the worker must outlive any one request's failure
                log.exception("e-stop request from ROS 2 failed")

    def _estop_request(self, engaged: bool, number: int) -> None:
        fleet = self._options.fleet
        if not engaged:
            with self._order:
                if self._engaged_at > number:
                    log.warning("e-stop release from ROS 2 not sent: an engage came after it")
                    return
                put_estop(self._session, fleet, False, "ros2")
        confirm_s = 1.0 if engaged else self._options.release_confirm_s
        result = estop_confirmed(
            self._session, fleet, engaged, reason="ros2", confirm_s=confirm_s, put=engaged
        )
        if not engaged and (result.missing or not result.alive):
            who = (
                f"robots {list(result.missing)} did not confirm"
                if result.missing
                else "no live robot confirmed"
            )
            log.warning(
                "e-stop release NOT CONFIRMED: %s within %g s (does this bridge's certificate "
                "carry the operator's rights?)",
                who,
                confirm_s,
            )
        elif result.missing:
            log.warning("e-stop engage: robots %s did not confirm", list(result.missing))
        else:
            what = "ENGAGED" if engaged else "released"
            log.info("e-stop %s from ROS 2: robots %s", what, list(result.confirmed))

    def close(self) -> None:
        """Stop listening to the fleet, stop every robot this bridge drove by teleop (a zero
        command, as ``fleet drive`` ends), and end the e-stop worker (after its current
        request)."""
        for sub in self._subs:
            sub.undeclare()
        for rid, robot in self._robots.items():
            if robot.teleop_seq:
                robot.teleop_seq += 1
                robot.teleop.put(
                    teleop_command(
                        rid,
                        0.0,
                        0.0,
                        robot.teleop_seq,
                        sender=self._sender,
                        valid_s=self._options.teleop_valid_s,
                    )
                )
            robot.teleop.undeclare()
        self._estop_requests.put(None)
        self._worker.join(timeout=2.0 * self._options.release_confirm_s + 2.0)


def _marker(spec: convert.MarkerSpec, stamp: Time) -> Marker:
    m = Marker()
    m.header.stamp = stamp
    m.header.frame_id = WORLD_FRAME
    m.ns, m.id = spec.ns, spec.marker_id
    m.type = Marker.CYLINDER if spec.kind == "cylinder" else Marker.SPHERE
    m.action = Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.x_m, spec.y_m, spec.z_m
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = spec.size_m
    m.color.r, m.color.g, m.color.b, m.color.a = spec.rgba
    return m


def serve(settings: SessionSettings, options: BridgeOptions, stop: threading.Event) -> None:
    """Run the bridge until ``stop`` is set: rclpy in a context of its own, initialised with no
    signal handlers (the process's, ``fleet.signals.stop_on_signals``, stay in charge), and a
    Zenoh session that waits for its router as the long-running processes do.

    Raises:
        Stopped: ``stop`` was set before the Zenoh session was open.
        BusError: Zenoh refused its configuration.
    """
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.node.Node(f"{BRIDGE_NODE_PREFIX}{os.getpid()}", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        with open_session(settings, stop=stop) as session:
            bridge = Bridge(node, session, options)
            log.info(
                "fleet ros2: fleet %s, robots %s on ROS 2 domain %s",
                options.fleet,
                list(options.robot_ids),
                os.environ.get("ROS_DOMAIN_ID", "0"),
            )
            try:
                while not stop.is_set():
                    executor.spin_once(timeout_sec=_SPIN_S)
            finally:
                bridge.close()
        executor.shutdown()
        node.destroy_node()
    finally:
        context.try_shutdown()
