"""Message models round-trip through msgpack; arbitrary bytes only ever raise SchemaError."""

import contextlib

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    MESSAGE_TYPES,
    ConsensusState,
    EStop,
    Goal,
    MasterStandDown,
    Pose,
    RobotStatus,
    SonarScan,
    VelocityCommand,
    decode,
    decode_any,
    encode,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
positive = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False, width=64)
ids = st.integers(1, 10_000)
stamps = st.integers(0, 2**63 - 1)

poses = st.builds(
    Pose,
    robot_id=ids,
    seq=stamps,
    stamp_ns=stamps,
    x_m=finite,
    y_m=finite,
    theta_rad=finite,
    v_m_s=finite,
    omega_rad_s=finite,
)
sonars = st.integers(0, 16).flatmap(
    lambda n: st.builds(
        SonarScan,
        robot_id=ids,
        seq=stamps,
        stamp_ns=stamps,
        model=st.sampled_from(["p3dx", "p3at"]),
        ranges_m=st.tuples(*[positive] * n),
        ages_s=st.tuples(*[positive] * n),
    )
)
commands = st.builds(
    VelocityCommand,
    robot_id=ids,
    v_m_s=finite,
    omega_rad_s=finite,
    answers_seq=stamps,
    answers_stamp_ns=stamps,
    source=st.sampled_from(["master", "agent", "teleop"]),
)
goals = st.builds(
    Goal,
    robot_id=ids,
    x_m=finite,
    y_m=finite,
    tolerance_m=st.floats(0.001, 10),
    reached=st.booleans(),
)
consensus = st.builds(
    ConsensusState,
    robot_id=ids,
    iteration=stamps,
    stamp_ns=stamps,
    x_m=finite,
    y_m=finite,
    converged=st.booleans(),
)
statuses = st.builds(
    RobotStatus,
    robot_id=ids,
    stamp_ns=stamps,
    model=st.text(max_size=8),
    mode=st.sampled_from(["centralized", "sequential", "decentralized"]),
    link_up=st.booleans(),
    motors_enabled=st.booleans(),
    estopped=st.booleans(),
    latency_p99_ms=finite,
    waiting_for=st.tuples(ids),
)
estops = st.builds(EStop, engaged=st.booleans(), stamp_ns=stamps, reason=st.text(max_size=20))
stand_downs = st.builds(MasterStandDown, stamp_ns=stamps, reason=st.text(max_size=20))

any_message = st.one_of(poses, sonars, commands, goals, consensus, statuses, estops, stand_downs)


@given(any_message)
def test_every_model_round_trips(msg):
    raw = encode(msg)
    assert decode(raw, type(msg)) == msg
    assert decode_any(raw) == msg
    body = msgpack.unpackb(raw)
    assert body["schema"] == msg.schema_name
    assert body["version"] == msg.schema_version


@given(st.binary(max_size=300))
def test_random_bytes_raise_only_schema_error(data):
    for cls in MESSAGE_TYPES.values():
        with contextlib.suppress(SchemaError):
            decode(data, cls)
    with contextlib.suppress(SchemaError):
        decode_any(data)


@given(
    st.dictionaries(
        st.text(max_size=12),
        st.one_of(finite, st.text(), st.integers(-(2**63), 2**63 - 1)),
        max_size=8,
    )
)
def test_random_maps_raise_only_schema_error(obj):
    obj["schema"] = "fleet.Pose"
    obj["version"] = 1
    with contextlib.suppress(SchemaError):
        decode(msgpack.packb(obj), Pose)


def test_sonar_needs_one_age_per_range_and_no_negative_range():
    ok = SonarScan(
        robot_id=1, seq=0, stamp_ns=0, model="p3at", ranges_m=(1.0,) * 8, ages_s=(0.1,) * 8
    )
    body = msgpack.unpackb(encode(ok))
    body["ages_s"] = [0.1] * 7
    with pytest.raises(SchemaError, match="8 ranges but 7 ages"):
        decode(msgpack.packb(body), SonarScan)
    body = msgpack.unpackb(encode(ok))
    body["ranges_m"][0] = -1.0
    with pytest.raises(SchemaError, match="ranges_m"):
        decode(msgpack.packb(body), SonarScan)


def test_errors_say_what_is_wrong():
    good = Pose(robot_id=1, seq=0, stamp_ns=1, x_m=0, y_m=0, theta_rad=0, v_m_s=0, omega_rad_s=0)
    body = msgpack.unpackb(encode(good))
    body["x_m"] = float("nan")
    with pytest.raises(SchemaError, match="x_m"):
        decode(msgpack.packb(body), Pose)
    with pytest.raises(SchemaError, match=r"expected 'fleet\.SonarScan'"):
        decode(encode(good), SonarScan)
    with pytest.raises(SchemaError, match="not msgpack"):
        decode(b"\xc1", Pose)
    body = msgpack.unpackb(encode(good))
    body["version"] = 99
    with pytest.raises(SchemaError, match="version 99"):
        decode(msgpack.packb(body), Pose)


def test_a_command_of_version_1_is_still_read_and_sightings_are_checked():
    # A master not yet upgraded sends version-1 commands (no sightings): still read.
    v2 = VelocityCommand(
        robot_id=2, v_m_s=0.3, omega_rad_s=0.0, answers_seq=9, answers_stamp_ns=1,
        source="master", sightings=((1, 4, 1_000, False),), previous_seq=8,
    )  # fmt: skip
    body = msgpack.unpackb(encode(v2))
    assert body["version"] == 2
    del body["sightings"], body["previous_seq"]
    body["version"] = 1
    old = decode(msgpack.packb(body), VelocityCommand)
    assert (old.sightings, old.previous_seq) == (None, -1)
    body["version"] = 3
    with pytest.raises(SchemaError, match="version 3, expected 2"):
        decode(msgpack.packb(body), VelocityCommand)
    # A sighting of the command's own robot, or one robot twice, is no master's.
    for bad in (((2, 4, 0, False),), ((1, 4, 0, False), (1, 5, 0, False))):
        body = msgpack.unpackb(encode(v2))
        body["sightings"] = [list(s) for s in bad]
        with pytest.raises(SchemaError, match="sightings"):
            decode(msgpack.packb(body), VelocityCommand)
