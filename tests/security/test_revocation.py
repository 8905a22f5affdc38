"""Revocation and roles, enforced by the secured router's gateway (issue 22, parts 2 and 3): a
real ``fleet router`` process with ``[security]``, real Zenoh client sessions with real fleet
certificates on 127.0.0.1 (fresh ports, scouting off), ``fleet keys revoke`` run as a process.

What a session may do is shown by what arrives: robot k's certificate may publish its own pose,
which an operator's subscriber receives; a certificate the gateway refuses gets no session, so
nothing it publishes arrives."""

from __future__ import annotations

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
    Procs,
    client,
    fleet_cmd,
    forge_cert,
    make_certs,
    start_secured_router,
    tls_of,
    write_config,
)

from fleet.bus import BusError, free_port, open_session
from fleet.schemas import keys
from fleet.schemas.security import TlsFiles
from fleet.security.authority import issue
from testkit import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


@dataclass
class Secured:
    certs: Path
    config: Path
    endpoint: str
    fleet: str
    procs: Procs

    def router_log(self) -> str:
        return self.procs.log("router")


@pytest.fixture
def secured(tmp_path: Path) -> Iterator[Secured]:
    certs = make_certs(tmp_path / "certs")
    (tmp_path / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    fleet = f"rev{os.getpid()}"
    config = write_config(tmp_path / "fleet.toml", fleet, endpoint, 9100, scenario="two.toml")
    procs = Procs(tmp_path)
    try:
        start_secured_router(procs, config, endpoint)
        yield Secured(certs, config, endpoint, fleet, procs)
    finally:
        procs.stop_all()


class Heard:
    """Samples arriving on one key: how many, and when the last came (monotonic s)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._lock = threading.Lock()
        self.count = 0
        self.last_s = 0.0
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, _sample: zenoh.Sample) -> None:
        with self._lock:
            self.count += 1
            self.last_s = time.monotonic()

    def quiet_for(self, span_s: float) -> bool:
        with self._lock:
            return time.monotonic() - self.last_s >= span_s


def _session(s: Secured, tls: TlsFiles) -> zenoh.Session:
    return open_session(client(s.endpoint, tls), wait_s=3.0, retry=False)


def _refused(s: Secured, tls: TlsFiles) -> bool:
    """True when a session with ``tls`` cannot be opened through the router."""
    try:
        session = open_session(client(s.endpoint, tls), wait_s=2.0, retry=False)
    except BusError:
        return True
    session.close()
    return False


def _delivers(s: Secured, tls: TlsFiles, robot_id: int) -> bool:
    """Robot ``robot_id``'s pose key, put with ``tls``, reaches an operator's subscriber."""
    with _session(s, tls_of(s.certs, "operator")) as operator, _session(s, tls) as robot:
        heard = Heard(operator, keys.pose(s.fleet, robot_id))
        return bool(
            wait_for(lambda: robot.put(keys.pose(s.fleet, robot_id), b"p") or heard.count, 5.0)
        )


def _revoke(s: Secured, name: str) -> str:
    out = subprocess.run(
        fleet_cmd("keys", "revoke", str(s.certs), name),
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def _kept(s: Secured, name: str) -> TlsFiles:
    """The TLS files of ``name``'s revoked certificate, as ``fleet keys revoke`` moved them."""
    (crt,) = s.certs.glob(f"{name}.crt.revoked-*")
    (pem,) = s.certs.glob(f"{name}.key.revoked-*")
    return TlsFiles(ca=str(s.certs / "ca.crt"), cert=str(crt), key=str(pem))


def test_a_revoked_certificate_gets_no_session_and_its_successor_does(secured: Secured) -> None:
    s = secured
    assert _delivers(s, tls_of(s.certs, "robot-2"), 2)  # before: it works
    printed = _revoke(s, "robot-2")
    assert printed.startswith("revoked robot-2 (serial "), printed
    assert wait_for(lambda: ": 1 revoked serials" in s.router_log(), 5.0), s.router_log()
    old = _kept(s, "robot-2")
    with _session(s, tls_of(s.certs, "operator")) as operator:
        heard = Heard(operator, keys.pose(s.fleet, 2))
        assert _refused(s, old)
        assert heard.count == 0
    assert wait_for(lambda: "is revoked" in s.router_log(), 5.0), s.router_log()
    assert "refused a client ('robot-2'): certificate 'robot-2' (serial " in s.router_log()
    issue(s.certs, "robot", "robot-2")  # its successor, with a new serial
    assert _delivers(s, tls_of(s.certs, "robot-2"), 2), s.router_log()


def test_a_live_session_is_closed_when_its_certificate_is_revoked(secured: Secured) -> None:
    s = secured
    with (
        _session(s, tls_of(s.certs, "operator")) as operator,
        _session(s, tls_of(s.certs, "robot-1")) as robot,
    ):
        heard = Heard(operator, keys.pose(s.fleet, 1))
        stop = threading.Event()

        def publish() -> None:
            while not stop.wait(0.02):
                robot.put(keys.pose(s.fleet, 1), b"p")

        publisher = threading.Thread(target=publish, daemon=True)
        publisher.start()
        try:
            assert wait_for(lambda: heard.count >= 10, 5.0)
            revoked_at_s = time.monotonic()
            _revoke(s, "robot-1")
            assert wait_for(lambda: "closed the live session of 'robot-1'" in s.router_log(), 10.0)
            # The publisher keeps putting; nothing it puts arrives any more.
            assert wait_for(lambda: heard.quiet_for(1.0), 10.0), heard.count
            count = heard.count
            assert wait_for(lambda: heard.quiet_for(2.0), 10.0)
            assert heard.count == count
            assert heard.last_s - revoked_at_s < 5.0  # generous: the gateway polls every 1 s
        finally:
            stop.set()
            publisher.join(2.0)


def test_a_certificate_whose_role_does_not_fit_its_name_is_refused(secured: Secured) -> None:
    """CN=master with OU=sim (what `fleet keys issue DIR sim master` gave before), made with
    the cryptography API since `fleet keys issue` now refuses it."""
    s = secured
    forged = forge_cert(s.certs, "master", "sim")
    assert _refused(s, forged)
    assert wait_for(lambda: "has role 'sim', but that name is a master's" in s.router_log(), 5.0)
    assert not _refused(s, tls_of(s.certs, "master"))
