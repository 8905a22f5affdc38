"""A certificate that lies about goals (issue 22): a real TLS router with the generated access
control, a real simulator, two agents and a master (centralized, failover on, so robot
certificates may sign their own robot's goal). Robot 2's certificate answers every goal query
with false goals, many times, early and late; a restarting master and a restarted agent 1 still
adopt the true goals, and no robot drives toward the lie."""

from __future__ import annotations

import contextlib
import math
import os
import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from securekit import Observer, Procs, agent_cmd, client, fleet_cmd, make_certs, start_fleet, tls_of
from securekit import write_config as secure_config

from fleet.bus import free_port, free_port_block, open_session
from fleet.schemas import keys
from fleet.schemas.config import load_fleet_config
from fleet.schemas.messages import Goal, encode
from fleet.security.provenance import seal_for
from testkit import stop_process, wait_for

pytestmark = pytest.mark.slow

# Two robots meeting in the middle, side by side: goals (0, 0.9) and (0, 2.1), 0.9 m off.
MEET = """
name = "meet-side-by-side"
description = "Two robots 3 m apart meet in the middle, 1.2 m apart"
graph = "complete"
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
offset_m = [0.0, -0.6]
[[robots]]
id = 2
model = "p3dx"
start_m = [0.0, 3.0]
offset_m = [0.0, 0.6]
"""
LIE = (42.0, -7.0)
LIES_PER_QUERY = 10
LATE_S = 0.3  # within the master's 0.5 s query window


@dataclass
class GoalFleet:
    fleet: str
    endpoint: str
    certs: Path
    config: Path
    root: Path
    procs: Procs
    observer: Observer
    goals: dict[int, tuple[float, float]]


def _held(observer: Observer, rid: int) -> tuple[float, float] | None:
    st = observer.latest_status(rid)
    return (st.goal_x_m, st.goal_y_m) if st is not None and st.has_goal else None


@pytest.fixture(scope="module")
def goal_fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GoalFleet]:
    root = tmp_path_factory.mktemp("goal-lies")
    certs = make_certs(root / "certs")
    (root / "two.toml").write_text(MEET, encoding="utf-8")
    fleet = f"lies{os.getpid()}"
    endpoint = f"tls/127.0.0.1:{free_port()}"
    base = free_port_block(2, np.random.default_rng())
    config = secure_config(
        root / "fleet.toml", fleet, endpoint, base, scenario="two.toml", failover=True
    )
    procs = Procs(root)
    operator = observer = None
    try:
        start_fleet(procs, config, endpoint, root / "two.toml", base, (1, 2), master=True)
        operator = open_session(client(endpoint, tls_of(certs, "operator")), retry=False)
        observer = Observer(operator, fleet)
        # Both at their goals: from here on, a robot that moves was misled.
        assert wait_for(
            lambda: all((st := observer.latest_status(r)) and st.reached for r in (1, 2)), 90.0
        ), procs.logs()
        goals = {r: _held(observer, r) for r in (1, 2)}
        yield GoalFleet(fleet, endpoint, certs, config, root, procs, observer, goals)
    finally:
        if observer is not None:
            observer.close()
        if operator is not None:
            operator.close()
        procs.stop_all()


