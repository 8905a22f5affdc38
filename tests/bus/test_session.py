"""Two real Zenoh peers on 127.0.0.1 with scouting off: typed pub/sub and drop counting."""

import threading

import pytest

from fleet.bus import DropCounter, TypedPublisher, free_port, open_session, subscribe_typed
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings
from fleet.schemas.messages import Pose


@pytest.fixture
def peers():
    port = free_port()
    a = open_session(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))
    b = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    with a, b:
        yield a, b


def _wait(pred, timeout_s=5.0):
    ev = threading.Event()
    for _ in range(int(timeout_s / 0.02)):
        if pred():
            return True
        ev.wait(0.02)
    return pred()


def test_typed_roundtrip_and_drops(peers):
    a, b = peers
    got: list[Pose] = []
    drops = DropCounter()
    key = keys.pose("t", 1)
    sub = subscribe_typed(b, keys.all_robots("t", "pose"), Pose, lambda m, k: got.append(m), drops)
    pub = TypedPublisher(a, key)
    pose = Pose(
        robot_id=1, seq=3, stamp_ns=7, x_m=1.5, y_m=-2, theta_rad=0.1, v_m_s=0, omega_rad_s=0
    )
    raw = a.declare_publisher(key)
    # The subscription needs a moment to propagate: resend until the first arrives.
    assert _wait(lambda: (pub.put(pose), bool(got))[1])
    assert got[0] == pose
    raw.put(b"\x00garbage")
    assert _wait(lambda: drops.count >= 1)
    sub.undeclare()
