"""The agent on a robot that reports its own limits, contacts and backlog, over real TCP/Zenoh."""

from __future__ import annotations

import math
import os
import signal
import subprocess
from collections.abc import Iterator

import pytest
from agentkit import ESTOP_CONFIRM, ONE_ROBOT, ROBOT, Hub

from fleet.agent.statefile import read_pose
from fleet.bus import free_port
from fleet.control.models import RobotLimits
from fleet.schemas import keys
from fleet.schemas.config import parse_scenario
from fleet.schemas.messages import State, decode
from fleet.sim_robot.server import SimOptions, SimServer
from testkit import fleet_argv, stop_process, wait_for

pytestmark = pytest.mark.slow

# Robot 1 (a P3-DX) faces a box whose face is 1.2 m ahead of its front.
BOX_AHEAD = ONE_ROBOT + "[[obstacles.boxes]]\ncenter_m = [2.0, 0.0]\nsize_m = [1.0, 3.0]\n"
LOW = RobotLimits(1.0, math.radians(100.0))  # a P3-DX whose firmware allows 1.0 m/s, 100 deg/s


@pytest.fixture
def sim() -> Iterator[SimServer]:
    options = SimOptions(port_base=free_port(), zenoh=None, reported_limits={ROBOT: LOW})
    server = SimServer(parse_scenario(BOX_AHEAD), options)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def _up(hub: Hub, agent, n: int = 3) -> None:
    assert wait_for(lambda: hub.n_poses() >= n, 15.0), agent.output()


def _truth(sim: SimServer) -> tuple[float, float]:
    with sim.lock:
        t = sim.world.truth(ROBOT)
    return t.x_m, t.y_m


def test_config_limits_applied_and_published(hub, start_agent, master):
    master.omega_rad_s = 4.55  # what an unclamped controller once sent
    agent = start_agent()
    _up(hub, agent)
    assert wait_for(lambda: hub.status() is not None and hub.status().max_v_m_s > 0, 5.0)
    s = hub.status()
    assert s.max_v_m_s == pytest.approx(1.0)
    assert s.max_omega_rad_s == pytest.approx(math.radians(100.0))
    replies = list(hub.session.get(keys.state(hub.fleet, ROBOT), timeout=2.0))
    state = decode(replies[0].ok.payload.to_bytes(), State)
    assert (state.max_v_m_s, state.max_omega_rad_s) == pytest.approx((1.0, math.radians(100.0)))
    master.enabled.set()
    assert wait_for(lambda: hub.pose().omega_rad_s > 1.5, 8.0), agent.output()
    n = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() > n + 5, 5.0)
    assert max(p.omega_rad_s for p in hub.poses_since(0)) <= math.radians(100.0) + 0.02
    assert "CONFIG Pioneer p3dx" in agent.output()


def test_stall_stops_the_robot_and_is_reported(hub, start_agent, master, sim):
    agent = start_agent()
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: hub.status() is not None and hub.status().contacts >= 1, 20.0), (
        agent.output()
    )
    master.enabled.clear()
    assert "CONTACT 1: stall" in agent.output()
    with sim.lock:
        assert sim.world.in_contact(ROBOT) or sim.world.is_stalled(ROBOT, 2_000_000_000)
    # The commands that came while the stall bits were up were refused.
    assert wait_for(lambda: hub.status().commands_rejected > 0, 5.0)


def test_burst_after_a_freeze_moves_nothing(hub, start_agent, master):
    agent = start_agent()
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: hub.pose().v_m_s > 0.2, 8.0), agent.output()
    master.enabled.clear()
    os.kill(agent.proc.pid, signal.SIGSTOP)
    try:
        n = hub.n_poses()
        wait_for(lambda: False, 2.5)  # the freeze itself: nothing to wait for
    finally:
        os.kill(agent.proc.pid, signal.SIGCONT)
    assert wait_for(lambda: hub.status() is not None and hub.status().sips_superseded >= 15, 5.0)
    s = hub.status()
    assert s.sip_bursts >= 1
    assert s.loop_stalls >= 1
    # ~25 SIPs queued in the link; the agent published the newest, not the backlog.
    resumed = hub.poses_since(n)
    assert len(resumed) < 15
    assert "only the newest is used" in agent.output()
    assert "stop first" in agent.output()


