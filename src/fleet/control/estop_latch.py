"""The fleet's e-stop as one process holds it: :class:`EStopLatch`, the same for agent and master.

The rules, in one place:

- an e-stop heard on ``estop`` engages the latch; only a release heard on ``estop/release`` by
  this very process clears it (:meth:`EStopLatch.hear`);
- the fleet's answers to a latch query (another agent, the master) can engage it, never
  release it (:meth:`EStopLatch.adopt`): a process that missed the release still holds;
- an engaged latch kept on disk before a restart engages it again (:meth:`EStopLatch.resume`);
  persisting it is the caller's (``agent/statefile.py``), from :attr:`EStopLatch.state`;
- a latch query is answered with the latch as held (:meth:`EStopLatch.message`);
- one release ends a flood (:meth:`EStopLatch.hear`): it clears the latch, and every engage
  stamped before it that arrives later (queued behind a flood in a router, a socket or a
  callback thread) changes nothing; it is counted (:attr:`EStopLatch.stale_engages`). An
  engage heard while the latch is held changes nothing either but its reason, and is counted
  (:attr:`EStopLatch.held_engages`): the caller acts on the first engage only.

Stamps are the senders' wall clocks (``time.time_ns()``), so the rule compares two hosts'
clocks. Clock skew cuts one way only, toward staying stopped:

- the horizon a release sets is its stamp, but never later than this process's own clock when
  it heard it: a releaser whose clock runs ahead (or lies) cannot hide later engages;
- an engage counts as "before the release" only when stamped more than
  :data:`SKEW_TOLERANCE_NS` before that horizon: an engager whose clock lags the releaser's by
  less than that is never ignored (an e-stop sent after a release must not be lost), and an
  engage sent up to that long before the release, arriving after it, engages again (a second
  release then ends it);
- and only when it arrives within :data:`STALE_WINDOW_S` of the release (by this process's
  clock) and is stamped at most :data:`STALE_MAX_AGE_S` before it: what a queue behind a flood
  still holds. So an engage is never ignored later than that window after a release, nor for a
  stamp far in the past (a sender stamping with another clock, or one far behind): those act.
  What is left: a host whose clock lags by more than the tolerance could have an engage sent
  within the window after a release ignored (``fleet estop`` then says the engage was not
  confirmed, and its repeats after the window act); keep the fleet's clocks synchronised (NTP
  keeps a LAN within milliseconds);
- an engage stamped in the future is acted on (engaging is every certificate's right) and the
  next release clears it like any other.

The latch is pure (no I/O, no clock reads: stamps are given) and thread-safe: Zenoh callbacks
of several threads may call it at once.
"""

from __future__ import annotations

import enum
import threading
from collections.abc import Iterable
from dataclasses import dataclass

from fleet.control.log_throttle import LogThrottle
from fleet.schemas.messages import EStop

__all__ = [
    "SKEW_TOLERANCE_NS",
    "STALE_MAX_AGE_S",
    "STALE_WINDOW_S",
    "EStopLatch",
    "Heard",
    "LatchState",
    "counted_lines",
    "counted_note",
]

# How far (ns) an engager's wall clock may lag the releaser's before an engage sent just after a
# release could be taken for one sent before it. The price: a release sent within this of a
# flood's last engage may see queued engages engage again.
SKEW_TOLERANCE_NS = 500_000_000
# How long (s, receiver's clock) after a release an engage stamped before it is still taken for
# one queued behind a flood: the router's and the agents' queues drain well within it (every
# engage counted costs a decode only).
STALE_WINDOW_S = 2.0
# How far (s) before a release an engage may be stamped and still be taken for a queued one:
# a flood queued longer is not one the router's limits let through; a stamp further back is
# another clock, and acted on.
STALE_MAX_AGE_S = 10.0


@dataclass(frozen=True)
class LatchState:
    """The latch at one instant: engaged or not, and the reason it was engaged ("" if not)."""

    engaged: bool = False
    reason: str = ""


_RELEASED = LatchState()


class Heard(enum.Enum):
    """What one e-stop message did to the latch (:meth:`EStopLatch.hear`)."""

    ENGAGED = "engaged"  # engaged a released latch: act (stop, persist, confirm, log)
    RELEASED = "released"  # released an engaged latch: act
    HELD = "held"  # an engage while engaged: counted, not acted on
    STALE = "stale"  # an engage stamped before the last release: counted, changes nothing
    IDLE = "idle"  # a release while released: changes nothing

    @property
    def changed(self) -> bool:
        """True when the latch went from engaged to released or back."""
        return self in (Heard.ENGAGED, Heard.RELEASED)

    @property
    def word(self) -> str:
        """How a log line says it: ENGAGED in capitals (it stops the fleet), else as is."""
        return self.value.upper() if self is Heard.ENGAGED else self.value


