"""The agent's state files: pose and e-stop latch round-trip, and are checked when read."""

from __future__ import annotations

import pytest

from fleet.agent.errors import AgentError
from fleet.agent.statefile import (
    LatchFile,
    LatchRecord,
    PoseRecord,
    PoseWriter,
    latch_path,
    load_pose,
    read_latch,
    read_pose,
    state_path,
    write_latch,
    write_pose,
)
from fleet.control.estop_latch import EStopLatch


def test_pose_and_latch_round_trip_side_by_side(tmp_path):
    pose = PoseRecord(fleet="lab", robot_id=2, x_m=1.0, y_m=-2.0, theta_rad=0.5, wall_ns=7, seq=3)
    latch = LatchRecord(fleet="lab", robot_id=2, engaged=True, reason="person", wall_ns=9)
    write_pose(state_path(tmp_path, "lab", 2), pose)
    write_latch(latch_path(tmp_path, "lab", 2), latch)
    assert read_pose(state_path(tmp_path, "lab", 2), "lab", 2) == pose
    assert read_latch(latch_path(tmp_path, "lab", 2), "lab", 2) == latch
    assert read_latch(latch_path(tmp_path, "lab", 3), "lab", 3) is None  # no file: nothing held
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "lab-robot2-estop.json",
        "lab-robot2.json",
    ]


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("{", "is not JSON"),
        ('{"schema": "fleet.AgentPose", "version": 1}', "is not a fleet.AgentEStopLatch record"),
        ('{"schema": "fleet.AgentEStopLatch", "version": 2}', "version is not 1"),
        (
            '{"schema": "fleet.AgentEStopLatch", "version": 1, "fleet": "lab", "robot_id": 2,'
            ' "engaged": "maybe", "wall_ns": 1}',
            "field engaged",
        ),
        (
            '{"schema": "fleet.AgentEStopLatch", "version": 1, "fleet": "lab", "robot_id": 3,'
            ' "engaged": true, "wall_ns": 1}',
            "is robot 3 of fleet 'lab', not robot 2",
        ),
    ],
)
def test_a_bad_latch_file_is_named_with_the_reason(tmp_path, text, reason):
    path = latch_path(tmp_path, "lab", 2)
    path.write_text(text, encoding="utf-8")
    with pytest.raises(AgentError, match=reason) as info:
        read_latch(path, "lab", 2)
    assert str(path) in str(info.value)
    assert "e-stop latch file" in str(info.value)


