"""SafetyGate rules without Zenoh or a robot: clamp, staleness, sources, timeout, e-stop."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.agent.safety import Rejection, SafetyGate, allowed_sources
from fleet.control.models import P3AT, P3DX
from fleet.schemas.config import SafetyConfig
from fleet.schemas.messages import VelocityCommand, encode

S = 1_000_000_000
T0 = 100 * S  # an arbitrary "now" on the agent's monotonic clock


def cmd(v=0.3, w=0.1, *, stamp=T0, source="master", robot_id=1) -> VelocityCommand:
    return VelocityCommand(
        robot_id=robot_id,
        v_m_s=v,
        omega_rad_s=w,
        answers_seq=1,
        answers_stamp_ns=stamp,
        source=source,
    )


def gate(mode="centralized", *, teleop=False, model=P3DX, timeout_s=0.5) -> SafetyGate:
    return SafetyGate(
        1, model, mode, SafetyConfig(command_timeout_s=timeout_s, allow_teleop=teleop)
    )


def test_accepts_fresh_master_command_and_outputs_it():
    g = gate()
    d = g.submit(cmd(stamp=T0), T0 + S // 100)
    assert d.accepted
    assert d.age_ns == S // 100
    assert g.output(T0 + S // 50) == (0.3, 0.1)
    assert g.counters().accepted == 1


def test_clamps_to_model_limits():
    g = gate(model=P3AT)
    d = g.submit(cmd(v=5.0, w=-10.0), T0)
    assert d.accepted
    assert d.v_m_s == pytest.approx(0.7)
    assert d.omega_rad_s == pytest.approx(-math.radians(140.0))
    assert g.output(T0) == (d.v_m_s, d.omega_rad_s)


@given(
    v=st.floats(allow_nan=False, allow_infinity=False, width=32),
    w=st.floats(allow_nan=False, allow_infinity=False, width=32),
)
def test_output_never_exceeds_limits(v, w):
    g = gate()
    g.submit(cmd(v=v, w=w), T0)
    out_v, out_w = g.output(T0)
    assert abs(out_v) <= P3DX.max_v_m_s
    assert abs(out_w) <= P3DX.max_omega_rad_s


def test_stale_command_rejected_and_counted():
    g = gate()
    d = g.submit(cmd(stamp=T0), T0 + S // 2 + 1)
    assert not d.accepted
    assert d.reason is Rejection.STALE
    assert g.output(T0 + S // 2 + 2) == (0.0, 0.0)
    c = g.counters()
    assert (c.accepted, c.rejected, c.rejected_by["stale"]) == (0, 1, 1)


def test_command_from_the_future_rejected():
    d = gate().submit(cmd(stamp=T0 + S), T0)
    assert d.reason is Rejection.FUTURE


def test_wrong_robot_rejected():
    assert gate().submit(cmd(robot_id=2), T0).reason is Rejection.WRONG_ROBOT


@pytest.mark.parametrize(
    ("mode", "teleop", "allowed"),
    [
        ("centralized", False, {"master"}),
        ("sequential", False, {"master"}),
        ("centralized", True, {"master", "teleop"}),
        ("decentralized", False, {"agent"}),
        ("decentralized", True, {"agent", "teleop"}),
    ],
)
def test_allowed_sources(mode, teleop, allowed):
    assert allowed_sources(mode, teleop) == allowed


def test_source_rules_centralized():
    g = gate("centralized")
    assert g.submit(cmd(source="teleop", stamp=0), T0).reason is Rejection.SOURCE
    assert g.submit(cmd(source="agent"), T0).reason is Rejection.SOURCE
    assert g.submit(cmd(source="agent"), T0, local=True).reason is Rejection.SOURCE
    assert g.counters().rejected_by["source"] == 3


def test_source_rules_decentralized():
    g = gate("decentralized")
    assert g.submit(cmd(source="master"), T0).reason is Rejection.SOURCE
    # "agent" from the wire could be anyone: only the in-process controller counts.
    assert g.submit(cmd(source="agent"), T0).reason is Rejection.SOURCE
    assert g.submit(cmd(source="agent"), T0, local=True).accepted
    assert g.submit(cmd(source="teleop", stamp=0), T0).reason is Rejection.SOURCE


def test_timeout_stops_master_command():
    g = gate()
    g.submit(cmd(stamp=T0), T0 + S // 10)
    assert g.output(T0 + S // 2 - 1) == (0.3, 0.1)
    assert g.commanding(T0 + S // 2 - 1)
    # Valid only while the sample it answers is fresh: stop at stamp + timeout.
    assert g.output(T0 + S // 2) == (0.0, 0.0)
    assert not g.commanding(T0 + S // 2)


def test_the_tick_loop_wakes_at_the_deadline_of_the_command_in_force():
    """Between 10 Hz ticks the loop wakes when the command expires: the robot stops when the
    silence reaches the timeout, not up to a tick later."""
    g = gate()
    tick = S // 10
    assert g.wake_ns(T0, T0 + tick) == T0 + tick  # no command
    g.submit(cmd(stamp=T0), T0 + S // 10)  # expires at T0 + 0.5 s
    assert g.wake_ns(T0 + 4 * tick, T0 + 5 * tick) == T0 + 5 * tick  # at the tick itself
    assert g.wake_ns(T0 + 4 * tick - 1, T0 + 5 * tick + 7) == T0 + S // 2
    assert g.output(g.wake_ns(T0 + 4 * tick - 1, T0 + 5 * tick + 7)) == (0.0, 0.0)
    # A deadline already past is this tick's to handle, never a wake in the past.
    assert g.wake_ns(T0 + S, T0 + S + tick) == T0 + S + tick


W0 = 1_700_000_000 * S  # an arbitrary wall-clock "now" (time.time_ns) of the agent


def teleop(v=0.3, *, sent=W0, valid_s=0.5) -> VelocityCommand:
    return VelocityCommand(
        robot_id=1,
        v_m_s=v,
        omega_rad_s=0.1,
        answers_seq=1,
        answers_stamp_ns=0,
        source="teleop",
        sender="drive@test:1",
        sent_ns=sent,
        valid_s=valid_s,
    )


def test_teleop_valid_from_its_stamp():
    g = gate(teleop=True)
    d = g.submit(teleop(sent=W0 - S // 10), T0, wall_ns=W0)
    assert d.accepted
    assert d.age_ns is None
    assert d.source == "teleop"
    # Valid until its stamp + validity: 0.4 s left on arrival.
    assert g.output(T0 + 4 * S // 10 - 1) == (0.3, 0.1)
    assert g.output(T0 + 4 * S // 10) == (0.0, 0.0)
    # A later teleop command extends the motion from its own stamp.
    g.submit(teleop(v=0.2, sent=W0 + S), T0 + S, wall_ns=W0 + S)
    assert g.output(T0 + S + S // 4) == (0.2, 0.1)
    assert g.teleop_counts == (2, 0)


def test_expired_and_unstamped_teleop_dropped():
    g = gate(teleop=True)
    # Queued for 4 s (a frozen agent, a stalled network): expired on arrival.
    assert g.submit(teleop(sent=W0 - 4 * S), T0, wall_ns=W0).reason is Rejection.EXPIRED
    # Validity beyond the agent's command timeout is capped at the timeout (0.5 s).
    assert g.submit(teleop(sent=W0 - 6 * S // 10, valid_s=5.0), T0, wall_ns=W0).reason is (
        Rejection.EXPIRED
    )
    # An old-style teleop command without a stamp says nothing about its age.
    assert g.submit(teleop(sent=0, valid_s=0.0), T0, wall_ns=W0).reason is Rejection.EXPIRED
    assert g.submit(teleop(sent=W0 + 5 * S), T0, wall_ns=W0).reason is Rejection.FUTURE
    assert g.output(T0) == (0.0, 0.0)
    assert g.teleop_counts == (0, 4)
    assert g.counters().rejected_by["expired"] == 3


def test_robot_limits_tighten_the_clamp():
    from fleet.control.models import RobotLimits

    g = gate()
    g.set_limits(RobotLimits(1.0, math.radians(100.0)))
    d = g.submit(cmd(v=5.0, w=4.55), T0)
    assert (d.v_m_s, d.omega_rad_s) == pytest.approx((1.0, math.radians(100.0)))
    g.set_limits(RobotLimits(9.0, 99.0))  # never above the model's
    assert g.limits == P3DX.limits


def test_contact_stops_and_rejects_until_cleared():
    g = gate()
    g.submit(cmd(stamp=T0), T0)
    assert g.output(T0 + 1) == (0.3, 0.1)
    assert g.set_contact(True)
    assert not g.set_contact(True)  # still the same contact
    assert g.output(T0 + 2) == (0.0, 0.0)
    assert g.submit(cmd(stamp=T0 + 3), T0 + 3).reason is Rejection.CONTACT
    assert not g.set_contact(False)
    assert g.output(T0 + 4) == (0.0, 0.0)  # the old command is gone
    assert g.submit(cmd(stamp=T0 + 5), T0 + 5).accepted


def test_estop_holds_until_release():
    g = gate()
    g.submit(cmd(stamp=T0), T0)
    assert g.set_estop(True)
    assert not g.set_estop(True)
    assert g.estopped
    assert g.output(T0 + 1) == (0.0, 0.0)
    assert g.submit(cmd(stamp=T0 + 2), T0 + 3).reason is Rejection.ESTOPPED
    assert g.set_estop(False)
    # Release does not resume the old command: only a new accepted one moves the robot.
    assert g.output(T0 + 4) == (0.0, 0.0)
    assert g.submit(cmd(v=0.1, stamp=T0 + 5), T0 + 6).accepted
    assert g.output(T0 + 7) == (0.1, 0.1)


def test_invalid_payloads_dropped_and_counted():
    g = gate()
    assert g.submit_payload(b"\x00garbage", T0, "k") is None
    assert g.submit_payload(b"\x81\xa1a\x01", T0, "k") is None
    assert g.output(T0) == (0.0, 0.0)
    assert g.counters().dropped_invalid == 2
    assert g.submit_payload(encode(cmd()), T0, "k").accepted


def test_non_finite_clamp_to_stop():
    # pydantic forbids inf/nan on the wire; the clamp still maps any that reach it to a stop.
    assert P3DX.clamp(math.inf, 0.0) == (0.0, 0.0)


def test_clear_command_and_last_age():
    g = gate()
    assert g.last_command_age_s(T0) == -1.0
    g.submit(cmd(stamp=T0), T0)
    assert g.last_command_age_s(T0 + S // 4) == pytest.approx(0.25)
    g.clear_command()
    assert g.output(T0 + 1) == (0.0, 0.0)


def test_set_model_drops_command_clamped_to_the_old_model():
    g = gate(model=P3DX)
    g.submit(cmd(v=1.0), T0)
    g.set_model(P3AT)
    assert g.output(T0 + 1) == (0.0, 0.0)
    assert g.submit(cmd(v=1.0), T0 + 2).v_m_s == pytest.approx(P3AT.max_v_m_s)


def test_failover_switch_drops_the_command_in_force_and_swaps_sources():
    g = gate(teleop=True)
    assert g.submit(cmd(), T0).accepted
    assert g.output(T0 + 1) == (0.3, 0.1)
    g.set_local(True)  # the master vanished: the agent's own controller drives
    assert g.output(T0 + 2) == (0.0, 0.0)  # the master's command does not outlive it
    assert g.submit(cmd(), T0 + 3).reason is Rejection.SOURCE
    assert g.submit(cmd(source="agent"), T0 + 3, local=True).accepted
    assert g.submit(cmd(source="teleop"), T0 + 3).reason is not Rejection.SOURCE
    g.set_local(False)  # a master is back
    assert g.output(T0 + 4) == (0.0, 0.0)
    assert g.submit(cmd(source="agent"), T0 + 5, local=True).reason is Rejection.SOURCE
    assert g.submit(cmd(stamp=T0 + 5), T0 + 5).accepted


def test_after_a_freeze_every_source_is_refused_until_the_tick_loop_beats():
    g = gate(teleop=True)
    g.beat(T0 - S // 10)
    assert g.submit(teleop(sent=W0), T0, wall_ns=W0).accepted
    assert g.output(T0) == (0.3, 0.1)
    # 4 s frozen; the teleop sender kept sending, so its newest command is fresh on arrival.
    later, wall = T0 + 4 * S, W0 + 4 * S
    d = g.submit(teleop(v=0.5, sent=wall), later, wall_ns=wall)
    assert d.reason is Rejection.FROZEN
    assert g.output(later) == (0.0, 0.0)
    assert g.submit(cmd(stamp=later), later, local=False).reason is Rejection.FROZEN
    # The tick loop's first beat after the freeze says so (and drops the command in force) ...
    assert g.beat(later + 1) == 4 * S + S // 10 + 1
    assert g.output(later + 1) == (0.0, 0.0)
    # ... then commands are accepted again.
    assert g.submit(teleop(v=0.5, sent=wall), later + 2, wall_ns=wall).accepted
    assert g.beat(later + S // 10) == 0
    assert g.counters().rejected_by["frozen"] == 2


def test_a_beat_without_check_is_no_freeze():
    g = gate()
    g.beat(T0)
    assert g.beat(T0 + 2 * S, check=False) == 0
    assert g.submit(cmd(stamp=T0 + 2 * S), T0 + 2 * S).accepted
    assert g.beat(T0 + 2 * S + S // 10) == 0


def test_lowered_limits_clamp_the_command_in_force_and_never_raise():
    from fleet.control.models import RobotLimits

    g = gate()
    assert g.submit(cmd(v=1.1, w=2.0), T0).accepted
    g.lower_limits(RobotLimits(0.97, 1.65))
    assert g.output(T0) == (pytest.approx(0.97), pytest.approx(1.65))
    g.lower_limits(RobotLimits(5.0, 9.0))
    assert (g.limits.max_v_m_s, g.limits.max_omega_rad_s) == (0.97, 1.65)


def test_a_command_decided_before_a_freeze_is_not_sent_after_it():
    g = gate(teleop=True)
    g.beat(T0)
    # Judged just before the freeze (its "now" is from before), written after it.
    assert g.submit(teleop(sent=W0), T0 + S // 100, wall_ns=W0).accepted
    assert not g.frozen(T0 + S // 10)
    assert g.frozen(T0 + 3 * S)  # checked just before the write: not sent, and dropped
    assert g.output(T0 + S // 100) == (0.0, 0.0)
    assert g.beat(T0 + 3 * S) == 3 * S
    assert not g.frozen(T0 + 3 * S + 1)
