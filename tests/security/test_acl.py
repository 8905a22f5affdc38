"""The router's access control generated from a fleet config (``fleet acl``)."""

from __future__ import annotations

import json
import subprocess

import pytest
import zenoh
from securekit import make_certs, write_config

from fleet.cli import build_parser
from fleet.schemas.config import load_fleet_config
from fleet.security import SecurityError, access_control, acl_json5, cli
from testkit import fleet_argv

CONFIG = """
fleet = "lab"
scenario = "case3"
mode = "{mode}"
[failover]
enabled = {failover}
[security]
operators = ["alice", "bob"]
[[robots]]
id = 1
link = "tcp:127.0.0.1:8101"
[[robots]]
id = 2
link = "tcp:127.0.0.1:8102"
[[robots]]
id = 3
link = "tcp:127.0.0.1:8103"
"""


def _config(tmp_path, mode="centralized", failover="false"):
    path = tmp_path / "fleet.toml"
    path.write_text(CONFIG.format(mode=mode, failover=failover), encoding="utf-8")
    return path, load_fleet_config(path)


def _allowed(acl: dict, subject: str, message: str, flow: str) -> list[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    (policy,) = [p for p in acl["policies"] if p["subjects"] == [subject]]
    out = []
    for rid in policy["rules"]:
        r = rules[rid]
        if message in r["messages"] and flow in r["flows"] and r["permission"] == "allow":
            out += r["key_exprs"]
    return out


def test_default_deny_and_who_publishes_what(tmp_path):
    _path, cfg = _config(tmp_path)
    acl = access_control(cfg)
    assert acl["enabled"]
    assert acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["robot-2"] == ["robot-2"]
    assert subjects["operators"] == ["alice", "bob"]
    assert subjects["master"] == ["master"]
    robot2 = _allowed(acl, "robot-2", "put", "ingress")
    assert "fleet/lab/robot/2/pose" in robot2
    assert "fleet/lab/consensus/2" in robot2
    assert "fleet/lab/estop" in robot2
    # Not another robot's keys, no cmd_vel, no goal (centralized, no failover), no release.
    assert not [k for k in robot2 if "/robot/1/" in k or "/robot/3/" in k or "*" in k]
    assert not [k for k in robot2 if k.endswith(("cmd_vel", "goal", "teleop", "release"))]
    assert _allowed(acl, "robot-2", "liveliness_token", "ingress") == ["fleet/lab/alive/robot/2"]
    subs = _allowed(acl, "robot-2", "declare_subscriber", "ingress")
    assert "fleet/lab/robot/2/cmd_vel" in subs
    assert "fleet/lab/robot/1/cmd_vel" not in subs
    assert "fleet/lab/robot/*/pose" in subs
    assert "fleet/lab/estop" in subs
    assert "fleet/lab/consensus/1" in subs  # a cycle of three: both others are neighbours
    master = _allowed(acl, "master", "put", "ingress")
    assert "fleet/lab/robot/*/cmd_vel" in master
    assert "fleet/lab/estop/release" not in master
    ops = _allowed(acl, "operators", "put", "ingress")
    assert "fleet/lab/estop/release" in ops
    assert "fleet/lab/robot/*/teleop" in ops
    assert "fleet/lab/robot/*/cmd_vel" not in ops
    assert _allowed(acl, "sims", "put", "ingress") == ["fleet/lab/sim/truth", "fleet/lab/estop"]


def test_agents_publish_their_own_goal_only_when_they_compute_goals(tmp_path):
    _p, cfg = _config(tmp_path, mode="decentralized")
    assert "fleet/lab/robot/2/goal" in _allowed(access_control(cfg), "robot-2", "put", "ingress")
    _p, cfg = _config(tmp_path, failover="true")
    assert "fleet/lab/robot/2/goal" in _allowed(access_control(cfg), "robot-2", "put", "ingress")


def test_json5_is_what_zenoh_takes_and_the_cli_prints_it(tmp_path):
    path, cfg = _config(tmp_path)
    text = acl_json5(cfg)
    conf = zenoh.Config.from_json5(text)
    assert json.loads(conf.get_json("access_control/default_permission")) == "deny"
    out = subprocess.run(
        fleet_argv("acl", "--config", str(path)),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == text


def test_cli_fleet_overrides_the_key_prefixes(tmp_path):
    path, _cfg = _config(tmp_path)
    acl = fleet_argv("acl", "--config", str(path), "--log-level", "debug")
    out = subprocess.run([*acl, "--fleet", "other"], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert "fleet/other/robot/1/pose" in out.stdout
    assert "fleet/lab/" not in out.stdout
    bad = subprocess.run([*acl, "--fleet", "a/*"], capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2, bad.stderr
    assert bad.stderr.startswith("fleet acl: --fleet 'a/*'"), bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1, bad.stderr


def test_secured_router_mesh_needs_no_acl(tmp_path):
    """The generated ACL grants other routers nothing, so a secured router with --zenoh-connect
    and access control is refused (one line, exit 2) rather than dropping all mesh traffic."""
    make_certs(tmp_path / "certs")
    config = write_config(
        tmp_path / "fleet.toml", "t", "tls/127.0.0.1:7447", 8101, scenario="case1"
    )
    router = fleet_argv("router", "--config", str(config))
    out = subprocess.run(
        [*router, "--zenoh-connect", "tcp/127.0.0.1:1", "--zenoh-listen", "tcp/127.0.0.1:0"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("fleet router: --zenoh-connect with [security] needs --no-acl")
    assert len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_no_security_section_no_acl(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text('fleet = "x"\nscenario = "case1"\n[[robots]]\nid = 1\nlink = "tcp:h:1"\n')
    with pytest.raises(SecurityError, match=r"no \[security\]"):
        access_control(load_fleet_config(path))


def test_router_applies_fleet_and_converts_endpoints_to_tls(tmp_path, monkeypatch):
    """``fleet router --fleet`` names the ACL's key prefixes; with [security] its tcp/ listen and
    connect endpoints are used as tls/ (what it would run is captured, no router is opened)."""
    make_certs(tmp_path / "certs")
    config = write_config(
        tmp_path / "fleet.toml", "t", "tls/127.0.0.1:7447", 8101, scenario="case1"
    )
    ran: list = []
    monkeypatch.setattr(cli, "run_router", lambda settings, acl, **_kw: ran.append((settings, acl)))
    base = ["router", "--config", str(config), "--zenoh-listen", "tcp/127.0.0.1:7999"]
    for extra in (["--fleet", "other"], ["--no-acl", "--zenoh-connect", "tcp/10.0.0.2:7447"]):
        args = build_parser("router").parse_args([*base, *extra])
        args.func(args)
    (settings, acl), (mesh, no_acl) = ran
    assert settings.listen == ("tls/127.0.0.1:7999",)
    assert (settings.mode, settings.connect, settings.multicast_scouting) == ("router", (), False)
    assert settings.tls is not None
    assert settings.tls.cert.endswith("router.crt")
    assert "fleet/other/robot/1/pose" in json.dumps(acl)
    assert "fleet/t/" not in json.dumps(acl)
    assert (mesh.connect, no_acl) == (("tls/10.0.0.2:7447",), None)
