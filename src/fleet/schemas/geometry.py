"""Planar geometry shared by every package: angle wrapping and SE(2) poses.

A pose is ``(x_m, y_m, theta_rad)``: a position (m) and a heading (rad, counter-clockwise from
the x axis). Headings are wrapped to (-pi, pi]. ``a (+) b`` is SE(2) composition: the pose
``b``, given in the frame ``a``, expressed in ``a``'s parent frame.
"""

from __future__ import annotations

import math

__all__ = ["Pose2D", "compose", "inverse", "relative", "wrap_angle"]

Pose2D = tuple[float, float, float]


def wrap_angle(angle_rad: float) -> float:
    """``angle_rad`` (rad) wrapped to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, math.tau)
    return math.pi if wrapped <= -math.pi else wrapped


def compose(a: Pose2D, b: Pose2D) -> Pose2D:
    """``a (+) b``: the pose ``b``, given in the frame ``a``, expressed in ``a``'s parent frame."""
    ax, ay, ath = a
    c, s = math.cos(ath), math.sin(ath)
    return (ax + c * b[0] - s * b[1], ay + s * b[0] + c * b[1], wrap_angle(ath + b[2]))


def inverse(a: Pose2D) -> Pose2D:
    """``a^-1``, so that ``compose(a, inverse(a))`` is (0, 0, 0)."""
    ax, ay, ath = a
    c, s = math.cos(ath), math.sin(ath)
    return (-c * ax - s * ay, s * ax - c * ay, wrap_angle(-ath))


def relative(origin: Pose2D, pose: Pose2D) -> Pose2D:
    """``origin^-1 (+) pose``: ``pose`` seen from the frame ``origin`` (both in one frame)."""
    ox, oy, oth = origin
    c, s = math.cos(oth), math.sin(oth)
    dx, dy = pose[0] - ox, pose[1] - oy
    return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose[2] - oth))
