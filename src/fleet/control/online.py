"""Online consensus tracking of one robot (paper section III-C): its state ξ_i and hand target.

In the online style the consensus runs in the loop. Robot i's information state ξ_i starts at
its hand position minus its offset, ξ_i(0) = h_i - δ_i (eq. 3, h = r + L (cos θ, sin θ)), and
evolves by eq. (2), dξ_i/dt = -k sum_j a_ij (ξ_i - ξ_j), with its neighbours' states ξ_j. The
hand, a single integrator (eq. 6), tracks ξ_i + δ_i; eq. (5) maps its velocity to (v, ω) in the
navigator's rules. Because the exchanged states are the consensus states themselves, saturation
and avoidance detours do not move the agreed point: it stays the closed form of the initial
hand positions. Pure; units m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fleet.control.errors import ControlError
from fleet.control.position import hand_position, hand_xy
from fleet.control.spec import FleetSpec

__all__ = ["HandTarget", "OnlineTracker", "hand_state"]

K_TRACK = 0.5  # 1/s: hand tracking gain toward its consensus state
MAX_DT_S = 0.5  # a longer gap between samples does not advance the consensus further


@dataclass(frozen=True, slots=True)
class HandTarget:
    """What one online step asks of the navigator.

    Attributes:
        goal_m: the centre goal that puts the hand on its target ξ_i + δ_i at the current
            heading (m).
        hand_m_s: the hand's velocity u (m/s) of eq. (6), capped at the tracker's speed.
        settled: the consensus itself has settled (|dξ_i/dt| / k within the goal tolerance):
            only then may the slot be declared reached.
    """

    goal_m: tuple[float, float]
    hand_m_s: tuple[float, float]
    settled: bool


def hand_state(
    x_m: float, y_m: float, theta_rad: float, hand_length_m: float, offset_m: np.ndarray
) -> np.ndarray:
    """ξ = h - δ (m) of a robot at this pose (eq. 3): its initial online state."""
    return hand_position(x_m, y_m, theta_rad, hand_length_m) - offset_m


class OnlineTracker:
    """Robot ``robot_id``'s online consensus state ξ_i and its hand target (eq. 2, 3, 5, 6).

    ``cruise_m_s`` caps the hand's speed (m/s): the navigator's
    :attr:`~fleet.control.navigator.Navigator.cruise_m_s`, the robot's top speed under the full
    navigator, whose governor caps the speed that reaches the wheels every step.
    """

    def __init__(self, spec: FleetSpec, robot_id: int, cruise_m_s: float) -> None:
        index = spec.index(robot_id)
        self.robot_id = robot_id
        self.weights = spec.neighbours(robot_id)
        self.offset_m = spec.offsets_m[index]
        self._offset_xy = (float(self.offset_m[0]), float(self.offset_m[1]))
        self._gain = spec.online_gain
        self._length_m = spec.hand_length_m
        self._tolerance_m = spec.tolerance_m
        self._cruise_m_s = cruise_m_s
        # ξ_i as two floats: a step is a dozen operations on 2-vectors, for which numpy's
        # per-call cost would be most of the time (the same IEEE operations, the same bits).
        self._xi: tuple[float, float] | None = None
        self._last_s: float | None = None

    def start(self, x_m: float, y_m: float, theta_rad: float) -> None:
        """Initialise ξ_i = h_i - δ_i (eq. 3) from this pose, the first one seen; once started,
        later poses leave it alone (only :meth:`step` advances it)."""
        if self._xi is None:
            xi = hand_state(x_m, y_m, theta_rad, self._length_m, self.offset_m)
            self._xi = (float(xi[0]), float(xi[1]))

    def state(self) -> np.ndarray:
        """ξ_i (m), a copy, to share with the neighbours.

        Raises:
            ControlError: not started yet.
        """
        if self._xi is None:
            raise ControlError(f"robot {self.robot_id} has no online state before its first pose")
        return np.array(self._xi)

    def step(
        self,
        x_m: float,
        y_m: float,
        theta_rad: float,
        neighbour_xi: Mapping[int, np.ndarray],
        robot_time_s: float,
    ) -> HandTarget:
        """Advance ξ_i to ``robot_time_s`` (s, the robot's own clock) and aim the hand.

        ξ_i advances by eq. (2) over the robot time since the previous step (at most
        ``MAX_DT_S``; none on the first step), with ``neighbour_xi`` (robot id -> ξ_j) holding
        every neighbour; the hand at this pose is driven as the single integrator of eq. (6)
        toward ξ_i + δ_i: u = dξ_i/dt + K_TRACK (ξ_i + δ_i - h_i).

        Raises:
            ControlError: not started, or a neighbour's state is missing.
        """
        missing = [j for j in self.weights if j not in neighbour_xi]
        if missing:
            raise ControlError(f"robot {self.robot_id} lacks neighbour states {missing}")
        if self._xi is None:
            raise ControlError(f"robot {self.robot_id} has no online state before its first pose")
        xi_x, xi_y = self._xi
        drift_x = drift_y = 0.0
        for j, a in self.weights.items():
            xi_j = neighbour_xi[j]
            drift_x += a * (float(xi_j[0]) - xi_x)
            drift_y += a * (float(xi_j[1]) - xi_y)
        rate_x, rate_y = self._gain * drift_x, self._gain * drift_y
        dt = 0.0 if self._last_s is None else robot_time_s - self._last_s
        self._last_s = robot_time_s
        dt = min(max(dt, 0.0), MAX_DT_S)
        xi_x, xi_y = xi_x + dt * rate_x, xi_y + dt * rate_y
        self._xi = (xi_x, xi_y)
        target_x, target_y = xi_x + self._offset_xy[0], xi_y + self._offset_xy[1]
        hand_x, hand_y = hand_xy(x_m, y_m, theta_rad, self._length_m)
        u_x = rate_x + K_TRACK * (target_x - hand_x)
        u_y = rate_y + K_TRACK * (target_y - hand_y)
        # np.hypot, not math.hypot: the same rounding as before, bit for bit.
        speed = float(np.hypot(u_x, u_y))
        if speed > self._cruise_m_s:
            cap = self._cruise_m_s / speed
            u_x, u_y = u_x * cap, u_y * cap
        goal = (
            target_x - self._length_m * math.cos(theta_rad),
            target_y - self._length_m * math.sin(theta_rad),
        )
        settled = float(np.hypot(drift_x, drift_y)) <= self._tolerance_m
        return HandTarget(goal, (u_x, u_y), settled)
