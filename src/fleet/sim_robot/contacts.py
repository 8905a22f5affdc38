"""Blocking and contacts: which robots a step's overlaps stop, and the contact events.

Blocking: a robot whose next pose would overlap an obstacle or another robot does not move that
step and its velocity drops to 0 (a stall, as a Pioneer pushing a box). A robot already
overlapping something may move freely so that it can be driven out. Contacts are counted as
events: a pair (robot-robot or robot-obstacle) starts touching when a step finds their
footprints overlapping (attempted or actual) and stops touching once they are more than
:data:`CONTACT_RELEASE_M` apart. Bounding circles make a broad phase; the few near pairs are
tested exactly, in scalar Python when they are few (bit-identical to the numpy tests, and
cheaper than numpy's per-call overhead for so few). Lengths in m.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from fleet.sim_robot.geometry import (
    point_rect_distance,
    rect_circle_overlap,
    rect_pair_overlap,
    rect_rect_distance,
    rects_overlap,
)
from fleet.sim_robot.kinematics import Motion
from fleet.sim_robot.shapes import Bodies, Obstacles, footprints

__all__ = ["CONTACT_RELEASE_M", "Blocking", "Contacts"]

# Larger than the longest step a robot can take (1.2 m/s x 20 ms), so a robot stalled against a
# surface stays "touching" while it creeps.
CONTACT_RELEASE_M = 0.03
_NO_PAIRS = np.zeros(0, dtype=np.int64)
# Up to this many pairs, exact overlap tests run one by one in scalar Python.
_SCALAR_PAIRS = 16


class Blocking(NamedTuple):
    """What a step's overlaps do: ``moved`` (N,) the robots that move (None: all of them);
    the robot-obstacle pairs ``(ro_i, ro_k)`` and robot pairs ``(rr_i < rr_j)`` that overlapped
    (attempted or actual)."""

    moved: np.ndarray | None
    ro_i: np.ndarray
    ro_k: np.ndarray
    rr_i: np.ndarray
    rr_j: np.ndarray

    @property
    def touching(self) -> bool:
        """Some pair overlapped."""
        return bool(self.ro_i.shape[0] or self.rr_i.shape[0])


class Contacts:
    """Which robots are blocked, and which pairs touch; the contact event counters.

    Attributes:
        events_robot_robot, events_robot_obstacle: contacts begun so far.
    """

    def __init__(self, obstacles: Obstacles, bodies: Bodies) -> None:
        self._obs = obstacles
        self._bodies = bodies
        n, bound = bodies.bound.shape[0], bodies.bound
        # Broad phase: squared sums of bounding radii, robot x obstacle and robot x robot.
        # Pairs farther apart than these cannot touch; the diagonal (and lower triangle) of
        # the robot matrix is -1 so that each pair is tested once and never with itself.
        all_c = np.concatenate((obstacles.c, obstacles.circ_c))
        all_bound = np.concatenate((obstacles.rect_bound, obstacles.circ_r))
        near_obs2 = (bound[:, None] + all_bound[None, :]) ** 2
        near_rr = (bound[:, None] + bound[None, :]) ** 2
        self._n_obs = near_obs2.shape[1]
        self._near_rr2 = np.where(np.triu(np.ones_like(near_rr, dtype=bool), 1), near_rr, -1.0)
        # Both at once, robots after the obstacles (one broad phase per step), with a buffer
        # for their centres (the robots' part is written each step).
        self._near_all2 = np.concatenate((near_obs2, self._near_rr2), axis=1)
        self._broad_x = np.concatenate((all_c[:, 0].copy(), np.zeros(n)))
        self._broad_y = np.concatenate((all_c[:, 1].copy(), np.zeros(n)))
        # Every robot moves (none reverted): read-only, copied before any is marked stopped.
        self._all_moved = np.ones(n, dtype=bool)
        self._all_moved.setflags(write=False)
        self._rr = np.zeros((n, n), dtype=bool)
        self._ro = np.zeros((n, obstacles.count), dtype=bool)
        # Counts of open contacts, so that a contact-free step skips the bookkeeping.
        self._n_ro = 0
        self._n_rr = 0
        self.events_robot_robot = 0
        self.events_robot_obstacle = 0

    @property
    def open(self) -> bool:
        """Some pair is touching."""
        return bool(self._n_ro or self._n_rr)

    def in_contact(self, i: int) -> bool:
        """Whether robot ``i`` is touching an obstacle or another robot."""
        return bool(self._ro[i].any() or self._rr[i].any())

    def pairs(self, ids: Sequence[int]) -> tuple[tuple[str, str], ...]:
        """Pairs touching, as ("robot<id>", "robot<id>" | "box<k>" | "wall<k>" | ...)."""
        if not self.open:
            return ()
        pairs = []
        for i, j in zip(*np.nonzero(np.triu(self._rr, 1)), strict=True):
            pairs.append((f"robot{ids[i]}", f"robot{ids[j]}"))
        for i, k in zip(*np.nonzero(self._ro), strict=True):
            pairs.append((f"robot{ids[i]}", self._obs.names[k]))
        return tuple(pairs)

    # ---------------------------------------------------------------------- blocking
    def resolve(self, x: np.ndarray, y: np.ndarray, th: np.ndarray, motion: Motion) -> Blocking:
        """Which robots of ``motion`` (from poses x, y, th) overlaps block, and the pairs."""
        nx, ny, nth, changed = motion.x, motion.y, motion.th, motion.changed
        # Broad phase at the new poses, bounding circles of every robot against every obstacle
        # and every other robot; exact tests only for the few near pairs.
        ro_i, ro_k = _NO_PAIRS, _NO_PAIRS
        near_rr = None
        n_obs = self._n_obs
        if n_obs:
            px, py = self._broad_x, self._broad_y
            px[n_obs:], py[n_obs:] = nx, ny
            dx, dy = nx[:, None] - px, ny[:, None] - py
            near = dx * dx + dy * dy < self._near_all2
            ro_i, ro_k = near[:, :n_obs].nonzero()
            near_rr = near[:, n_obs:]
        moved = None
        if ro_i.shape[0]:
            hit = self._obstacle_pairs_overlap(ro_i, ro_k, nx, ny, nth)
            ro_i, ro_k = ro_i[hit], ro_k[hit]
            if ro_i.shape[0]:
                # Pairs already overlapping before the step do not block (drive out freely).
                old = self._obstacle_pairs_overlap(ro_i, ro_k, x, y, th)
                stopper = ro_i[~old]
                stopped = stopper[changed[stopper]]
                if stopped.shape[0]:
                    moved = np.ones(x.shape[0], dtype=bool)
                    moved[stopped] = False
        moved, rr_i, rr_j = self._robot_blocking((x, y, th), motion, moved, near_rr)
        return Blocking(moved, ro_i, ro_k, rr_i, rr_j)

    def _robot_blocking(
        self,
        pose: tuple[np.ndarray, np.ndarray, np.ndarray],
        motion: Motion,
        moved: np.ndarray | None,
        near_rr: np.ndarray | None,
    ) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """Robot x robot blocking on top of the robots ``moved`` leaves (None: all) moving.

        Each pass reverts at least one moving robot, so n + 1 passes always suffice; with
        every robot at its old pose only pre-existing overlaps remain. ``near_rr``: the broad
        phase's robot pairs at the new poses, if it ran.
        """
        x, y, th = pose
        nx, ny, nth, changed = motion.x, motion.y, motion.th, motion.changed
        reverted = moved is not None
        mv = self._all_moved if moved is None else moved
        rr_i, rr_j = _NO_PAIRS, _NO_PAIRS
        fx, fy, fth = nx, ny, nth
        for _ in range(x.shape[0] + 1):
            if reverted:
                fx, fy = np.where(mv, nx, x), np.where(mv, ny, y)
                fth = np.where(mv, nth, th)
            if reverted or near_rr is None:
                i, j = self._near_robot_pairs(fx, fy)
            else:
                i, j = near_rr.nonzero()
            if i.shape[0] == 0:
                break
            ov = self._robot_pairs_overlap(i, j, fx, fy, fth)
            if not ov.any():
                break
            i, j = i[ov], j[ov]
            rr_i, rr_j = np.concatenate((rr_i, i)), np.concatenate((rr_j, j))
            new = ~self._robot_pairs_overlap(i, j, x, y, th)
            ends = np.concatenate((i[new], j[new]))
            newly = ends[mv[ends] & changed[ends]]
            if newly.shape[0] == 0:
                break
            if not reverted:
                mv = mv.copy()
            mv[newly] = False
            reverted = True
        return (mv if reverted else None), rr_i, rr_j

    def _obstacle_pairs_overlap(
        self, i: np.ndarray, k: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> np.ndarray:
        """Overlap of robot i (at pose arrays x, y, th) with obstacle k, for each pair."""
        obs, bodies = self._obs, self._bodies
        ks = k.tolist()
        if len(ks) <= _SCALAR_PAIRS and max(ks) < obs.n_rects:
            xs, ys = x.tolist(), y.tolist()
            cs, ss = np.cos(th).tolist(), np.sin(th).tolist()
            half, rects = bodies.half_t, obs.rect_t
            hits = [
                rect_pair_overlap((xs[a], ys[a]), half[a], (cs[a], ss[a]), *rects[b])
                for a, b in zip(i.tolist(), ks, strict=True)
            ]
            return np.array(hits, dtype=bool)
        c, u = footprints(x[i], y[i], th[i])
        h = bodies.half[i]
        out = np.empty(i.shape[0], dtype=bool)
        rect = k < obs.n_rects
        if rect.any():
            kr = k[rect]
            out[rect] = rects_overlap(c[rect], h[rect], u[rect], obs.c[kr], obs.h[kr], obs.u[kr])
        circ = ~rect
        if circ.any():
            kc = k[circ] - obs.n_rects
            out[circ] = rect_circle_overlap(
                c[circ], h[circ], u[circ], obs.circ_c[kc], obs.circ_r[kc]
            )
        return out

    def _robot_pairs_overlap(
        self, i: np.ndarray, j: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> np.ndarray:
        """Overlap of robots i and j (at pose arrays x, y, th), for each pair."""
        if i.shape[0] <= _SCALAR_PAIRS:
            xs, ys = x.tolist(), y.tolist()
            cs, ss = np.cos(th).tolist(), np.sin(th).tolist()
            half = self._bodies.half_t
            hits = [
                rect_pair_overlap(
                    (xs[a], ys[a]), half[a], (cs[a], ss[a]), (xs[b], ys[b]), half[b], (cs[b], ss[b])
                )
                for a, b in zip(i.tolist(), j.tolist(), strict=True)
            ]
            return np.array(hits, dtype=bool)
        ci, ui = footprints(x[i], y[i], th[i])
        cj, uj = footprints(x[j], y[j], th[j])
        h = self._bodies.half
        return rects_overlap(ci, h[i], ui, cj, h[j], uj)

    def _near_robot_pairs(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i < j) of robots whose bounding circles overlap."""
        dx = x[:, None] - x[None, :]
        dy = y[:, None] - y[None, :]
        i, j = np.nonzero(dx * dx + dy * dy < self._near_rr2)
        return i, j

    # ---------------------------------------------------------------------- contacts
    def update(self, block: Blocking, x: np.ndarray, y: np.ndarray, th: np.ndarray) -> None:
        """Open contacts for the pairs ``block`` found overlapping, close those now (at poses
        x, y, th) farther apart than the release gap."""
        ro_i, ro_k, rr_i, rr_j = block.ro_i, block.ro_k, block.rr_i, block.rr_j
        if ro_i.shape[0]:
            fresh = ~self._ro[ro_i, ro_k]
            self.events_robot_obstacle += int(fresh.sum())
        if self._n_ro or ro_i.shape[0]:
            stay = self._ro.copy()
            stay[ro_i, ro_k] = False
            self._ro[ro_i, ro_k] = True
            if stay.any():
                i, k = np.nonzero(stay)
                far = self._robot_obstacle_distance(i, k, x, y, th) > CONTACT_RELEASE_M
                self._ro[i[far], k[far]] = False
            self._n_ro = int(self._ro.sum())

        if rr_i.shape[0]:
            # Each pair once (the blocking passes can find one twice); a dict keeps the order.
            pairs = dict.fromkeys(zip(rr_i.tolist(), rr_j.tolist(), strict=True))
            rr_i, rr_j = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
            fresh = ~self._rr[rr_i, rr_j]
            self.events_robot_robot += int(fresh.sum())
        if self._n_rr or rr_i.shape[0]:
            stay = np.triu(self._rr, 1)
            stay[rr_i, rr_j] = False
            self._rr[rr_i, rr_j] = True
            self._rr[rr_j, rr_i] = True
            if stay.any():
                i, j = np.nonzero(stay)
                c, u = footprints(x, y, th)
                h = self._bodies.half
                far = rect_rect_distance(c[i], h[i], u[i], c[j], h[j], u[j]) > CONTACT_RELEASE_M
                self._rr[i[far], j[far]] = False
                self._rr[j[far], i[far]] = False
            # Symmetric with a clear diagonal: each open pair is two entries.
            self._n_rr = int(self._rr.sum()) // 2

    def _robot_obstacle_distance(
        self, i: np.ndarray, k: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> np.ndarray:
        """Footprint-to-obstacle distances (m) for pairs (robot index i, obstacle index k)."""
        obs = self._obs
        c, u = footprints(x[i], y[i], th[i])
        h = self._bodies.half[i]
        out = np.empty(i.shape[0])
        rect = k < obs.n_rects
        if rect.any():
            kr = k[rect]
            out[rect] = rect_rect_distance(
                c[rect], h[rect], u[rect], obs.c[kr], obs.h[kr], obs.u[kr]
            )
        if (~rect).any():
            kc = k[~rect] - obs.n_rects
            d = point_rect_distance(obs.circ_c[kc], c[~rect], h[~rect], u[~rect])
            out[~rect] = np.maximum(d - obs.circ_r[kc], 0.0)
        return out
