"""``fleet run --inproc``: every built-in scenario, both consensus styles, the report's shape."""

from __future__ import annotations

import copy
import csv
import json
import math
from pathlib import Path

import pytest

from fleet.cli import main
from fleet.runner.inproc import run_inproc
from fleet.runner.report import Outcome
from fleet.schemas.config import BUILTIN_SCENARIOS, NoiseConfig, Scenario, load_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
TOP_KEYS = ("scenario", "mode", "consensus", "all_reached", "collisions", "duration_s", "wall_s")
ROBOT_KEYS = (
    "id",
    "model",
    "start",
    "goal",
    "final",
    "reached",
    "time_to_goal_s",
    "path_length_m",
    "min_obstacle_clearance_m",
    "min_robot_separation_m",
)
# Wall-clock measurements: they differ between two runs of the same seed.
WALL_CLOCK = (("wall_s",), ("latency", "sense_to_command_ms"))


@pytest.mark.parametrize("style", ["goal", "online"])
@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_builtin_scenario_reaches_without_collision(name: str, style: str) -> None:
    scenario = load_scenario(name)
    result = run_inproc(scenario, style=style)
    rep = result.report
    assert result.outcome is Outcome.REACHED, rep["notes"]
    assert rep["outcome"] == "reached"
    assert rep["all_reached"] is True
    assert rep["collisions"] == 0, rep["contact_pairs"]
    assert rep["consensus"] == style
    assert rep["duration_s"] < scenario.time_limit_s
    # Online style steers the hand point, L ahead of the centre, onto the formation slot.
    slack_m = scenario.goal_tolerance_m + (scenario.hand_length_m if style == "online" else 0.0)
    for robot in rep["robots"]:
        assert robot["reached"] is True
        assert robot["goal"] is not None
        assert robot["time_to_goal_s"] is not None
        assert math.dist(robot["final"], robot["goal"]) <= slack_m + 1e-6


def _noisy(scenario: Scenario) -> Scenario:
    """``scenario`` with sensor and odometry noise, so that the seed matters."""
    noise = NoiseConfig(
        sonar_range_std_m=0.02,
        sonar_dropout_prob=0.02,
        odom_v_std_frac=0.01,
        odom_omega_std_frac=0.01,
    )
    return scenario.model_copy(update={"noise": noise})


def _without_wall_clock(report: dict) -> dict:
    out = copy.deepcopy(report)
    for path in WALL_CLOCK:
        node = out
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return out


def test_same_seed_same_report(tmp_path: Path) -> None:
    scenario = _noisy(load_scenario("case1"))
    a = run_inproc(scenario, seed=7, out_dir=tmp_path / "a")
    b = run_inproc(scenario, seed=7, out_dir=tmp_path / "b")
    assert a.outcome is Outcome.REACHED
    assert _without_wall_clock(a.report) == _without_wall_clock(b.report)
    assert (tmp_path / "a" / "trajectories.csv").read_bytes() == (
        tmp_path / "b" / "trajectories.csv"
    ).read_bytes()
    # The noise does depend on the seed.
    c = run_inproc(scenario, seed=8)
    assert _without_wall_clock(c.report) != _without_wall_clock(a.report)


def test_report_has_every_key_and_the_files(tmp_path: Path) -> None:
    scenario = load_scenario("case3")
    result = run_inproc(scenario, out_dir=tmp_path)
    rep = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    assert rep == json.loads(json.dumps(result.report))
    for key in TOP_KEYS:
        assert key in rep, key
    assert rep["scenario"] == "case3"
    assert rep["mode"] == "inproc"
    assert rep["wall_s"] > 0.0
    assert [r["id"] for r in rep["robots"]] == list(scenario.ids)
    for robot, spec in zip(rep["robots"], scenario.robots, strict=True):
        for key in ROBOT_KEYS:
            assert key in robot, (robot["id"], key)
        assert robot["model"] == spec.model
        assert robot["start"] == pytest.approx(list(spec.start_m))
        assert robot["path_length_m"] > 0.0
        assert robot["min_obstacle_clearance_m"] > 0.0
        assert robot["min_robot_separation_m"] > 0.0
    lat = rep["latency"]
    assert set(lat["sense_to_command_ms"]) >= {"p50", "p99", "max"}
    assert set(lat["cycle_ms"]) >= {"p50", "p99"}
    assert 0.0 < lat["sense_to_command_ms"]["p50"] <= lat["sense_to_command_ms"]["max"]
    assert lat["cycle_ms"]["p50"] == pytest.approx(100.0)
    assert set(rep["messages"]) >= {"published", "dropped_invalid"}

    with (tmp_path / "trajectories.csv").open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    sources = {(int(r["robot"]), r["source"]) for r in rows}
    assert sources == {(rid, src) for rid in scenario.ids for src in ("truth", "odom")}
    for name in ("trajectory.png", "speeds.png"):
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG_MAGIC), name
        assert len(data) > 1000, name


def test_cli_passes_the_navigator(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "fig2", "--inproc", "--navigator", "paper", "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr()
    rep = json.loads((tmp_path / "report.json").read_text(encoding="utf-8"))
    assert rep["navigator"] == "paper"
    assert rep["outcome"] == "reached"
