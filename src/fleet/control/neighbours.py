"""Other robots as seen through the fleet's shared poses: stamped sightings, extrapolated.

Every robot's odometry pose is on the wire at 10 Hz (``robot/<id>/pose``). A controller that
uses it to avoid the other robots must account for its age: the pose is extrapolated to the
moment of use along a constant twist, and the margin kept around the robot grows with the age
(a robot may have changed its mind since). Units: m, rad, s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

__all__ = [
    "MAX_SIGHTING_AGE_S",
    "SENSING_RANGE_M",
    "STILL_M_S",
    "STILL_RAD_S",
    "RobotSighting",
    "extrapolate",
]

# Robots further than this (centre to centre, m) are left out: the sonar's range (paper IV-A).
SENSING_RANGE_M = 5.0

# A sighting older than this is not used at all (s): ten missed poses mean the robot is gone or
# its link is down; the sonar and the footprint filter still see it.
MAX_SIGHTING_AGE_S = 1.0
# A robot slower than this (m/s) and turning slower than this (rad/s) stands still: parked at
# its goal, waiting or stuck; it will not avoid anyone (tuned: above odometry noise at rest).
STILL_M_S = 0.03
STILL_RAD_S = 0.1
# Margin growth with age (m per s of age): half the P3-DX cruise speed (tuned).
_MARGIN_PER_AGE_M_S = 0.2


@dataclass(frozen=True)
class RobotSighting:
    """Another robot's pose and twist, and how old that information is when used.

    Attributes:
        robot_id: the robot seen.
        x_m, y_m, theta_rad: its pose at the time it was sampled (m, rad).
        v_m_s, omega_rad_s: its measured twist then (m/s, rad/s).
        age_s: time from the sample to the moment of use (s), on the user's clock.
        radius_m: radius of the circle enclosing its footprint (m).
        robot_number: its 1-based rank in the scenario (right of way).
        reached: it holds its goal (as the fleet last heard: the goal messages' flag).
    """

    robot_id: int
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    age_s: float
    radius_m: float
    robot_number: int
    reached: bool = False

    # Cached: every stage asks for them, for every robot, every step (cached_property writes
    # the instance's __dict__, which a frozen dataclass allows; equality ignores it).
    @cached_property
    def still(self) -> bool:
        """It stands still (see ``STILL_M_S``, ``STILL_RAD_S``)."""
        return abs(self.v_m_s) < STILL_M_S and abs(self.omega_rad_s) < STILL_RAD_S

    @cached_property
    def margin_m(self) -> float:
        """Extra clearance (m) for the age of the information."""
        return _MARGIN_PER_AGE_M_S * max(0.0, self.age_s)


def extrapolate(sighting: RobotSighting) -> RobotSighting:
    """``sighting`` with its pose predicted to the moment of use (its age later).

    The arc of a constant twist (exact unicycle integration), at most ``MAX_SIGHTING_AGE_S``
    ahead. ``age_s`` is kept: it still says how old the information is, and so the margin.
    """
    dt = max(0.0, min(sighting.age_s, MAX_SIGHTING_AGE_S))
    if dt == 0.0:
        # Nothing to predict (the arc below would give the very same numbers).
        return sighting
    v, w, th = sighting.v_m_s, sighting.omega_rad_s, sighting.theta_rad
    if abs(w) > 1e-6:
        th2 = th + w * dt
        x = sighting.x_m + v / w * (math.sin(th2) - math.sin(th))
        y = sighting.y_m - v / w * (math.cos(th2) - math.cos(th))
    else:
        th2 = th
        x = sighting.x_m + v * dt * math.cos(th)
        y = sighting.y_m + v * dt * math.sin(th)
    return RobotSighting(
        sighting.robot_id,
        x,
        y,
        th2,
        v,
        w,
        sighting.age_s,
        sighting.radius_m,
        sighting.robot_number,
        sighting.reached,
    )
