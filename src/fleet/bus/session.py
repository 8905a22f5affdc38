"""Zenoh sessions from :class:`~fleet.schemas.config.ZenohSettings` and typed pub/sub helpers."""

from __future__ import annotations

import json
import logging
import socket
import threading
from collections.abc import Callable
from typing import TypeVar

import zenoh

from fleet.schemas.config import ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import Message, decode, encode

__all__ = [
    "BusError",
    "DropCounter",
    "TypedPublisher",
    "free_port",
    "open_session",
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


class TypedPublisher:
    """A declared publisher that encodes messages and counts what it sent."""

    def __init__(self, session: zenoh.Session, key: str, *, express: bool = True) -> None:
        self._pub = session.declare_publisher(
            key,
            express=express,
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME if express else zenoh.Priority.DATA,
        )
        self.key = key
        self.published = 0

    def put(self, msg: Message) -> None:
        """Publish ``msg``."""
        self._pub.put(encode(msg))
        self.published += 1

    def undeclare(self) -> None:
        """Undeclare the publisher."""
        self._pub.undeclare()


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
