"""The footprint safety filter: rollouts against sonar echoes, memory, making room."""

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.control import safety_filter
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
    # Turning further left swings the rear-right corner into it: refused; the robot edges
    # forward, away from it, to make room for the turn.
    assert f.filter(0.0, 1.0) == (f.back_off_m_s, 0.0)


def test_box_beside_the_rear_makes_room_forward_not_a_stop():
    """A P3-DX with a box at its right rear (discs 8-10) can neither turn left in place (the
    rear corner swings into the box) nor reverse: it edges forward (it used to stop for good,
    the wedge behind the master-kill fault runs)."""
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges(s8=0.18, s9=0.21, s10=0.3))
    assert not any(f.safe_many([(0.0, 1.5), (0.0, 0.75), (-f.back_off_m_s, 0.0)]))
    assert f.filter(0.0, 1.5) == (f.back_off_m_s, 0.0)
    # Whatever it asked for, it never moves toward the box.
    assert f.filter(-0.2, 1.5) == (f.back_off_m_s, 0.0)


def test_memory_point_seen_through_is_forgotten():
    f = FootprintFilter(P3DX)
    f.observe(0.0, 0.0, 0.0, ranges(s3=0.3, s4=0.3))
    assert f.filter(0.3, 0.0)[0] < 0.3
    # Same pose, the obstacle has gone: the discs now read free through where it was.
    f.observe(0.0, 0.0, 0.0, ranges())
    assert f.filter(0.3, 0.0) == (0.3, 0.0)


class ScalarReference:
    """The filter as first written, point by point in plain Python: the behaviour to keep."""

    def __init__(self, model) -> None:
        f = FootprintFilter(model)
        self.model, self.horizon_s, self.step_s = model, f.horizon_s, f.step_s
        self.margin_m, self.back_off_m_s, self.memory_steps = f.margin_m, f.back_off_m_s, 25
        self.hl0, self.hw0 = 0.5 * model.length_m, 0.5 * model.width_m
        half = 0.3 * model.sonar_beam_rad
        self.rear = any(abs(float(h)) > math.radians(120.0) for h in model.sonar_heading_rad)
        self.rays = [
            (
                float(model.sonar_xy_m[i, 0]),
                float(model.sonar_xy_m[i, 1]),
                tuple((math.cos(h + d), math.sin(h + d)) for d in (-half, 0.0, half)),
            )
            for i, h in enumerate(float(t) for t in model.sonar_heading_rad)
        ]
        self.steps = max(1, round(self.horizon_s / self.step_s))
        self.cos_half = math.cos(0.5 * model.sonar_beam_rad)
        self.radius = math.hypot(self.hl0 + self.margin_m, self.hw0 + self.margin_m) + 0.01
        self.reach = model.max_v_m_s * self.horizon_s + math.hypot(self.hl0, self.hw0)
        self.reach += self.margin_m
        self.memory: list[tuple[float, float, int]] = []
        self.points: list[tuple[float, float]] = []

    def echoes(self, ranges):
        top = self.model.sonar_max_m - 1e-6
        return [
            (dx + r * c, dy + r * s)
            for (dx, dy, dirs), r in zip(self.rays, ranges, strict=False)
            if not (r >= top or r > self.reach)
            for c, s in dirs
        ]

    def observe(self, x, y, th, ranges):
        c, s = math.cos(th), math.sin(th)
        fresh = self.echoes(ranges)
        kept, points = [], list(fresh)
        for wx, wy, age in self.memory:
            if age >= self.memory_steps:
                continue
            qx, qy = wx - x, wy - y
            px, py = c * qx + s * qy, -s * qx + c * qy
            if abs(px) > self.reach or abs(py) > self.reach or self.seen_through(px, py, ranges):
                continue
            kept.append((wx, wy, age + 1))
            points.append((px, py))
        cells = {}
        for px, py in fresh:
            wx, wy = x + c * px - s * py, y + s * px + c * py
            cells[(math.floor(wx / 0.05), math.floor(wy / 0.05))] = (wx, wy, 0)
        for wx, wy, age in kept:
            cells.setdefault((math.floor(wx / 0.05), math.floor(wy / 0.05)), (wx, wy, age))
        self.memory, self.points = list(cells.values())[:400], points

    def seen_through(self, px, py, ranges):
        for (dx, dy, dirs), r in zip(self.rays, ranges, strict=False):
            ex, ey = px - dx, py - dy
            along = ex * dirs[1][0] + ey * dirs[1][1]
            if along <= 0.0 or r <= along:
                continue
            dist = math.hypot(ex, ey)
            if along >= self.cos_half * dist and r > dist + 0.1:
                return True
        return False

    def clearance(self, px, py, x, y, c, s):
        qx, qy = px - x, py - y
        return max(abs(c * qx + s * qy) - self.hl0, abs(-s * qx + c * qy) - self.hw0)

    def safe(self, v, w, echoes):
        reach = abs(v) * self.horizon_s + self.radius
        reach2 = reach * reach
        echoes = [(px, py) for px, py in echoes if px * px + py * py <= reach2]
        floors = [
            min(self.margin_m, self.clearance(px, py, 0.0, 0.0, 1.0, 0.0) - 1e-3)
            for px, py in echoes
        ]
        x = y = th = 0.0
        for _ in range(self.steps):
            if abs(w) > 1e-9:
                th2 = th + w * self.step_s
                x += v / w * (math.sin(th2) - math.sin(th))
                y -= v / w * (math.cos(th2) - math.cos(th))
                th = th2
            else:
                x += v * self.step_s * math.cos(th)
                y += v * self.step_s * math.sin(th)
            c, s = math.cos(th), math.sin(th)
            for (px, py), floor in zip(echoes, floors, strict=True):
                if self.clearance(px, py, x, y, c, s) < floor:
                    return False
        return True

    def filter(self, v, w):
        for kv, kw in ((1.0, 1.0), (0.5, 1.0), (0.0, 1.0), (0.0, 0.5), (0.0, 0.0)):
            sv, sw = v * kv, w * kw
            if self.safe(sv, sw, self.points):
                if sv == 0.0 and sw == 0.0 and (v or w):
                    return self.make_room(w)
                return sv, sw
        return 0.0, 0.0

    def make_room(self, w):
        nearest = min(self.points, key=lambda p: self.clearance(*p, 0.0, 0.0, 1.0, 0.0))
        ahead = nearest[0] >= 0.0
        if ahead and not self.rear:
            return 0.0, 0.0
        speed = -self.back_off_m_s if ahead else self.back_off_m_s
        for bv, bw in ((speed, w), (speed, 0.0)):
            if self.safe(bv, bw, self.points):
                return bv, bw
        return 0.0, 0.0


