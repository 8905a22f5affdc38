"""ARCOS / P2OS wire codec for Pioneer robots and MobileSim/AMRISim: pure functions, no I/O.

A packet on the wire is ``FA FB | N | body | chk_hi chk_lo`` where the *body* is the
command or packet-type byte followed by its arguments and ``N = len(body) + 2``. Every
integer inside a body is little-endian; only the checksum is big-endian
(docs/arcos.md, section "Framing").

This module is the only place in the project where firmware units (mm, mm/s, deg, deg/s,
0.1 deg/s, decivolts, encoder ticks) appear. Everything handed out in SI carries its unit
in its name (``x_m``, ``theta_rad``, ``v_m_s``, ``omega_rad_s``, ``range_m``); raw firmware
values carry ``_raw`` (or their firmware unit: ``_mm``, ``_deg``, ``_20mm_s``).

Contents:
    * constants: :class:`Command`, ``SYNC0``/``SYNC1``/``SYNC2``, SIP types, argument types;
    * framing: :func:`checksum`, :func:`frame`, :class:`StreamParser`;
    * client commands: :func:`encode_command`, :func:`encode_vel`, :func:`encode_rvel`,
      :func:`encode_vel2`, :func:`encode_sim_set_pose`, and the server-side
      :func:`decode_command`, :func:`decode_vel2`;
    * the SYNC2 reply: :func:`encode_sync2_reply`, :func:`decode_sync2_reply`;
    * the CONFIG (18) reply, packet type 0x20: :class:`RobotConfig`, :func:`decode_config`,
      :func:`encode_config`;
    * per-model :class:`ConversionFactors` and :func:`factors_for`;
    * the standard SIP: :class:`Sip`, :func:`encode_sip`, :func:`decode_sip`;
    * raw <-> SI helpers (both directions, the simulator needs the inverse ones);
    * :class:`Rollover`, ARIA's 15-bit position rollover.

Every malformed input raises :class:`fleet.schemas.errors.SchemaError`, except
:meth:`StreamParser.feed`, which never raises and counts what it drops.
"""

from __future__ import annotations

import itertools
import math
import struct
from dataclasses import dataclass
from enum import IntEnum

from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import wrap_angle

__all__ = [
    "ARG_INT",
    "ARG_NEG_INT",
    "ARG_STR",
    "CONFIG_REPLY",
    "HEADER",
    "HOSTBAUD_CODES",
    "MAX_BODY_LEN",
    "MAX_LENGTH_BYTE",
    "SIMSTAT_REPLY",
    "SIP_MOVING",
    "SIP_STOPPED",
    "SIP_TYPES",
    "SYNC0",
    "SYNC1",
    "SYNC2",
    "Command",
    "ConversionFactors",
    "RobotConfig",
    "Rollover",
    "SimStat",
    "Sip",
    "StreamParser",
    "checksum",
    "decode_command",
    "decode_config",
    "decode_sim_stat",
    "decode_sip",
    "decode_sync2_reply",
    "decode_vel2",
    "dist_m_to_raw",
    "dist_raw_to_m",
    "encode_command",
    "encode_config",
    "encode_rvel",
    "encode_sim_set_pose",
    "encode_sim_stat",
    "encode_sip",
    "encode_sync2_reply",
    "encode_vel",
    "encode_vel2",
    "factors_for",
    "frame",
    "is_sip",
    "range_m_to_raw",
    "range_raw_to_m",
    "rot_vel_rad_s_to_raw",
    "rot_vel_raw_to_rad_s",
    "rvel_arg_to_rad_s",
    "signed_pos15",
    "theta_rad_to_raw",
    "theta_raw_to_rad",
    "twist_to_wheel_speeds",
    "vel_arg_to_m_s",
    "vel_m_s_to_raw",
    "vel_raw_to_m_s",
    "wheel_speeds_to_twist",
]

# --------------------------------------------------------------------------- constants

HEADER = b"\xfa\xfb"
"""The two sync bytes that start every packet."""

MAX_BODY_LEN = 200
"""Largest body (command/type byte + arguments) this module will build, in bytes."""

MAX_LENGTH_BYTE = 204
"""Largest N (length byte) accepted by :class:`StreamParser` by default; ARCOS ignores more."""

ARG_INT = 0x3B
"""Argument type byte: positive integer, followed by uint16 LE."""
ARG_NEG_INT = 0x1B
"""Argument type byte: negative integer, followed by uint16 LE of its absolute value."""
ARG_STR = 0x2B
"""Argument type byte: string, followed by a length byte and that many chars."""

SYNC0 = 0
"""First connection packet type (same byte as PULSE)."""
SYNC1 = 1
"""Second connection packet type (same byte as OPEN)."""
SYNC2 = 2
"""Third connection packet type (same byte as CLOSE); the reply carries name/class/subclass."""

SIP_STOPPED = 0x32
"""Standard SIP type when the robot is not moving."""
SIP_MOVING = 0x33
"""Standard SIP type when the robot is moving."""
SIP_TYPES = frozenset({SIP_STOPPED, SIP_MOVING})
"""Packet types decoded as a standard SIP (ARIA's processMotorPacket accepts these two)."""

CONFIG_REPLY = 0x20
"""Packet type of the reply to CONFIG (18)."""

SIMSTAT_REPLY = 0x62
"""Packet type of a simulator's reply to SIM_STAT (237): MobileSim, AMRISim, ``fleet sim``."""

HOSTBAUD_CODES: dict[int, int] = {9600: 0, 19200: 1, 38400: 2, 57600: 3, 115200: 4}
"""Serial baud rate (bit/s) -> HOSTBAUD (50) argument."""


class Command(IntEnum):
    """ARCOS client command numbers (docs/arcos.md, section "Commands")."""

    PULSE = 0
    OPEN = 1
    CLOSE = 2
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    CONFIG = 18
    RVEL = 21
    SETRA = 23
    SONAR = 28
    STOP = 29
    VEL2 = 32
    BUMPSTALL = 44
    SONAR_CYCLE = 48
    HOSTBAUD = 50
    E_STOP = 55
    ESTALL = 56
    SIM_SET_POSE = 224
    SIM_RESET = 225
    SIM_STAT = 237
    SIM_EXIT = 239


_U16 = struct.Struct("<H")
_POSE = struct.Struct("<iii")
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_INT16_MIN, _INT16_MAX = -(2**15), 2**15 - 1