def test_pose_writer_writes_on_motion_or_age_only(tmp_path):
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    s = 1_000_000_000
    writer.save((0.0, 0.0, 0.0), (0.0, 0.0), 1, 10 * s, 99 * s, force=False)
    assert read_pose(path, "f", 1).seq == 1
    writer.save((0.005, 0.0, 0.0), (0.0, 0.0), 2, 10 * s + s // 2, 99 * s, force=False)
    assert read_pose(path, "f", 1).seq == 1  # moved 5 mm within 1 s: not yet
    writer.save((0.02, 0.0, 0.0), (0.0, 0.0), 3, 10 * s + s // 2, 99 * s, force=False)
    assert read_pose(path, "f", 1).seq == 3  # moved 2 cm
    writer.save((0.02, 0.0, 0.0), (0.0, 0.0), 4, 11 * s + s // 2, 100 * s, force=False)
    assert read_pose(path, "f", 1).wall_ns == 100 * s  # 1 s passed
    writer.save((0.02, 0.0, 0.0), (0.0, 0.0), 5, 11 * s + s // 2, 101 * s, force=True)
    assert read_pose(path, "f", 1).seq == 5


def test_the_latch_file_keeps_what_the_latch_holds_and_an_unreadable_one_counts_engaged(tmp_path):
    latch = EStopLatch()
    path = latch_path(tmp_path, "lab", 2)
    store = LatchFile(path, "lab", 2, clock=lambda: 42)
    assert store.resume() is None  # no file: nothing held
    latch.resume(True, "person in the aisle")
    store.persist(latch)
    assert store.resume() == LatchRecord(
        fleet="lab", robot_id=2, engaged=True, reason="person in the aisle", wall_ns=42
    )
    path.write_text("{", encoding="utf-8")
    unreadable = store.resume()
    assert unreadable is not None
    assert unreadable.engaged
    assert "unreadable latch file" in unreadable.reason


def test_a_moving_robots_pose_file_is_written_10_times_a_second_and_fsynced_once(
    tmp_path, monkeypatch
):
    """At 10 Hz and 2 cm per sample, a write every 0.1 s (a restart reads the newest), each one
    ``pwrite`` in place; the file is laid out (file and directory fsynced) once, and then
    fsynced by ``flush`` once per ``every_s``, and by every forced write."""
    import fleet.schemas.records as records

    synced: list[int] = []
    real_fsync = records.os.fsync
    monkeypatch.setattr(records.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    s = 1_000_000_000
    written = []
    for k in range(10):  # 10 Hz for 1 s, at 0.2 m/s
        pose, now_ns = (0.02 * k, 0.0, 0.0), 10 * s + k * s // 10
        writer.save(pose, (0.2, 0.0), k + 1, now_ns, 99 * s, force=False)
        writer.flush(now_ns)
        written.append(read_pose(path, "f", 1).seq)
    assert written == list(range(1, 11))
    assert len(synced) == 2  # the first write only: file and directory
    inode = path.stat().st_ino
    writer.save((0.3, 0.0, 0.0), (0.2, 0.0), 11, 11 * s + s // 5, 99 * s, force=False)  # 1.2 s on
    assert len(synced) == 2  # writing never fsyncs ...
    writer.flush(11 * s + s // 5)
    assert len(synced) == 3  # ... flush does, once every_s passed
    writer.flush(11 * s + s // 4)
    assert len(synced) == 3  # nothing new to sync
    writer.save(
        (0.32, 0.0, 0.0), (0.0, 0.0), 12, 11 * s + s // 4, 99 * s, force=True, clean_exit=True
    )
    assert len(synced) == 4
    assert read_pose(path, "f", 1).clean_exit
    assert path.stat().st_ino == inode  # rewritten in place, not renamed per write


def _slots(path):
    raw = path.read_bytes()
    return raw[:512], raw[512:]


def test_a_torn_slot_leaves_the_other_one(tmp_path):
    """A write the agent did not finish (a crash or power loss mid-pwrite) tears its own slot
    only: the reader takes the other, one sample older, and says nothing is wrong."""
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    for k in range(1, 4):
        writer.save((0.1 * k, 0.0, 0.0), (0.0, 0.0), k, k * 10**9, k, force=True)
    assert read_pose(path, "f", 1).seq == 3
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    assert all('"schema":"fleet.AgentPose"' in line for line in lines)
    newest, older = sorted(_slots(path), key=lambda slot: slot[:16], reverse=True)
    assert b'"seq":3' in newest
    assert b'"seq":2' in older
    raw = path.read_bytes()
    at = raw.index(newest) + 60
    path.write_bytes(raw[:at] + b"9" * 8 + raw[at + 8 :])  # half the new bytes landed
    assert read_pose(path, "f", 1).seq == 2


def test_a_file_with_no_intact_slot_names_the_file_and_why(tmp_path):
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((0.1, 0.0, 0.0), (0.0, 0.0), 1, 0, 0, force=True)
    raw = bytearray(path.read_bytes())
    raw[100] ^= 0x01
    raw[612] ^= 0x01
    path.write_bytes(bytes(raw))
    with pytest.raises(AgentError, match=r"pose file .*f-robot1.json: no intact slot .*CRC"):
        read_pose(path, "f", 1)
    record, note = load_pose(path, "f", 1)
    assert record is None
    assert "no intact slot" in note


def test_a_pose_file_of_one_json_record_still_reads(tmp_path):
    """The earlier layout (one JSON object, renamed into place) is read as before, and the
    writer's first write replaces it with the slot layout."""
    path = state_path(tmp_path, "f", 1)
    write_pose(
        path, PoseRecord(fleet="f", robot_id=1, x_m=1.0, y_m=2.0, theta_rad=0.5, wall_ns=1, seq=7)
    )
    assert read_pose(path, "f", 1).seq == 7
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((1.0, 2.0, 0.5), (0.0, 0.0), 8, 0, 2, force=False)
    assert read_pose(path, "f", 1).seq == 8
    assert path.stat().st_size == 1024


def test_the_pose_file_keeps_the_twist_within_what_a_robot_can_do(tmp_path):
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((1.0, 0.0, 0.0), (1.2, -0.5), 1, 0, 0, force=True)
    rec = read_pose(path, "f", 1)
    assert (rec.v_m_s, rec.omega_rad_s) == (1.2, -0.5)
    # A twist no robot drives is bounded, a non-finite one is 0: the file always reads back.
    writer.save((1.0, 0.0, 0.0), (40.0, float("nan")), 2, 0, 0, force=True)
    rec = read_pose(path, "f", 1)
    assert (rec.v_m_s, rec.omega_rad_s) == (3.0, 0.0)
