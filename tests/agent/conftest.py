"""Fixtures for agent tests: a one-robot simulator, a Zenoh hub session, real agent processes.

Every Zenoh session is on tcp/127.0.0.1 with a fresh port and multicast scouting off. Agent
processes are started with ``python -m fleet.cli agent`` and always terminated (then killed) by
PID in the fixture's teardown.
"""

from __future__ import annotations

import itertools
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from agentkit import ROBOT, AgentProc, Hub, Master, start_sim, write_config

from fleet.bus import free_port, open_session, subscribe_typed
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings
from fleet.schemas.messages import Pose, RobotStatus, SonarScan
from fleet.sim_robot.server import SimServer
from testkit import fleet_argv, stop_process

_fleet_ids = itertools.count(1)


@pytest.fixture
def sim() -> Iterator[SimServer]:
    """A one-robot simulator at time scale 1 on a fresh port."""
    server = start_sim(free_port())
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def hub() -> Iterator[Hub]:
    """A Zenoh router session subscribed to robot 1's pose, sonar and status."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    fleet = f"t{os.getpid()}x{next(_fleet_ids)}"
    # A router, as on the lab network: it routes between the agent and the one-shot tools, which
    # could otherwise miss each other while peer-to-peer gossip is still connecting them.
    with open_session(ZenohSettings(mode="router", listen=(endpoint,))) as session:
        h = Hub(session, endpoint, fleet)

        def keep(bucket: list) -> Callable[[object, str], None]:
            def cb(msg: object, _key: str) -> None:
                with h.lock:
                    bucket.append(msg)

            return cb

        subs = [
            subscribe_typed(session, keys.pose(fleet, ROBOT), Pose, keep(h.poses), h.drops),
            subscribe_typed(session, keys.sonar(fleet, ROBOT), SonarScan, keep(h.sonars), h.drops),
            subscribe_typed(
                session, keys.status(fleet, ROBOT), RobotStatus, keep(h.statuses), h.drops
            ),
        ]
        try:
            yield h
        finally:
            for s in subs:
                s.undeclare()


@pytest.fixture
def start_agent(tmp_path: Path, hub: Hub, sim: SimServer) -> Iterator[Callable[..., AgentProc]]:
    """Start ``fleet agent --robot 1`` with extra args; every one started is stopped at teardown."""
    started: list[AgentProc] = []

    def start(*extra: str, env: dict[str, str] | None = None) -> AgentProc:
        k = len(started)
        cfg = write_config(tmp_path / f"fleet{k}.toml", hub.fleet, hub.endpoint, sim.ports[0])
        log = tmp_path / f"agent{k}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                fleet_argv("agent", "--config", str(cfg), "--robot", str(ROBOT), *extra),
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "FLEET_STATE_DIR": str(tmp_path / "state"), **(env or {})},
            )
        handle = AgentProc(proc, log, cfg)
        started.append(handle)
        return handle

    try:
        yield start
    finally:
        for handle in started:
            stop_process(handle.proc)


@pytest.fixture
def master(hub: Hub) -> Iterator[Master]:
    """A pose-triggered master driving robot 1 forward at 0.4 m/s while ``enabled``."""
    m = Master(hub, 0.4)
    try:
        yield m
    finally:
        m.close()