reading = st.one_of(st.just(FREE), st.floats(0.1, 2.5))
scan = st.tuples(
    st.floats(-0.3, 0.3),
    st.floats(-0.3, 0.3),
    st.floats(-0.6, 0.6),
    st.lists(reading, min_size=16, max_size=16),
    st.integers(1, 3),
)
command = st.tuples(st.floats(-0.3, 1.2), st.sampled_from([0.0, 1e-10, -0.7, 1.5, 3.0]))


@settings(max_examples=80, deadline=None)
@given(
    st.sampled_from([P3DX, P3AT]),
    st.lists(scan, min_size=1, max_size=8),
    st.lists(command, min_size=1, max_size=4),
)
def test_same_decisions_as_the_scalar_reference(model, scans, commands):
    f, ref = FootprintFilter(model), ScalarReference(model)
    x = y = th = 0.0
    for dx, dy, dth, readings, repeats in scans:
        x, y, th = x + dx, y + dy, th + dth
        ranges = readings[: model.n_sonars]
        # A robot standing still before the same readings sees them again: the repeats.
        for _ in range(repeats):
            f.observe(x, y, th, ranges)
            ref.observe(x, y, th, ranges)
            assert f.echoes(ranges) == ref.echoes(ranges)
            for v, w in commands:
                assert f.filter(v, w) == ref.filter(v, w)
                assert f.safe(v, w, ref.points) == ref.safe(v, w, ref.points)
            assert f.safe_many(commands) == [ref.safe(v, w, ref.points) for v, w in commands]


@pytest.mark.parametrize("model", [P3DX, P3AT])
def test_seen_through_scalar_and_array_tests_forget_the_same_points(model, monkeypatch):
    # _seen_through decides few broad-phase pairs in scalar floats and many as arrays: both
    # must leave the same memory, bit for bit, whatever the scans.
    rng = random.Random(7)
    scans = []
    x = y = th = 0.0
    for _ in range(60):
        x, y, th = (
            x + rng.uniform(-0.1, 0.1),
            y + rng.uniform(-0.1, 0.1),
            th + rng.uniform(-0.3, 0.3),
        )
        readings = [FREE if rng.random() < 0.3 else rng.uniform(0.1, 2.5) for _ in range(16)]
        scans.append((x, y, th, readings[: model.n_sonars]))
    memories = []
    for scalar_pairs in (0, 10_000):
        monkeypatch.setattr(safety_filter, "_SCALAR_PAIRS", scalar_pairs)
        f = FootprintFilter(model)
        memory = []
        for scan in scans:
            f.observe(*scan)
            memory.append(f._memory_bytes())
        memories.append(memory)
    assert memories[0] == memories[1]
