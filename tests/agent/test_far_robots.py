"""A decentralized agent decodes every near robot's pose and a far one's at 2 Hz."""

from __future__ import annotations

from fleet.agent.decentralized import FAR_EVERY_NS, FAR_M, MAX_CLOSING_M_S, FarRobots
from fleet.control.neighbours import MAX_SIGHTING_AGE_S, SENSING_RANGE_M

_MS = 1_000_000


def test_a_far_robot_cannot_reach_sensing_range_between_two_decoded_poses():
    assert FAR_M - MAX_CLOSING_M_S * FAR_EVERY_NS / 1e9 >= SENSING_RANGE_M
    assert FAR_EVERY_NS / 1e9 < MAX_SIGHTING_AGE_S  # its sighting never goes stale either
    assert MAX_CLOSING_M_S >= 2 * 1.2  # two P3-DX at full speed, head on


def test_far_poses_are_skipped_until_due_near_ones_never():
    far = FarRobots()
    own = (0.0, 0.0)
    far.decoded(2, (FAR_M + 0.1, 0.0), own, 1000 * _MS)
    far.decoded(3, (3.0, 0.0), own, 1000 * _MS)
    assert far.skip(2, 1100 * _MS)
    assert far.skip(2, 1000 * _MS + FAR_EVERY_NS - 1)
    assert not far.skip(2, 1000 * _MS + FAR_EVERY_NS)  # due again
    assert not far.skip(3, 1100 * _MS)
    assert far.skipped == 2
    # It came near: decoded at every sample from then on.
    far.decoded(2, (FAR_M - 0.1, 0.0), own, 1500 * _MS)
    assert not far.skip(2, 1600 * _MS)


def test_before_its_own_first_sample_and_for_unknown_keys_everything_is_decoded():
    far = FarRobots()
    far.decoded(2, (100.0, 0.0), None, 0)
    assert not far.skip(2, 1)
    assert not far.skip(None, 1)
    assert far.robot_id("fleet/f/robot/12/pose") == 12
    assert far.robot_id("fleet/f/other") is None
