"""Foxglove 3D scene messages (``foxglove.SceneUpdate``, protobuf) built from the fleet's messages.

Entities, all in the ``world`` frame (m, rad; z up, robots on z = 0):

- ``robot/<id>`` on ``/scene/robots``: the footprint (a cube of the model's length x width),
  a heading arrow, the hand point (sphere at L ahead of the centre, eq. 3) and the robot id;
- ``goal/<id>`` on ``/scene/robots``: a sphere at the goal, green once reached;
- ``sonar/<id>`` on ``/scene/sonar``: one small sphere per echo (range below the sonar's maximum),
  placed from the robot's newest pose;
- ``obstacle/<k>`` on ``/scene/obstacles``: the scenario's boxes (cubes), circles (cylinders) and
  walls (thin cubes).

:class:`SceneBuilder` only turns messages into bytes; who writes them (an MCAP file, a WebSocket
server) is the caller's business.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)
from foxglove.messages import Pose as FgPose

from fleet.control.errors import ControlError
from fleet.control.models import RobotModel, get_model
from fleet.palette import robot_style
from fleet.schemas.config import Scenario
from fleet.schemas.messages import Goal, Pose, SonarScan

__all__ = [
    "FRAME_ID",
    "SCENE_OBSTACLES",
    "SCENE_ROBOTS",
    "SCENE_SONAR",
    "SceneBuilder",
    "scene_schema",
]

FRAME_ID = "world"
SCENE_ROBOTS = "/scene/robots"
SCENE_SONAR = "/scene/sonar"
SCENE_OBSTACLES = "/scene/obstacles"

_ROBOT_HEIGHT_M = 0.25
_ECHO_SIZE_M = 0.06
_GOAL_SIZE_M = 0.15
_HAND_SIZE_M = 0.06
_OBSTACLE_HEIGHT_M = 0.5


@dataclass(frozen=True)
class SceneSchema:
    """The schema of ``foxglove.SceneUpdate``: name, encoding ("protobuf") and descriptor bytes."""

    name: str
    encoding: str
    data: bytes


def scene_schema() -> SceneSchema:
    """The ``foxglove.SceneUpdate`` schema from foxglove-sdk (a protobuf FileDescriptorSet)."""
    s = SceneUpdate.get_schema()
    return SceneSchema(s.name, s.encoding, bytes(s.data))


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _yaw(theta_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta_rad / 2), w=math.cos(theta_rad / 2))


def _pose(x_m: float, y_m: float, z_m: float = 0.0, theta_rad: float = 0.0) -> FgPose:
    return FgPose(position=Vector3(x=x_m, y=y_m, z=z_m), orientation=_yaw(theta_rad))


def _colour(robot_id: int, alpha: float, ids: Sequence[int] | None) -> Color:
    r, g, b = robot_style(robot_id, ids).rgb
    return Color(r=r, g=g, b=b, a=alpha)


class SceneBuilder:
    """Scene updates (protobuf bytes) for robots, sonar echoes, goals and obstacles.

    Args:
        scenario: the run's scenario when known: obstacles, robot models and the hand length L;
            without one, models come from the messages (p3dx until a sonar scan names one).
        hand_length_m: L (m) when there is no scenario.
    """

    def __init__(self, scenario: Scenario | None = None, hand_length_m: float = 0.1) -> None:
        self.scenario = scenario
        self.hand_length_m = scenario.hand_length_m if scenario is not None else hand_length_m
        self._models: dict[int, RobotModel] = {}
        if scenario is not None:
            for r in scenario.robots:
                self._models[r.id] = get_model(r.model, defined=scenario.models)
        self._poses: dict[int, Pose] = {}
        self._goals: dict[int, Goal] = {}
        # Colours by place among the scenario's robots, as in fleet run's figures.
        self._ids = scenario.ids if scenario is not None else None

    def model(self, robot_id: int) -> RobotModel:
        """The model of ``robot_id`` (p3dx until known)."""
        return self._models.get(robot_id) or get_model("p3dx")

    def robot(self, pose: Pose, t_ns: int) -> bytes:
        """``robot/<id>`` (footprint, heading, hand, label) at ``pose``, stamped ``t_ns``."""
        self._poses[pose.robot_id] = pose
        m = self.model(pose.robot_id)
        rid, th = pose.robot_id, pose.theta_rad
        hand = self.hand_length_m
        entity = SceneEntity(
            timestamp=_stamp(t_ns),
            frame_id=FRAME_ID,
            id=f"robot/{rid}",
            cubes=[
                CubePrimitive(
                    pose=_pose(pose.x_m, pose.y_m, _ROBOT_HEIGHT_M / 2, th),
                    size=Vector3(x=m.length_m, y=m.width_m, z=_ROBOT_HEIGHT_M),
                    color=_colour(rid, 0.8, self._ids),
                )
            ],
            arrows=[
                ArrowPrimitive(
                    pose=_pose(pose.x_m, pose.y_m, _ROBOT_HEIGHT_M + 0.01, th),
                    shaft_length=0.6 * m.length_m,
                    shaft_diameter=0.04,
                    head_length=0.12,
                    head_diameter=0.1,
                    color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                )
            ],
            spheres=[
                SpherePrimitive(
                    pose=_pose(
                        pose.x_m + hand * math.cos(th),
                        pose.y_m + hand * math.sin(th),
                        _ROBOT_HEIGHT_M + 0.05,
                    ),
                    size=Vector3(x=_HAND_SIZE_M, y=_HAND_SIZE_M, z=_HAND_SIZE_M),
                    color=Color(r=1.0, g=1.0, b=0.0, a=1.0),
                )
            ],
            texts=[
                TextPrimitive(
                    pose=_pose(pose.x_m, pose.y_m, _ROBOT_HEIGHT_M + 0.3),
                    billboard=True,
                    font_size=14.0,
                    scale_invariant=True,
                    color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                    text=f"{rid}",
                )
            ],
        )
        return SceneUpdate(entities=[entity]).encode()

    def goal(self, goal: Goal, t_ns: int) -> bytes:
        """``goal/<id>``: a sphere at the goal (green once reached, else the robot's colour)."""
        self._goals[goal.robot_id] = goal
        colour = (
            Color(r=0.1, g=0.9, b=0.1, a=0.9)
            if goal.reached
            else _colour(goal.robot_id, 0.6, self._ids)
        )
        size = Vector3(x=_GOAL_SIZE_M, y=_GOAL_SIZE_M, z=_GOAL_SIZE_M)
        entity = SceneEntity(
            timestamp=_stamp(t_ns),
            frame_id=FRAME_ID,
            id=f"goal/{goal.robot_id}",
            spheres=[
                SpherePrimitive(
                    pose=_pose(goal.x_m, goal.y_m, _GOAL_SIZE_M / 2), size=size, color=colour
                )
            ],
        )
        return SceneUpdate(entities=[entity]).encode()

    def sonar(self, scan: SonarScan, t_ns: int) -> bytes | None:
        """``sonar/<id>``: the echoes of ``scan`` in the world frame;
        None before a pose of the robot.

        A scan names its robot's model, which then also sizes its footprint.
        """
        try:
            defined = self.scenario.models if self.scenario is not None else ()
            self._models.setdefault(scan.robot_id, get_model(scan.model, defined=defined))
        except ControlError:
            return None
        pose = self._poses.get(scan.robot_id)
        if pose is None:
            return None
        m = self.model(scan.robot_id)
        c, s = math.cos(pose.theta_rad), math.sin(pose.theta_rad)
        size = Vector3(x=_ECHO_SIZE_M, y=_ECHO_SIZE_M, z=_ECHO_SIZE_M)
        spheres = []
        for k, r in enumerate(scan.ranges_m[: m.n_sonars]):
            if r >= m.sonar_max_m or r <= 0.0:
                continue
            sx, sy = float(m.sonar_xy_m[k, 0]), float(m.sonar_xy_m[k, 1])
            a = float(m.sonar_heading_rad[k])
            bx, by = sx + r * math.cos(a), sy + r * math.sin(a)
            spheres.append(
                SpherePrimitive(
                    pose=_pose(pose.x_m + c * bx - s * by, pose.y_m + s * bx + c * by, 0.15),
                    size=size,
                    color=_colour(scan.robot_id, 1.0, self._ids),
                )
            )
        entity = SceneEntity(
            timestamp=_stamp(t_ns), frame_id=FRAME_ID, id=f"sonar/{scan.robot_id}", spheres=spheres
        )
        return SceneUpdate(entities=[entity]).encode()

    def obstacles(self, t_ns: int) -> bytes | None:
        """``obstacle/<k>`` for every static obstacle of the scenario; None without a scenario."""
        if self.scenario is None:
            return None
        ob = self.scenario.obstacles
        grey = Color(r=0.55, g=0.45, b=0.35, a=0.9)
        h = _OBSTACLE_HEIGHT_M
        entities = []
        for box in ob.boxes:
            entities.append(
                CubePrimitive(
                    pose=_pose(box.center_m[0], box.center_m[1], h / 2, math.radians(box.yaw_deg)),
                    size=Vector3(x=box.size_m[0], y=box.size_m[1], z=h),
                    color=grey,
                )
            )
        cylinders = [
            CylinderPrimitive(
                pose=_pose(c.center_m[0], c.center_m[1], h / 2),
                size=Vector3(x=2 * c.radius_m, y=2 * c.radius_m, z=h),
                bottom_scale=1.0,
                top_scale=1.0,
                color=grey,
            )
            for c in ob.circles
        ]
        for w in ob.walls:
            (x0, y0), (x1, y1) = w.start_m, w.end_m
            entities.append(
                CubePrimitive(
                    pose=_pose((x0 + x1) / 2, (y0 + y1) / 2, h / 2, math.atan2(y1 - y0, x1 - x0)),
                    size=Vector3(x=math.hypot(x1 - x0, y1 - y0), y=w.thickness_m, z=h),
                    color=grey,
                )
            )
        stamp = _stamp(t_ns)
        scene = [
            SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id=f"obstacle/{k}", cubes=[cube])
            for k, cube in enumerate(entities)
        ]
        scene += [
            SceneEntity(
                timestamp=stamp,
                frame_id=FRAME_ID,
                id=f"obstacle/{len(entities) + k}",
                cylinders=[cyl],
            )
            for k, cyl in enumerate(cylinders)
        ]
        return SceneUpdate(entities=scene).encode()