# --------------------------------------------------------------------------- framing


def checksum(body: bytes) -> int:
    """ARCOS checksum of a packet body (type/command byte through the last argument byte).

    Adds big-endian 16-bit pairs ``(b[i] << 8) | b[i+1]`` masking to 0xFFFF after each add;
    an odd leftover byte is XORed into the low byte. Returns an int in 0..0xFFFF.
    """
    c = 0
    n = len(body)
    i = 0
    while n > 1:
        c = (c + ((body[i] << 8) | body[i + 1])) & 0xFFFF
        n -= 2
        i += 2
    if n > 0:
        c ^= body[i]
    return c


def frame(body: bytes) -> bytes:
    """Wrap a body into a full packet: ``FA FB``, N, the body, checksum high byte first.

    Raises:
        SchemaError: the body is empty or longer than :data:`MAX_BODY_LEN` bytes.
    """
    body = bytes(body)
    if not body:
        raise SchemaError("ARCOS packet body is empty (it needs at least the type byte)")
    if len(body) > MAX_BODY_LEN:
        raise SchemaError(
            f"ARCOS packet body of {len(body)} bytes exceeds the {MAX_BODY_LEN}-byte limit"
        )
    c = checksum(body)
    return HEADER + bytes((len(body) + 2,)) + body + bytes((c >> 8, c & 0xFF))


class StreamParser:
    """Incremental packet splitter for a byte stream in either direction.

    :meth:`feed` returns the bodies (type/command byte + arguments, without header, length
    or checksum) of every complete, valid packet found so far. Partial packets wait for
    more bytes; bytes before a header are garbage; a packet with a bad length byte or a
    bad checksum is dropped, and the search for the next ``FA FB`` restarts one byte after
    the rejected header, so a good packet hidden inside the rejected span is still found.

    The buffer never holds more than one maximal packet (``max_length + 3`` bytes) between
    calls. :meth:`feed` never raises.

    Attributes:
        dropped: packets rejected for a bad length byte or a bad checksum.
        garbage_bytes: bytes discarded outside valid packets (rejected headers included).
        packets: valid packets returned so far.
    """

    def __init__(self, max_length: int = MAX_LENGTH_BYTE) -> None:
        """Args:
        max_length: largest acceptable length byte N (3..255); N counts body + checksum.
        """
        if not 3 <= max_length <= 255:
            raise SchemaError(f"max_length must be in 3..255, got {max_length}")
        self._max_length = max_length
        self._buf = bytearray()
        self.dropped = 0
        self.garbage_bytes = 0
        self.packets = 0

    @property
    def pending(self) -> int:
        """Bytes buffered, waiting for the rest of a packet."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes (counted as garbage); counters are kept."""
        self.garbage_bytes += len(self._buf)
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[bytes]:
        """Add bytes from the stream; return the bodies of the packets they completed."""
        try:
            chunk = bytes(data)
        except (TypeError, ValueError):
            return []
        buf = self._buf
        buf += chunk
        out: list[bytes] = []
        pos = 0
        size = len(buf)
        while True:
            start = buf.find(HEADER, pos)
            if start < 0:
                # Keep a trailing 0xFA: it may be the first half of the next header.
                keep = size - 1 if size > pos and buf[size - 1] == HEADER[0] else size
                self.garbage_bytes += keep - pos
                pos = keep
                break
            self.garbage_bytes += start - pos
            pos = start
            if size - pos < 3:
                break
            n = buf[pos + 2]
            if n < 3 or n > self._max_length:
                self.dropped += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            end = pos + 3 + n
            if size < end:
                break
            body = bytes(buf[pos + 3 : end - 2])
            if checksum(body) != ((buf[end - 2] << 8) | buf[end - 1]):
                self.dropped += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            out.append(body)
            self.packets += 1
            pos = end
        del buf[:pos]
        return out


# --------------------------------------------------------------------------- commands


def _int_arg(value: int) -> bytes:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SchemaError(f"ARCOS integer argument must be an int, got {type(value).__name__}")
    if not -0xFFFF <= value <= 0xFFFF:
        raise SchemaError(f"ARCOS integer argument {value} is outside -65535..65535")
    if value >= 0:
        return bytes((ARG_INT,)) + _U16.pack(value)
    return bytes((ARG_NEG_INT,)) + _U16.pack(-value)


def _cmd_byte(cmd: int) -> int:
    if isinstance(cmd, bool) or not isinstance(cmd, int) or not 0 <= cmd <= 255:
        raise SchemaError(f"ARCOS command number must be an int in 0..255, got {cmd!r}")
    return int(cmd)


def encode_command(cmd: int, arg: int | str | bytes | None = None) -> bytes:
    """A full framed client command packet.

    Args:
        cmd: command number (a :class:`Command` or any int 0..255; also SYNC0/1/2).
        arg: ``None`` for no argument; an int in -65535..65535 (``0x3B`` + uint16 LE when
            >= 0, ``0x1B`` + uint16 LE of the absolute value when < 0); a str (ASCII) or
            bytes, sent as ``0x2B`` + length byte + chars.

    Raises:
        SchemaError: bad command number, argument type or range, or the packet would be
            longer than :data:`MAX_BODY_LEN`.
    """
    body = bytes((_cmd_byte(cmd),))
    if isinstance(arg, str | bytes | bytearray):
        if isinstance(arg, str):
            try:
                raw = arg.encode("ascii")
            except UnicodeEncodeError:
                raise SchemaError(f"ARCOS string argument {arg!r} is not ASCII") from None
        else:
            raw = bytes(arg)
        if len(raw) > MAX_BODY_LEN - 3:
            raise SchemaError(
                f"ARCOS string argument of {len(raw)} bytes exceeds {MAX_BODY_LEN - 3}"
            )
        body += bytes((ARG_STR, len(raw))) + raw
    elif arg is not None:
        body += _int_arg(arg)
    return frame(body)


