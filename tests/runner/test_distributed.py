"""``fleet run`` as separate processes (simulator, agents, master) over real Zenoh, and its CLI.

Multi-process runs are marked slow (they still run in CI) and use a time scale of 3, so that a
built-in scenario takes a few seconds to a few tens of seconds of wall time on two cores.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fleet.control.spec import fleet_spec
from fleet.runner.launch import LaunchOptions, _RunSite, _start_children, run_distributed
from fleet.runner.report import Outcome
from fleet.schemas.config import load_scenario, parse_scenario
from testkit import fleet_argv, reference_goals, wait_for

TIME_SCALE = 3.0
MODES = ("centralized", "sequential", "decentralized")
OUTPUT_FILES = ("report.json", "trajectories.csv", "trajectory.png", "speeds.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

GOAL_IN_BOX = """
name = "goal-in-box"
description = "Robot 2's formation goal (4.5, 0) is the centre of a box: it can never be reached"
graph = "complete"
consensus = "goal"
time_limit_s = 60.0

[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
offset_m = [0.0, 0.0]

[[robots]]
id = 2
model = "p3dx"
start_m = [6.0, 0.0]
heading_deg = 180.0
offset_m = [3.0, 0.0]

[[obstacles.boxes]]
center_m = [4.5, 0.0]
size_m = [1.0, 1.0]
"""


def _scenario_reference(scenario: object) -> np.ndarray:
    """Eq. (2)'s goals (N, 2) from the scenario's starts, offsets and graph (``testkit``)."""
    spec = fleet_spec(scenario)
    starts = [r.start_m for r in scenario.robots]  # type: ignore[attr-defined]
    return reference_goals(spec.adjacency, np.array(starts, dtype=float), spec.offsets_m)


def _fleet_process_alive(pid: int) -> bool:
    """Whether ``pid`` is still a live fleet process (a reused pid of another program is not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False  # another user's process has the pid now
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"fleet.cli" in cmdline


def _assert_no_child_left(report: dict) -> None:
    procs = report["processes"]
    assert procs, "the report names no process"
    alive = {name: p["pid"] for name, p in procs.items() if _fleet_process_alive(p["pid"])}
    assert not alive, f"still running after the run: {alive}"
    assert all(p["exit_code"] is not None for p in procs.values()), procs


def _assert_outputs(out: Path) -> dict:
    for name in OUTPUT_FILES:
        assert (out / name).is_file(), name
    for name in ("trajectory.png", "speeds.png"):
        assert (out / name).read_bytes().startswith(PNG_MAGIC), name
    return json.loads((out / "report.json").read_text(encoding="utf-8"))


def _assert_reached(report: dict) -> None:
    assert report["outcome"] == "reached", report["notes"]
    assert report["all_reached"] is True
    assert report["collisions"] == 0, report["contact_pairs"]
    # Every agent's status reached the runner, with no stall or bump of its own.
    assert [r["contacts_reported"] for r in report["robots"]] == [0] * len(report["robots"])
    for robot in report["robots"]:
        assert robot["reached"] is True, robot
        assert robot["goal"] is not None, robot
    lat = report["latency"]
    for key in ("p50", "p99", "max"):
        value = lat["sense_to_command_ms"][key]
        assert math.isfinite(value), key
        assert value > 0.0, key
    assert lat["cycle_ms"]["p50"] > 0.0
    assert lat["cycle_ms"]["p99"] >= lat["cycle_ms"]["p50"]
    assert report["messages"]["published"] > 0


def _run(ref: str, mode: str, out: Path, time_scale: float = TIME_SCALE) -> dict:
    options = LaunchOptions(
        scenario_ref=ref,
        scenario=load_scenario(ref),
        mode=mode,
        out_dir=out,
        time_scale=time_scale,
        progress=False,
    )
    result = run_distributed(options)
    report = _assert_outputs(out)
    assert report == json.loads(json.dumps(result.report))
    assert report["mode"] == mode
    assert (result.outcome is Outcome.REACHED) == (report["outcome"] == "reached")
    return report


# Every mode on case1 (the simplest) and crossing4 (four robots crossing: the hardest for
# robot-robot avoidance); case2 and case3 in the modes they are not run in elsewhere (case3 runs
# centralized in every fault test of tests/bench/test_faults.py, case1 centralized in
# test_fleet_run_cli_subprocess below), which keeps make test's time.
# Four robots crossing at time scale 3 need three times the real CPU per simulated second, which
# a box loaded by the other workers may not have: its controllers fall behind the world, and a
# world that does not wait is what makes contacts (at time scale 1 there is 3x the headroom).
_TIME_SCALES = {"crossing4": 2.0}
BUILTIN_RUNS = [
    *(
        (name, mode)
        for name in ("case1", "crossing4")
        for mode in MODES
        if (name, mode) != ("case1", "centralized")
    ),
    ("case2", "sequential"),
    ("case2", "decentralized"),
    ("case3", "decentralized"),
]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "mode"), BUILTIN_RUNS)
def test_builtin_scenario_reaches_distributed(name: str, mode: str, tmp_path: Path) -> None:
    # One run each: a timeout, even without any contact (robots waiting on each other), fails.
    report = _run(name, mode, tmp_path / "out", _TIME_SCALES.get(name, TIME_SCALE))
    _assert_no_child_left(report)
    assert report["collisions"] == 0, report["contact_pairs"]
    _assert_reached(report)
    assert report["navigator"] == "full"
    if mode != "decentralized":
        assert "master" in report["processes"]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["centralized", "decentralized"])
