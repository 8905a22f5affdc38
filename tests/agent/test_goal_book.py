"""Every robot's newest goal as an agent holds it (fleet.agent.goals.GoalBook)."""

import zenoh

from fleet.agent.goals import GoalBook
from fleet.bus import DropCounter
from fleet.schemas import keys
from fleet.schemas.messages import Goal


def _goal(rid: int, x_m: float) -> Goal:
    return Goal(robot_id=rid, x_m=x_m, y_m=0.0, tolerance_m=0.1, reached=False, source="master")


def test_the_newest_goal_of_each_robot_is_kept():
    book = GoalBook("f", 1, DropCounter())
    book.hear(_goal(1, 1.0), keys.goal("f", 1))
    book.hear(_goal(1, 2.0), keys.goal("f", 1))
    book.hear(_goal(2, 3.0), keys.goal("f", 2))
    assert [book.get(r).x_m for r in (1, 2)] == [2.0, 3.0]
    assert book.get(3) is None
    assert sorted(book.held()) == [1, 2]


def test_a_goal_on_another_robots_key_is_dropped_and_counted():
    drops = DropCounter()
    book = GoalBook("f", 1, drops)
    book.hear(_goal(1, 1.0), keys.goal("f", 2))
    assert book.get(1) is None
    assert book.get(2) is None
    assert drops.count == 1


def test_an_agent_answers_a_query_for_its_own_robot_only():
    book = GoalBook("f", 2, DropCounter())
    for rid in (1, 2):
        book.hear(_goal(rid, float(rid)), keys.goal("f", rid))
    key, goal = book.answer(zenoh.KeyExpr(keys.all_robots("f", "goal")))
    assert (key, goal.robot_id) == (keys.goal("f", 2), 2)
    assert book.answer(zenoh.KeyExpr(keys.goal("f", 1))) is None
    assert GoalBook("f", 3, DropCounter()).answer(zenoh.KeyExpr(keys.goal("f", 3))) is None


def test_a_querys_answer_fills_only_a_robot_none_was_heard_of():
    # The subscription is declared before the query: what it heard is newer than any reply.
    book = GoalBook("f", 1, DropCounter())
    book.hear(_goal(1, 2.0), keys.goal("f", 1))
    book.recall(_goal(1, 1.0))  # a stale reply
    book.recall(_goal(2, 3.0))
    assert [book.get(r).x_m for r in (1, 2)] == [2.0, 3.0]
