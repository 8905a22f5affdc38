"""PoseKeeper alone: the anchor, the belief and the pose file, and the gate's "pose verified"
kept with the anchor's (times given, no robot)."""

from __future__ import annotations

from fleet.agent.odometry import PoseBelief, WorldFrame
from fleet.agent.pose_anchor import PoseAnchor
from fleet.agent.pose_keeper import PoseKeeper
from fleet.agent.statefile import PoseWriter, read_pose
from fleet.control.models import P3DX
from fleet.schemas.config import PoseConfig
from fleet.schemas.messages import PoseCommand

S = 1_000_000_000
MONO, WALL = 50 * S, 1_800_000_000 * S


def _keeper(tmp_path, *, asks_sim: bool) -> tuple[PoseKeeper, list[bool]]:
    """A keeper of robot 1 starting at the origin, and what it told the gate, in order."""
    told: list[bool] = []
    anchor = PoseAnchor(
        PoseConfig(),
        start=(0.0, 0.0, 0.0),
        start_source="initial_pose",
        record=None,
        asks_sim=asks_sim,
    )
    belief = PoseBelief(WorldFrame((0.0, 0.0, 0.0)), 1)
    writer = PoseWriter(tmp_path / "f-robot1.json", "f", 1, every_s=1.0)
    return PoseKeeper(anchor, belief, writer, told.append), told


def _confirm(stamp_ns: int) -> PoseCommand:
    return PoseCommand(robot_id=1, stamp_ns=stamp_ns, action="confirm", sender="op")


def test_nothing_drives_before_an_operator_confirms_an_unverified_pose(tmp_path):
    keeper, told = _keeper(tmp_path, asks_sim=False)
    assert told == [False]  # from the start, before any connection
    anchor = keeper.anchor_connection(None, MONO, WALL, P3DX)
    assert not anchor.verified
    assert told == [False, False]
    assert keeper.operator_command(_confirm(1))
    assert told[-1] is True
    # `fleet pose` repeats a command until the status shows it: applied once only.
    assert not keeper.operator_command(_confirm(1))
    assert keeper.operator_command(_confirm(2))
    keeper.unanchor()  # the link dropped: a new connection anchors again
    assert told[-1] is False


def test_a_simulators_pose_anchors_and_a_jump_while_still_reanchors(tmp_path):
    keeper, told = _keeper(tmp_path, asks_sim=True)
    assert keeper.anchor_connection((1.0, 2.0, 0.0), MONO, WALL, P3DX).verified
    assert told[-1] is True
    assert keeper.belief.to_world(MONO, (0.0, 0.0, 0.0)) == (1.0, 2.0, 0.0)
    # Moving, or after a burst, the answer says nothing; standing, a 3 m jump is a move.
    assert not keeper.compare_sim((4.0, 2.0, 0.0), (0.0, 0.0, 0.0), comparable=False)
    assert keeper.compare_sim((4.0, 2.0, 0.0), (0.0, 0.0, 0.0), comparable=True)
    assert keeper.belief.to_world(MONO + S, (0.0, 0.0, 0.0)) == (4.0, 2.0, 0.0)


def test_an_operator_set_applies_at_the_next_sample(tmp_path):
    keeper, _told = _keeper(tmp_path, asks_sim=False)
    keeper.anchor_connection(None, MONO, WALL, P3DX)
    assert not keeper.apply_operator_set((0.0, 0.0, 0.0))  # nothing set yet
    set_cmd = PoseCommand(robot_id=1, stamp_ns=3, action="set", x_m=2.0, y_m=1.0, sender="op")
    assert keeper.operator_command(set_cmd)
    assert keeper.apply_operator_set((0.5, 0.0, 0.0))
    assert keeper.belief.to_world(MONO, (0.5, 0.0, 0.0)) == (2.0, 1.0, 0.0)


def test_the_pose_file_is_written_only_while_the_pose_is_verified(tmp_path):
    keeper, _told = _keeper(tmp_path, asks_sim=False)
    keeper.anchor_connection(None, MONO, WALL, P3DX)
    keeper.belief.to_world(MONO, (0.0, 0.0, 0.0))
    keeper.save((0.0, 0.0), 1, MONO, WALL, force=True)
    assert read_pose(tmp_path / "f-robot1.json", "f", 1) is None  # unverified: not written
    keeper.operator_command(_confirm(1))
    keeper.save((0.0, 0.0), 2, MONO, WALL, force=True, clean_exit=True)
    record = read_pose(tmp_path / "f-robot1.json", "f", 1)
    assert record is not None
    assert (record.seq, record.clean_exit) == (2, True)
