"""Zenoh sessions from :class:`~fleet.schemas.config.ZenohSettings` and typed pub/sub helpers.

Link-delay emulation (``fleet agent --link-delay-ms``): a :class:`TypedPublisher` built with
``delay_ns > 0`` encodes each message at :meth:`TypedPublisher.put` and hands the bytes to the
process-wide :class:`DelayLine`, whose one background thread puts them on the wire
``delay_ns`` later (monotonic clock), in order. ``delay_ns = 0`` puts directly, with no thread.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from fleet.schemas.config import ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import Message, decode, encode

__all__ = [
    "BusError",
    "DelayLine",
    "DropCounter",
    "TypedPublisher",
    "free_port",
    "open_session",
    "reply_after",
    "shared_delay_line",
    "subscribe_typed",
    "zenoh_config",
]

log = logging.getLogger(__name__)
M = TypeVar("M", bound=Message)


class BusError(Exception):
    """A Zenoh session could not be opened or configured."""


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A ``zenoh.Config`` for ``settings`` (mode, listen/connect endpoints, multicast scouting)."""
    conf = zenoh.Config()
    try:
        conf.insert_json5("mode", json.dumps(settings.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
            # Keep retrying a router or peer that is not up yet instead of failing at open.
            conf.insert_json5("connect/timeout_ms", "-1")
            conf.insert_json5("connect/exit_on_failure", "false")
    except zenoh.ZError as exc:
        raise BusError(f"bad zenoh settings {settings!r}: {exc}") from None
    return conf


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a Zenoh session (use it in a ``with`` block).

    Raises:
        BusError: Zenoh refused the configuration or could not listen.
    """
    try:
        return zenoh.open(zenoh_config(settings))
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot open zenoh session ({settings.mode}, listen={list(settings.listen)}, "
            f"connect={list(settings.connect)}): {exc}"
        ) from None


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and ``fleet run``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class DropCounter:
    """Counts payloads that failed to decode; logs the reason once per source key."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = 0
        self._logged: set[str] = set()

    @property
    def count(self) -> int:
        """Payloads dropped so far."""
        return self._count

    def drop(self, source: str, reason: str) -> None:
        """Record one dropped payload from ``source``."""
        with self._lock:
            self._count += 1
            first = source not in self._logged
            self._logged.add(source)
        if first:
            log.warning("dropped invalid payload on %s: %s", source, reason)


class DelayLine:
    """Runs callables at their due time (monotonic ns) on one background thread, in order.

    Jobs run in order of due time; jobs with equal due times run in the order they were
    scheduled, so a constant delay preserves the order of everything scheduled through one line.
    The queue is bounded: a job scheduled while ``max_pending`` are waiting is dropped and
    counted in :attr:`dropped`. The thread starts with the first job and is a daemon; a job that
    raises ``zenoh.ZError`` (e.g. its publisher was undeclared meanwhile) is logged and skipped.

    Args:
        max_pending: most jobs waiting at once.
        name: the thread's name.
    """

    def __init__(self, max_pending: int = 10_000, name: str = "zenoh-delay-line") -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {max_pending}")
        self.max_pending = max_pending
        self.name = name
        self.dropped = 0
        self._cond = threading.Condition()
        self._heap: list[tuple[int, int, Callable[[], None]]] = []
        self._order = itertools.count()
        self._thread: threading.Thread | None = None
        self._closed = False

    @property
    def pending(self) -> int:
        """Jobs waiting for their due time."""
        with self._cond:
            return len(self._heap)

    def schedule(self, due_ns: int, job: Callable[[], None]) -> bool:
        """Run ``job()`` on the line's thread at ``due_ns`` (``time.monotonic_ns`` clock).

        Returns:
            False when the job was dropped (queue full or line closed).
        """
        with self._cond:
            if self._closed or len(self._heap) >= self.max_pending:
                self.dropped += 1
                return False
            heapq.heappush(self._heap, (due_ns, next(self._order), job))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()
            self._cond.notify()
        return True

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop the thread; jobs not yet due are discarded (and counted as dropped)."""
        with self._cond:
            self._closed = True
            self.dropped += len(self._heap)
            self._heap.clear()
            self._cond.notify()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=timeout_s)

    def _run(self) -> None:
        while not self._closed:
            job = self._take()
            if job is None:
                continue
            try:
                job()
            except zenoh.ZError as exc:
                log.debug("%s: delayed job failed: %s", self.name, exc)

    def _take(self) -> Callable[[], None] | None:
        """The next due job; None after waiting (for a new job or the head's due time) or on close."""
        with self._cond:
            if self._closed:
                return None
            if not self._heap:
                self._cond.wait()
                return None
            wait_ns = self._heap[0][0] - time.monotonic_ns()
            if wait_ns > 0:
                self._cond.wait(wait_ns / 1e9)
                return None
            return heapq.heappop(self._heap)[2]


_shared_line: DelayLine | None = None
_shared_lock = threading.Lock()


def shared_delay_line() -> DelayLine:
    """The process-wide :class:`DelayLine` (created on first use) that delayed publishers share.

    Sharing one line keeps the order of messages across publishers (pose before sonar) too.
    """
    global _shared_line
    with _shared_lock:
        if _shared_line is None:
            _shared_line = DelayLine()
        return _shared_line


class TypedPublisher:
    """A declared publisher that encodes messages and counts what it sent.

    Args:
        session: an open Zenoh session.
        key: the key expression to publish on.
        express: express, real-time priority (samples) rather than batched data priority.
        delay_ns: link-delay emulation: each message is encoded at :meth:`put` and put on the
            wire ``delay_ns`` ns later (monotonic clock) by ``delay_line``, in order. 0 (the
            default) puts at once from the caller's thread.
        delay_line: the line that runs delayed puts; default :func:`shared_delay_line`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        express: bool = True,
        delay_ns: int = 0,
        delay_line: DelayLine | None = None,
    ) -> None:
        if delay_ns < 0:
            raise ValueError(f"delay_ns must be >= 0, got {delay_ns}")
        self._pub = session.declare_publisher(
            key,
            express=express,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA,
        )
        self.key = key
        self.delay_ns = int(delay_ns)
        self._line = (delay_line or shared_delay_line()) if self.delay_ns > 0 else None
        self._lock = threading.Lock()
        self._declared = True
        self.published = 0
        self.dropped_delayed = 0

    def put(self, msg: Message) -> None:
        """Publish ``msg`` (now, or ``delay_ns`` from now when delayed)."""
        payload = encode(msg)
        if self._line is None:
            self._pub.put(payload)
            self.published += 1
            return
        due = time.monotonic_ns() + self.delay_ns
        if not self._line.schedule(due, lambda: self._put_now(payload)):
            self.dropped_delayed += 1

    def _put_now(self, payload: bytes) -> None:
        """The delayed put, on the delay line's thread; a no-op once undeclared."""
        with self._lock:
            if not self._declared:
                return
            self._pub.put(payload)
            self.published += 1

    def undeclare(self) -> None:
        """Undeclare the publisher (delayed messages still pending are discarded)."""
        with self._lock:
            self._declared = False
            self._pub.undeclare()


def reply_after(
    query: zenoh.Query,
    key: str,
    payload: bytes,
    delay_ns: int = 0,
    delay_line: DelayLine | None = None,
) -> None:
    """Reply ``payload`` on ``key`` to ``query``, ``delay_ns`` ns from now (link-delay emulation).

    With ``delay_ns = 0`` it replies at once from the caller (the queryable's handler). Otherwise
    the reply, and the query's finalization (``query.drop()``), run on ``delay_line`` (default
    :func:`shared_delay_line`) at the due time, so the handler returns at once and Zenoh's
    callback thread is never blocked by the delay.
    """
    if delay_ns <= 0:
        query.reply(key, payload)
        return

    def job() -> None:
        try:
            query.reply(key, payload)
        finally:
            query.drop()

    (delay_line or shared_delay_line()).schedule(time.monotonic_ns() + delay_ns, job)


def subscribe_typed(
    session: zenoh.Session,
    key: str,
    cls: type[M],
    callback: Callable[[M, str], None],
    drops: DropCounter,
) -> zenoh.Subscriber:
    """Subscribe to ``key``; decoded ``cls`` messages go to ``callback(msg, key)``, bad ones to ``drops``."""

    def handler(sample: zenoh.Sample) -> None:
        source = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), cls)
        except SchemaError as exc:
            drops.drop(source, str(exc))
            return
        callback(msg, source)

    return session.declare_subscriber(key, handler)
