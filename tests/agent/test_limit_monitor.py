"""LimitMonitor (pure, injected clock) and the limits a CONFIG reply allows (config_limits)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from fleet.agent.limit_monitor import LimitMonitor
from fleet.agent.link import config_limits
from fleet.control.governor import covered_speed_m_s
from fleet.control.models import P3AT, P3DX, RobotLimits
from fleet.control.safety_filter import FootprintFilter
from fleet.sim_robot.server import sim_config

_SIP_NS = 100_000_000


def _drive(
    monitor: LimitMonitor,
    cmd: tuple[float, float],
    speed,
    seconds: float,
    start_ns: int = 0,
    contact: bool = False,
):
    """Feed one SIP per 100 ms: ``speed(t_s)`` -> (v, omega). Returns (changes, end ns)."""
    changes = []
    t_ns = start_ns
    for _ in range(round(seconds * 10)):
        t_ns += _SIP_NS
        changes += monitor.observe(t_ns, cmd, speed((t_ns - start_ns) / 1e9), contact)
    return changes, t_ns


def _ramp(top_v: float, top_w: float, accel: float = 0.5, alpha: float = 5.0):
    """A robot accelerating from rest to its true limits."""
    return lambda t: (min(top_v, accel * t), min(top_w, alpha * t))


def test_a_sustained_shortfall_lowers_each_axis_to_what_the_robot_does():
    monitor = LimitMonitor(1, P3DX.limits)
    changes, _ = _drive(monitor, (1.2, 5.0), _ramp(1.0, 1.7), 4.0)
    assert {c.axis for c in changes} == {"v", "omega"}
    lim = monitor.limits
    assert lim.max_v_m_s == pytest.approx(0.97, abs=1e-6)
    assert lim.max_omega_rad_s == pytest.approx(1.7 * 0.97, abs=1e-6)
    assert monitor.source == "measured"
    assert monitor.shortfalls == 2


def test_lowered_once_acceleration_is_done_plus_one_second():
    monitor = LimitMonitor(1, P3DX.limits)
    # 0.5 m/s^2 to 1.0 m/s takes 2 s; the speed is flat enough half a second later, and the
    # shortfall is one within 1 s of that.
    changes, _ = _drive(monitor, (1.2, 0.0), _ramp(1.0, 0.0), 2.5)
    assert changes == []
    changes, _ = _drive(monitor, (1.2, 0.0), lambda t: (1.0, 0.0), 0.6, start_ns=2_500_000_000)
    assert [c.axis for c in changes] == ["v"]


def test_white_noise_on_the_reported_speed_does_not_hide_a_saturation():
    noise = [0.06, -0.05, 0.02, -0.07, 0.04, 0.0, -0.03, 0.05, -0.01, 0.03]
    monitor = LimitMonitor(1, P3DX.limits)
    changes, _ = _drive(monitor, (1.2, 0.0), lambda t: (1.0 + noise[round(t * 10) % 10], 0.0), 2)
    assert [c.axis for c in changes] == ["v"]
    assert monitor.limits.max_v_m_s == pytest.approx(0.97, abs=0.03)


def test_no_shortfall_while_accelerating_or_following_the_command():
    monitor = LimitMonitor(1, P3DX.limits)
    # Slow acceleration: 0.2 m/s^2, never flat for a second while short of 1.2 m/s.
    changes, t = _drive(monitor, (1.2, 0.0), _ramp(1.2, 0.0, accel=0.2), 5.5)
    assert changes == []
    # Within 90 % of the command: fine.
    changes, _ = _drive(monitor, (1.0, 1.0), lambda _t: (0.95, 0.92), 5.0, start_ns=t)
    assert changes == []
    assert monitor.limits == P3DX.limits
    assert monitor.source == "model"


def test_a_blocked_robot_or_one_in_contact_never_lowers_a_limit():
    monitor = LimitMonitor(1, P3DX.limits)
    changes, t = _drive(monitor, (1.0, 0.0), lambda _t: (0.0, 0.0), 3.0)
    changes2, t = _drive(monitor, (1.0, 0.0), lambda _t: (0.05, 0.0), 3.0, start_ns=t)
    changes3, _ = _drive(monitor, (1.0, 0.0), lambda _t: (0.5, 0.0), 3.0, start_ns=t, contact=True)
    assert changes == changes2 == changes3 == []
    assert monitor.limits == P3DX.limits


def test_an_interrupted_shortfall_starts_over():
    monitor = LimitMonitor(1, P3DX.limits)
    changes = []
    t = 0
    for _ in range(5):
        c, t = _drive(monitor, (1.2, 0.0), lambda _t: (1.0, 0.0), 0.8, start_ns=t)
        changes += c
        c, t = _drive(monitor, (0.0, 0.0), lambda _t: (1.0, 0.0), 0.1, start_ns=t)
        changes += c
    assert changes == []


def test_never_raised_and_reset_on_a_new_connection():
    start = RobotLimits(1.0, 2.0)
    monitor = LimitMonitor(1, start, "config")
    # Commanded beyond the limits (a clamp upstream would not send this, but a robot at
    # 0.98 of 1.3 is above the limit: nothing to lower).
    changes, t = _drive(monitor, (1.3, 0.0), lambda _t: (0.99, 0.0), 3.0)
    assert changes == []
    changes, t = _drive(monitor, (1.0, 0.0), lambda _t: (0.6, 0.0), 2.0, start_ns=t)
    assert monitor.limits.max_v_m_s == pytest.approx(0.6 * 0.97)
    assert monitor.limits.max_omega_rad_s == 2.0
    # A slower shortfall lowers again; a faster one never raises.
    changes, t = _drive(monitor, (0.58, 0.0), lambda _t: (0.4, 0.0), 2.0, start_ns=t)
    assert monitor.limits.max_v_m_s == pytest.approx(0.4 * 0.97)
    assert monitor.shortfalls == 2
    monitor.reset(start, "config")
    assert (monitor.limits, monitor.source, monitor.shortfalls) == (start, "config", 2)


def test_reverse_and_clockwise_commands_count_by_magnitude():
    monitor = LimitMonitor(2, P3AT.limits)
    changes, _ = _drive(monitor, (-0.7, -2.4), lambda _t: (-0.6, -0.75), 2.0)
    assert monitor.limits.max_v_m_s == pytest.approx(0.6 * 0.97)
    assert monitor.limits.max_omega_rad_s == pytest.approx(0.75 * 0.97)
    assert all(c.new_limit < c.old_limit for c in changes)


# --------------------------------------------------------------------------- CONFIG


def test_config_current_maxima_and_ceilings_both_lower_the_limits():
    config = sim_config(P3DX, rear_sonar=True)
    config = dataclasses.replace(config, trans_vel_max_mm_s=900, rot_vel_max_deg_s=200)
    limits, source, doubtful = config_limits(P3DX, config)
    assert limits.max_v_m_s == pytest.approx(0.9)
    assert limits.max_omega_rad_s == pytest.approx(math.radians(200))
    assert (source, doubtful) == ("config", [])


def test_a_robot_braking_slower_than_its_model_is_driven_no_faster_than_its_stop_fits():
    # TransAccTop 300 mm/s²: the decel is capped there, so the top speed is what the footprint
    # filter's 1.2 s roll-out covers of a stop at 0.3 m/s² (2 a (H - t) = 0.468 m/s).
    config = dataclasses.replace(sim_config(P3DX, rear_sonar=True), trans_accel_top_mm_s2=300)
    limits, source, _ = config_limits(P3DX, config)
    expected = covered_speed_m_s(0.3, FootprintFilter.horizon_s)
    assert limits.max_v_m_s == pytest.approx(expected)
    assert expected < 0.5
    assert source == "config"
    # The model's own deceleration or more: the speed limit is the model's.
    assert config_limits(P3DX, sim_config(P3DX, rear_sonar=True))[0] == P3DX.limits


def test_config_placeholders_and_values_above_the_model_are_unknown():
    config = dataclasses.replace(
        sim_config(P3DX, rear_sonar=True),
        trans_vel_top_mm_s=9999,
        rot_vel_top_deg_s=9999,
        trans_vel_max_mm_s=9999,
        rot_vel_max_deg_s=9999,
    )
    limits, source, doubtful = config_limits(P3DX, config)
    assert limits == P3DX.limits
    assert source == "model"
    assert [name for name, _v in doubtful] == [
        "TransVelTop",
        "TransVelMax",
        "RotVelTop",
        "RotVelMax",
    ]
    # One plausible field is enough to say the CONFIG was used.
    limits, source, doubtful = config_limits(
        P3DX, dataclasses.replace(config, trans_vel_max_mm_s=1100)
    )
    assert limits.max_v_m_s == pytest.approx(1.1)
    assert source == "config"
    assert len(doubtful) == 3
