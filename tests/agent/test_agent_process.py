"""Real ``fleet agent`` processes against the simulator over TCP, seen through real Zenoh."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
from pathlib import Path

import pytest
from agentkit import ESTOP_CONFIRM, ROBOT, Hub, start_sim

from fleet.schemas import keys
from fleet.schemas.messages import EStop, RobotPhase, State, VelocityCommand, decode, encode
from testkit import fleet_argv, stop_process, wait_for

pytestmark = pytest.mark.slow


def _up(hub: Hub, agent, n: int = 3) -> None:
    ok = wait_for(lambda: hub.n_poses() >= n, 15.0)
    assert ok, f"no poses from the agent; its log:\n{agent.output()}"


def _moving(hub: Hub) -> bool:
    p = hub.pose()
    return p is not None and p.v_m_s > 0.2


def _stopped(hub: Hub) -> bool:
    p = hub.pose()
    return p is not None and abs(p.v_m_s) < 0.01 and abs(p.omega_rad_s) < 0.01


def _status(hub: Hub, pred) -> bool:
    s = hub.status()
    return s is not None and bool(pred(s))


def test_publishes_pose_sonar_status_and_state(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    n0 = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() >= n0 + 21, 10.0)
    window = hub.poses_since(n0)[:21]
    seqs = [p.seq for p in window]
    assert seqs == list(range(seqs[0], seqs[0] + 21)), "seq must increment by one per SIP"
    rate_hz = 20 / ((window[-1].stamp_ns - window[0].stamp_ns) / 1e9)
    # SIPs come every 100 ms of simulated time; a generous band keeps a loaded machine green.
    assert 5.0 <= rate_hz <= 20.0

    # A full sweep of a 16-disc ring takes 320 ms: soon every disc has a real age.
    assert wait_for(lambda: hub.sonars and max(hub.sonars[-1].ages_s) < 1.0, 5.0)
    scan = hub.sonars[-1]
    assert scan.model == "p3dx"
    assert len(scan.ranges_m) == len(scan.ages_s) == 16

    assert wait_for(lambda: _status(hub, lambda s: s.link_up and s.phase is RobotPhase.IDLE), 5.0)
    assert hub.status().model == "p3dx"

    replies = list(hub.session.get(keys.state(hub.fleet, ROBOT), timeout=2.0))
    assert replies
    assert replies[0].ok is not None
    state = decode(replies[0].ok.payload.to_bytes(), State)
    assert state.pose.robot_id == ROBOT
    assert state.sonar is not None

    # Liveliness token.
    alive = list(hub.session.liveliness().get(keys.alive_robots(hub.fleet), timeout=2.0))
    assert [keys.robot_id_from_key(str(r.ok.key_expr)) for r in alive if r.ok] == [ROBOT]


def test_fresh_commands_move_it_and_silence_stops_it(hub, start_agent, master):
    agent = start_agent()
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: _moving(hub), 5.0), agent.output()
    master.enabled.clear()
    # Command timeout 0.5 s after the last answered sample, then the ramp down (0.8 m/s^2).
    assert wait_for(lambda: _stopped(hub), 2.5)
    assert wait_for(lambda: _status(hub, lambda s: s.commands_accepted > 0), 2.0)
    s = hub.status()
    assert s.latency_p50_ms > 0.0
    assert s.commands_rejected == 0


def test_estop_stops_holds_and_releases(hub, start_agent, master):
    agent = start_agent()
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: _moving(hub), 5.0), agent.output()

    # The tool publishes the e-stop a few times; the master keeps commanding throughout.
    estop = fleet_argv(
        "estop", "--fleet", hub.fleet, "--zenoh-connect", hub.endpoint, *ESTOP_CONFIRM
    )
    subprocess.run(estop, check=True, timeout=20, capture_output=True)
    assert wait_for(lambda: _stopped(hub), 2.5)
    assert wait_for(lambda: _status(hub, lambda s: s.estopped and s.phase == "estopped"), 2.0)
    # Held: ten more SIPs (1 s) while the master is still sending, and it does not move.
    n0 = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() >= n0 + 10, 5.0)
    assert all(abs(p.v_m_s) < 0.01 for p in hub.poses_since(n0))
    assert wait_for(lambda: _status(hub, lambda s: s.commands_rejected > 0), 2.0)

    subprocess.run([*estop, "--release"], check=True, timeout=20, capture_output=True)
    assert wait_for(lambda: _moving(hub), 5.0)
    assert wait_for(lambda: _status(hub, lambda s: not s.estopped), 2.0)


def test_garbage_does_not_move_it_and_is_counted(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    pub = hub.session.declare_publisher(keys.cmd_vel(hub.fleet, ROBOT))
    p = hub.pose()
    stale = VelocityCommand(
        robot_id=ROBOT,
        v_m_s=0.5,
        omega_rad_s=0.0,
        answers_seq=p.seq,
        answers_stamp_ns=p.stamp_ns - 2_000_000_000,
        source="master",
    )
    wrong_source = stale.model_copy(update={"answers_stamp_ns": p.stamp_ns, "source": "agent"})
    not_a_command = EStop(engaged=False, stamp_ns=1)
    n0 = hub.n_poses()

    def send_all() -> bool:
        for payload in (
            b"\x00garbage",
            b"\xc1",
            encode(not_a_command),
            encode(stale),
            encode(wrong_source),
        ):
            pub.put(payload)
        s = hub.status()
        return s is not None and s.dropped_invalid >= 3 and s.commands_rejected >= 2

    # Resend until the agent has counted them (the subscription takes a moment to propagate).
    assert wait_for(send_all, 10.0, poll_s=0.1), agent.output()
    n1 = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() >= n1 + 3, 5.0)
    assert all(abs(q.v_m_s) < 1e-6 and abs(q.x_m - p.x_m) < 1e-6 for q in hub.poses_since(n0))
    assert hub.status().commands_accepted == 0
    assert agent.proc.poll() is None
    pub.undeclare()


def _truth(server) -> tuple[float, float, float]:
    with server.lock:
        t = server.world.truth(ROBOT)
    return (t.x_m, t.y_m, t.theta_rad)


def _near(pose, truth, tol_m: float = 0.05) -> bool:
    return math.dist((pose.x_m, pose.y_m), truth[:2]) < tol_m


def test_survives_simulator_restart(hub, start_agent, master, sim):
    agent = start_agent()
    _up(hub, agent)
    # Drive away from the start so that a pose restarting at the new connection's odometry
    # (0, 0, 0) would show as a jump.
    master.enabled.set()
    assert wait_for(lambda: hub.pose().x_m > 0.4, 10.0), agent.output()
    master.enabled.clear()
    assert wait_for(lambda: _stopped(hub), 2.5)
    n0 = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() >= n0 + 2, 5.0)
    before, truth = hub.pose(), _truth(sim)
    assert _near(before, truth), (before, truth)  # published in the world frame
    port = sim.ports[0]
    sim.stop()
    assert wait_for(lambda: _status(hub, lambda s: s.phase == "link_down" and not s.link_up), 10.0)
    # Each failed reconnect logs the link error, naming the port, while the agent keeps going.
    assert wait_for(lambda: f"cannot connect to 127.0.0.1:{port}" in agent.output(), 10.0)
    seq_before = hub.pose().seq
    # The robot has not moved while its simulator was down; its odometry restarts at 0.
    restarted = start_sim(port, truth)
    try:
        assert wait_for(lambda: hub.pose().seq > seq_before + 3, 15.0), agent.output()
        assert wait_for(lambda: _status(hub, lambda s: s.link_up), 5.0)
        after = [p for p in hub.poses_since(0) if p.seq > seq_before]
        assert after
        # Continuous across the restart, and still the world pose.
        assert math.dist((after[0].x_m, after[0].y_m), (before.x_m, before.y_m)) < 0.05
        assert abs(after[0].theta_rad - before.theta_rad) < 0.02
        assert _near(after[-1], _truth(restarted))
        # Driving on: the odometry of the new connection is composed onto the old pose.
        master.enabled.set()
        assert wait_for(lambda: hub.pose().x_m > before.x_m + 0.3, 10.0), agent.output()
        master.enabled.clear()
        assert wait_for(lambda: _stopped(hub), 2.5)
        n1 = hub.n_poses()
        assert wait_for(lambda: hub.n_poses() >= n1 + 2, 5.0)
        assert _near(hub.pose(), _truth(restarted))
        assert agent.proc.poll() is None
    finally:
        restarted.stop()


def _drive(hub: Hub, seconds: float) -> subprocess.Popen:
    return subprocess.Popen(
        fleet_argv(
            "drive",
            "--robot",
            str(ROBOT),
            "--v-m-s",
            "0.4",
            "--duration-s",
            str(seconds),
            "--fleet",
            hub.fleet,
            "--zenoh-connect",
            hub.endpoint,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )


def test_drive_with_teleop_allowed_moves_it(hub, start_agent):
    agent = start_agent("--allow-teleop")
    _up(hub, agent)
    drive = _drive(hub, 2.0)
    try:
        assert wait_for(lambda: _moving(hub), 6.0), agent.output()
        assert drive.wait(timeout=15) == 0
        assert wait_for(lambda: _stopped(hub), 2.5)
    finally:
        stop_process(drive)


def test_drive_without_teleop_is_rejected(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    n0 = hub.n_poses()
    drive = _drive(hub, 1.0)
    try:
        # It sends nothing: the agent's status says teleop is off, and drive says so.
        assert drive.wait(timeout=15) == 1
        assert b"start it with --allow-teleop" in drive.stdout.read()
    finally:
        stop_process(drive)
    assert all(abs(p.v_m_s) < 1e-6 for p in hub.poses_since(n0))
    assert hub.status().commands_accepted == 0


def test_echo_prints_pose_json_lines(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    out = subprocess.run(
        fleet_argv(
            "echo", keys.pose(hub.fleet, ROBOT), "--count", "3", "--zenoh-connect", hub.endpoint
        ),
        check=True,
        timeout=20,
        capture_output=True,
        text=True,
    )
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert len(lines) == 3
    assert {line["schema"] for line in lines} == {"fleet.Pose"}
    assert {line["key"] for line in lines} == {keys.pose(hub.fleet, ROBOT)}
    assert lines[1]["seq"] > lines[0]["seq"]


def test_status_tool_lists_the_robot(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    out = subprocess.run(
        fleet_argv(
            "status",
            "--json",
            "--wait-s",
            "3",
            "--fleet",
            hub.fleet,
            "--zenoh-connect",
            hub.endpoint,
        ),
        check=True,
        timeout=20,
        capture_output=True,
        text=True,
    )
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r["robot_id"] for r in rows] == [ROBOT]
    assert rows[0]["model"] == "p3dx"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_and_writes_latency(hub, start_agent, master, sim, tmp_path, sig):
    out = tmp_path / "latency.json"
    agent = start_agent("--latency-out", str(out))
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: _moving(hub), 5.0), agent.output()
    agent.proc.send_signal(sig)
    assert agent.proc.wait(timeout=10) == 128 + sig, agent.output()
    summary = json.loads(out.read_text())
    assert summary["robot_id"] == ROBOT
    assert summary["mode"] == "centralized"
    assert summary["commands_accepted"] > 0
    assert summary["samples"] == summary["commands_accepted"]
    assert summary["published"] > 0
    assert set(summary["latency_ms"]) == {"p50", "p99", "max"}
    assert set(summary["cycle_ms"]) == {"p50", "p99", "max"}
    # ENABLE 0 and CLOSE reached the robot: it is stopped with its motors off.
    assert wait_for(lambda: not sim.connected(ROBOT), 5.0)
    with sim.lock:
        assert not sim.world.motors_enabled(ROBOT)


@pytest.mark.parametrize("factory", ["make", "make_plain"])
def test_decentralized_local_controller_drives_through_the_gate(hub, start_agent, master, factory):
    """``make_plain``: a controller without ``after_sample`` (written before that hook) drives
    as well."""
    here = str(Path(__file__).parent)
    path = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH", "")) if p)
    agent = start_agent(
        "--mode",
        "decentralized",
        "--controller",
        f"forward_controller:{factory}",
        env={"PYTHONPATH": path},
    )
    _up(hub, agent)
    master.enabled.set()  # a master's commands are not accepted in decentralized mode
    assert wait_for(lambda: _moving(hub), 5.0), agent.output()
    assert wait_for(lambda: _status(hub, lambda s: s.phase == "reached"), 10.0)
    assert wait_for(lambda: _stopped(hub), 2.5)
    s = hub.status()
    assert s.mode == "decentralized"
    assert s.waiting_for == (2,)
    assert s.neighbour_age_ms == 1.5
    assert s.commands_accepted > 0
    assert s.commands_rejected > 0  # the master's
    assert hub.pose().x_m >= 0.3
    if factory == "make":
        # The hook runs once per sample, after the command was judged.
        calls = int(s.note.rpartition("after_sample ")[2])
        assert calls > 0
