"""Escape with a progress guarantee: a route through the sonar memory under the freespace
assumption.

Beyond the paper. The Fig. 5 rules are reactive: a robot in a U-shaped pocket that opens away
from its goal turns back into it for ever, and two robots before a gap stop for good. Here the
sonar echoes (in the odometry frame, after removing those explained by other robots' shared
poses) go into an :class:`ObstacleMemory` of 0.1 m cells, each remembered for ``memory_s``.
The route is the cheapest 8-connected grid path from the robot to the goal through that memory,
with every cell not yet seen taken as free (the freespace assumption of planning in unknown
terrain: Stentz's D*, Koenig and Likhachev's D* Lite). The rules then drive toward the
farthest point of that route the robot can see in a straight line (the *subgoal*), so that
they keep doing what the paper designed them for, locally, and the route does the rest.

Progress guarantee: in a static world, every time the route is blocked the robot has seen a
new obstacle cell; there are finitely many, so the robot either reaches the goal or finds that
no route exists (the goal is enclosed or inside an obstacle), which is reported as unreachable
rather than reached. This holds while cells are remembered (``memory_s`` is longer than any
detour takes); cells a disc now sees through are forgotten at once (something moved away).

Cells within the robot's half width plus ``clearance_m`` of an echo are *lethal* (the body
would touch); cells within its enclosing radius plus ``comfort_m`` cost extra, so routes keep
off walls and pass gaps in the middle. Units: m, s.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["EscapeConfig", "ObstacleMemory", "Route", "RoutePlanner"]

_SQRT2 = math.sqrt(2.0)
# The octile distance of (di, dj) cells is di + dj + (sqrt 2 - 2) min(di, dj).
_OCTILE = _SQRT2 - 2.0
# Extra cost (cells) of each step between lethal cells: leaving them is allowed, dearly (tuned).
_LEAVE_LETHAL_COST = 50.0
# A segment's samples checked one by one before the rest go as one array expression.
_SCALAR_SAMPLES = 64
# Echo cells marked one by one rather than as one array expression (see ObstacleMemory._mark).
_FEW_KEYS = 4
_NEIGHBOURS = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, _SQRT2),
    (1, -1, _SQRT2),
    (-1, 1, _SQRT2),
    (-1, -1, _SQRT2),
)


@dataclass(frozen=True)
class EscapeConfig:
    """Tuning of the memory and the route (all tuned on `fleet bench nav` scenarios).

    Attributes:
        cell_m: grid cell size (m).
        memory_s: how long an echo cell is remembered without being seen again (s).
        clearance_m: lethal margin beyond the half width (m).
        comfort_m: costly margin beyond the enclosing radius (m).
        comfort_cost: extra cost per cell step inside the comfort margin (cells).
        window_margin_m: the route is searched in the box around robot and goal grown by this (m).
        max_window_m: largest side of that box (m); a goal further away is approached first.
        lookahead_m: the subgoal is at most this far along the route (m).
        sight_m: straight lines to subgoals keep this far beyond the enclosing radius from
            echoes (m): the rules' goal-visible corridor then sees the subgoal.
        min_subgoal_m: a subgoal nearer than this (m) is pushed along the route as far as a
            lethal-free straight line goes (else the P law, ~ distance, would creep).
        replan_s: a route that does not reach the goal is planned again after this long (s);
            one that does is kept until it is blocked or the robot strays from it.
        stray_m: the robot is this far from its route (m): plan again.
        max_expansions: bound on the search (cells).
        echo_range_m: readings beyond this are not put into the memory (m): a 30° beam
            places its echo ever less precisely with range.
        free_short_m: cells this far short of an echo along the beam are cleared (m).
    """

    cell_m: float = 0.1
    memory_s: float = 40.0
    clearance_m: float = 0.06
    comfort_m: float = 0.2
    comfort_cost: float = 3.0
    window_margin_m: float = 3.0
    max_window_m: float = 26.0
    lookahead_m: float = 2.5
    sight_m: float = 0.05
    min_subgoal_m: float = 0.6
    replan_s: float = 3.0
    stray_m: float = 1.0
    max_expansions: int = 20_000
    echo_range_m: float = 2.5
    free_short_m: float = 0.25


class _Layers:
    """Per-cell counters on a dense grid (layers x cells) that grows to hold every cell it is
    given; a cell outside reads 0."""

    # Cells added on each side when the grid grows (a robot drives on: fewer regrowths).
    _PAD = 32

    def __init__(self, n_layers: int) -> None:
        self.i0 = self.j0 = 0
        self.a = np.zeros((n_layers, 0, 0), dtype=np.int16)

    def hold(self, i_lo: int, i_hi: int, j_lo: int, j_hi: int) -> None:
        """Grow the grid to hold cells i_lo..i_hi x j_lo..j_hi (inclusive) off its edge."""
        n_l, ni, nj = self.a.shape
        i0, j0 = self.i0, self.j0
        # Strictly inside: the edge cells stay unmarked (see :meth:`any`).
        if ni and i0 < i_lo and i_hi < i0 + ni - 1 and j0 < j_lo and j_hi < j0 + nj - 1:
            return
        # Only the block that holds marks moves over: the grid follows the memory as the
        # robot drives on rather than growing to everywhere it has been.
        used = np.count_nonzero(self.a, axis=0)
        rows = np.flatnonzero(np.count_nonzero(used, axis=1))
        cols = np.flatnonzero(np.count_nonzero(used, axis=0))
        held = (
            (int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
            if rows.shape[0]
            else None
        )
        if held is not None:
            r0, r1, c0, c1 = held
            i_lo, i_hi = min(i_lo, i0 + r0), max(i_hi, i0 + r1 - 1)
            j_lo, j_hi = min(j_lo, j0 + c0), max(j_hi, j0 + c1 - 1)
        pad = self._PAD
        grown = np.zeros((n_l, i_hi - i_lo + 1 + 2 * pad, j_hi - j_lo + 1 + 2 * pad), np.int16)
        if held is not None:
            r0, r1, c0, c1 = held
            oi, oj = i0 + r0 - (i_lo - pad), j0 + c0 - (j_lo - pad)
            grown[:, oi : oi + r1 - r0, oj : oj + c1 - c0] = self.a[:, r0:r1, c0:c1]
        self.a, self.i0, self.j0 = grown, i_lo - pad, j_lo - pad

    def get(self, layer: int, i: int, j: int) -> int:
        """The counter of cell (i, j)."""
        i, j = i - self.i0, j - self.j0
        ni, nj = self.a.shape[1:]
        return int(self.a[layer, i, j]) if 0 <= i < ni and 0 <= j < nj else 0

    def any(self, layer: int, ii: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """Per cell (ii[k], jj[k]): its counter is not 0.

        Cells outside are looked up on the grid's edge, which holds no marks (the grid keeps
        ``_PAD`` cells round every mark), so they read 0 as they should.
        """
        ni, nj = self.a.shape[1:]
        if not ni:
            return np.zeros(ii.shape, dtype=bool)
        # ufuncs, not np.clip (whose Python wrapper costs more than the lookup).
        ci = np.minimum(np.maximum(ii - self.i0, 0), ni - 1)
        cj = np.minimum(np.maximum(jj - self.j0, 0), nj - 1)
        return self.a[layer][ci, cj] != 0

    def any_in(self, layer: int, i_lo: int, i_hi: int, j_lo: int, j_hi: int) -> bool:
        """Whether a cell of i_lo..i_hi x j_lo..j_hi (inclusive) has a counter not 0."""
        ni, nj = self.a.shape[1:]
        a_i, b_i = max(i_lo - self.i0, 0), min(i_hi + 1 - self.i0, ni)
        a_j, b_j = max(j_lo - self.j0, 0), min(j_hi + 1 - self.j0, nj)
        return a_i < b_i and a_j < b_j and bool(np.count_nonzero(self.a[layer, a_i:b_i, a_j:b_j]))

    def window(self, layer: int, lo: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
        """Which cells of the window of ``shape`` from cell ``lo`` have a counter not 0."""
        out = np.zeros(shape, dtype=bool)
        ni, nj = self.a.shape[1:]
        a_i, a_j = max(lo[0], self.i0), max(lo[1], self.j0)
        b_i = min(lo[0] + shape[0], self.i0 + ni)
        b_j = min(lo[1] + shape[1], self.j0 + nj)
        if a_i < b_i and a_j < b_j:
            out[a_i - lo[0] : b_i - lo[0], a_j - lo[1] : b_j - lo[1]] = (
                self.a[layer, a_i - self.i0 : b_i - self.i0, a_j - self.j0 : b_j - self.j0] != 0
            )
        return out


class ObstacleMemory:
    """Echo cells in the odometry frame (cell -> time last seen, s), and their lethal zone.

    ``zones`` are sets of cell offsets around an echo cell, e.g. where a robot's centre may not
    go (lethal) and where its straight lines should not pass (clear sight); the memory keeps,
    per zone and cell, how many echo cells cover it (a dense grid, layer 0 the echo cells
    themselves), so that a lookup costs one array access whatever the robot's size, and many
    lookups one array expression.
    """

    def __init__(
        self, cell_m: float, memory_s: float, zones: tuple[tuple[tuple[int, int], ...], ...]
    ) -> None:
        self.cell_m = cell_m
        # Every cell lookup multiplies by the same inverse, so that a point maps to one cell.
        self._inv = 1.0 / cell_m
        self.memory_s = memory_s
        self.cells: dict[tuple[int, int], float] = {}
        # Bumped whenever a cell appears or goes, so that callers can cache their checks.
        self.version = 0
        # Per layer (0: the cells, then one per zone), the offsets of an echo cell's marks.
        self._offsets = tuple(
            (np.array([di for di, _ in z], dtype=np.int64), np.array([dj for _, dj in z], np.int64))
            for z in (((0, 0),), *zones)
        )
        self._reach = max((max(abs(di), abs(dj)) for z in zones for di, dj in z), default=0)
        # No cell was seen before this (s): a lower bound of the cells' times.
        self._oldest_s = math.inf
        self.layers = _Layers(len(self._offsets))
        # The cells zones 0 and 1 cover, as sets too: a lookup one at a time is a set's
        # (segment_clear samples cell by cell and mostly stops early).
        self.covering: tuple[set[tuple[int, int]], set[tuple[int, int]]] = (set(), set())
        # The grid's shape and the offsets' steps in it (see _mark).
        self._flat: tuple[tuple[int, int], np.ndarray] = ((0, 0), np.zeros(0, dtype=np.int64))

    def cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """The grid cell of a point (m)."""
        inv = self._inv
        return (math.floor(x_m * inv), math.floor(y_m * inv))

    def covered(self, key: tuple[int, int], zone: int = 0) -> bool:
        """Whether cell ``key`` lies in zone ``zone`` of some echo cell."""
        return self.layers.get(zone + 1, key[0], key[1]) != 0

    def _mark(self, keys: list[tuple[int, int]], delta: int) -> None:
        """Add ``delta`` to every layer's marks of the echo cells ``keys``."""
        reach = self._reach
        layers = self.layers
        layers.hold(
            min(k[0] for k in keys) - reach,
            max(k[0] for k in keys) + reach,
            min(k[1] for k in keys) - reach,
            max(k[1] for k in keys) + reach,
        )
        _n_l, ni, nj = layers.a.shape
        if self._flat[0] != (ni, nj):
            # Every layer's offsets as steps in the flat grid (layer, i, j): one update.
            self._flat = (
                (ni, nj),
                np.concatenate(
                    [k * ni * nj + di * nj + dj for k, (di, dj) in enumerate(self._offsets)]
                ),
            )
        flat = layers.a.reshape(-1)
        offsets = self._flat[1]
        if len(keys) <= _FEW_KEYS:
            # One cell's marks are distinct cells: a plain indexed add per cell (np.add.at,
            # which handles repeats, costs ten times more; np.unique more than a few adds). A
            # cell crosses (0 to covered, or back to 0) at the add that makes it so.
            parts = []
            for i, j in keys:
                where = offsets + ((i - layers.i0) * nj + (j - layers.j0))
                flat[where] += delta
                now = flat[where]
                parts.append(where[now == delta] if delta > 0 else where[now == 0])
            crossed = parts[0] if len(parts) == 1 else np.concatenate(parts)
        else:
            ci = np.array([k[0] for k in keys], dtype=np.int64)
            cj = np.array([k[1] for k in keys], dtype=np.int64)
            base = (ci - layers.i0) * nj + (cj - layers.j0)
            steps = (base[:, None] + offsets[None, :]).ravel()
            where, times = np.unique(steps, return_counts=True)
            added = (times * delta).astype(flat.dtype)
            flat[where] += added
            now = flat[where]
            crossed = where[now == added] if delta > 0 else where[now == 0]
        # Cells of the lethal and sight zones that came to be or ceased to be covered.
        layer, rest = np.divmod(crossed, ni * nj)
        ii, jj = np.divmod(rest, nj)
        for zone in (0, 1):
            pick = layer == zone + 1
            cells = zip(
                (ii[pick] + layers.i0).tolist(), (jj[pick] + layers.j0).tolist(), strict=True
            )
            if delta > 0:
                self.covering[zone].update(cells)
            else:
                self.covering[zone].difference_update(cells)

    def add(self, keys: Iterable[tuple[int, int]], t_s: float) -> int:
        """Mark echo cells seen at ``t_s``; returns how many are new."""
        cells = self.cells
        self._oldest_s = min(self._oldest_s, t_s)
        fresh = []
        for key in keys:
            if key not in cells:
                fresh.append(key)
            cells[key] = t_s
        if fresh:
            self._mark(fresh, 1)
            self.version += 1
        return len(fresh)

    def clear(self, keys: Iterable[tuple[int, int]]) -> None:
        """Forget cells (seen through, or too old)."""
        cells = self.cells
        gone = [key for key in keys if cells.pop(key, None) is not None]
        if gone:
            self._mark(gone, -1)
            self.version += len(gone)

    def expire(self, t_s: float) -> None:
        """Forget cells not seen for ``memory_s``."""
        old = t_s - self.memory_s
        if old <= self._oldest_s:
            # No cell is older (cells' times only grow): no need to look at each.
            return
        stale = [k for k, t in self.cells.items() if t < old]
        if stale:
            self.clear(stale)
        self._oldest_s = min(self.cells.values(), default=math.inf)


