"""Tests for fleet.schemas.arcos: framing, commands, SYNC2, SIP, rollover, stream parser."""

from __future__ import annotations

import itertools
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.schemas import arcos
from fleet.schemas.arcos import (
    SYNC0,
    SYNC1,
    SYNC2,
    Command,
    ConversionFactors,
    Rollover,
    Sip,
    StreamParser,
    checksum,
    decode_command,
    decode_sip,
    decode_sync2_reply,
    decode_vel2,
    encode_command,
    encode_sim_set_pose,
    encode_sip,
    encode_sync2_reply,
    encode_vel2,
    factors_for,
    frame,
    signed_pos15,
)
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import wrap_angle

P3DX = factors_for("p3dx")


def hexb(s: str) -> bytes:
    return bytes.fromhex(s)


def body_of(packet: bytes) -> bytes:
    """Strip header, length and checksum from one framed packet (checking them)."""
    assert packet[:2] == b"\xfa\xfb"
    assert packet[2] == len(packet) - 3
    body = packet[3:-2]
    assert checksum(body) == (packet[-2] << 8) | packet[-1]
    return body


# ----------------------------------------------------------------- reference test vectors


@pytest.mark.parametrize(
    ("packet", "expected"),
    [
        (encode_command(SYNC0), "FA FB 03 00 00 00"),
        (encode_command(SYNC1), "FA FB 03 01 00 01"),
        (encode_command(SYNC2), "FA FB 03 02 00 02"),
        (encode_command(Command.OPEN), "FA FB 03 01 00 01"),
        (encode_command(Command.ENABLE, 1), "FA FB 06 04 3B 01 00 05 3B"),
    ],
)
def test_reference_vectors(packet: bytes, expected: str) -> None:
    assert packet == hexb(expected)


def test_checksum_pairs_and_odd_byte() -> None:
    assert checksum(b"") == 0
    assert checksum(b"\x04\x3b\x01\x00") == 0x053B
    # odd leftover XORed into the low byte
    assert checksum(b"\x12\x34\x56") == 0x1234 ^ 0x56
    # masked to 16 bits after each add
    assert checksum(b"\xff\xff\x00\x02") == 0x0001


def test_frame_limits() -> None:
    assert frame(b"\x00" * 200)[2] == 202
    with pytest.raises(SchemaError, match="200"):
        frame(b"\x00" * 201)
    with pytest.raises(SchemaError):
        frame(b"")


def test_command_numbers() -> None:
    expected = {
        "PULSE": 0,
        "OPEN": 1,
        "CLOSE": 2,
        "ENABLE": 4,
        "SETA": 5,
        "SETV": 6,
        "SETO": 7,
        "MOVE": 8,
        "ROTATE": 9,
        "SETRV": 10,
        "VEL": 11,
        "HEAD": 12,
        "DHEAD": 13,
        "CONFIG": 18,
        "RVEL": 21,
        "SETRA": 23,
        "SONAR": 28,
        "STOP": 29,
        "VEL2": 32,
        "BUMPSTALL": 44,
        "SONAR_CYCLE": 48,
        "HOSTBAUD": 50,
        "E_STOP": 55,
        "ESTALL": 56,
        "SIM_SET_POSE": 224,
        "SIM_RESET": 225,
        "SIM_STAT": 237,
        "SIM_EXIT": 239,
    }
    assert {c.name: c.value for c in Command} == expected
    assert (SYNC0, SYNC1, SYNC2) == (0, 1, 2)


# ----------------------------------------------------------------- commands


def test_negative_int_argument() -> None:
    pkt = encode_command(Command.VEL, -300)
    body = body_of(pkt)
    assert body == bytes((11, 0x1B)) + struct.pack("<H", 300)
    assert decode_command(body) == (11, -300)


