"""The ARCOS side of a robot that is not on ARCOS: what a Pioneer's firmware does, for a ROS 2
robot behind the ``ros2:`` link (:mod:`fleet.ros2.link`).

:class:`ArcosFace` takes the bytes an :class:`~fleet.agent.link.ArcosClient` writes and the
robot's newest odometry and ranges, and gives back the bytes a Pioneer would answer: the SYNC
echoes and SYNC2 reply (the scenario's model as the subclass), a CONFIG reply with the model's
limits, and a SIP every 100 ms with the odometry since OPEN and the ranges read since the last
SIP. Motion commands (VEL, RVEL, VEL2, STOP, E_STOP, ENABLE, SETV, SETRV) set the velocity it
asks of the robot (:meth:`ArcosFace.twist`), capped at the model's limits as the firmware caps
them, speeding up at the model's accelerations (SETA/SETRA are ignored, as ``fleet sim`` does).
Its safety rules are a Pioneer's, plus those for a robot it can no longer trust:

- no packet from the client for 2 s (the firmware watchdog): stop, and the command is dropped;
- odometry older than 0.5 s: stop, and no SIPs until it is fresh again, so the agent's own
  link rules (no SIP for 2 s: link down) act as for an unplugged Pioneer;
- odometry that is no robot's (:meth:`Odometry.plausible`) or a NaN range: dropped, counted;
- CLOSE, ENABLE 0, STOP, E_STOP: stop.

:class:`FacePipe` makes it a byte pipe for the client's threads (a lock, a condition, SIPs
handed out when due). No ROS here, and no clock of its own (it is passed in: monotonic ns).
Units: m, rad, m/s, rad/s, ns; ARCOS units only inside the packets
(:func:`fleet.control.models.arcos_factors`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from fleet.control.models import RobotModel, arcos_factors
from fleet.ros2.errors import Ros2Error
from fleet.schemas import arcos
from fleet.schemas.arcos import Command
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import relative

__all__ = ["SIP_PERIOD_NS", "ArcosFace", "FacePipe", "Odometry", "scan_to_discs"]

SIP_PERIOD_NS = 100_000_000  # a Pioneer's standard SIP cycle
WATCHDOG_NS = 2_000_000_000  # a Pioneer's firmware watchdog
STALE_ODOMETRY_NS = 500_000_000
_MOVING_EPS = 1e-3
_NS = 1_000_000_000
_MAX_READINGS = 32  # range readings per SIP
_MAX_ODOM_M = 100_000.0


@dataclass(frozen=True)
class Odometry:
    """A robot's odometry: pose in its odom frame (m, rad), body twist (m/s, rad/s), and when
    it arrived (monotonic ns)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    t_ns: int

    def plausible(self, model: RobotModel) -> bool:
        """Whether every value is a number a robot of ``model`` can report: finite, within
        100 km of its odom origin, speeds within 10x its top speeds (a robot never moves on
        garbage)."""
        values = (self.x_m, self.y_m, self.theta_rad, self.v_m_s, self.omega_rad_s)
        return (
            all(math.isfinite(v) for v in values)
            and max(abs(self.x_m), abs(self.y_m)) <= _MAX_ODOM_M
            and abs(self.v_m_s) <= 10.0 * model.max_v_m_s
            and abs(self.omega_rad_s) <= 10.0 * model.max_omega_rad_s
        )


