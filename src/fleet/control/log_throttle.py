"""At most one log line per source per period, with the count since the last line:
:class:`LogThrottle`, shared by agent, master and the router's gateway for events that can come
in floods (an e-stop flood once wrote one master line per message, about 64k lines in 10 s).

Pure: the clock is injected (``time.monotonic`` by default); thread-safe.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

__all__ = ["LogThrottle"]


class LogThrottle:
    """Counts events per source and says when a line is due.

    The first event of a source is due at once; later ones are counted until ``period_s`` has
    passed since that source's last line, and the next event then is due with the count of
    every event since the last line (itself included). Events of a source that stops before a
    line is due are not lost but wait for its next event (the caller may report them with
    :meth:`pending`).
    """

    def __init__(self, period_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self._period_s = period_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last_s: dict[str, float] = {}
        self._count: dict[str, int] = {}

    @property
    def period_s(self) -> float:
        """The shortest time (s) between two lines of one source."""
        return self._period_s

    def hit(self, source: str) -> int | None:
        """Count one event of ``source``: the number of events since its last line when a line
        is due now, else None."""
        now_s = self._clock()
        with self._lock:
            n = self._count.get(source, 0) + 1
            last_s = self._last_s.get(source)
            if last_s is not None and now_s - last_s < self._period_s:
                self._count[source] = n
                return None
            self._last_s[source] = now_s
            self._count[source] = 0
            return n

    def pending(self, source: str) -> int:
        """Events of ``source`` counted since its last line, and forget them (they are
        reported by the caller now)."""
        with self._lock:
            return self._count.pop(source, 0)

    def due(self) -> list[tuple[str, int]]:
        """(source, count) of the events held back for a whole period with no line since,
        which are then reported (their line is now); sources quiet for a period with nothing
        held back are forgotten, so the table stays small. For a caller that flushes
        periodically."""
        now_s = self._clock()
        out: list[tuple[str, int]] = []
        with self._lock:
            for source, last_s in list(self._last_s.items()):
                if now_s - last_s < self._period_s:
                    continue
                held = self._count.get(source, 0)
                if held:
                    out.append((source, held))
                    self._last_s[source], self._count[source] = now_s, 0
                else:
                    del self._last_s[source]
                    self._count.pop(source, None)
        return out