@dataclass(frozen=True)
class Route:
    """A planned route: grid path points (m), whether it reaches the goal (``found``), whether the
    goal itself is lethal, when it was planned (s), and whether the goal is reachable at all
    once stopped robots are left out (they may move: only static echoes make it unreachable).
    When stopped robots alone block every way, the route goes through them (found)."""

    points: tuple[tuple[float, float], ...]
    found: bool
    goal_blocked: bool
    t_s: float
    reachable: bool = True


class RoutePlanner:
    """Routes and subgoals for one robot (see the module docstring).

    ``half_width_m`` and ``radius_m`` are the robot's half width and enclosing radius (m).
    """

    def __init__(self, half_width_m: float, radius_m: float, config: EscapeConfig) -> None:
        self.config = config
        c = config.cell_m
        self._lethal = _disc_offsets(half_width_m + config.clearance_m, c)
        self._comfort = _disc_offsets(radius_m + config.comfort_m, c)
        # Subgoals are chosen so that the straight line to them keeps the body and the rules'
        # goal-visible corridor clear of echoes: the rules then drive there with P control.
        self._sight = _disc_offsets(radius_m + config.sight_m, c)
        # Zones 0 lethal, 1 clear sight, 2 comfort (the cost grid's).
        self.memory = ObstacleMemory(c, config.memory_s, (self._lethal, self._sight, self._comfort))
        self.route: Route | None = None
        self._goal: tuple[float, float] | None = None
        self._discs: tuple[tuple[float, float, float], ...] = ()
        self._discs_key: tuple[tuple[int, int, int], ...] = ()
        self._straight_cache: tuple[object, ...] | None = None
        self._route_cache: tuple[object, ...] | None = None
        step = 0.5 * c
        self._free_steps = np.arange(step, config.echo_range_m + step, step)
        self._route_arrays: tuple[Route | None, np.ndarray, np.ndarray] = (
            None,
            np.zeros(0),
            np.zeros(0),
        )

    def observe(
        self,
        x_m: float,
        y_m: float,
        theta_rad: float,
        ranges_m: Sequence[float],
        discs: Sequence[tuple[float, float, float]],
        max_range_m: float,
        t_s: float,
    ) -> int:
        """Put one scan (static echoes only) into the memory; returns how many cells are new.

        ``discs`` are (x, y, heading) of each disc in the robot frame (m, rad). Each reading
        below ``echo_range_m`` marks the cell at the beam centre; remembered cells that a beam
        centre passed through on its way to its reading are cleared (they were seen free).
        """
        cfg = self.config
        mem = self.memory
        c, s = math.cos(theta_rad), math.sin(theta_rad)
        inv = 1.0 / cfg.cell_m
        hits: list[tuple[int, int]] = []
        free_x: list[float] = []
        free_y: list[float] = []
        free_len: list[float] = []
        # Disc by disc in Python: with 8 or 16 discs this beats numpy's per-call set-up.
        echo_range_m, free_short_m = cfg.echo_range_m, cfg.free_short_m
        hit_below_m = min(max_range_m - 1e-6, echo_range_m)
        for (dx, dy, h), r in zip(discs, ranges_m, strict=False):
            ox, oy = x_m + c * dx - s * dy, y_m + s * dx + c * dy
            if r < hit_below_m:
                ux, uy = math.cos(theta_rad + h), math.sin(theta_rad + h)
                hits.append((math.floor((ox + r * ux) * inv), math.floor((oy + r * uy) * inv)))
            free_x.append(ox)
            free_y.append(oy)
            free_len.append(min(r, echo_range_m) - free_short_m)
        # Only if the memory holds a cell where the beams' free stretches may go.
        reach = cfg.echo_range_m + 1.0
        if mem.cells and mem.layers.any_in(
            0,
            math.floor((x_m - reach) * inv),
            math.floor((x_m + reach) * inv),
            math.floor((y_m - reach) * inv),
            math.floor((y_m + reach) * inv),
        ):
            # Sample every beam centre at half cells, all beams at once, x and y as one array
            # (x, y) x (beam, step); the samples within each beam's free stretch taken by
            # index (a boolean mask over two axes costs more).
            t = self._free_steps
            heads = theta_rad + np.array([h for _x, _y, h in discs[: len(free_len)]])
            units = np.array((np.cos(heads), np.sin(heads)))[:, :, None]
            points = (np.array((free_x, free_y))[:, :, None] + units * t).reshape(2, -1)
            keep = (t[None, :] <= np.array(free_len)[:, None]).ravel().nonzero()[0]
            ii, jj = np.floor(points.take(keep, axis=1) * inv).astype(np.int64)
            # Only the cells the memory holds matter: found with one array lookup.
            held = mem.layers.any(0, ii, jj)
            if np.count_nonzero(held):
                seen_free = set(zip(ii[held].tolist(), jj[held].tolist(), strict=True))
                mem.clear(seen_free - set(hits))
        new = mem.add(hits, t_s)
        mem.expire(t_s)
        return new

    # ------------------------------------------------------------------ grids
    def _grids(
        self,
        lo: tuple[int, int],
        shape: tuple[int, int],
        discs: Sequence[tuple[float, float, float]],
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lethal (bool) and cost (float) grids of the window starting at cell ``lo``."""
        lethal = np.zeros(shape, dtype=bool)
        cost = np.ones(shape, dtype=float)
        c = self.config.cell_m
        if discs:
            ci = (np.arange(shape[0]) + lo[0] + 0.5) * c
            cj = (np.arange(shape[1]) + lo[1] + 0.5) * c
            comfort = self.config.comfort_m
            for dx, dy, r in discs:
                d2 = (ci[:, None] - dx) ** 2 + (cj[None, :] - dy) ** 2
                lethal |= d2 < r * r
                cost[d2 < (r + comfort) ** 2] = 1.0 + self.config.comfort_cost
        if not self.memory.cells:
            return lethal, cost
        layers = self.memory.layers
        cost[layers.window(3, lo, shape)] = 1.0 + self.config.comfort_cost
        lethal |= layers.window(1, lo, shape)
        return lethal, cost

    def set_discs(self, discs: Sequence[tuple[float, float, float]]) -> None:
        """Lethal discs (x, y, radius in m) besides the echoes: robots standing still.

        A robot that is not moving (parked at its goal, waiting) is in the way like an
        obstacle; ORCA alone would stop in front of it (a local minimum), so routes go around
        it. The radius is where this robot's centre may not go (both robots' sizes).
        """
        self._discs = tuple(discs)
        # Robots standing still jitter by odometry noise: compare their discs at 5 cm.
        self._discs_key = tuple((round(x * 20), round(y * 20), round(r * 20)) for x, y, r in discs)

    def cells_near(self, x_m: float, y_m: float, radius_m: float) -> list[tuple[float, float]]:
        """Centres (m) of the remembered echo cells within ``radius_m`` of a point."""
        c = self.config.cell_m
        r2 = radius_m * radius_m
        out = []
        for i, j in self.memory.cells:
            px, py = (i + 0.5) * c, (j + 0.5) * c
            if (px - x_m) ** 2 + (py - y_m) ** 2 <= r2:
                out.append((px, py))
        return out

    def clear_around(self, circles: Sequence[tuple[float, float, float]]) -> None:
        """Forget echo cells inside circles (x, y, radius in m): where other robots are now.

        An echo remembered where a robot now stands was most likely that robot, seen before
        its echo could be explained (out of range, a beam edge): a phantom obstacle.
        """
        cells = self.memory.cells
        if not cells:
            return
        c = self.config.cell_m
        layers = self.memory.layers
        gone = []
        for x, y, r in circles:
            i0, i1 = math.floor((x - r) / c), math.floor((x + r) / c)
            j0, j1 = math.floor((y - r) / c), math.floor((y + r) / c)
            if not layers.any_in(0, i0, i1, j0, j1):
                continue
            box = layers.window(0, (i0, j0), (i1 - i0 + 1, j1 - j0 + 1))
            di, dj = box.nonzero()
            gone.extend(
                (i, j)
                for i, j in zip((di + i0).tolist(), (dj + j0).tolist(), strict=True)
                if ((i + 0.5) * c - x) ** 2 + ((j + 0.5) * c - y) ** 2 <= r * r
            )
        self.memory.clear(gone)

    def _in_disc(self, x_m: float, y_m: float) -> bool:
        return any((x_m - dx) ** 2 + (y_m - dy) ** 2 < r * r for dx, dy, r in self._discs)

    def blocked(self, x_m: float, y_m: float) -> bool:
        """Whether a point (m) is within the lethal margin of a remembered echo or a disc."""
        return self.memory.covered(self.memory.cell(x_m, y_m)) or (
            bool(self._discs) and self._in_disc(x_m, y_m)
        )

    def segment_clear(self, a: tuple[float, float], b: tuple[float, float], zone: int = 0) -> bool:
        """No cell of ``zone`` (0 lethal, 1 clear sight) or disc on the segment ``a``-``b``.

        Sampled at half cells.
        """
        mem = self.memory
        for dx, dy, r in self._discs:
            # Already inside a disc (stopped next to a parked robot): may not get any closer.
            limit = min(r, math.hypot(a[0] - dx, a[1] - dy) - 1e-3)
            if _segment_point_distance(a, b, (dx, dy)) < limit:
                return False
        if not mem.cells:
            return True
        length = math.dist(a, b)
        n = max(1, math.ceil(length / (0.5 * self.config.cell_m)))
        inv = 1.0 / self.config.cell_m
        dx, dy = (b[0] - a[0]) / n, (b[1] - a[1]) / n
        layer = zone + 1
        if zone and mem.layers.get(layer, math.floor(a[0] * inv), math.floor(a[1] * inv)):
            # Starting inside the sight zone (close to a wall): the lethal zone is the test.
            layer = 1
        # The first samples one by one, stopping at the first covered one (a block is
        # usually near; a set lookup beats numpy's set-up for such short runs); the rest of a
        # long segment (a far goal) as one array expression.
        covering = mem.covering[layer - 1]
        floor, ax, ay = math.floor, a[0], a[1]  # locals: this loop runs a few times a step
        for k in range(1, min(n, _SCALAR_SAMPLES) + 1):
            if (floor((ax + k * dx) * inv), floor((ay + k * dy) * inv)) in covering:
                return False
        if n <= _SCALAR_SAMPLES:
            return True
        k = np.arange(_SCALAR_SAMPLES + 1, n + 1, dtype=float)
        ii = np.floor((a[0] + k * dx) * inv).astype(np.int64)
        jj = np.floor((a[1] + k * dy) * inv).astype(np.int64)
        return not np.count_nonzero(mem.layers.any(layer, ii, jj))

    def _route_xy(self, route: Route) -> tuple[np.ndarray, np.ndarray]:
        """The route's points (m) as x and y arrays, kept while it is the route."""
        if self._route_arrays[0] is not route:
            pts = np.array(route.points, dtype=float).reshape(-1, 2)
            self._route_arrays = (route, pts[:, 0].copy(), pts[:, 1].copy())
        return self._route_arrays[1], self._route_arrays[2]

    def _route_clear(self, route: Route) -> bool:
        """No point of the route (but the first) has become lethal since it was planned."""
        xs, ys = self._route_xy(route)
        inv = 1.0 / self.config.cell_m  # the memory's own inverse, as blocked() uses
        ii = np.floor(xs[1:] * inv).astype(np.int64)
        jj = np.floor(ys[1:] * inv).astype(np.int64)
        if np.count_nonzero(self.memory.layers.any(1, ii, jj)):
            return False
        return not (self._discs and any(self._in_disc(x, y) for x, y in route.points[1:]))

    def _nearest(self, route: Route, position: tuple[float, float]) -> int:
        """Index of the route point nearest ``position`` (the first of equals, by math.dist):
        numpy finds the few within rounding of the nearest, math.dist decides among them."""
        xs, ys = self._route_xy(route)
        ex, ey = xs - position[0], ys - position[1]
        dist = np.sqrt(ex * ex + ey * ey)
        pts = route.points
        near = np.flatnonzero(dist <= dist.min() + 1e-9).tolist()
        return min(near, key=lambda k: math.dist(pts[k], position))

    # ------------------------------------------------------------------ planning
    def plan(self, start: tuple[float, float], goal: tuple[float, float], t_s: float) -> Route:
        """The cheapest route from ``start`` to ``goal`` through the memory (A*, 8-connected).

        Cells never seen are free; a start inside a lethal margin may leave it (at a high
        cost). A goal inside a lethal margin, or no route within the window, gives a route to
        the reachable cell nearest the goal with ``found`` False.
        """
        cfg = self.config
        c = cfg.cell_m
        margin = cfg.window_margin_m
        x0, x1 = min(start[0], goal[0]) - margin, max(start[0], goal[0]) + margin
        y0, y1 = min(start[1], goal[1]) - margin, max(start[1], goal[1]) + margin
        # A far goal: search toward it within the largest window around the start.
        half = 0.5 * cfg.max_window_m
        x0, x1 = max(x0, start[0] - half), min(x1, start[0] + half)
        y0, y1 = max(y0, start[1] - half), min(y1, start[1] + half)
        lo = (math.floor(x0 / c), math.floor(y0 / c))
        shape = (math.floor(x1 / c) - lo[0] + 1, math.floor(y1 / c) - lo[1] + 1)
        lethal, cost = self._grids(lo, shape, self._discs)

        def to_cell(p: tuple[float, float]) -> tuple[int, int]:
            i = min(max(math.floor(p[0] / c) - lo[0], 0), shape[0] - 1)
            j = min(max(math.floor(p[1] / c) - lo[1], 0), shape[1] - 1)
            return i, j

        s, g = to_cell(start), to_cell(goal)
        # A goal beyond the window is clamped onto its edge: a route there is not found yet.
        inside = g == (math.floor(goal[0] / c) - lo[0], math.floor(goal[1] / c) - lo[1])
        goal_blocked = bool(lethal[g])
        path = _astar(lethal, cost, s, g, cfg.max_expansions)
        found = path[-1] == g and inside
        reachable = path[-1] == g
        if not reachable and self._discs:
            # Robots standing still wall the goal in (a crowd of parked robots round a slot):
            # head for it through them; they make way (turn-taking) and ORCA keeps apart.
            static_lethal, static_cost = self._grids(lo, shape, ())
            static_path = _astar(static_lethal, static_cost, s, g, cfg.max_expansions)
            reachable = static_path[-1] == g
            found = reachable and inside
            if reachable:
                path = static_path
        pts = tuple(((i + lo[0] + 0.5) * c, (j + lo[1] + 0.5) * c) for i, j in path)
        if found:
            pts = (*pts[:-1], goal)
        self.route = Route(pts, found, goal_blocked, t_s, reachable)
        self._goal = goal
        return self.route

    def subgoal(
        self, position: tuple[float, float], goal: tuple[float, float], t_s: float
    ) -> tuple[tuple[float, float], Route | None]:
        """Where the rules should head now, and the route it came from (None: straight line).

        The goal itself when the straight line to it is clear in memory; else the farthest
        point of the route, within ``lookahead_m``, that is in a clear straight line. The route
        is replanned when it is older than ``replan_s``, the goal moved, or it is blocked.
        """
        cfg = self.config
        state = (self.memory.version, self._discs_key)
        here = self.memory.cell(*position)
        key = (*state, here, goal)
        if self._straight_cache is None or self._straight_cache[0] != key:
            self._straight_cache = (key, self.segment_clear(position, goal, 1))
        if self._straight_cache[1]:
            self.route = None
            return goal, None
        route = self.route
        # A route is kept while it stays clear: replanning on a timer makes a robot between
        # two equally good ways round switch between them and go neither way.
        stale = (
            route is None
            or self._goal is None
            or math.dist(self._goal, goal) > cfg.cell_m
            or (not route.found and t_s - route.t_s >= cfg.replan_s)
        )
        near = 0
        if route is not None and not stale:
            if self._route_cache != (*state, id(route)):
                stale = not self._route_clear(route)
                self._route_cache = (*state, id(route))
            if not stale:
                pts = route.points
                near = self._nearest(route, position)
                stale = math.dist(pts[near], position) > cfg.stray_m
        if route is None or stale:
            route = self.plan(position, goal, t_s)
            self._route_cache = (*state, id(route))
            near = 0
        pts = route.points
        # Candidates: route points ahead, within the lookahead; the farthest in clear sight
        # wins (checked from the far end: usually the first or second check decides).
        ahead = []
        travelled = 0.0
        for k in range(near + 1, len(pts)):
            travelled += math.dist(pts[k - 1], pts[k])
            if travelled > cfg.lookahead_m:
                break
            ahead.append(pts[k])
        if not ahead:
            return pts[-1], route
        best = next((p for p in reversed(ahead) if self.segment_clear(position, p, 1)), ahead[0])
        if math.dist(best, position) < cfg.min_subgoal_m:
            # Too near to drive to (the P law creeps): as far on as a lethal-free line goes.
            best = next((p for p in reversed(ahead) if self.segment_clear(position, p, 0)), best)
        return best, route


