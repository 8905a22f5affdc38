"""The secured router's gateway (fleet.security.gateway): its small pieces (who is refused, the
throttled refusal log, the CRL watch) with real certificates and CRLs, then a real
``fleet router`` process: a CRL that does not verify, one that appears late, and a clean stop."""

from __future__ import annotations

import logging
import os
import shutil
import signal
import subprocess
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from securekit import (
    TWO_ROBOTS,
    Procs,
    client,
    fleet_cmd,
    forge_cert,
    make_certs,
    tls_of,
    write_config,
)

from fleet.bus import BusError, free_port, open_session
from fleet.schemas import keys
from fleet.security.authority import init_ca, issue, revoke
from fleet.security.errors import SecurityError
from fleet.security.gateway import Peer, RevocationList, refusal
from testkit import wait_for


def _peer(path: Path | str) -> Peer:
    pem = x509.load_pem_x509_certificate(Path(path).read_bytes())
    return Peer.from_der(pem.public_bytes(serialization.Encoding.DER))


def test_refusal_checks_the_crl_and_the_role_the_name_has(tmp_path: Path) -> None:
    certs = make_certs(tmp_path)
    robot = _peer(certs / "robot-1.crt")
    assert (robot.common_name, robot.role) == ("robot-1", "robot")
    assert refusal(robot, frozenset()) is None
    assert refusal(robot, frozenset({robot.serial + 1})) is None
    assert refusal(robot, frozenset({robot.serial})) == (
        f"certificate 'robot-1' (serial {robot.serial:x}) is revoked"
    )
    forged = _peer(forge_cert(certs, "master", "sim").cert)
    assert refusal(forged, frozenset()) == (
        "certificate 'master' has role 'sim', but that name is a master's"
    )
    as_operator = _peer(forge_cert(certs, "robot-1", "operator").cert)
    assert refusal(as_operator, frozenset()) == (
        "certificate 'robot-1' has role 'operator', but that name is a robot's"
    )
    reserved = _peer(forge_cert(certs, "masterx", "operator").cert)
    assert refusal(reserved, frozenset()) == "'masterx' is no fleet certificate name"
    for name in ("router", "master", "sim", "operator", "robot-2"):
        assert refusal(_peer(certs / f"{name}.crt"), frozenset()) is None


