"""The centralized master pairs each sample's pose and sonar whichever comes first."""

from __future__ import annotations

import pytest

from fleet.master.pairing import SamplePairs


def test_a_pose_then_its_sonar_pair():
    pairs: SamplePairs[str, str] = SamplePairs()
    assert pairs.pose(1, 5, "p5") is None
    assert pairs.sonar(1, 5, "s5") == ("p5", "s5")
    assert pairs.unmatched(1) == 0


def test_a_sonar_before_its_pose_pairs_too():
    pairs: SamplePairs[str, str] = SamplePairs()
    assert pairs.sonar(1, 5, "s5") is None
    assert pairs.pose(1, 5, "p5") == ("p5", "s5")


def test_the_next_pose_before_this_sonar_loses_no_sample():
    """Under load the pose subscriber's thread runs ahead of the sonar one's: pose 6 before
    sonar 5. Keeping only the newest pose lost sample 5; both pair."""
    pairs: SamplePairs[str, str] = SamplePairs()
    assert pairs.pose(1, 5, "p5") is None
    assert pairs.pose(1, 6, "p6") is None
    assert pairs.sonar(1, 5, "s5") == ("p5", "s5")
    assert pairs.sonar(1, 6, "s6") == ("p6", "s6")


def test_robots_are_paired_apart():
    pairs: SamplePairs[str, str] = SamplePairs()
    assert pairs.pose(1, 5, "a") is None
    assert pairs.sonar(2, 5, "b") is None
    assert pairs.unmatched(1) == pairs.unmatched(2) == 1


def test_halves_that_never_pair_are_bounded_and_a_restart_forgets_them():
    pairs: SamplePairs[str, str] = SamplePairs(keep=3)
    for seq in range(1, 11):
        pairs.pose(1, seq, f"p{seq}")  # every sonar lost
    assert pairs.unmatched(1) == 3
    assert pairs.sonar(1, 3, "s3") is None  # dropped long ago
    assert pairs.sonar(1, 10, "s10") == ("p10", "s10")
    pairs.forget(1)
    assert pairs.unmatched(1) == 0
    assert pairs.sonar(1, 1, "s1") is None  # a restarted agent's first sample: no old pose


def test_keep_must_be_positive():
    with pytest.raises(ValueError, match="keep"):
        SamplePairs(keep=0)
