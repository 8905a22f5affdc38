"""The router's access control generated from a fleet config (``fleet acl``)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh

from fleet.schemas.config import load_fleet_config
from fleet.security import SecurityError, access_control, acl_json5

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
        [sys.executable, "-m", "fleet.cli", "acl", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == text


def test_no_security_section_no_acl(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text('fleet = "x"\nscenario = "case1"\n[[robots]]\nid = 1\nlink = "tcp:h:1"\n')
    with pytest.raises(SecurityError, match=r"no \[security\]"):
        access_control(load_fleet_config(path))