def _segment_point_distance(
    a: tuple[float, float], b: tuple[float, float], p: tuple[float, float]
) -> float:
    """Distance (m) from ``p`` to the segment ``a``-``b``."""
    ux, uy = b[0] - a[0], b[1] - a[1]
    den = ux * ux + uy * uy
    t = 0.0 if den <= 0.0 else min(1.0, max(0.0, ((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / den))
    return math.hypot(a[0] + t * ux - p[0], a[1] + t * uy - p[1])


def _disc_offsets(radius_m: float, cell_m: float) -> tuple[tuple[int, int], ...]:
    """Cell offsets within ``radius_m`` of a cell (cell centres, m)."""
    r = math.ceil(radius_m / cell_m)
    return tuple(
        (di, dj)
        for di in range(-r, r + 1)
        for dj in range(-r, r + 1)
        if math.hypot(di, dj) * cell_m <= radius_m
    )


def _astar(
    lethal: np.ndarray,
    cost: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    max_expansions: int,
) -> list[tuple[int, int]]:
    """8-connected A* from ``start`` toward ``goal``; lethal cells are entered only from lethal
    cells (so a robot already too close may leave). Without a route, the path to the expanded
    cell nearest the goal.

    The heuristic is the octile distance, the exact cost of the free 8-connected grid (every
    step costs at least its length: consistent, so the route is a cheapest one), and among
    equal estimates the deeper cell goes first: on open ground the search runs down one
    cheapest line instead of widening over all of them (about half the time of the Euclidean
    estimate and ties to the shallower, on routes recorded in `fleet bench nav` runs, the same
    costs). Cells are flat indices i * n_j + j with flat lists for the costs, the parents and
    the closed set: no tuple and dictionary lookup per neighbour.
    """
    n_i, n_j = lethal.shape
    gi, gj = goal
    lethal_l = lethal.ravel().tolist()
    cost_l = cost.ravel().tolist()
    n_cells = n_i * n_j
    best_g = [math.inf] * n_cells
    parent = [-1] * n_cells
    closed = bytearray(n_cells)
    start_k, goal_k = start[0] * n_j + start[1], gi * n_j + gj
    best_g[start_k] = 0.0
    di0, dj0 = abs(start[0] - gi), abs(start[1] - gj)
    # (estimate, -cost so far, cell): the deeper of equal estimates first.
    heap = [(di0 + dj0 + _OCTILE * min(di0, dj0), -0.0, start_k)]
    nearest, nearest_h = start_k, math.inf
    hypot, push, pop = math.hypot, heapq.heappush, heapq.heappop
    for _ in range(max_expansions):
        if not heap:
            break
        _f, neg_g, cur = pop(heap)
        g_cost = -neg_g
        if closed[cur]:
            continue
        closed[cur] = 1
        ci, cj = divmod(cur, n_j)
        h = hypot(ci - gi, cj - gj)
        if h < nearest_h:
            nearest, nearest_h = cur, h
        if cur == goal_k:
            break
        from_lethal = lethal_l[cur]
        for di, dj, step in _NEIGHBOURS:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < n_i and 0 <= nj < n_j):
                continue
            nxt = ni * n_j + nj
            if closed[nxt]:
                continue
            if lethal_l[nxt]:
                if not from_lethal:
                    continue
                extra = _LEAVE_LETHAL_COST
            else:
                extra = 0.0
            ng = g_cost + step * cost_l[nxt] + extra
            if ng < best_g[nxt]:
                best_g[nxt] = ng
                parent[nxt] = cur
                ai, aj = abs(ni - gi), abs(nj - gj)
                push(heap, (ng + ai + aj + _OCTILE * (ai if ai < aj else aj), -ng, nxt))
    path = [nearest]
    for _ in range(n_cells):
        node = path[-1]
        if node == start_k:
            break
        path.append(parent[node])
    path.reverse()
    return [divmod(k, n_j) for k in path]