def test_positive_int_argument_and_limits() -> None:
    assert body_of(encode_command(Command.VEL, 300)) == bytes((11, 0x3B, 0x2C, 0x01))
    assert decode_command(body_of(encode_command(Command.SETV, 65535))) == (6, 65535)
    assert decode_command(body_of(encode_command(Command.SETV, -65535))) == (6, -65535)
    for bad in (65536, -65536):
        with pytest.raises(SchemaError):
            encode_command(Command.SETV, bad)
    with pytest.raises(SchemaError):
        encode_command(Command.SETV, 1.5)  # type: ignore[arg-type]
    with pytest.raises(SchemaError):
        encode_command(256)


def test_string_argument() -> None:
    body = body_of(encode_command(Command.CONFIG, "hello"))
    assert body == bytes((18, 0x2B, 5)) + b"hello"
    assert decode_command(body) == (18, b"hello")
    assert decode_command(body_of(encode_command(Command.CONFIG, b""))) == (18, b"")
    with pytest.raises(SchemaError):
        encode_command(Command.CONFIG, "é")
    with pytest.raises(SchemaError):
        encode_command(Command.CONFIG, "x" * 198)


def test_no_argument() -> None:
    assert decode_command(body_of(encode_command(Command.STOP))) == (29, None)


def test_decode_command_errors() -> None:
    for bad in (b"", b"\x0b\x3b\x01", b"\x0b\x99\x01\x00", b"\x0b\x2b\x05ab"):
        with pytest.raises(SchemaError):
            decode_command(bad)


def test_sim_set_pose() -> None:
    pkt = encode_sim_set_pose(1500, -2500, -90)
    body = body_of(pkt)
    assert body == bytes((224, 0x3B)) + struct.pack("<iii", 1500, -2500, -90)
    assert decode_command(body) == (224, (1500, -2500, -90))
    with pytest.raises(SchemaError):
        encode_sim_set_pose(2**31, 0, 0)


def test_vel2() -> None:
    body = body_of(encode_vel2(5, 3))
    assert body == bytes((32, 0x3B, 0x03, 0x05))  # low byte right, high byte left
    cmd, arg = decode_command(body)
    assert cmd == Command.VEL2
    assert isinstance(arg, int)
    assert decode_vel2(arg) == (5, 3)
    # negative left wheel: top bit set, goes out negative as ARIA's com2Bytes does
    cmd, arg = decode_command(body_of(encode_vel2(-1, 2)))
    assert isinstance(arg, int)
    assert arg < 0
    assert decode_vel2(arg) == (-1, 2)
    with pytest.raises(SchemaError):
        encode_vel2(128, 0)


def test_vel_and_rvel_helpers() -> None:
    assert decode_command(body_of(arcos.encode_vel(0.3))) == (11, 300)
    assert decode_command(body_of(arcos.encode_vel(-0.25))) == (11, -250)
    assert decode_command(body_of(arcos.encode_rvel(0.5))) == (21, 29)
    assert decode_command(body_of(arcos.encode_rvel(-0.5))) == (21, -29)
    assert arcos.vel_arg_to_m_s(300) == pytest.approx(0.3)
    assert arcos.rvel_arg_to_rad_s(90) == pytest.approx(math.pi / 2)
    with pytest.raises(SchemaError):
        arcos.encode_vel(math.nan)


# ----------------------------------------------------------------- SYNC2


def test_sync2_reply_round_trip() -> None:
    pkt = encode_sync2_reply("AMRISim", "Pioneer", "p3dx")
    body = body_of(pkt)
    assert body == b"\x02AMRISim\0Pioneer\0p3dx\0"
    assert decode_sync2_reply(body) == ("AMRISim", "Pioneer", "p3dx")
    # a missing final NUL is tolerated
    assert decode_sync2_reply(b"\x02a\0b\0c") == ("a", "b", "c")
    for bad in (b"\x01a\0b\0c\0", b"\x02a\0b", b""):
        with pytest.raises(SchemaError):
            decode_sync2_reply(bad)
    with pytest.raises(SchemaError):
        encode_sync2_reply("a\0b", "Pioneer", "p3dx")


# ----------------------------------------------------------------- factors


