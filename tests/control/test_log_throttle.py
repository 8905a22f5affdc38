"""LogThrottle: one line per source per period, with counts (injected clock)."""

from __future__ import annotations

import pytest

from fleet.control.log_throttle import LogThrottle


def test_one_line_per_source_per_period_with_the_count_since_the_last():
    now = [100.0]
    t = LogThrottle(1.0, clock=lambda: now[0])
    assert t.hit("a") == 1  # the first at once
    assert [t.hit("a") for _ in range(5)] == [None] * 5
    assert t.hit("b") == 1  # another source has its own line
    now[0] = 100.999
    assert t.hit("a") is None
    now[0] = 101.0
    assert t.hit("a") == 7  # 5 + 1 counted, and this one
    now[0] = 101.5
    t.hit("a")
    t.hit("a")
    assert t.pending("a") == 2
    assert t.pending("a") == 0
    assert t.pending("never") == 0
    assert t.period_s == 1.0


@pytest.mark.parametrize("period_s", [0.0, -1.0])
def test_the_period_must_be_positive(period_s: float):
    with pytest.raises(ValueError, match="period_s"):
        LogThrottle(period_s)


def test_throttle_logs_once_per_key_per_period_with_the_count() -> None:
    now = [0.0]
    throttle = LogThrottle(1.0, clock=lambda: now[0])
    assert throttle.hit("robot-2") == 1
    assert [throttle.hit("robot-2") for _ in range(5)] == [None] * 5
    assert throttle.hit("sim") == 1  # another key: its own line
    now[0] = 0.5
    assert throttle.due() == []  # held back less than a period
    now[0] = 1.2
    assert throttle.hit("robot-2") == 6  # the five held back and this one
    now[0] = 2.0
    throttle.hit("robot-2")
    assert throttle.due() == []  # sim: quiet for a period, forgotten; robot-2: too recent
    now[0] = 2.3
    assert throttle.due() == [("robot-2", 1)]
    now[0] = 3.4
    assert throttle.due() == []
    assert throttle.hit("robot-2") == 1
