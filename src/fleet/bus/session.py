"""Zenoh sessions from :class:`~fleet.schemas.config.ZenohSettings` and typed pub/sub helpers.

Link-delay emulation (``fleet agent --link-delay-ms``): a :class:`TypedPublisher` built with
``delay_ns > 0`` encodes each message at :meth:`TypedPublisher.put` and hands the bytes to the
process-wide :class:`DelayLine`, whose one background thread puts them on the wire
``delay_ns`` later (monotonic clock), in order. ``delay_ns = 0`` puts directly, with no thread.
"""

from __future__ import annotations

import collections
import errno
import heapq
import itertools
import json
import logging
import os
import re
import socket
import ssl
import threading
import time
import typing
from collections.abc import Callable
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, TypeVar

import zenoh

from fleet.errors import FleetError
from fleet.schemas import keys
from fleet.schemas.errors import SchemaError
from fleet.signals import Stopped, poll_until

if TYPE_CHECKING:
    import numpy as np

    from fleet.schemas.messages import EStop, Message
    from fleet.schemas.security import TlsFiles

__all__ = [
    "CONNECT_WAIT_S",
    "PORT_RANGE_ENV",
    "BusError",
    "DelayLine",
    "DropCounter",
    "Listener",
    "SessionSettings",
    "TypedPublisher",
    "connected",
    "free_port",
    "open_failed",
    "open_session",
    "probe_endpoint",
    "reply_after",
    "shared_delay_line",
    "subscribe_typed",
    "unreachable_message",
    "wait_connected",
    "zenoh_config",
]

log = logging.getLogger(__name__)
# The message models (pydantic) and numpy are imported where they are used, not here: opening a
# session must not load them (``fleet estop`` puts its stop first, fleet/tools/estop.py).
M = TypeVar("M", bound="Message")


class BusError(FleetError):
    """A Zenoh session could not be opened or configured."""


class SessionSettings(Protocol):
    """What opening a session reads of its settings: the fields of
    :class:`fleet.schemas.config.ZenohSettings` (or of ``fleet estop``'s lighter
    :class:`fleet.tools.estop.PlainZenoh`, which must not load pydantic)."""

    @property
    def mode(self) -> str: ...
    @property
    def listen(self) -> tuple[str, ...]: ...
    @property
    def connect(self) -> tuple[str, ...]: ...
    @property
    def multicast_scouting(self) -> bool: ...
    @property
    def tls(self) -> TlsFiles | None: ...
    @property
    def lease_ms(self) -> int | None: ...


# How long a process waits for its router (or peers) before it says so (s).
CONNECT_WAIT_S = 3.0
# How often a wait that a stop may end looks at the stop (s).
_STOP_POLL_S = 0.05
# Attempts of a long-running client at reaching its router (about 35 days of 3 s attempts).
_MAX_ATTEMPTS = 1_000_000
# A long-running client repeats its complaint every this many times wait_s.
_NAG_EVERY = 10


def _tls_json(settings: SessionSettings) -> str | None:
    """The ``transport/link/tls`` section for ``settings.tls`` (mutual TLS), or None."""
    tls = settings.tls
    if tls is None:
        return None
    plain = [e for e in (*settings.listen, *settings.connect) if not e.startswith("tls/")]
    if plain:
        raise BusError(f"TLS is on ([security]): every endpoint must be tls/..., not {plain}")
    return json.dumps(
        {
            "root_ca_certificate": tls.ca,
            "enable_mtls": True,
            "verify_name_on_connect": tls.verify_name,
            "listen_certificate": tls.cert,
            "listen_private_key": tls.key,
            "connect_certificate": tls.cert,
            "connect_private_key": tls.key,
        }
    )


# Batches in each link's real-time queue (see zenoh_config).
_REAL_TIME_QUEUE = 16


