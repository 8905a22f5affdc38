"""Pure parts of the tools and options: echo lines, Zenoh overrides, config, controller specs."""

import json
from pathlib import Path

import pytest

from fleet.agent.errors import AgentError
from fleet.agent.local import load_controller_factory
from fleet.agent.process import options_from_config
from fleet.agent.tools import RobotRow, echo_line, fleet_name, format_status, resolve_zenoh
from fleet.schemas.config import ZenohSettings, load_fleet_config
from fleet.schemas.messages import Pose, RobotPhase, RobotStatus, encode

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "fleet.example.toml"


def test_example_fleet_config_loads():
    cfg = load_fleet_config(EXAMPLE)
    assert [r.id for r in cfg.robots] == [1, 2, 3]
    assert cfg.link_for(1) == "serial:/dev/ttyUSB0"
    assert cfg.link_for(3).startswith("tcp:")
    assert cfg.zenoh.connect
    assert not cfg.zenoh.multicast_scouting
    opts = options_from_config(cfg, 3, allow_teleop=True)
    assert opts.safety.allow_teleop
    assert opts.mode == cfg.mode


def test_options_errors_name_the_problem():
    cfg = load_fleet_config(EXAMPLE)
    with pytest.raises(AgentError, match="robot 9 is not in fleet"):
        options_from_config(cfg, 9)
    with pytest.raises(AgentError, match="bad link"):
        options_from_config(cfg, 1, link="usb:/dev/x")
    assert options_from_config(cfg, 9, link="tcp:127.0.0.1:8101", fleet="other").fleet == "other"


def test_resolve_zenoh_overrides():
    base = ZenohSettings(connect=("tcp/10.0.0.1:7447",), multicast_scouting=False)
    assert resolve_zenoh(base) == base
    out = resolve_zenoh(base, connect=("tcp/127.0.0.1:1",), mode="client", multicast=True)
    assert out.connect == ("tcp/127.0.0.1:1",)
    assert out.mode == "client"
    assert out.multicast_scouting
    assert resolve_zenoh(None) == ZenohSettings()
    assert not ZenohSettings().multicast_scouting
    assert ZenohSettings().mode == "peer"


def test_fleet_name_precedence():
    cfg = load_fleet_config(EXAMPLE)
    assert fleet_name("x", cfg) == "x"
    assert fleet_name(None, cfg) == cfg.fleet
    assert fleet_name(None, None) == "default"


def test_echo_line_decodes_or_reports_error():
    pose = Pose(
        robot_id=2, seq=5, stamp_ns=9, x_m=1.0, y_m=2.0, theta_rad=0.5, v_m_s=0.1, omega_rad_s=0.0
    )
    line = json.loads(echo_line("fleet/f/robot/2/pose", encode(pose)))
    assert line["key"] == "fleet/f/robot/2/pose"
    assert line["schema"] == "fleet.Pose"
    assert line["seq"] == 5
    bad = json.loads(echo_line("k", b"\x00\x01"))
    assert bad["key"] == "k"
    assert "error" in bad


def test_format_status():
    s = RobotStatus(
        robot_id=1,
        stamp_ns=1,
        model="p3dx",
        mode="centralized",
        phase=RobotPhase.DRIVING,
        link_up=True,
        motors_enabled=True,
        estopped=False,
        latency_p50_ms=1.25,
        dropped_invalid=3,
    )
    line = format_status(RobotRow(1, s))
    assert "p3dx" in line
    assert "p50 1.25 ms" in line
    assert "3 invalid" in line
    assert "no status" in format_status(RobotRow(4, None))


def test_load_controller_factory():
    assert callable(load_controller_factory("fleet.agent.tools:echo_line"))
    with pytest.raises(AgentError, match="MODULE:CALLABLE"):
        load_controller_factory("nocolon")
    with pytest.raises(AgentError, match="cannot import"):
        load_controller_factory("no_such_module_xyz:make")
    with pytest.raises(AgentError, match="no callable"):
        load_controller_factory("fleet.agent.tools:NOPE")
