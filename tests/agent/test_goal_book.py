"""Every robot's newest goal as an agent holds it (fleet.agent.goals.GoalBook)."""

import zenoh

from fleet.agent.goals import GoalBook
from fleet.bus import DropCounter
from fleet.schemas import keys
from fleet.schemas.messages import Goal


def _goal(rid: int, x_m: float) -> Goal:
    return Goal(robot_id=rid, x_m=x_m, y_m=0.0, tolerance_m=0.1, reached=False, source="master")


def test_the_newest_goal_of_each_robot_is_kept():
    book = GoalBook("f", DropCounter())
    book.hear(_goal(1, 1.0), keys.goal("f", 1))
    book.hear(_goal(1, 2.0), keys.goal("f", 1))
    book.hear(_goal(2, 3.0), keys.goal("f", 2))
    assert [book.get(r).x_m for r in (1, 2)] == [2.0, 3.0]
    assert book.get(3) is None


def test_a_goal_on_another_robots_key_is_dropped_and_counted():
    drops = DropCounter()
    book = GoalBook("f", drops)
    book.hear(_goal(1, 1.0), keys.goal("f", 2))
    assert book.get(1) is None
    assert book.get(2) is None
    assert drops.count == 1


def test_a_query_gets_the_goals_its_key_expression_matches():
    book = GoalBook("f", DropCounter())
    for rid in (1, 2):
        book.hear(_goal(rid, float(rid)), keys.goal("f", rid))
    every = book.matching(zenoh.KeyExpr(keys.all_robots("f", "goal")))
    assert sorted(key for key, _goal in every) == [keys.goal("f", 1), keys.goal("f", 2)]
    assert [g.robot_id for _k, g in book.matching(zenoh.KeyExpr(keys.goal("f", 2)))] == [2]


def test_a_querys_reply_fills_only_a_robot_none_was_heard_of():
    # The subscription is declared before the query: what it heard is newer than any reply.
    book = GoalBook("f", DropCounter())
    book.hear(_goal(1, 2.0), keys.goal("f", 1))
    book.recall(_goal(1, 1.0), keys.goal("f", 1))  # a stale reply
    book.recall(_goal(2, 3.0), keys.goal("f", 2))
    assert [book.get(r).x_m for r in (1, 2)] == [2.0, 3.0]
    drops = DropCounter()
    GoalBook("f", drops).recall(_goal(1, 1.0), keys.goal("f", 2))
    assert drops.count == 1
