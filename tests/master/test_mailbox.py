"""The centralized master's worker queue: each robot once, oldest first, newest sample wins."""

from __future__ import annotations

import threading

from fleet.master.process import _Mailbox


def test_robots_come_out_oldest_first_and_a_repost_keeps_its_place():
    box = _Mailbox()
    for rid in (3, 1, 3, 2, 1):
        box.post(rid)
    assert [box.take(0.0) for _ in range(4)] == [3, 1, 2, None]
    assert box.superseded == 2  # robot 3's and robot 1's second samples replaced the first


def test_take_waits_for_a_post_from_another_thread():
    box = _Mailbox()
    posted = threading.Event()

    def later() -> None:
        posted.wait(5.0)
        box.post(7)

    thread = threading.Thread(target=later)
    thread.start()
    posted.set()
    assert box.take(5.0) == 7
    thread.join(5.0)
    assert box.take(0.01) is None
