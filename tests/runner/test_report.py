"""The run report: contacts from the simulator's truth and from the robots' own bits."""

from __future__ import annotations

from fleet.runner.report import Outcome, RunRecorder
from fleet.schemas.config import load_scenario


def _recorder() -> RunRecorder:
    return RunRecorder(load_scenario("case3"), "centralized", "goal", 0)


def test_contacts_reported_by_robots_count_without_truth() -> None:
    rec = _recorder()  # a real robot: no simulator truth, only its stall/bump bits
    rec.robot_reported_contacts = {1: 2, 3: 1}
    rep = rec.report(Outcome.REACHED, 1.0)
    assert rep["collisions"] == 3
    assert rep["contacts"]["reported_by_robots"] == 3
    assert rep["contacts"]["simulator_truth"] == 0
    by_id = {r["id"]: r["contacts_reported"] for r in rep["robots"]}
    assert by_id == {1: 2, 2: None, 3: 1}


def test_one_bump_seen_by_truth_and_bits_counts_once() -> None:
    rec = _recorder()
    rec.collisions = 1
    rec.robot_reported_contacts = {1: 1, 2: 0, 3: 0}
    rep = rec.report(Outcome.REACHED, 1.0)
    assert rep["collisions"] == 1
    assert rep["contacts"]["simulator_truth"] == 1
