"""The publishers' encoder gives :func:`fleet.schemas.messages.encode`'s bytes, message by
message, whether or not it takes the flat path."""

from __future__ import annotations

import pytest

from fleet.bus.session import _FLAT, _encoder
from fleet.schemas.messages import (
    ConsensusState,
    EStop,
    Goal,
    Message,
    Pose,
    SonarScan,
    State,
    VelocityCommand,
    decode_any,
    encode,
)

_POSE = Pose(
    robot_id=3, seq=7, stamp_ns=123, x_m=1.5, y_m=-2.0, theta_rad=0.25, v_m_s=0.4, omega_rad_s=0
)
_SONAR = SonarScan(
    robot_id=3,
    seq=7,
    stamp_ns=123,
    model="p3dx",
    ranges_m=[5.0] * 15 + [0.25],  # a list, validated into a tuple
    ages_s=(0.1,) * 15 + (1e9,),
)
MESSAGES: list[Message] = [
    _POSE,
    _SONAR,
    VelocityCommand(
        robot_id=3,
        v_m_s=0.2,
        omega_rad_s=-0.1,
        answers_seq=7,
        answers_stamp_ns=123,
        source="master",
    ),
    Goal(robot_id=3, x_m=1.0, y_m=2.0, tolerance_m=0.1, reached=True, source="agent"),
    ConsensusState(robot_id=3, iteration=4, stamp_ns=9, x_m=0.5, y_m=0.5, style="online"),
    EStop(engaged=True, reason="test", stamp_ns=5),
    State(pose=_POSE, sonar=_SONAR, max_v_m_s=1.2, max_omega_rad_s=5.0),
]


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_the_publishers_encoder_gives_encodes_bytes(msg: Message) -> None:
    fast = _encoder()
    assert fast(msg) == encode(msg)
    assert decode_any(fast(msg)) == msg


def test_only_messages_without_nested_models_take_the_flat_path() -> None:
    fast = _encoder()
    for msg in MESSAGES:
        fast(msg)
    assert _FLAT[Pose] and _FLAT[SonarScan] and _FLAT[VelocityCommand] and _FLAT[Goal]
    assert not _FLAT[State]  # pose and sonar inside: model_dump
