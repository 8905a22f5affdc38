"""The simulator benchmark: its naive baseline agrees with the world, and it runs end to end."""

from __future__ import annotations

import json

import numpy as np

from fleet.bench.sim import format_table, main, naive_sonar, run, world_scenario
from fleet.sim_robot.world import World


def test_naive_sonar_matches_vectorized():
    world = World(world_scenario(10), np.random.default_rng(0))
    for rid in world.ids:
        world.set_motors(rid, True)
        world.set_command(rid, 0.4, 0.3)
    world.step(40)
    for rid in world.ids:
        assert np.allclose(world.sonar_ranges(rid), naive_sonar(world, rid), atol=1e-6)


def test_bench_scenario_has_obstacles_and_free_starts():
    sc = world_scenario(50)
    assert len(sc.robots) == 50
    assert len(sc.obstacles.boxes) >= 4
    world = World(sc, np.random.default_rng(0))
    assert min(world.min_obstacle_clearance(rid) for rid in world.ids) > 0.5


def test_run_rows_and_table():
    rows = run([2], budget_s=0.02)
    assert [(r.robots, r.sonar) for r in rows] == [(2, "full"), (2, "arcos"), (2, "naive")]
    assert all(r.steps >= 20 and r.realtime_factor > 0 for r in rows)
    table = format_table(rows)
    assert "naive loop" in table


def test_main_json(capsys):
    assert main(["--json", "--robots", "1", "--budget-s", "0.01"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["sonar"] for r in rows} == {"full", "arcos", "naive"}