def zenoh_config(
    settings: SessionSettings, *, connect_timeout_s: float | None = None
) -> zenoh.Config:
    """A ``zenoh.Config`` for ``settings`` (mode, listen/connect endpoints, multicast scouting,
    lease, mutual TLS).

    ``connect_timeout_s`` (s): how long ``zenoh.open`` tries the connect endpoints before it
    fails; None: it returns at once and keeps retrying in the background (a client then blocks in
    ``zenoh.open`` until its router answers; :func:`open_session` never passes None for one).

    Raises:
        BusError: Zenoh refused a setting, or TLS is on with a non-TLS endpoint.
    """
    conf = zenoh.Config()
    tls = _tls_json(settings)
    try:
        conf.insert_json5("mode", json.dumps(settings.mode))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
        if settings.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.lease_ms is not None:
            # Four keep-alives per lease, Zenoh's ratio, so one lost keep-alive does not end it.
            conf.insert_json5("transport/link/tx/lease", json.dumps(settings.lease_ms))
            conf.insert_json5("transport/link/tx/keep_alive", "4")
        if tls is not None:
            conf.insert_json5("transport/link/tls", tls)
        # Express samples (poses, sonar, commands) are one batch each, and Zenoh queues one
        # real-time batch per link by default: a router forwarding one 20 ms SIP slot's
        # samples of ten robots to the master dropped one sample in twenty (congestion
        # control DROP). Sixteen, Zenoh's largest, holds such a burst; a stalled link still
        # drops rather than blocking the sender.
        conf.insert_json5("transport/link/tx/queue/size/real_time", json.dumps(_REAL_TIME_QUEUE))
        if settings.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
            # Reconnect within about a second of a router restart (Zenoh's default backs off
            # to 4 s between attempts): robots stand still until their processes are back.
            conf.insert_json5(
                "connect/retry",
                json.dumps(
                    {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
                ),
            )
            if connect_timeout_s is None:
                # Keep retrying a router or peer that is not up yet instead of failing at open.
                conf.insert_json5("connect/timeout_ms", "-1")
                conf.insert_json5("connect/exit_on_failure", "false")
            else:
                conf.insert_json5("connect/timeout_ms", json.dumps(round(connect_timeout_s * 1e3)))
                conf.insert_json5("connect/exit_on_failure", "true")
    except zenoh.ZError as exc:
        raise BusError(f"bad zenoh settings {settings!r}: {exc}") from None
    return conf


class Listener(Enum):
    """What :func:`probe_endpoint` found at an endpoint."""

    NOBODY = "nobody"  # no TCP connection (refused, timed out, no route, unknown host)
    TLS = "tls"  # a TLS server
    MUTUAL_TLS = "mutual tls"  # a TLS server that refused a client without a certificate
    NOT_TLS = "not tls"  # someone accepts TCP connections but does not answer a TLS ClientHello
    UNKNOWN = "unknown"  # not a tcp/ or tls/ endpoint: not probed


# The probe's TCP connect and TLS handshake each wait at most this (s): a TLS server on a LAN
# answers a ClientHello within milliseconds; a plain-TCP Zenoh router never does.
_PROBE_S = 0.5


def _host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/`` or ``tls/`` endpoint (``tcp/[::1]:7447#iface=lo`` too)."""
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return None
    address = address.split("#", 1)[0].split("?", 1)[0]
    host, _, port = address.rpartition(":")
    if not port.isdigit() or not host:
        return None
    return host.strip("[]"), int(port)


def probe_endpoint(endpoint: str, timeout_s: float = _PROBE_S) -> Listener:
    """Who answers at ``endpoint`` (``tcp/HOST:PORT`` or ``tls/HOST:PORT``, the same socket):
    a TCP connect, then a TLS ClientHello that trusts any certificate and offers none.

    A secured ``fleet router`` (mutual TLS) completes the handshake and then refuses the missing
    client certificate (:attr:`Listener.MUTUAL_TLS`); a plain-TCP Zenoh router waits for a Zenoh
    handshake and never answers the ClientHello (:attr:`Listener.NOT_TLS`, after ``timeout_s``).
    Used only once a session has failed, so a healthy router never sees the probe.
    """
    target = _host_port(endpoint)
    if target is None:
        return Listener.UNKNOWN
    host, port = target
    try:
        raw = socket.create_connection((host, port), timeout=timeout_s)
    except OSError:
        return Listener.NOBODY
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    context.check_hostname = False
    context.verify_mode = ssl.CERT_NONE
    with raw, context.wrap_socket(raw, server_hostname=host, do_handshake_on_connect=False) as tls:
        tls.settimeout(timeout_s)
        try:
            tls.do_handshake()
        except ssl.SSLError as exc:
            return _alerted(exc) or Listener.NOT_TLS
        except OSError:  # a timeout or a reset: no TLS server does either to a ClientHello
            return Listener.NOT_TLS
        try:
            # TLS 1.3: a server that wants a client certificate says so after the handshake.
            tls.recv(1)
        except ssl.SSLError as exc:
            return _alerted(exc) or Listener.TLS
        except OSError:  # nothing more to say (a timeout) or gone: a TLS server all the same
            return Listener.TLS
    return Listener.TLS


def _alerted(exc: ssl.SSLError) -> Listener | None:
    """The listener a TLS alert from the server shows, or None if ``exc`` is no alert."""
    reason = str(exc.reason or "")
    if "CERTIFICATE_REQUIRED" in reason:
        return Listener.MUTUAL_TLS
    return Listener.TLS if "ALERT" in reason else None


def _listener_hint(settings: SessionSettings, endpoint: str) -> str | None:
    """What to say instead of "no router" when someone listens at ``endpoint`` in the other
    transport (a TLS-only router for a plain client, a plain one for a TLS client), else None."""
    found = probe_endpoint(endpoint)
    if settings.tls is None and found in (Listener.TLS, Listener.MUTUAL_TLS):
        mutual = " (mutual TLS)" if found is Listener.MUTUAL_TLS else ""
        return (
            f"a Zenoh router answers at {endpoint} but not in plain TCP: it is TLS-only"
            f"{mutual}; pass --config FLEET.toml with its [security] section"
        )
    if settings.tls is not None and found is Listener.NOT_TLS:
        return (
            f"something listens at {endpoint} but does not answer in TLS: a router without "
            "[security]? This process's config has [security], so the router must run with it "
            "too (fleet router --config FLEET.toml)"
        )
    return None


def unreachable_message(
    settings: SessionSettings, wait_s: float, stop: threading.Event | None = None
) -> str:
    """What a process that reached nobody says: the endpoints, and to start ``fleet router``;
    or, when a router listens there in the other transport (:func:`probe_endpoint`), that.

    Call it once the session has failed: it probes the connect endpoints (a TCP connect and a
    TLS ClientHello each, at most 2 s), none once ``stop`` is set.
    """
    for endpoint in settings.connect:
        if stop is not None and stop.is_set():
            break
        hint = _listener_hint(settings, endpoint)
        if hint is not None:
            return hint
    what = "router" if settings.mode == "client" else "router or peer"
    tls = (
        " and that it accepts this process's certificate (same fleet CA)"
        if settings.tls is not None
        else ""
    )
    return (
        f"no Zenoh {what} reachable at {', '.join(settings.connect)} after {wait_s:g} s: "
        f"start `fleet router` there (or check the address{tls})"
    )


def connected(session: zenoh.Session) -> bool:
    """True when ``session`` has at least one router or peer (``session.info``)."""
    info = session.info
    return any(True for _ in info.routers_zid()) or any(True for _ in info.peers_zid())


def wait_connected(
    session: zenoh.Session, timeout_s: float, stop: threading.Event | None = None
) -> bool:
    """Whether ``session`` reaches a router or peer within ``timeout_s`` (s); False at once when
    ``stop`` is set."""
    return poll_until(lambda: connected(session), timeout_s, stop)


# Zenoh's "Can not create a new TCP listener bound to tcp/H:P: [H:P: Address already in use
# (os error 98) at <rust source>] at <rust source>": the endpoint and the OS error.
_LISTEN_FAILED = re.compile(r"bound to (?P<endpoint>\S+): \[.*?\(os error (?P<errno>\d+)\)")
_RUST_SOURCE = re.compile(r" at /\S+?\.rs:\d+\.?")


def open_failed(what: str, exc: zenoh.ZError) -> str:
    """One line for Zenoh's refusal to open a session: the endpoint it could not listen on and
    why ("cannot listen on tcp/0.0.0.0:7447: address in use"), else ``what: `` and Zenoh's own
    text without its source paths."""
    text = str(exc)
    found = _LISTEN_FAILED.search(text)
    if found is not None:
        code = int(found["errno"])
        why = "address in use" if code == errno.EADDRINUSE else os.strerror(code).lower()
        return f"cannot listen on {found['endpoint']}: {why}"
    return f"{what}: {_RUST_SOURCE.sub('', text)}"


def _open(conf: zenoh.Config, settings: SessionSettings) -> zenoh.Session:
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        what = (
            f"cannot open zenoh session ({settings.mode}, listen={list(settings.listen)}, "
            f"connect={list(settings.connect)})"
        )
        raise BusError(open_failed(what, exc)) from None


def open_session(
    settings: SessionSettings,
    *,
    wait_s: float = CONNECT_WAIT_S,
    retry: bool = True,
    stop: threading.Event | None = None,
) -> zenoh.Session:
    """Open a Zenoh session (use it in a ``with`` block) that has reached someone.

    A client tries its router for ``wait_s`` (s). If nobody answers, it says so loudly (the
    endpoints and "start `fleet router`", :func:`unreachable_message`): with ``retry`` (the
    long-running processes: agent, master, sim, record, view) it logs that as an error and keeps
    trying, ``wait_s`` per attempt, repeating the complaint every 10 attempts; without (the
    one-shot tools) it raises. A peer with connect
    endpoints opens at once and keeps retrying in the background; it complains (or, without
    ``retry``, raises) when it has no router or peer after ``wait_s``. A router, or a peer that
    only listens, is not checked. Once open, a client whose router goes away reconnects by
    itself.

    ``stop`` (a :class:`fleet.signals.StopEvent` from ``stop_on_signals``): once set, the attempt
    under way is given up at once (within 50 ms), none follows, and
    :class:`fleet.signals.Stopped` is raised.

    Raises:
        BusError: Zenoh refused the configuration or could not listen; or, without ``retry``,
            nobody was reachable.
        Stopped: ``stop`` was set before a session was open.
    """
    if settings.mode == "client" and settings.connect:
        return _open_client(settings, wait_s=wait_s, retry=retry, stop=stop)
    _check_stop(stop)
    session = _open(zenoh_config(settings), settings)
    if settings.connect and settings.mode == "peer" and not wait_connected(session, wait_s, stop):
        if stop is not None and stop.is_set():
            session.close()
            _check_stop(stop)
        message = unreachable_message(settings, wait_s, stop)
        if not retry:
            session.close()
            raise BusError(message)
        log.error("%s; retrying in the background", message)
    return session


def _check_stop(stop: threading.Event | None) -> None:
    if stop is not None and stop.is_set():
        raise Stopped(getattr(stop, "signum", None))


def _open_client(
    settings: SessionSettings, *, wait_s: float, retry: bool, stop: threading.Event | None
) -> zenoh.Session:
    # Whole attempts of wait_s: a handshake over a slow link (VPN, busy Wi-Fi, TLS) needs the
    # time. A stop is seen at once all the same: each attempt runs off this thread.
    for attempt in range(_MAX_ATTEMPTS if retry else 1):
        _check_stop(stop)
        try:
            session = _open_interruptibly(zenoh_config(settings, connect_timeout_s=wait_s), stop)
        except zenoh.ZError as exc:
            if "connect" not in str(exc).lower():
                what = f"cannot open zenoh session (client, connect={list(settings.connect)})"
                raise BusError(open_failed(what, exc)) from None
            if not retry:
                raise BusError(unreachable_message(settings, wait_s, stop)) from None
            if attempt % _NAG_EVERY == 0:
                log.error(
                    "%s; retrying until it is up", unreachable_message(settings, wait_s, stop)
                )
            continue
        if attempt > 0:
            log.warning("reached the Zenoh router at %s", ", ".join(settings.connect))
        return session
    raise BusError(unreachable_message(settings, wait_s, stop))


# Attempts at zenoh.open given up on a stop, which may still be running on their threads.
_abandoned: set[threading.Thread] = set()
_abandoned_lock = threading.Lock()


def opening_abandoned() -> bool:
    """Whether an attempt at ``zenoh.open`` that a stop gave up is still running. If the
    interpreter finalizes meanwhile and the attempt then returns, its thread is torn down
    (``pthread_exit``) inside zenoh's Rust frames, which aborts the process (SIGABRT, "FATAL:
    exception not rethrown"): ``fleet.cli.entry`` then exits at once instead."""
    with _abandoned_lock:
        _abandoned.difference_update([t for t in _abandoned if not t.is_alive()])
        return bool(_abandoned)


def _open_interruptibly(conf: zenoh.Config, stop: threading.Event | None) -> zenoh.Session:
    """``zenoh.open(conf)``, given up (:class:`Stopped`) as soon as ``stop`` is set.

    The attempt runs on a thread of its own, as ``zenoh.open`` cannot be interrupted; a session
    it opens after the stop is closed there. ``conf`` bounds the attempt (its connect timeout).

    Raises:
        zenoh.ZError: the attempt failed.
        Stopped: ``stop`` was set first.
    """
    if stop is None:
        return zenoh.open(conf)
    lock = threading.Lock()
    done = threading.Event()
    outcome: list[zenoh.Session | zenoh.ZError] = []
    abandoned = False

    def attempt() -> None:
        try:
            result: zenoh.Session | zenoh.ZError = zenoh.open(conf)
        except zenoh.ZError as exc:
            result = exc
        with lock:
            if abandoned:
                if isinstance(result, zenoh.Session):
                    result.close()
                return
            outcome.append(result)
            done.set()

    thread = threading.Thread(target=attempt, name="zenoh-open", daemon=True)
    thread.start()
    while not done.wait(_STOP_POLL_S):
        if stop.is_set():
            with lock:
                abandoned = not done.is_set()
            if abandoned:
                with _abandoned_lock:
                    _abandoned.add(thread)
                raise Stopped(getattr(stop, "signum", None))
    result = outcome[0]
    if isinstance(result, zenoh.ZError):
        raise result
    return result


# The ports this process handed out lately (bounded): never handed out twice in a row.
_handed_order: collections.deque[int] = collections.deque(maxlen=256)
_handed: set[int] = set()
_handed_lock = threading.Lock()


def _ephemeral_low(default: int = 32_768) -> int:
    """The lowest port the kernel hands out to outgoing connections (Linux's range)."""
    try:
        text = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text(encoding="ascii")
        return int(text.split()[0])
    except (OSError, ValueError, IndexError):
        return default


# Where fleet run and the tests draw their ports from: "LOW-HIGH" (inclusive), e.g. to keep a
# fleet inside a firewall's opening or two test workers apart.
PORT_RANGE_ENV = "FLEET_PORT_RANGE"


def _port_range(n: int) -> tuple[int, int]:
    """The half-open range [low, high) that ports are drawn from: $FLEET_PORT_RANGE, else from
    20000 to the kernel's ephemeral range (or to 60000 when that leaves too little)."""
    text = os.environ.get(PORT_RANGE_ENV, "").strip()
    if not text:
        low, ephemeral = 20_000, _ephemeral_low()
        return low, ephemeral if ephemeral - low > 10 * n else 60_000
    lo_text, sep, hi_text = text.partition("-")
    try:
        low, high = int(lo_text), int(hi_text) + 1
    except ValueError:
        low = high = 0
    if not sep or not 1024 <= low < high <= 65_536 or high - low < n:
        raise BusError(
            f"{PORT_RANGE_ENV}={text!r}: must be LOW-HIGH with 1024 <= LOW < HIGH <= 65535 "
            f"and room for {n} ports"
        )
    return low, high


def free_port_block(n: int, rng: np.random.Generator | None = None, attempts: int = 1000) -> int:
    """A base port b such that b .. b+n-1 were all free on 127.0.0.1 a moment ago.

    The block lies below the kernel's ephemeral range when it can: whoever binds it does so a
    moment (or seconds) later, and meanwhile outgoing connections take ephemeral ports, which
    could take a port handed out from that range. ``$FLEET_PORT_RANGE`` (``LOW-HIGH``) sets
    the range instead.

    Raises:
        BusError: no such block found.
    """
    if rng is None:
        import numpy as np

        rng = np.random.default_rng()
    low, high = _port_range(n)
    for _ in range(attempts):
        base = int(rng.integers(low, high - n + 1))
        ports = range(base, base + n)
        with _handed_lock:
            # A port handed out here is not bound yet, so the check below would pass it again.
            if any(p in _handed for p in ports):
                continue
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        with _handed_lock:
            for p in ports:
                if len(_handed_order) == _handed_order.maxlen:
                    _handed.discard(_handed_order[0])
                _handed_order.append(p)
                _handed.add(p)
        return base
    raise BusError(f"no block of {n} free TCP ports found on 127.0.0.1")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (for tests and ``fleet run``), below
    the ephemeral range (see :func:`free_port_block`)."""
    return free_port_block(1)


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
        """The next due job; None after a wait (for a new job or the head's due time) or closed."""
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


def _is_flat(annotation: object) -> bool:
    """No pydantic model anywhere in ``annotation`` (a field's type, with its arguments)."""
    from pydantic import BaseModel

    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return False
    return all(_is_flat(arg) for arg in typing.get_args(annotation))


_FLAT: dict[type, bool] = {}


def _encoder() -> Callable[[Message], bytes]:
    """:func:`fleet.schemas.messages.encode`, the same bytes, without ``model_dump`` for a
    message whose fields hold no nested model (Pose, SonarScan, VelocityCommand, ...): its
    validated ``__dict__`` packs as the dump would (tuples and lists as arrays, a ``StrEnum``
    as its string), in half the time; other messages go through ``encode``."""
    from fleet.schemas.messages import encode
    from fleet.schemas.wire import pack_map

    def fast(msg: Message) -> bytes:
        cls = type(msg)
        flat = _FLAT.get(cls)
        if flat is None:
            # Nothing that model_dump would add or change: computed fields, serializers.
            decorators = cls.__pydantic_decorators__
            flat = _FLAT[cls] = (
                all(_is_flat(f.annotation) for f in cls.model_fields.values())
                and not cls.model_computed_fields
                and not decorators.field_serializers
                and not decorators.model_serializers
            )
        if not flat:
            return encode(msg)
        body: dict[str, object] = {"schema": msg.schema_name, "version": msg.schema_version}
        body.update(msg.__dict__)
        return pack_map(body)

    return fast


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

    Samples are dropped rather than queued when the session's queue is full (congestion control
    DROP: a newer one follows); ``put(..., must_arrive=True)`` waits for room instead, for what
    nothing follows (a final stop, a stand-down notice).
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
        self._encode = _encoder()
        self._session = session
        self._express = express
        self._priority = zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA
        self._pub = session.declare_publisher(
            key,
            express=express,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=self._priority,
        )
        self.key = key
        self.delay_ns = int(delay_ns)
        self._line = (delay_line or shared_delay_line()) if self.delay_ns > 0 else None
        self._lock = threading.Lock()
        self._declared = True
        self.published = 0
        self.dropped_delayed = 0

    def put(self, msg: Message, *, must_arrive: bool = False) -> None:
        """Publish ``msg`` (now, or ``delay_ns`` from now when delayed); once undeclared (from
        any thread), a no-op. ``must_arrive``: wait for room in a full queue, never drop."""
        payload = self._encode(msg)
        if self._line is None:
            self._put_now(payload, must_arrive)
            return
        due = time.monotonic_ns() + self.delay_ns
        if not self._line.schedule(due, lambda: self._put_now(payload, must_arrive)):
            self.dropped_delayed += 1

    def _put_now(self, payload: bytes, must_arrive: bool = False) -> None:
        """Put ``payload`` on the wire; a no-op once undeclared.

        Under the lock: zenoh-python's publisher refuses to be undeclared while another thread
        is in its ``put`` (``RuntimeError: Already borrowed``), and a put after undeclare fails.
        """
        with self._lock:
            if not self._declared:
                return
            if must_arrive:
                # Same key, priority and express flag as the publisher's: one queue, in order.
                self._session.put(
                    self.key,
                    payload,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=self._priority,
                    express=self._express,
                )
            else:
                self._pub.put(payload)
            self.published += 1

    def undeclare(self) -> None:
        """Undeclare the publisher (delayed messages still pending are discarded); once only."""
        with self._lock:
            if not self._declared:
                return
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
    *,
    skip_repeats: bool = False,
    direct: bool = False,
) -> zenoh.Subscriber:
    """Subscribe to ``key``; decoded ``cls`` messages go to ``callback(msg, key)``,
    bad ones to ``drops``.

    ``direct``: the callback runs on Zenoh's network thread that received the sample, not on
    a Python thread of this subscriber's own (zenoh-python's default): no thread hand-off per
    sample, and samples that came in one order over one link are handled in that order, across
    subscribers too. For callbacks that never wait on Zenoh (no query, no blocking put).

    ``skip_repeats``: a payload byte for byte the same as the previous one on its key is
    neither decoded nor handed on (for an idempotent ``callback`` of a message resent
    unchanged, as goals are at 2 Hz: every agent hears every robot's); one payload per key
    is kept."""
    from fleet.schemas.messages import decode

    last: dict[str, bytes] = {}

    def handler(sample: zenoh.Sample) -> None:
        source = str(sample.key_expr)
        data = sample.payload.to_bytes()
        if skip_repeats and last.get(source) == data:
            return
        try:
            msg = decode(data, cls)
        except SchemaError as exc:
            drops.drop(source, str(exc))  # every bad payload counted: none is kept to skip
            return
        if skip_repeats:
            last[source] = data
        callback(msg, source)

    return session.declare_subscriber(key, zenoh.handlers.Callback(handler, indirect=not direct))


def query_typed(
    session: zenoh.Session,
    selector: str,
    cls: type[M],
    timeout_s: float,
    drops: Callable[[str, str], None],
) -> list[tuple[M, str]]:
    """``session.get(selector)``: every reply decoded as ``cls``, with its key, within
    ``timeout_s`` (s); error replies are skipped and undecodable ones go to ``drops(key, reason)``.

    Every replier's answer is kept (no consolidation: Zenoh's default keeps one reply per key,
    which would hide all but one holder of a latch or a goal).

    Raises:
        BusError: Zenoh refused the query (e.g. the session is closing).
    """
    from fleet.schemas.messages import decode

    try:
        replies = list(
            session.get(selector, timeout=timeout_s, consolidation=zenoh.ConsolidationMode.NONE)
        )
    except zenoh.ZError as exc:
        raise BusError(f"query {selector} failed: {exc}") from None
    out: list[tuple[M, str]] = []
    for reply in replies:
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        try:
            out.append((decode(reply.ok.payload.to_bytes(), cls), key))
        except SchemaError as exc:
            drops(key, str(exc))
    return out


def subscribe_estop(
    session: zenoh.Session,
    fleet: str,
    callback: Callable[[EStop], None],
    drops: Callable[[str, str], None],
) -> list[zenoh.Subscriber]:
    """Subscribe to the fleet's e-stop: engaging on ``keys.estop``, releasing on
    ``keys.estop_release`` (operators only, by the router's ACL). ``callback(msg)`` gets only an
    engage from the first key and a release from the second; anything else (a release on the
    engage key, which any fleet certificate may publish) goes to ``drops(key, reason)``."""
    from fleet.schemas.messages import EStop, decode

    release_key = keys.estop_release(fleet)

    def handler(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = decode(sample.payload.to_bytes(), EStop)
        except SchemaError as exc:
            drops(key, str(exc))
            return
        if msg.engaged == (key == release_key):
            drops(key, f"e-stop engaged={msg.engaged} does not belong on {key}")
            return
        callback(msg)

    return [session.declare_subscriber(k, handler) for k in (keys.estop(fleet), release_key)]
