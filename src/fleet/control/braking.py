"""Where a robot comes to rest when its commands stop: the braking arc.

A robot whose agent dies stops at its own limits, not at once: every link we drive stops the
robot on a disconnect (``fleet sim``, MobileSim, AMRISim) or on the ARCOS watchdog, and the
wheels then brake at the model's deceleration while the turn rate falls at its angular
acceleration. An agent restarted from its pose file (:mod:`fleet.agent.pose_anchor`) knows the
twist it last commanded, so it can put the robot where that stop ends instead of where the last
write found it: at 1.2 m/s the stop alone is 0.9 m. Pure; units m, s, rad.
"""

from __future__ import annotations

import math

from fleet.control.models import RobotModel
from fleet.schemas.geometry import Pose2D, wrap_angle

__all__ = ["braking_pose"]

# Integration steps over the stop (bounded; the arc's shape needs no more at these rates).
_STEPS = 64


def braking_pose(pose: Pose2D, v_m_s: float, omega_rad_s: float, model: RobotModel) -> Pose2D:
    """The pose at rest after braking from ``(v_m_s, omega_rad_s)`` at ``pose`` (m, m, rad).

    The speed falls linearly at ``model.max_decel_m_s2`` and the turn rate at
    ``model.max_alpha_rad_s2``, each from its own value to zero (what the simulator's and the
    robot's controllers do with a zero target); the arc is integrated at the midpoint of
    :data:`_STEPS` equal steps.
    """
    x, y, th = pose
    t_v = abs(v_m_s) / model.max_decel_m_s2
    t_w = abs(omega_rad_s) / model.max_alpha_rad_s2
    t_end = max(t_v, t_w)
    if t_end <= 0.0:
        return pose
    dt = t_end / _STEPS
    for k in range(_STEPS):
        t_mid = (k + 0.5) * dt
        v = math.copysign(max(0.0, abs(v_m_s) - model.max_decel_m_s2 * t_mid), v_m_s)
        w = math.copysign(max(0.0, abs(omega_rad_s) - model.max_alpha_rad_s2 * t_mid), omega_rad_s)
        heading = th + 0.5 * w * dt
        x += v * dt * math.cos(heading)
        y += v * dt * math.sin(heading)
        th += w * dt
    return (x, y, wrap_angle(th))