def test_factors_for() -> None:
    assert factors_for("p3dx") == ConversionFactors(0.485, 0.001534, 1.0, 1.0, 0.0056)
    assert factors_for("P3AT") == ConversionFactors(0.465, 0.001534, 1.0, 1.0, 0.0034)
    assert factors_for("p3dx-sh").dist_conv == 1.0
    assert factors_for("p3at-sh").dist_conv == 1.0
    assert factors_for("p3at-sh").diff_conv == 0.0034
    with pytest.raises(SchemaError, match="p3xx"):
        factors_for("p3xx")


# ----------------------------------------------------------------- SIP


def sample_sip(**changes: object) -> Sip:
    base = {
        "type": 0x33,
        "x_raw": 1000,
        "y_raw": 32000,
        "th_raw": -1024,
        "left_vel_raw": 200,
        "right_vel_raw": 300,
        "battery_dv": 130,
        "stall_bump": 0x0101,
        "control": 12,
        "flags": 0x1F,
        "compass": 45,
        "sonars": ((0, 1500), (3, 5000), (15, 100)),
        "grip": 1,
        "anport": 2,
        "analog": 3,
        "digin": 4,
        "digout": 5,
        "factors": P3DX,
    }
    base.update(changes)
    return Sip(**base)  # type: ignore[arg-type]


def test_sip_round_trip_without_tail() -> None:
    sip = sample_sip()
    body = body_of(encode_sip(sip))
    assert len(body) == 20 + 3 * 3 + 5
    assert decode_sip(body, P3DX) == sip


def test_sip_round_trip_with_tail() -> None:
    sip = sample_sip(battery_x10=131, charge_state=2, rot_vel_raw=-573, extra_tail=b"\x01\x00")
    assert decode_sip(body_of(encode_sip(sip)), P3DX) == sip
    partial = sample_sip(battery_x10=131)
    assert decode_sip(body_of(encode_sip(partial)), P3DX) == partial
    with pytest.raises(SchemaError):
        encode_sip(sample_sip(rot_vel_raw=5))  # tail out of order


def test_sip_si_views() -> None:
    sip = sample_sip()
    assert sip.x_m == pytest.approx(1000 * 0.485 / 1000)
    assert sip.y_m == pytest.approx((32000 - 32768) * 0.485 / 1000)
    assert sip.theta_rad == pytest.approx(-1024 * 0.001534)
    assert sip.left_m_s == pytest.approx(0.2)
    assert sip.right_m_s == pytest.approx(0.3)
    assert sip.v_m_s == pytest.approx(0.25)
    # ARIA: (r - l) / 2 * DiffConv, mm/s in, rad/s out
    assert sip.omega_rad_s == pytest.approx((300 - 200) / 2 * 0.0056)
    assert sip.sonar_ranges_m == {0: 1.5, 3: 5.0, 15: 0.1}
    assert sip.battery_v == pytest.approx(13.0)
    assert sip.motors_enabled
    assert sip.left_stalled
    assert sip.right_stalled
    assert sip.moving
    assert sample_sip(rot_vel_raw=None).omega_rad_s == pytest.approx(0.28)
    tail = sample_sip(battery_x10=125, charge_state=0, rot_vel_raw=900)
    assert tail.omega_rad_s == pytest.approx(math.radians(90.0))
    assert tail.battery_v == pytest.approx(12.5)
    with pytest.raises(SchemaError):
        _ = sample_sip(factors=None).x_m


def test_sip_without_io_group_like_aria() -> None:
    sip = sample_sip(grip=0, anport=0, analog=0, digin=0, digout=0)
    body = body_of(encode_sip(sip))[:-5]
    assert decode_sip(body, P3DX) == sip


def test_sip_decode_errors() -> None:
    good = body_of(encode_sip(sample_sip()))
    for bad in (b"", b"\x20" + good[1:], good[:10], good[:22], good[:-3]):
        with pytest.raises(SchemaError):
            decode_sip(bad, P3DX)


def test_sip_masks_16_bit_positions() -> None:
    sip = sample_sip(x_raw=65020, sonars=())
    decoded = decode_sip(body_of(encode_sip(sip)), P3DX)
    assert decoded.x_raw == 65020 & 0x7FFF
    assert decoded.x_m == pytest.approx(-516 * 0.485 / 1000)


