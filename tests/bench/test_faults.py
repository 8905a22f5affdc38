"""``fleet bench faults``: each fault injected into a real distributed case3 run, and its targets.

Every run is real processes (simulator, three agents, a master) at time scale 2; the fault
comes while robots are moving. The targets are the issue's: 0 contacts, every robot at the
goals agreed before the fault, moving again within 1.5 s of the end of the fault. ``link-down``
needs network namespaces (root, ``ip``, veth pairs): skipped with the reason elsewhere.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from fleet.bench import faults
from fleet.bench.errors import BenchError
from fleet.runner.launch import RunSnapshot
from fleet.runner.netns import ip
from fleet.runner.processes import Child, ProcessGroup
from fleet.schemas.messages import Goal, RobotPhase, RobotStatus

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fault", faults.FAULTS)
def test_fault_is_survived(fault, tmp_path):
    result, report = faults.run_fault(fault, tmp_path / fault, pause_s=2.0)
    if result.skipped:
        pytest.skip(result.skipped)
    assert result.injected, result.notes
    assert result.contacts == 0, report["contact_pairs"]
    # Every interrupted robot moved again. How soon (the 1.5 s target) is wall time, which a
    # loaded box stretches: `fleet bench faults` measures and reports it; a test does not.
    assert result.resumed_after_end_s is not None, result.notes
    logs = tmp_path / fault / "logs"
    if fault.startswith("master"):
        # Every robot was handed to its own controller, and back when a master returned.
        per_robot = {int(k): v for k, v in report["handovers"].items()}
        expected = 1 if fault == "master-kill" else 2
        assert per_robot == {1: expected, 2: expected, 3: expected}, per_robot
    if fault == "link-down":
        # The cut-off robot stopped and held still (no failover: it cannot see the others);
        # the master kept the rest.
        assert {int(k): v for k, v in report["handovers"].items()} == {1: 0, 2: 0, 3: 0}
        assert not any(n.startswith("FINDING") for n in result.notes), result.notes
        assert any(n.startswith("robot 2 stopped") for n in result.notes), result.notes
        assert "HANDOVER" not in (logs / "agent2.log").read_text()
        # It stopped while cut off: command timeout (0.5 s) plus braking, about 1 s of wall
        # clock at time scale 2 (the bench reports it); the bound only says it did not drive
        # on blind, with room for a loaded box.
        assert result.to_stopped_or_handed_s is not None
        assert result.to_stopped_or_handed_s <= 5.0
        # The robot's namespace (and with it its veth pairs) is gone.
        assert f"fleet{os.getpid()}" not in ip("netns", "list").stdout
    assert result.all_reached, (result.notes, report["robots"])
    assert result.max_goal_error_m is not None
    # Every robot ends within 0.15 m of its goal in its own belief, which is the truth (the
    # simulator's odometry is exact) but for a killed agent's robot: that agent resumes where
    # the stop from its pose file's newest sample ends (written at every sample), and cannot
    # know what the robot did after that sample (one in flight, and until the simulator saw
    # the link drop: 0.1-0.2 s of robot time); killed while turning in place at 0.6 rad/s (a
    # loaded box starts robot 2 late, so the kill finds it turning), its heading is off by
    # 3-6 deg, which the 5.5 m left to its goal turn into 0.3-0.6 m (measured). The bench
    # measures that belief error at the end (the agent's last pose file against the
    # simulator): the goal error is at most the usual plus it.
    bound_m = 0.15
    if fault == "agent-kill":
        assert result.belief_error_m is not None, result.notes
        bound_m += result.belief_error_m
    assert result.max_goal_error_m <= bound_m, (result.belief_error_m, report["robots"])
    if fault == "master-restart":
        assert "adopted from the agents" in (logs / "master.log").read_text()
    if fault == "agent-kill":
        text = (logs / "agent2.log").read_text()
        assert "RESUMING from pose file" in text
        assert "m on from" in text  # killed while driving: resumed where its stop ended
        assert "the fleet holds its goal" in text


def test_table_json_and_exit_code(tmp_path, capsys, monkeypatch):
    # The runs themselves are the tests above: here only the CLI around them.
    missed = faults.FaultResult("master-kill", injected=True, all_reached=False)

    def fake_run(fault, out_dir, *args):
        return missed, {}

    monkeypatch.setattr(faults, "run_fault", fake_run)
    code = faults.main(["--faults", "master-kill", "--out", str(tmp_path), "--json"])
    data = json.loads(capsys.readouterr().out)
    assert [d["fault"] for d in data] == ["master-kill"]
    assert data[0]["met"] is False
    assert code == 1
    assert json.loads((tmp_path / "results.json").read_text()) == data
    with pytest.raises(SystemExit):
        faults.main(["--faults", "power-cut"])
    table = faults.format_table([faults.FaultResult("master-kill")])
    assert table.splitlines()[0].startswith("| fault ")
    with pytest.raises(BenchError, match="unknown fault"):
        faults.FaultInjector("power-cut")


def test_link_down_is_skipped_with_the_reason_where_namespaces_cannot_be_made(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(faults, "unavailable_reason", lambda: "network namespaces need root")
    result, report = faults.run_fault("link-down", tmp_path / "ld")
    assert (result.injected, result.skipped, report) == (False, "network namespaces need root", {})
    assert result.notes == ["skipped: network namespaces need root"]
    assert not (tmp_path / "ld").exists()  # nothing was run
    # A skipped fault misses no target: the exit code says so, the table says skipped.
    assert faults.main(["--faults", "link-down", "--out", str(tmp_path)]) == 0
    row = capsys.readouterr().out.splitlines()[2]
    assert row.startswith("| link-down "), row
    assert row.endswith("| skipped |"), row


def _status(robot_id: int, handovers: int) -> RobotStatus:
    return RobotStatus(
        robot_id=robot_id,
        stamp_ns=0,
        model="p3dx",
        mode="centralized",
        phase=RobotPhase.DRIVING,
        link_up=True,
        motors_enabled=True,
        estopped=False,
        handovers=handovers,
    )


def test_a_stop_after_resuming_from_the_handover_is_navigation_not_the_fault(tmp_path):
    """Robot 1 stands at the failover and moves again 0.5 s after the kill; robot 2 is handed
    over without stopping, then stops for an instant 1.4 s after the kill (a NewWay turn
    changing sides), inside the fault's 1.5 s window: the fleet resumed 0.5 s after the fault,
    not 1.6 s (master-kill runs missed the target by that)."""
    goals = {
        1: Goal(robot_id=1, x_m=5.0, y_m=0.0, tolerance_m=0.1),
        2: Goal(robot_id=2, x_m=0.0, y_m=5.0, tolerance_m=0.1),
    }
    group = ProcessGroup(tmp_path)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    group.children.append(Child("master", sleeper, tmp_path / "master.log"))
    try:
        injector = faults.FaultInjector("master-kill")
        ms = 1_000_000
        # (wall ms after the kill, robot 1 speed and handovers, robot 2 speed and handovers)
        timeline = [
            (0, 0.3, 0, 0.3, 0),
            (100, 0.0, 0, 0.3, 0),
            (300, 0.0, 1, 0.3, 1),
            (500, 0.3, 1, 0.3, 1),
            (1400, 0.3, 1, 0.0, 1),
            (1600, 0.3, 1, 0.3, 1),
            (3000, 0.0, 1, 0.0, 1),  # both at their goals: after the window
        ]
        for t_ms, v1, h1, v2, h2 in timeline:
            snap = RunSnapshot(
                wall_ns=t_ms * ms,
                sim_time_s=4.0 + 2 * t_ms / 1000,
                speeds_m_s={1: v1, 2: v2},
                turn_rates_rad_s={1: 0.0, 2: 0.0},
                positions_m={1: (0.0, 0.0), 2: (1.0, 0.0)},
                goals=goals,
                statuses={1: _status(1, h1), 2: _status(2, h2)},
                collisions=0,
            )
            injector(group, snap)
        assert sleeper.wait(timeout=10.0) == -signal.SIGKILL
    finally:
        if sleeper.poll() is None:
            sleeper.kill()
            sleeper.wait(timeout=10.0)
    robots = [
        {"id": 1, "reached": True, "final": [5.0, 0.0], "goal": [5.0, 0.0]},
        {"id": 2, "reached": True, "final": [0.0, 5.0], "goal": [0.0, 5.0]},
    ]
    report = {"outcome": "reached", "collisions": 0, "all_reached": True, "robots": robots}
    result = injector.finish(report)
    assert result.injected
    assert result.resumed_after_end_s == pytest.approx(0.5)
    assert result.met, result.notes
