"""The bridge's conversions, fleet messages -> ROS 2 message fields, as plain data.

Nothing here imports rclpy or zenoh: the node (:mod:`fleet.ros2.node`) copies these values into
ROS messages, and the tests check them without either. Frames: each robot's odometry frame
``<prefix>/odom`` and body frame ``<prefix>/base_link`` (``<prefix>`` its namespace without the
leading slash, ``robot1``), the fleet's world frame :data:`WORLD_FRAME`. The fleet's poses are
already in the world frame (the agent anchors its odometry there), so ``odom`` coincides with
``map``; without tf2 wheels the bridge publishes no ``/tf``.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass

from fleet.control.errors import ControlError
from fleet.control.models import RobotModel, get_model, with_discs
from fleet.control.position import hand_position
from fleet.control.scenario import ModelView
from fleet.ros2.errors import Ros2Error
from fleet.schemas.messages import Goal, Pose, RobotStatus, SonarScan

__all__ = [
    "WORLD_FRAME",
    "DiscRange",
    "MarkerSpec",
    "Odometry2D",
    "RobotFrames",
    "disc_ranges",
    "model_for",
    "namespace_for",
    "odometry",
    "pack_points",
    "robot_markers",
    "ros_time",
    "sonar_points",
    "status_json",
]

WORLD_FRAME = "map"
_NS = 1_000_000_000
# A namespace as ROS 2 accepts it: absolute, tokens of letters, digits and underscores.
_NAMESPACE = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")
# Marker sizes (m): the goal and hand-point spheres, and the footprint disc's height.
_GOAL_SIZE_M = 0.15
_HAND_SIZE_M = 0.06
_FOOTPRINT_HEIGHT_M = 0.05


@dataclass(frozen=True)
class RobotFrames:
    """One robot's ROS 2 names: its namespace (``/robot1``) and frames (``robot1/odom``, ...)."""

    robot_id: int
    namespace: str

    @property
    def prefix(self) -> str:
        """The frame prefix: the namespace without its leading slash."""
        return self.namespace.lstrip("/")

    @property
    def odom(self) -> str:
        return f"{self.prefix}/odom"

    @property
    def base_link(self) -> str:
        return f"{self.prefix}/base_link"

    def sonar(self, disc: int) -> str:
        """Disc ``disc``'s frame (at the model's disc pose in ``base_link``)."""
        return f"{self.prefix}/sonar{disc}"


def namespace_for(template: str, robot_id: int) -> RobotFrames:
    """Robot ``robot_id``'s names from ``--namespace``'s template (``/robot{id}``).

    Raises:
        Ros2Error: the template has no ``{id}`` or does not make a valid ROS 2 namespace.
    """
    if "{id}" not in template:
        raise Ros2Error(f"--namespace {template!r} must contain {{id}} (one namespace per robot)")
    namespace = template.replace("{id}", str(robot_id))
    if not _NAMESPACE.match(namespace):
        raise Ros2Error(
            f"--namespace {template!r} gives {namespace!r}: a namespace starts with '/' and "
            "has tokens of letters, digits and '_' (not starting with a digit)"
        )
    return RobotFrames(robot_id, namespace)


def ros_time(wall_ns: int) -> tuple[int, int]:
    """``builtin_interfaces/Time`` (sec, nanosec) of a wall-clock time in ns since the epoch."""
    return wall_ns // _NS, wall_ns % _NS


@dataclass(frozen=True)
class Odometry2D:
    """The fields of a planar ``nav_msgs/Odometry``: position (m), the yaw quaternion (z, w;
    x = y = 0) and the twist in the body frame (m/s forward, rad/s counter-clockwise)."""

    x_m: float
    y_m: float
    qz: float
    qw: float
    v_m_s: float
    omega_rad_s: float


def odometry(pose: Pose) -> Odometry2D:
    """A fleet ``Pose`` as odometry: yaw ``theta`` is the quaternion (0, 0, sin θ/2, cos θ/2)."""
    half = 0.5 * pose.theta_rad
    return Odometry2D(
        pose.x_m, pose.y_m, math.sin(half), math.cos(half), pose.v_m_s, pose.omega_rad_s
    )


def model_for(
    name: str, n_discs: int | None = None, defined: tuple[ModelView, ...] = ()
) -> RobotModel | None:
    """The robot model a scan or status names (a built-in one, or one of the scenario's
    ``defined``), with ``n_discs`` discs when given (a P3-AT's optional rear ring); None when
    the name or the disc count is unknown."""
    try:
        model = get_model(name, defined=defined)
    except ControlError:
        return None
    return model if n_discs is None else with_discs(model, n_discs)


def _echoes(scan: SonarScan, model: RobotModel) -> list[tuple[int, float]]:
    """(disc, range m) of every disc that reads an echo: a range in (0, max) (no echo reads the
    model's maximum)."""
    return [
        (k, r) for k, r in enumerate(scan.ranges_m[: model.n_sonars]) if 0.0 < r < model.sonar_max_m
    ]


