"""Attacks on a secured fleet (issue 11): a real ``fleet router`` with mutual TLS and the
generated access control, a real ``fleet sim`` and two real ``fleet agent`` processes.

Each rogue must get 0 commands accepted (the agent's status counters) and move no robot (the
simulator's ground truth), while the same traffic from an authorised certificate still flows,
so every check here would fail if the router let the rogue through.
"""

from __future__ import annotations

import math
import os
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from securekit import (
    TWO_ROBOTS,
    Observer,
    Procs,
    client,
    fleet_cmd,
    make_certs,
    start_fleet,
    tls_of,
    write_config,
)

from fleet.bus import BusError, free_port, free_port_block, open_session
from fleet.schemas import keys
from fleet.schemas.messages import EStop, VelocityCommand, encode
from fleet.security.authority import init_ca, issue
from fleet.tools.estop import estop_confirmed, put_estop
from testkit import wait_for

pytestmark = pytest.mark.slow

ROGUE_S = 1.0  # how long each rogue publishes (s)
SETTLE_S = 1.0  # how long a rejected command would take to show up in status and truth (s)


@dataclass
class SecureFleet:
    fleet: str
    endpoint: str
    certs: Path
    config: Path
    procs: Procs
    operator: zenoh.Session
    observer: Observer


@pytest.fixture(scope="module")
def secure_fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[SecureFleet]:
    import numpy as np

    root = tmp_path_factory.mktemp("secure")
    certs = make_certs(root / "certs")
    (root / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    fleet = f"sec{os.getpid()}"
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    base = free_port_block(2, np.random.default_rng())
    config = write_config(root / "fleet.toml", fleet, endpoint, base, scenario="two.toml")
    procs = Procs(root)
    operator = None
    observer = None
    try:
        start_fleet(procs, config, endpoint, root / "two.toml", base, (1, 2))
        operator = open_session(client(endpoint, tls_of(certs, "operator")), retry=False)
        observer = Observer(operator, fleet)
        up = wait_for(
            lambda: (
                all((s := observer.latest_status(r)) is not None and s.link_up for r in (1, 2))
                and observer.true_xy(1) is not None
            ),
            40.0,
        )
        assert up, procs.logs()
        yield SecureFleet(fleet, endpoint, certs, config, procs, operator, observer)
    finally:
        if observer is not None:
            observer.close()
        if operator is not None:
            operator.close()
        procs.stop_all()


def _command(
    sf: SecureFleet,
    session: zenoh.Session,
    key: str,
    source: str,
    duration_s: float,
    v_m_s: float = 0.3,
) -> int:
    """Publish, at 20 Hz for ``duration_s`` (s), commands for robot 1 that its agent would accept
    from the master: each answers robot 1's newest pose (so it is fresh). The number sent."""
    pub = session.declare_publisher(key, express=True)
    sent = 0
    ev = threading.Event()
    try:
        for _ in range(int(duration_s * 20)):
            pose = sf.observer.latest_pose(1)
            if pose is not None:
                cmd = VelocityCommand(
                    robot_id=1,
                    v_m_s=v_m_s,
                    omega_rad_s=0.0,
                    answers_seq=pose.seq,
                    answers_stamp_ns=pose.stamp_ns,
                    source=source,
                    sender="test",
                    sent_ns=time.time_ns(),
                    valid_s=0.5,
                )
                pub.put(encode(cmd))
                sent += 1
            ev.wait(0.05)
    finally:
        pub.undeclare()
    return sent


def _moved(sf: SecureFleet, before: tuple[float, float]) -> float:
    now = sf.observer.true_xy(1)
    return math.dist(before, now) if now is not None else math.nan


def _authorised_master_moves_robot1(sf: SecureFleet) -> None:
    """The master's certificate gets its commands accepted and robot 1 moves (then stops)."""
    accepted0, xy0 = sf.observer.accepted(1), sf.observer.true_xy(1)
    with open_session(client(sf.endpoint, tls_of(sf.certs, "master")), retry=False) as master:
        sent = _command(sf, master, keys.cmd_vel(sf.fleet, 1), "master", 1.0)
    assert sent > 0
    assert wait_for(lambda: sf.observer.accepted(1) > accepted0, 3.0), sf.procs.logs()
    assert wait_for(lambda: _moved(sf, xy0) > 0.02, 3.0)
    # Silence stops it (command timeout), ready for the next rogue.
    assert wait_for(lambda: (sf.observer.true_speed(1) or 0.0) < 1e-3, 3.0)


def _rogue_gets_nothing(sf: SecureFleet, session: zenoh.Session, key: str, source: str) -> None:
    assert wait_for(lambda: (sf.observer.true_speed(1) or 0.0) < 1e-3, 3.0)
    accepted0, xy0 = sf.observer.accepted(1), sf.observer.true_xy(1)
    status0 = sf.observer.latest_status(1)
    assert _command(sf, session, key, source, ROGUE_S) > 0
    # Wait for statuses sent after the rogue stopped (2 Hz), then compare.
    assert wait_for(
        lambda: (
            (s := sf.observer.latest_status(1)) is not None
            and s.stamp_ns > status0.stamp_ns + int(SETTLE_S * 1e9)
        ),
        5.0,
    )
    assert sf.observer.accepted(1) == accepted0
    assert sf.observer.latest_status(1).commands_rejected == status0.commands_rejected
    assert _moved(sf, xy0) < 1e-3


def _refused(settings) -> bool:
    try:
        session = open_session(settings, wait_s=2.0, retry=False)
    except BusError:
        return True
    session.close()
    return False


def test_tools_work_over_tls_with_the_operator_certificate(secure_fleet: SecureFleet):
    out = subprocess.run(
        fleet_cmd("status", "--config", str(secure_fleet.config)),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert "robot 1:" in out.stdout
    assert "robot 2:" in out.stdout


def test_session_without_certificate_is_refused(secure_fleet: SecureFleet, tmp_path: Path):
    sf = secure_fleet
    accepted0, xy0 = sf.observer.accepted(1), sf.observer.true_xy(1)
    # Plain TCP to the TLS port, and TLS with the fleet CA but no client certificate.
    assert _refused(client(sf.endpoint.replace("tls/", "tcp/"), None))
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", f'["{sf.endpoint}"]')
    conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("transport/link/tls/root_ca_certificate", f'"{sf.certs / "ca.crt"}"')
    with pytest.raises(zenoh.ZError):
        zenoh.open(conf)
    assert sf.observer.accepted(1) == accepted0
    assert _moved(sf, xy0) < 1e-3
    _authorised_master_moves_robot1(sf)


def test_certificate_from_another_ca_is_refused(secure_fleet: SecureFleet, tmp_path: Path):
    sf = secure_fleet
    init_ca(tmp_path / "rogue", fleet="rogue")
    issue(tmp_path / "rogue", "master", "master")
    accepted0, xy0 = sf.observer.accepted(1), sf.observer.true_xy(1)
    # A "master" certificate from the wrong CA, trusting the fleet CA (or its own): refused.
    rogue = tls_of(tmp_path / "rogue", "master")
    assert _refused(client(sf.endpoint, rogue))
    assert _refused(client(sf.endpoint, rogue.model_copy(update={"ca": str(sf.certs / "ca.crt")})))
    assert sf.observer.accepted(1) == accepted0
    assert _moved(sf, xy0) < 1e-3


def test_robot2_cannot_command_robot1(secure_fleet: SecureFleet):
    sf = secure_fleet
    with open_session(client(sf.endpoint, tls_of(sf.certs, "robot-2")), retry=False) as rogue:
        _rogue_gets_nothing(sf, rogue, keys.cmd_vel(sf.fleet, 1), "master")
        _rogue_gets_nothing(sf, rogue, keys.teleop(sf.fleet, 1), "teleop")
    # Only an operator may teleop: not even the master.
    with open_session(client(sf.endpoint, tls_of(sf.certs, "master")), retry=False) as master:
        _rogue_gets_nothing(sf, master, keys.teleop(sf.fleet, 1), "teleop")
    _authorised_master_moves_robot1(sf)


def test_robot2_cannot_release_the_estop(secure_fleet: SecureFleet):
    sf = secure_fleet
    tls2 = tls_of(sf.certs, "robot-2")
    with open_session(client(sf.endpoint, tls2), retry=False) as robot2:
        # Engaging is every fleet certificate's right: robot 2's engages it for everyone.
        # Put until both agents show it (the first put may precede robot 2's routes).
        assert wait_for(
            lambda: (
                put_estop(robot2, sf.fleet, True, "robot 2 engages"),
                all(sf.observer.latest_status(r).estopped for r in (1, 2)),
            )[1],
            3.0,
            poll_s=0.1,
        )
        for key in (keys.estop_release(sf.fleet), keys.estop(sf.fleet)):
            pub = robot2.declare_publisher(key)
            for _ in range(5):
                pub.put(encode(EStop(engaged=False, stamp_ns=time.monotonic_ns(), reason="rogue")))
            pub.undeclare()
        before = sf.observer.latest_status(1)
        assert wait_for(lambda: sf.observer.latest_status(1).stamp_ns > before.stamp_ns + 1e9, 5.0)
        assert sf.observer.latest_status(1).estopped
        assert sf.observer.latest_status(2).estopped
    # Still e-stopped: the master's commands are refused and nothing moves.
    with open_session(client(sf.endpoint, tls_of(sf.certs, "master")), retry=False) as master:
        xy0, accepted0 = sf.observer.true_xy(1), sf.observer.accepted(1)
        _command(sf, master, keys.cmd_vel(sf.fleet, 1), "master", ROGUE_S)
        assert sf.observer.accepted(1) == accepted0
        assert _moved(sf, xy0) < 1e-3
    # The operator releases it; the master drives again.
    assert estop_confirmed(sf.operator, sf.fleet, False, confirm_s=10.0).confirmed == (1, 2)
    _authorised_master_moves_robot1(sf)
