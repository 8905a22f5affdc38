"""Position P controller (paper section III-B) and the hand-position transform (eq. 3-6).

Units: m, rad, s. Angles are wrapped to (-pi, pi] (:func:`fleet.schemas.geometry.wrap_angle`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fleet.control.models import RobotModel
from fleet.schemas.geometry import wrap_angle

__all__ = [
    "PGains",
    "hand_position",
    "hand_to_unicycle",
    "hand_xy",
    "p_control",
    "unicycle_to_hand_velocity",
]


@dataclass(frozen=True)
class PGains:
    """Gains of the P controller: ``k_v`` (1/s), ``k_omega`` (1/s), and the cruise cap (m/s).

    ``cruise_m_s`` caps the linear speed below the model limit in the bare paper controller
    (``--navigator paper``), which has no footprint filter: a sonar sweep takes ~0.32 s, so a
    robot at full 1.2 m/s would travel 0.4 m between two readings of the same disc. The full
    navigator replaces it every step by the governor's cap (:mod:`fleet.control.governor`).
    """

    k_v: float = 0.5
    k_omega: float = 1.5
    cruise_m_s: float = 0.4


def p_control(
    x_m: float,
    y_m: float,
    theta_rad: float,
    goal_x_m: float,
    goal_y_m: float,
    gains: PGains,
    model: RobotModel,
) -> tuple[float, float, float, float]:
    """The paper's position controller (section III-B).

    Δθ = atan2(r^d_y - r_y, r^d_x - r_x) - θ, Δr = |r^d - r|,
    v = k_v Δr cos(Δθ), ω = k_ω Δθ; then saturated to the cruise cap and the model's limits.
    v is kept >= 0: the sonar ring covers the front, so the robot never reverses blind.

    Returns:
        (v_m_s, omega_rad_s, delta_r_m, delta_theta_rad).
    """
    dx, dy = goal_x_m - x_m, goal_y_m - y_m
    dr = math.hypot(dx, dy)
    dth = wrap_angle(math.atan2(dy, dx) - theta_rad) if dr > 1e-9 else 0.0
    v = max(0.0, gains.k_v * dr * math.cos(dth))
    v = min(v, gains.cruise_m_s)
    w = gains.k_omega * dth
    v, w = model.clamp(v, w)
    return v, w, dr, dth


def hand_xy(x_m: float, y_m: float, theta_rad: float, length_m: float) -> tuple[float, float]:
    """Eq. (3): h = r + L (cos θ, sin θ), as two floats."""
    return (x_m + length_m * math.cos(theta_rad), y_m + length_m * math.sin(theta_rad))


def hand_position(x_m: float, y_m: float, theta_rad: float, length_m: float) -> np.ndarray:
    """Eq. (3): h = r + L (cos θ, sin θ)."""
    return np.array(hand_xy(x_m, y_m, theta_rad, length_m))


def unicycle_to_hand_velocity(
    theta_rad: float, v_m_s: float, omega_rad_s: float, length_m: float
) -> np.ndarray:
    """Eq. (4): dh/dt = [[cos θ, -L sin θ], [sin θ, L cos θ]] (v, ω)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array(
        [c * v_m_s - length_m * s * omega_rad_s, s * v_m_s + length_m * c * omega_rad_s]
    )


def hand_to_unicycle(
    theta_rad: float, ux_m_s: float, uy_m_s: float, length_m: float
) -> tuple[float, float]:
    """Eq. (5): (v, ω) = [[cos θ, sin θ], [-sin θ / L, cos θ / L]] (u_x, u_y).

    With this input the hand point moves as the single integrator dh/dt = u of eq. (6).
    """
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return c * ux_m_s + s * uy_m_s, (-s * ux_m_s + c * uy_m_s) / length_m
