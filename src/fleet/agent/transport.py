"""Byte pipes to a robot: TCP (MobileSim, AMRISim, ``fleet sim``) and serial (a real Pioneer).

:class:`TcpTransport` and :class:`SerialTransport` (pyserial) both have ``write(bytes)``,
``read(timeout_s) -> bytes`` (``b""`` on timeout), ``read_available()``, ``close()`` and a
``name`` for messages (:class:`Transport`; a serial port also changes its bit rate,
:class:`BaudTransport`). :func:`parse_link` turns ``"tcp:HOST:PORT"`` or
``"serial:/dev/ttyUSB0[@BAUD]"`` into a :class:`LinkSpec` whose ``open`` is a transport factory
for :class:`~fleet.agent.link.ArcosClient`. ``"ros2:/robot1"`` is a ROS 2 robot: its transport
(:class:`fleet.ros2.link.Ros2Transport`, imported only then, as rclpy is an optional extra) is
the robot's ARCOS side emulated over its ``odom``, range and ``cmd_vel`` topics, so the client
and every safety rule run unchanged. Every failure is an
:class:`~fleet.agent.errors.AgentError` naming the device or host.
"""

from __future__ import annotations

import contextlib
import logging
import re
import select
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import serial

from fleet.agent.errors import AgentError
from fleet.control.models import RobotModel
from fleet.errors import FleetError

__all__ = [
    "BaudTransport",
    "LinkSpec",
    "ReadableTransport",
    "SerialTransport",
    "TcpTransport",
    "Transport",
    "parse_link",
]

_log = logging.getLogger(__name__)


@runtime_checkable
class Transport(Protocol):
    """A byte pipe to a robot."""

    @property
    def name(self) -> str:
        """The device path or host:port, for messages."""
        ...

    def write(self, data: bytes) -> None:
        """Send all bytes; raise AgentError on failure."""
        ...

    def read(self, timeout_s: float) -> bytes:
        """Up to a few hundred bytes, waiting at most timeout_s (s); ``b""`` on timeout.

        Raises AgentError on end of stream or a device error.
        """
        ...

    def close(self) -> None:
        """Release the device; idempotent, never raises."""
        ...


@runtime_checkable
class ReadableTransport(Transport, Protocol):
    """A transport that also hands out what it holds without waiting."""

    def read_available(self) -> bytes:
        """The bytes already received (``b""`` if none)."""
        ...


@runtime_checkable
class BaudTransport(Transport, Protocol):
    """A transport whose bit rate can change (a serial port)."""

    @property
    def baud(self) -> int:
        """Current bit rate (bit/s)."""
        ...

    def set_baud(self, baud: int) -> None:
        """Change the bit rate (bit/s) after pending output has gone out."""
        ...


class TcpTransport:
    """A TCP connection (MobileSim/AMRISim: first robot on port 8101, the next 8102, ...)."""

    def __init__(
        self, host: str, port: int, connect_timeout_s: float = 3.0, write_timeout_s: float = 2.0
    ) -> None:
        """Connect to host:port.

        Raises:
            AgentError: the connection could not be made (the text names host:port).
        """
        self._name = f"{host}:{port}"
        try:
            self._sock: socket.socket | None = socket.create_connection(
                (host, port), timeout=connect_timeout_s
            )
            self._sock.settimeout(write_timeout_s)
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError as exc:
            raise AgentError(f"cannot connect to {self._name}: {exc}") from exc

    @property
    def name(self) -> str:
        """``host:port``."""
        return self._name

    def _socket(self) -> socket.socket:
        if self._sock is None:
            raise AgentError(f"link {self._name} is closed")
        return self._sock

    def write(self, data: bytes) -> None:
        """Send all bytes; AgentError on failure."""
        try:
            self._socket().sendall(data)
        except OSError as exc:
            raise AgentError(f"write to {self._name} failed: {exc}") from exc

    def read(self, timeout_s: float) -> bytes:
        """Bytes available within timeout_s (s), ``b""`` on timeout; AgentError on EOF."""
        sock = self._socket()
        try:
            ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
            if not ready:
                return b""
            data = sock.recv(4096)
        except (OSError, ValueError) as exc:
            raise AgentError(f"read from {self._name} failed: {exc}") from exc
        if not data:
            raise AgentError(f"connection closed by {self._name}")
        return data

    def read_available(self) -> bytes:
        """The bytes already received, without waiting (``b""`` if none); AgentError on EOF."""
        return self.read(0.0)

    def close(self) -> None:
        """Close the socket; idempotent."""
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            sock.close()


