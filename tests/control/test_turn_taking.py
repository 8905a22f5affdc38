"""Turn-taking: progress monitoring and right of way by robot number (control/turn_taking.py)."""

from __future__ import annotations

from fleet.control.neighbours import RobotSighting, extrapolate
from fleet.control.turn_taking import TurnTaking, TurnTakingConfig


def _near(rid: int, x: float = 1.0) -> RobotSighting:
    return RobotSighting(rid, x, 0.0, 0.0, 0.0, 0.0, 0.0, 0.33, rid)


def _stall(tt: TurnTaking, others, until_s: float = 7.0):
    out = None
    t = 0.0
    while t <= until_s:
        out = tt.update(t, 0.0, 0.0, 5.0, others)
        t += 0.1
    return out


def test_progress_prevents_yielding() -> None:
    tt = TurnTaking(2, 0.33, TurnTakingConfig())
    for k in range(100):
        assert tt.update(0.1 * k, 0.0, 0.0, 10.0 - 0.05 * k, [_near(1)]) is None


def test_stalled_robot_yields_to_a_lower_number_only() -> None:
    low = TurnTaking(1, 0.33, TurnTakingConfig())
    assert _stall(low, [_near(2)]) is None  # robot 1 has right of way
    high = TurnTaking(2, 0.33, TurnTakingConfig())
    y = _stall(high, [_near(1)])
    assert y is not None
    assert y.to == frozenset({1})
    assert y.away[0] < 0.0  # away from robot 1, which is at +x


def test_outcome_does_not_depend_on_who_stalled_first() -> None:
    """Whatever the order of the robots' updates, the same robot yields."""
    for order in ((1, 2), (2, 1)):
        tts = {n: TurnTaking(n, 0.33, TurnTakingConfig()) for n in (1, 2)}
        pos = {1: 0.0, 2: 1.0}
        result = {}
        t = 0.0
        while t <= 7.0:
            for n in order:
                other = 3 - n
                s = RobotSighting(other, pos[other], 0.0, 0.0, 0.0, 0.0, 0.0, 0.33, other)
                result[n] = tts[n].update(t, pos[n], 0.0, 5.0, [s])
            t += 0.1
        assert result[1] is None
        assert result[2] is not None


def test_yield_ends_and_monitoring_restarts() -> None:
    cfg = TurnTakingConfig()
    tt = TurnTaking(2, 0.33, cfg)
    assert _stall(tt, [_near(1)]) is not None
    t = 7.0 + cfg.yield_s + 0.2
    assert tt.update(t, 0.0, 0.0, 5.0, [_near(1)]) is None
    assert not tt.stalled(t + 0.1)


def test_far_robots_are_not_in_conflict() -> None:
    tt = TurnTaking(3, 0.33, TurnTakingConfig())
    assert _stall(tt, [_near(1, x=10.0)]) is None


def test_extrapolation_follows_the_arc_and_keeps_the_age() -> None:
    s = RobotSighting(1, 0.0, 0.0, 0.0, 0.5, 0.0, 0.4, 0.33, 1)
    e = extrapolate(s)
    assert e.x_m == 0.2
    assert e.y_m == 0.0
    assert e.age_s == 0.4
    assert e.margin_m == s.margin_m > 0.0
    turning = RobotSighting(1, 0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 0.33, 1)
    t = extrapolate(turning)
    assert t.theta_rad == 1.0
    assert t.y_m > 0.0