class ArcosFace:
    """One robot's ARCOS firmware, emulated (see the module docstring).

    Counters: :attr:`undecodable` (packets that are no ARCOS command, NaN ranges),
    :attr:`odometry_rejected` (odometry no robot reports), :attr:`ignored` (commands a ROS 2
    robot has no use for, SIM_STAT among them: it is no simulator).
    """

    def __init__(self, model: RobotModel, robot_name: str) -> None:
        """Args:
        model: the robot's model: its SYNC2 subclass, CONFIG limits, disc count.
        robot_name: the name in the SYNC2 and CONFIG replies.
        """
        self.model = model
        self._factors = arcos_factors(model)
        self._name = robot_name
        self._parser = arcos.StreamParser()
        self._out = bytearray()
        self._synced = False
        self._open = False
        self._enabled = True
        self._sonar_on = True
        self._odom: Odometry | None = None
        self._origin = (0.0, 0.0, 0.0)
        self._readings: dict[int, float] = {}
        self._v_m_s = 0.0
        self._omega_rad_s = 0.0
        self._max_v_m_s = model.max_v_m_s
        self._max_omega_rad_s = model.max_omega_rad_s
        self._last_rx_ns: int | None = None
        self._asked = (0.0, 0.0)  # the velocity last asked of the robot (m/s, rad/s)
        self._asked_ns: int | None = None
        self._next_sip_ns = 0
        self.undecodable = 0
        self.odometry_rejected = 0
        self.ignored = 0

    @property
    def dropped(self) -> int:
        """Packets from the client dropped for a bad length or checksum."""
        return self._parser.dropped

    @property
    def is_open(self) -> bool:
        """Whether a client has opened the robot (OPEN after SYNC0..2)."""
        return self._open

    # --- the robot's side ----------------------------------------------------------------

    def set_odometry(self, odom: Odometry) -> None:
        """The robot's newest odometry; one that is not :meth:`Odometry.plausible` is ignored
        (counted in :attr:`odometry_rejected`), so garbage goes stale rather than drives."""
        if not odom.plausible(self.model):
            self.odometry_rejected += 1
            return
        self._odom = odom

    def set_range(self, disc: int, range_m: float) -> None:
        """Disc ``disc``'s newest range (m), as REP 117 reads a Range: +inf (and anything beyond
        the model's maximum) is nothing seen, the maximum, as a sonar without an echo; -inf is
        too close to measure, the minimum, as is anything below it. A NaN is no reading
        (ignored, counted: the disc's age grows, and the agent's stale-input rule acts). A disc
        the model does not have is ignored."""
        if not 0 <= disc < self.model.n_sonars:
            return
        if math.isnan(range_m):
            self.undecodable += 1
            return
        m = self.model
        self._readings[disc] = min(max(range_m, m.sonar_min_m), m.sonar_max_m)

    def fresh(self, now_ns: int) -> bool:
        """Whether the robot's odometry is fresh enough to report and drive on."""
        return self._odom is not None and now_ns - self._odom.t_ns <= STALE_ODOMETRY_NS

    def twist(self, now_ns: int) -> tuple[float, float]:
        """The velocity (m/s, rad/s) to ask of the robot now: the client's command, or 0 when
        closed, disabled or the odometry is stale. The watchdog (no packet for 2 s) drops the
        command, as the firmware does: the robot stays stopped until the next motion command.
        Speeding up follows the model's acceleration limits (a Pioneer's firmware ramps;
        a ROS base may not); slowing down is passed at once (the base brakes within its own
        limits)."""
        rx = self._last_rx_ns
        if rx is not None and now_ns - rx > WATCHDOG_NS:
            self._v_m_s = self._omega_rad_s = 0.0
        target = (
            (self._v_m_s, self._omega_rad_s)
            if self._open and self._enabled and self.fresh(now_ns)
            else (0.0, 0.0)
        )
        # At most one SIP period of acceleration per call: no credit saved up while idle.
        since_ns = now_ns - self._asked_ns if self._asked_ns is not None else 0
        dt_s = min(max(0, since_ns), SIP_PERIOD_NS) / _NS
        m = self.model
        v, w = self._asked
        self._asked = (
            _ramp(v, target[0], m.max_accel_m_s2 * dt_s),
            _ramp(w, target[1], m.max_alpha_rad_s2 * dt_s),
        )
        self._asked_ns = now_ns
        return self._asked

    # --- the client's side ---------------------------------------------------------------

    def feed(self, data: bytes, now_ns: int) -> None:
        """Bytes from the client: every complete packet is acted on; replies are queued."""
        for body in self._parser.feed(data):
            try:
                cmd, arg = arcos.decode_command(body)
            except SchemaError:
                self.undecodable += 1
                continue
            self._last_rx_ns = now_ns
            if self._open:
                self._on_command(cmd, arg, now_ns)
            else:
                self._on_handshake(cmd, now_ns)

    def take_output(self, now_ns: int) -> bytes:
        """Everything to send now: queued replies, and a SIP when one is due and the odometry
        is fresh (the SIP clock keeps running while it is stale: no burst when it returns)."""
        if self._open and now_ns >= self._next_sip_ns:
            periods = 1 + (now_ns - self._next_sip_ns) // SIP_PERIOD_NS
            self._next_sip_ns += periods * SIP_PERIOD_NS
            if self.fresh(now_ns):
                self._out += self._sip()
        out, self._out = bytes(self._out), bytearray()
        return out

    def next_due_ns(self) -> int | None:
        """When the next SIP is due (monotonic ns), None while closed."""
        return self._next_sip_ns if self._open else None

    def _on_handshake(self, cmd: int, now_ns: int) -> None:
        # OPEN and SYNC1 are the same packet: after SYNC2 it opens, before it is echoed.
        if cmd == Command.OPEN and self._synced:
            self._open = True
            self._enabled = True
            self._sonar_on = True
            self._v_m_s = self._omega_rad_s = 0.0
            self._reset_origin()
            self._readings.clear()
            self._next_sip_ns = now_ns + SIP_PERIOD_NS
        elif cmd in (arcos.SYNC0, arcos.SYNC1):
            self._synced = False
            self._out += arcos.encode_command(cmd)
        elif cmd == arcos.SYNC2:
            self._out += arcos.encode_sync2_reply(self._name, "ROS2", self.model.name)
            self._synced = True
        else:
            self.ignored += 1

    def _on_command(self, cmd: int, arg: object, now_ns: int) -> None:
        num = arg if isinstance(arg, int) else 0
        if cmd in (Command.PULSE, Command.OPEN):
            return
        if cmd == Command.CLOSE:
            self._open = self._synced = False
            self._v_m_s = self._omega_rad_s = 0.0
        elif cmd == Command.ENABLE:
            self._enabled = num != 0
            self._v_m_s = self._omega_rad_s = 0.0
        elif cmd == Command.VEL:
            self._v_m_s = _cap(arcos.vel_arg_to_m_s(num), self._max_v_m_s)
        elif cmd in (Command.RVEL, Command.ROTATE):
            self._omega_rad_s = _cap(arcos.rvel_arg_to_rad_s(num), self._max_omega_rad_s)
        elif cmd == Command.VEL2:
            left, right = arcos.decode_vel2(num)
            v, w = arcos.wheel_speeds_to_twist(left * 0.02, right * 0.02, self._factors)
            self._v_m_s = _cap(v, self._max_v_m_s)
            self._omega_rad_s = _cap(w, self._max_omega_rad_s)
        elif cmd == Command.SETV:
            self._max_v_m_s = min(abs(num) / 1000.0, self.model.max_v_m_s)
        elif cmd == Command.SETRV:
            self._max_omega_rad_s = min(math.radians(abs(num)), self.model.max_omega_rad_s)
        elif cmd in (Command.STOP, Command.E_STOP):
            self._v_m_s = self._omega_rad_s = 0.0
        elif cmd == Command.SETO:
            self._reset_origin()
        elif cmd == Command.SONAR:
            self._sonar_on = num != 0
        elif cmd == Command.CONFIG:
            self._out += arcos.encode_config(self._config())
        else:
            self.ignored += 1

    def _reset_origin(self) -> None:
        """The client's odometry reads (0, 0, 0) here (OPEN, SETO), as a Pioneer's does."""
        o = self._odom
        self._origin = (o.x_m, o.y_m, o.theta_rad) if o is not None else (0.0, 0.0, 0.0)

    def _config(self) -> arcos.RobotConfig:
        """The CONFIG reply up to the SIP cycle (firmware may end it early: the rest unknown):
        the model's speed and acceleration ceilings in mm/s, deg/s, mm/s^2 and deg/s^2."""
        m = self.model
        return arcos.RobotConfig(
            robot_type="ROS2",
            subtype=m.name,
            serial="ROS2",
            four_mots=0,
            rot_vel_top_deg_s=round(math.degrees(m.max_omega_rad_s)),
            trans_vel_top_mm_s=round(m.max_v_m_s * 1000.0),
            rot_accel_top_deg_s2=round(math.degrees(m.max_alpha_rad_s2)),
            trans_accel_top_mm_s2=round(max(m.max_accel_m_s2, m.max_decel_m_s2) * 1000.0),
            pwm_max=0,
            name=self._name,
            sip_cycle_ms=SIP_PERIOD_NS // 1_000_000,
        )

    def _sip(self) -> bytes:
        odom = self._odom
        if odom is None:
            return b""
        f = self._factors
        x_m, y_m, th_rad = relative(self._origin, (odom.x_m, odom.y_m, odom.theta_rad))
        left, right = arcos.twist_to_wheel_speeds(odom.v_m_s, odom.omega_rad_s, f)
        moving = abs(odom.v_m_s) > _MOVING_EPS or abs(odom.omega_rad_s) > _MOVING_EPS
        readings: tuple[tuple[int, int], ...] = ()
        if self._sonar_on:
            readings = tuple(
                (disc, arcos.range_m_to_raw(r, f)) for disc, r in self._readings.items()
            )[:_MAX_READINGS]
        self._readings.clear()
        sip = arcos.Sip(
            type=arcos.SIP_MOVING if moving else arcos.SIP_STOPPED,
            x_raw=arcos.dist_m_to_raw(x_m, f),
            y_raw=arcos.dist_m_to_raw(y_m, f),
            th_raw=arcos.theta_rad_to_raw(th_rad, f),
            left_vel_raw=arcos.vel_m_s_to_raw(left, f),
            right_vel_raw=arcos.vel_m_s_to_raw(right, f),
            battery_dv=0,  # unknown: a ROS 2 robot's battery is not on this link
            stall_bump=0,
            control=0,
            flags=(1 if self._enabled else 0) | (0x1E if self._sonar_on else 0),
            compass=0,
            sonars=readings,
            battery_x10=0,
            charge_state=0,
            rot_vel_raw=arcos.rot_vel_rad_s_to_raw(odom.omega_rad_s),
        )
        return arcos.encode_sip(sip)


