"""``fleet bench nav``: plumbing on two short scenarios, the row definitions and the ORCA peer."""

import argparse
import json

import pytest

from benches import cli, nav, orca_peer
from fleet.runner.nav_scenarios import nav_layout, scenario_rng
from fleet.schemas.config import load_scenario, parse_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_registered_in_fleet_bench():
    assert (
        "nav",
        ("benches.nav",),
        "navigation success vs ORCA on random scenarios",
    ) in cli.BENCHES
    parser = argparse.ArgumentParser()
    cli.add_bench_parsers(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["nav", "--scenarios", "2", "--json"])
    assert args.bench_args == ["--scenarios", "2", "--json"]


def test_two_scenarios_paper_and_orca(tmp_path, capsys):
    out = tmp_path / "out"
    code = nav.main(["--scenarios", "2", "--jobs", "1", "--navigator", "paper,orca",
                     "--time-limit-scale", "0.1", "--out", str(out), "--json"])  # fmt: skip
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
        assert row["success"] == (row["reached"] == row["robots"] and
                                  row["contacts_rr"] + row["contacts_ro"] == 0)  # fmt: skip
        layout = nav_layout(scenario_rng(0, row["scenario"]))
        assert row["time_limit_s"] == pytest.approx(0.1 * layout.time_limit_s, abs=0.05)
    paper = results["summary"]["paper"]
    assert paper["runs"] == 2
    assert 0.0 <= paper["success_rate"] <= 1.0
    assert results["summary"]["orca"]["available"] is orca_ok
    assert {t["target"].split(": ")[1] for t in results["targets"]} == {
        "success >= 98%", "0 robot-robot contacts", "success above ORCA's", "median time ratio <= 2"
    }  # fmt: skip
    assert (out / "success_by_robots.png").read_bytes()[:8] == PNG_MAGIC


def test_orca_unavailable_is_skipped_with_a_message(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(orca_peer, "load_pyrvo", lambda: (None, "ORCA peer skipped: no pyrvo"))
    code = nav.main(["--scenarios", "1", "--jobs", "1", "--navigator", "orca",
                     "--out", str(tmp_path)])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "ORCA peer skipped: no pyrvo" in captured.err
    assert "ORCA peer skipped: no pyrvo" in captured.out
    results = json.loads((tmp_path / "results.json").read_text(encoding="utf-8"))
    assert results["summary"]["orca"] == {"available": False, "note": "ORCA peer skipped: no pyrvo"}
    assert results["rows"] == []


def test_bad_arguments_exit_with_usage(capsys):
    for argv in (["--scenarios", "0"], ["--navigator", "full,rvo"], ["--jobs", "0"],
                 ["--time-limit-scale", "-1"], ["--seed", "-2"]):  # fmt: skip
        with pytest.raises(SystemExit) as err:
            nav.main(argv)
        assert err.value.code == 2
    assert "must be >= 1" in capsys.readouterr().err


def _report(all_reached: bool, rr: int, ro: int, outcome: str) -> dict:
    robots = [{"reached": all_reached, "time_to_goal_s": 20.0 if all_reached else None,
               "min_robot_separation_m": 0.2, "min_obstacle_clearance_m": 0.5}] * 3  # fmt: skip
    return {"outcome": outcome, "all_reached": all_reached, "robots": robots, "duration_s": 30.0,
            "wall_s": 1.0, "contacts": {"robot_robot": rr, "robot_obstacle": ro}}  # fmt: skip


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


def test_orca_peer_head_on_swap_reaches_without_contact():
    pytest.importorskip("pyrvo")
    report = orca_peer.run_orca(load_scenario("case1"), seed=0, time_limit_s=60.0)
    assert report["outcome"] == "reached"
    assert report["contacts"] == {"robot_robot": 0, "robot_obstacle": 0}
    for robot in report["robots"]:
        assert robot["reached"]
        assert robot["time_to_goal_s"] >= 6.0 / 0.4  # 6 m at the 0.4 m/s cruise speed at best
        assert robot["min_robot_separation_m"] >= 0.0


def test_orca_peer_counts_a_robot_inside_an_obstacle():
    pytest.importorskip("pyrvo")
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
