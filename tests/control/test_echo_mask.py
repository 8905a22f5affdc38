"""The echo mask (robot_avoidance.EchoMask) gives exactly what the scalar formulation gives."""

import math

import numpy as np
import pytest

from fleet.control.models import P3AT, P3DX
from fleet.control.neighbours import RobotSighting
from fleet.control.robot_avoidance import EchoMask, mask_robot_echoes
from fleet.schemas.geometry import wrap_angle

SLACK_M = 0.15  # robot_avoidance._ECHO_SLACK_M


def scalar_mask(ranges, x, y, th, model, others):
    """The disc-by-disc, robot-by-robot formulation the mask must match bit for bit."""
    out = list(ranges)
    c, s = math.cos(th), math.sin(th)
    half = 0.5 * model.sonar_beam_rad
    for k, r in enumerate(out):
        if r >= model.sonar_max_m:
            continue
        dx, dy = float(model.sonar_xy_m[k, 0]), float(model.sonar_xy_m[k, 1])
        ox, oy = x + c * dx - s * dy, y + s * dx + c * dy
        heading = th + float(model.sonar_heading_rad[k])
        for o in others:
            radius = o.radius_m + o.margin_m + SLACK_M
            dist = math.hypot(o.x_m - ox, o.y_m - oy)
            if not (dist - radius <= r <= dist + radius):
                continue
            if (
                dist <= radius
                or abs(wrap_angle(math.atan2(o.y_m - oy, o.x_m - ox) - heading))
                - math.asin(radius / dist)
                <= half
            ):
                out[k] = model.sonar_max_m
                break
    return out


@pytest.mark.parametrize("model", [P3DX, P3AT], ids=["p3dx", "p3at"])
def test_mask_matches_the_scalar_formulation(model):
    rng = np.random.default_rng(3)
    mask = EchoMask(model)
    masked = 0
    for _ in range(300):
        n = int(rng.integers(0, 14))
        others = [
            RobotSighting(
                k, *rng.uniform(-3.0, 3.0, 2), 0.0, 0.2, 0.0, float(rng.uniform(0, 0.3)), 0.3, k
            )
            for k in range(n)
        ]
        ranges = rng.uniform(0.1, model.sonar_max_m * 1.1, model.n_sonars).tolist()
        ranges = [min(r, model.sonar_max_m) for r in ranges]
        x, y, th = *rng.uniform(-1.0, 1.0, 2), float(rng.uniform(-4.0, 4.0))
        want = scalar_mask(ranges, x, y, th, model, others)
        assert mask.mask(ranges, x, y, th, others) == want
        assert mask_robot_echoes(ranges, x, y, th, model, others) == want
        masked += sum(a != b for a, b in zip(ranges, want, strict=True))
    assert masked > 100  # the cases do mask discs


def test_a_reading_on_the_band_edge_is_decided_as_the_scalar_test_decides():
    mask = EchoMask(P3DX)
    dx, dy = float(P3DX.sonar_xy_m[3, 0]), float(P3DX.sonar_xy_m[3, 1])
    heading = float(P3DX.sonar_heading_rad[3])
    o = RobotSighting(
        2, dx + 2.0 * math.cos(heading), dy + 2.0 * math.sin(heading), 0, 0, 0, 0, 0.3, 2
    )
    radius = o.radius_m + SLACK_M
    dist = math.hypot(o.x_m - dx, o.y_m - dy)
    for r in (dist - radius, math.nextafter(dist - radius, 0.0), dist + radius):
        ranges = [P3DX.sonar_max_m] * P3DX.n_sonars
        ranges[3] = r
        assert mask.mask(ranges, 0.0, 0.0, 0.0, [o]) == scalar_mask(ranges, 0, 0, 0, P3DX, [o])
