"""The master over real Zenoh sessions (TCP on 127.0.0.1, scouting off) with scripted robots."""

import threading
from collections import Counter

import numpy as np
import pytest

from fleet.bus import DropCounter, TypedPublisher, free_port, open_session, subscribe_typed
from fleet.control.consensus import scenario_goals
from fleet.master.process import Master, MasterOptions
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings, load_scenario
from fleet.schemas.messages import Goal, Pose, SonarScan, State, VelocityCommand, encode

FLEET = "mtest"
SCENARIO = load_scenario("fig2")
DISCS = {1: 16, 2: 8, 3: 16}  # fig2: p3dx, p3at, p3dx


def _wait(pred, timeout_s=10.0):
    ev = threading.Event()
    for _ in range(int(timeout_s / 0.02)):
        if pred():
            return True
        ev.wait(0.02)
    return pred()


class Robots:
    """Three scripted agents: liveliness, pose and sonar at 20 Hz, a state queryable."""

    def __init__(self, session):
        self.session = session
        self.seq = 0
        self.lock = threading.Lock()
        self.commands: list[VelocityCommand] = []
        self.goals: dict[int, Goal] = {}
        self.stop = threading.Event()
        drops = DropCounter()
        self.entities = [
            session.liveliness().declare_token(keys.alive_robot(FLEET, r)) for r in DISCS
        ]
        self.entities.append(
            subscribe_typed(
                session,
                keys.all_robots(FLEET, "cmd_vel"),
                VelocityCommand,
                lambda m, k: self._add(self.commands, m),
                drops,
            )
        )
        self.entities.append(
            subscribe_typed(
                session,
                keys.all_robots(FLEET, "goal"),
                Goal,
                lambda m, k: self.goals.__setitem__(m.robot_id, m),
                drops,
            )
        )
        for rid in DISCS:
            self.entities.append(
                session.declare_queryable(keys.state(FLEET, rid), self._state(rid))
            )
        self.pose_pubs = {r: TypedPublisher(session, keys.pose(FLEET, r)) for r in DISCS}
        self.sonar_pubs = {r: TypedPublisher(session, keys.sonar(FLEET, r)) for r in DISCS}
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _add(self, items, msg):
        with self.lock:
            items.append(msg)

    def sample(self, rid):
        spec = SCENARIO.robot(rid)
        pose = Pose(
            robot_id=rid,
            seq=self.seq,
            stamp_ns=self.seq,
            x_m=spec.start_m[0],
            y_m=spec.start_m[1],
            theta_rad=0.0,
            v_m_s=0.0,
            omega_rad_s=0.0,
        )
        sonar = SonarScan(
            robot_id=rid,
            seq=self.seq,
            stamp_ns=self.seq,
            model=SCENARIO.robot(rid).model,
            ranges_m=(5.0,) * DISCS[rid],
            ages_s=(0.1,) * DISCS[rid],
        )
        return pose, sonar

    def _state(self, rid):
        def reply(query):
            pose, sonar = self.sample(rid)
            query.reply(keys.state(FLEET, rid), encode(State(pose=pose, sonar=sonar)))

        return reply

    def _loop(self):
        while not self.stop.wait(0.05):
            self.seq += 1
            for rid in DISCS:
                pose, sonar = self.sample(rid)
                self.pose_pubs[rid].put(pose)
                self.sonar_pubs[rid].put(sonar)

    def close(self):
        self.stop.set()
        self.thread.join(timeout=5)
        for e in self.entities:
            e.undeclare()


