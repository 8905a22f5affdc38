"""What controllers know of their fleet (fleet_spec, from any ScenarioView); the sonar gate."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from fleet.control.consensus import scenario_goals
from fleet.control.spec import fleet_spec, sonar_fresh
from fleet.schemas.config import load_scenario


def test_sonar_fresh_needs_every_disc_recently_read():
    assert sonar_fresh([0.1] * 16, 16)
    assert not sonar_fresh([0.1] * 15 + [1e9], 16)  # a disc never read since connect
    assert not sonar_fresh([0.1] * 8, 16)
    assert not sonar_fresh([2.0] + [0.1] * 7, 8)


def test_control_reads_a_scenario_through_its_protocol_only():
    scenario = load_scenario("case3")
    # Only the fields control reads (ScenarioView), as plain values: no schema model.
    robots = tuple(
        SimpleNamespace(
            id=r.id, model=r.model, rear_sonar=r.rear_sonar, start_m=r.start_m, offset_m=r.offset_m
        )
        for r in scenario.robots
    )
    fields = {"graph": scenario.graph, "adjacency": None, "goal_tolerance_m": 0.1}
    plain = SimpleNamespace(robots=robots, consensus="goal", hand_length_m=0.3, models=(), **fields)
    spec, same = fleet_spec(scenario), fleet_spec(plain)
    assert same.ids == spec.ids
    assert same.models == spec.models
    assert np.array_equal(same.offsets_m, spec.offsets_m)
    assert np.array_equal(same.adjacency, spec.adjacency)
    assert (same.style, same.tolerance_m) == (spec.style, spec.tolerance_m)
    assert same.hand_length_m == 0.3
    assert np.array_equal(scenario_goals(plain), scenario_goals(scenario))
    matrix = ((0, 1, 0), (0, 0, 1), (1, 0, 0))
    explicit = SimpleNamespace(**{**vars(plain), "graph": "explicit", "adjacency": matrix})
    spec = fleet_spec(explicit, style="online")
    assert spec.style == "online"
    assert spec.neighbours(spec.ids[0]) == {spec.ids[1]: 1.0}


def test_every_goal_follows_from_the_goals_a_majority_of_the_others_hold():
    # eq. (2): g_i = c + δ_i, so each held goal gives the centre.
    spec = fleet_spec(load_scenario("case3"))
    goals = spec.goals_from([(0.0, 0.0), (1.0, 3.0), (4.0, 1.0)])
    held = {rid: (float(goals[k][0]), float(goals[k][1])) for k, rid in enumerate(spec.ids)}
    first, *others = spec.ids
    found = spec.goals_from_held({rid: held[rid] for rid in others})
    assert found is not None
    derived, votes = found
    assert votes == len(others)
    assert np.allclose(derived[first], held[first], atol=1e-9)
    # One liar among two: no strict majority, no goal.
    liar = {others[0]: held[others[0]], others[1]: (42.0, -7.0)}
    assert spec.goals_from_held(liar) is None
    # Two against one: the majority's centre, for every robot.
    three = {**{rid: held[rid] for rid in spec.ids[:2]}, spec.ids[2]: (42.0, -7.0)}
    derived, votes = spec.goals_from_held(three)
    assert votes == 2
    # The outvoted goal is replaced by the majority's centre plus its offset.
    assert np.allclose(derived[spec.ids[2]], held[spec.ids[2]], atol=1e-9)
    assert spec.goals_from_held({}) is None
