"""``fleet sim``: serve every robot of a simulated world as a Pioneer running ARCOS over TCP.

Robot k (k-th in the scenario, 1-based) listens on ``host:(port_base + k - 1)`` (MobileSim's
convention: 8101, 8102, ...). Each port takes one client at a time and behaves as ARCOS
(docs/arcos.md; its differences: "fleet sim as an ARCOS robot"):

- SYNC0/SYNC1/SYNC2 are echoed (SYNC2 with name "fleet-sim", class "Pioneer", subclass the
  model); OPEN starts SIPs; CLOSE stops them and waits for a new handshake.
- Motors start disabled until ENABLE 1. VEL (mm/s), RVEL and ROTATE (deg/s), VEL2 (20 mm/s
  per wheel), STOP and E_STOP set the target velocities; SETO resets the reported odometry to
  (0, 0, 0) at the robot's current pose; SONAR 0/1 turns
  the arrays off/on (on at connect); SIM_SET_POSE moves the true pose; CONFIG gets a full
  type-0x20 reply as a real robot's (:func:`sim_config`: "Pioneer", model, serial "SIM",
  the model's speed and acceleration ceilings, or lower ones given per robot with
  ``reported_limits``, or AMRISim's 9999 placeholders with ``config_placeholders``, and which
  sonar rings it has); ``true_limits`` makes a robot's motors give less than its CONFIG says
  (the velocity it executes, and reports in its SIPs). SETV and SETRV set the maximum speeds
  (never above the ceilings) that later VEL/RVEL/ROTATE commands are clamped to, as ARCOS
  does; SETA/SETRA, MOVE/HEAD/DHEAD and the other simulator commands are accepted and ignored
  (counted).
- Rear sonar ring: a P3-DX has 16 discs; a P3-AT has its 8 front discs, and 16 when its
  scenario entry says ``rear_sonar = true`` or ``rear_sonar`` names it (``fleet sim
  --rear-sonar ID``).
- SIPs every 100 ms of simulated time, type 0x33 while moving else 0x32, carrying the
  odometry as a real Pioneer or MobileSim reports it: (0, 0, 0) at the robot's pose when the
  connection OPENs (and again at SETO), while the true pose carries over across reconnects.
  The server keeps, per connection, the world-frame odometry pose at OPEN/SETO (the origin)
  and reports ``origin^-1 (+) odometry``, so positions stay small and the 15-bit XPOS/YPOS
  fields never start near their wrap. The world itself keeps its world-frame odometry, which
  the Zenoh truth carries. Wheel speeds, stall bits 0x0101 while blocked, flags (bit 0
  motors, bits 1-4 sonar), the discs fired since the last SIP (one disc of each 8-disc array
  every 40 ms, each with its range at firing time) and the tail up to ROTVEL.
- Watchdog: 2 s of simulated time without a packet stops the robot (as a real Pioneer, unlike
  MobileSim); commands are accepted again as soon as packets return.
- A disconnect leaves the robot stopped with its motors disabled; the port accepts a new client.
- Malformed packets are dropped and counted, never fatal.

One thread runs the world and every socket: it steps the world at ``dt_s`` paced to wall
time / ``time_scale`` and services non-blocking sockets with a selector between steps, so the
world is never touched concurrently. Other threads (tests) read the world under
:attr:`SimServer.lock`. Ground truth (:class:`~fleet.schemas.messages.SimTruth`) goes out on
Zenoh key ``fleet/<fleet>/sim/truth`` at 10 Hz of simulated time, once Zenoh is joined: a
thread of its own joins it in the background, retrying until the router is up, so that the
ARCOS ports serve at once whether or not Zenoh is reachable (as MobileSim's do). With a
:class:`~fleet.sim_robot.localization.LocalizationSpec` it also plays a motion-capture bridge:
every ``1 / rate_hz`` s of simulated time a noisy fix of each robot's true pose, stamped with the
wall-clock time it was true, goes out on ``robot/<id>/localization`` ``latency_ms`` later (of
simulated time: divided by the time scale on the wall clock). The command line (``fleet sim``)
is :mod:`fleet.sim_robot.cli`.
"""

from __future__ import annotations

import errno
import logging
import math
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field

import numpy as np
import zenoh

from fleet.bus import BusError, TypedPublisher, open_session, zenoh_config
from fleet.bus.session import DelayLine
from fleet.control.models import RobotLimits, RobotModel, arcos_factors
from fleet.schemas import arcos
from fleet.schemas import keys as wire_keys
from fleet.schemas.arcos import Command
from fleet.schemas.config import Scenario, ZenohSettings
from fleet.schemas.constants import DEFAULT_FLEET, SIP_PERIOD_NS
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import relative
from fleet.schemas.messages import RobotTruth, SimTruth
from fleet.signals import Stopped
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.localization import LocalizationBridge, LocalizationSpec
from fleet.sim_robot.sonar import FIRING_PERIOD_NS
from fleet.sim_robot.world import OdometryErrors, World

