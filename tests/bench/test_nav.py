"""``fleet bench nav``: plumbing on two short scenarios, the row definitions and the ORCA peer."""

import argparse
import json

import numpy as np
import pytest

from fleet.bench import cli, nav, orca_peer
from fleet.bench.nav_scenarios import GOAL_TOLERANCE_M, nav_layout, scenario_rng
from fleet.control.models import P3AT, P3DX, get_model
from fleet.schemas.config import load_scenario, parse_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_registered_in_fleet_bench():
    assert (
        "nav",
        "fleet.bench.nav",
        "navigation success vs ORCA on random scenarios",
    ) in cli.BENCHES
    parser = argparse.ArgumentParser()
    cli.add_bench_parsers(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["nav", "--scenarios", "2", "--json"])
    assert args.bench_args == ["--scenarios", "2", "--json"]


def test_two_scenarios_paper_and_orca(tmp_path, capsys):
    out = tmp_path / "out"
    code = nav.main(
        [
            "--scenarios",
            "2",
            "--jobs",
            "1",
            "--navigator",
            "paper,orca",
            "--time-limit-scale",
            "0.1",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert "2/" in captured.err  # progress goes to stderr
    results = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert results["summary"] == printed["summary"]
    assert results["arguments"]["navigator"] == ["paper", "orca"]
    assert results["meta"]["python"]
    orca_ok = orca_peer.load_pyrvo()[0] is not None
    controllers = ["paper", "orca"] if orca_ok else ["paper"]
    rows = results["rows"]
    assert [(r["scenario"], r["controller"]) for r in rows] == [
        (k, c) for k in range(2) for c in controllers
    ]
    for row in rows:
        assert row["error"] is None
        assert len(row["time_ratio"]) == row["robots"] == len(row["lower_bound_s"])
        assert row["success"] == (
            row["reached"] == row["robots"] and row["contacts_rr"] + row["contacts_ro"] == 0
        )
        layout = nav_layout(scenario_rng(0, row["scenario"]))
        assert row["time_limit_s"] == pytest.approx(0.1 * layout.time_limit_s, abs=0.05)
    paper = results["summary"]["paper"]
    assert paper["runs"] == 2
    assert 0.0 <= paper["success_rate"] <= 1.0
    assert results["summary"]["orca"]["available"] is orca_ok
    assert {t["target"].split(": ")[1] for t in results["targets"]} == {
        "success >= 98%",
        "0 robot-robot contacts",
        "success above ORCA's",
        "median time ratio <= 2",
    }
    assert (out / "success_by_robots.png").read_bytes()[:8] == PNG_MAGIC


def test_orca_unavailable_is_skipped_with_a_message(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(orca_peer, "load_pyrvo", lambda: (None, "ORCA peer skipped: no pyrvo"))
    code = nav.main(
        ["--scenarios", "1", "--jobs", "1", "--navigator", "orca", "--out", str(tmp_path)]
    )
    assert code == 0
    captured = capsys.readouterr()
    assert "ORCA peer skipped: no pyrvo" in captured.err
    assert "ORCA peer skipped: no pyrvo" in captured.out
    assert (
        "orca: RVO2 holonomic discs, perfect state and obstacle map, roadmap preferred velocity"
        in captured.out
    )
    results = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert results["summary"]["orca"] == {"available": False, "note": "ORCA peer skipped: no pyrvo"}
    assert results["controllers"] == {"orca": nav.CONTROLLER_NOTES["orca"]}
    assert results["rows"] == []


def test_table_says_what_each_controller_is():
    layout = nav_layout(scenario_rng(0, 0))
    report = _report(all_reached=True, rr=0, ro=0, outcome="reached")
    report["robots"] = report["robots"][:1] * layout.n_robots
    rows = [nav._row(nav.Task(0, 0, c), layout, 100.0, report, None) for c in nav.CONTROLLERS]
    table = nav.format_table(nav.summarize(rows, nav.CONTROLLERS), nav.CONTROLLERS, [])
    assert table.splitlines()[-2] == (
        "full: our whole pipeline; paper: the bare Fig. 5 controller; orca: RVO2 holonomic "
        "discs, perfect state and obstacle map, roadmap preferred velocity"
    )
    assert table.splitlines()[-1] == nav.BOUND_NOTE
    assert "from rest to rest at its model's top speed" in nav.BOUND_NOTE


def test_time_over_orcas_pairs_the_robots_both_reached():
    layout = nav_layout(scenario_rng(0, 0))
    n = layout.n_robots
    report = _report(all_reached=True, rr=0, ro=0, outcome="reached")
    orca = {**report, "robots": [{**report["robots"][0], "time_to_goal_s": 10.0}] * n}
    fleet = {**report, "robots": [{**report["robots"][0], "time_to_goal_s": 15.0}] * n}
    fleet["robots"][0] = {**fleet["robots"][0], "reached": False}
    rows = [
        nav._row(nav.Task(0, 0, "full"), layout, 100.0, fleet, None),
        nav._row(nav.Task(0, 0, "orca"), layout, 100.0, orca, None),
    ]
    summary = nav.summarize(rows, ["full", "orca"])
    assert summary["full"]["time_vs_orca_median"] == 1.5
    assert summary["full"]["time_vs_orca_p90"] == 1.5
    assert summary["orca"]["time_vs_orca_median"] is None
    alone = nav.summarize(rows[:1], ["full"])["full"]
    assert alone["time_vs_orca_median"] is None
    assert "time / ORCA's, median" in nav.format_table(summary, ["full", "orca"], [])


def test_bad_arguments_exit_with_usage(capsys):
    for argv in (
        ["--scenarios", "0"],
        ["--navigator", "full,rvo"],
        ["--jobs", "0"],
        ["--time-limit-scale", "-1"],
        ["--seed", "-2"],
    ):
        with pytest.raises(SystemExit) as err:
            nav.main(argv)
        assert err.value.code == 2
    assert "must be >= 1" in capsys.readouterr().err


def _report(all_reached: bool, rr: int, ro: int, outcome: str) -> dict:
    robots = [
        {
            "id": 1,
            "goal": [1.0, 0.0],
            "final_error_m": 0.05,
            "reached": all_reached,
            "time_to_goal_s": 20.0 if all_reached else None,
            "min_robot_separation_m": 0.2,
            "min_obstacle_clearance_m": 0.5,
        }
    ] * 3
    return {
        "outcome": outcome,
        "all_reached": all_reached,
        "robots": robots,
        "duration_s": 30.0,
        "wall_s": 1.0,
        "contacts": {"robot_robot": rr, "robot_obstacle": ro},
    }


def test_row_definitions():
    """Success needs every robot and no contact; a deadlock is a contact-free timeout."""
    layout = nav_layout(scenario_rng(0, 0))
    robots = layout.n_robots

    def row(**kw):
        rep = _report(**kw)
        rep["robots"] = rep["robots"][:1] * robots
        return nav._row(nav.Task(0, 0, "paper"), layout, 100.0, rep, None)

    ok = row(all_reached=True, rr=0, ro=0, outcome="reached")
    assert ok["success"]
    assert not ok["deadlock"]
    assert ok["time_ratio"][0] == pytest.approx(20.0 / ok["lower_bound_s"][0], rel=1e-3)
    touched = row(all_reached=True, rr=0, ro=1, outcome="reached")
    assert not touched["success"]
    assert not touched["deadlock"]
    stuck = row(all_reached=False, rr=0, ro=0, outcome="timeout")
    assert stuck["deadlock"]
    assert stuck["time_ratio"] == [None] * robots
    crashed = row(all_reached=False, rr=2, ro=0, outcome="timeout")
    assert not crashed["deadlock"]
    summary = nav.summarize([ok, touched, stuck, crashed], ["paper"])["paper"]
    assert summary["success_rate"] == 0.25
    assert summary["contact_rate_robot_robot"] == 0.25
    assert summary["contact_rate_robot_obstacle"] == 0.25
    assert summary["deadlocks"] == 1
    assert summary["reach_rate"] == 0.5


def test_the_bound_is_the_rest_to_rest_trapezoid_at_top_speed():
    # P3-DX: 1.2 m/s, 0.5 m/s² up (2.4 s, 1.44 m), 0.8 m/s² down (1.5 s, 0.9 m).
    assert nav.straight_line_time_s(6.0, P3DX) == pytest.approx(2.4 + (6.0 - 2.34) / 1.2 + 1.5)
    # P3-AT: 0.7 m/s, 1.4 s and 0.49 m up, 0.875 s and 0.30625 m down.
    assert nav.straight_line_time_s(3.0, P3AT) == pytest.approx(1.4 + (3.0 - 0.79625) / 0.7 + 0.875)
    # Too short for the top speed: the triangle peaking at sqrt(2 d a b / (a + b)).
    peak = (2 * 1.0 * 0.5 * 0.8 / 1.3) ** 0.5
    assert peak < P3DX.max_v_m_s
    assert nav.straight_line_time_s(1.0, P3DX) == pytest.approx(peak / 0.5 + peak / 0.8)
    # Where trapezoid and triangle meet they agree; nothing to drive takes no time.
    assert nav.straight_line_time_s(2.34, P3DX) == pytest.approx(2.4 + 1.5)
    assert nav.straight_line_time_s(2.34 - 1e-9, P3DX) == pytest.approx(2.4 + 1.5)
    assert nav.straight_line_time_s(0.0, P3DX) == 0.0
    assert nav.straight_line_time_s(-0.05, P3AT) == 0.0


def test_each_robots_bound_is_its_models_line_to_the_tolerance_circle():
    layout = nav_layout(scenario_rng(0, 0))
    bounds = nav.lower_bounds_s(layout, GOAL_TOLERANCE_M)
    assert set(layout.models) == {"p3at", "p3dx"}
    for i, name in enumerate(layout.models):
        d = float(np.linalg.norm(layout.goals_m[i] - layout.starts_m[i])) - GOAL_TOLERANCE_M
        assert bounds[i] == nav.straight_line_time_s(d, get_model(name))
        # No faster than the top speed all the way.
        assert bounds[i] > d / get_model(name).max_v_m_s


def test_orca_peer_head_on_swap_reaches_without_contact():
    report = orca_peer.run_orca(load_scenario("case1"), seed=0, time_limit_s=60.0)
    assert report["outcome"] == "reached"
    assert report["contacts"] == {"robot_robot": 0, "robot_obstacle": 0}
    for robot in report["robots"]:
        assert robot["reached"]
        # 6 m less the tolerance at the robot's top speed at best (ORCA has no acceleration).
        assert robot["time_to_goal_s"] >= 5.9 / get_model(robot["model"]).max_v_m_s
        assert robot["min_robot_separation_m"] >= 0.0


def test_orca_peer_counts_a_robot_inside_an_obstacle():
    scenario = parse_scenario("""
name = "wedged"
time_limit_s = 1.0
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
offset_m = [0.0, 0.0]
[[obstacles.circles]]
center_m = [0.2, 0.0]
radius_m = 0.3
""")
    report = orca_peer.run_orca(scenario)
    assert report["contacts"]["robot_obstacle"] == 1
    assert report["robots"][0]["min_obstacle_clearance_m"] == 0.0


# Two robots 20 m apart (beyond the 5 m neighbour range), so each drives alone: robot 1 from
# (0, 0) to (6, 0), robot 2 (a p3at) from (6, 20) to (0, 20).
_TWO_APART = """
name = "{name}"
graph = "complete"
consensus = "goal"
goal_tolerance_m = 0.1
time_limit_s = 60.0
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
offset_m = [3.0, -10.0]
[[robots]]
id = 2
model = "p3at"
start_m = [6.0, 20.0]
offset_m = [-3.0, 10.0]
"""

# A 1 x 1.2 m box square across robot 1's straight path, midway.
_BOX = """
[[obstacles.boxes]]
center_m = [3.0, 0.0]
size_m = [1.0, 1.2]
"""
# A U pocket round robot 1's start, opening away from its goal. Inner faces: back wall x = 0.73
# (r + 0.4 m ahead of the start), sides y = +-0.83, mouth at x = -0.73; walls are 0.1 m thick
# centrelines, extended by half that at each end.
_POCKET = """
[[obstacles.walls]]
start_m = [0.78, -0.88]
end_m = [0.78, 0.88]
thickness_m = 0.1
[[obstacles.walls]]
start_m = [0.78, 0.88]
end_m = [-0.73, 0.88]
thickness_m = 0.1
[[obstacles.walls]]
start_m = [0.78, -0.88]
end_m = [-0.73, -0.88]
thickness_m = 0.1
"""


def _clean_and_timely(report: dict, detour_s: float) -> None:
    """Every robot reached, without contact, within ``detour_s`` of 6 m at its top speed."""
    assert report["outcome"] == "reached"
    assert report["contacts"] == {"robot_robot": 0, "robot_obstacle": 0}
    assert report["max_overlap_m"]["robot_obstacle"] <= orca_peer.GRAZE_M
    for robot in report["robots"]:
        assert robot["reached"]
        assert robot["time_to_goal_s"] <= 6.0 / get_model(robot["model"]).max_v_m_s + detour_s


def test_orca_peer_goes_around_a_box_face_on():
    """A box square across the straight path: straight-to-goal ORCA stalls on its face; the
    roadmap's preferred velocity leads round a corner."""
    scenario = parse_scenario(_TWO_APART.format(name="box") + _BOX)
    report = orca_peer.run_orca(scenario, seed=0)
    _clean_and_timely(report, detour_s=5.0)
    first = report["robots"][0]
    assert first["path_length_m"] > 6.1  # it went round the box
    assert report["roadmap"]["nodes"] == {"0.332": 4, "0.402": 4}
    again = orca_peer.run_orca(scenario, seed=0)
    assert again["robots"] == report["robots"]  # deterministic


def test_orca_peer_leaves_a_u_pocket_opening_away_from_the_goal():
    """Robot 1 starts inside a U pocket whose back wall stands between it and its goal, as the
    generator's trapped starts: it must first drive away from the goal, out of the mouth."""
    scenario = parse_scenario(_TWO_APART.format(name="pocket") + _POCKET)
    report = orca_peer.run_orca(scenario, seed=3)
    _clean_and_timely(report, detour_s=15.0)
    assert report["robots"][0]["path_length_m"] > 6.0 + 2.0 * 0.73  # out of the mouth first


def test_segment_clearance():
    a = np.array([[0.0, 0.0], [5.0, 5.0]])
    b = np.array([[0.0, 2.0], [6.0, 5.0]])  # a vertical edge at x = 0, a far one
    p, q = np.array([-1.0, 1.0]), np.array([1.0, 1.0])
    assert orca_peer.segment_clearance(p, q, a, b) == 0.0  # crosses the first edge
    p, q = np.array([0.5, -1.0]), np.array([0.5, 3.0])
    assert orca_peer.segment_clearance(p, q, a, b) == pytest.approx(0.5)  # parallel, 0.5 m
    p, q = np.array([1.0, 3.0]), np.array([3.0, 3.0])
    assert orca_peer.segment_clearance(p, q, a, b) == pytest.approx(np.hypot(1.0, 1.0))
    points = np.zeros((3, 4, 2))
    assert orca_peer.segment_clearance(points, points + 1.0, a, b).shape == (3, 4)
    none = np.zeros((0, 2))
    assert orca_peer.segment_clearance(p, q, none, none) == np.inf


def test_merge_summarises_separate_runs_as_one(tmp_path, capsys):
    """Two runs of the same scenarios, merged: each (seed, scenario, controller) counted once,
    with the figures of either run (runs are deterministic per scenario)."""
    common = ["--scenarios", "2", "--jobs", "1", "--time-limit-scale", "0.1", "--json"]
    assert nav.main([*common, "--navigator", "paper", "--out", str(tmp_path / "a")]) == 0
    assert nav.main([*common, "--navigator", "paper", "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    out = tmp_path / "m"
    paths = [str(tmp_path / d / "results.json") for d in ("a", "b")]
    assert nav.main(["--merge", ",".join(map(str, paths)), "--out", str(out), "--json"]) == 0
    merged = json.loads((out / "results.json").read_text(encoding="utf-8"))
    a = json.loads((tmp_path / "a" / "results.json").read_text(encoding="utf-8"))
    assert merged["summary"]["paper"]["runs"] == 2  # one row per (seed, scenario, controller)
    assert merged["summary"]["paper"]["success_rate"] == a["summary"]["paper"]["success_rate"]
    assert (out / "success_by_robots.png").read_bytes()[:8] == PNG_MAGIC
    assert nav.main(["--merge", str(tmp_path / "missing.json"), "--out", str(out)]) == 2
