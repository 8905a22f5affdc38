"""Footprint safety filter: the last layer between the fuzzy controller and the wheels.

Beyond the paper. Each sonar echo is placed in the robot frame (the disc pose plus the range
along the beam centre and both beam edges). A candidate command (v, ω) is rolled out as a
constant-twist arc over ``horizon_s``; if any echo would come within ``margin_m`` of the footprint at any rollout
step (or, if it is already that close, any closer), the command is scaled down: first the linear speed, then the
turn, down to a stop. A robot therefore never drives its body onto anything its sonar sees,
whatever the rules asked for. Units: m, rad, s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from fleet.control.models import RobotModel

__all__ = ["FootprintFilter"]

_SCALES = ((1.0, 1.0), (0.5, 1.0), (0.0, 1.0), (0.0, 0.5), (0.0, 0.0))
_MEMORY_CAP = 400  # remembered points at most (16 discs x 3 points x a few scans)
_CELL_M = 0.05
_SEEN_THROUGH_M = 0.1  # a beam reading this much beyond a remembered point clears it


@dataclass
class FootprintFilter:
    """Rolls commands out against the echoes of one robot's sonar ring.

    Attributes:
        model: the robot model (footprint, sonar geometry, range limits).
        horizon_s: how far ahead a command is rolled out (s).
        step_s: rollout step (s).
        margin_m: clearance kept around the footprint (m).
        back_off_m_s: reversing speed when boxed in, for models with rear discs (m/s).
        memory_steps: scans an echo is remembered for (see :meth:`observe`).
    """

    model: RobotModel
    horizon_s: float = 0.8
    step_s: float = 0.1
    margin_m: float = 0.05
    back_off_m_s: float = 0.1
    memory_steps: int = 25

    def __post_init__(self) -> None:
        m = self.model
        self._hl0 = 0.5 * m.length_m
        self._hw0 = 0.5 * m.width_m
        # Echo points at the beam centre and at 60 % of the half beam each side: the full beam
        # edge makes every side echo look like it is in front and boxes robots in for nothing.
        half_beam = 0.3 * m.sonar_beam_rad
        self._rear_view = bool(
            any(abs(float(h)) > math.radians(120.0) for h in m.sonar_heading_rad)
        )
        self._rays = [
            (float(m.sonar_xy_m[i, 0]), float(m.sonar_xy_m[i, 1]),
             tuple((math.cos(h + d), math.sin(h + d)) for d in (-half_beam, 0.0, half_beam)))
            for i, h in enumerate(float(t) for t in m.sonar_heading_rad)
        ]  # fmt: skip
        self._steps = max(1, round(self.horizon_s / self.step_s))
        self._cos_half_beam = math.cos(0.5 * m.sonar_beam_rad)
        # Farthest a point within the margin of the body can be from its centre (the margin box
        # corner), so that no echo that matters is left out of a rollout.
        self._radius = math.hypot(self._hl0 + self.margin_m, self._hw0 + self.margin_m) + 0.01
        self._memory: list[tuple[float, float, int]] = []
        self._points: list[tuple[float, float]] = []
        # Echoes further than this cannot be reached within the horizon at top speed.
        self._reach_m = (
            m.max_v_m_s * self.horizon_s + math.hypot(self._hl0, self._hw0) + self.margin_m
        )

    def echoes(self, ranges_m: Sequence[float]) -> list[tuple[float, float]]:
        """Echo points (x forward, y left, m) of the readings below the sonar's maximum range."""
        top = self.model.sonar_max_m - 1e-6
        pts = []
        for (dx, dy, dirs), r in zip(self._rays, ranges_m, strict=False):
            if r >= top or r > self._reach_m:
                continue
            for c, s in dirs:
                pts.append((dx + r * c, dy + r * s))
        return pts

    def observe(self, x_m: float, y_m: float, theta_rad: float, ranges_m: Sequence[float]) -> None:
        """Take one scan at the (odometry) pose: what :meth:`filter` checks until the next one.

        Echoes are remembered in the odometry frame for ``memory_steps`` scans, so that what the
        ring saw a moment ago still counts once it is out of every beam (a robot beside or
        behind a P3-AT, a box corner the rear swings toward). A remembered point that a disc now
        sees through (its beam reads clearly further) is forgotten: it has moved away.
        """
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        fresh = self.echoes(ranges_m)
        kept: list[tuple[float, float, int]] = []
        points = list(fresh)
        for wx, wy, age in self._memory:
            if age >= self.memory_steps:
                continue
            qx, qy = wx - x_m, wy - y_m
            px, py = c * qx + s * qy, -s * qx + c * qy
            if (
                abs(px) > self._reach_m
                or abs(py) > self._reach_m
                or self._seen_through(px, py, ranges_m)
            ):
                continue
            kept.append((wx, wy, age + 1))
            points.append((px, py))
        # One remembered point per 5 cm cell, the newest: a static obstacle is seen every scan.
        cells: dict[tuple[int, int], tuple[float, float, int]] = {}
        for px, py in fresh:
            wx, wy = x_m + c * px - s * py, y_m + s * px + c * py
            cells[(math.floor(wx / _CELL_M), math.floor(wy / _CELL_M))] = (wx, wy, 0)
        for wx, wy, age in kept:
            cells.setdefault((math.floor(wx / _CELL_M), math.floor(wy / _CELL_M)), (wx, wy, age))
        self._memory = list(cells.values())[:_MEMORY_CAP]
        self._points = points

    def _seen_through(self, px: float, py: float, ranges_m: Sequence[float]) -> bool:
        """A disc's beam covers (px, py) and reads clearly further: the point is gone."""
        cos_half = self._cos_half_beam
        for (dx, dy, dirs), r in zip(self._rays, ranges_m, strict=False):
            ex, ey = px - dx, py - dy
            cx, cy = dirs[1]
            along = ex * cx + ey * cy
            if along <= 0.0 or r <= along:
                continue  # behind the disc, or not even as far as the reading along the axis
            dist = math.hypot(ex, ey)
            if along >= cos_half * dist and r > dist + _SEEN_THROUGH_M:
                return True
        return False

    def _clearance(self, px: float, py: float, x: float, y: float, c: float, s: float) -> float:
        """Signed distance (m, Chebyshev, conservative outside corners) of an echo to the body."""
        qx, qy = px - x, py - y
        return max(abs(c * qx + s * qy) - self._hl0, abs(-s * qx + c * qy) - self._hw0)

    def safe(self, v_m_s: float, omega_rad_s: float, echoes: list[tuple[float, float]]) -> bool:
        """True if rolling (v, ω) out keeps every echo out of the margin around the body.

        An echo already within the margin (the robot stopped close to something) may not come
        any closer, but the robot may turn or back away from it: that is how it gets out.
        """
        # Only echoes the body can reach within the horizon at this speed matter.
        reach = abs(v_m_s) * self.horizon_s + self._radius
        reach2 = reach * reach
        echoes = [(px, py) for px, py in echoes if px * px + py * py <= reach2]
        if not echoes:
            return True
        floors = [
            min(self.margin_m, self._clearance(px, py, 0.0, 0.0, 1.0, 0.0) - 1e-3)
            for px, py in echoes
        ]
        dt = self.step_s
        x = y = th = 0.0
        for _ in range(self._steps):
            # Exact arc integration of a constant twist over one step.
            if abs(omega_rad_s) > 1e-9:
                th2 = th + omega_rad_s * dt
                x += v_m_s / omega_rad_s * (math.sin(th2) - math.sin(th))
                y -= v_m_s / omega_rad_s * (math.cos(th2) - math.cos(th))
                th = th2
            else:
                x += v_m_s * dt * math.cos(th)
                y += v_m_s * dt * math.sin(th)
            c, s = math.cos(th), math.sin(th)
            for (px, py), floor in zip(echoes, floors, strict=True):
                if self._clearance(px, py, x, y, c, s) < floor:
                    return False
        return True

    def filter(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """The first of (v, ω), (v/2, ω), (0, ω), (0, ω/2), (0, 0) whose rollout is safe.

        Checked against the points of the last :meth:`observe`. A robot with a rear ring that
        would have to stop backs off instead (:meth:`_back_off`). A stop is always allowed.
        """
        echoes = self._points
        for kv, kw in _SCALES:
            v, w = v_m_s * kv, omega_rad_s * kw
            if self.safe(v, w, echoes):
                if v == 0.0 and w == 0.0 and self._rear_view and (v_m_s or omega_rad_s):
                    return self._back_off(omega_rad_s, echoes)
                return v, w
        return 0.0, 0.0

    def _back_off(
        self, omega_rad_s: float, echoes: list[tuple[float, float]]
    ) -> tuple[float, float]:
        """Boxed in with a rear ring: reverse slowly (turning as asked if safe) to get room.

        Two robots stopped nose to side would otherwise wait for each other for ever. A model
        without rear discs (the paper's P3-AT) never reverses: it cannot see where it would go.
        """
        for v, w in ((-self.back_off_m_s, omega_rad_s), (-self.back_off_m_s, 0.0)):
            if self.safe(v, w, echoes):
                return v, w
        return 0.0, 0.0