__all__ = [
    "CONFIG_PLACEHOLDER",
    "DEFAULT_PORT_BASE",
    "WATCHDOG_NS",
    "SimOptions",
    "SimServer",
    "sim_config",
]

log = logging.getLogger(__name__)

DEFAULT_PORT_BASE = 8101
TRUTH_PERIOD_NS = 100_000_000
WATCHDOG_NS = 2_000_000_000
ROBOT_NAME = "fleet-sim"
_BATTERY_DV = 130
_SONAR_FLAGS = 0x1E
_STALL_BITS = 0x0101
_MOVING_EPS = 1e-3
# ARCOS's SIP holds a bounded number of readings; MobileSim caps them at 32.
_MAX_SONAR_PER_SIP = 32
# A client that stops reading is disconnected once this much output is queued for it.
_MAX_OUTBUF = 256 * 1024
# Steps run per loop iteration before sockets are serviced again (0.5 s of simulated time).
_MAX_BATCH = 25
_MAX_TIME_SCALE = 1e6
# Mixed into the seed for the localization bridge's noise ("loc" in ASCII): a stream of its own.
_LOCALIZATION_SEED_KEY = 0x6C6F63
_MOTION_HISTORY = 1000  # motion commands kept per robot (SimServer.motions)
_MOTION = frozenset(
    {Command.VEL, Command.RVEL, Command.ROTATE, Command.VEL2, Command.STOP, Command.E_STOP}
)
_IGNORED = frozenset(
    {
        Command.SETA,
        Command.SETRA,
        Command.MOVE,
        Command.HEAD,
        Command.DHEAD,
        Command.BUMPSTALL,
        Command.SONAR_CYCLE,
        Command.HOSTBAUD,
        Command.ESTALL,
        Command.SIM_RESET,
        Command.SIM_EXIT,
    }
)


@dataclass(eq=False)
class _Client:
    """One TCP client of one robot port and its ARCOS session state."""

    sock: socket.socket
    peer: str
    slot: _Slot
    parser: arcos.StreamParser = field(default_factory=arcos.StreamParser)
    out: bytearray = field(default_factory=bytearray)
    synced: bool = False
    open: bool = False
    sonar_on: bool = True
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0
    last_rx_ns: int = 0
    watchdog_tripped: bool = False
    undecodable: int = 0
    # World-frame odometry pose (x m, y m, theta rad) at which this connection's odometry is 0.
    odom_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    sonar: list[tuple[int, int]] = field(default_factory=list)
    # Maximum speeds set by SETV (m/s) and SETRV (rad/s); None: the robot's ceiling.
    max_v_m_s: float | None = None
    max_omega_rad_s: float | None = None


