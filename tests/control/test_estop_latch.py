"""EStopLatch: the one e-stop latch of agent and master (pure)."""

from __future__ import annotations

import threading

import pytest

from fleet.control.estop_latch import (
    SKEW_TOLERANCE_NS,
    STALE_MAX_AGE_S,
    STALE_WINDOW_S,
    EStopLatch,
    Heard,
    LatchState,
    counted_lines,
)
from fleet.control.log_throttle import LogThrottle
from fleet.schemas.messages import EStop

S = 1_000_000_000
T0 = 1_800_000_000 * S  # a wall-clock stamp (ns)


def _msg(engaged: bool, reason: str = "", stamp_ns: int = T0) -> EStop:
    return EStop(engaged=engaged, stamp_ns=stamp_ns, reason=reason)


def test_only_a_release_heard_clears_it():
    latch = EStopLatch()
    assert latch.state == LatchState(False, "")
    assert latch.hear(_msg(True, "operator"), T0) is Heard.ENGAGED
    assert (latch.engaged, latch.reason) == (True, "operator")
    # Engaged again with a new reason: no change of state, the reason is the newest.
    assert latch.hear(_msg(True, "second"), T0) is Heard.HELD
    assert latch.reason == "second"
    # The fleet's answers never release it, however many say "released".
    assert latch.adopt([_msg(False), _msg(False)]) == (None, False)
    assert latch.engaged
    assert latch.hear(_msg(False, "ignored"), T0) is Heard.RELEASED
    assert latch.state == LatchState(False, "")
    assert latch.hear(_msg(False), T0) is Heard.IDLE


def test_the_fleets_answers_and_the_kept_latch_engage_it():
    latch = EStopLatch()
    engaged, changed = latch.adopt([_msg(False), _msg(True, "from agent 2"), _msg(True, "x")])
    assert changed
    assert engaged == _msg(True, "from agent 2")
    assert latch.reason == "from agent 2"
    assert latch.adopt([_msg(True, "again")])[1] is False
    restarted = EStopLatch()
    assert not restarted.resume(False, "")
    assert not restarted.engaged
    assert restarted.resume(True, "before the restart")
    assert restarted.state == LatchState(True, "before the restart")


def test_the_answer_to_a_latch_query_is_the_latch_as_held():
    latch = EStopLatch()
    assert latch.message(5) == EStop(engaged=False, stamp_ns=5, reason="")
    latch.hear(_msg(True, "why"), T0)
    assert latch.message(7) == EStop(engaged=True, stamp_ns=7, reason="why")