class SerialTransport:
    """A serial port through pyserial, 8N1, starting at ``baud`` (a Pioneer starts at 9600)."""

    _POLL_S = 0.02

    def __init__(self, port: str, baud: int = 9600, write_timeout_s: float = 2.0) -> None:
        """Open the port.

        Raises:
            AgentError: the port could not be opened (the text names it).
        """
        self._name = port
        try:
            self._ser: serial.Serial | None = serial.Serial(
                port=port,
                baudrate=baud,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=self._POLL_S,
                write_timeout=write_timeout_s,
                exclusive=True,
            )
        except (serial.SerialException, OSError, ValueError) as exc:
            raise AgentError(f"cannot open serial port {port}: {exc}") from exc

    @property
    def name(self) -> str:
        """The device path."""
        return self._name

    @property
    def baud(self) -> int:
        """Current bit rate (bit/s)."""
        return int(self._port().baudrate)

    def _port(self) -> serial.Serial:
        if self._ser is None:
            raise AgentError(f"serial port {self._name} is closed")
        return self._ser

    def set_baud(self, baud: int) -> None:
        """Wait for pending output, then switch to ``baud`` (bit/s)."""
        ser = self._port()
        try:
            ser.flush()
            ser.baudrate = baud
        except (serial.SerialException, OSError, ValueError) as exc:
            raise AgentError(f"cannot set {self._name} to {baud} baud: {exc}") from exc

    def write(self, data: bytes) -> None:
        """Send all bytes; AgentError on failure or write timeout."""
        try:
            self._port().write(data)
        except (serial.SerialException, OSError) as exc:
            raise AgentError(f"write to {self._name} failed: {exc}") from exc

    def read(self, timeout_s: float) -> bytes:
        """Bytes available within timeout_s (s, 20 ms granularity), ``b""`` on timeout."""
        ser = self._port()
        deadline = time.monotonic() + max(0.0, timeout_s)
        try:
            while True:
                waiting = ser.in_waiting
                if waiting:
                    return ser.read(waiting)
                first = ser.read(1)  # waits up to _POLL_S
                if first:
                    more = ser.in_waiting
                    return first + ser.read(more) if more else first
                if time.monotonic() >= deadline:
                    return b""
        except (serial.SerialException, OSError) as exc:
            raise AgentError(f"read from {self._name} failed: {exc}") from exc

    def read_available(self) -> bytes:
        """The bytes already received, without waiting (``b""`` if none)."""
        ser = self._port()
        try:
            waiting = ser.in_waiting
            return ser.read(waiting) if waiting else b""
        except (serial.SerialException, OSError) as exc:
            raise AgentError(f"read from {self._name} failed: {exc}") from exc

    def close(self) -> None:
        """Close the port; idempotent."""
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError) as exc:
                _log.debug("closing %s: %s", self._name, exc)


@contextlib.contextmanager
def _as_agent_error() -> Iterator[None]:
    """Another package's ``FleetError`` as the ``AgentError`` every transport raises."""
    try:
        yield
    except FleetError as exc:
        raise AgentError(str(exc)) from None


class _AgentErrors:
    """A transport of another package (the ``ros2:`` link) whose errors (``FleetError``) the
    client gets as the ``AgentError`` every transport raises."""

    def __init__(self, inner: ReadableTransport) -> None:
        self._inner = inner

    @property
    def name(self) -> str:
        """The inner transport's name."""
        return self._inner.name

    def write(self, data: bytes) -> None:
        """As the inner transport's, its failure an AgentError."""
        with _as_agent_error():
            self._inner.write(data)

    def read(self, timeout_s: float) -> bytes:
        """As the inner transport's, its failure an AgentError."""
        with _as_agent_error():
            return self._inner.read(timeout_s)

    def read_available(self) -> bytes:
        """As the inner transport's, its failure an AgentError."""
        with _as_agent_error():
            return self._inner.read_available()

    def close(self) -> None:
        """Close the inner transport."""
        self._inner.close()