def test_inverse_helpers() -> None:
    f = P3DX
    assert arcos.dist_raw_to_m(arcos.signed_pos15(arcos.dist_m_to_raw(-0.25, f)), f) == (
        pytest.approx(-0.25, abs=0.0005)
    )
    assert arcos.dist_m_to_raw(-0.000485, f) == 0x7FFF
    for th in (0.0, 1.0, -3.0, math.pi, 7.0):
        back = arcos.theta_raw_to_rad(arcos.theta_rad_to_raw(th, f), f)
        assert -math.pi < back <= math.pi
        assert wrap_angle(back - th) == pytest.approx(0.0, abs=0.001)
    assert arcos.vel_raw_to_m_s(arcos.vel_m_s_to_raw(-0.7, f), f) == pytest.approx(-0.7)
    assert arcos.rot_vel_raw_to_rad_s(arcos.rot_vel_rad_s_to_raw(1.2)) == pytest.approx(
        1.2, abs=0.001
    )
    assert arcos.range_raw_to_m(arcos.range_m_to_raw(2.345, f), f) == pytest.approx(2.345)
    assert arcos.range_m_to_raw(-1.0, f) == 0
    left, right = arcos.twist_to_wheel_speeds(0.4, 0.8, f)
    assert arcos.wheel_speeds_to_twist(left, right, f) == pytest.approx((0.4, 0.8))


# ----------------------------------------------------------------- rollover


def test_rollover_amrisim_16_bit_negative() -> None:
    r = Rollover()
    assert r.update(0) == 0
    assert r.update(65020) == -516  # AMRISim's -516 mm as a 16-bit value, masked like ARIA


def test_rollover_across_15_bit_wrap() -> None:
    r = Rollover()
    assert r.update(32700) == 32700 - 32768  # starts at its signed reading
    r.reset()
    r.update(3000)
    for raw in range(3100, 40000, 100):
        total = r.update(raw & 0xFFFF)
    assert total == 39900
    # and back down through the wrap
    for raw in range(39800, -5000, -200):
        total = r.update(raw & 0xFFFF)
    assert total == -4800


def test_rollover_matches_aria_rule() -> None:
    # ARIA applies its two rules one after the other (not else-if): a forward jump just
    # over 0x1000 is wrapped and unwrapped again; backward jumps past -0x1000 and forward
    # jumps of 0x7000 or more end up wrapped.
    r = Rollover()
    r.update(100)
    assert r.update(100 + 0x1000) == 100 + 0x1000
    assert r.update(100 + 0x2001) == 100 + 0x2001
    r = Rollover()
    r.update(100)
    assert r.update(100 + 0x7001) == 100 + 0x7001 - 0x8000
    r = Rollover()
    r.update(0x3000)
    assert r.update(0x3000 - 0x1001) == 0x3000 - 0x1001 + 0x8000
    r = Rollover()
    r.update(0x7F00)
    assert r.update(0x7F00 - 0x7001) == signed_pos15(0x7F00) - 0x7001 + 0x8000


# ----------------------------------------------------------------- stream parser


def test_parser_byte_by_byte() -> None:
    stream = encode_command(Command.ENABLE, 1) + encode_sync2_reply("a", "b", "c")
    p = StreamParser()
    out: list[bytes] = []
    for b in stream:
        out += p.feed(bytes((b,)))
    assert out == [b"\x04\x3b\x01\x00", b"\x02a\0b\0c\0"]
    assert p.dropped == 0
    assert p.garbage_bytes == 0
    assert p.pending == 0


def test_parser_garbage_between_packets() -> None:
    good = encode_command(Command.VEL, 300)
    p = StreamParser()
    out = p.feed(b"\x00\x12\xfa\x99" + good + b"\xfb\xfa" + good + b"\xfa")
    assert out == [body_of(good)] * 2
    assert p.garbage_bytes == 6
    assert p.dropped == 0
    assert p.pending == 1  # a trailing FA might start a header


def test_parser_bad_checksum_dropped_and_next_parsed() -> None:
    good = encode_command(Command.VEL, 300)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    p = StreamParser()
    assert p.feed(bytes(bad)) == []
    assert p.feed(good) == [body_of(good)]
    assert p.dropped == 1
    assert p.garbage_bytes == len(bad)


