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
