"""LatencyRecorder: percentiles, cycle intervals, bounded window, JSON summary."""

import json

import pytest

from fleet.agent.latency import LatencyRecorder, write_summary

MS = 1_000_000


def test_empty_is_zero():
    rec = LatencyRecorder()
    assert rec.latency().n == 0
    assert rec.summary()["latency_ms"] == {"p50": 0.0, "p99": 0.0, "max": 0.0}


def test_latency_and_cycle():
    rec = LatencyRecorder()
    for i in range(101):
        now = i * 100 * MS
        rec.record(now, (i % 10 + 1) * MS)
    lat = rec.latency()
    assert lat.n == 101
    assert lat.max_ms == pytest.approx(10.0)
    assert 5.0 <= lat.p50_ms <= 6.0
    cyc = rec.cycle()
    assert cyc.n == 100
    assert cyc.p50_ms == pytest.approx(100.0)
    assert cyc.max_ms == pytest.approx(100.0)


def test_window_is_bounded():
    rec = LatencyRecorder(window=5)
    for i in range(50):
        rec.record(i * MS, (100 if i < 45 else 1) * MS)
    assert rec.latency().n == 5
    assert rec.latency().max_ms == pytest.approx(1.0)
    assert rec.samples == 50


def test_bad_window():
    with pytest.raises(ValueError, match="window"):
        LatencyRecorder(window=0)


def test_write_summary(tmp_path):
    rec = LatencyRecorder()
    rec.record(10 * MS, 2 * MS)
    out = tmp_path / "sub" / "lat.json"
    write_summary(out, rec.summary(robot_id=3, mode="centralized"))
    data = json.loads(out.read_text())
    assert data["robot_id"] == 3
    assert data["samples"] == 1
    assert data["latency_ms"]["p50"] == pytest.approx(2.0)


def test_a_full_window_keeps_the_newest_in_order_in_the_summary():
    rec = LatencyRecorder(window=4)
    for i in range(7):
        rec.record(i * 100 * MS, (i + 1) * MS)
    data = rec.summary()
    assert data["latency_samples_ms"] == [4.0, 5.0, 6.0, 7.0]
    assert data["cycle_samples_ms"] == [100.0, 100.0, 100.0, 100.0]
    assert rec.latency().p50_ms == pytest.approx(5.5)
    assert rec.latency().max_ms == pytest.approx(7.0)
