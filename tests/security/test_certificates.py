"""``fleet keys``: the fleet CA and per-process certificates (cryptography, no openssl)."""

from __future__ import annotations

import stat
import subprocess

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from fleet.schemas.security import name_fault, role_of_name
from fleet.security import SecurityError, common_name_of, init_ca, issue, verify_issued
from fleet.security.authority import check_name, load_crl, revoke
from testkit import fleet_argv


def _cert(path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_init_and_issue_make_a_chain_with_names_and_private_keys(tmp_path):
    ca = init_ca(tmp_path, fleet="lab")
    done = issue(tmp_path, "router", "router", hosts=("198.18.0.1", "router.lab"))
    robot = issue(tmp_path, "robot", "robot-3")
    assert common_name_of(robot.cert) == "robot-3"
    verify_issued(ca, done.cert)
    verify_issued(ca, robot.cert)
    assert _cert(ca).extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    leaf = _cert(done.cert)
    assert not leaf.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    eku = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert ExtendedKeyUsageOID.CLIENT_AUTH in eku
    assert ExtendedKeyUsageOID.SERVER_AUTH in eku
    san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "router.lab" in san.get_values_for_type(x509.DNSName)
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} >= {"198.18.0.1", "127.0.0.1"}
    assert (
        leaf.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)[0].value == "router"
    )
    for key in (tmp_path / "ca.key", robot.key):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600


def test_another_ca_does_not_verify(tmp_path):
    init_ca(tmp_path / "a")
    init_ca(tmp_path / "b")
    other = issue(tmp_path / "b", "master", "master")
    with pytest.raises(SecurityError, match="not issued by"):
        verify_issued(tmp_path / "a" / "ca.crt", other.cert)


def test_nothing_is_overwritten_and_names_are_checked(tmp_path):
    init_ca(tmp_path)
    with pytest.raises(SecurityError, match="already holds a CA"):
        init_ca(tmp_path)
    issue(tmp_path, "operator", "alice")
    with pytest.raises(SecurityError, match="exists"):
        issue(tmp_path, "operator", "alice")
    with pytest.raises(SecurityError, match="robot-<id>"):
        check_name("robot", "robot1")
    with pytest.raises(SecurityError, match="unknown role"):
        check_name("admin", "x")
    with pytest.raises(SecurityError, match="no CA"):
        issue(tmp_path / "empty", "master", "master")


FITS = {
    "robot": ["robot-1", "robot-42"],
    "master": ["master", "master-b"],
    "router": ["router", "router-lab2"],
    "sim": ["sim", "sim-2"],
    "operator": ["operator", "alice", "robot1", "127.0.0.1"],
}


@pytest.mark.parametrize("role", sorted(FITS))
def test_every_role_takes_its_names_and_no_other_roles(role):
    """One name rule: each role's names fit it alone; reserved names fit no operator."""
    for name in FITS[role]:
        assert check_name(role, name) == name
        assert role_of_name(name) == role
    for other, names in FITS.items():
        for name in names if other != role else ():
            with pytest.raises(SecurityError, match=f"^a certificate of role {role} is named "):
                check_name(role, name)
    for name in ("robot-0", "robot-x", "masterx", "Master", "router-", "simon", "SIM-1", "ca"):
        assert role_of_name(name) is None
        assert name_fault(role, name) is not None


def test_only_a_router_certificate_serves(tmp_path):
    """A router's: server and client auth, with SANs; any other: client auth only, no SAN, and
    no --hosts."""
    init_ca(tmp_path)
    router = _cert(issue(tmp_path, "router", "router-2", hosts=("10.0.0.5",)).cert)
    eku = router.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert set(eku) == {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH}
    assert router.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    for role, name in (
        ("master", "master"),
        ("robot", "robot-1"),
        ("operator", "o"),
        ("sim", "sim"),
    ):
        leaf = _cert(issue(tmp_path, role, name).cert)
        eku = leaf.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH]
        with pytest.raises(x509.ExtensionNotFound):
            leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName)
    with pytest.raises(SecurityError, match=r"^--hosts is for router certificates only"):
        issue(tmp_path, "operator", "eve", hosts=("127.0.0.1",))


@pytest.mark.parametrize("verify_name", [True, False])
def test_an_operator_certificate_serving_as_router_is_refused(tmp_path, verify_name):
    """A Zenoh router started with the operator's certificate: a robot's client (rustls) refuses
    it, with name checking on or off; the router's own certificate is accepted the same way."""
    from securekit import client, make_certs, tls_of

    from fleet.bus import BusError, free_port, open_router, open_session, router_settings

    certs = make_certs(tmp_path)
    robot = tls_of(certs, "robot-1").model_copy(update={"verify_name": verify_name})
    for server, accepted in (("operator", False), ("router", True)):
        endpoint = f"tls/127.0.0.1:{free_port()}"
        with open_router(router_settings((endpoint,), tls_of(certs, server))):
            try:
                open_session(client(endpoint, robot), wait_s=2.0, retry=False).close()
                opened = True
            except BusError:
                opened = False
        assert opened == accepted, (server, verify_name)


