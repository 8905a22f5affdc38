"""fleet record on two real Zenoh peers (127.0.0.1, scouting off): channels, counts, schemas,
scene entities, times, and a complete file after a stop."""

from __future__ import annotations

import json
import threading

import pytest
import zenoh
from observekit import read_mcap, scene_entities, validate_json

from fleet.bus import TypedPublisher
from fleet.observe.record import RecordOptions, record
from fleet.observe.tap import PumpStats
from fleet.schemas import keys
from fleet.schemas.config import load_scenario
from fleet.schemas.messages import (
    Goal,
    Message,
    Pose,
    RobotStatus,
    SonarScan,
    VelocityCommand,
    encode,
)
from testkit import wait_for, zenoh_pair

FLEET = "rec"
N = 20  # samples per robot


@pytest.fixture
def peers():
    with zenoh_pair() as (a, b):
        yield a, b


class _Pub:
    """A blocking (never dropping) publisher of encoded messages."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

    def put(self, msg: Message) -> None:
        self.pub.put(encode(msg))


def _publish(session: zenoh.Session, ids: tuple[int, ...]) -> int:
    """N poses, sonar scans, commands, 2 statuses and goals per robot; returns the count."""
    pubs = {}
    for rid in ids:
        for leaf in ("pose", "sonar", "cmd_vel", "status", "goal"):
            pubs[rid, leaf] = _Pub(session, f"{keys.robot_prefix(FLEET, rid)}/{leaf}")
    # A publisher drops what it puts before it knows of the recorder's subscription.
    assert wait_for(lambda: all(p.pub.matching_status.matching for p in pubs.values()))
    sent = 0
    for seq in range(1, N + 1):
        for rid in ids:
            stamp = 1_000_000 * seq + rid
            pubs[rid, "pose"].put(
                Pose(
                    robot_id=rid,
                    seq=seq,
                    stamp_ns=stamp,
                    x_m=rid + 0.01 * seq,
                    y_m=1.0,
                    theta_rad=0.1,
                    v_m_s=0.2,
                    omega_rad_s=0.0,
                )
            )
            pubs[rid, "sonar"].put(
                SonarScan(
                    robot_id=rid,
                    seq=seq,
                    stamp_ns=stamp,
                    model="p3dx",
                    ranges_m=(1.0,) * 8 + (5.0,) * 8,
                    ages_s=(0.0,) * 16,
                )
            )
            pubs[rid, "cmd_vel"].put(
                VelocityCommand(
                    robot_id=rid,
                    v_m_s=0.2,
                    omega_rad_s=0.0,
                    answers_seq=seq,
                    answers_stamp_ns=stamp,
                    source="master",
                )
            )
            sent += 3
            if seq % 10 == 0:
                pubs[rid, "status"].put(
                    RobotStatus(
                        robot_id=rid,
                        stamp_ns=stamp,
                        model="p3dx",
                        mode="centralized",
                        phase="driving",
                        link_up=True,
                        motors_enabled=True,
                        estopped=False,
                    )
                )
                pubs[rid, "goal"].put(Goal(robot_id=rid, x_m=2.0, y_m=2.0, tolerance_m=0.1))
                sent += 2
        threading.Event().wait(0.005)
    return sent


def test_record_roundtrip(peers, tmp_path):
    a, b = peers
    out = tmp_path / "run.mcap"
    stop = threading.Event()
    stats = PumpStats()
    opts = RecordOptions(
        fleet=FLEET,
        out=out,
        scenario=load_scenario("case1"),
        scenario_ref="case1",
        mode="centralized",
        scene_rate_hz=1000.0,
    )
    worker = threading.Thread(target=record, args=(b, opts, stop, stats), daemon=True)
    worker.start()
    try:
        token = a.liveliness().declare_token(keys.alive_robot(FLEET, 1))
        # The recorder is subscribed once it sees the token (history) ...
        assert wait_for(lambda: stats.per_topic.get("/alive/robot/1", 0) >= 1)
        # ... and once a probe pose reaches it, the route is in place for everything that follows.
        probe = TypedPublisher(a, keys.pose(FLEET, 9))
        assert wait_for(
            lambda: (
                probe.put(
                    Pose(
                        robot_id=9,
                        seq=0,
                        stamp_ns=1,
                        x_m=0,
                        y_m=0,
                        theta_rad=0,
                        v_m_s=0,
                        omega_rad_s=0,
                    )
                ),
                stats.per_topic.get("/robot/9/pose", 0) >= 1,
            )[1]
        )
        sent = _publish(a, (1, 2))
        a.put(keys.pose(FLEET, 1), b"\x00not msgpack")
        ok = wait_for(lambda: stats.samples >= sent + 2 and stats.dropped_invalid == 1)
        assert ok, (sent, stats)
        token.undeclare()
        assert wait_for(lambda: stats.per_topic.get("/alive/robot/1", 0) >= 2)
    finally:
        stop.set()
        worker.join(timeout=10)
    assert not worker.is_alive()

    summary, items, metadata, attachments = read_mcap(out)
    assert summary is not None  # indexed, complete file
    assert summary.statistics is not None
    assert summary.statistics.message_count == len(items)
    assert metadata["fleet"]["fleet"] == FLEET
    assert metadata["fleet"]["scenario"] == "case1"
    assert int(metadata["recording"]["dropped_invalid"]) == 1
    assert "scenario.json" in attachments
    counts: dict[str, int] = {}
    for schema, channel, message in items:
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema"
            validate_json(schema.data, message.data, schema.name)
    for rid in (1, 2):
        assert counts[f"/robot/{rid}/pose"] == N
        assert counts[f"/robot/{rid}/sonar"] == N
        assert counts[f"/robot/{rid}/cmd_vel"] == N
        assert counts[f"/robot/{rid}/status"] == N // 10
        assert counts[f"/robot/{rid}/goal"] == N // 10
    alive = [json.loads(m.data) for _s, c, m in items if c.topic == "/alive/robot/1"]
    assert [x["alive"] for x in alive] == [True, False]

    # Times: log time = receive time (epoch ns), publish time = the message's stamp_ns.
    for _s, channel, message in items:
        if channel.topic == "/robot/1/pose" and json.loads(message.data)["seq"] == 5:
            assert message.publish_time == 5_000_001
            assert message.log_time > 1_600_000_000 * 10**9

    # Scene: footprint, heading and hand of every robot, their goals, echoes, the obstacles.
    entities: dict[str, dict[str, dict[int, int]]] = {}
    for schema, channel, message in items:
        if channel.topic.startswith("/scene/"):
            assert (schema.name, schema.encoding) == ("foxglove.SceneUpdate", "protobuf")
            entities.setdefault(channel.topic, {}).update(scene_entities(message.data))
    for rid in (1, 2):
        robot = entities["/scene/robots"][f"robot/{rid}"]
        assert (robot[8], robot[7], robot[9]) == (1, 1, 1)  # cube, arrow, hand sphere
        assert f"goal/{rid}" in entities["/scene/robots"]
        assert entities["/scene/sonar"][f"sonar/{rid}"][9] == 8  # 8 echoes below 5 m
    # case1 has no obstacles: the update is there but empty, or absent.
    assert not entities.get("/scene/obstacles")


def test_obstacles_in_scene(peers, tmp_path):
    _a, b = peers
    out = tmp_path / "case3.mcap"
    opts = RecordOptions(fleet=FLEET, out=out, scenario=load_scenario("case3"), duration_s=0.3)
    record(b, opts, threading.Event())
    _summary, items, _meta, _att = read_mcap(out)
    obstacles = [m for _s, c, m in items if c.topic == "/scene/obstacles"]
    assert obstacles
    ids = scene_entities(obstacles[0].data)
    assert len(ids) == len(load_scenario("case3").obstacles.boxes)
    assert all(v.get(8) == 1 for v in ids.values())