def test_parser_bad_lengths() -> None:
    good = encode_command(Command.PULSE)
    p = StreamParser()
    out = p.feed(b"\xfa\xfb\x02" + good + b"\xfa\xfb\xff" + good)
    assert out == [b"\x00", b"\x00"]
    assert p.dropped == 2


def test_parser_finds_packet_inside_rejected_span() -> None:
    # a bogus header claiming a long packet, with a good packet inside its span
    good = encode_command(Command.ENABLE, 1)
    p = StreamParser()
    out = p.feed(b"\xfa\xfb\x40" + good + bytes(70))
    assert out == [body_of(good)]
    assert p.dropped == 1


def test_parser_buffer_is_bounded() -> None:
    p = StreamParser()
    for _ in range(100):
        p.feed(b"\xfa\xfb\xcc" + bytes(150))
        assert p.pending <= arcos.MAX_LENGTH_BYTE + 3
    p.feed(bytes(10_000))
    assert p.pending <= arcos.MAX_LENGTH_BYTE + 3


def test_parser_never_raises_on_non_bytes() -> None:
    p = StreamParser()
    assert p.feed("not bytes") == []  # type: ignore[arg-type]
    assert p.feed(None) == []  # type: ignore[arg-type]


# ----------------------------------------------------------------- hypothesis


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 2000), max_size=20))
def test_random_streams_never_raise(data: bytes, cuts: list[int]) -> None:
    p = StreamParser()
    bounds = sorted({0, len(data), *(c for c in cuts if c <= len(data))})
    good_bytes = 0
    for a, b in itertools.pairwise(bounds):
        for body in p.feed(data[a:b]):
            good_bytes += len(body) + 5
        assert p.pending <= arcos.MAX_LENGTH_BYTE + 3
    # every byte is accounted for: in a packet, discarded, or still pending
    assert good_bytes + p.garbage_bytes + p.pending == len(data)


@st.composite
def commands(draw: st.DrawFn) -> tuple[int, int | bytes | tuple[int, int, int] | None]:
    cmd = draw(st.integers(0, 255).filter(lambda c: c != Command.SIM_SET_POSE))
    kind = draw(st.sampled_from(["none", "int", "str", "pose"]))
    if kind == "none":
        return cmd, None
    if kind == "int":
        return cmd, draw(st.integers(-0xFFFF, 0xFFFF))
    if kind == "str":
        return cmd, draw(st.binary(max_size=197))
    i32 = st.integers(-(2**31), 2**31 - 1)
    return int(Command.SIM_SET_POSE), (draw(i32), draw(i32), draw(i32))


@settings(max_examples=300, deadline=None)
@given(cmds=st.lists(commands(), min_size=1, max_size=8), chunk=st.integers(1, 64))
def test_command_round_trip_through_parser(
    cmds: list[tuple[int, int | bytes | tuple[int, int, int] | None]], chunk: int
) -> None:
    stream = b""
    for cmd, arg in cmds:
        if isinstance(arg, tuple):
            stream += encode_sim_set_pose(*arg)
        else:
            stream += encode_command(cmd, arg)
    p = StreamParser()
    bodies: list[bytes] = []
    for i in range(0, len(stream), chunk):
        bodies += p.feed(stream[i : i + chunk])
    assert [decode_command(b) for b in bodies] == cmds
    assert p.dropped == 0


u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-(2**15), 2**15 - 1)