class FacePipe:
    """An :class:`ArcosFace` as a byte pipe for a client's threads: what the transport of a
    ``ros2:`` link does, without ROS (:class:`fleet.ros2.link.Ros2Transport` feeds it the
    robot's topics and publishes what ``on_twist`` is given).

    ``on_twist(v_m_s, omega_rad_s)`` is called (under the pipe's lock) at every SIP while the
    robot is open, zero included (a base with a cmd_vel timeout of its own then stops if this
    process dies), when a command from the client changes it, and when time alone slows it
    (the watchdog, stale odometry): the owner calls :meth:`tick` every few tens of ms, so that
    such a stop does not wait for the client.

    Raises (``write``, ``read``): :class:`~fleet.ros2.errors.Ros2Error` once closed.
    """

    def __init__(
        self,
        face: ArcosFace,
        name: str,
        on_twist: Callable[[float, float], None],
        clock: Callable[[], int],
    ) -> None:
        self.face = face
        self._name = name
        self._on_twist = on_twist
        self._clock = clock
        self._cond = threading.Condition()
        self._last_twist: tuple[float, float] | None = None
        self._closed = False

    @property
    def name(self) -> str:
        """The link's name, for messages."""
        return self._name

    def odometry(self, odom: Odometry) -> None:
        """The robot's newest odometry."""
        with self._cond:
            self.face.set_odometry(odom)
            self._cond.notify_all()

    def ranges(self, readings: Iterable[tuple[int, float]]) -> None:
        """Newest ranges: (disc, m) pairs."""
        with self._cond:
            for disc, r in readings:
                self.face.set_range(disc, r)

    def wait_fresh(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (s) for fresh odometry; whether it came."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self.face.fresh(self._clock()):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return False
                self._cond.wait(remaining)
        return True

    def tick(self) -> None:
        """Act on time passing even while the client neither reads nor writes: a watchdog
        that trips or odometry that goes stale asks the robot to stop now."""
        with self._cond:
            if not self._closed:
                self._twist(self._clock(), "timer")

    def write(self, data: bytes) -> None:
        """Packets from the client, acted on at once (a motion command goes out now)."""
        with self._cond:
            self._check_open()
            now = self._clock()
            self.face.feed(data, now)
            self._twist(now, "write")
            self._cond.notify_all()

    def read(self, timeout_s: float) -> bytes:
        """Replies and SIPs within ``timeout_s`` (s), ``b""`` on timeout."""
        with self._cond:
            deadline = self._clock() + int(max(0.0, timeout_s) * _NS)
            while True:
                self._check_open()
                now = self._clock()
                due = self.face.next_due_ns()
                out = self.face.take_output(now)
                if due is not None and now >= due:
                    self._twist(now, "sip")
                if out or now >= deadline:
                    return out
                nxt = self.face.next_due_ns()  # past ``now`` once a due SIP was taken
                wake = deadline if nxt is None else min(deadline, nxt)
                self._cond.wait((wake - now) / _NS)

    def read_available(self) -> bytes:
        """What is there now, without waiting."""
        return self.read(0.0)

    def close(self) -> None:
        """Closed for the client; a robot asked to move is asked to stop. Idempotent."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            if self._last_twist not in (None, (0.0, 0.0)):
                self._on_twist(0.0, 0.0)
            self._cond.notify_all()

    def _check_open(self) -> None:
        if self._closed:
            raise Ros2Error(f"link {self._name} is closed")

    def _twist(self, now_ns: int, why: Literal["sip", "write", "timer"]) -> None:
        v, w = self.face.twist(now_ns)
        last = self._last_twist
        if why == "sip":
            send = self.face.is_open or (v, w) != last
        elif why == "write" or last is None:
            send = (v, w) != last
        else:  # the timer: only a slow-down
            send = abs(v) < abs(last[0]) or abs(w) < abs(last[1])
        if send:
            self._on_twist(v, w)
            self._last_twist = (v, w)


def _ramp(current: float, target: float, max_step: float) -> float:
    """``current`` toward ``target``: at once when slowing down (toward 0, or through it to 0),
    by at most ``max_step`` when speeding up."""
    if abs(target) <= abs(current) and target * current >= 0.0:
        return target
    if target * current < 0.0:
        return 0.0  # reversing: stop first (at once), then speed up the other way
    return current + max(-max_step, min(max_step, target - current))


def _cap(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


def scan_to_discs(
    model: RobotModel,
    angle_min_rad: float,
    angle_increment_rad: float,
    ranges_m: Sequence[float],
    range_min_m: float,
    range_max_m: float,
) -> np.ndarray:
    """A laser scan (its frame at the model's ``scanner_xy_m``, turned by ``scanner_yaw_rad``)
    as one range per disc of ``model``: for each disc, the distance from the disc to the
    nearest beam end inside its cone (heading +- half the beam width, seen from the disc); inf
    where none is (nothing seen). Beams outside [range_min, range_max] or not finite are no
    echo."""
    r = np.asarray(ranges_m, dtype=float)
    a = model.scanner_yaw_rad + angle_min_rad + angle_increment_rad * np.arange(r.shape[0])
    echo = np.isfinite(r) & (r >= range_min_m) & (r <= range_max_m)
    ox, oy = model.scanner_xy_m
    px, py = ox + (r * np.cos(a))[echo], oy + (r * np.sin(a))[echo]
    dx = px[None, :] - model.sonar_xy_m[:, 0:1]
    dy = py[None, :] - model.sonar_xy_m[:, 1:2]
    off = np.arctan2(dy, dx) - model.sonar_heading_rad[:, None]
    inside = np.abs(np.arctan2(np.sin(off), np.cos(off))) <= 0.5 * model.sonar_beam_rad
    dist = np.where(inside, np.hypot(dx, dy), np.inf)
    return dist.min(axis=1) if dist.shape[1] else np.full(model.n_sonars, np.inf)