class EStopLatch:
    """One process's e-stop latch; see the module docstring."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state = _RELEASED
        self._horizon_ns = 0  # engages stamped before this (less the tolerance) are stale
        self._released_at_ns: int | None = None  # this process's clock at the last release
        self._held = 0
        self._stale = 0

    @property
    def state(self) -> LatchState:
        """The latch now (one consistent snapshot)."""
        return self._state

    @property
    def engaged(self) -> bool:
        """True while the e-stop is held."""
        return self._state.engaged

    @property
    def reason(self) -> str:
        """Why it is held ("" when released)."""
        return self._state.reason

    def _set(self, state: LatchState) -> bool:
        """Under the lock: take ``state``; True when engaged/released changed."""
        changed = state.engaged != self._state.engaged
        self._state = state
        return changed

    @property
    def held_engages(self) -> int:
        """Engages heard while the latch was held, since it last engaged (not acted on)."""
        return self._held

    @property
    def stale_engages(self) -> int:
        """Engages stamped before a release heard, since this latch was made (ignored)."""
        return self._stale

    def hear(self, msg: EStop, now_ns: int) -> Heard:
        """An e-stop (engaged) or a release this process received itself, at ``now_ns`` by
        this process's wall clock (ns): what it did (the module docstring has the rules)."""
        with self._lock:
            if not msg.engaged:
                self._horizon_ns = max(self._horizon_ns, min(msg.stamp_ns, now_ns))
                self._released_at_ns = now_ns
                return Heard.RELEASED if self._set(_RELEASED) else Heard.IDLE
            if self._queued_before_release(msg.stamp_ns, now_ns):
                self._stale += 1
                return Heard.STALE
            if self._state.engaged:
                self._held += 1
                self._state = LatchState(True, msg.reason)
                return Heard.HELD
            self._held = 0
            self._set(LatchState(True, msg.reason))
            return Heard.ENGAGED

    def _queued_before_release(self, stamp_ns: int, now_ns: int) -> bool:
        """Under the lock: whether an engage stamped ``stamp_ns``, heard at ``now_ns``, is one
        a queue held from before the last release (the module docstring's rule)."""
        if self._released_at_ns is None:
            return False
        before_ns = self._horizon_ns - stamp_ns
        return (
            now_ns - self._released_at_ns <= STALE_WINDOW_S * 1e9
            and SKEW_TOLERANCE_NS <= before_ns <= STALE_MAX_AGE_S * 1e9
        )

    def adopt(self, answers: Iterable[EStop]) -> tuple[EStop | None, bool]:
        """The fleet's answers to a latch query: the first engaged one engages the latch; a
        released answer never releases it. Returns (the engaged answer adopted or None,
        whether the latch changed)."""
        engaged = next((a for a in answers if a.engaged), None)
        if engaged is None:
            return None, False
        with self._lock:
            return engaged, self._set(LatchState(True, engaged.reason))

    def resume(self, engaged: bool, reason: str) -> bool:
        """The latch as kept before a restart: an engaged one engages it (a released one
        changes nothing). True on a change."""
        if not engaged:
            return False
        with self._lock:
            return self._set(LatchState(True, reason))

    def message(self, stamp_ns: int) -> EStop:
        """The answer to a latch query: the latch as held, stamped ``stamp_ns``."""
        state = self._state
        return EStop(engaged=state.engaged, stamp_ns=stamp_ns, reason=state.reason)


def counted_note(heard: Heard, count: int) -> str:
    """A log line's text for ``count`` e-stop engages counted, not acted on (``heard`` is
    :attr:`Heard.HELD` or :attr:`Heard.STALE`), since the last such line."""
    if heard is Heard.STALE:
        return f"{count} e-stop engage(s) stamped before the last release: ignored"
    return f"e-stop still ENGAGED: {count} more engage(s) heard, not acted on"


def counted_lines(heard: Heard, lines: LogThrottle) -> list[str]:
    """What to log, besides an engage or release acted on, for one message ``heard``: for an
    engage counted, not acted on, a line a second at most with the count since the last; on a
    release, the held engages counted since the last such line."""
    if heard is Heard.RELEASED:
        n = lines.pending(Heard.HELD.value)
        return [counted_note(Heard.HELD, n)] if n else []
    if heard in (Heard.HELD, Heard.STALE) and (n := lines.hit(heard.value)) is not None:
        return [counted_note(heard, n)]
    return []