@st.composite
def sips(draw: st.DrawFn) -> Sip:
    tail_len = draw(st.integers(0, 4))
    return Sip(
        type=draw(st.sampled_from([0x32, 0x33])),
        x_raw=draw(st.integers(0, 0x7FFF)),
        y_raw=draw(st.integers(0, 0x7FFF)),
        th_raw=draw(i16),
        left_vel_raw=draw(i16),
        right_vel_raw=draw(i16),
        battery_dv=draw(u8),
        stall_bump=draw(u16),
        control=draw(i16),
        flags=draw(u16),
        compass=draw(u8),
        sonars=tuple(draw(st.lists(st.tuples(u8, u16), max_size=32))),
        grip=draw(u8),
        anport=draw(u8),
        analog=draw(u8),
        digin=draw(u8),
        digout=draw(u8),
        battery_x10=draw(u16) if tail_len >= 1 else None,
        charge_state=draw(u8) if tail_len >= 2 else None,
        rot_vel_raw=draw(i16) if tail_len >= 3 else None,
        extra_tail=draw(st.binary(min_size=1, max_size=8)) if tail_len >= 4 else b"",
        factors=draw(st.sampled_from([P3DX, factors_for("p3at"), None])),
    )


@settings(max_examples=300, deadline=None)
@given(sip=sips(), junk=st.binary(max_size=30))
def test_sip_round_trip(sip: Sip, junk: bytes) -> None:
    stream = junk + encode_sip(sip)
    p = StreamParser()
    # trailing zeros flush a bogus header in the junk that claims bytes past the SIP
    bodies = p.feed(stream) + p.feed(bytes(arcos.MAX_LENGTH_BYTE + 3))
    assert bodies, "the framed SIP must be found after any junk"
    assert decode_sip(next(b for b in reversed(bodies) if arcos.is_sip(b)), sip.factors) == sip


@settings(max_examples=200, deadline=None)
@given(raws=st.lists(st.integers(-0x0FFF, 0x0FFF), min_size=1, max_size=50), start=u16)
def test_rollover_tracks_small_steps(raws: list[int], start: int) -> None:
    r = Rollover()
    first = r.update(start)
    pos = start
    for step in raws:
        pos += step
        total = r.update(pos & 0xFFFF)
    assert total - first == pos - start


# --------------------------------------------------------------------------- CONFIG reply

# A P3-DX's CONFIG reply as on the wire, laid out field by field as docs/arcos.md ("CONFIG reply")
# gives ARIA's order (strings NUL-terminated, integers little-endian), then framed by hand.
_CONFIG_BODY = (
    b"\x20"
    + b"Pioneer\0"
    + b"p3dx\0"
    + b"DX-0042\0"
    + b"\x01"
    + struct.pack("<HHHHH", 360, 2200, 300, 1000, 1000)  # RotVelTop .. PwmMax
    + b"Alice\0"
    + bytes((100, 0, 0))  # name, SipCycle ms, HostBaud, Aux1Baud
    + struct.pack("<HH", 0, 1)
    + b"\x01"  # HasGripper, FrontSonar, RearSonar
    + struct.pack("<HHH", 110, 256, 5000)
    + b"\x00"  # LowBattery, RevCount, Watchdog, MPacs
    + struct.pack("<HHHH", 200, 100, 300, 50)  # StallVal, StallCount, JoyVel, JoyRotVel
    + struct.pack("<HH", 100, 1000)  # RotVelMax (deg/s), TransVelMax (mm/s)
    + struct.pack("<HHHHH", 100, 100, 40, 20, 0)  # RotAccel, RotDecel, RotKP/KV/KI
    + struct.pack("<HHHHH", 300, 600, 40, 30, 0)  # TransAccel, TransDecel, TransKP/KV/KI
    + bytes((5, 5, 0, 40))  # FrontBumps, RearBumps, HasCharger, SonarCycle ms
    + b"\x07\x00"  # later fields a reader ignores
)
_CHK = checksum(_CONFIG_BODY)
CONFIG_PACKET = (
    b"\xfa\xfb" + bytes((len(_CONFIG_BODY) + 2,)) + _CONFIG_BODY + bytes((_CHK >> 8, _CHK & 0xFF))
)