def _check_int(name: str, value: int, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise SchemaError(f"{name} must be an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise SchemaError(f"{name}={value} is outside {lo}..{hi}")
    return value


def encode_sim_set_pose(x_mm: int, y_mm: int, th_deg: int) -> bytes:
    """SIM_SET_POSE (224): one argument-type byte ``0x3B``, then x, y, theta as int32 LE.

    Args:
        x_mm, y_mm: true position in the simulator's world (mm).
        th_deg: true heading (deg, counter-clockwise).

    Raises:
        SchemaError: a value is not an int or does not fit int32.
    """
    for name, v in (("x_mm", x_mm), ("y_mm", y_mm), ("th_deg", th_deg)):
        _check_int(name, v, _INT32_MIN, _INT32_MAX)
    return frame(bytes((Command.SIM_SET_POSE, ARG_INT)) + _POSE.pack(x_mm, y_mm, th_deg))


def encode_vel2(left_20mm_s: int, right_20mm_s: int) -> bytes:
    """VEL2 (32): independent wheel speeds, each a signed byte in units of 20 mm/s.

    The high byte of the 16-bit argument is the left wheel, the low byte the right. As
    ARIA's ``com2Bytes`` does (it passes the 16 bits through a C ``short``), a value whose
    top bit is set goes out as a negative int argument (``0x1B`` + absolute value);
    :func:`decode_vel2` undoes either form.

    Raises:
        SchemaError: a speed is outside -128..127.
    """
    _check_int("left_20mm_s", left_20mm_s, -128, 127)
    _check_int("right_20mm_s", right_20mm_s, -128, 127)
    word = ((left_20mm_s & 0xFF) << 8) | (right_20mm_s & 0xFF)
    if word >= 0x8000:
        word -= 0x10000
    return encode_command(Command.VEL2, word)


def decode_vel2(arg: int) -> tuple[int, int]:
    """The (left, right) wheel speeds (units of 20 mm/s, signed) of a VEL2 int argument."""
    word = arg & 0xFFFF
    left, right = word >> 8, word & 0xFF
    return (left - 256 if left >= 128 else left), (right - 256 if right >= 128 else right)


def _clamp_int16(value: float) -> int:
    return int(min(max(round(value), _INT16_MIN), _INT16_MAX))


def _finite(name: str, value: float) -> float:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise SchemaError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(f):
        raise SchemaError(f"{name} must be finite, got {value!r}")
    return f


def encode_vel(v_m_s: float) -> bytes:
    """VEL (11) with a signed translational speed given in m/s (sent as mm/s, rounded).

    The value is clamped to the int16 range (±32.767 m/s); the firmware applies its own
    limits. Raises SchemaError for a non-finite speed.
    """
    return encode_command(Command.VEL, _clamp_int16(_finite("v_m_s", v_m_s) * 1000.0))


def encode_rvel(omega_rad_s: float) -> bytes:
    """RVEL (21) with a rotational speed in rad/s, + counter-clockwise (sent as deg/s, rounded).

    Clamped to the int16 range. Raises SchemaError for a non-finite speed.
    """
    deg_s = math.degrees(_finite("omega_rad_s", omega_rad_s))
    return encode_command(Command.RVEL, _clamp_int16(deg_s))


def vel_arg_to_m_s(arg: int) -> float:
    """A VEL (11) argument (mm/s) in m/s."""
    return arg / 1000.0


def rvel_arg_to_rad_s(arg: int) -> float:
    """An RVEL (21) argument (deg/s, + counter-clockwise) in rad/s."""
    return math.radians(arg)


def decode_command(packet_body: bytes) -> tuple[int, int | bytes | tuple[int, int, int] | None]:
    """Parse a client command body (as returned by :class:`StreamParser`), server side.

    Returns ``(cmd, arg)`` where ``arg`` is ``None`` (no argument), a signed int (from
    ``0x3B``/``0x1B``), the bytes of a string argument (``0x2B``), or for SIM_SET_POSE
    (224) the tuple ``(x_mm, y_mm, th_deg)`` of int32s.

    Raises:
        SchemaError: empty body, unknown argument type, or wrong argument length.
    """
    body = bytes(packet_body)
    if not body:
        raise SchemaError("empty ARCOS command body")
    cmd = body[0]
    if len(body) == 1:
        return cmd, None
    kind = body[1]
    if cmd == Command.SIM_SET_POSE and len(body) == 2 + _POSE.size:
        if kind != ARG_INT:
            raise SchemaError(f"SIM_SET_POSE argument type 0x{kind:02x}, expected 0x3B")
        return cmd, _POSE.unpack_from(body, 2)
    if kind in (ARG_INT, ARG_NEG_INT):
        if len(body) != 4:
            raise SchemaError(f"command {cmd}: int argument of {len(body) - 2} bytes, expected 2")
        value = _U16.unpack_from(body, 2)[0]
        return cmd, (value if kind == ARG_INT else -value)
    if kind == ARG_STR:
        if len(body) < 3 or len(body) != 3 + body[2]:
            raise SchemaError(f"command {cmd}: string argument length does not match the packet")
        return cmd, body[3:]
    raise SchemaError(f"command {cmd}: unknown argument type 0x{kind:02x}")


# --------------------------------------------------------------------------- SYNC2 reply


def _cstring(name: str, value: str) -> bytes:
    if not isinstance(value, str):
        raise SchemaError(f"{name} must be a str, got {type(value).__name__}")
    try:
        raw = value.encode("latin-1")
    except UnicodeEncodeError:
        raise SchemaError(f"{name} {value!r} is not latin-1") from None
    if b"\0" in raw:
        raise SchemaError(f"{name} {value!r} contains a NUL")
    return raw + b"\0"


def encode_sync2_reply(name: str, cls: str, subclass: str) -> bytes:
    """The robot's framed reply to SYNC2: type byte 2 and three NUL-terminated strings.

    Raises:
        SchemaError: a string contains NUL, is not latin-1, or the packet is too long.
    """
    body = (
        bytes((SYNC2,))
        + _cstring("name", name)
        + _cstring("cls", cls)
        + _cstring("subclass", subclass)
    )
    return frame(body)


def decode_sync2_reply(body: bytes) -> tuple[str, str, str]:
    """``(name, class, subclass)`` from a SYNC2 reply body; a missing final NUL is tolerated.

    Raises:
        SchemaError: not type 2, or fewer than three strings.
    """
    body = bytes(body)
    if not body or body[0] != SYNC2:
        raise SchemaError("not a SYNC2 reply (type byte is not 2)")
    parts = body[1:].split(b"\0")
    if len(parts) < 3:
        raise SchemaError(f"SYNC2 reply holds {len(parts)} strings, expected 3")
    name, cls, sub = (p.decode("latin-1") for p in parts[:3])
    return name, cls, sub


# --------------------------------------------------------------------------- CONFIG reply

# (field, kind) in the order ARIA's ArConfigPacketReader reads them (docs/arcos.md,
# "CONFIG reply"); kinds: "s" NUL-terminated string, "B" uint8, "H" uint16 LE.
# A table in packet order, several fields per row so it reads beside the reference (fmt: skip).
_CONFIG_FIELDS: tuple[tuple[str, str], ...] = (
    ("robot_type", "s"), ("subtype", "s"), ("serial", "s"), ("four_mots", "B"),
    ("rot_vel_top_deg_s", "H"), ("trans_vel_top_mm_s", "H"),
    ("rot_accel_top_deg_s2", "H"), ("trans_accel_top_mm_s2", "H"), ("pwm_max", "H"),
    ("name", "s"), ("sip_cycle_ms", "B"), ("host_baud", "B"), ("aux1_baud", "B"),
    ("has_gripper", "H"), ("front_sonar", "H"), ("rear_sonar", "B"),
    ("low_battery_dv", "H"), ("rev_count", "H"), ("watchdog_ms", "H"), ("normal_mpacs", "B"),
    ("stall_val", "H"), ("stall_count", "H"), ("joy_vel_mm_s", "H"), ("joy_rot_vel_deg_s", "H"),
    ("rot_vel_max_deg_s", "H"), ("trans_vel_max_mm_s", "H"),
    ("rot_accel_deg_s2", "H"), ("rot_decel_deg_s2", "H"),
    ("rot_kp", "H"), ("rot_kv", "H"), ("rot_ki", "H"),
    ("trans_accel_mm_s2", "H"), ("trans_decel_mm_s2", "H"),
    ("trans_kp", "H"), ("trans_kv", "H"), ("trans_ki", "H"),
    ("front_bumps", "B"), ("rear_bumps", "B"), ("has_charger", "B"), ("sonar_cycle_ms", "B"),
)  # fmt: skip
_CONFIG_REQUIRED = 2  # robot_type and subtype: without them it is not a CONFIG reply


@dataclass(frozen=True)
class RobotConfig:
    """The robot's reply to CONFIG (18), packet type 0x20, in firmware units.

    Field order is ARIA's. Older firmware ends the packet early: every field after
    ``subtype`` is None when the packet ended before it. ``*_top_*`` fields are the firmware
    ceilings; the fields without "top" are the current settings (SETV, SETRV, SETA, SETRA
    change them, up to the ceilings). Speeds in mm/s and deg/s, accelerations in mm/s^2 and
    deg/s^2, times in ms, voltages in 0.1 V. ``extra`` keeps any later bytes verbatim.
    """

    robot_type: str
    subtype: str
    serial: str | None = None
    four_mots: int | None = None
    rot_vel_top_deg_s: int | None = None
    trans_vel_top_mm_s: int | None = None
    rot_accel_top_deg_s2: int | None = None
    trans_accel_top_mm_s2: int | None = None
    pwm_max: int | None = None
    name: str | None = None
    sip_cycle_ms: int | None = None
    host_baud: int | None = None
    aux1_baud: int | None = None
    has_gripper: int | None = None
    front_sonar: int | None = None
    rear_sonar: int | None = None
    low_battery_dv: int | None = None
    rev_count: int | None = None
    watchdog_ms: int | None = None
    normal_mpacs: int | None = None
    stall_val: int | None = None
    stall_count: int | None = None
    joy_vel_mm_s: int | None = None
    joy_rot_vel_deg_s: int | None = None
    rot_vel_max_deg_s: int | None = None
    trans_vel_max_mm_s: int | None = None
    rot_accel_deg_s2: int | None = None
    rot_decel_deg_s2: int | None = None
    rot_kp: int | None = None
    rot_kv: int | None = None
    rot_ki: int | None = None
    trans_accel_mm_s2: int | None = None
    trans_decel_mm_s2: int | None = None
    trans_kp: int | None = None
    trans_kv: int | None = None
    trans_ki: int | None = None
    front_bumps: int | None = None
    rear_bumps: int | None = None
    has_charger: int | None = None
    sonar_cycle_ms: int | None = None
    extra: bytes = b""

    # -- SI views; None when the robot did not report the field (or reported 0)
    @staticmethod
    def _pos(value: int | None, scale: float) -> float | None:
        return None if not value else value * scale

    @property
    def max_v_m_s(self) -> float | None:
        """The firmware's top translational speed (m/s), TransVelTop."""
        return self._pos(self.trans_vel_top_mm_s, 1e-3)

    @property
    def max_omega_rad_s(self) -> float | None:
        """The firmware's top rotational speed (rad/s), RotVelTop."""
        return self._pos(self.rot_vel_top_deg_s, math.pi / 180.0)

    @property
    def current_v_m_s(self) -> float | None:
        """The current maximum translational speed (m/s), TransVelMax (SETV changes it)."""
        return self._pos(self.trans_vel_max_mm_s, 1e-3)

    @property
    def current_omega_rad_s(self) -> float | None:
        """The current maximum rotational speed (rad/s), RotVelMax (SETRV changes it)."""
        return self._pos(self.rot_vel_max_deg_s, math.pi / 180.0)

    @property
    def max_accel_m_s2(self) -> float | None:
        """The firmware's top translational acceleration (m/s^2), TransAccelTop."""
        return self._pos(self.trans_accel_top_mm_s2, 1e-3)

    @property
    def max_alpha_rad_s2(self) -> float | None:
        """The firmware's top rotational acceleration (rad/s^2), RotAccelTop."""
        return self._pos(self.rot_accel_top_deg_s2, math.pi / 180.0)

    @property
    def sonar_count(self) -> int | None:
        """Sonar discs the robot says it has: 8 per ring present (front, rear); None unknown."""
        if self.front_sonar is None:
            return None
        return 8 * (self.front_sonar != 0) + 8 * bool(self.rear_sonar)


def decode_config(body: bytes) -> RobotConfig:
    """Parse a CONFIG reply body (type byte 0x20 first, no header/length/checksum).

    A packet may end after any field (older firmware); fields it does not reach are None.

    Raises:
        SchemaError: not type 0x20, no type and subtype strings, or a field cut in half.
    """
    body = bytes(body)
    if not body or body[0] != CONFIG_REPLY:
        raise SchemaError("not a CONFIG reply (type byte is not 0x20)")
    values: dict[str, object] = {}
    pos = 1
    for k, (name, kind) in enumerate(_CONFIG_FIELDS):
        if pos >= len(body):
            if k < _CONFIG_REQUIRED:
                raise SchemaError(f"CONFIG reply ends before its {name} string")
            break
        if kind == "s":
            end = body.find(b"\0", pos)
            if end < 0:
                raise SchemaError(f"CONFIG reply: {name} string has no NUL")
            values[name] = body[pos:end].decode("latin-1")
            pos = end + 1
        elif kind == "B":
            values[name] = body[pos]
            pos += 1
        else:
            if pos + 2 > len(body):
                raise SchemaError(f"CONFIG reply truncated inside {name}")
            values[name] = _U16.unpack_from(body, pos)[0]
            pos += 2
    # The values come from _CONFIG_FIELDS, whose names and kinds are the class's fields: a
    # table the checker cannot follow, hence the one ignore.
    return RobotConfig(**values, extra=body[pos:])  # type: ignore[arg-type]


def encode_config(config: RobotConfig) -> bytes:
    """A full framed CONFIG reply (type 0x20) with ``config``'s fields up to the first None.

    Raises:
        SchemaError: a field out of range, a string with a NUL or not latin-1, or a packet
            longer than :data:`MAX_BODY_LEN`.
    """
    parts = [bytes((CONFIG_REPLY,))]
    for name, kind in _CONFIG_FIELDS:
        value = getattr(config, name)
        if value is None:
            break
        if kind == "s":
            parts.append(_cstring(name, value))
        elif kind == "B":
            parts.append(bytes((_u(name, value, 8),)))
        else:
            parts.append(_U16.pack(_u(name, value, 16)))
    else:
        parts.append(bytes(config.extra))
    return frame(b"".join(parts))


# --------------------------------------------------------------------------- SIMSTAT reply

_SIMSTAT_NUMS = struct.Struct("<IHHHiiii")  # flags, 3 intervals (ms), true x, y, z (mm), th (deg)


@dataclass(frozen=True)
class SimStat:
    """A simulator's SIMSTAT reply (type 0x62): its timing and the robot's true pose.

    Attributes:
        true_x_mm, true_y_mm, true_z_mm: the robot's true position in the simulator's world
            frame (mm); true_th_deg its true heading (deg, counter-clockwise).
        sim_interval_ms, real_interval_ms, last_interval_ms: the simulator's cycle timing (ms).
    """

    true_x_mm: int
    true_y_mm: int
    true_th_deg: int
    true_z_mm: int = 0
    flags: int = 0
    sim_interval_ms: int = 100
    real_interval_ms: int = 100
    last_interval_ms: int = 100
    strings: tuple[str, str] = ("", "")

    @property
    def pose_m_rad(self) -> tuple[float, float, float]:
        """The true pose as (x m, y m, theta rad)."""
        return (
            self.true_x_mm / 1000.0,
            self.true_y_mm / 1000.0,
            wrap_angle(math.radians(self.true_th_deg)),
        )


def encode_sim_stat(stat: SimStat) -> bytes:
    """A framed SIMSTAT reply: two NUL-terminated strings, flags u32, three u16 intervals (ms),
    true x, y, z (mm) and heading (deg) as int32 LE (docs/arcos.md, "SIMSTAT reply").

    Raises:
        SchemaError: a value out of its field's range or a string with a NUL.
    """
    for name in ("true_x_mm", "true_y_mm", "true_z_mm", "true_th_deg"):
        _check_int(name, getattr(stat, name), -(2**31), 2**31 - 1)
    nums = _SIMSTAT_NUMS.pack(
        _u("flags", stat.flags, 32),
        _u("sim_interval_ms", stat.sim_interval_ms, 16),
        _u("real_interval_ms", stat.real_interval_ms, 16),
        _u("last_interval_ms", stat.last_interval_ms, 16),
        stat.true_x_mm,
        stat.true_y_mm,
        stat.true_z_mm,
        stat.true_th_deg,
    )
    first, second = stat.strings
    return frame(
        bytes((SIMSTAT_REPLY,))
        + _cstring("strings[0]", first)
        + _cstring("strings[1]", second)
        + nums
    )


def decode_sim_stat(body: bytes) -> SimStat:
    """Parse a SIMSTAT reply body (type byte 0x62 first); later fields (geo position) ignored.

    Raises:
        SchemaError: not type 0x62, a string without its NUL, or the pose fields cut short.
    """
    body = bytes(body)
    if not body or body[0] != SIMSTAT_REPLY:
        raise SchemaError("not a SIMSTAT reply (type byte is not 0x62)")
    pos = 1
    strings: list[str] = []
    for k in range(2):
        end = body.find(b"\0", pos)
        if end < 0:
            raise SchemaError(f"SIMSTAT reply: string {k} has no NUL")
        strings.append(body[pos:end].decode("latin-1"))
        pos = end + 1
    if pos + _SIMSTAT_NUMS.size > len(body):
        raise SchemaError(
            f"SIMSTAT reply holds {len(body) - pos} bytes after its strings, "
            f"expected at least {_SIMSTAT_NUMS.size}"
        )
    flags, sim_ms, real_ms, last_ms, x, y, z, th = _SIMSTAT_NUMS.unpack_from(body, pos)
    return SimStat(
        true_x_mm=x,
        true_y_mm=y,
        true_th_deg=th,
        true_z_mm=z,
        flags=flags,
        sim_interval_ms=sim_ms,
        real_interval_ms=real_ms,
        last_interval_ms=last_ms,
        strings=(strings[0], strings[1]),
    )


# --------------------------------------------------------------------------- conversion


@dataclass(frozen=True)
class ConversionFactors:
    """ARIA params-file conversion factors of one robot model.

    Attributes:
        dist_conv: mm per position unit (XPOS/YPOS).
        angle_conv: rad per heading unit (THPOS); 0.001534 = 2*pi/4096.
        vel_conv: mm/s per wheel-velocity unit (LVEL/RVEL).
        range_conv: mm per sonar range unit.
        diff_conv: ARIA's DiffConvFactor (1/mm): omega_rad_s = (r - l) / 2 * diff_conv,
            wheel speeds l, r in mm/s.
    """

    dist_conv: float
    angle_conv: float
    vel_conv: float
    range_conv: float
    diff_conv: float


_FACTORS: dict[str, ConversionFactors] = {
    "p3dx": ConversionFactors(0.485, 0.001534, 1.0, 1.0, 0.0056),
    "p3at": ConversionFactors(0.465, 0.001534, 1.0, 1.0, 0.0034),
    "p3dx-sh": ConversionFactors(1.0, 0.001534, 1.0, 1.0, 0.0056),
    "p3at-sh": ConversionFactors(1.0, 0.001534, 1.0, 1.0, 0.0034),
}


def factors_for(subclass: str) -> ConversionFactors:
    """The conversion factors for a SYNC2 subclass ("p3dx", "p3at", "p3dx-sh", "p3at-sh").

    Case-insensitive; surrounding whitespace ignored. "-sh" variants have DistConv 1.0.

    Raises:
        SchemaError: unknown subclass.
    """
    key = str(subclass).strip().lower()
    try:
        return _FACTORS[key]
    except KeyError:
        raise SchemaError(
            f"unknown robot subclass {subclass!r}; known: {sorted(_FACTORS)}"
        ) from None


def generic_factors(wheelbase_m: float) -> ConversionFactors:
    """The factors of an ARCOS face for a robot that is not a Pioneer (the ``ros2:`` link's,
    or the simulator's for a model a scenario defines): positions, speeds and ranges in mm,
    4096 heading units per turn, DiffConvFactor ``2 / wheelbase`` (1/mm).

    Raises:
        SchemaError: a wheelbase that is not positive and finite.
    """
    if not (math.isfinite(wheelbase_m) and wheelbase_m > 0.0):
        raise SchemaError(f"wheelbase {wheelbase_m!r} m must be positive")
    return ConversionFactors(1.0, 2.0 * math.pi / 4096.0, 1.0, 1.0, 2.0 / (1000.0 * wheelbase_m))


def signed_pos15(raw: int) -> int:
    """A 15-bit position field read as a signed value in -0x4000..0x3FFF (units unchanged)."""
    raw &= 0x7FFF
    return raw - 0x8000 if raw >= 0x4000 else raw


def dist_raw_to_m(raw: int | float, factors: ConversionFactors) -> float:
    """A position in firmware units (e.g. :class:`Rollover`'s accumulated total) in m."""
    return raw * factors.dist_conv / 1000.0


def dist_m_to_raw(x_m: float, factors: ConversionFactors) -> int:
    """A position in m as the 15-bit XPOS/YPOS field (mm / DistConv, rounded, masked)."""
    return round(_finite("x_m", x_m) * 1000.0 / factors.dist_conv) & 0x7FFF


def theta_raw_to_rad(th_raw: int, factors: ConversionFactors) -> float:
    """THPOS (int16) as a heading in rad, wrapped to (-pi, pi]."""
    return wrap_angle(th_raw * factors.angle_conv)


def theta_rad_to_raw(theta_rad: float, factors: ConversionFactors) -> int:
    """A heading in rad as THPOS: wrapped to (-pi, pi], then / AngleConv, rounded (int16)."""
    return _clamp_int16(wrap_angle(_finite("theta_rad", theta_rad)) / factors.angle_conv)


def vel_raw_to_m_s(raw: int, factors: ConversionFactors) -> float:
    """A wheel-velocity field (LVEL/RVEL) in m/s."""
    return raw * factors.vel_conv / 1000.0


def vel_m_s_to_raw(v_m_s: float, factors: ConversionFactors) -> int:
    """A wheel speed in m/s as an LVEL/RVEL field (rounded, clamped to int16)."""
    return _clamp_int16(_finite("v_m_s", v_m_s) * 1000.0 / factors.vel_conv)


def rot_vel_raw_to_rad_s(raw: int) -> float:
    """The SIP tail's ROTVEL (0.1 deg/s, + counter-clockwise) in rad/s."""
    return math.radians(raw / 10.0)


def rot_vel_rad_s_to_raw(omega_rad_s: float) -> int:
    """A rotational speed in rad/s as the SIP tail's ROTVEL (0.1 deg/s, rounded, int16)."""
    return _clamp_int16(math.degrees(_finite("omega_rad_s", omega_rad_s)) * 10.0)


def range_raw_to_m(raw: int, factors: ConversionFactors) -> float:
    """A sonar range field in m."""
    return raw * factors.range_conv / 1000.0


def range_m_to_raw(range_m: float, factors: ConversionFactors) -> int:
    """A sonar range in m as its SIP field (rounded, clamped to 0..65535)."""
    mm = _finite("range_m", range_m) * 1000.0 / factors.range_conv
    return int(min(max(round(mm), 0), 0xFFFF))


def wheel_speeds_to_twist(
    left_m_s: float, right_m_s: float, factors: ConversionFactors
) -> tuple[float, float]:
    """``(v_m_s, omega_rad_s)`` from wheel speeds, as ARIA's ArRobot::processMotorPacket.

    ``v = (l + r) / 2``; ``omega = (r - l) / 2 * DiffConv`` with l, r in mm/s (ARIA:
    ``myRotVel = radToDeg((myRightVel - myLeftVel) / 2.0 * getDiffConvFactor())``). ARIA
    uses this only when the SIP has no ROTVEL tail field, and so does :class:`Sip`.
    """
    v = 0.5 * (left_m_s + right_m_s)
    omega = (right_m_s - left_m_s) * 1000.0 / 2.0 * factors.diff_conv
    return v, omega


def twist_to_wheel_speeds(
    v_m_s: float, omega_rad_s: float, factors: ConversionFactors
) -> tuple[float, float]:
    """``(left_m_s, right_m_s)`` that :func:`wheel_speeds_to_twist` maps back to (v, omega)."""
    half_diff_m_s = omega_rad_s / factors.diff_conv / 1000.0
    return v_m_s - half_diff_m_s, v_m_s + half_diff_m_s


# --------------------------------------------------------------------------- SIP


@dataclass(frozen=True)
class Sip:
    """A standard server information packet (SIP), raw fields plus SI views.

    Raw fields are exactly what is on the wire (:func:`decode_sip` masks XPOS/YPOS to their
    low 15 bits, as ARIA does). The SI properties need ``factors``; :func:`decode_sip` sets
    it, :func:`encode_sip` ignores it.

    Attributes:
        type: 0x32 (stopped) or 0x33 (moving).
        x_raw, y_raw: XPOS/YPOS, uint16 (15 bits meaningful), DistConv units; wraps.
        th_raw: THPOS, int16, AngleConv units.
        left_vel_raw, right_vel_raw: LVEL/RVEL, int16, VelConv units.
        battery_dv: battery voltage (0.1 V), uint8.
        stall_bump: bit0 left stall, bits1-7 rear bumpers, bit8 right stall, bits9-15 front.
        control: heading setpoint, int16.
        flags: bit0 motors on, bits1-4 sonar arrays on, bit5 stop button, bit6 e-stall.
        compass: uint8, 2 deg units.
        sonars: ``(disc number, range_raw)`` pairs fired since the last SIP (RangeConv units).
        grip, anport, analog, digin, digout: uint8 each.
        battery_x10: tail BATTX10 (0.1 V, uint16) or None when absent.
        charge_state: tail CHARGESTATE (uint8) or None (needs battery_x10).
        rot_vel_raw: tail ROTVEL (0.1 deg/s, int16) or None (needs charge_state).
        extra_tail: any tail bytes after ROTVEL (FAULTFLAGS, ...), kept verbatim.
        factors: conversion factors for the SI properties, or None.
    """

    type: int
    x_raw: int
    y_raw: int
    th_raw: int
    left_vel_raw: int
    right_vel_raw: int
    battery_dv: int
    stall_bump: int
    control: int
    flags: int
    compass: int
    sonars: tuple[tuple[int, int], ...] = ()
    grip: int = 0
    anport: int = 0
    analog: int = 0
    digin: int = 0
    digout: int = 0
    battery_x10: int | None = None
    charge_state: int | None = None
    rot_vel_raw: int | None = None
    extra_tail: bytes = b""
    factors: ConversionFactors | None = None

    def _f(self) -> ConversionFactors:
        if self.factors is None:
            raise SchemaError("this Sip has no conversion factors; decode it with factors")
        return self.factors

    # -- raw flags (no factors needed)
    @property
    def moving(self) -> bool:
        """True for a type 0x33 SIP."""
        return self.type == SIP_MOVING

    @property
    def motors_enabled(self) -> bool:
        """FLAGS bit 0."""
        return bool(self.flags & 0x0001)

    @property
    def left_stalled(self) -> bool:
        """STALL/BUMP bit 0."""
        return bool(self.stall_bump & 0x0001)

    @property
    def right_stalled(self) -> bool:
        """STALL/BUMP bit 8."""
        return bool(self.stall_bump & 0x0100)

    @property
    def rear_bumpers(self) -> int:
        """STALL/BUMP bits 1-7 as a 7-bit mask."""
        return (self.stall_bump >> 1) & 0x7F

    @property
    def front_bumpers(self) -> int:
        """STALL/BUMP bits 9-15 as a 7-bit mask."""
        return (self.stall_bump >> 9) & 0x7F

    @property
    def compass_deg(self) -> int:
        """Compass heading (deg)."""
        return 2 * self.compass

    # -- SI views
    @property
    def x_m(self) -> float:
        """XPOS in m, as a signed 15-bit value, without rollover (see :class:`Rollover`)."""
        return dist_raw_to_m(signed_pos15(self.x_raw), self._f())

    @property
    def y_m(self) -> float:
        """YPOS in m, as a signed 15-bit value, without rollover (see :class:`Rollover`)."""
        return dist_raw_to_m(signed_pos15(self.y_raw), self._f())

    @property
    def theta_rad(self) -> float:
        """Heading (rad, counter-clockwise), wrapped to (-pi, pi]."""
        return theta_raw_to_rad(self.th_raw, self._f())

    @property
    def left_m_s(self) -> float:
        """Left wheel speed (m/s)."""
        return vel_raw_to_m_s(self.left_vel_raw, self._f())

    @property
    def right_m_s(self) -> float:
        """Right wheel speed (m/s)."""
        return vel_raw_to_m_s(self.right_vel_raw, self._f())

    @property
    def v_m_s(self) -> float:
        """Translational speed (m/s): the mean of the wheel speeds."""
        return 0.5 * (self.left_m_s + self.right_m_s)

    @property
    def omega_rad_s(self) -> float:
        """Rotational speed (rad/s, + counter-clockwise): ROTVEL if present, else ARIA's
        ``(r - l) / 2 * DiffConv`` from the wheel speeds (see :func:`wheel_speeds_to_twist`).
        """
        if self.rot_vel_raw is not None:
            return rot_vel_raw_to_rad_s(self.rot_vel_raw)
        return wheel_speeds_to_twist(self.left_m_s, self.right_m_s, self._f())[1]

    @property
    def battery_v(self) -> float:
        """Battery voltage (V): BATTX10 when present, else BATTERY."""
        if self.battery_x10 is not None:
            return self.battery_x10 / 10.0
        return self.battery_dv / 10.0

    @property
    def sonar_ranges_m(self) -> dict[int, float]:
        """Sonar disc number -> range (m) for the discs in this SIP (a later repeat wins)."""
        f = self._f()
        return {disc: range_raw_to_m(raw, f) for disc, raw in self.sonars}


def is_sip(body: bytes) -> bool:
    """True when a packet body is a standard SIP (type 0x32 or 0x33)."""
    return len(body) > 0 and body[0] in SIP_TYPES


_SIP_HEAD = struct.Struct("<BHHhhhBHhHBB")  # type .. compass, sonar count
_SIP_IO = struct.Struct("<BBBBB")


def _u(name: str, value: int, bits: int) -> int:
    return _check_int(name, value, 0, (1 << bits) - 1)


def _s16(name: str, value: int) -> int:
    return _check_int(name, value, _INT16_MIN, _INT16_MAX)


def encode_sip(sip: Sip) -> bytes:
    """A full framed SIP packet from a :class:`Sip`'s raw fields.

    x_raw/y_raw may use all 16 bits (AMRISim does); receivers keep only the low 15.

    Raises:
        SchemaError: a field out of range, tail fields not in order (a later one set while
            an earlier one is None), or the packet would exceed :data:`MAX_BODY_LEN`.
    """
    if sip.type not in SIP_TYPES:
        raise SchemaError(f"SIP type 0x{sip.type:02x} is not 0x32 or 0x33")
    if len(sip.sonars) > 255:
        raise SchemaError(f"{len(sip.sonars)} sonar readings; a SIP holds at most 255")
    head = _SIP_HEAD.pack(
        sip.type,
        _u("x_raw", sip.x_raw, 16),
        _u("y_raw", sip.y_raw, 16),
        _s16("th_raw", sip.th_raw),
        _s16("left_vel_raw", sip.left_vel_raw),
        _s16("right_vel_raw", sip.right_vel_raw),
        _u("battery_dv", sip.battery_dv, 8),
        _u("stall_bump", sip.stall_bump, 16),
        _s16("control", sip.control),
        _u("flags", sip.flags, 16),
        _u("compass", sip.compass, 8),
        len(sip.sonars),
    )
    parts = [head]
    for disc, rng in sip.sonars:
        parts.append(bytes((_u("sonar disc", disc, 8),)) + _U16.pack(_u("sonar range", rng, 16)))
    parts.append(
        _SIP_IO.pack(
            _u("grip", sip.grip, 8),
            _u("anport", sip.anport, 8),
            _u("analog", sip.analog, 8),
            _u("digin", sip.digin, 8),
            _u("digout", sip.digout, 8),
        )
    )
    tail = (sip.battery_x10, sip.charge_state, sip.rot_vel_raw)
    present = [v is not None for v in tail] + [bool(sip.extra_tail)]
    if any(later and not earlier for earlier, later in itertools.pairwise(present)):
        raise SchemaError(
            "SIP tail fields must be filled in order: battery_x10, charge_state, "
            "rot_vel_raw, extra_tail"
        )
    if sip.battery_x10 is not None:
        parts.append(_U16.pack(_u("battery_x10", sip.battery_x10, 16)))
    if sip.charge_state is not None:
        parts.append(bytes((_u("charge_state", sip.charge_state, 8),)))
    if sip.rot_vel_raw is not None:
        parts.append(struct.pack("<h", _s16("rot_vel_raw", sip.rot_vel_raw)))
    parts.append(bytes(sip.extra_tail))
    return frame(b"".join(parts))


def decode_sip(body: bytes, factors: ConversionFactors | None) -> Sip:
    """Parse a SIP body (type byte first, no header/length/checksum).

    XPOS/YPOS are masked to 15 bits. As in ARIA, the GRIP..DIGOUT group may be absent
    (then all five are 0); tail fields are read while bytes remain.

    Args:
        body: the packet body, as returned by :class:`StreamParser`.
        factors: stored in the result for its SI properties (None: raw use only).

    Raises:
        SchemaError: not a SIP type, or the body is truncated inside a field.
    """
    body = bytes(body)
    if not is_sip(body):
        raise SchemaError("not a standard SIP (type byte is not 0x32/0x33)")
    if len(body) < _SIP_HEAD.size:
        raise SchemaError(
            f"SIP of {len(body)} bytes is shorter than its {_SIP_HEAD.size}-byte head"
        )
    (typ, x, y, th, lv, rv, batt, stall, control, flags, compass, count) = _SIP_HEAD.unpack_from(
        body, 0
    )
    pos = _SIP_HEAD.size
    if len(body) < pos + 3 * count:
        raise SchemaError(f"SIP announces {count} sonar readings but is truncated")
    sonars = tuple(
        (body[pos + 3 * k], _U16.unpack_from(body, pos + 3 * k + 1)[0]) for k in range(count)
    )
    pos += 3 * count
    io = (0, 0, 0, 0, 0)
    if len(body) > pos:
        if len(body) < pos + _SIP_IO.size:
            raise SchemaError("SIP truncated inside GRIP..DIGOUT")
        io = _SIP_IO.unpack_from(body, pos)
        pos += _SIP_IO.size
    batt_x10 = charge = rot = None
    extra = b""
    if len(body) > pos:
        if len(body) < pos + 2:
            raise SchemaError("SIP tail truncated inside BATTX10")
        batt_x10 = _U16.unpack_from(body, pos)[0]
        pos += 2
    if len(body) > pos:
        charge = body[pos]
        pos += 1
    if len(body) > pos:
        if len(body) < pos + 2:
            raise SchemaError("SIP tail truncated inside ROTVEL")
        rot = struct.unpack_from("<h", body, pos)[0]
        pos += 2
        extra = body[pos:]
    return Sip(
        type=typ,
        x_raw=x & 0x7FFF,
        y_raw=y & 0x7FFF,
        th_raw=th,
        left_vel_raw=lv,
        right_vel_raw=rv,
        battery_dv=batt,
        stall_bump=stall,
        control=control,
        flags=flags,
        compass=compass,
        sonars=sonars,
        grip=io[0],
        anport=io[1],
        analog=io[2],
        digin=io[3],
        digout=io[4],
        battery_x10=batt_x10,
        charge_state=charge,
        rot_vel_raw=rot,
        extra_tail=extra,
        factors=factors,
    )


# --------------------------------------------------------------------------- rollover


class Rollover:
    """ARIA's 15-bit position rollover, accumulating XPOS or YPOS into an unbounded total.

    Each raw value is masked to 15 bits (as ARIA does, so a 16-bit value such as AMRISim's
    65020 for -516 mm works too); ``d = raw - last``; ``d > 0x1000`` -> ``d -= 0x8000``;
    ``d < -0x1000`` -> ``d += 0x8000``; ``total += d``. The two rules run one after the
    other as in ARIA's ArRobot::processMotorPacket (not else-if), so in effect a step is
    kept as it is when ``-0x1000 <= d < 0x7000`` and taken as a wrap otherwise. The
    asymmetry is ARIA's and is kept so that totals match ARIA's odometry; steps between
    two SIPs are far below 0x1000 units (about 2 m) in practice.

    The first value starts the total at its signed 15-bit reading (:func:`signed_pos15`),
    so a fresh odometry that is slightly negative starts negative rather than at +32767
    units. (ARIA starts at the unsigned value; the two agree for raw < 0x4000.)
    Totals are in firmware units; convert with :func:`dist_raw_to_m`.
    """

    def __init__(self) -> None:
        self._last: int | None = None
        self._total = 0

    @property
    def total(self) -> int:
        """The accumulated position (firmware units); 0 before the first update."""
        return self._total

    def reset(self) -> None:
        """Forget history: the next update starts a new total."""
        self._last = None
        self._total = 0

    def update(self, raw: int) -> int:
        """Add one raw XPOS/YPOS reading; return the accumulated total (firmware units)."""
        raw = int(raw) & 0x7FFF
        if self._last is None:
            self._total = signed_pos15(raw)
        else:
            d = raw - self._last
            if d > 0x1000:
                d -= 0x8000
            if d < -0x1000:
                d += 0x8000
            self._total += d
        self._last = raw
        return self._total
