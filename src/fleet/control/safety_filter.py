"""Footprint safety filter: the last layer between the fuzzy controller and the wheels.

Beyond the paper. Each sonar echo is placed in the robot frame (the disc pose plus the range
along the beam centre and both beam edges). A candidate command (v, ω) is rolled out as a
constant-twist arc over ``horizon_s``; if any echo would come within ``margin_m`` of the footprint
at any rollout step (or, if it is already that close, any closer), the command is scaled down:
first the linear speed, then the turn, down to a stop. A robot therefore never drives its body onto
anything its sonar sees, whatever the rules asked for. A robot that may neither go on nor turn
makes room instead: it moves slowly away from the echo nearest its body (:meth:`_make_room`).
Units: m, rad, s.

The rollouts run every control step for every robot, so they are numpy array expressions over
all rollout poses of all candidate commands x all echoes at once; the arc poses themselves are
integrated in scalar Python (a few steps), so that they are bit-for-bit the same whatever numpy
does with trigonometry.
"""

from __future__ import annotations

import math
import struct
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
# exactly those of the scalar formulation.
_ROUNDING_M = 1e-9
# Slack (m) of the float32 broad phase of _seen_through: float32 distances of a few metres are
# good to about 1e-6 m, so it passes every pair the exact test might find seen through.
_BROAD_SLACK_M = 1e-4
_NO_POINTS = np.zeros(0)
_NO_AGES = np.zeros(0, dtype=np.int64)
_NO_CELLS = np.zeros(0, dtype=complex)
_ANSWERS_CAP = 64  # filter answers kept for unchanged points at most
# Broad-phase pairs of _seen_through up to this many are tested in scalar floats (numpy's
# per-call set-up costs more for so few; measured on recorded scans).
_SCALAR_PAIRS = 16