def sonar_points(scan: SonarScan, model: RobotModel) -> list[tuple[float, float, float]]:
    """One point (x, y, z m, in ``base_link``) per disc with an echo: the disc's position plus
    its range along its heading, as RosAria publishes them; z = 0."""
    points = []
    for k, r in _echoes(scan, model):
        a = float(model.sonar_heading_rad[k])
        points.append(
            (
                float(model.sonar_xy_m[k, 0]) + r * math.cos(a),
                float(model.sonar_xy_m[k, 1]) + r * math.sin(a),
                0.0,
            )
        )
    return points


def pack_points(points: list[tuple[float, float, float]]) -> bytes:
    """``PointCloud2.data`` for ``x, y, z`` float32 fields, little-endian, 12 bytes a point."""
    return b"".join(struct.pack("<fff", *p) for p in points)


@dataclass(frozen=True)
class DiscRange:
    """One ``sensor_msgs/Range`` of a disc: its range (m; +inf without an echo, REP 117) and
    the model's cone (rad) and limits (m)."""

    disc: int
    range_m: float
    field_of_view_rad: float
    min_range_m: float
    max_range_m: float


def disc_ranges(scan: SonarScan, model: RobotModel) -> list[DiscRange]:
    """Every disc's reading as a Range (``--sonar-ranges``)."""
    echoes = dict(_echoes(scan, model))
    return [
        DiscRange(
            k,
            echoes.get(k, math.inf),
            model.sonar_beam_rad,
            model.sonar_min_m,
            model.sonar_max_m,
        )
        for k in range(min(model.n_sonars, len(scan.ranges_m)))
    ]


# The RobotStatus fields an operator needs, in the status JSON's order.
_STATUS_FIELDS = (
    "robot_id",
    "model",
    "mode",
    "phase",
    "link_up",
    "motors_enabled",
    "estopped",
    "controller",
    "allow_teleop",
    "has_goal",
    "goal_x_m",
    "goal_y_m",
    "distance_to_goal_m",
    "reached",
    "localization",
    "stalled",
    "contacts",
    "note",
)


def status_json(status: RobotStatus) -> str:
    """The ``status`` topic's text: a one-line JSON object of :data:`_STATUS_FIELDS`."""
    body = status.model_dump(mode="json", include=set(_STATUS_FIELDS))
    return json.dumps({name: body[name] for name in _STATUS_FIELDS})


@dataclass(frozen=True)
class MarkerSpec:
    """One RViz2 marker in :data:`WORLD_FRAME`: ``kind`` "cylinder" (footprint) or "sphere",
    ``ns``/``marker_id`` its identity, centre (m), size (m: x, y, z) and RGBA colour."""

    kind: str
    ns: str
    marker_id: int
    x_m: float
    y_m: float
    z_m: float
    size_m: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


def _colour(robot_id: int) -> tuple[float, float, float]:
    """A colour per robot, golden-angle hues so that neighbours differ."""
    h = (robot_id * 0.618034) % 1.0
    k = (5.0 + h * 6.0) % 6.0, (3.0 + h * 6.0) % 6.0, (1.0 + h * 6.0) % 6.0
    r, g, b = (1.0 - max(0.0, min(x, 4.0 - x, 1.0)) * 0.75 for x in k)
    return r, g, b


def robot_markers(
    pose: Pose, model: RobotModel, goal: Goal | None, hand_length_m: float
) -> list[MarkerSpec]:
    """A robot's footprint (the disc enclosing its body), its hand point (eq. 3:
    h = r + L (cos θ, sin θ)) and, when it has one, its goal."""
    r, g, b = _colour(pose.robot_id)
    d = 2.0 * model.radius_m
    hx, hy = hand_position(pose.x_m, pose.y_m, pose.theta_rad, hand_length_m)
    hand = _HAND_SIZE_M
    out = [
        MarkerSpec(
            "cylinder",
            "footprint",
            pose.robot_id,
            pose.x_m,
            pose.y_m,
            0.5 * _FOOTPRINT_HEIGHT_M,
            (d, d, _FOOTPRINT_HEIGHT_M),
            (r, g, b, 0.5),
        ),
        MarkerSpec(
            "sphere",
            "hand",
            pose.robot_id,
            float(hx),
            float(hy),
            0.1,
            (hand, hand, hand),
            (r, g, b, 1.0),
        ),
    ]
    if goal is not None:
        size = _GOAL_SIZE_M
        out.append(
            MarkerSpec(
                "sphere",
                "goal",
                pose.robot_id,
                goal.x_m,
                goal.y_m,
                0.0,
                (size, size, size),
                (r, g, b, 0.8),
            )
        )
    return out
