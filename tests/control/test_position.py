"""P controller (III-B) and hand position (eq. 3-6)."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.control.errors import ControlError
from fleet.control.models import P3AT, P3DX, get_model
from fleet.control.position import (
    PGains,
    hand_position,
    hand_to_unicycle,
    p_control,
    unicycle_to_hand_velocity,
)


def test_p_control_law():
    gains = PGains(k_v=0.5, k_omega=1.5, cruise_m_s=10.0)
    v, w, dr, dth = p_control(0, 0, 0, 1.0, 1.0, gains, P3DX)
    assert dr == pytest.approx(math.sqrt(2))
    assert dth == pytest.approx(math.pi / 4)
    assert v == pytest.approx(0.5 * math.sqrt(2) * math.cos(math.pi / 4))
    assert w == pytest.approx(1.5 * math.pi / 4)


def test_p_control_wraps_and_saturates():
    gains = PGains(k_v=5.0, k_omega=10.0, cruise_m_s=10.0)
    # Goal just behind-left with heading near +pi: the error must be wrapped, not ~2 pi.
    _, _, _, dth = p_control(0, 0, math.radians(179), -1.0, -0.05, gains, P3DX)
    assert abs(dth) < math.radians(10)
    v, w, _, _ = p_control(0, 0, 0, 0.0, 10.0, gains, P3AT)
    assert w == pytest.approx(P3AT.max_omega_rad_s)
    v, _, _, _ = p_control(0, 0, 0, 100.0, 0.0, gains, P3AT)
    assert v == pytest.approx(P3AT.max_v_m_s)


def test_models():
    assert P3DX.max_v_m_s == 1.2
    assert P3DX.max_omega_rad_s == pytest.approx(math.radians(300))
    assert P3AT.max_v_m_s == 0.7
    assert P3AT.max_omega_rad_s == pytest.approx(math.radians(140))
    assert P3DX.n_sonars == 16
    assert P3AT.n_sonars == 8
    assert get_model("p3dx-sh") is P3DX
    assert P3DX.clamp(float("nan"), 1.0) == (0.0, 0.0)
    with pytest.raises(ControlError, match="unknown robot model"):
        get_model("roomba")


angles = st.floats(-10, 10)
speeds = st.floats(-2, 2)


@given(angles, speeds, speeds)
def test_hand_map_inverts(theta, ux, uy):
    v, w = hand_to_unicycle(theta, ux, uy, 0.1)
    assert np.allclose(unicycle_to_hand_velocity(theta, v, w, 0.1), [ux, uy], atol=1e-9)


def test_hand_point_is_single_integrator():
    # Integrate the unicycle under eq. (5) with a constant u: the hand moves as h0 + u t (eq. 6).
    x, y, th, length = 0.0, 0.0, 0.3, 0.1
    u = np.array([0.2, -0.1])
    h0 = hand_position(x, y, th, length)
    dt = 1e-4
    for _ in range(10_000):
        v, w = hand_to_unicycle(th, u[0], u[1], length)
        x += v * math.cos(th) * dt
        y += v * math.sin(th) * dt
        th += w * dt
    assert np.allclose(hand_position(x, y, th, length), h0 + u * 1.0, atol=1e-3)