def test_cli_init_and_issue(tmp_path):
    fleet = fleet_argv("keys")
    out = subprocess.run(
        [*fleet, "init", str(tmp_path), "--log-level", "warning"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    out = subprocess.run(
        [*fleet, "issue", str(tmp_path), "robot", "robot-1"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert common_name_of(tmp_path / "robot-1.crt") == "robot-1"
    bad = subprocess.run(
        [*fleet, "issue", str(tmp_path), "robot", "alice"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2
    assert "robot-<id>" in bad.stderr
    for role, name in (("sim", "master"), ("operator", "router"), ("master", "robot-3")):
        bad = subprocess.run(
            [*fleet, "issue", str(tmp_path), role, name], capture_output=True, text=True, timeout=30
        )
        assert bad.returncode == 2, bad.stderr
        (line,) = bad.stderr.strip().splitlines()
        assert line.startswith(f"fleet keys: a certificate of role {role} is named "), line
        assert line.endswith(f", not {name!r}"), line
        assert not (tmp_path / f"{name}.crt").exists()


def test_cli_issue_hosts_go_into_the_subject_alt_name(tmp_path):
    """``--hosts`` takes one comma list (names and addresses alike); each is in the SAN."""
    fleet = fleet_argv("keys")
    init_ca(tmp_path)
    out = subprocess.run(
        [*fleet, "issue", str(tmp_path), "router", "router", "--hosts", "10.0.0.5,robot1.lab"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    san = (
        _cert(tmp_path / "router.crt")
        .extensions.get_extension_for_class(x509.SubjectAlternativeName)
        .value
    )
    assert "robot1.lab" in san.get_values_for_type(x509.DNSName)
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} >= {"10.0.0.5", "127.0.0.1"}
    for old in (["--host", "10.0.0.6"], ["--hosts", "a,,b"]):
        bad = subprocess.run(
            [*fleet, "issue", str(tmp_path), "router", "router-2", *old],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert bad.returncode == 2, bad.stderr
        assert not (tmp_path / "router-2.crt").exists()


def test_revoke_lists_the_serial_and_moves_the_pair_aside(tmp_path):
    """``fleet keys init`` writes an empty CRL; ``revoke`` adds the serial (CRL number + 1, still
    signed by the CA), moves NAME.crt/.key aside, so NAME can be issued again; an unknown name,
    or one revoked already, is one line and exit 2."""
    ca = init_ca(tmp_path)
    ca_cert = _cert(ca)
    empty = load_crl(tmp_path / "ca.crl", ca_cert)
    assert len(empty) == 0
    serial = _cert(issue(tmp_path, "robot", "robot-2").cert).serial_number
    fleet = fleet_argv("keys")
    out = subprocess.run(
        [*fleet, "revoke", str(tmp_path), "robot-2"], capture_output=True, text=True, timeout=30
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"revoked robot-2 (serial {serial:x}): "), out.stdout
    crl = load_crl(tmp_path / "ca.crl", ca_cert)
    assert crl.get_revoked_certificate_by_serial_number(serial) is not None
    number = crl.extensions.get_extension_for_class(x509.CRLNumber).value.crl_number
    assert number == 2
    assert not (tmp_path / "robot-2.crt").exists()
    assert (tmp_path / f"robot-2.crt.revoked-{serial:x}").exists()
    assert (tmp_path / f"robot-2.key.revoked-{serial:x}").exists()
    again = issue(tmp_path, "robot", "robot-2")
    assert _cert(again.cert).serial_number != serial
    for name, why in (("robot-9", "no certificate 'robot-9'"), ("ghost", "no certificate")):
        bad = subprocess.run(
            [*fleet, "revoke", str(tmp_path), name], capture_output=True, text=True, timeout=30
        )
        assert bad.returncode == 2, bad.stderr
        (line,) = bad.stderr.strip().splitlines()
        assert why in line, line
    revoke(tmp_path, "robot-2")
    with pytest.raises(SecurityError, match=r"^robot-2 is revoked already"):
        revoke(tmp_path, "robot-2")
    (tmp_path / "other").mkdir()
    init_ca(tmp_path / "other")
    with pytest.raises(SecurityError, match="is not signed by the fleet CA"):
        load_crl(tmp_path / "other" / "ca.crl", ca_cert)
