"""Graphs and consensus, eq. (1) and (2)."""

import numpy as np
import pytest

from fleet.control.consensus import (
    DistributedConsensus,
    closed_form_goals,
    integrate_consensus,
    left_eigenvector,
    scenario_goals,
)
from fleet.control.errors import ControlError
from fleet.control.graph import (
    adjacency,
    complete_graph,
    cycle_graph,
    in_neighbours,
    is_balanced,
    is_strongly_connected,
    laplacian,
    line_graph,
)
from fleet.schemas.config import load_scenario
from testkit import reference_goals

# Documented reference values: the paper's fig. 2 experiment (section III-B) starts the robots
# at r_1 = (0, 0), r_2 = (1, 5), r_3 = (3, 2) with offsets δ_1 = (0, 0), δ_2 = (0.75, 1.299),
# δ_3 = (1.5, 0).
STARTS = np.array([[0.0, 0.0], [1.0, 5.0], [3.0, 2.0]])
OFFSETS = np.array([[0.0, 0.0], [0.75, 1.299], [1.5, 0.0]])
# The directed cycle 1 <- 2 <- 3 <- 1 (fig2's graph), written out rather than built.
CYCLE3 = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
# Balanced, so eq. (2) ends at the offset-corrected average of the starts plus each offset.
FIG2_GOALS = (STARTS - OFFSETS).mean(axis=0) + OFFSETS


def test_builders_and_laplacian():
    assert cycle_graph(3).tolist() == [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
    assert complete_graph(3).sum() == 6
    assert line_graph(3).tolist() == [[0, 1, 0], [1, 0, 1], [0, 1, 0]]
    lap = laplacian(cycle_graph(4))
    assert np.allclose(lap.sum(axis=1), 0)
    assert is_strongly_connected(cycle_graph(5))
    assert not is_strongly_connected(np.array([[0, 1, 0], [0, 0, 1], [0, 0, 0.0]]))
    assert is_balanced(cycle_graph(4))
    assert in_neighbours(cycle_graph(3), 2) == {0: 1.0}
    with pytest.raises(ControlError, match="unknown graph"):
        adjacency("star", 3)


def test_fig2_goals_cycle():
    assert np.allclose(reference_goals(CYCLE3, STARTS, OFFSETS), FIG2_GOALS, atol=1e-12)
    goals = closed_form_goals(cycle_graph(3), STARTS, OFFSETS)
    assert np.allclose(goals, FIG2_GOALS, atol=1e-9)
    assert np.allclose(scenario_goals(load_scenario("fig2")), FIG2_GOALS, atol=1e-9)


def test_ode_matches_closed_form():
    final, traj = integrate_consensus(cycle_graph(3), STARTS, OFFSETS)
    assert np.allclose(final, FIG2_GOALS, atol=1e-3)
    assert traj.shape[1:] == (3, 2)
    assert np.allclose(traj[0], STARTS)


def test_unbalanced_digraph_uses_left_eigenvector():
    a = np.array([[0, 1, 0], [0, 0, 1], [2, 1, 0.0]])
    assert not is_balanced(a)
    w = left_eigenvector(a)
    assert np.allclose(w @ laplacian(a), 0, atol=1e-12)
    expected = reference_goals(a, STARTS, OFFSETS)
    goals = closed_form_goals(a, STARTS, OFFSETS)
    assert np.allclose(goals, expected)
    # The offset-corrected average would be wrong here: the eigenvector is not uniform.
    assert not np.allclose(goals, (STARTS - OFFSETS).mean(axis=0) + OFFSETS, atol=1e-2)
    final, _ = integrate_consensus(a, STARTS, OFFSETS)
    assert np.allclose(final, goals, atol=1e-4)


def test_not_strongly_connected_rejected():
    with pytest.raises(ControlError, match="strongly connected"):
        closed_form_goals(np.array([[0, 1.0], [0, 0]]), STARTS[:2], OFFSETS[:2])


@pytest.mark.parametrize(
    "graph",
    [
        cycle_graph(3),
        complete_graph(3),
        line_graph(3),
        np.array([[0, 1, 0], [0, 0, 1], [2, 1, 0.0]]),
    ],
)
def test_distributed_rounds_reach_closed_form(graph):
    agents = [DistributedConsensus.create(graph, i, STARTS[i], OFFSETS[i], 5.0) for i in range(3)]
    rng = np.random.default_rng(1)
    for _ in range(5_000):
        if all(a.done for a in agents):
            break
        # Deliver in a random order and step agents in a random order: rounds keep them in step.
        for i in rng.permutation(3):
            for j in rng.permutation(3):
                if i != j:
                    o = agents[j]
                    agents[i].accept(j, o.iteration, o.xi, o.previous_xi)
            agents[i].try_step()
    assert all(a.done for a in agents)
    goals = np.array([a.goal for a in agents])
    assert np.allclose(goals, reference_goals(graph, STARTS, OFFSETS), atol=1e-3)


def test_distributed_waits_for_missing_neighbour():
    a = cycle_graph(3)  # agent 0 listens to agent 1; agent 2 listens to agent 0
    agent = DistributedConsensus.create(a, 0, STARTS[0], OFFSETS[0], 5.0)
    # Needs agent 1's round 0, and agent 2 (a listener) must have reached round 0.
    assert agent.missing() == [1, 2]
    assert not agent.try_step()
    agent.accept(1, 0, STARTS[1] - OFFSETS[1], None)
    assert agent.missing() == [2]
    agent.accept(2, 0, STARTS[2] - OFFSETS[2], None)
    assert agent.try_step()
    agent.accept(1, 1, STARTS[1] - OFFSETS[1], None)
    # Agent 2 is still at round 0: stepping again would outrun what we can resend to it.
    assert agent.missing() == [2]
    agent.accept(2, 1, STARTS[2] - OFFSETS[2], None)
    assert agent.try_step()
    assert agent.iteration == 2
