"""Footprint safety filter: the last layer between the fuzzy controller and the wheels.

Beyond the paper. Each sonar echo is placed in the robot frame (the disc pose plus the range
along the beam centre and both beam edges). A candidate command (v, ω) is rolled out as a
constant-twist arc over ``horizon_s``; if any echo would come within ``margin_m`` of the footprint at any rollout
step (or, if it is already that close, any closer), the command is scaled down: first the linear speed, then the
turn, down to a stop. A robot therefore never drives its body onto anything its sonar sees,
whatever the rules asked for. Units: m, rad, s.

The rollouts run every control step for every robot, so they are numpy array expressions over
all rollout poses of all candidate commands x all echoes at once; the arc poses themselves are
integrated in scalar Python (a few steps), so that they are bit-for-bit the same whatever numpy
does with trigonometry.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fleet.control.models import RobotModel

__all__ = ["FootprintFilter"]

_SCALES = ((1.0, 1.0), (0.5, 1.0), (0.0, 1.0), (0.0, 0.5), (0.0, 0.0))
_MEMORY_CAP = 400  # remembered points at most (16 discs x 3 points x a few scans)
_CELL_M = 0.05
_SEEN_THROUGH_M = 0.1  # a beam reading this much beyond a remembered point clears it
# A distance computed with numpy may differ from math.hypot's in the last bits: a see-through
# test this close (m) to its threshold is decided again with math.hypot, so that decisions are
# exactly those of the scalar formulation. Also the slack of the broad phase in _seen_through.
_ROUNDING_M = 1e-9
_NO_POINTS = np.zeros((2, 0))
_NO_AGES = np.zeros(0, dtype=np.int64)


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
        heading = [float(h) for h in m.sonar_heading_rad]
        # Per disc and echo point (2, D, 3): the disc position and the unit direction of the
        # point (the beam centre in the middle); per disc (2, D): its position and beam centre.
        xy = np.array(m.sonar_xy_m, dtype=float).reshape(-1, 2)
        self._n_discs = len(heading)
        self._rays = np.array(
            [
                [[math.cos(h + d) for d in (-half_beam, 0.0, half_beam)] for h in heading],
                [[math.sin(h + d) for d in (-half_beam, 0.0, half_beam)] for h in heading],
            ]
        ).reshape(2, -1, 3)
        self._ray_base = np.repeat(xy.T[:, :, None], 3, axis=2)
        self._disc = xy.T.copy()
        self._disc_dir = self._rays[:, :, 1].copy()
        # Broad phase of _seen_through: (x, y) @ axes - offsets gives, per disc, the distance
        # along its beam axis and across it (columns D..2D) of a robot-frame point.
        perp = np.stack((-self._disc_dir[1], self._disc_dir[0]))
        self._beam_axes = np.concatenate((self._disc_dir, perp), axis=1)
        self._beam_offsets = np.concatenate(
            ((self._disc * self._disc_dir).sum(axis=0), (self._disc * perp).sum(axis=0))
        )
        self._tan_half_beam = math.tan(0.5 * m.sonar_beam_rad)
        self._steps = max(1, round(self.horizon_s / self.step_s))
        self._cos_half_beam = math.cos(0.5 * m.sonar_beam_rad)
        # Farthest a point within the margin of the body can be from its centre (the margin box
        # corner), so that no echo that matters is left out of a rollout.
        self._radius = math.hypot(self._hl0 + self.margin_m, self._hw0 + self.margin_m) + 0.01
        # Echoes further than this cannot be reached within the horizon at top speed.
        self._reach_m = (
            m.max_v_m_s * self.horizon_s + math.hypot(self._hl0, self._hw0) + self.margin_m
        )
        # Remembered points (2, M) in the odometry frame (m) and their ages (scans), one per
        # cell in the order the cells were first seen.
        self._memory = _NO_POINTS
        self._memory_age = _NO_AGES
        # Points (2, E) of the last scan in the robot frame (m) and their squared distances
        # from the centre (m^2); their floors (m, see :meth:`_floors`) when first needed.
        self._points = _NO_POINTS
        self._r2 = _NO_POINTS[0]
        self._r2_min = math.inf
        self._floor: np.ndarray | None = None

    def _ranges(self, ranges_m: Sequence[float]) -> np.ndarray:
        """The readings (m) as an array, one per disc at most (extra readings are ignored)."""
        return np.asarray(ranges_m, dtype=float).ravel()[: self._n_discs]

    def _echo_points(self, r: np.ndarray) -> np.ndarray:
        """Echo points (2, 3 x echoing discs) (x forward, y left, m) of readings ``r`` (m).

        Disc by disc, three points each; a reading at the maximum range (no echo) or beyond
        ``_reach_m`` gives none.
        """
        discs = (~((r >= self.model.sonar_max_m - 1e-6) | (r > self._reach_m))).nonzero()[0]
        if discs.shape[0] == 0:
            return _NO_POINTS
        pts = self._ray_base.take(discs, axis=1) + r.take(discs)[:, None] * self._rays.take(
            discs, axis=1
        )
        return pts.reshape(2, -1)

    def echoes(self, ranges_m: Sequence[float]) -> list[tuple[float, float]]:
        """Echo points (x forward, y left, m) of the readings below the sonar's maximum range."""
        px, py = self._echo_points(self._ranges(ranges_m)).tolist()
        return list(zip(px, py, strict=True))

    def observe(self, x_m: float, y_m: float, theta_rad: float, ranges_m: Sequence[float]) -> None:
        """Take one scan at the (odometry) pose: what :meth:`filter` checks until the next one.

        Echoes are remembered in the odometry frame for ``memory_steps`` scans, so that what the
        ring saw a moment ago still counts once it is out of every beam (a robot beside or
        behind a P3-AT, a box corner the rear swings toward). A remembered point that a disc now
        sees through (its beam reads clearly further) is forgotten: it has moved away.
        """
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        r = self._ranges(ranges_m)
        fresh = self._echo_points(r)
        n_fresh = fresh.shape[1]
        here, keep = _NO_POINTS, _NO_AGES
        if self._memory.shape[1]:
            # Remembered points in the robot frame: (c qx + s qy, c qy - s qx).
            q = self._memory - np.array([[x_m], [y_m]])
            here = c * q + np.array([[s], [-s]]) * q[::-1]
            far = np.abs(here)
            drop = (self._memory_age >= self.memory_steps) | (
                np.maximum(far[0], far[1]) > self._reach_m
            )
            drop |= self._seen_through(here, r)
            keep = (~drop).nonzero()[0]
        if keep.shape[0] == 0:
            self._memory, self._memory_age = _NO_POINTS, _NO_AGES
            if n_fresh == 0:
                self._set_points(_NO_POINTS)
                return
            points, age = fresh, np.zeros(n_fresh, dtype=np.int64)
            world = self._to_world(fresh, x_m, y_m, c, s)
        else:
            kept = here.take(keep, axis=1)
            kept_world = self._memory.take(keep, axis=1)
            kept_age = self._memory_age.take(keep) + 1
            if n_fresh == 0:
                # Remembered points have a cell each already (see below): nothing to merge.
                self._memory, self._memory_age = kept_world, kept_age
                self._set_points(kept)
                return
            points = np.concatenate((fresh, kept), axis=1)
            world = np.concatenate((self._to_world(fresh, x_m, y_m, c, s), kept_world), axis=1)
            age = np.concatenate((np.zeros(n_fresh, dtype=np.int64), kept_age))
        # One remembered point per 5 cm cell: a static obstacle is seen every scan. Cells keep
        # the order they were first seen in; a later fresh point replaces an earlier one in its
        # cell (the newest wins), a remembered point only keeps a cell no fresh point took; so
        # the remembered points always have a cell each.
        cx, cy = np.floor(world / _CELL_M).tolist()
        keys = list(zip(cx, cy, strict=True))
        cells = dict(zip(keys[:n_fresh], range(n_fresh)))
        taken = cells.keys() & keys[n_fresh:]
        if len(cells) == n_fresh and not taken and len(keys) <= _MEMORY_CAP:
            self._memory, self._memory_age = world, age
        else:
            rows = list(cells.values())
            rows += [k for k in range(n_fresh, len(keys)) if keys[k] not in taken]
            rows = np.array(rows[:_MEMORY_CAP], dtype=np.int64)
            self._memory, self._memory_age = world.take(rows, axis=1), age.take(rows)
        self._set_points(points)

    @staticmethod
    def _to_world(points: np.ndarray, x_m: float, y_m: float, c: float, s: float) -> np.ndarray:
        """Robot-frame ``points`` (2, E) (m) in the frame of the pose (x, y, cos θ, sin θ) (m)."""
        # (x + c px - s py, y + s px + c py), summed in that order.
        return (np.array([[x_m], [y_m]]) + np.array([[c], [s]]) * points[0]) + np.array(
            [[-s], [c]]
        ) * points[1]

    def _set_points(self, points: np.ndarray) -> None:
        """Make ``points`` (2, E) (robot frame, m) what :meth:`filter` checks."""
        self._points = points
        self._floor = None
        if points.shape[1] == 0:
            self._r2, self._r2_min = _NO_POINTS[0], math.inf
            return
        self._r2 = points[0] * points[0] + points[1] * points[1]
        self._r2_min = float(self._r2.min())

    def _floors(self, points: np.ndarray) -> np.ndarray:
        """Per point (2, E) (robot frame, m): the clearance (m) a rollout may not go below.

        The margin, or for a point already closer its clearance at the start pose less 1 mm,
        so that standing still is always safe.
        """
        a = np.abs(points)
        return np.minimum(self.margin_m, np.maximum(a[0] - self._hl0, a[1] - self._hw0) - 1e-3)

    def _seen_through(self, here: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Per point (2, M) (robot frame, m): a disc's beam covers it and reads (m) clearly further.

        A cheap broad phase (one product for all points x discs) keeps the pairs that are
        within the beam's cone and nearer than the reading less ``_SEEN_THROUGH_M``, with some
        slack for rounding; only those are tested exactly.
        """
        n = r.shape[0]
        axes = here.T @ self._beam_axes - self._beam_offsets
        along, across = axes[:, :n], axes[:, self._n_discs : self._n_discs + n]
        maybe = (along < r - (_SEEN_THROUGH_M - _ROUNDING_M)) & (
            np.abs(across) <= self._tan_half_beam * along + _ROUNDING_M
        )
        pair = maybe.ravel().nonzero()[0]
        seen = np.zeros(here.shape[1], dtype=bool)
        if pair.shape[0] == 0:
            return seen
        i, j = pair // n, pair % n
        ex = here[0].take(i) - self._disc[0].take(j)
        ey = here[1].take(i) - self._disc[1].take(j)
        along = ex * self._disc_dir[0].take(j) + ey * self._disc_dir[1].take(j)
        rj = r.take(j)
        dist = np.sqrt(ex * ex + ey * ey)
        # In front of the disc, within the half beam of its axis and seen through: all margins
        # positive (the reading is then beyond the point along the axis too).
        lo = np.minimum(along - self._cos_half_beam * dist, rj - (dist + _SEEN_THROUGH_M))
        ahead = along > 0.0
        hit = ahead & (lo > 0.0)
        for k in (ahead & (np.abs(lo) <= _ROUNDING_M)).nonzero()[0].tolist():
            d = math.hypot(float(ex[k]), float(ey[k]))
            hit[k] = bool(along[k] >= self._cos_half_beam * d and rj[k] > d + _SEEN_THROUGH_M)
        seen[i[hit]] = True
        return seen

    def _arc(
        self, v_m_s: float, omega_rad_s: float, trig: dict[float, tuple[list[float], list[float]]]
    ) -> tuple[list[float], list[float], list[float], list[float]]:
        """Poses (x m, y m, cos θ, sin θ) after each rollout step of the constant twist (v, ω).

        ``trig`` caches sin θ and cos θ of the steps by ω, shared by commands that only
        differ in v.
        """
        n, dt = self._steps, self.step_s
        if abs(omega_rad_s) <= 1e-9:
            x, step, xs = 0.0, v_m_s * dt, []
            for _ in range(n):
                x += step
                xs.append(x)
            return xs, [0.0] * n, [1.0] * n, [0.0] * n
        if omega_rad_s not in trig:
            th, sines, cosines = 0.0, [], []
            for _ in range(n):
                th = th + omega_rad_s * dt
                sines.append(math.sin(th))
                cosines.append(math.cos(th))
            trig[omega_rad_s] = sines, cosines
        sines, cosines = trig[omega_rad_s]
        if v_m_s == 0.0:
            return [0.0] * n, [0.0] * n, cosines, sines
        # Exact arc integration of a constant twist over each step.
        radius = v_m_s / omega_rad_s
        x = y = 0.0
        s0, c0 = 0.0, 1.0
        xs, ys = [], []
        for s1, c1 in zip(sines, cosines, strict=True):
            x += radius * (s1 - s0)
            y -= radius * (c1 - c0)
            xs.append(x)
            ys.append(y)
            s0, c0 = s1, c1
        return xs, ys, cosines, sines

    def _safe_batch(
        self,
        commands: Sequence[tuple[float, float]],
        points: np.ndarray,
        r2: np.ndarray,
        floor: np.ndarray | None,
    ) -> list[bool]:
        """:meth:`safe` of each command against ``points`` (2, E) (m), all rollouts at once.

        ``r2`` are the points' squared distances (m^2) and ``floor`` their floors (m,
        :meth:`_floors`; computed here when None). Only points the body can reach within the
        horizon at a command's speed take part in its check.
        """
        reach2 = []
        for v, _ in commands:
            reach = abs(v) * self.horizon_s + self._radius
            reach2.append(reach * reach)
        ok = [True] * len(commands)
        # Points within reach of the farthest reaching command; the others' are a subset.
        cols = (r2 <= max(reach2, default=0.0)).nonzero()[0]
        if cols.shape[0] == 0:
            return ok
        near = r2.take(cols)[None, :] <= np.array(reach2)[:, None]
        todo = near.any(axis=1).nonzero()[0].tolist()
        if floor is None:
            floor = self._floors(points)
        trig: dict[float, tuple[list[float], list[float]]] = {}
        xs: list[float] = []
        ys: list[float] = []
        cs: list[float] = []
        ss: list[float] = []
        for k in todo:
            x, y, c, s = self._arc(*commands[k], trig)
            xs += x
            ys += y
            cs += c
            ss += s
        x, y, c, s = np.array((xs, ys, cs, ss))[:, :, None]
        p = points.take(cols, axis=1)
        qx, qy = p[0] - x, p[1] - y
        clear = np.maximum(np.abs(c * qx + s * qy) - self._hl0, np.abs(c * qy - s * qx) - self._hw0)
        hits = (clear < floor.take(cols)).reshape(len(todo), self._steps, -1).any(axis=1)
        hits &= near.take(todo, axis=0)
        for k, hit in zip(todo, hits.any(axis=1).tolist(), strict=True):
            ok[k] = not hit
        return ok

    def safe(self, v_m_s: float, omega_rad_s: float, echoes: list[tuple[float, float]]) -> bool:
        """True if rolling (v, ω) out keeps every echo out of the margin around the body.

        An echo already within the margin (the robot stopped close to something) may not come
        any closer, but the robot may turn or back away from it: that is how it gets out.
        """
        points = np.asarray(echoes, dtype=float).reshape(-1, 2).T
        r2 = points[0] * points[0] + points[1] * points[1]
        return self._safe_batch(((v_m_s, omega_rad_s),), points, r2, None)[0]

    def safe_many(self, commands: Sequence[tuple[float, float]]) -> list[bool]:
        """:meth:`safe` of each (v, ω) (m/s, rad/s) against the points of the last :meth:`observe`."""
        if self._floor is None and self._points.shape[1]:
            self._floor = self._floors(self._points)
        return self._safe_batch(commands, self._points, self._r2, self._floor)

    def filter(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """The first of (v, ω), (v/2, ω), (0, ω), (0, ω/2), (0, 0) whose rollout is safe.

        Checked against the points of the last :meth:`observe`. A robot with a rear ring that
        would have to stop backs off instead (:meth:`_back_off`). A stop is always allowed.
        """
        commands = [(v_m_s * kv, omega_rad_s * kw) for kv, kw in _SCALES]
        # Nothing within reach of the first command: it is safe (the common case, kept cheap).
        reach = abs(commands[0][0]) * self.horizon_s + self._radius
        if self._r2_min > reach * reach:
            return commands[0]
        for (v, w), ok in zip(commands, self.safe_many(commands), strict=True):
            if ok:
                if v == 0.0 and w == 0.0 and self._rear_view and (v_m_s or omega_rad_s):
                    return self._back_off(omega_rad_s)
                return v, w
        return 0.0, 0.0

    def _back_off(self, omega_rad_s: float) -> tuple[float, float]:
        """Boxed in with a rear ring: reverse slowly (turning as asked if safe) to get room.

        Two robots stopped nose to side would otherwise wait for each other for ever. A model
        without rear discs (the paper's P3-AT) never reverses: it cannot see where it would go.
        """
        commands = ((-self.back_off_m_s, omega_rad_s), (-self.back_off_m_s, 0.0))
        for (v, w), ok in zip(commands, self.safe_many(commands), strict=True):
            if ok:
                return v, w
        return 0.0, 0.0
