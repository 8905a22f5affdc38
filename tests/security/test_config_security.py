"""``[security]`` in a fleet config: TLS files per process, TLS endpoints, clients only."""

from __future__ import annotations

import pytest

from fleet.schemas.config import load_fleet_config
from fleet.schemas.errors import SchemaError
from fleet.schemas.security import CERT_NAME_ENV, tls_endpoint

BASE = 'fleet = "x"\nscenario = "case1"\n[[robots]]\nid = 1\nlink = "tcp:h:1"\n'


def _write(tmp_path, text):
    path = tmp_path / "fleet.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _certs(tmp_path, *names):
    (tmp_path / "certs").mkdir()
    for n in ("ca", *names):
        (tmp_path / "certs" / f"{n}.crt").write_text("x")
        (tmp_path / "certs" / f"{n}.key").write_text("x")


def test_security_fills_tls_per_process_and_makes_endpoints_tls(tmp_path, monkeypatch):
    _certs(tmp_path, "robot-1", "alice")
    cfg = load_fleet_config(
        _write(tmp_path, BASE + '[zenoh]\nconnect = ["tcp/10.0.0.1:7447"]\n[security]\n')
    )
    z = cfg.zenoh_for("robot-1")
    assert z.mode == "client"
    assert z.connect == ("tls/10.0.0.1:7447",)
    assert z.tls.cert == str((tmp_path / "certs" / "robot-1.crt").resolve())
    assert z.tls.ca == str((tmp_path / "certs" / "ca.crt").resolve())
    assert not z.multicast_scouting
    monkeypatch.setenv(CERT_NAME_ENV, "alice")
    assert cfg.zenoh_for("operator").tls.key.endswith("alice.key")
    monkeypatch.delenv(CERT_NAME_ENV)
    with pytest.raises(SchemaError, match="operator"):
        cfg.zenoh_for("operator")  # no certs/operator.crt


def test_without_security_nothing_changes_and_peers_are_refused_with_it(tmp_path):
    cfg = load_fleet_config(_write(tmp_path, BASE))
    assert cfg.zenoh_for("master") is cfg.zenoh
    assert cfg.zenoh.connect == ("tcp/127.0.0.1:7447",)
    _certs(tmp_path, "master")
    cfg = load_fleet_config(_write(tmp_path, BASE + '[zenoh]\nmode = "peer"\n[security]\n'))
    with pytest.raises(SchemaError, match="client of the router"):
        cfg.zenoh_for("master")


def test_tls_endpoint():
    assert tls_endpoint("tcp/1.2.3.4:7447") == "tls/1.2.3.4:7447"
    assert tls_endpoint("tls/h:1") == "tls/h:1"
    with pytest.raises(SchemaError, match="tls/HOST:PORT"):
        tls_endpoint("udp/h:1")


def test_security_name_lists_follow_the_role_rule_and_crl_resolves(tmp_path):
    """``master``, ``operators`` and ``sims`` are held to the rule of ``fleet keys issue``
    (fleet.schemas.security.name_fault); ``crl`` is relative to the config like the others."""
    ok = load_fleet_config(
        _write(
            tmp_path,
            BASE + '[security]\nmaster = ["master", "master-b"]\noperators = ["alice"]\n'
            'sims = ["sim-2"]\ncrl = "keys/revoked.crl"\n',
        )
    )
    assert ok.security.crl_path(tmp_path) == tmp_path / "keys" / "revoked.crl"
    assert load_fleet_config(_write(tmp_path, BASE + "[security]\n")).security.crl_path(
        tmp_path
    ) == (tmp_path / "certs" / "ca.crl")
    for field, value, role in (
        ("master", "sim", "master"),
        ("operators", "router", "operator"),
        ("operators", "robot-2", "operator"),
        ("sims", "simulator", "sim"),
    ):
        with pytest.raises(SchemaError) as info:
            load_fleet_config(_write(tmp_path, BASE + f'[security]\n{field} = ["{value}"]\n'))
        text = str(info.value)
        assert f"fleet.toml: security.{field}: a certificate of role {role} is named " in text
        assert text.endswith(f"not '{value}'"), text
