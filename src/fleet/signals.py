"""Stopping a process cleanly on SIGINT (Ctrl-C) or SIGTERM (``kill``, systemd, ``fleet run``)."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

__all__ = ["stop_on_signals"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def stop_on_signals(on_stop: Callable[[], None] | None = None) -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while the block runs; the old handlers come back after.

    ``on_stop`` is called (from the handler, on the main thread) after the event is set, for a
    loop that waits on something else (an agent's or master's own stop). Must be entered on the
    main thread, as Python's ``signal.signal`` requires.
    """
    stop = threading.Event()

    # No logging in the handler: it may interrupt a log call, and logging is not reentrant.
    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()
        if on_stop is not None:
            on_stop()

    previous = {s: signal.signal(s, on_signal) for s in _SIGNALS}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