@dataclass
class FootprintFilter:
    """Rolls commands out against the echoes of one robot's sonar ring.

    Attributes:
        model: the robot model (footprint, sonar geometry, range limits).
        horizon_s: how far ahead a command is rolled out (s).
        step_s: rollout step (s).
        margin_m: clearance kept around the footprint (m).
        back_off_m_s: speed at which a boxed-in robot makes room (m/s): forward, or in reverse
            for models with rear discs.
        memory_steps: scans an echo is remembered for (see :meth:`observe`).
    """

    model: RobotModel
    horizon_s: float = 1.2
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
        xy = np.array(m.sonar_xy_m, dtype=float).reshape(-1, 2)
        self._n_discs = len(heading)
        # Per disc and echo point, flat (3 D,), disc by disc: the disc position and the point's
        # direction (the beam centre in the middle); per disc (D,): position and beam centre (m).
        offsets = (-half_beam, 0.0, half_beam)
        self._ray_x = np.array([math.cos(h + d) for h in heading for d in offsets])
        self._ray_y = np.array([math.sin(h + d) for h in heading for d in offsets])
        self._disc_x, self._disc_y = xy[:, 0].copy(), xy[:, 1].copy()
        # Per echo point (2, 3 D): its disc's position and its direction.
        self._base_xy = np.array((np.repeat(self._disc_x, 3), np.repeat(self._disc_y, 3)))
        self._ray_xy = np.array((self._ray_x, self._ray_y))
        self._no_echo_m = m.sonar_max_m - 1e-6
        self._dir_x, self._dir_y = self._ray_x[1::3].copy(), self._ray_y[1::3].copy()
        # The same per disc as Python floats, for the scalar exact test (_seen_pairs).
        self._disc_xy = tuple(zip(self._disc_x.tolist(), self._disc_y.tolist(), strict=True))
        self._dir_xy = tuple(zip(self._dir_x.tolist(), self._dir_y.tolist(), strict=True))
        # Broad phase of _seen_through: x ax + y ay - offset gives, per disc (rows), the
        # distance of a robot-frame point along its beam axis (rows 0..D-1) and across it
        # (rows D..2D-1). Broadcast products rather than a matrix product (BLAS's overhead and
        # threads cost more than so small a product), in float32: it only has to be right to
        # _BROAD_SLACK_M, and a memory of a hundred points makes it the filter's largest array.
        ax = np.concatenate((self._dir_x, -self._dir_y))
        ay = np.concatenate((self._dir_y, self._dir_x))
        off = ax * np.concatenate((self._disc_x, self._disc_x))
        off += ay * np.concatenate((self._disc_y, self._disc_y))
        self._beam_ax, self._beam_ay = (
            ax.astype(np.float32)[:, None],
            ay.astype(np.float32)[:, None],
        )
        self._beam_offsets = off.astype(np.float32)[:, None]
        self._tan_half_beam_32 = np.float32(math.tan(0.5 * m.sonar_beam_rad))
        self._steps = max(1, round(self.horizon_s / self.step_s))
        self._cos_half_beam = math.cos(0.5 * m.sonar_beam_rad)
        # Farthest a point within the margin of the body can be from its centre (the margin box
        # corner), so that no echo that matters is left out of a rollout.
        self._radius = math.hypot(self._hl0 + self.margin_m, self._hw0 + self.margin_m) + 0.01
        # Echoes further than this cannot be reached within the horizon at top speed.
        self._reach_m = (
            m.max_v_m_s * self.horizon_s + math.hypot(self._hl0, self._hw0) + self.margin_m
        )
        # Remembered points in the odometry frame (m), their ages (scans) and their 5 cm cells
        # (x + i y cell indices), one point per cell, in the order the cells were first seen.
        self._mem_x = self._mem_y = _NO_POINTS
        self._mem_age = _NO_AGES
        self._mem_cell = _NO_CELLS
        # Points of the last scan in the robot frame (m) and their squared distances from the
        # centre (m^2); their floors (m, see :meth:`_floors`) once needed.
        self._px = self._py = self._r2 = _NO_POINTS
        self._r2_min = math.inf
        self._floor: np.ndarray | None = None
        # A robot standing still before the same readings: once its memory has settled (a scan
        # leaves it as it was) another such scan changes nothing, and filter gives the same
        # commands the same answers (kept, by the commands' bits, until the points change).
        self._scan: bytes | None = None
        self._settled = False
        self._answers: dict[bytes, tuple[float, float]] = {}

    def _ranges(self, ranges_m: Sequence[float]) -> np.ndarray:
        """The readings (m) as an array, one per disc at most (extra readings are ignored)."""
        return np.asarray(ranges_m, dtype=float).ravel()[: self._n_discs]

    def _echo_points(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Echo points (x forward, y left, m) of readings ``r`` (m): three per echoing disc.

        Disc by disc; a reading at the maximum range (no echo) or beyond ``_reach_m`` gives none.
        """
        # Per point rather than per disc, x and y as one array: fewer numpy calls.
        rs = r.repeat(3)
        keep = ~((rs >= self._no_echo_m) | (rs > self._reach_m))
        if not keep.any():
            return _NO_POINTS, _NO_POINTS
        n = rs.shape[0]
        points = (self._base_xy[:, :n] + rs * self._ray_xy[:, :n])[:, keep]
        return points[0], points[1]

    def echoes(self, ranges_m: Sequence[float]) -> list[tuple[float, float]]:
        """Echo points (x forward, y left, m) of the readings below the sonar's maximum range."""
        px, py = self._echo_points(self._ranges(ranges_m))
        return list(zip(px.tolist(), py.tolist(), strict=True))

    def observe(self, x_m: float, y_m: float, theta_rad: float, ranges_m: Sequence[float]) -> None:
        """Take one scan at the (odometry) pose: what :meth:`filter` checks until the next one.

        Echoes are remembered in the odometry frame for ``memory_steps`` scans, so that what the
        ring saw a moment ago still counts once it is out of every beam (a robot beside or
        behind a P3-AT, a box corner the rear swings toward). A remembered point that a disc now
        sees through (its beam reads clearly further) is forgotten: it has moved away.
        """
        r = self._ranges(ranges_m)
        scan = struct.pack("3d", x_m, y_m, theta_rad) + r.tobytes()
        before = None
        if scan == self._scan:
            if self._settled:
                return
            before = self._memory_bytes()
        self._observe(x_m, y_m, theta_rad, r)
        self._answers.clear()
        self._settled = before is not None and before == self._memory_bytes()
        self._scan = scan

    def _memory_bytes(self) -> bytes:
        """The memory, bit for bit."""
        return b"".join(
            a.tobytes() for a in (self._mem_x, self._mem_y, self._mem_age, self._mem_cell)
        )

    def _observe(self, x_m: float, y_m: float, theta_rad: float, r: np.ndarray) -> None:
        """:meth:`observe` of the readings ``r`` (m, one per disc)."""
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        fx, fy = self._echo_points(r)
        n_fresh = fx.shape[0]
        keep = _NO_AGES
        if self._mem_x.shape[0]:
            # Remembered points in the robot frame: (c qx + s qy, -s qx + c qy).
            qx, qy = self._mem_x - x_m, self._mem_y - y_m
            hx, hy = c * qx + s * qy, c * qy - s * qx
            drop = (self._mem_age >= self.memory_steps) | (
                np.maximum(np.abs(hx), np.abs(hy)) > self._reach_m
            )
            drop |= self._seen_through(hx, hy, r)
            keep = (~drop).nonzero()[0]
            if keep.shape[0]:
                hx, hy = hx.take(keep), hy.take(keep)
                if n_fresh == 0:
                    # Nothing fresh to merge: the remembered points keep their cells.
                    self._remember(keep, _NO_POINTS, _NO_POINTS, _NO_CELLS, _NO_AGES)
                    self._set_points(hx, hy)
                    return
                fx, fy = np.concatenate((fx, hx)), np.concatenate((fy, hy))
        if fx.shape[0] == 0:
            self._remember(_NO_AGES, _NO_POINTS, _NO_POINTS, _NO_CELLS, _NO_AGES)
            self._set_points(_NO_POINTS, _NO_POINTS)
            return
        # The fresh points in the odometry frame: (x + c px - s py, y + s px + c py).
        px, py = fx[:n_fresh], fy[:n_fresh]
        wx = (x_m + c * px) - s * py
        wy = (y_m + s * px) + c * py
        cell = np.empty(n_fresh, dtype=complex)
        cell.real, cell.imag = np.floor(wx / _CELL_M), np.floor(wy / _CELL_M)
        # One remembered point per 5 cm cell: a static obstacle is seen every scan. A cell
        # takes the place of its first fresh point and the newest one's position; remembered
        # points keep only the cells no fresh point took.
        same = cell[:, None] == cell[None, :]
        first = same.argmax(axis=1)
        newest = (n_fresh - 1) - same[:, ::-1].argmax(axis=1)
        rows = newest[first == np.arange(n_fresh)]
        if keep.shape[0]:
            # Remembered points whose cell a fresh point took (a sorted search).
            cells = np.sort(cell)
            kept = self._mem_cell.take(keep)
            at = np.minimum(np.searchsorted(cells, kept), n_fresh - 1)
            keep = keep[cells.take(at) != kept]
        self._remember(keep, wx.take(rows), wy.take(rows), cell.take(rows), rows)
        self._set_points(fx, fy)

    def _remember(
        self, keep: np.ndarray, wx: np.ndarray, wy: np.ndarray, cell: np.ndarray, rows: np.ndarray
    ) -> None:
        """New memory: fresh points (odometry frame, m; cells; any index array ``rows`` of their
        count), then the remembered points ``keep`` one scan older, at most ``_MEMORY_CAP``."""
        if keep.shape[0]:
            wx = np.concatenate((wx, self._mem_x.take(keep)))
            wy = np.concatenate((wy, self._mem_y.take(keep)))
            cell = np.concatenate((cell, self._mem_cell.take(keep)))
            age = np.concatenate(
                (np.zeros(rows.shape[0], dtype=np.int64), self._mem_age.take(keep) + 1)
            )
        else:
            age = np.zeros(rows.shape[0], dtype=np.int64)
        if wx.shape[0] > _MEMORY_CAP:
            wx, wy, cell, age = (
                wx[:_MEMORY_CAP],
                wy[:_MEMORY_CAP],
                cell[:_MEMORY_CAP],
                age[:_MEMORY_CAP],
            )
        self._mem_x, self._mem_y, self._mem_cell, self._mem_age = wx, wy, cell, age

    def _set_points(self, px: np.ndarray, py: np.ndarray) -> None:
        """Make (px, py) (robot frame, m) the points :meth:`filter` checks."""
        self._px, self._py = px, py
        self._floor = None
        if px.shape[0] == 0:
            self._r2, self._r2_min = _NO_POINTS, math.inf
            return
        self._r2 = px * px + py * py
        self._r2_min = float(self._r2.min())

    def _floors(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Per point (robot frame, m): the clearance (m) a rollout may not go below.

        The margin, or for a point already closer its clearance at the start pose less 1 mm,
        so that standing still is always safe.
        """
        here = np.maximum(np.abs(px) - self._hl0, np.abs(py) - self._hw0)
        return np.minimum(self.margin_m, here - 1e-3)

    def _seen_through(self, hx: np.ndarray, hy: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Per point (robot frame, m): a disc's beam covers it and reads (m) clearly further.

        A cheap broad phase (float32, all points x discs at once) keeps the pairs that are
        within the beam's cone and nearer than the reading less ``_SEEN_THROUGH_M``, with
        ``_BROAD_SLACK_M`` to spare; only those are tested exactly.
        """
        n, m, d = r.shape[0], hx.shape[0], self._n_discs
        axes = self._beam_ax * hx.astype(np.float32) + self._beam_ay * hy.astype(np.float32)
        axes -= self._beam_offsets
        along, across = axes[:n], axes[d : d + n]
        near = (r - (_SEEN_THROUGH_M - _BROAD_SLACK_M)).astype(np.float32)[:, None]
        maybe = (along < near) & (np.abs(across) <= self._tan_half_beam_32 * along + _BROAD_SLACK_M)
        pair = maybe.ravel().nonzero()[0]
        seen = np.zeros(m, dtype=bool)
        if pair.shape[0] == 0:
            return seen
        if pair.shape[0] <= _SCALAR_PAIRS:
            seen[self._seen_pairs(pair.tolist(), hx, hy, r)] = True
            return seen
        j, i = pair // m, pair % m
        ex = hx.take(i) - self._disc_x.take(j)
        ey = hy.take(i) - self._disc_y.take(j)
        along = ex * self._dir_x.take(j) + ey * self._dir_y.take(j)
        rj = r.take(j)
        dist = np.sqrt(ex * ex + ey * ey)
        # In front of the disc, within the half beam of its axis and seen through: all margins
        # positive (the reading is then beyond the point along the axis too).
        lo = np.minimum(along - self._cos_half_beam * dist, rj - (dist + _SEEN_THROUGH_M))
        ahead = along > 0.0
        hit = ahead & (lo > 0.0)
        for k in (ahead & (np.abs(lo) <= _ROUNDING_M)).nonzero()[0].tolist():
            d_m = math.hypot(float(ex[k]), float(ey[k]))
            hit[k] = bool(along[k] >= self._cos_half_beam * d_m and rj[k] > d_m + _SEEN_THROUGH_M)
        seen[i[hit]] = True
        return seen

    def _seen_pairs(
        self, pairs: list[int], hx: np.ndarray, hy: np.ndarray, r: np.ndarray
    ) -> list[int]:
        """The points (indices) of the broad phase's ``pairs`` (disc j, point i as j m + i)
        that are seen through: the exact test of :meth:`_seen_through` in scalar floats."""
        m, cos_half_beam = hx.shape[0], self._cos_half_beam
        seen = []
        for p in pairs:
            j, i = divmod(p, m)
            ex = hx.item(i) - self._disc_xy[j][0]
            ey = hy.item(i) - self._disc_xy[j][1]
            along = ex * self._dir_xy[j][0] + ey * self._dir_xy[j][1]
            if along <= 0.0:
                continue
            d_m = math.hypot(ex, ey)
            if along >= cos_half_beam * d_m and r.item(j) > d_m + _SEEN_THROUGH_M:
                seen.append(i)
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
        px: np.ndarray,
        py: np.ndarray,
        r2: np.ndarray,
        floor: np.ndarray | None,
        trig: dict[float, tuple[list[float], list[float]]] | None = None,
    ) -> list[bool]:
        """:meth:`safe` of each command against the points (px, py) (m), all rollouts at once.

        ``r2`` are the points' squared distances (m^2) and ``floor`` their floors (m,
        :meth:`_floors`; computed here when None); ``trig`` a cache of :meth:`_arc`'s to share.
        Only points the body can reach within the horizon at a command's speed take part in its
        check.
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
        # flatnonzero: numpy's stubs type any(axis=1) as maybe a scalar (it is 1-D here).
        todo = np.flatnonzero(near.any(axis=1)).tolist()
        if floor is None:
            floor = self._floors(px, py)
        if trig is None:
            trig = {}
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
        qx, qy = px.take(cols) - x, py.take(cols) - y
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
        points = np.asarray(echoes, dtype=float).reshape(-1, 2)
        px, py = points[:, 0], points[:, 1]
        return self._safe_batch(((v_m_s, omega_rad_s),), px, py, px * px + py * py, None)[0]

    def safe_many(self, commands: Sequence[tuple[float, float]]) -> list[bool]:
        """:meth:`safe` of each (v, ω) (m/s, rad/s) against the points of the last
        :meth:`observe`."""
        if self._floor is None and self._px.shape[0]:
            self._floor = self._floors(self._px, self._py)
        return self._safe_batch(commands, self._px, self._py, self._r2, self._floor)

    def _first_safe(self, commands: Sequence[tuple[float, float]]) -> int:
        """Index of the first of ``commands`` that :meth:`safe_many` finds safe, -1 if none.

        One command at a time: the first is safe in most steps, and each check is the same
        element by element as in a batch, so rolling the others out too is wasted work.
        """
        if self._floor is None:
            self._floor = self._floors(self._px, self._py)
        trig: dict[float, tuple[list[float], list[float]]] = {}
        for k, (v, w) in enumerate(commands):
            if self._safe_one(v, w, self._floor, trig):
                return k
        return -1

    def _safe_one(
        self,
        v_m_s: float,
        omega_rad_s: float,
        floor: np.ndarray,
        trig: dict[float, tuple[list[float], list[float]]],
    ) -> bool:
        """:meth:`_safe_batch` of the one command (v, ω) against the points of the last
        :meth:`observe` and their ``floor``, with the same float operations in fewer numpy
        calls."""
        reach = abs(v_m_s) * self.horizon_s + self._radius
        cols = (self._r2 <= reach * reach).nonzero()[0]
        if cols.shape[0] == 0:
            return True
        x, y, c, s = np.array(self._arc(v_m_s, omega_rad_s, trig))[:, :, None]
        qx, qy = self._px.take(cols) - x, self._py.take(cols) - y
        clear = np.maximum(np.abs(c * qx + s * qy) - self._hl0, np.abs(c * qy - s * qx) - self._hw0)
        return not bool((clear < floor.take(cols)).any())

    def filter(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """The first of (v, ω), (v/2, ω), (0, ω), (0, ω/2), (0, 0) whose rollout is safe.

        Checked against the points of the last :meth:`observe`. A robot that would have to
        stop makes room instead where it safely can (:meth:`_make_room`). A stop is always
        allowed.
        """
        asked = struct.pack("2d", v_m_s, omega_rad_s)
        answer = self._answers.get(asked)
        if answer is None:
            answer = self._filter(v_m_s, omega_rad_s)
            if len(self._answers) >= _ANSWERS_CAP:
                self._answers.clear()
            self._answers[asked] = answer
        return answer

    def _filter(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """:meth:`filter`, worked out."""
        commands = [(v_m_s * kv, omega_rad_s * kw) for kv, kw in _SCALES]
        # Nothing within reach of the first command: it is safe (the common case, kept cheap).
        reach = abs(commands[0][0]) * self.horizon_s + self._radius
        if self._r2_min > reach * reach:
            return commands[0]
        k = self._first_safe(commands)
        if k < 0:
            return 0.0, 0.0
        v, w = commands[k]
        if v == 0.0 and w == 0.0 and (v_m_s or omega_rad_s):
            return self._make_room(omega_rad_s)
        return v, w

    def _make_room(self, omega_rad_s: float) -> tuple[float, float]:
        """Boxed in: move slowly away from the echo nearest the body (turning as asked if
        safe), to get room; (0, 0) when that is not safe either.

        Two robots stopped nose to side would otherwise wait for each other for ever, and a
        robot with a box beside its rear could never turn in place (its corner swings into
        the box) nor reverse: it edges forward until the turn is clear. A model without rear
        discs (the paper's P3-AT) never reverses here: it cannot see where it would go.
        """
        # Only called after a stop: some point is within reach, so there is a nearest one.
        here = np.maximum(np.abs(self._px) - self._hl0, np.abs(self._py) - self._hw0)
        ahead = float(self._px[int(here.argmin())]) >= 0.0
        if ahead and not self._rear_view:
            return 0.0, 0.0
        speed = -self.back_off_m_s if ahead else self.back_off_m_s
        commands = ((speed, omega_rad_s), (speed, 0.0))
        k = self._first_safe(commands)
        return commands[k] if k >= 0 else (0.0, 0.0)