def test_killed_agent_resumes_its_pose(hub, start_agent, master, sim, tmp_path):
    # At 0.25 m/s the robot coasts ~4 cm after its link drops (0.8 m/s^2 ramp) and moves
    # <= 2.5 cm between pose-file writes (0.1 s): what the restarted agent cannot know.
    master.v_m_s = 0.25
    # As on a real robot (no SIM_STAT asked): placed at its start, then a crash restart.
    agent = start_agent("--no-pose-from-sim", "--assume-start")
    _up(hub, agent)
    master.enabled.set()
    assert wait_for(lambda: hub.pose().x_m > 0.4, 10.0), agent.output()
    agent.proc.kill()  # SIGKILL while driving: no clean exit, no final write
    agent.proc.wait(timeout=5)
    master.enabled.clear()
    assert wait_for(lambda: not sim.connected(ROBOT), 5.0)
    files = list((tmp_path / "state").glob("*.json"))
    assert len(files) == 1
    record = read_pose(files[0], files[0].name.removesuffix(f"-robot{ROBOT}.json"), ROBOT)
    assert record is not None
    assert not record.clean_exit
    n = hub.n_poses()
    again = start_agent("--no-pose-from-sim")
    assert wait_for(lambda: hub.n_poses() > n + 3, 15.0), again.output()
    assert "RESUMING from pose file" in again.output()
    assert "a crash restart" in again.output()
    pose = hub.pose()
    assert math.dist((pose.x_m, pose.y_m), _truth(sim)) < 0.1
    assert wait_for(lambda: hub.status().pose_source == "state_file", 5.0)
    assert hub.status().pose_verified


def test_pose_from_sim_anchors_to_the_true_pose(hub, start_agent, sim):
    with sim.lock:  # the robot stands elsewhere than its scenario start, as after a crash
        sim.world.set_pose(ROBOT, -1.5, 2.0, math.radians(90.0))
    agent = start_agent()  # a tcp: link is asked by default
    _up(hub, agent)
    pose = hub.pose()
    assert math.dist((pose.x_m, pose.y_m), (-1.5, 2.0)) < 0.02, agent.output()
    assert pose.theta_rad == pytest.approx(math.radians(90.0), abs=0.02)
    assert "ANCHORED to the simulator's true pose" in agent.output()
    assert wait_for(lambda: hub.status().pose_source == "simulator", 5.0)


def test_an_assumed_start_warns_loudly(hub, start_agent):
    agent = start_agent("--no-pose-from-sim", "--assume-start")
    _up(hub, agent)
    assert "ASSUMING the robot stands at its start" in agent.output()
    assert wait_for(lambda: hub.status().pose_source == "scenario_start_assumed", 5.0)
    assert hub.status().pose_verified


def _drive(hub: Hub, robot: int = ROBOT, config=None) -> subprocess.CompletedProcess:
    extra = ["--config", str(config)] if config is not None else []
    return subprocess.run(
        fleet_argv(
            "drive",
            "--robot",
            str(robot),
            "--v-m-s",
            "0.3",
            "--duration-s",
            "0.5",
            "--fleet",
            hub.fleet,
            "--zenoh-connect",
            hub.endpoint,
            *extra,
        ),
        capture_output=True,
        text=True,
        timeout=30,
    )


def test_drive_tells_the_truth(hub, start_agent):
    out = _drive(hub)  # nothing runs yet
    assert out.returncode == 1, out
    assert "robot 1: no live agent" in out.stderr, out
    agent = start_agent()
    _up(hub, agent)
    out = _drive(hub)
    assert out.returncode == 1, out
    assert "robot 1: its agent rejects teleop; start it with --allow-teleop" in out.stderr
    out = _drive(hub, robot=3, config=agent.config)
    assert out.returncode == 1, out
    assert "robot 3 is not in fleet0.toml" in out.stderr, out
    stop_process(agent.proc)
    teleop = start_agent("--allow-teleop")
    n = hub.n_poses()
    assert wait_for(lambda: hub.n_poses() > n + 3, 15.0), teleop.output()
    out = _drive(hub)
    assert out.returncode == 0, (out, teleop.output())
    assert "accepted" in out.stdout


def test_estop_reports_confirmations(hub, start_agent):
    agent = start_agent()
    _up(hub, agent)
    base = ["--fleet", hub.fleet, "--zenoh-connect", hub.endpoint, *ESTOP_CONFIRM]
    out = subprocess.run(fleet_argv("estop", *base), capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, (out, agent.output())
    assert "confirmed by robots [1] of live robots [1]" in out.stdout
    out = subprocess.run(
        fleet_argv("estop", "--release", *base), capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out
