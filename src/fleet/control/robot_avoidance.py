"""Pipeline stage: robot-robot avoidance from the fleet's shared poses (ORCA on hand positions).

Beyond the paper, whose robots saw each other only through sonar (a P3-AT is blind behind and
at its rear sides). Every robot's pose is on the wire at 10 Hz; each robot within sensing
range, graph neighbour or not, is extrapolated to now (:func:`fleet.control.neighbours.extrapolate`)
and becomes an ORCA disc on its hand point (:mod:`fleet.control.orca`), with its radius grown by
the age of the information. The command the earlier stages asked for is turned into a preferred
hand velocity by eq. (4), ORCA picks the nearest safe one within the robot's limits, and eq. (5)
turns it back into (v, ω).

:func:`mask_robot_echoes` removes from a scan the discs whose echo is explained by another
robot, so that the static-obstacle stages (the rules, the escape memory) see only the static
world: sonar stays their only source, and robots are left to ORCA. Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fleet.control.errors import ControlError
from fleet.control.models import RobotModel
from fleet.control.neighbours import RobotSighting
from fleet.control.orca import (
    HalfPlane,
    OrcaNeighbour,
    orca_half_plane,
    solve_velocity,
    velocity_box,
)
from fleet.control.position import unicycle_to_hand_velocity
from fleet.schemas.geometry import Pose2D, wrap_angle

__all__ = ["EchoMask", "OrcaConfig", "RobotAvoidance", "hand_radius", "mask_robot_echoes"]

# An echo within this distance (m) of another robot's enclosing circle is that robot (tuned:
# sonar range noise and the 0.1 s between pose and scan).
_ECHO_SLACK_M = 0.15
# Slack (m) of a lower bound that leaves robots out before the exact test would.
_ROUNDING_M = 1e-9


@dataclass(frozen=True)
class OrcaConfig:
    """Tuning of the robot-robot stage (tuned on `fleet bench nav` unless said otherwise).

    Attributes:
        time_horizon_s: ORCA's horizon (s): pairs stay apart for this long.
        still_horizon_s: the horizon toward a robot standing still (s): like RVO2's shorter
            obstacle horizon, it lets a robot pass close by a parked one.
        time_step_s: the control period (s): overlap is resolved within it (SIP period).
        safety_m: clearance added to every pair's combined radius (m).
        reverse_m_s: top reversing speed of a robot with rear discs (m/s); 0 for the others.
        max_turn_rad_s: turn rate ORCA may use for the hand's lateral motion (rad/s).
    """

    time_horizon_s: float = 2.5
    still_horizon_s: float = 1.0
    time_step_s: float = 0.1
    safety_m: float = 0.05
    reverse_m_s: float = 0.1
    max_turn_rad_s: float = 1.5


class EchoMask:
    """:func:`mask_robot_echoes` for one model, its disc geometry worked out once (as floats:
    indexing the model's arrays per disc and robot cost more than the test itself).

    Scalar on purpose: numpy over 16 discs x a dozen robots measured slower (its per-call
    set-up), even as a broad phase before the scalar test (``fleet bench step``).
    """

    def __init__(self, model: RobotModel) -> None:
        self.top_m = model.sonar_max_m
        self.half_beam_rad = 0.5 * model.sonar_beam_rad
        xy = np.asarray(model.sonar_xy_m, dtype=float).reshape(-1, 2)
        self._discs = [
            (float(dx), float(dy), float(h))
            for dx, dy, h in zip(xy[:, 0], xy[:, 1], model.sonar_heading_rad, strict=True)
        ]
        # Farthest disc from the centre (m), and a little for rounding.
        self._rho_m = max((math.hypot(dx, dy) for dx, dy, _h in self._discs), default=0.0) + 1e-6

    def mask(
        self,
        ranges_m: Sequence[float],
        x_m: float,
        y_m: float,
        theta_rad: float,
        others: Sequence[RobotSighting],
    ) -> list[float]:
        """``ranges_m`` with every disc whose echo another robot explains set to max range."""
        out = list(ranges_m)
        if not others:
            return out
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        # Per robot: position, radius, distance from this robot's centre and how far a
        # reading may be from that distance and still meet it (a disc is within _rho_m of the
        # centre): most pairs fail that cheap test, which the exact one implies.
        near = []
        for o in others:
            radius = o.radius_m + o.margin_m + _ECHO_SLACK_M
            centre = math.hypot(o.x_m - x_m, o.y_m - y_m)
            near.append((o.x_m, o.y_m, radius, centre, radius + self._rho_m))
        top = self.top_m
        for k, (dx, dy, h) in enumerate(self._discs[: len(out)]):
            r = out[k]
            if r >= top:
                continue
            ox, oy = x_m + c * dx - s * dy, y_m + s * dx + c * dy
            if self._explained(r, ox, oy, theta_rad + h, near):
                out[k] = top
        return out

    def _explained(
        self,
        r: float,
        ox: float,
        oy: float,
        heading: float,
        near: Sequence[tuple[float, float, float, float, float]],
    ) -> bool:
        """Whether a robot of ``near`` explains the reading ``r`` (m) of the disc at (ox, oy)
        (m) looking along ``heading`` (rad): the scalar test, robot by robot."""
        for px, py, radius, centre, reach in near:
            if abs(r - centre) > reach:
                continue
            dist = math.hypot(px - ox, py - oy)
            if not (dist - radius <= r <= dist + radius):
                continue
            if dist <= radius:
                return True
            bearing = abs(wrap_angle(math.atan2(py - oy, px - ox) - heading))
            if bearing - math.asin(radius / dist) <= self.half_beam_rad:
                return True
        return False


def mask_robot_echoes(
    ranges_m: Sequence[float],
    x_m: float,
    y_m: float,
    theta_rad: float,
    model: RobotModel,
    others: Sequence[RobotSighting],
) -> list[float]:
    """``ranges_m`` with every disc whose echo another robot explains set to max range.

    A reading is explained by a robot when the robot's enclosing circle (grown by the age
    margin and the slack) meets the disc's beam (its full width: the sonar reports the nearest
    surface anywhere in the cone) at the range read. ``others`` must already be extrapolated
    to the scan's time. A static obstacle behind the other robot is hidden by it anyway.
    (:class:`EchoMask` keeps the model's geometry for many calls.)
    """
    return EchoMask(model).mask(ranges_m, x_m, y_m, theta_rad, others)


def hand_radius(model: RobotModel, hand_length_m: float) -> float:
    """Radius (m) of the smallest circle about the hand point that holds the whole footprint.

    The hand is ``hand_length_m`` ahead of the wheel-axis centre (eq. 3), so the farthest
    corner is a rear one: at most the enclosing radius plus L.
    """
    return math.hypot(0.5 * model.length_m + hand_length_m, 0.5 * model.width_m)


class RobotAvoidance:
    """ORCA for one robot on its hand point (see the module docstring)."""

    def __init__(
        self,
        model: RobotModel,
        hand_length_m: float,
        config: OrcaConfig,
        max_v_m_s: float,
        max_omega_rad_s: float,
    ) -> None:
        if not hand_length_m > 0.0:
            raise ControlError(f"the hand length must be positive, got {hand_length_m} m")
        self.model = model
        self.config = config
        self.hand_length_m = hand_length_m
        self.radius_m = hand_radius(model, hand_length_m)
        rear = any(abs(float(h)) > math.radians(120.0) for h in model.sonar_heading_rad)
        self._min_forward = -config.reverse_m_s if rear else 0.0
        self._max_forward = max_v_m_s
        self._max_lateral = hand_length_m * min(max_omega_rad_s, config.max_turn_rad_s)
        self._last_u = (0.0, 0.0)
        # Sightings carry the enclosing radius about the centre; about the hand the body
        # needs a little less (the farthest corner): the same reduction, assumed alike.
        self._corner_slack = model.radius_m + hand_length_m - self.radius_m
        # Beside a robot standing still, a robot whose sonar covers its sides and rear lets the
        # footprint filter guard its swinging corners, so only its half width counts; a robot
        # blind behind (the paper's P3-AT) keeps its whole hand disc.
        self._beside_still_m = 0.5 * model.width_m + config.safety_m if rear else self.radius_m

    def set_limits(self, max_v_m_s: float, max_omega_rad_s: float) -> None:
        """The robot's speed limits (m/s, rad/s): they bound the hand velocities ORCA picks."""
        self._max_forward = max_v_m_s
        self._max_lateral = self.hand_length_m * min(max_omega_rad_s, self.config.max_turn_rad_s)

    def neighbour_radius(self, other: RobotSighting) -> float:
        """The ORCA radius (m) of ``other``'s hand disc: its size, age margin and the safety."""
        hl = self.hand_length_m
        return other.radius_m + hl + other.margin_m + self.config.safety_m - self._corner_slack

    def still(self, other: RobotSighting) -> bool:
        """Whether ``other`` stands still (parked at its goal, waiting): it will not avoid."""
        return other.still

    def combined_radius(self, other: RobotSighting) -> float:
        """Closest (m) this robot's hand may come to ``other``'s hand."""
        own = self._beside_still_m if self.still(other) else self.radius_m
        return own + self.neighbour_radius(other)

    def step(
        self,
        pose: Pose2D,
        v_m_s: float,
        omega_rad_s: float,
        others: Sequence[RobotSighting],
        max_speed_m_s: float,
        full_share: frozenset[int] = frozenset(),
    ) -> tuple[float, float]:
        """The (v, ω) nearest the asked one that ORCA allows at ``pose`` (m, rad); unchanged
        with nobody near.

        ``others`` are extrapolated sightings. ``full_share`` names robots this one takes the
        whole avoidance for (it yields to them: turn-taking).
        """
        x_m, y_m, theta_rad = pose
        hl = self.hand_length_m
        cfg = self.config
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        hand = (x_m + hl * c, y_m + hl * s)
        reach = max_speed_m_s * cfg.time_horizon_s
        lines = []
        # neighbour_radius and still written out (the same operations): per neighbour and step.
        safety, corner_slack = cfg.safety_m, self._corner_slack
        for o in others:
            radius = o.radius_m + hl + o.margin_m + safety - corner_slack
            still = o.still
            # Beside a robot standing still (passed like a box) see ``_beside_still_m``.
            own = self._beside_still_m if still else self.radius_m
            # Hands are L from their centres: the centres' distance less 2 L bounds the hands'
            # from below, so a robot far beyond the reach below is left out before the rest.
            apart = math.hypot(o.x_m - x_m, o.y_m - y_m) - 2.0 * hl - radius - own
            if apart > 2.0 * reach + _ROUNDING_M:
                continue
            oc, os_ = math.cos(o.theta_rad), math.sin(o.theta_rad)
            o_hand = (o.x_m + hl * oc, o.y_m + hl * os_)
            gap = math.dist(hand, o_hand) - radius - own
            # Beyond twice what both can close within the horizon: no constraint to add.
            if gap > 2.0 * reach:
                continue
            # Eq. (4) as unicycle_to_hand_velocity, in floats (no array per robot).
            o_u = (oc * o.v_m_s - hl * os_ * o.omega_rad_s, os_ * o.v_m_s + hl * oc * o.omega_rad_s)
            if still and gap < 0.0:
                # Discs overlap a robot standing still (two parked side by side, discs being
                # larger than bodies): do not approach it, but do not flee it either; the
                # footprint filter guards the bodies.
                dx, dy = o_hand[0] - hand[0], o_hand[1] - hand[1]
                norm = math.hypot(dx, dy) or 1.0
                lines.append(HalfPlane((0.0, 0.0), (-dy / norm, dx / norm)))
                continue
            share = 1.0 if still or o.robot_id in full_share else 0.5
            nb = OrcaNeighbour(o_hand, o_u, radius, share)
            horizon = cfg.still_horizon_s if still else cfg.time_horizon_s
            lines.append(orca_half_plane(hand, self._last_u, own, nb, horizon, cfg.time_step_s))
        pref = unicycle_to_hand_velocity(theta_rad, v_m_s, omega_rad_s, hl)
        if not lines:
            self._last_u = (float(pref[0]), float(pref[1]))
            return v_m_s, omega_rad_s
        box = velocity_box(theta_rad, self._min_forward, self._max_forward, self._max_lateral)
        cap = max(max_speed_m_s, math.hypot(pref[0], pref[1]))
        u = solve_velocity((float(pref[0]), float(pref[1])), cap, box, lines)
        self._last_u = u
        v = c * u[0] + s * u[1]
        w = (-s * u[0] + c * u[1]) / hl
        return v, w
