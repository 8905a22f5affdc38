"""``fleet bench step``: rows for both navigators at every N, positive times, the scene."""

import argparse
import json
import math

from fleet.bench import cli, step
from fleet.control.neighbours import SENSING_RANGE_M


def test_registered_in_fleet_bench():
    assert any(name == "step" and module == "fleet.bench.step" for name, module, _ in cli.BENCHES)
    parser = argparse.ArgumentParser()
    cli.add_bench_parsers(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["step", "--robots", "3", "--json"])
    assert args.bench_args == ["--robots", "3", "--json"]


def test_the_scene_puts_n_robots_in_range_of_the_centre():
    for n in (3, 12, 48):
        scenario, goals = step.scene(n, seed=1)
        starts = [r.start_m for r in scenario.robots]
        assert len(starts) == n + 1
        centre = starts[0]
        assert all(math.dist(centre, p) < SENSING_RANGE_M for p in starts)
        assert scenario.obstacles.circles
        assert scenario.obstacles.walls
        assert set(goals) == set(scenario.ids)


def test_small_run_has_rows_for_both_navigators(tmp_path, capsys):
    out = tmp_path / "out"
    code = step.main(
        ["--robots", "3,5", "--steps", "12", "--seed", "2", "--out", str(out), "--json"]
    )
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert saved == printed
    rows = saved["rows"]
    assert [(r["navigator"], r["robots_in_range"]) for r in rows] == [
        (nav, n) for n in (3, 5) for nav in ("full", "paper")
    ]
    for row in rows:
        assert row["samples"] > 0
        assert row["robots_sampled"] > 0
        names = (*row["stages"], step.STAGES_TOTAL, step.SIGHTINGS, step.ROBOT_STEP)
        assert set(row["times"]) == set(names)
        whole = row["times"][step.ROBOT_STEP]
        assert whole["p50_us"] > 0
        assert whole["p99_us"] >= whole["p50_us"]
        assert row["times"]["limits"]["p50_us"] > 0
    full = next(r for r in rows if r["navigator"] == "full")
    assert {"escape", "footprint filter", "robot avoidance"} <= set(full["stages"])
    text = step.format_tables(rows)
    assert "full p50 µs" in text
    assert "paper p99 µs" in text
    assert "robot step" in text


def test_profile_writes_a_table(tmp_path, capsys):
    out = tmp_path / "out"
    assert step.main(["--robots", "3", "--steps", "5", "--profile", "--out", str(out)]) == 0
    assert "robot step" in capsys.readouterr().out
    text = (out / "profile_full.txt").read_text(encoding="utf-8")
    assert "robot-steps" in text
    assert "tottime" in text
