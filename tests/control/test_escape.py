"""The escape stage: sonar memory, routes under the freespace assumption, subgoals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.control import escape
from fleet.control.escape import EscapeConfig, ObstacleMemory, RoutePlanner
from fleet.control.models import P3AT, P3DX


def _planner(model=P3DX) -> RoutePlanner:
    return RoutePlanner(0.5 * model.width_m, model.radius_m, EscapeConfig())


def _wall(p: RoutePlanner, x0: float, y0: float, x1: float, y1: float, t_s: float = 0.0) -> None:
    n = max(2, math.ceil(math.dist((x0, y0), (x1, y1)) / 0.05))
    cells = {p.memory.cell(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n) for k in range(n + 1)}
    p.memory.add(cells, t_s)


def test_memory_counts_lethal_zones_and_forgets_them() -> None:
    mem = ObstacleMemory(0.1, 5.0, (((0, 0), (1, 0)),))
    assert mem.add([(3, 3)], 0.0) == 1
    assert mem.add([(3, 3)], 1.0) == 0
    assert mem.covered((4, 3))
    assert mem.covered((3, 3))
    mem.expire(5.5)
    assert mem.covered((4, 3))  # seen at 1.0 s, kept until 6.0 s
    mem.expire(6.5)
    assert not mem.covered((4, 3))
    assert not mem.cells


def test_memory_zone_counts_match_counting_by_hand() -> None:
    zones = (((0, 0), (1, 0), (0, -2)), ((-1, -1), (0, 0), (1, 1), (2, 2)))
    mem = ObstacleMemory(0.1, 100.0, zones)
    rng = np.random.default_rng(5)
    held: set[tuple[int, int]] = set()
    for t in range(200):
        keys = [tuple(int(v) for v in rng.integers(-40, 40, 2)) for _ in range(3)]
        mem.add(keys, float(t))
        held |= set(keys)
        gone = [k for k in held if rng.random() < 0.1]
        mem.clear(gone)
        held -= set(gone)
    assert set(mem.cells) == held
    for z, offsets in enumerate(zones):
        want = {(i + di, j + dj) for i, j in held for di, dj in offsets}
        assert mem.covering[z] == want
        for i in range(-45, 45):
            for j in range(-45, 45):
                assert mem.covered((i, j), z) == ((i, j) in want)


def test_memory_grid_follows_the_cells_not_everywhere_they_were() -> None:
    mem = ObstacleMemory(0.1, 5.0, (((0, 0), (1, 0)),))
    for step in range(50):
        x = 200 * step  # 20 m on each time: the old cells have expired
        mem.add([(x, 0)], 10.0 * step)
        mem.expire(10.0 * step)
        assert mem.covered((x + 1, 0))
        assert not mem.covered((x - 200, 0))
        assert not mem.covered((x + 10_000, -10_000))  # far outside the grid
    assert mem.layers.a.shape[1] < 300


def test_clear_way_gives_the_goal_itself() -> None:
    p = _planner()
    sub, route = p.subgoal((0.0, 0.0), (5.0, 0.0), 0.0)
    assert sub == (5.0, 0.0)
    assert route is None


def test_route_goes_around_a_wall_in_the_way() -> None:
    p = _planner()
    _wall(p, 2.0, -1.5, 2.0, 1.5)
    sub, route = p.subgoal((0.0, 0.0), (4.0, 0.0), 0.0)
    assert route is not None
    assert route.found
    assert route.reachable
    assert abs(sub[1]) > 1.0  # heading for one end of the wall
    # Every route point keeps the body clear of the wall.
    assert all(not p.blocked(x, y) for x, y in route.points[1:])


def test_route_leaves_a_u_pocket_that_opens_away_from_the_goal() -> None:
    p = _planner(P3AT)
    # Pocket around the robot, open toward -x; the goal is beyond its bottom (+x).
    _wall(p, 1.0, -1.0, 1.0, 1.0)
    _wall(p, -1.5, 1.0, 1.0, 1.0)
    _wall(p, -1.5, -1.0, 1.0, -1.0)
    route = p.plan((0.0, 0.0), (4.0, 0.0), 0.0)
    assert route.found
    xs = [x for x, _y in route.points]
    assert min(xs) < -1.5  # out through the opening first
    assert route.points[-1] == (4.0, 0.0)


@pytest.mark.parametrize(("model", "gap_m"), [(P3DX, 1.2), (P3AT, 1.2), (P3DX, 2.0)])
def test_route_passes_a_gap_the_footprint_fits(model, gap_m: float) -> None:
    p = _planner(model)
    _wall(p, 2.0, -5.0, 2.0, -gap_m / 2)
    _wall(p, 2.0, gap_m / 2, 2.0, 5.0)
    route = p.plan((0.0, 0.3), (4.0, -0.3), 0.0)
    assert route.found
    crossing = [y for x, y in route.points if abs(x - 2.0) < 0.06]
    assert crossing
    assert all(abs(y) < gap_m / 2 for y in crossing)


def test_enclosed_goal_is_unreachable() -> None:
    p = _planner()
    for a, b in (((3, -1), (5, -1)), ((5, -1), (5, 1)), ((5, 1), (3, 1)), ((3, 1), (3, -1))):
        _wall(p, *a, *b)
    route = p.plan((0.0, 0.0), (4.0, 0.0), 0.0)
    assert not route.found
    assert not route.reachable


def test_parked_robot_is_routed_around_but_never_makes_the_goal_unreachable() -> None:
    p = _planner()
    p.set_discs([(2.0, 0.0, 0.9)])
    sub, route = p.subgoal((0.0, 0.0), (4.0, 0.0), 0.0)
    assert route is not None
    assert route.found
    assert math.dist(sub, (2.0, 0.0)) > 0.9
    p.set_discs([(4.0, 0.0, 0.9)])  # a robot standing on the goal
    route = p.plan((0.0, 0.0), (4.0, 0.0), 1.0)
    # Robots move (and make way): only echoes make a goal unreachable; the route goes on.
    assert route.found
    assert route.reachable


def test_scan_marks_echoes_and_clears_what_beams_see_through() -> None:
    p = _planner()
    discs = [(0.0, 0.0, 0.0)]
    p.observe(0.0, 0.0, 0.0, [1.0], discs, 5.0, 0.0)
    assert p.memory.cell(1.0, 0.0) in p.memory.cells
    p.observe(0.0, 0.0, 0.0, [2.4], discs, 5.0, 0.5)  # the thing at 1 m has gone
    assert p.memory.cell(1.0, 0.0) not in p.memory.cells
    assert p.memory.cell(2.4, 0.0) in p.memory.cells


def test_phantoms_where_robots_stand_are_forgotten() -> None:
    p = _planner()
    p.memory.add([p.memory.cell(2.0, 2.0)], 0.0)
    p.clear_around([(2.0, 2.0, 0.5)])
    assert not p.memory.cells


def test_marking_cells_one_by_one_or_as_one_array_gives_the_same_memory(monkeypatch) -> None:
    # ObstacleMemory._mark adds a few cells one at a time and more through np.unique: both
    # must leave the same counts and covering sets, whatever the batch sizes.
    zones = (((0, 0), (1, 0), (0, -2)), ((-1, -1), (0, 0), (1, 1), (2, 2)), ((0, 1), (3, 0)))
    memories = []
    for few in (0, 1_000):
        monkeypatch.setattr(escape, "_FEW_KEYS", few)
        mem = ObstacleMemory(0.1, 100.0, zones)
        rng = np.random.default_rng(11)
        for t in range(120):
            n = int(rng.integers(1, 9))
            mem.add([tuple(int(v) for v in rng.integers(-30, 30, 2)) for _ in range(n)], float(t))
            mem.clear([k for k in list(mem.cells) if rng.random() < 0.15])
        memories.append(mem)
    a, b = memories
    assert a.cells == b.cells
    assert a.covering == b.covering
    for i in range(-35, 35):
        for j in range(-35, 35):
            for layer in range(4):
                assert a.layers.get(layer, i, j) == b.layers.get(layer, i, j)