def test_engage_and_release_from_many_threads_end_consistent():
    latch = EStopLatch()
    barrier = threading.Barrier(8)

    def flip(k: int) -> None:
        barrier.wait()
        for i in range(200):
            latch.hear(_msg((i + k) % 2 == 0, f"t{k}", T0 + i), T0 + i)

    threads = [threading.Thread(target=flip, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10.0)
    state = latch.state
    assert state.engaged == bool(state.reason)


def test_one_release_clears_every_engage_stamped_before_it():
    """A flood's engages queued behind the release change nothing once it is heard."""
    latch = EStopLatch()
    for i in range(100):
        latch.hear(_msg(True, "flood", T0 + i * S // 100), T0 + i * S // 100)
    assert latch.held_engages == 99
    release_ns = T0 + 2 * S
    assert latch.hear(_msg(False, "operator", release_ns), release_ns) is Heard.RELEASED
    # Queued engages, stamped up to the tolerance before the release, arrive after it.
    queued = [T0, T0 + S, release_ns - SKEW_TOLERANCE_NS]
    assert [latch.hear(_msg(True, "flood", e), release_ns) for e in queued] == [Heard.STALE] * 3
    assert not latch.engaged
    assert latch.stale_engages == 3


@pytest.mark.parametrize("lag_ns", [0, SKEW_TOLERANCE_NS // 2, SKEW_TOLERANCE_NS - 1])
def test_an_engage_sent_after_a_release_engages_within_the_skew_tolerance(lag_ns: int):
    """The engager's clock lags by ``lag_ns``: its engage sent 1 ns after the release is
    stamped before it, and still engages."""
    latch = EStopLatch()
    release_ns = T0 + 5 * S
    latch.hear(_msg(False, "", release_ns), release_ns)
    assert latch.hear(_msg(True, "late", release_ns + 1 - lag_ns), release_ns) is Heard.ENGAGED
    assert latch.engaged


def test_a_release_stamped_in_the_future_hides_no_later_engage():
    """A releaser's clock ahead (or lying) sets the horizon no later than the receiver's own
    clock when it heard the release."""
    latch = EStopLatch()
    heard_ns = T0
    latch.hear(_msg(False, "", T0 + 3600 * S), heard_ns)
    assert latch.hear(_msg(True, "real", heard_ns + 1), heard_ns + 1) is Heard.ENGAGED


def test_an_engage_stamped_in_the_future_is_cleared_by_the_next_release():
    latch = EStopLatch()
    assert latch.hear(_msg(True, "future", T0 + 3600 * S), T0) is Heard.ENGAGED
    assert latch.hear(_msg(False, "", T0 + S), T0 + S) is Heard.RELEASED
    assert not latch.engaged


def test_the_counted_engages_are_logged_a_line_a_second_with_counts():
    now = [0.0]
    latch, lines = EStopLatch(), LogThrottle(1.0, clock=lambda: now[0])
    assert counted_lines(latch.hear(_msg(True, "a"), T0), lines) == []  # acted on: logged apart
    got = []
    for i in range(250):  # 2.5 s of engages at 100/s
        now[0] = i / 100
        got += counted_lines(latch.hear(_msg(True, "flood"), T0), lines)
    assert got == [
        "e-stop still ENGAGED: 1 more engage(s) heard, not acted on",
        "e-stop still ENGAGED: 100 more engage(s) heard, not acted on",
        "e-stop still ENGAGED: 100 more engage(s) heard, not acted on",
    ]
    # The release reports what was counted since the last line; then stale engages get theirs.
    release = latch.hear(_msg(False, "", T0 + S), T0 + S)
    assert counted_lines(release, lines) == [
        "e-stop still ENGAGED: 49 more engage(s) heard, not acted on"
    ]
    stale = latch.hear(_msg(True, "queued", T0), T0 + S)
    assert counted_lines(stale, lines) == [
        "1 e-stop engage(s) stamped before the last release: ignored"
    ]
    assert counted_lines(latch.hear(_msg(False), T0 + S), lines) == []


def test_an_engage_is_taken_for_a_queued_one_only_just_after_a_release_and_never_far_back():
    # A genuine engage from a host whose clock lags by more than the tolerance is the case
    # the rule cannot tell from a queued one: it is bounded to the window after a release.
    latch = EStopLatch()
    release_ns = T0 + 100 * S
    latch.hear(_msg(True, "first", T0), T0)
    assert latch.hear(_msg(False, "operator", release_ns), release_ns) is Heard.RELEASED
    lagging = release_ns - 2 * S  # stamped 2 s before the release by a clock 2 s behind
    inside = release_ns + int((STALE_WINDOW_S - 0.1) * S)
    assert latch.hear(_msg(True, "lagging", lagging), inside) is Heard.STALE
    after = release_ns + int((STALE_WINDOW_S + 0.1) * S)
    assert latch.hear(_msg(True, "lagging", lagging), after) is Heard.ENGAGED
    # Released again: a stamp from another clock (monotonic, near uptime) or far behind acts
    # at once, however soon after the release it arrives.
    release2_ns = after + S
    assert latch.hear(_msg(False, "operator", release2_ns), release2_ns) is Heard.RELEASED
    far = release2_ns - int((STALE_MAX_AGE_S + 1) * S)
    assert latch.hear(_msg(True, "far behind", far), release2_ns) is Heard.ENGAGED
    latch.hear(_msg(False, "operator", release2_ns + S), release2_ns + S)
    assert latch.hear(_msg(True, "monotonic", 12 * S), release2_ns + S) is Heard.ENGAGED
