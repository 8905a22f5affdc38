"""The robot link: an ARCOS client for a Pioneer over a serial port, or MobileSim/AMRISim over TCP.

:class:`ArcosClient` speaks ARCOS over a transport of :mod:`fleet.agent.transport` (TCP or
serial, opened by a :class:`~fleet.agent.transport.LinkSpec`): the SYNC0/1/2 handshake, OPEN,
CONFIG (the robot's own limits, ceilings and current maxima, placeholders such as AMRISim's
9999 taken as unknown: :func:`config_limits`; its sonar rings; SETV/SETRV/SETA/SETRA then set
to the model's limits, never above the robot's), (serial) HOSTBAUD, ENABLE, SONAR; SIPs as
:class:`RobotSample` in SI units with odometry rollover; a :class:`SonarBank` of the latest
range and age of every disc; velocity commands and the keepalive that keeps the robot's 2 s
watchdog from tripping; dead-link detection; an idempotent :meth:`ArcosClient.close`.

The client does blocking I/O with timeouts and starts no threads. One thread reads
(:meth:`ArcosClient.read_sip`); any thread may send commands: writes are serialised by a
lock. All firmware units stay in :mod:`fleet.schemas.arcos`; this module speaks SI.
Every failure is an :class:`~fleet.agent.errors.AgentError` naming the link.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fleet.agent.errors import AgentError
from fleet.agent.transport import BaudTransport, Transport
from fleet.control.errors import ControlError
from fleet.control.governor import covered_speed_m_s
from fleet.control.models import RobotLimits, RobotModel, arcos_factors, get_model
from fleet.control.safety_filter import FootprintFilter
from fleet.control.scenario import ModelView
from fleet.schemas import arcos
from fleet.schemas.arcos import Command, ConversionFactors, Rollover, StreamParser
from fleet.schemas.errors import SchemaError

__all__ = ["ArcosClient", "RobotSample", "SonarBank", "config_limits"]

_log = logging.getLogger(__name__)

_NS = 1_000_000_000
# While connecting, a read waits at most this (s) before it looks at the caller's stop again.
_ABORT_POLL_S = 0.1

# --------------------------------------------------------------------------- samples


@dataclass(frozen=True)
class RobotSample:
    """One SIP in SI units.

    Attributes:
        t_ns: time.monotonic_ns() when the SIP was parsed.
        x_m, y_m: odometry position (m), rollover-accumulated since the connection's first
            SIP (AMRISim and a freshly SETO'd robot start at 0).
        theta_rad: odometry heading (rad, counter-clockwise), wrapped to (-pi, pi].
        v_m_s: translational speed (m/s).
        omega_rad_s: rotational speed (rad/s, + counter-clockwise).
        left_m_s, right_m_s: wheel speeds (m/s).
        left_stalled, right_stalled: motor stall flags.
        front_bumpers, rear_bumpers: 7-bit bumper masks.
        motors_enabled: FLAGS bit 0.
        moving: SIP type 0x33.
        battery_v: battery voltage (V).
        sonar_m: disc number -> range (m) for the discs fired since the previous SIP.
        superseded: older SIPs that arrived in the same burst as this one and were folded
            into the odometry but not handed out (0 normally; > 0 after the reader stalled).
        gap_s: time since the previous SIP handed out (s), 0 for a connection's first.
    """

    t_ns: int
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    left_m_s: float
    right_m_s: float
    left_stalled: bool
    right_stalled: bool
    front_bumpers: int
    rear_bumpers: int
    motors_enabled: bool
    moving: bool
    battery_v: float
    sonar_m: dict[int, float]
    superseded: int = 0
    gap_s: float = 0.0

    @property
    def stalled(self) -> bool:
        """Either motor stalled."""
        return self.left_stalled or self.right_stalled

    @property
    def bumped(self) -> bool:
        """Any front or rear bumper pressed."""
        return bool(self.front_bumpers or self.rear_bumpers)

    @property
    def in_contact(self) -> bool:
        """A stall or a bumper: the robot is touching something."""
        return self.stalled or self.bumped


class SonarBank:
    """The latest range (m) of every sonar disc and when it was read (monotonic ns).

    Discs never read report ``max_range_m`` and an infinite age. Thread-safe.
    """

    def __init__(self, n_discs: int, max_range_m: float) -> None:
        self._lock = threading.Lock()
        self._max = float(max_range_m)
        self._range_m = np.full(n_discs, self._max, dtype=float)
        # Python lists: each sample reads every disc's age, and numpy's per-call cost on so few
        # values is most of it.
        self._t_ns: list[int | None] = [None] * n_discs

    @property
    def n_discs(self) -> int:
        """Number of discs."""
        return int(self._range_m.shape[0])

    def update(self, disc: int, range_m: float, t_ns: int) -> bool:
        """Record one reading; False (ignored) for a disc number the model does not have."""
        if not 0 <= disc < self.n_discs:
            return False
        with self._lock:
            self._range_m[disc] = range_m
            self._t_ns[disc] = int(t_ns)
        return True

    def ranges_m(self) -> np.ndarray:
        """Copy of the latest range per disc (m); ``max_range_m`` for discs never read."""
        with self._lock:
            return self._range_m.copy()

    def ages_s(self, now_ns: int, never_s: float = math.inf) -> tuple[float, ...]:
        """Age of each disc's latest reading at now_ns (s); ``never_s`` for discs never read."""
        with self._lock:
            stamps = tuple(self._t_ns)
        return tuple(never_s if t is None else (now_ns - t) / _NS for t in stamps)


# --------------------------------------------------------------------------- CONFIG limits

# A CONFIG speed this much above the model's ceiling is not the robot's: a placeholder
# (AMRISim answers 9999) or firmware set beyond what the robot can do. The slack covers the
# firmware's whole units (mm/s, deg/s).
_PLAUSIBLE_SLACK = 1.01


def config_limits(
    model: RobotModel, config: arcos.RobotConfig
) -> tuple[RobotLimits, str, list[tuple[str, float]]]:
    """The speed limits a CONFIG reply allows a robot of ``model``: its ceilings (TransVelTop,
    RotVelTop) and current maxima (TransVelMax, RotVelMax), each within the model's.

    Returns:
        (limits, source, doubtful): ``source`` is "config" when a plausible CONFIG value was
        read, else "model"; ``doubtful`` names each (field, value in SI) above the model's
        ceiling, taken as unknown.
    """
    doubtful: list[tuple[str, float]] = []
    used = False
    limits = [model.max_v_m_s, model.max_omega_rad_s]
    fields = (
        ("TransVelTop", config.max_v_m_s, 0),
        ("TransVelMax", config.current_v_m_s, 0),
        ("RotVelTop", config.max_omega_rad_s, 1),
        ("RotVelMax", config.current_omega_rad_s, 1),
    )
    ceiling = (model.max_v_m_s, model.max_omega_rad_s)
    for name, value, axis in fields:
        if value is None:
            continue
        if value > ceiling[axis] * _PLAUSIBLE_SLACK:
            doubtful.append((name, value))
            continue
        used = True
        limits[axis] = min(limits[axis], value)
    # A robot that brakes slower than its model (TransAccTop, which the decel is capped at:
    # _apply_limits) is driven no faster than the footprint filter's roll-out covers its stop.
    decel = config.max_accel_m_s2
    if decel is not None and decel < model.max_decel_m_s2:
        covered = covered_speed_m_s(decel, FootprintFilter.horizon_s)
        if covered < limits[0]:
            limits[0], used = covered, True
    return RobotLimits(limits[0], limits[1]), "config" if used else "model", doubtful


def _show(value: float | None) -> str:
    return "?" if value is None else f"{value:.3f}"


# --------------------------------------------------------------------------- client


class ArcosClient:
    """ARCOS client for one robot.

    Usage::

        client = ArcosClient(parse_link("tcp:127.0.0.1:8101").open)
        client.connect(timeout_s=10)
        while True:
            sample = client.read_sip(0.2)      # RobotSample | None; AgentError if dead
            client.keepalive(time.monotonic_ns())
            ...
        client.close()

    Counters: :attr:`sips_received`, :attr:`packets_dropped` (bad length/checksum),
    :attr:`garbage_bytes`, :attr:`bad_sips` (SIPs that did not decode), :attr:`other_packets`,
    :attr:`sip_bursts` and :attr:`sips_superseded` (bursts of SIPs read at once after a stall,
    and the older SIPs in them that were not handed out), :attr:`sonar_outside` (readings of
    discs outside the model's geometry, dropped).

    The robot's CONFIG reply (:attr:`robot_config`) sets :attr:`limits`: the model's speed
    limits, lowered to the robot's ceilings and current maxima where it reports lower ones
    (:func:`config_limits`; :attr:`limits_source` says whether CONFIG counted). A value
    above the model's ceiling (AMRISim's 9999) is unknown: warned about once per field.
    """

    def __init__(
        self,
        transport_factory: Callable[[], Transport],
        *,
        reply_timeout_s: float = 1.0,
        sync_attempts: int = 3,
        dead_after_s: float = 2.0,
        refresh_s: float = 0.5,
        switch_baud: int | None = 38400,
        models: tuple[ModelView, ...] = (),
    ) -> None:
        """Args:
        transport_factory: opens a fresh transport (e.g. ``parse_link(spec).open``).
        reply_timeout_s: wait for each SYNC echo, and for the first SIP at a new baud (s).
        sync_attempts: full SYNC0..SYNC2 attempts before connect gives up.
        dead_after_s: no SIP for longer than this (s) means the link is dead.
        refresh_s: keepalive period (s): motion resent, PULSE when otherwise silent.
        switch_baud: bit rate to move a serial link to with HOSTBAUD after OPEN (bit/s),
            or None to stay at the opening rate.
        models: the models the scenario defines (``[[models]]``), for a robot that is not a
            Pioneer and announces one of them in its SYNC2 reply.
        """
        if sync_attempts < 1:
            raise AgentError(f"sync_attempts must be >= 1, got {sync_attempts}")
        if switch_baud is not None and switch_baud not in arcos.HOSTBAUD_CODES:
            raise AgentError(
                f"switch_baud {switch_baud} is not one of {sorted(arcos.HOSTBAUD_CODES)}"
            )
        self._factory = transport_factory
        self._abort: threading.Event | None = None  # while connecting: the caller's stop
        self._reply_timeout_s = float(reply_timeout_s)
        self._sync_attempts = int(sync_attempts)
        self._dead_after_ns = int(dead_after_s * _NS)
        self._refresh_ns = int(refresh_s * _NS)
        self._switch_baud = switch_baud
        self._models = models

        self._tx_lock = threading.Lock()
        self._transport: Transport | None = None
        self._name = "robot link"
        self._parser = StreamParser()
        self._pending: deque[bytes] = deque()
        self._connected = False
        self._dead = False

        self._robot_name = ""
        self._robot_class = ""
        self._subclass = ""
        self._factors: ConversionFactors | None = None
        self._model: RobotModel | None = None
        self._sonars: SonarBank | None = None
        self._full_model: RobotModel | None = None
        self._rear_present = False
        self._config: arcos.RobotConfig | None = None
        self._limits: RobotLimits | None = None
        self._limits_source = "model"
        self._doubtful_logged: set[str] = set()  # CONFIG fields warned about, once per client
        self._roll_x = Rollover()
        self._roll_y = Rollover()

        self._last_sip_ns = 0
        self._last_tx_ns = 0
        self._last_motion_ns = 0
        self._motion: tuple[float, float] | None = None

        self._dropped_before = 0
        self._garbage_before = 0
        self.sips_received = 0
        self.bad_sips = 0
        self.other_packets = 0
        self.sip_bursts = 0
        self.sips_superseded = 0
        self.sonar_outside = 0
        self._outside_logged = False
        self._last_out_ns = 0
        self._sim_stat: tuple[float, float, float] | None = None

    # ----------------------------------------------------------------- properties

    @property
    def name(self) -> str:
        """The link's name (device path or host:port) once a transport has been opened."""
        return self._name

    @property
    def connected(self) -> bool:
        """True between a successful :meth:`connect` and :meth:`close` or a dead link."""
        return self._connected and not self._dead

    @property
    def alive(self) -> bool:
        """Connected, no I/O error seen, and a SIP within ``dead_after_s``."""
        if not self.connected:
            return False
        return time.monotonic_ns() - self._last_sip_ns <= self._dead_after_ns

    @property
    def robot_name(self) -> str:
        """SYNC2 robot name (e.g. "AMRISim")."""
        return self._robot_name

    @property
    def robot_class(self) -> str:
        """SYNC2 class (e.g. "Pioneer")."""
        return self._robot_class

    @property
    def subclass(self) -> str:
        """SYNC2 subclass as sent (e.g. "p3dx", "p3at-sh")."""
        return self._subclass

    @property
    def model_name(self) -> str:
        """The robot model's name ("p3dx", "p3at"); "" before the first connect."""
        return self._model.name if self._model is not None else ""

    @property
    def model(self) -> RobotModel:
        """The connected robot's model; AgentError before the first connect.

        A P3-AT is :data:`~fleet.control.models.P3AT` (8 discs) until its CONFIG reply
        declares a rear ring or a rear disc (8-15) reports, then
        :data:`~fleet.control.models.P3AT_REAR` (16 discs).
        """
        if self._model is None:
            raise AgentError(f"{self._name}: not connected yet, robot model unknown")
        if self._rear_present and self._full_model is not None:
            return self._full_model
        return self._model

    @property
    def n_sonars(self) -> int:
        """Sonar discs the robot reports: the model's, 16 once a rear ring shows up."""
        return self.model.n_sonars

    @property
    def robot_config(self) -> arcos.RobotConfig | None:
        """The robot's CONFIG reply of the current connection, None if it sent none."""
        return self._config

    @property
    def limits(self) -> RobotLimits:
        """Effective speed limits (m/s, rad/s): the model's, lowered to the robot's CONFIG."""
        if self._limits is not None:
            return self._limits
        return self.model.limits

    @property
    def limits_source(self) -> str:
        """Where :attr:`limits` come from: "config" (a plausible CONFIG value lowered or
        confirmed one), or "model" (no CONFIG, or only placeholders in it)."""
        return self._limits_source

    @property
    def motion(self) -> tuple[float, float]:
        """The velocity last sent (m/s, rad/s), the one :meth:`keepalive` keeps up; zero
        before any."""
        return self._motion if self._motion is not None else (0.0, 0.0)

    @property
    def factors(self) -> ConversionFactors:
        """The conversion factors chosen from the SYNC2 subclass."""
        if self._factors is None:
            raise AgentError(f"{self._name}: not connected yet, conversion factors unknown")
        return self._factors

    @property
    def packets_dropped(self) -> int:
        """Packets the stream parser rejected (bad length or checksum), all connections."""
        return self._dropped_before + self._parser.dropped

    @property
    def garbage_bytes(self) -> int:
        """Bytes outside valid packets, all connections."""
        return self._garbage_before + self._parser.garbage_bytes

    # ----------------------------------------------------------------- low level

    def _reset_parser(self) -> None:
        self._dropped_before += self._parser.dropped
        self._garbage_before += self._parser.garbage_bytes
        self._parser = StreamParser()
        self._pending.clear()

    def _write(self, packet: bytes, *, motion: tuple[float, float] | None = None) -> None:
        with self._tx_lock:
            transport = self._transport
            if transport is None:
                raise AgentError(f"{self._name}: not connected")
            try:
                transport.write(packet)
            except AgentError:
                self._dead = True
                raise
            now = time.monotonic_ns()
            self._last_tx_ns = now
            if motion is not None:
                self._motion = motion
                self._last_motion_ns = now

    def _send(self, cmd: int, arg: int | None = None) -> None:
        self._write(arcos.encode_command(cmd, arg))

    def _next_packet(self, deadline_ns: int) -> bytes | None:
        """The next packet body, or None when deadline_ns passes; AgentError on I/O errors."""
        while not self._pending:
            transport = self._transport
            if transport is None:
                raise AgentError(f"{self._name}: not connected")
            remaining_s = (deadline_ns - time.monotonic_ns()) / _NS
            if remaining_s <= 0:
                return None
            abort = self._abort
            if abort is not None:
                if abort.is_set():
                    raise AgentError(f"{self._name}: connecting given up: the agent is stopping")
                remaining_s = min(remaining_s, _ABORT_POLL_S)
            try:
                data = transport.read(remaining_s)
            except AgentError:
                self._dead = True
                raise
            if data:
                self._pending.extend(self._parser.feed(data))
        return self._pending.popleft()

    def _await(self, accept: Callable[[bytes], bool], timeout_s: float) -> bytes | None:
        """The first packet for which accept() is true within timeout_s (s); others skipped."""
        deadline = time.monotonic_ns() + int(max(0.0, timeout_s) * _NS)
        while True:
            body = self._next_packet(deadline)
            if body is None or accept(body):
                return body

    def _await_reply(
        self, packet_type: int, timeout_s: float, missing: str, *args: object
    ) -> bytes | None:
        """The first packet of ``packet_type`` within ``timeout_s`` (s), others skipped; None
        with the warning ``missing`` (its arguments: ``timeout_s``, then ``args``)."""
        reply = self._await(lambda b: b[0] == packet_type, timeout_s)
        if reply is None:
            _log.warning("%s: " + missing, self._name, timeout_s, *args)
        return reply

    def _drain(self, quiet_s: float, limit_s: float) -> None:
        """Discard input until quiet_s (s) passes without a packet, for at most limit_s."""
        end = time.monotonic_ns() + int(limit_s * _NS)
        while time.monotonic_ns() < end:
            if self._await(lambda _b: True, quiet_s) is None:
                return

    # ----------------------------------------------------------------- connection

    def connect(self, timeout_s: float = 10.0, abort: threading.Event | None = None) -> None:
        """Open the transport and bring the robot up: SYNC0/1/2, OPEN, HOSTBAUD (serial),
        ENABLE 1, SONAR 1; then wait for the first SIP.

        A robot already open (a SIP arrives during the sync) is sent CLOSE and the sync
        restarts. Each SYNC waits ``reply_timeout_s`` for its echo; a missing echo restarts
        at SYNC0, at most ``sync_attempts`` times and within ``timeout_s`` (s) overall.
        Reconnecting resets odometry (rollover) and the sonar bank. ``abort`` (the agent's
        stop): once set, the connection is given up within 0.1 s.

        Raises:
            AgentError: naming the link and what did not answer (e.g. "no answer to SYNC0
                from /dev/pts/5 after 3 attempts"), an unknown robot model, an I/O error, or
                ``abort`` set.
        """
        self._abort = abort
        try:
            self._connect(timeout_s)
        finally:
            self._abort = None

    def _connect(self, timeout_s: float) -> None:
        self._shutdown_transport(polite=True)  # a reconnect first closes the old link
        deadline = time.monotonic_ns() + int(max(0.0, timeout_s) * _NS)
        transport = self._factory()  # raises AgentError naming the device
        self._name = transport.name
        self._transport = transport
        self._reset_parser()
        self._dead = False
        self._connected = False
        opened = False
        try:
            name, cls, sub = self._sync(deadline)
            self._setup_model(name, cls, sub)
            self._send(Command.OPEN)
            opened = True
            first = self._await(arcos.is_sip, self._remaining_s(deadline, cap_s=self._dead_s))
            if first is None:
                raise AgentError(f"no SIP from {self._name} after OPEN")
            self._pending.appendleft(first)
            self._request_config(deadline)
            if isinstance(transport, BaudTransport):
                self._switch_baud_rate(transport, deadline)
            self._send(Command.ENABLE, 1)
            self._send(Command.SONAR, 1)
            self._apply_limits()
        except BaseException:
            if opened and not self._dead:
                with contextlib.suppress(AgentError):
                    self._send(Command.CLOSE)
            self._shutdown_transport(polite=False)
            raise
        self._roll_x.reset()
        self._roll_y.reset()
        self._motion = None
        self._last_sip_ns = time.monotonic_ns()
        self._last_out_ns = 0
        self._connected = True
        _log.info("connected to %s: %s %s %s", self._name, self._robot_name, cls, self._subclass)

    @property
    def _dead_s(self) -> float:
        return self._dead_after_ns / _NS

    @staticmethod
    def _remaining_s(deadline_ns: int, cap_s: float) -> float:
        return max(0.0, min(cap_s, (deadline_ns - time.monotonic_ns()) / _NS))

    def _sync(self, deadline_ns: int) -> tuple[str, str, str]:
        failures = 0
        while True:
            problem = ""
            for stage in (arcos.SYNC0, arcos.SYNC1, arcos.SYNC2):
                self._send(stage)
                wait_s = self._remaining_s(deadline_ns, cap_s=self._reply_timeout_s)
                reply = self._await(
                    lambda b, s=stage: b[0] == s or arcos.is_sip(b),
                    wait_s,
                )
                if reply is None:
                    problem = f"no answer to SYNC{stage}"
                    break
                if arcos.is_sip(reply):
                    _log.warning("%s: robot already open (SIP during sync); CLOSE", self._name)
                    self._send(Command.CLOSE)
                    self._drain(quiet_s=0.2, limit_s=self._reply_timeout_s)
                    problem = f"SIPs instead of a SYNC{stage} echo (sent CLOSE)"
                    break
                if stage == arcos.SYNC2:
                    try:
                        return arcos.decode_sync2_reply(reply)
                    except SchemaError as exc:
                        problem = f"bad SYNC2 reply ({exc})"
            failures += 1
            if failures >= self._sync_attempts or time.monotonic_ns() >= deadline_ns:
                plural = "s" if failures != 1 else ""
                raise AgentError(f"{problem} from {self._name} after {failures} attempt{plural}")

    def _setup_model(self, name: str, cls: str, sub: str) -> None:
        try:
            model = get_model(sub.strip(), defined=self._models)
            factors = arcos_factors(model, sub)
        except (SchemaError, ControlError) as exc:
            raise AgentError(f"{self._name} is a robot this link does not know: {exc}") from exc
        self._robot_name, self._robot_class, self._subclass = name, cls, sub
        self._factors = factors
        self._model = model
        # Every disc the model's geometry can have (a P3-AT's rear ring is optional).
        self._full_model = get_model(sub.strip(), rear_ring=True, defined=self._models)
        self._rear_present = model.n_sonars >= self._full_model.n_sonars
        self._config = None
        self._limits = None
        self._limits_source = "model"
        self._outside_logged = False
        self._sonars = SonarBank(self._full_model.n_sonars, model.sonar_max_m)

    def _request_config(self, deadline_ns: int) -> None:
        """Send CONFIG (18) and read its 0x20 reply (SIPs meanwhile are skipped).

        A robot that does not answer within ``reply_timeout_s`` keeps the model's limits,
        with a warning; so does a reply that does not decode.
        """
        self._send(Command.CONFIG)
        wait_s = self._remaining_s(deadline_ns, cap_s=self._reply_timeout_s)
        reply = self._await_reply(
            arcos.CONFIG_REPLY,
            wait_s,
            "no CONFIG reply within %.1f s: using the %s model's limits",
            self.model_name,
        )
        if reply is None:
            return
        self._take_config(reply)

    def request_sim_pose(self, timeout_s: float = 1.0) -> tuple[float, float, float] | None:
        """Ask a simulator for the robot's true pose: SIM_STAT (237) with argument 1, answered
        by one SIMSTAT (0x62) packet by MobileSim, AMRISim and ``fleet sim``.

        Call it on the link thread before reading SIPs (SIPs meanwhile are skipped).

        Returns:
            The true pose (x m, y m, theta rad) in the simulator's world frame, or None when
            no SIMSTAT arrived within ``timeout_s`` (s) or it did not decode (a real robot
            ignores SIM_STAT), with a warning.
        """
        self._send(Command.SIM_STAT, 1)
        reply = self._await_reply(
            arcos.SIMSTAT_REPLY,
            timeout_s,
            "no SIMSTAT reply to SIM_STAT within %.1f s (not a simulator?)",
        )
        if reply is None:
            return None
        try:
            return arcos.decode_sim_stat(reply).pose_m_rad
        except SchemaError as exc:
            _log.warning("%s: SIMSTAT reply not understood: %s", self._name, exc)
            return None

    def ask_sim_pose(self) -> None:
        """Send SIM_STAT without waiting: the SIMSTAT reply is taken while reading SIPs
        (:meth:`take_sim_pose`). For the agent's periodic check on a simulator's link."""
        self._send(Command.SIM_STAT, 1)

    def take_sim_pose(self) -> tuple[float, float, float] | None:
        """The newest SIMSTAT pose (x m, y m, theta rad) read since the last call, once."""
        pose, self._sim_stat = self._sim_stat, None
        return pose

    def _other_packet(self, body: bytes) -> None:
        """A packet that is not a SIP, met while reading SIPs: a late CONFIG still sets the
        limits; a SIMSTAT is kept for :meth:`take_sim_pose`."""
        if body[0] == arcos.CONFIG_REPLY and self._config is None:
            self._take_config(body)
            self._apply_limits()
        elif body[0] == arcos.SIMSTAT_REPLY:
            try:
                self._sim_stat = arcos.decode_sim_stat(body).pose_m_rad
            except SchemaError as exc:
                _log.warning("%s: SIMSTAT reply not understood: %s", self._name, exc)
        self.other_packets += 1

    def _take_config(self, body: bytes) -> None:
        try:
            config = arcos.decode_config(body)
        except SchemaError as exc:
            _log.warning(
                "%s: CONFIG reply not understood (%s): using the model's limits", self._name, exc
            )
            return
        self._config = config
        model = self.model
        self._limits, self._limits_source, doubtful = config_limits(model, config)
        for field_name, value in doubtful:
            if field_name not in self._doubtful_logged:
                self._doubtful_logged.add(field_name)
                _log.warning(
                    "%s: CONFIG %s = %g is a placeholder or above the %s's own ceiling: "
                    "unknown, the model's is used (logged once)",
                    self._name,
                    field_name,
                    value,
                    model.name,
                )
        if config.rear_sonar:
            self._rear_present = True
        _log.info(
            "%s: CONFIG %s %s %r: top %s m/s %s rad/s, current %s m/s %s rad/s, sonar %s; "
            "limits %.3f m/s %.3f rad/s (%s)",
            self._name,
            config.robot_type,
            config.subtype,
            config.name or "",
            _show(config.max_v_m_s),
            _show(config.max_omega_rad_s),
            _show(config.current_v_m_s),
            _show(config.current_omega_rad_s),
            config.sonar_count if config.sonar_count is not None else "?",
            self._limits.max_v_m_s,
            self._limits.max_omega_rad_s,
            self._limits_source,
        )

    def _apply_limits(self) -> None:
        """SETV, SETRV, SETA (accel, then -decel) and SETRA: the model's limits, each capped
        at what the robot's CONFIG reports as its ceiling (firmware units: mm/s, deg/s, mm/s^2,
        deg/s^2)."""
        model = self.model
        limits = self.limits
        config = self._config
        accel = model.max_accel_m_s2
        decel = model.max_decel_m_s2
        alpha = model.max_alpha_rad_s2
        if config is not None:
            if config.max_accel_m_s2 is not None:
                accel = min(accel, config.max_accel_m_s2)
                decel = min(decel, config.max_accel_m_s2)
            if config.max_alpha_rad_s2 is not None:
                alpha = min(alpha, config.max_alpha_rad_s2)
        self._send(Command.SETV, round(limits.max_v_m_s * 1000.0))
        self._send(Command.SETRV, round(math.degrees(limits.max_omega_rad_s)))
        self._send(Command.SETA, round(accel * 1000.0))
        self._send(Command.SETA, -round(decel * 1000.0))
        self._send(Command.SETRA, round(math.degrees(alpha)))

    def _switch_baud_rate(self, transport: BaudTransport, deadline_ns: int) -> None:
        target = self._switch_baud
        old = transport.baud
        if target is None or target == old:
            return
        self._send(Command.HOSTBAUD, arcos.HOSTBAUD_CODES[target])
        transport.set_baud(target)
        self._reset_parser()
        wait_s = self._remaining_s(deadline_ns, cap_s=max(self._reply_timeout_s, 0.5))
        first = self._await(arcos.is_sip, wait_s)
        if first is not None:
            self._pending.appendleft(first)
            _log.info("%s: now at %d baud", self._name, target)
            return
        _log.warning("%s: no SIP at %d baud, back to %d", self._name, target, old)
        transport.set_baud(old)
        self._reset_parser()
        first = self._await(arcos.is_sip, self._remaining_s(deadline_ns, cap_s=self._dead_s))
        if first is None:
            raise AgentError(f"no SIP from {self._name} at {target} or {old} baud after HOSTBAUD")
        self._pending.appendleft(first)

    # ----------------------------------------------------------------- reading

    def read_sip(self, timeout_s: float) -> RobotSample | None:
        """The next SIP as a :class:`RobotSample`, or None if none arrives within timeout_s (s).

        Non-SIP packets are skipped (counted in :attr:`other_packets`). Updates the sonar
        bank. Not for concurrent use from several threads.

        Raises:
            AgentError: not connected, a read error or end of stream, or no SIP for more
                than ``dead_after_s`` (the link is then dead: reconnect with :meth:`connect`).
        """
        if not self.connected:
            raise AgentError(f"{self._name}: not connected")
        deadline = time.monotonic_ns() + int(max(0.0, timeout_s) * _NS)
        while True:
            silent_ns = time.monotonic_ns() - self._last_sip_ns
            if silent_ns > self._dead_after_ns:
                # Silence, or this reader was the one that stalled (its SIPs wait unread)?
                self._drain_available()
                if any(arcos.is_sip(b) for b in self._pending):
                    self._last_sip_ns = time.monotonic_ns()
                    continue
                self._dead = True
                raise AgentError(f"no SIP from {self._name} for {silent_ns / _NS:.1f} s")
            body = self._next_packet(min(deadline, self._last_sip_ns + self._dead_after_ns + 1))
            if body is None:
                if time.monotonic_ns() >= deadline:
                    return None
                continue
            if not arcos.is_sip(body):
                self._other_packet(body)
                continue
            try:
                sip = arcos.decode_sip(body, self._factors)
            except SchemaError as exc:
                self.bad_sips += 1
                _log.debug("%s: bad SIP: %s", self._name, exc)
                continue
            return self._newest(sip)

    def _newest(self, sip: arcos.Sip) -> RobotSample:
        """``sip``'s sample, or the newest of a burst of SIPs already received with it.

        A SIP is fresh only if no later SIP is already waiting: after the reader stalled
        (a frozen process, a busy machine) the robot's SIPs queue up in the link, and only
        the newest of them tells where the robot is now. The older ones still go through the
        odometry rollover and the sonar bank, in order, but are not handed out.
        """
        self._drain_available()
        superseded = 0
        for _ in range(100_000):  # bounded: the parser holds at most what was read
            later = self._next_pending_sip()
            if later is None:
                break
            self._fold(sip, time.monotonic_ns())
            superseded += 1
            sip = later
        now = time.monotonic_ns()
        gap_s = (now - self._last_out_ns) / _NS if self._last_out_ns else 0.0
        if superseded:
            self.sip_bursts += 1
            self.sips_superseded += superseded
            level = logging.WARNING if self.sip_bursts <= 3 else logging.DEBUG
            _log.log(
                level,
                "%s: %d SIPs arrived in one burst after a %.2f s gap: only the "
                "newest is used (burst %d)",
                self._name,
                superseded + 1,
                gap_s,
                self.sip_bursts,
            )
        self._last_out_ns = now
        return self._sample(sip, now, superseded, gap_s)

    def _drain_available(self) -> None:
        """Feed the parser every byte the transport already holds, without waiting."""
        transport = self._transport
        read_now = getattr(transport, "read_available", None)
        if read_now is None:
            return
        for _ in range(1024):  # bounded: at most ~4 MB of backlog per call
            try:
                data = read_now()
            except AgentError:
                self._dead = True
                raise
            if not data:
                return
            self._pending.extend(self._parser.feed(data))

    def _next_pending_sip(self) -> arcos.Sip | None:
        """Pop packets already received up to the next decodable SIP; None if there is none."""
        while self._pending:
            if not any(arcos.is_sip(b) for b in self._pending):
                return None
            body = self._pending.popleft()
            if not arcos.is_sip(body):
                self._other_packet(body)
                continue
            try:
                return arcos.decode_sip(body, self._factors)
            except SchemaError as exc:
                self.bad_sips += 1
                _log.debug("%s: bad SIP: %s", self._name, exc)
        return None

    def _fold(self, sip: arcos.Sip, now_ns: int) -> None:
        """Take an older SIP of a burst into the odometry and the sonar bank only."""
        self.sips_received += 1
        self._roll_x.update(sip.x_raw)
        self._roll_y.update(sip.y_raw)
        self._record_sonar(sip.sonar_ranges_m, now_ns)

    def _record_sonar(self, sonar_m: dict[int, float], now_ns: int) -> None:
        bank = self._sonars
        if bank is None:
            return
        base = self._model.n_sonars if self._model is not None else bank.n_discs
        for disc, range_m in sonar_m.items():
            if bank.update(disc, range_m, now_ns):
                if disc >= base and not self._rear_present:
                    self._rear_present = True
                    _log.info(
                        "%s: rear sonar disc %d reports: using the %d-disc geometry",
                        self._name,
                        disc,
                        bank.n_discs,
                    )
                continue
            self.sonar_outside += 1
            if not self._outside_logged:
                self._outside_logged = True
                _log.warning(
                    "%s: sonar disc %d is outside the %s geometry (%d discs): dropped "
                    "(counted; logged once)",
                    self._name,
                    disc,
                    self.model_name,
                    bank.n_discs,
                )

    def _sample(self, sip: arcos.Sip, now: int, superseded: int, gap_s: float) -> RobotSample:
        self._last_sip_ns = now
        self.sips_received += 1
        f = self.factors
        sonar_m = sip.sonar_ranges_m
        self._record_sonar(sonar_m, now)
        return RobotSample(
            t_ns=now,
            x_m=arcos.dist_raw_to_m(self._roll_x.update(sip.x_raw), f),
            y_m=arcos.dist_raw_to_m(self._roll_y.update(sip.y_raw), f),
            theta_rad=sip.theta_rad,
            v_m_s=sip.v_m_s,
            omega_rad_s=sip.omega_rad_s,
            left_m_s=sip.left_m_s,
            right_m_s=sip.right_m_s,
            left_stalled=sip.left_stalled,
            right_stalled=sip.right_stalled,
            front_bumpers=sip.front_bumpers,
            rear_bumpers=sip.rear_bumpers,
            motors_enabled=sip.motors_enabled,
            moving=sip.moving,
            battery_v=sip.battery_v,
            sonar_m=sonar_m,
            superseded=superseded,
            gap_s=gap_s,
        )

    def sonar_ranges_m(self) -> np.ndarray:
        """Latest range per sonar disc (m), one per disc of :attr:`model`; sonar_max_m if never
        read."""
        if self._sonars is None:
            raise AgentError(f"{self._name}: not connected yet, sonar ring unknown")
        return self._sonars.ranges_m()[: self.n_sonars]

    def sonar_ages_s(self, now_ns: int, never_s: float = math.inf) -> tuple[float, ...]:
        """Age of each disc's latest reading at now_ns (monotonic ns), in s; ``never_s`` if
        never; one per disc of :attr:`model`."""
        if self._sonars is None:
            raise AgentError(f"{self._name}: not connected yet, sonar ring unknown")
        return self._sonars.ages_s(now_ns, never_s)[: self.n_sonars]

    # ----------------------------------------------------------------- commands

    def send_velocity(self, v_m_s: float, omega_rad_s: float) -> None:
        """Send VEL (v, m/s -> mm/s) and RVEL (omega, rad/s -> deg/s, + counter-clockwise).

        Non-finite values send a stop instead. The command is remembered and resent by
        :meth:`keepalive`. Thread-safe. Raises AgentError when the write fails.
        """
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            _log.warning(
                "%s: non-finite velocity (%r, %r); stopping", self._name, v_m_s, omega_rad_s
            )
            v_m_s, omega_rad_s = 0.0, 0.0
        self._write(
            arcos.encode_vel(v_m_s) + arcos.encode_rvel(omega_rad_s), motion=(v_m_s, omega_rad_s)
        )

    def stop(self, hard: bool = False) -> None:
        """Send VEL 0 and RVEL 0 (kept up by :meth:`keepalive`); ``hard`` adds STOP (29)."""
        self.send_velocity(0.0, 0.0)
        if hard:
            self._send(Command.STOP)

    def pulse(self) -> None:
        """Send PULSE (0)."""
        self._send(Command.PULSE)

    def send_command(self, cmd: int, arg: int | str | bytes | None = None) -> None:
        """Send any ARCOS command (see :func:`fleet.schemas.arcos.encode_command`)."""
        try:
            packet = arcos.encode_command(cmd, arg)
        except SchemaError as exc:
            raise AgentError(f"{self._name}: {exc}") from exc
        self._write(packet)

    def keepalive(self, now_ns: int) -> None:
        """Call often (>= 4 Hz). Resends the last motion every ``refresh_s`` and sends PULSE
        when nothing went out for ``refresh_s``, as ARIA does, so the robot's 2 s watchdog
        never trips. ``now_ns`` is time.monotonic_ns(). Raises AgentError on a failed write.
        """
        if not self.connected:
            return
        motion = self._motion
        if motion is not None and now_ns - self._last_motion_ns >= self._refresh_ns:
            self.send_velocity(*motion)
        elif now_ns - self._last_tx_ns >= self._refresh_ns:
            self.pulse()

    # ----------------------------------------------------------------- shutdown

    def _shutdown_transport(self, polite: bool) -> None:
        transport = self._transport
        if transport is None:
            return
        if polite and not self._dead:
            try:
                self._send(Command.ENABLE, 0)
                time.sleep(0.1)  # ARCOS shutdown: ENABLE 0, ~100 ms, CLOSE
                self._send(Command.CLOSE)
            except AgentError as exc:
                _log.debug("%s: shutdown commands not sent: %s", self._name, exc)
        with self._tx_lock:
            self._transport = None
        transport.close()
        self._connected = False
        self._motion = None

    def close(self) -> None:
        """ENABLE 0, ~100 ms, CLOSE, then close the transport. Idempotent; never raises
        for I/O errors (a dead link is just closed)."""
        self._shutdown_transport(polite=True)
