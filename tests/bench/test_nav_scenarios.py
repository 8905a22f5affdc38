"""The navigation scenario generator of ``fleet bench nav``: seeded, varied, solvable."""

import math

import numpy as np
import pytest

from fleet.bench import nav_scenarios as ns
from fleet.bench.errors import BenchError
from fleet.bench.nav_scenarios import (
    WALL_THICKNESS_M,
    nav_layout,
    nav_layouts,
    nav_scenario,
    nav_scenarios,
    scenario_rng,
)
from fleet.control.consensus import scenario_goals
from fleet.control.models import get_model
from fleet.schemas.config import Scenario, dump_scenario, parse_scenario
from fleet.sim_robot.geometry import point_rect_distance, unit

N = 50


@pytest.fixture(scope="module")
def layouts():
    return nav_layouts(N, 0)


def _rects(scenario: Scenario):
    """Boxes and walls as (centre, half extents, unit x axis), walls extended as the world does."""
    c, h, yaw = [], [], []
    for b in scenario.obstacles.boxes:
        c.append(b.center_m)
        h.append((b.size_m[0] / 2, b.size_m[1] / 2))
        yaw.append(math.radians(b.yaw_deg))
    for w in scenario.obstacles.walls:
        (x0, y0), (x1, y1) = w.start_m, w.end_m
        c.append(((x0 + x1) / 2, (y0 + y1) / 2))
        h.append(((math.hypot(x1 - x0, y1 - y0) + w.thickness_m) / 2, w.thickness_m / 2))
        yaw.append(math.atan2(y1 - y0, x1 - x0))
    return (
        np.array(c).reshape(-1, 2),
        np.array(h).reshape(-1, 2),
        unit(np.array(yaw)).reshape(-1, 2),
    )


def _clearance(p, scenario: Scenario) -> float:
    c, h, u = _rects(scenario)
    d = [math.inf]
    if len(c):
        d.append(float(point_rect_distance(np.asarray(p)[None], c, h, u).min()))
    d += [math.dist(p, k.center_m) - k.radius_m for k in scenario.obstacles.circles]
    return min(d)


def _crosses(a, b, c, d) -> bool:
    """Whether segments ab and cd intersect."""

    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    return orient(a, b, c) != orient(a, b, d) and orient(c, d, a) != orient(c, d, b)


def test_scenario_k_depends_on_seed_and_k_only():
    three = nav_scenarios(3, 7)
    five = nav_scenarios(5, 7)
    assert three == five[:3]
    assert nav_scenario(scenario_rng(7, 2), "nav-s7-2") == five[2]
    assert nav_scenarios(1, 8)[0] != three[0]
    assert [s.name for s in three] == ["nav-s7-0", "nav-s7-1", "nav-s7-2"]


def test_robot_counts_and_models_vary(layouts):
    counts = {lay.n_robots for lay in layouts}
    assert counts <= set(range(3, 11))
    assert {3, 10} <= counts
    models = {m for lay in layouts for m in lay.models}
    assert models == {"p3dx", "p3at"}
    share = sum(lay.n_p3at for lay in layouts) / sum(lay.n_robots for lay in layouts)
    assert 0.2 < share < 0.5


def test_every_scenario_is_valid_and_solvable(layouts):
    for k, lay in enumerate(layouts):
        scenario = lay.scenario(f"nav{k}")
        assert parse_scenario(dump_scenario(scenario)) == scenario
        assert scenario.graph == "cycle"
        assert scenario.consensus == "goal"
        starts = np.array([r.start_m for r in scenario.robots])
        goals = scenario_goals(scenario)
        np.testing.assert_allclose(goals, lay.goals_m, atol=2e-3)  # positions kept to 1 mm
        for pts in (starts, goals):
            d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
            assert d[np.triu_indices(len(pts), 1)].min() >= 1.2
        for robot, s, g in zip(scenario.robots, starts, goals, strict=True):
            need = get_model(robot.model).radius_m + 0.3
            assert _clearance(s, scenario) >= need - 2e-3, (k, robot.id, "start")
            assert _clearance(g, scenario) >= need - 2e-3, (k, robot.id, "goal")
        longest = float(np.linalg.norm(lay.goals_m - lay.starts_m, axis=1).max())
        assert scenario.time_limit_s == math.ceil(60.0 + 4.0 * longest / 0.4)
        noise = scenario.noise
        assert 0.01 <= noise.sonar_range_std_m <= 0.02
        assert 0.01 <= noise.sonar_dropout_prob <= 0.02
        assert 0.005 <= noise.odom_v_std_frac <= 0.01
        assert 0.005 <= noise.odom_omega_std_frac <= 0.01


def test_gap_walls_and_u_pockets_occur(layouts):
    with_gap = [lay for lay in layouts if lay.gap_widths_m]
    with_trap = [lay for lay in layouts if lay.trapped_ids]
    assert with_gap
    assert with_trap
    assert any(t is None for lay in layouts for t in lay.pocket_traps)  # cul-de-sacs too
    assert sum(1 for lay in layouts if lay.boxes) > 0
    assert sum(1 for lay in layouts if lay.circles) > 0
    for lay in with_gap:
        # Pockets' walls come first, then the gap wall's two collinear segments.
        (_ax, _ay, bx, by), (cx, cy, _dx, _dy) = lay.walls[-2:]
        clear = math.dist((bx, by), (cx, cy)) - WALL_THICKNESS_M
        assert clear == pytest.approx(lay.gap_widths_m[0], abs=1e-6)
        assert 1.2 <= clear <= 2.0
    for lay in with_trap:
        for p, robot_id in enumerate(lay.pocket_traps):
            if robot_id is None:
                continue
            back, side1, side2 = lay.walls[3 * p : 3 * p + 3]
            start, goal = lay.starts_m[robot_id - 1], lay.goals_m[robot_id - 1]
            # The back wall stands between the robot and its goal, and the robot is between
            # the two side walls.
            assert _crosses(start, goal, back[:2], back[2:])
            mid1, mid2 = np.add(side1[:2], side1[2:]) / 2, np.add(side2[:2], side2[2:]) / 2
            assert np.dot(start - mid1, mid2 - mid1) > 0
            assert np.dot(start - mid2, mid1 - mid2) > 0


def test_reachability_rejects_a_sealed_start():
    box = [
        (-1.0, -1.0, 1.0, -1.0),
        (1.0, -1.0, 1.0, 1.0),
        (1.0, 1.0, -1.0, 1.0),
        (-1.0, 1.0, -1.0, -1.0),
    ]
    starts, goals, radii = np.array([[0.0, 0.0]]), np.array([[4.0, 0.0]]), np.array([0.33])
    assert not ns._reachable(ns._Shapes.walls(box), starts, goals, radii)
    open_box = box[:3]
    assert ns._reachable(ns._Shapes.walls(open_box), starts, goals, radii)
    # A 0.6 m opening passes neither model once inflated by its radius.
    narrow = [*box[:3], (-1.0, 1.0, -1.0, 0.3), (-1.0, -0.3, -1.0, -1.0)]
    assert not ns._reachable(ns._Shapes.walls(narrow), starts, goals, radii)


def test_bad_arguments_are_clear_errors():
    with pytest.raises(BenchError, match="at least 1 scenario"):
        nav_scenarios(0, 0)
    with pytest.raises(BenchError, match=">= 0"):
        nav_scenarios(1, -1)
    with pytest.raises(BenchError, match="max_attempts"):
        nav_layout(np.random.default_rng(0), max_attempts=0)
