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
    for cls in (Pose, SonarScan, VelocityCommand, Goal):
        assert _FLAT[cls]
    assert not _FLAT[State]  # pose and sonar inside: model_dump


def test_skip_repeats_hands_on_each_change_once_over_real_zenoh() -> None:
    """Goals resent unchanged reach the callback once; a change, and the same goal on
    another key, get through."""
    from fleet.bus import DropCounter, TypedPublisher, subscribe_typed
    from fleet.schemas import keys
    from testkit import wait_for, zenoh_pair

    heard: list[tuple[Goal, str]] = []
    goal = Goal(robot_id=2, x_m=1.0, y_m=2.0, tolerance_m=0.1, reached=False, source="master")
    with zenoh_pair() as (a, b):
        sub = subscribe_typed(
            a,
            keys.all_robots("f", "goal"),
            Goal,
            lambda g, k: heard.append((g, k)),
            DropCounter(),
            skip_repeats=True,
        )
        pub2 = TypedPublisher(b, keys.goal("f", 2))
        pub3 = TypedPublisher(b, keys.goal("f", 3))
        # Until the subscription has reached the publishers' side: a changing goal of robot 4.
        warm = TypedPublisher(b, keys.goal("f", 4))
        for k in range(200):
            warm.put(goal.model_copy(update={"robot_id": 4, "x_m": float(k)}))
            if wait_for(lambda: heard, 0.05):
                break
        assert heard, "the subscription never reached the publishers' session"
        heard.clear()
        reached = goal.model_copy(update={"reached": True})
        # The last put tells when all before it (one key, in order) have arrived. Every put
        # must arrive: back to back, the express queue's DROP would lose some on a loaded box.
        for _ in range(5):
            pub2.put(goal, must_arrive=True)
        pub2.put(reached, must_arrive=True)
        pub3.put(goal.model_copy(update={"robot_id": 3}), must_arrive=True)
        assert wait_for(
            lambda: len(heard) >= 2 and any(k.endswith("/3/goal") for _, k in heard), 5.0
        )
        assert wait_for(
            lambda: [g.reached for g, k in heard if k.endswith("/2/goal")] == [False, True], 5.0
        )
        for _ in range(3):
            pub2.put(reached, must_arrive=True)
        pub2.put(
            goal, must_arrive=True
        )  # after the repeats on its key, in order: they came before it
        flags = [False, True, False]
        assert wait_for(lambda: [g.reached for g, k in heard if k.endswith("/2/goal")] == flags)
        for p in (pub2, pub3, warm):
            p.undeclare()
        sub.undeclare()


def test_a_message_whose_dump_adds_or_changes_fields_is_dumped() -> None:
    from typing import ClassVar

    from pydantic import computed_field, field_serializer

    class Computed(Message):
        schema_name: ClassVar[str] = "test.Computed"
        x_m: float

        @computed_field
        @property
        def double_m(self) -> float:
            return 2 * self.x_m

    class Serialized(Message):
        schema_name: ClassVar[str] = "test.Serialized"
        x_m: float

        @field_serializer("x_m")
        def _rounded(self, value: float) -> float:
            return round(value, 1)

    fast = _encoder()
    for msg in (Computed(x_m=1.25), Serialized(x_m=1.25)):
        assert fast(msg) == encode(msg)
        assert not _FLAT[type(msg)]
