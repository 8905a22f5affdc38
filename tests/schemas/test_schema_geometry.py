"""Angle wrapping and SE(2) composition (fleet.schemas.geometry)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.schemas.geometry import compose, inverse, relative, wrap_angle


def _approx(pose, abs_: float = 1e-9):
    return pytest.approx(pose, abs=abs_)


def test_wrap_angle():
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(math.radians(350)) == pytest.approx(math.radians(-10))
    assert wrap_angle(0.25) == 0.25


@given(st.floats(min_value=-1e4, max_value=1e4, allow_nan=False))
def test_wrap_angle_is_in_range_and_same_direction(angle_rad: float) -> None:
    w = wrap_angle(angle_rad)
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(angle_rad), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(angle_rad), abs=1e-9)


def test_compose_moves_and_turns_in_the_origin_frame():
    origin = (1.0, 2.0, math.pi / 2)
    # 1 m forward in the origin's frame is +y in the world; its heading adds up.
    assert compose(origin, (1.0, 0.0, 0.0)) == _approx((1.0, 3.0, math.pi / 2))
    assert compose(origin, (0.0, 1.0, math.pi / 2)) == _approx((0.0, 2.0, math.pi))
    assert compose((0.0, 0.0, 0.0), (0.3, -0.4, 0.5)) == _approx((0.3, -0.4, 0.5))


def test_compose_wraps_heading_and_inverse_undoes_it():
    a = (3.0, -1.0, 3.0)
    b = (0.5, 0.2, 1.0)
    ab = compose(a, b)
    assert -math.pi < ab[2] <= math.pi
    assert ab[2] == pytest.approx(4.0 - 2.0 * math.pi)
    assert compose(a, inverse(a)) == _approx((0.0, 0.0, 0.0))
    assert compose(inverse(a), a) == _approx((0.0, 0.0, 0.0))
    assert compose(inverse(a), ab) == _approx(b)


def test_relative_is_the_pose_seen_from_the_origin():
    origin = (1.0, 2.0, math.pi / 2)
    pose = (1.0, 3.0, math.pi)
    assert relative(origin, pose) == _approx((1.0, 0.0, math.pi / 2))
    assert relative(origin, pose) == _approx(compose(inverse(origin), pose))
    assert compose(origin, relative(origin, pose)) == _approx(pose)
    assert relative(pose, pose) == _approx((0.0, 0.0, 0.0))
