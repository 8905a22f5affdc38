"""Decentralized mode: the agent agrees on goals with its graph neighbours and drives itself.

Built by the agent from ``--controller fleet.agent.decentralized:make_controller``. It drives
through the same :class:`~fleet.control.driver.RobotDriver` as the master and the in-process
runner (sonar gate, robot time, neighbour states, other robots, goal pace); only the way the
information arrives is its own:

- ``goal`` style: a synchronous, round-based distributed consensus on ξ = x - δ
  (:class:`~fleet.control.consensus.DistributedConsensus`) over ``fleet/<fleet>/consensus/<id>``.
  States are published as soon as a round completes (rounds run at network speed, in the
  subscriber callback) and again with every sample so that a lost message is made good. The
  driver has no goal, so it holds the robot still, until every round has run; then the robot
  navigates to its goal.
- ``online`` style: each sample publishes the robot's information state ξ_i (eq. 3, then eq. 2
  in the loop); the driver runs hand-position consensus with the newest neighbour states.
- every robot's pose (``robot/*/pose``: any robot may come within sensing range) goes to the
  driver, stamped with its arrival on this machine, for robot-robot avoidance.

A neighbour whose state is missing or older than ``stale_after_s`` (since its arrival) holds the
robot still, and the status says which neighbours are awaited. Times are monotonic ns of this
machine.

Neighbour information age (docs/design.md, "Timing and latency"), online style:
each time a command is computed, for each neighbour, the age of the newest :class:`ConsensusState`
received from it, kept in bounded windows and written to the agent's latency summary
(:meth:`latency_extra`):

- ``neighbour_age_samples_ms``: ``now - state.stamp_ns`` (the sender's stamp): the whole age,
  link delay included; valid when sender and receiver share a monotonic clock (one host, as in
  ``fleet bench latency``); across laptops it needs synchronized clocks;
- ``neighbour_arrival_age_samples_ms``: ``now -`` arrival time on this agent (no clock sync
  needed, transport delay excluded).

In the goal style consensus finishes in a burst of rounds before the robots move and no
neighbour information is used afterwards, so no samples are recorded (the windows stay empty).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from fleet.agent.local import ControllerContext, ControllerReport
from fleet.bus import DropCounter, TypedPublisher, subscribe_typed
from fleet.control.consensus import DistributedConsensus
from fleet.control.driver import DriveResult, GoalUpdate, RobotDriver
from fleet.control.models import RobotLimits
from fleet.control.neighbours import SENSING_RANGE_M
from fleet.control.spec import fleet_spec
from fleet.control.values import PoseSample, SonarSample
from fleet.schemas import keys
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    ConsensusState,
    Goal,
    Pose,
    RobotPhase,
    RobotStatus,
    SonarScan,
    decode,
)

__all__ = ["DecentralizedController", "make_controller"]

log = logging.getLogger(__name__)

# Bound on the initial disagreement (m) every agent assumes when sizing its rounds, so that all
# agents run the same number of rounds without exchanging it.
_SPREAD_BOUND_M = 100.0
_AGE_WINDOW = 10_000
# With an adopted goal, how long (ns) to wait for every other robot's first pose before driving.
_SIGHTING_WAIT_NS = 1_000_000_000
# A robot farther than FAR_M is decoded only once per FAR_EVERY_NS: even closing at
# MAX_CLOSING_M_S (two robots at full speed, with room to spare) it cannot come within
# SENSING_RANGE_M (where the driver sees robots) before its next pose is decoded.
MAX_CLOSING_M_S = 3.0
FAR_EVERY_NS = 500_000_000
FAR_M = SENSING_RANGE_M + MAX_CLOSING_M_S * FAR_EVERY_NS / 1e9


class FarRobots:
    """Which robots' poses to decode: all near ones, a far one's once per ``FAR_EVERY_NS``.

    Every agent hears every robot's pose (``robot/*/pose``), N - 1 per sample; decoding each
    made a decentralized agent's cost grow with the fleet. Pure: times are arguments.
    """

    def __init__(self) -> None:
        self._skip_until_ns: dict[int, int] = {}
        self._ids: dict[str, int | None] = {}
        self.skipped = 0

    def robot_id(self, key: str) -> int | None:
        """The robot id in a pose key, remembered per key."""
        rid = self._ids.get(key)
        if rid is None and key not in self._ids:
            rid = self._ids[key] = keys.robot_id_from_key(key)
        return rid

    def skip(self, robot_id: int | None, now_ns: int) -> bool:
        """True when this pose need not be decoded (its robot is far; counted)."""
        if robot_id is None or now_ns >= self._skip_until_ns.get(robot_id, 0):
            return False
        self.skipped += 1
        return True

    def decoded(
        self,
        robot_id: int,
        xy_m: tuple[float, float],
        own_xy_m: tuple[float, float] | None,
        now_ns: int,
    ) -> None:
        """A pose of ``robot_id`` at ``xy_m`` was decoded at ``now_ns``; this robot is at
        ``own_xy_m`` (None before its first sample: every pose is decoded)."""
        if own_xy_m is None:
            return
        dx, dy = xy_m[0] - own_xy_m[0], xy_m[1] - own_xy_m[1]
        if dx * dx + dy * dy > FAR_M * FAR_M:
            self._skip_until_ns[robot_id] = now_ns + FAR_EVERY_NS
        else:
            self._skip_until_ns.pop(robot_id, None)


class DecentralizedController:
    """One agent's consensus and navigation (a :class:`~fleet.agent.local.LocalController`).

    ``navigator`` is a pipeline name of ``NAVIGATORS``; ``stale_after_s`` bounds the age (s) of a
    neighbour's online state.
    """

    def __init__(
        self,
        ctx: ControllerContext,
        style: str | None = None,
        stale_after_s: float = 1.0,
        navigator: str = "full",
    ) -> None:
        self.ctx = ctx
        scenario = ctx.config.load_scenario()
        self.spec = fleet_spec(scenario, style=style)
        self.rid = ctx.robot_id
        self.index = self.spec.index(self.rid)
        self.driver = RobotDriver(self.spec, self.rid, navigator, stale_after_s=stale_after_s)
        self.drops = DropCounter()
        # Guards the driver, the rounds and the neighbour records: samples arrive on the link
        # thread, states and poses on Zenoh's.
        self._lock = threading.Lock()
        self._rounds: DistributedConsensus | None = None
        self._neighbour: dict[int, tuple[ConsensusState, int]] = {}
        self._goal_fixed = False
        # A goal the fleet already agreed on (failover, restart) is kept: no new rounds.
        goal = ctx.goal if self.spec.style == "goal" else None
        self._adopted = goal is not None
        self._built_ns = time.monotonic_ns()
        if goal is not None:
            self._goal_fixed = True
            self.driver.set_goal(float(goal[0]), float(goal[1]))
            log.info("robot %d: driving to the fleet's agreed goal (%.3f, %.3f)", self.rid, *goal)
        self._note = ""
        self._phase = RobotPhase.CONSENSUS
        self._waiting: tuple[int, ...] = ()
        self._age_ms = 0.0
        # What on_sample left to publish once the agent has judged its command (after_sample).
        self._after: list[Callable[[], None]] = []
        # Online style: per command and neighbour, age (ns) of its newest state (see module doc).
        self._ages_ns: deque[int] = deque(maxlen=_AGE_WINDOW)
        self._arrival_ages_ns: deque[int] = deque(maxlen=_AGE_WINDOW)
        s, fleet, delay = ctx.session, ctx.fleet, ctx.link_delay_ns
        self._state_pub = TypedPublisher(s, keys.consensus(fleet, self.rid), delay_ns=delay)
        self._goal_pub = TypedPublisher(
            s, keys.goal(fleet, self.rid), express=False, delay_ns=delay
        )
        # Only the graph neighbours' states: in-neighbours (whose states it uses) and listeners
        # (whose round progress it waits for). Subscribing to every agent's would make each
        # agent decode N - 1 states per sample, so its cost would grow with the fleet.
        adj = self.spec.adjacency
        linked = np.flatnonzero((adj[self.index] > 0) | (adj[:, self.index] > 0))
        peers = sorted({self.spec.ids[j] for j in linked} - {self.rid})
        self._subs = [
            subscribe_typed(s, keys.consensus(fleet, j), ConsensusState, self._on_state, self.drops)
            for j in peers
        ]
        # Every robot's pose, though: whichever robot comes near must be avoided (far ones
        # decoded at 2 Hz: FarRobots).
        self.far = FarRobots()
        self._own_xy: tuple[float, float] | None = None
        self._subs.append(
            s.declare_subscriber(keys.all_robots(fleet, "pose"), self._on_pose_sample)
        )
        # Its own agent's status: the limits its robot accepts (CONFIG) bound every command.
        self._subs.append(
            subscribe_typed(
                s, keys.status(fleet, self.rid), RobotStatus, self._on_status, self.drops
            )
        )
        # ... and whether it holds its goal: a robot at its goal makes way for one stuck by it.
        self._subs.append(
            subscribe_typed(
                s,
                keys.all_robots(fleet, "goal"),
                Goal,
                self._on_goal,
                self.drops,
                skip_repeats=True,
            )
        )

    # ------------------------------------------------------------------ LocalController
    def on_sample(self, pose: Pose, sonar: SonarScan) -> tuple[float, float] | None:
        """The command answering this sample; (0, 0) while consensus or a neighbour is awaited."""
        now = time.monotonic_ns()
        self._own_xy = (pose.x_m, pose.y_m)
        if self.spec.style == "online":
            return self._online(pose, sonar, now)
        if self._adopted:
            return self._adopted_goal(pose, sonar, now)
        with self._lock:
            if self._rounds is None:
                self._rounds = DistributedConsensus.create(
                    self.spec.adjacency,
                    self.index,
                    np.array([pose.x_m, pose.y_m]),
                    self.spec.offsets_m[self.index],
                    _SPREAD_BOUND_M,
                )
                self._replay(self._rounds)
            rounds = self._rounds
            done = rounds.done
            if done and not self._goal_fixed:
                self._goal_fixed = True
                self.driver.set_goal(float(rounds.goal[0]), float(rounds.goal[1]))
                log.info(
                    "robot %d: consensus done after %d rounds: goal (%.3f, %.3f)",
                    self.rid,
                    rounds.iteration,
                    rounds.goal[0],
                    rounds.goal[1],
                )
            missing = tuple(self.spec.ids[j] for j in rounds.missing())
            # Until the rounds are done the driver has no goal: it holds the robot still.
            result, update = self._drive(pose, sonar, now)
        self._after.append(self._publish_round)
        if not done:
            self._waiting = missing
            self._phase = RobotPhase.WAITING_NEIGHBOURS if missing else RobotPhase.CONSENSUS
        elif not result.held:
            self._waiting = ()
            self._phase = self._driving_phase()
        self._defer_goal(update)
        return result.v_m_s, result.omega_rad_s

    def _adopted_goal(self, pose: Pose, sonar: SonarScan, now: int) -> tuple[float, float]:
        """Goal style with the fleet's agreed goal: navigation only, once every other robot's
        pose has been seen (a controller built at a failover starts blind to them; poses come
        at 10 Hz) or ``_SIGHTING_WAIT_NS`` passed (a robot whose agent is down sends none)."""
        with self._lock:
            unseen = tuple(
                j for j in self.spec.ids if j != self.rid and self.driver.book.position(j) is None
            )
            if unseen and now - self._built_ns < _SIGHTING_WAIT_NS:
                self._waiting, self._phase = unseen, RobotPhase.WAITING_NEIGHBOURS
                return 0.0, 0.0
            result, update = self._drive(pose, sonar, now)
        if not result.held:
            self._waiting = ()
            self._phase = self._driving_phase()
        self._defer_goal(update)
        return result.v_m_s, result.omega_rad_s

    def after_sample(self) -> None:
        """Publish what the last :meth:`on_sample` computed: its consensus state and its goal
        (signed, with ``[security]``), once the agent has judged its command."""
        pending, self._after = self._after, []
        for publish in pending:
            publish()

    def _defer_goal(self, update: GoalUpdate | None) -> None:
        if update is not None:
            self._after.append(lambda: self._publish_goal(update))

    def _driving_phase(self) -> RobotPhase:
        """Reached, unreachable (the navigator found no route) or driving."""
        if self.driver.reached:
            return RobotPhase.REACHED
        return RobotPhase.UNREACHABLE if self.driver.unreachable else RobotPhase.DRIVING

    def report(self) -> ControllerReport:
        """Phase, neighbour age and awaited neighbours, for the agent's status."""
        note = f"{self.spec.style} consensus" + (f"; {self._note}" if self._note else "")
        rounds = self._rounds
        if self._adopted:
            note += ", goal held by the fleet"
        elif rounds is not None and self.spec.style == "goal":
            note += f", round {rounds.iteration}/{rounds.rounds}"
        return ControllerReport(
            phase=self._phase, neighbour_age_ms=self._age_ms, waiting_for=self._waiting, note=note
        )

    def latency_extra(self) -> dict[str, Any]:
        """Neighbour-age windows (ms) for the agent's latency summary (see the module docstring)."""
        with self._lock:
            ages = list(self._ages_ns)
            arrival = list(self._arrival_ages_ns)
        return {
            "consensus": self.spec.style,
            "far_poses_skipped": self.far.skipped,
            "neighbour_age_samples_ms": [round(v / 1e6, 4) for v in ages],
            "neighbour_arrival_age_samples_ms": [round(v / 1e6, 4) for v in arrival],
        }

    def close(self) -> None:
        """Undeclare the subscribers and publishers."""
        for sub in self._subs:
            sub.undeclare()
        self._state_pub.undeclare()
        self._goal_pub.undeclare()

    # ------------------------------------------------------------------ both styles
    def _drive(
        self, pose: Pose, sonar: SonarScan, now: int
    ) -> tuple[DriveResult, GoalUpdate | None]:
        """The driver's step on this sample and the goal then due; called with the lock held."""
        n_discs = len(sonar.ranges_m)
        if n_discs > self.driver.model.n_sonars and self.driver.adopt_discs(n_discs):
            log.info(
                "robot %d: the controller drives on the %d sonar discs it reports",
                self.rid,
                n_discs,
            )
        result = self.driver.step(
            PoseSample.from_pose(pose, now), SonarSample.from_scan(sonar), now
        )
        self._note = result.reason
        return result, self.driver.goal_due(now)

    def _on_pose_sample(self, sample: zenoh.Sample) -> None:
        """A robot's pose from the wire: decoded unless its robot is far (:class:`FarRobots`)."""
        key = str(sample.key_expr)
        rid = self.far.robot_id(key)
        if self.far.skip(rid, time.monotonic_ns()):
            return
        try:
            pose = decode(sample.payload.to_bytes(), Pose)
        except SchemaError as exc:
            self.drops.drop(key, str(exc))
            return
        self._on_pose(pose, key, rid)

    def _on_pose(self, pose: Pose, key: str, key_rid: int | None) -> None:
        if pose.robot_id not in self.spec.ids:
            return
        if key_rid != pose.robot_id:
            self.drops.drop(key, f"pose of robot {pose.robot_id} on {key}")
            return
        arrived = time.monotonic_ns()
        with self._lock:
            self.driver.observe_pose(PoseSample.from_pose(pose, arrived))
        self.far.decoded(pose.robot_id, (pose.x_m, pose.y_m), self._own_xy, arrived)

    def _on_status(self, status: RobotStatus, _key: str) -> None:
        if status.robot_id != self.rid or status.max_v_m_s <= 0.0 or status.max_omega_rad_s <= 0.0:
            return
        with self._lock:
            self.driver.set_limits(RobotLimits(status.max_v_m_s, status.max_omega_rad_s))

    def _on_goal(self, goal: Goal, key: str) -> None:
        if goal.robot_id == self.rid or goal.robot_id not in self.spec.ids:
            return
        if keys.robot_id_from_key(key) != goal.robot_id:
            self.drops.drop(key, f"goal of robot {goal.robot_id} on {key}")
            return
        why = self.ctx.seal.check(goal)
        if why is not None:
            self.drops.drop(key, why)
            return
        with self._lock:
            self.driver.observe_reached(goal.robot_id, goal.reached)

    def _on_state(self, msg: ConsensusState, key: str) -> None:
        if msg.robot_id == self.rid or msg.robot_id not in self.spec.ids:
            return
        if keys.robot_id_from_key(key) != msg.robot_id:
            self.drops.drop(key, f"consensus state of robot {msg.robot_id} on {key}")
            return
        stepped = False
        arrived = time.monotonic_ns()
        with self._lock:
            self._neighbour[msg.robot_id] = (msg, arrived)
            if msg.style == "online":
                self.driver.observe_state(msg.robot_id, (msg.x_m, msg.y_m), arrived)
            elif self._rounds is not None:
                self._accept(self._rounds, msg)
                stepped = self._advance(self._rounds)
        if stepped:
            self._publish_round()

    def _publish_goal(self, update: GoalUpdate | None) -> None:
        if update is None:
            return
        goal = Goal(
            robot_id=self.rid,
            x_m=update.x_m,
            y_m=update.y_m,
            tolerance_m=update.tolerance_m,
            reached=update.reached,
            source="agent",
        )
        self._goal_pub.put(self.ctx.seal.sign(goal))

    # ------------------------------------------------------------------ goal style
    def _accept(self, rounds: DistributedConsensus, msg: ConsensusState) -> None:
        prev = (
            None
            if msg.prev_x_m is None or msg.prev_y_m is None
            else np.array([msg.prev_x_m, msg.prev_y_m])
        )
        rounds.accept(
            self.spec.index(msg.robot_id), msg.iteration, np.array([msg.x_m, msg.y_m]), prev
        )

    def _replay(self, rounds: DistributedConsensus) -> None:
        """States that arrived before this agent had its first sample."""
        for msg, _t in self._neighbour.values():
            if msg.style == "goal":
                self._accept(rounds, msg)
        self._advance(rounds)

    def _advance(self, rounds: DistributedConsensus) -> bool:
        stepped = False
        for _ in range(rounds.rounds + 1):
            if not rounds.try_step():
                break
            stepped = True
        if stepped:
            now = time.monotonic_ns()
            ages = [
                now - t for j, (_m, t) in self._neighbour.items() if j in self.driver.neighbours
            ]
            self._age_ms = max(ages, default=0) / 1e6
        return stepped

    def _publish_round(self) -> None:
        with self._lock:
            r = self._rounds
            if r is None:
                return
            prev = r.previous_xi
            msg = ConsensusState(
                robot_id=self.rid,
                iteration=r.iteration,
                stamp_ns=time.monotonic_ns(),
                x_m=float(r.xi[0]),
                y_m=float(r.xi[1]),
                prev_x_m=None if prev is None else float(prev[0]),
                prev_y_m=None if prev is None else float(prev[1]),
                converged=r.done,
                style="goal",
            )
        self._state_pub.put(msg)

    # ------------------------------------------------------------------ online style
    def _online(self, pose: Pose, sonar: SonarScan, now: int) -> tuple[float, float]:
        with self._lock:
            result, update = self._drive(pose, sonar, now)
            xi = self.driver.info_state()
            used = result.neighbour_ages_s
            for j, age_s in used.items():
                self._ages_ns.append(now - self._neighbour[j][0].stamp_ns)
                self._arrival_ages_ns.append(round(age_s * 1e9))
        # Published after the step (after_sample): neighbours get the state it has just
        # advanced to.
        state = ConsensusState(
            robot_id=self.rid,
            iteration=pose.seq,
            stamp_ns=now,
            x_m=float(xi[0]),
            y_m=float(xi[1]),
            style="online",
        )
        self._after.append(lambda: self._state_pub.put(state))
        if result.waiting_for:
            self._waiting, self._phase = result.waiting_for, RobotPhase.WAITING_NEIGHBOURS
        elif not result.held:
            self._waiting = ()
            self._age_ms = max(used.values(), default=0.0) * 1e3
            self._phase = self._driving_phase()
        self._defer_goal(update)
        return result.v_m_s, result.omega_rad_s


def make_controller(ctx: ControllerContext, navigator: str = "full") -> DecentralizedController:
    """The factory named on the agent's command line (``--controller``); ``navigator`` is
    a pipeline name of ``NAVIGATORS`` (``fleet agent --navigator``)."""
    return DecentralizedController(ctx, style=ctx.config.consensus, navigator=navigator)