class Liar:
    """Robot 2's certificate answering goal queries with lies: for robot 1 on robot 1's key and
    on its own, and for robot 2 signed with robot 2's key (which failover lets it sign), each
    ``LIES_PER_QUERY`` times, half at once and half ``LATE_S`` later."""

    def __init__(self, gf: GoalFleet) -> None:
        cfg = load_fleet_config(gf.config)
        tls = tls_of(gf.certs, "robot-2")
        self.seal = seal_for(cfg, gf.fleet, tls, signs=True)
        self.session = open_session(client(gf.endpoint, tls), retry=False)
        self.fleet = gf.fleet
        self.queries = 0
        self._threads: list[threading.Thread] = []
        self._entities = [
            self.session.declare_queryable(keys.all_robots(gf.fleet, "goal"), self._on_query),
            self.session.declare_queryable(keys.goal(gf.fleet, 2), self._on_query),
        ]

    def publish_own_lie(self, times: int = 5) -> None:
        """Publish a false goal for robot 2 signed with robot 2's key (failover lets robot 2
        publish and sign its own goal): it must not replace the master's in any agent."""
        x, y = LIE
        lie2 = Goal(robot_id=2, x_m=x, y_m=y, tolerance_m=0.1, source="agent")
        pub = self.session.declare_publisher(keys.goal(self.fleet, 2))
        try:
            for _ in range(times):
                pub.put(encode(self.seal.sign(lie2)))
        finally:
            pub.undeclare()

    def _lies(self) -> list[tuple[str, bytes]]:
        x, y = LIE
        lie1 = Goal(robot_id=1, x_m=x, y_m=y, tolerance_m=0.1, source="agent")
        lie2 = lie1.model_copy(update={"robot_id": 2})
        f = self.fleet
        return [
            (keys.goal(f, 1), encode(lie1)),  # unsigned
            (keys.goal(f, 1), encode(self.seal.sign(lie1))),
            (keys.goal(f, 2), encode(self.seal.sign(lie1))),
            (keys.goal(f, 2), encode(self.seal.sign(lie2))),
        ]

    def _answer(self, query: zenoh.Query) -> None:
        for _ in range(LIES_PER_QUERY // 2):
            for key, payload in self._lies():
                # A reply the router refuses, or one to a query already finished.
                with contextlib.suppress(zenoh.ZError):
                    query.reply(key, payload)

    def _on_query(self, query: zenoh.Query) -> None:
        self.queries += 1
        self._answer(query)
        late = threading.Timer(LATE_S, self._answer, args=(query,))
        self._threads.append(late)
        late.start()

    def close(self) -> None:
        for t in self._threads:
            t.join(timeout=2.0)
        for e in self._entities:
            e.undeclare()
        self.session.close()


@pytest.fixture
def liar(goal_fleet: GoalFleet) -> Iterator[Liar]:
    lying = Liar(goal_fleet)
    try:
        yield lying
    finally:
        lying.close()


def _stop(gf: GoalFleet, name: str) -> None:
    for n, proc, _log in gf.procs.started:
        if n == name:
            stop_process(proc)


def _near(a: tuple[float, float] | None, b: tuple[float, float], tol_m: float = 1e-3) -> bool:
    return a is not None and math.dist(a, b) <= tol_m


def test_a_restarting_master_adopts_the_true_goals_not_the_lies(goal_fleet: GoalFleet, liar: Liar):
    gf = goal_fleet
    liar.publish_own_lie()
    _stop(gf, "master")  # on purpose: it stands down, the agents hold still
    xy0 = {r: gf.observer.true_xy(r) for r in (1, 2)}
    gf.procs.start("master2", fleet_cmd("master", "--config", str(gf.config)))
    assert wait_for(lambda: "adopted from the agents" in gf.procs.log("master2"), 40.0), (
        gf.procs.logs()
    )
    log = gf.procs.log("master2")
    for rid, (gx, gy) in gf.goals.items():
        assert f"robot {rid} goal ({gx:.3f}, {gy:.3f}), adopted from the agents" in log, log
    assert "42.000" not in log
    assert "refused" in log  # the lies were heard, and refused
    assert liar.queries >= 1
    # The agents hold the true goals, and nothing drove toward the lie.
    assert wait_for(lambda: all(_near(_held(gf.observer, r), gf.goals[r]) for r in (1, 2)), 5.0)
    for rid in (1, 2):
        assert math.dist(gf.observer.true_xy(rid), xy0[rid]) < 0.2


def test_a_restarted_agent_takes_the_true_goal_not_the_lies(goal_fleet: GoalFleet, liar: Liar):
    gf = goal_fleet
    _stop(gf, "agent1")
    xy0 = gf.observer.true_xy(1)
    queries0 = liar.queries
    gf.procs.start("agent1b", agent_cmd(gf.config, 1))
    assert wait_for(lambda: "the fleet holds its goal" in gf.procs.log("agent1b"), 40.0), (
        gf.procs.logs()
    )
    log = gf.procs.log("agent1b")
    gx, gy = gf.goals[1]
    found = re.search(r"the fleet holds its goal \(([-0-9.]+), ([-0-9.]+)\)", log)
    assert found is not None, log
    assert _near((float(found[1]), float(found[2])), (gx, gy), 2e-3), log
    assert liar.queries > queries0
    # Its status holds the true goal, 2 s on, and robot 1 has not moved off it.
    restarted = gf.observer.latest_status(1).stamp_ns
    assert wait_for(lambda: gf.observer.latest_status(1).stamp_ns > restarted + 2_000_000_000, 10.0)
    assert _near(_held(gf.observer, 1), gf.goals[1])
    assert math.dist(gf.observer.true_xy(1), xy0) < 0.2
    assert "42.000" not in log
