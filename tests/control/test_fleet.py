"""The per-robot controller shared by master, agents and in-process runs."""

import numpy as np

from fleet.control.fleet import RobotController, fleet_spec, sonar_fresh
from fleet.control.position import hand_position
from fleet.schemas.config import load_scenario
from testkit import reference_goals


def test_sonar_fresh_needs_every_disc_recently_read():
    assert sonar_fresh([0.1] * 16, 16)
    assert not sonar_fresh([0.1] * 15 + [1e9], 16)  # a disc never read since connect
    assert not sonar_fresh([0.1] * 8, 16)
    assert not sonar_fresh([2.0] + [0.1] * 7, 8)


def test_online_states_agree_on_the_closed_form_of_the_hands():
    # Robots that never move (all commands ignored): the exchanged states still converge,
    # to the closed form of eq. 2 on the initial hand positions, because they are the states
    # themselves and not the robots' positions.
    scenario = load_scenario("fig4")
    spec = fleet_spec(scenario)
    ctrls = {r.id: RobotController(spec, r.id) for r in scenario.robots}
    poses = {r.id: (r.start_m[0], r.start_m[1], r.heading_rad) for r in scenario.robots}
    free = [5.0] * 16
    for step in range(3000):
        xis = {rid: c.info_state(*poses[rid]) for rid, c in ctrls.items()}
        for rid, c in ctrls.items():
            c.step(*poses[rid], free[: c.model.n_sonars], xis, step * 0.1)
    hands = np.array([hand_position(*poses[r.id], scenario.hand_length_m) for r in scenario.robots])
    expected = reference_goals(spec.adjacency, hands, spec.offsets_m)
    got = np.array(
        [ctrls[r.id].info_state(*poses[r.id]) + ctrls[r.id].offset_m for r in scenario.robots]
    )
    assert np.allclose(got, expected, atol=1e-3)
