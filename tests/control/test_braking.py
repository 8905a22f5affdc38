import math

import pytest

from fleet.control.braking import braking_pose
from fleet.control.models import get_model

P3DX = get_model("p3dx")


def test_straight_stop_is_v_squared_over_two_a():
    x, y, th = braking_pose((1.0, 2.0, 0.0), 1.2, 0.0, P3DX)
    assert x - 1.0 == pytest.approx(1.2**2 / (2 * P3DX.max_decel_m_s2), rel=1e-3)
    assert (y, th) == pytest.approx((2.0, 0.0))


def test_reverse_and_heading():
    x, y, _ = braking_pose((0.0, 0.0, math.pi / 2), -0.4, 0.0, P3DX)
    assert x == pytest.approx(0.0, abs=1e-9)
    assert y == pytest.approx(-(0.4**2) / (2 * P3DX.max_decel_m_s2), rel=1e-3)


def test_turn_in_place_stops_after_omega_squared_over_two_alpha():
    _, _, th = braking_pose((0.0, 0.0, 0.0), 0.0, 1.0, P3DX)
    assert th == pytest.approx(1.0 / (2 * P3DX.max_alpha_rad_s2), rel=1e-3)


def test_arc_bends_toward_the_turn():
    x, y, th = braking_pose((0.0, 0.0, 0.0), 1.0, 1.0, P3DX)
    assert x > 0.0
    assert y > 0.0
    assert th > 0.0


def test_standing_still_stays():
    assert braking_pose((3.0, 4.0, 0.5), 0.0, 0.0, P3DX) == (3.0, 4.0, 0.5)