def test_decode_config_recorded_bytes() -> None:
    (body,) = StreamParser().feed(CONFIG_PACKET)
    c = arcos.decode_config(body)
    assert (c.robot_type, c.subtype, c.serial, c.name) == ("Pioneer", "p3dx", "DX-0042", "Alice")
    assert (c.rot_vel_top_deg_s, c.trans_vel_top_mm_s) == (360, 2200)
    assert (c.rot_accel_top_deg_s2, c.trans_accel_top_mm_s2, c.pwm_max) == (300, 1000, 1000)
    assert (c.sip_cycle_ms, c.front_sonar, c.rear_sonar, c.watchdog_ms) == (100, 1, 1, 5000)
    assert (c.rot_vel_max_deg_s, c.trans_vel_max_mm_s) == (100, 1000)
    assert (c.trans_accel_mm_s2, c.trans_decel_mm_s2, c.sonar_cycle_ms) == (300, 600, 40)
    assert (c.front_bumps, c.rear_bumps, c.has_charger) == (5, 5, 0)
    assert c.extra == b"\x07\x00"
    assert c.max_v_m_s == pytest.approx(2.2)
    assert c.max_omega_rad_s == pytest.approx(math.radians(360))
    assert c.max_accel_m_s2 == pytest.approx(1.0)
    assert c.max_alpha_rad_s2 == pytest.approx(math.radians(300))
    assert c.sonar_count == 16
    assert arcos.encode_config(c) == CONFIG_PACKET


def test_decode_config_short_firmware_and_errors() -> None:
    # Older firmware (and AMRISim) stop early: "Pioneer", "p3dx", "SIM" and nothing more.
    short = arcos.decode_config(b"\x20Pioneer\0p3dx\0SIM\0")
    assert (short.subtype, short.serial, short.trans_vel_top_mm_s) == ("p3dx", "SIM", None)
    assert short.max_v_m_s is None
    assert short.sonar_count is None
    cut = _CONFIG_BODY[: _CONFIG_BODY.index(b"Alice") + 3]
    with pytest.raises(SchemaError, match="name string has no NUL"):
        arcos.decode_config(cut)
    with pytest.raises(SchemaError, match="truncated inside rot_vel_top_deg_s"):
        arcos.decode_config(b"\x20Pioneer\0p3dx\0S\0\x01\x05")
    with pytest.raises(SchemaError, match="not a CONFIG reply"):
        arcos.decode_config(b"\x32abc")
    with pytest.raises(SchemaError, match="subtype"):
        arcos.decode_config(b"\x20Pioneer\0")


def test_decode_sim_stat_reference_layout() -> None:
    # Two strings, flags u32, intervals 100/100/98 ms, x 1500 mm, y -2500 mm, z 0, th 270 deg,
    # then geo fields (newer MobileSim) that a reader ignores.
    body = (
        bytes((arcos.SIMSTAT_REPLY,))
        + b"\0map.map\0"
        + struct.pack("<IHHHiiii", 0x1, 100, 100, 98, 1500, -2500, 0, 270)
        + struct.pack("<ddd", 45.0, 7.0, 300.0)
    )
    stat = arcos.decode_sim_stat(body)
    assert (stat.true_x_mm, stat.true_y_mm, stat.true_th_deg) == (1500, -2500, 270)
    assert stat.strings == ("", "map.map")
    assert stat.last_interval_ms == 98
    assert stat.pose_m_rad == pytest.approx((1.5, -2.5, -math.pi / 2))


def test_sim_stat_round_trip_and_errors() -> None:
    stat = arcos.SimStat(true_x_mm=-40_000, true_y_mm=12, true_th_deg=-179, flags=3)
    framed = arcos.encode_sim_stat(stat)
    packets = list(arcos.StreamParser().feed(framed))
    assert arcos.decode_sim_stat(packets[0]) == stat
    with pytest.raises(arcos.SchemaError, match="not a SIMSTAT"):
        arcos.decode_sim_stat(b"\x20abc")
    with pytest.raises(arcos.SchemaError, match="expected at least"):
        arcos.decode_sim_stat(packets[0][:-4])
    with pytest.raises(arcos.SchemaError, match="no NUL"):
        arcos.decode_sim_stat(bytes((arcos.SIMSTAT_REPLY,)) + b"abc")
    with pytest.raises(arcos.SchemaError, match="true_x_mm"):
        arcos.encode_sim_stat(arcos.SimStat(true_x_mm=2**31, true_y_mm=0, true_th_deg=0))