def test_a_robot_of_a_model_the_scenario_defines_reaches(mode: str, tmp_path: Path) -> None:
    # deploy/turtlebot3.toml: a TurtleBot3 Burger-class robot ([[models]]) with two P3-DX, in
    # the simulator, its agent, the master and the agents' own controllers.
    ref = str(Path(__file__).resolve().parents[2] / "deploy" / "turtlebot3.toml")
    report = _run(ref, mode, tmp_path / "out")
    _assert_no_child_left(report)
    _assert_reached(report)
    assert [r["model"] for r in report["robots"]] == ["p3dx", "turtlebot3-burger", "p3dx"]


class _StartLog:
    """Stands in for a ProcessGroup: records the command line of every child it is asked to
    start."""

    def __init__(self) -> None:
        self.args: dict[str, list[str]] = {}

    def start(self, name: str, args: list[str]) -> None:
        self.args[name] = args


@pytest.mark.parametrize("mode", MODES)
def test_navigator_is_passed_to_the_controllers(mode: str, tmp_path: Path) -> None:
    options = LaunchOptions(
        scenario_ref="case1",
        scenario=load_scenario("case1"),
        mode=mode,
        out_dir=tmp_path,
        navigator="paper",
        progress=False,
    )
    log = _StartLog()
    endpoint = "tcp/127.0.0.1:1"
    site = _RunSite("f", endpoint, 30_000, tmp_path / "fleet.toml", endpoint)
    _start_children(options, log, site)
    # The agents' own controllers drive in decentralized mode and after a master failover.
    controllers = (
        ["agent1", "agent2"] if mode == "decentralized" else ["agent1", "agent2", "master"]
    )
    for name, args in log.args.items():
        has = "--navigator" in args and args[args.index("--navigator") + 1] == "paper"
        assert has == (name in controllers), (name, args)


@pytest.mark.slow
def test_decentralized_consensus_reaches_the_fig2_goals(tmp_path: Path) -> None:
    fig2 = load_scenario("fig2")
    report = _run("fig2", "decentralized", tmp_path / "out")
    _assert_no_child_left(report)
    assert "master" not in report["processes"]
    goals = np.array([r["goal"] for r in report["robots"]], dtype=float)
    # Issue 4: the agents' distributed rounds agree on eq. (2)'s closed form within 1 cm.
    np.testing.assert_allclose(goals, _scenario_reference(fig2), atol=0.01)
    _assert_reached(report)


@pytest.mark.slow
def test_fleet_run_cli_subprocess(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run(
        fleet_argv(
            "run",
            "case1",
            "--mode",
            "centralized",
            "--time-scale",
            "3",
            "--quiet",
            "--out",
            str(out),
        ),
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "outcome reached" in proc.stdout
    report = _assert_outputs(out)
    assert report["scenario"] == "case1"
    # case1 centralized of the built-in matrix above, here through the command line.
    _assert_reached(report)
    _assert_no_child_left(report)
    assert report["navigator"] == "full"
    assert "master" in report["processes"]


_PROGRESS = re.compile(r"t=\s*([0-9]+\.[0-9]) s")


def _sim_time_shown(stderr_path: Path) -> float:
    """The latest simulated time on the progress line (s), -1 before the first one."""
    try:
        text = stderr_path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return -1.0
    times = _PROGRESS.findall(text)
    return float(times[-1]) if times else -1.0


@pytest.mark.slow
def test_sigint_stops_a_run_promptly_and_reports_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    err = tmp_path / "stderr.txt"
    with err.open("wb") as fh:
        proc = subprocess.Popen(
            fleet_argv(
                "run", "case3", "--mode", "centralized", "--time-scale", "2", "--out", str(out)
            ),
            stdout=subprocess.PIPE,
            stderr=fh,
        )
    try:
        # The progress line shows simulated time moving: the simulator is up and publishing.
        assert wait_for(lambda: _sim_time_shown(err) >= 1.0, 60.0, poll_s=0.1), err.read_text()
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        stdout, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode != 0, stdout
    report = _assert_outputs(out)
    assert report["outcome"] == "interrupted"
    assert report["all_reached"] is False
    assert "interrupted" in report["notes"]
    _assert_no_child_left(report)


def test_goal_inside_a_box_ends_with_a_clear_report(tmp_path: Path) -> None:
    scenario = tmp_path / "goal_in_box.toml"
    scenario.write_text(GOAL_IN_BOX, encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.run(
        fleet_argv("run", str(scenario), "--inproc", "--out", str(out)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    report = _assert_outputs(out)
    # Robot 2 never claims its goal inside the box: it reports it unreachable, and the run
    # ends there rather than at the time limit.
    assert report["outcome"] == "unreachable"
    assert report["all_reached"] is False
    assert report["collisions"] == 0, report["contact_pairs"]
    by_id = {r["id"]: r for r in report["robots"]}
    # Robot 2's goal from eq. (2) is the box's centre, as the scenario was built to make it.
    in_box = parse_scenario(GOAL_IN_BOX, "goal-in-box")
    goal_2 = _scenario_reference(in_box)[1]
    assert goal_2 == pytest.approx(in_box.obstacles.boxes[0].center_m, abs=1e-9)
    assert by_id[2]["goal"] == pytest.approx(goal_2, abs=1e-3)
    assert by_id[2]["reached"] is False
    assert by_id[2]["status"] == "unreachable"
    assert by_id[1]["reached"] is True
    assert report["duration_s"] < 60.0
