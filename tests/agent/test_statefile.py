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
    real_fsync, real_fdatasync = records.os.fsync, records.os.fdatasync
    monkeypatch.setattr(records.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd)))
    monkeypatch.setattr(records.os, "fdatasync", lambda fd: (synced.append(fd), real_fdatasync(fd)))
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
    return raw[:4096], raw[4096:]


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
    raw[4196] ^= 0x01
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
    assert path.stat().st_size == 8192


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


def test_after_the_last_write_nothing_overwrites_the_clean_exit(tmp_path):
    """A link thread still in its sample when the agent winds down writes no more: the clean
    exit stays the file's newest record."""
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((0.1, 0.0, 0.0), (0.0, 0.0), 1, 0, 0, force=False)
    writer.save((0.2, 0.0, 0.0), (0.0, 0.0), 2, 10**8, 1, force=True, clean_exit=True, last=True)
    writer.save((0.5, 0.0, 0.0), (0.3, 0.0), 3, 2 * 10**8, 2, force=False)
    writer.save((0.6, 0.0, 0.0), (0.3, 0.0), 4, 3 * 10**8, 3, force=True)
    record = read_pose(path, "f", 1)
    assert record.seq == 2
    assert record.clean_exit


def test_the_state_threads_writes_are_timed_only_and_never_go_back_in_samples(tmp_path):
    path = tmp_path / "f-robot1.json"
    s = 1_000_000_000
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((0.0, 0.0, 0.0), (0.0, 0.0), 5, 0, 0, force=False)
    # Moved, but the state thread writes only once every_s passed since the last write.
    writer.save((0.5, 0.0, 0.0), (0.0, 0.0), 6, s // 2, 0, force=False, timed_only=True)
    assert read_pose(path, "f", 1).seq == 5
    writer.save((0.5, 0.0, 0.0), (0.0, 0.0), 6, s, 0, force=False, timed_only=True)
    assert read_pose(path, "f", 1).seq == 6
    writer.save((0.9, 0.0, 0.0), (0.0, 0.0), 4, 3 * s, 0, force=False)  # an older sample
    assert read_pose(path, "f", 1).seq == 6


def test_flush_syncs_a_duplicate_descriptor(tmp_path, monkeypatch):
    """The fsync runs on a duplicate of the file's descriptor, outside the writer's lock, and
    counts as durable only when it succeeded."""
    import fleet.schemas.records as records

    synced: list[int] = []
    monkeypatch.setattr(records.os, "fdatasync", synced.append)
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    s = 1_000_000_000
    writer.save((0.0, 0.0, 0.0), (0.0, 0.0), 1, 0, 0, force=False)  # laid out: durable
    writer.save((0.1, 0.0, 0.0), (0.0, 0.0), 2, s // 10, 0, force=False)
    writer.flush(s // 10)
    assert synced == []  # every_s has not passed since the layout
    writer.flush(2 * s)
    assert len(synced) == 1
    writer.flush(3 * s)
    assert len(synced) == 1  # nothing new

    def fail(_fd: int) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(records.os, "fdatasync", fail)
    writer.save((0.2, 0.0, 0.0), (0.0, 0.0), 3, 4 * s, 0, force=False)
    writer.flush(5 * s)
    inode = path.stat().st_ino
    monkeypatch.setattr(records.os, "fdatasync", synced.append)
    writer.save((0.3, 0.0, 0.0), (0.0, 0.0), 4, 6 * s, 0, force=False)
    # A failed fsync may have lost writes: the next write lays the file out anew.
    assert path.stat().st_ino != inode
    assert read_pose(path, "f", 1).seq == 4


def test_a_torn_first_slot_still_reads_the_second(tmp_path):
    path = tmp_path / "f-robot1.json"
    writer = PoseWriter(path, "f", 1, every_s=1.0)
    writer.save((0.1, 0.0, 0.0), (0.0, 0.0), 1, 0, 0, force=True)
    writer.save((0.2, 0.0, 0.0), (0.0, 0.0), 2, 10**8, 0, force=True)  # slot 0
    raw = bytearray(path.read_bytes())
    raw[0:40] = b"\0" * 40  # slot 0's head and the start of its record are gone
    path.write_bytes(bytes(raw))
    assert read_pose(path, "f", 1).seq == 1