@pytest.fixture
def sessions():
    port = free_port()
    hub = open_session(ZenohSettings(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    robots = open_session(ZenohSettings(connect=(f"tcp/127.0.0.1:{port}",)))
    with hub, robots:
        yield hub, robots


@pytest.mark.parametrize("mode", ["centralized", "sequential"])
def test_master_publishes_consensus_goals_and_answers_samples(sessions, mode):
    hub, robot_session = sessions
    robots = Robots(robot_session)
    master = Master(MasterOptions(fleet=FLEET, scenario=SCENARIO, mode=mode, rate_hz=20.0), hub)
    thread = threading.Thread(target=master.run, daemon=True)
    thread.start()
    try:
        assert _wait(lambda: len(robots.goals) == 3)
        expected = scenario_goals(SCENARIO)
        for k, rid in enumerate(DISCS):
            assert np.allclose(
                (robots.goals[rid].x_m, robots.goals[rid].y_m), expected[k], atol=1e-9
            )
        assert _wait(lambda: {c.robot_id for c in list(robots.commands)} == set(DISCS))
        with robots.lock:
            commands = list(robots.commands)
        assert all(c.source == "master" and c.answers_seq > 0 for c in commands)
        if mode == "centralized":
            # Every sample is answered once, the moment both its pose and its sonar are in.
            answered = Counter((c.robot_id, c.answers_seq) for c in commands)
            assert max(answered.values()) == 1
    finally:
        master.stop()
        thread.join(timeout=10)
        robots.close()
    assert not thread.is_alive()


def test_master_drops_mismatched_and_malformed_payloads(sessions):
    hub, robot_session = sessions
    robots = Robots(robot_session)
    master = Master(MasterOptions(fleet=FLEET, scenario=SCENARIO, mode="centralized"), hub)
    thread = threading.Thread(target=master.run, daemon=True)
    thread.start()
    try:
        assert _wait(lambda: len(robots.goals) == 3)
        # A pose for robot 2 published on robot 1's key; a p3dx scan with 3 discs; garbage.
        liar = TypedPublisher(robot_session, keys.pose(FLEET, 1))
        short = TypedPublisher(robot_session, keys.sonar(FLEET, 3))
        raw = robot_session.declare_publisher(keys.sonar(FLEET, 1))
        pose, _ = robots.sample(2)
        bad_scan = SonarScan(
            robot_id=3,
            seq=10**9,
            stamp_ns=10**9,
            model="p3dx",
            ranges_m=(0.2,) * 3,
            ages_s=(0.0,) * 3,
        )
        good_pose = Pose(
            robot_id=3,
            seq=10**9,
            stamp_ns=10**9,
            x_m=3.0,
            y_m=2.0,
            theta_rad=0.0,
            v_m_s=0.0,
            omega_rad_s=0.0,
        )
        TypedPublisher(robot_session, keys.pose(FLEET, 3)).put(good_pose)
        for _ in range(3):
            liar.put(pose)
            short.put(bad_scan)
            raw.put(b"\x93not a map")
        assert _wait(lambda: master.drops.count >= 3)
        with robots.lock:
            assert not any(c.answers_seq == 10**9 for c in robots.commands)
    finally:
        master.stop()
        thread.join(timeout=10)
        robots.close()


def test_master_cli_option_selects_the_navigator_of_every_robot(sessions):
    from fleet.cli import build_parser

    args = build_parser("master").parse_args(
        ["master", "--config", "f.toml", "--navigator", "paper"]
    )
    assert args.navigator == "paper"
    hub, _ = sessions
    options = MasterOptions(fleet=FLEET, scenario=SCENARIO, mode="centralized", navigator="paper")
    master = Master(options, hub)
    assert {d.ctrl.navigator.pipeline for d in master.group.drivers.values()} == {"paper"}


@pytest.mark.parametrize("new_goals", [False, True])
def test_a_starting_master_adopts_the_goals_the_agents_hold(sessions, new_goals):
    hub, robot_session = sessions
    held = {1: (4.0, 1.0), 2: (4.75, 2.299), 3: (5.5, 1.0)}  # agreed before a master restart

    def answer(query):
        for rid, (x, y) in held.items():
            goal = Goal(robot_id=rid, x_m=x, y_m=y, tolerance_m=0.1, source="agent")
            query.reply(keys.goal(FLEET, rid), encode(goal))

    queryable = robot_session.declare_queryable(keys.all_robots(FLEET, "goal"), answer)
    robots = Robots(robot_session)
    master = Master(
        MasterOptions(fleet=FLEET, scenario=SCENARIO, mode="centralized", new_goals=new_goals), hub
    )
    thread = threading.Thread(target=master.run, daemon=True)
    thread.start()
    try:
        assert _wait(lambda: len(robots.goals) == 3)
        expected = scenario_goals(SCENARIO)
        for k, rid in enumerate(DISCS):
            got = (robots.goals[rid].x_m, robots.goals[rid].y_m)
            assert np.allclose(got, expected[k] if new_goals else held[rid], atol=1e-9)
    finally:
        master.stop()
        thread.join(timeout=10)
        robots.close()
        queryable.undeclare()