@dataclass(eq=False)
class _Slot:
    """One robot's listening socket and its current client, if any."""

    robot_id: int
    model: str
    factors: arcos.ConversionFactors
    listener: socket.socket
    port: int
    config: arcos.RobotConfig
    client: _Client | None = None
    # What the robot's motors really give (m/s, rad/s), below what its CONFIG says; None: as
    # CONFIG says.
    true_limits: RobotLimits | None = None
    # The newest motion commands: (monotonic ns at receipt, command, v m/s, omega rad/s).
    motions: deque[tuple[int, int, float, float]] = field(
        default_factory=lambda: deque(maxlen=_MOTION_HISTORY)
    )

    @property
    def ceiling(self) -> RobotLimits:
        """The speed ceilings this robot reports in CONFIG (m/s, rad/s)."""
        c = self.config
        return RobotLimits(c.max_v_m_s or 0.0, c.max_omega_rad_s or 0.0)

    def executed(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """The velocity the robot's motors execute of a command (within its true limits)."""
        if self.true_limits is None:
            return v_m_s, omega_rad_s
        return self.true_limits.clamp(v_m_s, omega_rad_s)


CONFIG_PLACEHOLDER = 9999
"""The speed AMRISim's CONFIG reply gives as its ceilings and maxima (mm/s, deg/s)."""


def sim_config(
    model: RobotModel,
    rear_sonar: bool,
    limits: RobotLimits | None = None,
    placeholders: bool = False,
) -> arcos.RobotConfig:
    """The CONFIG reply of a simulated robot of ``model``, as real ARCOS firmware fills it.

    Ceilings (TransVelTop, RotVelTop) and current maxima are ``limits`` if given, else the
    model's, or with ``placeholders`` :data:`CONFIG_PLACEHOLDER` (9999) as AMRISim answers;
    accelerations are the model's (TransAccelTop: the larger of acceleration and
    deceleration). Speeds in mm/s and deg/s, accelerations in mm/s^2 and deg/s^2.
    """
    lim = limits or model.limits
    v_mm_s = round(lim.max_v_m_s * 1000.0)
    w_deg_s = round(math.degrees(lim.max_omega_rad_s))
    if placeholders:
        v_mm_s = w_deg_s = CONFIG_PLACEHOLDER
    accel = round(model.max_accel_m_s2 * 1000.0)
    decel = round(model.max_decel_m_s2 * 1000.0)
    alpha = round(math.degrees(model.max_alpha_rad_s2))
    return arcos.RobotConfig(
        robot_type="Pioneer",
        subtype=model.name,
        serial="SIM",
        four_mots=0,
        rot_vel_top_deg_s=w_deg_s,
        trans_vel_top_mm_s=v_mm_s,
        rot_accel_top_deg_s2=alpha,
        trans_accel_top_mm_s2=max(accel, decel),
        pwm_max=1000,
        name=ROBOT_NAME,
        sip_cycle_ms=SIP_PERIOD_NS // 1_000_000,
        host_baud=0,
        aux1_baud=0,
        has_gripper=0,
        front_sonar=1,
        rear_sonar=1 if rear_sonar else 0,
        low_battery_dv=110,
        rev_count=16570,
        watchdog_ms=WATCHDOG_NS // 1_000_000,
        normal_mpacs=0,
        stall_val=200,
        stall_count=100,
        joy_vel_mm_s=300,
        joy_rot_vel_deg_s=50,
        rot_vel_max_deg_s=w_deg_s,
        trans_vel_max_mm_s=v_mm_s,
        rot_accel_deg_s2=alpha,
        rot_decel_deg_s2=alpha,
        rot_kp=40,
        rot_kv=20,
        rot_ki=0,
        trans_accel_mm_s2=accel,
        trans_decel_mm_s2=decel,
        trans_kp=40,
        trans_kv=30,
        trans_ki=0,
        front_bumps=5,
        rear_bumps=5,
        has_charger=0,
        sonar_cycle_ms=FIRING_PERIOD_NS // 1_000_000,
    )


@dataclass(frozen=True)
class SimOptions:
    """How :class:`SimServer` serves a scenario.

    Attributes:
        port_base: robot k listens on ``port_base + k - 1``; 0 gives every robot a free port.
        host: address to listen on.
        time_scale: simulated seconds per wall second (0 < K <= 1e6; large K runs as fast as
            the machine can while still serving sockets every 0.5 s of simulated time).
        seed: seed of the world's random generator (noise).
        fleet: fleet name, the Zenoh key prefix ``fleet/<fleet>``.
        zenoh: Zenoh settings for the truth publisher, or None for no Zenoh at all.
        dt_s: world step (s), at most 0.02.
        rear_sonar: ids of robots that carry the rear sonar ring besides those whose
            scenario entry says so (P3-DX robots always do).
        reported_limits: per robot id, lower speed ceilings (m/s, rad/s) its CONFIG reply
            reports than its model's (a robot whose firmware is set lower); SETV/SETRV never
            go above them.
        odometry_errors: per robot id, exact systematic odometry errors instead of those drawn
            from the scenario's noise (``world.odometry_errors(id)`` reads either).
        localization: publish noisy, delayed truth as ``Localization`` messages (a bridge).
        true_limits: per robot id, the speeds (m/s, rad/s) its motors really give, below
            what its CONFIG reports: every command is executed within them (a robot that
            saturates before its limits, as AMRISim's do).
        config_placeholders: every CONFIG reply gives 9999 as its speed ceilings and maxima,
            as AMRISim's does.
        sim_stat: answer SIM_STAT with the true pose; False: ignore it, as a real robot
            does (``fleet sim --no-sim-stat``, to test the agents' real-robot path).
    """

    port_base: int = DEFAULT_PORT_BASE
    host: str = "127.0.0.1"
    time_scale: float = 1.0
    seed: int = 0
    fleet: str = DEFAULT_FLEET
    zenoh: ZenohSettings | None = None
    dt_s: float = 0.02
    rear_sonar: Collection[int] = ()
    reported_limits: Mapping[int, RobotLimits] = field(default_factory=dict)
    odometry_errors: Mapping[int, OdometryErrors] = field(default_factory=dict)
    localization: LocalizationSpec | None = None
    true_limits: Mapping[int, RobotLimits] = field(default_factory=dict)
    config_placeholders: bool = False
    sim_stat: bool = True


class SimServer:
    """The simulator: a :class:`World` plus one ARCOS TCP port per robot and a truth publisher.

    Use ``start()``/``stop()`` or a ``with`` block. Read :attr:`world` only while holding
    :attr:`lock` (the server thread steps it under that lock).

    Args:
        scenario: the world to simulate.
        options: how to serve it (default: :class:`SimOptions`'s defaults).

    Attributes:
        world: the simulated :class:`World` (read it under ``lock``).
        lock: held by the server thread while it steps the world or serves sockets.
        stopped: set when the server thread has ended; ``crashed`` then says whether it
            ended on an exception rather than on :meth:`stop`.
        zenoh_joined: set once the truth publisher is up. Zenoh is joined in the background
            (the ARCOS ports serve from :meth:`start` on, router or not), retrying until it
            is reachable or :meth:`stop`.
        zenoh_error: why joining Zenoh failed for good (it refused the settings or could not
            listen), else None.
        ignored_commands: client commands accepted but not acted upon.
        truth_published: SimTruth messages published on Zenoh.
        fixes_published: Localization messages handed to their publishers.
    """

    def __init__(self, scenario: Scenario, options: SimOptions | None = None) -> None:
        opts = SimOptions() if options is None else options
        time_scale, port_base = opts.time_scale, opts.port_base
        if not (math.isfinite(time_scale) and 0.0 < time_scale <= _MAX_TIME_SCALE):
            raise SimError(f"time_scale must be in (0, {_MAX_TIME_SCALE:g}], got {time_scale}")
        if not 0 <= port_base <= 65535 - len(scenario.robots):
            raise SimError(f"port_base {port_base} leaves no room for {len(scenario.robots)} ports")
        self.scenario = scenario
        unknown = (
            set(opts.rear_sonar)
            | set(opts.reported_limits)
            | set(opts.odometry_errors)
            | set(opts.true_limits)
        ) - set(scenario.ids)
        if unknown:
            raise SimError(f"robots {sorted(unknown)} are not in the scenario")
        rear = frozenset(opts.rear_sonar) | {r.id for r in scenario.robots if r.rear_sonar}
        self._reported_limits = dict(opts.reported_limits)
        self._true_limits = dict(opts.true_limits)
        self._config_placeholders = opts.config_placeholders
        self._sim_stat_on = opts.sim_stat
        self.world = World(
            scenario,
            np.random.default_rng(opts.seed),
            dt_s=opts.dt_s,
            odometry_errors=opts.odometry_errors,
            rear_ring=rear,
        )
        self.lock = threading.Lock()
        self.time_scale = float(time_scale)
        self.fleet = opts.fleet
        self._port_base = port_base
        self._host = opts.host
        self._zenoh_settings = opts.zenoh
        self._session: zenoh.Session | None = None
        self._publisher: TypedPublisher | None = None
        self._selector: selectors.BaseSelector | None = None
        self._slots: list[_Slot] = []
        self._thread: threading.Thread | None = None
        self._joiner: threading.Thread | None = None
        self._stop = threading.Event()
        self.stopped = threading.Event()
        self.crashed = False
        self.zenoh_joined = threading.Event()
        self.zenoh_error: str | None = None
        self._closed_dropped = 0
        self.ignored_commands = 0
        self.truth_published = 0
        self._next_fire_ns = 0
        self._sip_due_ns: list[int] = []
        # Truth goes out at every multiple of TRUTH_PERIOD_NS of simulated time; the first check
        # follows the first step (20 ms), so the first is due at one period, not at 0.
        self._next_truth_ns = TRUTH_PERIOD_NS
        self._bridge: LocalizationBridge | None = None
        self._fix_line: DelayLine | None = None
        self._fix_publishers: dict[int, TypedPublisher] = {}
        self.fixes_published = 0
        localization = opts.localization
        if localization is not None:
            rng = np.random.default_rng(
                np.random.SeedSequence(opts.seed, spawn_key=(_LOCALIZATION_SEED_KEY,))
            )
            self._bridge = LocalizationBridge(localization, rng)
            self._fix_line = DelayLine(name="fleet-sim-localization")
            self._next_fix_ns = localization.period_ns

    # --------------------------------------------------------------------- lifecycle
    @property
    def ports(self) -> tuple[int, ...]:
        """The TCP port of each robot, in scenario order (known after :meth:`start`)."""
        return tuple(s.port for s in self._slots)

    @property
    def dropped_packets(self) -> int:
        """Client packets dropped so far: bad length or checksum, or an undecodable command."""
        with self.lock:
            live = sum(
                s.client.parser.dropped + s.client.undecodable for s in self._slots if s.client
            )
            return self._closed_dropped + live

    def motions(self, robot_id: int) -> list[tuple[int, int, float, float]]:
        """``robot_id``'s newest motion commands (VEL, RVEL, ROTATE, VEL2, STOP, E_STOP), oldest
        first: (``time.monotonic_ns()`` at receipt, command number, then the target v m/s and
        omega rad/s), at most 1000."""
        with self.lock:
            return [m for s in self._slots if s.robot_id == robot_id for m in s.motions]

    def connected(self, robot_id: int) -> bool:
        """Whether a client is connected to ``robot_id``'s port."""
        with self.lock:
            return any(s.client is not None for s in self._slots if s.robot_id == robot_id)

    def start(self) -> None:
        """Listen on every robot port and start the server thread; with Zenoh settings, start
        joining Zenoh in the background too (:attr:`zenoh_joined`).

        Raises:
            SimError: a port cannot be bound (the message names robot, port and address), or
                the Zenoh settings are refused.
        """
        if self._thread is not None:
            raise SimError("server already started")
        self._selector = selectors.DefaultSelector()
        try:
            if self._zenoh_settings is not None:
                zenoh_config(self._zenoh_settings)  # bad settings fail here, not later
            for k, spec in enumerate(self.scenario.robots):
                port = 0 if self._port_base == 0 else self._port_base + k
                self._slots.append(self._listen(spec.id, spec.model, port))
        except (SimError, SchemaError, BusError) as exc:
            self._close_all()
            if isinstance(exc, SimError):
                raise
            raise SimError(f"cannot start the simulator: {exc}") from exc
        for slot in self._slots:
            log.info(
                "robot %d (%s) listening on %s:%d", slot.robot_id, slot.model, self._host, slot.port
            )
            errors = self.world.odometry_errors(slot.robot_id)
            if not errors.is_zero:
                log.info("robot %d odometry errors: %s", slot.robot_id, errors)
        self._thread = threading.Thread(target=self._run, name="fleet-sim", daemon=True)
        self._thread.start()
        if self._zenoh_settings is not None:
            self._joiner = threading.Thread(
                target=self._join_zenoh,
                args=(self._zenoh_settings,),
                name="fleet-sim-zenoh",
                daemon=True,
            )
            self._joiner.start()

    def _join_zenoh(self, settings: ZenohSettings) -> None:
        """Open the session (retrying until :meth:`stop`) and declare the truth publisher."""
        try:
            session = open_session(settings, stop=self._stop)
        except Stopped:
            return
        except BusError as exc:
            # No log here: ``fleet sim`` stops and says it in its one error line.
            self.zenoh_error = str(exc)
            return
        key = wire_keys.sim_truth(self.fleet)
        with self.lock:
            # A stop that came while the session opened has closed everything else already.
            if not self._stop.is_set():
                self._session = session
                self._publisher = TypedPublisher(session, key, express=False)
                if self._bridge is not None:
                    self._declare_fix_publishers(session, self._bridge.spec)
        if self._session is not session:
            session.close()
            return
        self.zenoh_joined.set()
        log.info("joined Zenoh (%s): publishing ground truth on %s", settings.mode, key)

    def _declare_fix_publishers(self, session: zenoh.Session, spec: LocalizationSpec) -> None:
        delay_ns = round(spec.latency_ns / self.time_scale)
        self._fix_publishers = {
            rid: TypedPublisher(
                session,
                wire_keys.localization(self.fleet, rid),
                delay_ns=delay_ns,
                delay_line=self._fix_line,
            )
            for rid in self.world.ids
        }
        log.info(
            "localization bridge: %g Hz, std %g m and %.3g rad, latency %g ms",
            spec.rate_hz,
            spec.std_m,
            spec.theta_std_rad,
            spec.latency_ms,
        )

    def _listen(self, robot_id: int, model: str, port: int) -> _Slot:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self._host, port))
            sock.listen(4)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise SimError(
                    f"robot {robot_id}: port {port} on {self._host} is in use (another fleet "
                    "sim or MobileSim?); use --port-base"
                ) from None
            raise SimError(
                f"robot {robot_id}: cannot listen on {self._host}:{port}: {exc.strerror or exc}"
            ) from None
        world_model = self.world.model(robot_id)
        config = sim_config(
            world_model,
            rear_sonar=world_model.n_sonars > 8,
            limits=self._reported_limits.get(robot_id),
            placeholders=self._config_placeholders,
        )
        slot = _Slot(
            robot_id,
            model,
            arcos_factors(world_model, model),
            sock,
            sock.getsockname()[1],
            config,
            true_limits=self._true_limits.get(robot_id),
        )
        self._live_selector().register(sock, selectors.EVENT_READ, slot)
        return slot

    def _live_selector(self) -> selectors.BaseSelector:
        """The selector of a started, not yet closed server.

        Raises:
            SimError: the server is not running.
        """
        if self._selector is None:
            raise SimError("the simulator is not running")
        return self._selector

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the server thread and the Zenoh joiner, close every socket and the session."""
        self._stop.set()
        deadline = time.monotonic() + timeout_s
        for thread in (self._thread, self._joiner):
            if thread is not None:
                thread.join(max(0.0, deadline - time.monotonic()))
        self._close_all()

    def __enter__(self) -> SimServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close_all(self) -> None:
        with self.lock:
            for slot in self._slots:
                if slot.client is not None:
                    self._drop_client(slot.client, "server shutting down")
                if self._selector is not None:
                    self._selector.unregister(slot.listener)
                slot.listener.close()
            self._slots = []
            if self._selector is not None:
                self._selector.close()
                self._selector = None
            if self._fix_line is not None:
                self._fix_line.close()
            for publisher in self._fix_publishers.values():
                publisher.undeclare()
            self._fix_publishers = {}
            if self._publisher is not None:
                self._publisher.undeclare()
                self._publisher = None
            if self._session is not None:
                self._session.close()
                self._session = None

    # --------------------------------------------------------------------- main loop
    def _run(self) -> None:
        clean = False
        try:
            self._loop()
            clean = True
        finally:
            self.crashed = not clean
            self.stopped.set()

    def _loop(self) -> None:
        world = self.world
        selector = self._live_selector()
        dt_ns = world.dt_ns
        wall0 = time.monotonic_ns()
        sim0 = world.time_ns
        while not self._stop.is_set():
            due = sim0 + int((time.monotonic_ns() - wall0) * self.time_scale)
            behind = (due - world.time_ns) // dt_ns
            if behind > 4 * _MAX_BATCH:
                # Too slow for the requested time scale: drop the backlog rather than burst.
                wall0, sim0 = time.monotonic_ns(), world.time_ns
                behind = _MAX_BATCH
            if behind > 0:
                timeout = 0.0
            else:
                wait_ns = (world.time_ns + dt_ns - due) / self.time_scale
                timeout = min(max(wait_ns / 1e9, 0.0), 0.05)
            events = selector.select(timeout)
            with self.lock:
                for key, mask in events:
                    self._on_event(key, mask)
                for _ in range(min(behind, _MAX_BATCH)):
                    world.step()
                    self._after_step()
                self._flush()

    def _after_step(self) -> None:
        now = self.world.time_ns
        if now >= self._next_fire_ns:
            self._fire_sonars()
            self._next_fire_ns += FIRING_PERIOD_NS
        for slot in self._slots:
            c = slot.client
            if c is None or not c.open or c.watchdog_tripped:
                continue
            if now - c.last_rx_ns > WATCHDOG_NS:
                c.watchdog_tripped = True
                c.v_m_s = c.omega_rad_s = 0.0
                self.world.set_command(slot.robot_id, 0.0, 0.0)
                log.info("robot %d: watchdog: no packet for 2 s, stopping", slot.robot_id)
        if len(self._sip_due_ns) != len(self._slots):
            # Real robots are not in step with one another: spread the robots' SIPs over the
            # period, so that N samples do not all land on the agents in the same instant.
            n = max(1, len(self._slots))
            self._sip_due_ns = [now + SIP_PERIOD_NS + k * SIP_PERIOD_NS // n for k in range(n)]
        for k, slot in enumerate(self._slots):
            if now >= self._sip_due_ns[k]:
                if slot.client is not None and slot.client.open:
                    self._send_sip(slot.client)
                self._sip_due_ns[k] += SIP_PERIOD_NS
        if now >= self._next_truth_ns:
            self._publish_truth()
            self._next_truth_ns += TRUTH_PERIOD_NS
        if self._bridge is not None and now >= self._next_fix_ns:
            self._publish_fixes()
            self._next_fix_ns += self._bridge.spec.period_ns

    def _fire_sonars(self) -> None:
        firing = [
            s.robot_id
            for s in self._slots
            if s.client is not None and s.client.open and s.client.sonar_on
        ]
        if not firing:
            return
        for rid, (discs, ranges) in self.world.fire_sonars(firing).items():
            client = self._slots[self.world.index(rid)].client
            if client is None:  # only robots with an open client fire
                continue
            f = client.slot.factors
            for disc, r in zip(discs.tolist(), ranges.tolist(), strict=True):
                client.sonar.append((disc, arcos.range_m_to_raw(r, f)))
            del client.sonar[:-_MAX_SONAR_PER_SIP]

    def _reset_odometry(self, client: _Client) -> None:
        """Make ``client``'s reported odometry (0, 0, 0) at the robot's current pose."""
        odo = self.world.odometry(client.slot.robot_id)
        client.odom_origin = (odo.x_m, odo.y_m, odo.theta_rad)

    def _send_sip(self, client: _Client) -> None:
        slot = client.slot
        rid = slot.robot_id
        odo = self.world.odometry(rid)
        x_m, y_m, th_rad = relative(client.odom_origin, (odo.x_m, odo.y_m, odo.theta_rad))
        f = slot.factors
        left, right = arcos.twist_to_wheel_speeds(odo.v_m_s, odo.omega_rad_s, f)
        moving = abs(odo.v_m_s) > _MOVING_EPS or abs(odo.omega_rad_s) > _MOVING_EPS
        flags = (1 if self.world.motors_enabled(rid) else 0) | (
            _SONAR_FLAGS if client.sonar_on else 0
        )
        sip = arcos.Sip(
            type=arcos.SIP_MOVING if moving else arcos.SIP_STOPPED,
            x_raw=arcos.dist_m_to_raw(x_m, f),
            y_raw=arcos.dist_m_to_raw(y_m, f),
            th_raw=arcos.theta_rad_to_raw(th_rad, f),
            left_vel_raw=arcos.vel_m_s_to_raw(left, f),
            right_vel_raw=arcos.vel_m_s_to_raw(right, f),
            battery_dv=_BATTERY_DV,
            stall_bump=_STALL_BITS if self.world.is_stalled(rid) else 0,
            control=0,
            flags=flags,
            compass=0,
            sonars=tuple(client.sonar),
            battery_x10=_BATTERY_DV,
            charge_state=0,
            rot_vel_raw=arcos.rot_vel_rad_s_to_raw(odo.omega_rad_s),
        )
        client.sonar.clear()
        self._queue(client, arcos.encode_sip(sip))

    def _publish_truth(self) -> None:
        if self._publisher is None:
            return
        w = self.world
        robots = []
        for rid, model in zip(w.ids, w.models, strict=True):
            t, o = w.truth(rid), w.odometry(rid)
            robots.append(
                RobotTruth(
                    robot_id=rid,
                    model=model.name,
                    x_m=t.x_m,
                    y_m=t.y_m,
                    theta_rad=t.theta_rad,
                    v_m_s=t.v_m_s,
                    omega_rad_s=t.omega_rad_s,
                    odom_x_m=o.x_m,
                    odom_y_m=o.y_m,
                    odom_theta_rad=o.theta_rad,
                    in_contact=w.in_contact(rid),
                )
            )
        msg = SimTruth(
            sim_time_ns=w.time_ns,
            robots=tuple(robots),
            contacts_robot_robot=w.contact_events_robot_robot,
            contacts_robot_obstacle=w.contact_events_robot_obstacle,
            contact_pairs=w.contact_pairs(),
        )
        self._publisher.put(msg)
        self.truth_published += 1

    def _publish_fixes(self) -> None:
        if self._bridge is None or not self._fix_publishers:
            return
        w = self.world
        # The wall-clock time at which the world is in the state measured: now, on this thread.
        fixes = self._bridge.measure({rid: w.truth(rid) for rid in w.ids}, time.time_ns())
        for fix in fixes:
            self._fix_publishers[fix.robot_id].put(fix)
        self.fixes_published += len(fixes)

    # --------------------------------------------------------------------- sockets
    def _on_event(self, key: selectors.SelectorKey, mask: int) -> None:
        data = key.data
        if isinstance(data, _Slot):
            self._accept(data)
            return
        client: _Client = data
        if client.slot.client is not client:
            return  # dropped earlier in this batch of events
        if mask & selectors.EVENT_READ:
            try:
                chunk = client.sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                chunk = None
            except OSError as exc:
                self._drop_client(client, f"receive failed: {exc}")
                return
            if chunk == b"":
                self._drop_client(client, "client closed the connection")
                return
            if chunk:
                for body in client.parser.feed(chunk):
                    self._on_packet(client, body)
                    if client.slot.client is not client:
                        return

    def _accept(self, slot: _Slot) -> None:
        try:
            sock, addr = slot.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        peer = f"{addr[0]}:{addr[1]}"
        if slot.client is not None:
            log.warning(
                "robot %d: refused %s: %s is connected", slot.robot_id, peer, slot.client.peer
            )
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock, peer, slot)
        client.last_rx_ns = self.world.time_ns
        slot.client = client
        self._live_selector().register(sock, selectors.EVENT_READ, client)
        log.info(
            "robot %d (%s) port %d: client %s connected", slot.robot_id, slot.model, slot.port, peer
        )

    def _drop_client(self, client: _Client, reason: str) -> None:
        slot = client.slot
        slot.client = None
        self._closed_dropped += client.parser.dropped + client.undecodable
        if self._selector is not None:
            self._selector.unregister(client.sock)
        client.sock.close()
        self.world.set_motors(slot.robot_id, False)
        log.info(
            "robot %d port %d: client %s disconnected (%s); robot stopped, motors disabled",
            slot.robot_id,
            slot.port,
            client.peer,
            reason,
        )

    def _queue(self, client: _Client, packet: bytes) -> None:
        client.out += packet

    def _flush(self) -> None:
        for slot in self._slots:
            client = slot.client
            if client is None or not client.out:
                continue
            try:
                sent = client.sock.send(client.out)
            except (BlockingIOError, InterruptedError):
                sent = 0
            except OSError as exc:
                self._drop_client(client, f"send failed: {exc}")
                continue
            del client.out[:sent]
            if len(client.out) > _MAX_OUTBUF:
                self._drop_client(client, "client is not reading")

    # --------------------------------------------------------------------- ARCOS
    def _on_packet(self, client: _Client, body: bytes) -> None:
        try:
            cmd, arg = arcos.decode_command(body)
        except SchemaError:
            client.undecodable += 1
            return
        client.last_rx_ns = self.world.time_ns
        if client.watchdog_tripped:
            client.watchdog_tripped = False
            log.info("robot %d: packets again, accepting commands", client.slot.robot_id)
        if not client.open:
            self._on_handshake(client, cmd)
            return
        self._on_command(client, cmd, arg)

    def _on_handshake(self, client: _Client, cmd: int) -> None:
        # OPEN and SYNC1 are the same packet: after SYNC2 it opens, before it is echoed.
        if cmd == Command.OPEN and client.synced:
            client.open = True
            client.sonar_on = True
            self._reset_odometry(client)
            self.world.reset_sonar_cycle(client.slot.robot_id)
            client.sonar.clear()
        elif cmd in (arcos.SYNC0, arcos.SYNC1):
            client.synced = False
            self._queue(client, arcos.encode_command(cmd))
        elif cmd == arcos.SYNC2:
            self._queue(client, arcos.encode_sync2_reply(ROBOT_NAME, "Pioneer", client.slot.model))
            client.synced = True
        else:
            self.ignored_commands += 1

    @staticmethod
    def _cap_v(client: _Client, v_m_s: float) -> float:
        """VEL clamped to SETV's maximum, else to the reported ceiling (m/s)."""
        limit = client.max_v_m_s
        return _cap(v_m_s, client.slot.ceiling.max_v_m_s if limit is None else limit)

    @staticmethod
    def _cap_w(client: _Client, omega_rad_s: float) -> float:
        """RVEL/ROTATE clamped to SETRV's maximum, else to the reported ceiling (rad/s)."""
        limit = client.max_omega_rad_s
        return _cap(omega_rad_s, client.slot.ceiling.max_omega_rad_s if limit is None else limit)

    def _on_command(self, client: _Client, cmd: int, arg: object) -> None:
        rid = client.slot.robot_id
        world = self.world
        num = arg if isinstance(arg, int) else 0
        if cmd == Command.PULSE or cmd == Command.OPEN:
            return
        if cmd == Command.CLOSE:
            client.open = client.synced = False
            client.v_m_s = client.omega_rad_s = 0.0
            world.set_motors(rid, False)
        elif cmd == Command.ENABLE:
            world.set_motors(rid, num != 0)
            client.v_m_s = client.omega_rad_s = 0.0
        elif cmd == Command.VEL:
            client.v_m_s = self._cap_v(client, arcos.vel_arg_to_m_s(num))
        elif cmd in (Command.RVEL, Command.ROTATE):
            client.omega_rad_s = self._cap_w(client, arcos.rvel_arg_to_rad_s(num))
        elif cmd == Command.SETV:
            client.max_v_m_s = min(abs(num) / 1000.0, client.slot.ceiling.max_v_m_s)
        elif cmd == Command.SETRV:
            client.max_omega_rad_s = min(
                math.radians(abs(num)), client.slot.ceiling.max_omega_rad_s
            )
        elif cmd == Command.VEL2:
            left, right = arcos.decode_vel2(num)
            client.v_m_s, client.omega_rad_s = arcos.wheel_speeds_to_twist(
                left * 0.02, right * 0.02, client.slot.factors
            )
        elif cmd in (Command.STOP, Command.E_STOP):
            client.v_m_s = client.omega_rad_s = 0.0
        elif cmd == Command.SETO:
            self._reset_odometry(client)
        elif cmd == Command.SONAR:
            client.sonar_on = num != 0
        elif cmd == Command.SIM_SET_POSE and isinstance(arg, tuple):
            x_mm, y_mm, th_deg = arg
            world.set_pose(rid, x_mm / 1000.0, y_mm / 1000.0, math.radians(th_deg))
        elif cmd == Command.CONFIG:
            self._queue(client, arcos.encode_config(client.slot.config))
        elif cmd == Command.SIM_STAT and self._sim_stat_on:
            self._queue(client, self._sim_stat(rid))
        else:
            self.ignored_commands += 1
            if cmd not in _IGNORED:
                log.debug("robot %d: unknown command %d ignored", rid, cmd)
            return
        if cmd in _MOTION:
            client.slot.motions.append((time.monotonic_ns(), cmd, client.v_m_s, client.omega_rad_s))
            world.set_command(rid, *client.slot.executed(client.v_m_s, client.omega_rad_s))

    def _sim_stat(self, robot_id: int) -> bytes:
        """The SIMSTAT reply (type 0x62) with ``robot_id``'s true pose, as MobileSim sends it."""
        truth = self.world.truth(robot_id)
        step_ms = round(self.world.dt_s * 1000.0)
        stat = arcos.SimStat(
            true_x_mm=round(truth.x_m * 1000.0),
            true_y_mm=round(truth.y_m * 1000.0),
            true_th_deg=round(math.degrees(truth.theta_rad)),
            sim_interval_ms=step_ms,
            real_interval_ms=max(1, round(step_ms / self.time_scale)),
            last_interval_ms=max(1, round(step_ms / self.time_scale)),
        )
        return arcos.encode_sim_stat(stat)


def _cap(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)