def test_the_crl_watch_reloads_keeps_the_old_list_on_a_bad_file_and_waits_for_an_absent_one(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    ca = init_ca(tmp_path / "a")
    init_ca(tmp_path / "other")
    serial = _peer(issue(tmp_path / "a", "robot", "robot-1").cert).serial
    crl = tmp_path / "a" / "ca.crl"
    watch = RevocationList(crl, str(ca))
    assert watch.serials == frozenset()
    assert watch.poll() == frozenset()  # unchanged
    revoke(tmp_path / "a", "robot-1")
    assert watch.poll() == frozenset({serial})
    assert watch.serials == frozenset({serial})
    valid = crl.read_bytes()
    with caplog.at_level(logging.ERROR, "fleet.security.gateway"):
        shutil.copy(tmp_path / "other" / "ca.crl", crl)
        os.utime(crl, ns=(1, 1))  # a stat that surely differs, however fast the copy was
        assert watch.poll() == frozenset()
    assert watch.serials == frozenset({serial})
    assert "is not signed by the fleet CA" in caplog.text
    assert "keeping the previous revocation list (1 serials)" in caplog.text
    with pytest.raises(SecurityError, match="is not signed by the fleet CA"):
        RevocationList(crl, str(ca))
    good = tmp_path / "a" / "late.crl"
    with caplog.at_level(logging.WARNING, "fleet.security.gateway"):
        late = RevocationList(good, str(ca))
    assert "revocation is not enforced until it appears" in caplog.text
    assert late.poll() == frozenset()
    good.write_bytes(valid)
    assert late.poll() == frozenset({serial})


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_router_refuses_a_crl_of_another_ca_in_one_line(tmp_path: Path) -> None:
    certs = make_certs(tmp_path / "certs")
    init_ca(tmp_path / "other")
    shutil.copy(tmp_path / "other" / "ca.crl", certs / "ca.crl")
    (tmp_path / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = write_config(tmp_path / "fleet.toml", "g", endpoint, 9200, scenario="two.toml")
    out = subprocess.run(
        fleet_cmd("router", "--config", str(config), "--zenoh-listen", endpoint),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert out.returncode == 2, out.stderr
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith(f"fleet router: the CRL {certs / 'ca.crl'} is not signed by the fleet")


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_router_without_a_crl_warns_enforces_it_once_it_appears_and_stops_clean(
    tmp_path: Path,
) -> None:
    """No CRL at start: one warning, sessions as usual; a CRL revoking robot-2 appears: robot-2
    is refused. SIGINT stops the router and its gateway, and the private folder of the inner
    hop is gone."""
    certs = make_certs(tmp_path / "certs")
    crl = certs / "ca.crl"
    crl.rename(tmp_path / "ca.crl.aside")
    (tmp_path / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = write_config(tmp_path / "fleet.toml", "g", endpoint, 9200, scenario="two.toml")
    private_tmp = tmp_path / "tmp"
    private_tmp.mkdir()
    procs = Procs(tmp_path)
    try:
        router = procs.start(
            "router",
            fleet_cmd("router", "--config", str(config), "--zenoh-listen", endpoint),
            env={"TMPDIR": str(private_tmp)},
        )
        assert wait_for(lambda: "listening on" in procs.log("router"), 20.0), procs.logs()
        assert "revocation is not enforced until it appears" in procs.log("router")
        (hop,) = private_tmp.iterdir()
        assert hop.name.startswith("fleet-gateway-")
        assert (hop.stat().st_mode & 0o777) == 0o700
        robot = tls_of(certs, "robot-2")
        open_session(client(endpoint, robot), wait_s=3.0, retry=False).close()
        (tmp_path / "ca.crl.aside").rename(crl)
        kept = {p: p.read_bytes() for p in (certs / "robot-2.crt", certs / "robot-2.key")}
        revoke(certs, "robot-2")
        for path, data in kept.items():
            path.write_bytes(data)  # the revoked pair, back under its name
        assert wait_for(lambda: ": 1 revoked serials" in procs.log("router"), 10.0), procs.logs()
        with pytest.raises(BusError):
            open_session(client(endpoint, robot), wait_s=2.0, retry=False)
        router.send_signal(signal.SIGINT)
        assert router.wait(10.0) == 130, procs.logs()
        assert list(private_tmp.iterdir()) == []
        assert "Traceback" not in procs.log("router"), procs.logs()
    finally:
        procs.stop_all()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_a_mesh_of_secured_routers_routes_through_their_gateways(tmp_path: Path) -> None:
    """Router B connects to router A (``--no-acl``, the mesh's rule): B's outgoing connection is
    Zenoh's own, presenting the fleet's router certificate to A's gateway; a robot's pose put at
    B reaches an operator at A."""
    certs = make_certs(tmp_path / "certs")
    (tmp_path / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    a, b = (f"tls/127.0.0.1:{free_port()}" for _ in range(2))
    config = write_config(tmp_path / "fleet.toml", "mesh", a, 9200, scenario="two.toml")
    procs = Procs(tmp_path)
    router = ("router", "--config", str(config), "--no-acl", "--zenoh-listen")
    try:
        procs.start("a", fleet_cmd(*router, a))
        procs.start("b", fleet_cmd(*router, b, "--zenoh-connect", a))
        assert wait_for(lambda: all("listening on" in procs.log(n) for n in ("a", "b")), 20.0), (
            procs.logs()
        )
        with (
            open_session(client(a, tls_of(certs, "operator")), wait_s=3.0, retry=False) as op,
            open_session(client(b, tls_of(certs, "robot-1")), wait_s=3.0, retry=False) as robot,
        ):
            heard: list[object] = []
            sub = op.declare_subscriber(keys.pose("mesh", 1), heard.append)
            assert wait_for(lambda: robot.put(keys.pose("mesh", 1), b"p") or heard, 10.0)
            sub.undeclare()
    finally:
        procs.stop_all()


def test_an_older_crl_never_replaces_the_list_in_force(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # The empty CRL `fleet keys init` wrote, put back: it would un-revoke robot-1.
    ca = init_ca(tmp_path)
    serial = _peer(issue(tmp_path, "robot", "robot-1").cert).serial
    crl = tmp_path / "ca.crl"
    empty = crl.read_bytes()
    revoke(tmp_path, "robot-1")
    watch = RevocationList(crl, str(ca))
    assert watch.serials == frozenset({serial})
    with caplog.at_level(logging.ERROR, "fleet.security.gateway"):
        crl.write_bytes(empty)
        assert watch.poll() == frozenset()
    assert watch.serials == frozenset({serial})
    assert "older than the list in force" in caplog.text


def test_a_client_certificate_cannot_overwrite_the_inner_hops_own_files(tmp_path: Path) -> None:
    from fleet.security.gateway import InnerHop

    hop = InnerHop()
    try:
        router = Path(hop.router_tls(tls_of(make_certs(tmp_path), "router"), mesh=False).cert)
        before = router.read_bytes()
        cert = tmp_path / "router.crt"  # a client (a mesh's router) named like the hop's files
        peer = Peer.from_der(
            x509.load_pem_x509_certificate(cert.read_bytes()).public_bytes(
                serialization.Encoding.DER
            )
        )
        hop.client_context(peer)
        assert router.read_bytes() == before
    finally:
        hop.close()


def test_a_failed_handshake_is_refused_and_logged(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import socket

    from fleet.security.gateway import Gateway

    certs = make_certs(tmp_path / "certs")
    port = free_port()
    gateway = Gateway((f"tls/127.0.0.1:{port}",), tls_of(certs, "router"), certs / "ca.crl")
    with caplog.at_level(logging.WARNING, "fleet.security.gateway"), gateway:
        for _ in range(3):  # plain bytes where a TLS ClientHello belongs
            with socket.create_connection(("127.0.0.1", port), timeout=5.0) as sock:
                sock.sendall(b"GET / HTTP/1.0\r\n\r\n")
                sock.settimeout(5.0)
                assert sock.recv(100) == b""  # closed by the gateway
        assert wait_for(lambda: "TLS handshake failed" in caplog.text, 5.0)
    assert "refused a client (127.0.0.1): TLS handshake failed" in caplog.text