@dataclass(frozen=True)
class LinkSpec:
    """A parsed link spec; :meth:`open` is a transport factory for :class:`ArcosClient`.

    Attributes:
        kind: "tcp", "serial" or "ros2".
        address: host name/address (tcp), device path (serial) or ROS 2 namespace (ros2).
        port: TCP port (tcp only; 0 otherwise).
        baud: initial bit rate for serial (bit/s; 9600 unless given as ``@BAUD``).
        model: a ros2 robot's model (its emulated ARCOS side announces it; the agent sets it
            from the scenario); None otherwise.
    """

    kind: Literal["tcp", "serial", "ros2"]
    address: str
    port: int = 0
    baud: int = 9600
    model: RobotModel | None = field(default=None, compare=False)

    @property
    def name(self) -> str:
        """``host:port``, the device path or the namespace."""
        return f"{self.address}:{self.port}" if self.kind == "tcp" else self.address

    def __str__(self) -> str:
        return f"{self.kind}:{self.name}" + (f"@{self.baud}" if self.kind == "serial" else "")

    def open(self) -> Transport:
        """Open a new transport; AgentError when the device or host does not answer."""
        if self.kind == "tcp":
            return TcpTransport(self.address, self.port)
        if self.kind == "serial":
            return SerialTransport(self.address, self.baud)
        if self.model is None:
            raise AgentError(f"link {self}: the robot's model is not known (not in the scenario)")
        try:
            from fleet.ros2.link import Ros2Transport  # rclpy: only for a robot on ROS 2
        except ImportError as exc:
            raise AgentError(
                f"link {self} needs the ROS 2 extra (pip install 'fleet[ros2]'): {exc}"
            ) from None
        with _as_agent_error():
            return _AgentErrors(Ros2Transport(self.address, self.model))


# A ROS 2 namespace: absolute, names of letters, digits and underscores (no leading digit).
_ROS2_RE = re.compile(r"^ros2:(?P<ns>(?:/[A-Za-z_][A-Za-z0-9_]*)+)$")
_TCP_RE = re.compile(r"^tcp:(?:\[(?P<v6>[^\]]+)\]|(?P<host>[^:\[\]]+)):(?P<port>\d+)$")
_SERIAL_RE = re.compile(r"^serial:(?P<path>[^@]+?)(?:@(?P<baud>\d+))?$")


def parse_link(spec: str) -> LinkSpec:
    """Parse ``"tcp:HOST:PORT"`` (``"tcp:[::1]:8101"`` for IPv6), ``"serial:PATH[@BAUD]"`` or
    ``"ros2:/NAMESPACE"``.

    Raises:
        AgentError: the spec does not match either form, or the port/baud is out of range.
    """
    text = spec.strip()
    m = _TCP_RE.match(text)
    if m:
        port = int(m["port"])
        if not 1 <= port <= 65535:
            raise AgentError(f"bad link {spec!r}: TCP port {port} is outside 1..65535")
        return LinkSpec("tcp", m["v6"] or m["host"], port)
    m = _SERIAL_RE.match(text)
    if m:
        baud = int(m["baud"]) if m["baud"] else 9600
        if baud <= 0:
            raise AgentError(f"bad link {spec!r}: baud must be positive")
        return LinkSpec("serial", m["path"], 0, baud)
    m = _ROS2_RE.match(text)
    if m:
        return LinkSpec("ros2", m["ns"])
    raise AgentError(
        f"bad link {spec!r}: expected 'tcp:HOST:PORT', 'serial:/dev/ttyX[@BAUD]' or "
        "'ros2:/NAMESPACE'"
    )
