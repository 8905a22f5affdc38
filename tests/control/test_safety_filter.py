"""The footprint safety filter: rollouts against sonar echoes, memory, back-off."""

import math

import pytest

from fleet.control.models import P3AT, P3DX
from fleet.control.safety_filter import FootprintFilter

FREE = 5.0


def ranges(n: int = 16, **discs: float) -> list[float]:
    r = [FREE] * n
    for name, value in discs.items():
        r[int(name[1:])] = value
    return r


def test_free_ring_passes_everything():
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges())
    assert f.filter(0.4, 0.5) == (0.4, 0.5)


def test_wall_ahead_stops_forward_but_allows_turning():
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges(s3=0.2, s4=0.2))
    v, w = f.filter(0.4, 0.8)
    assert v <= 0.0
    assert w != 0.0


def test_far_echo_does_not_slow_down():
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges(s3=1.5, s4=1.5))
    assert f.filter(0.3, 0.0) == (0.3, 0.0)


def test_p3dx_backs_off_when_boxed_in_but_p3at_never_reverses():
    boxed = {
        "s2": 0.12,
        "s3": 0.1,
        "s4": 0.1,
        "s5": 0.12,
        "s0": 0.1,
        "s7": 0.1,
        "s1": 0.1,
        "s6": 0.1,
    }
    dx = FootprintFilter(P3DX)
    dx.observe(0.0, 0.0, 0.0, ranges(**boxed))
    v, _ = dx.filter(0.3, 0.0)
    assert v == pytest.approx(-dx.back_off_m_s)
    at = FootprintFilter(P3AT)
    at.observe(0.0, 0.0, 0.0, ranges(8, **boxed))
    assert at.filter(0.3, 0.0) == (0.0, 0.0)


def test_memory_keeps_an_echo_that_left_every_beam():
    f = FootprintFilter(P3AT)
    # Something close on the right (disc 7, -90°); then the robot turns left by 60°, so the
    # point is now behind-right, where a P3-AT has no disc.
    f.observe(0.0, 0.0, 0.0, ranges(8, s7=0.15))
    f.observe(0.0, 0.0, math.radians(60.0), ranges(8))
    # Turning further left swings the rear-right corner into it: refused.
    assert f.filter(0.0, 1.0) == (0.0, 0.0)


def test_memory_point_seen_through_is_forgotten():
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges(s3=0.3, s4=0.3))
    assert f.filter(0.3, 0.0)[0] < 0.3
    # Same pose, the obstacle has gone: the discs now read free through where it was.
    f.observe(0.0, 0.0, 0.0, ranges())
    assert f.filter(0.3, 0.0) == (0.3, 0.0)
