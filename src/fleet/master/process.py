"""The master process: goals from consensus, then per-robot controllers in one of two modes.

- ``centralized``: the master subscribes to every robot's pose and sonar; the moment both of a
  sample (same ``seq``) are in, that robot's controller runs and its command goes out. Robots
  never wait for each other.
- ``sequential``: the paper's scheme: visit robot 1, 2, ..., N in turn, query its ``state``,
  compute, publish, move on.

Both modes drive every robot through one :class:`~fleet.control.driver.DriverGroup`: every pose
the master sees (``robot/*/pose``, and the sequential state replies) goes to it, stamped with
its arrival here, for robot-robot avoidance; goals (goal style) are the closed form of eq. (2)
from the robots' first poses, published on ``robot/<id>/goal`` with the reached flag at the
driver's pace. Times are monotonic ns.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import zenoh

from fleet.bus import (
    DropCounter,
    TypedPublisher,
    open_session,
    query_typed,
    subscribe_estop,
    subscribe_typed,
)
from fleet.control.driver import DriverGroup, GoalUpdate
from fleet.control.estop_latch import EStopLatch, counted_lines
from fleet.control.log_throttle import LogThrottle
from fleet.control.models import RobotLimits, RobotModel
from fleet.control.neighbours import RobotSighting
from fleet.control.spec import fleet_spec
from fleet.control.values import PoseSample, SonarSample
from fleet.master.errors import MasterError
from fleet.master.pairing import SamplePairs
from fleet.schemas import keys
from fleet.schemas.config import Scenario, ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    EStop,
    Goal,
    MasterStandDown,
    Pose,
    RobotStatus,
    SonarScan,
    State,
    VelocityCommand,
    decode,
    encode,
)
from fleet.security.provenance import OPEN, GoalSeal, trusted_answers
from fleet.signals import stop_on_signals

__all__ = ["Master", "MasterOptions", "run_master"]

log = logging.getLogger(__name__)

_WAIT_SLICE_S = 0.05
# How long the stand-down notice leads the token's end (s): over one router, well ahead.
_STAND_DOWN_LEAD_S = 0.2


@dataclass(frozen=True)
class MasterOptions:
    """Everything the master needs.

    Attributes:
        fleet: fleet name (key prefix).
        scenario: the scenario (robots, graph, offsets, tolerance).
        mode: "centralized" or "sequential".
        style: consensus style override ("goal" or "online"), None for the scenario's.
        navigator: a pipeline name of ``fleet.control.navigator.NAVIGATORS``.
        zenoh: Zenoh settings.
        query_timeout_s: sequential mode: how long to wait for one robot's state (s).
        rate_hz: sequential mode: rounds per second at most (a round that takes longer than
            1 / rate_hz starts the next at once, so the cycle grows with N and link delay).
        lease_ms: the Zenoh lease the master announces (ms): a frozen master's liveliness
            token vanishes that long after its last keep-alive, and the agents fail over
            (``FleetConfig.failover``); None for Zenoh's default.
        new_goals: goal style: compute goals from the robots' poses even when the agents hold
            agreed goals (by default a starting master adopts those).
        seal: signs the goals the master sets and checks those the agents answer with
            (:mod:`fleet.security.provenance`; open without ``[security]``).
    """

    fleet: str
    scenario: Scenario
    mode: str
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    style: str | None = None
    navigator: str = "full"
    query_timeout_s: float = 0.5
    rate_hz: float = 10.0
    lease_ms: int | None = None
    new_goals: bool = False
    seal: GoalSeal = OPEN


class Master:
    """Runs the fleet's controllers from one process; see the module docstring."""

    def __init__(
        self, options: MasterOptions, session: zenoh.Session, stop: threading.Event | None = None
    ) -> None:
        if options.mode not in ("centralized", "sequential"):
            raise MasterError(
                f"master mode must be centralized or sequential, not {options.mode!r}"
            )
        self.options = options
        self.session = session
        self.spec = fleet_spec(options.scenario, style=options.style)
        self.group = DriverGroup(self.spec, navigator=options.navigator)
        self.drops = DropCounter()
        self._extra_discs_logged: set[int] = set()
        # Robot id -> the disc count its controller took from the robot's scans.
        self.discs_adopted: dict[int, int] = {}
        self._lock = threading.Lock()
        # Serialises every use of the drivers: Zenoh may deliver samples of different robots on
        # different threads, and one robot's step reads the others' poses and states. Taken
        # before ``_lock`` when both are held.
        self._drive_lock = threading.Lock()
        self._pose: dict[int, Pose] = {}
        # Centralized: each sample's pose and sonar, paired whichever comes first.
        self._pairs: SamplePairs[Pose, SonarScan] = SamplePairs()
        self._answered: dict[int, int] = {}
        self._last_cmd: dict[int, tuple[int, float, float]] = {}
        # Robot id -> the sample its driver last stepped on (under ``_drive_lock``).
        self._stepped: dict[int, int] = {}
        self._alive: set[int] = set()
        self._lost: set[int] = set()
        self._goals_ready = threading.Event()
        # Set by :meth:`stop`, or the process's StopEvent (``stop_on_signals``) given as ``stop``.
        self._stop = stop if stop is not None else threading.Event()
        # Set once the run winds down: from then on only its final stops go out, so that no
        # command computed on a Zenoh callback thread can follow them (nor meet the undeclare).
        self._closing = False
        self._tx_lock = threading.Lock()
        self._cmd_pubs: dict[int, TypedPublisher] = {}
        self._goal_pubs: dict[int, TypedPublisher] = {}
        self.commands_sent = 0
        self.cycle_ns: list[int] = []
        self.latch = EStopLatch()  # the fleet's e-stop as this master holds it
        self._estop_lines = LogThrottle()  # e-stops counted, not acted on: a line a second

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop.set()

    @property
    def reached(self) -> dict[int, bool]:
        """Robot id -> reached flag."""
        with self._drive_lock:
            return {rid: d.reached for rid, d in self.group.drivers.items()}

    def run(self) -> int:
        """Serve until :meth:`stop`; returns the exit code (0)."""
        o, s = self.options, self.session
        self._refuse_a_second_master()
        commanding = False
        entities: list = [
            *subscribe_estop(s, o.fleet, self._on_estop, self.drops.drop),
        ]
        self._fetch_estop_latch()
        entities.append(s.declare_queryable(keys.estop_latch(o.fleet), self._on_latch_query))
        entities.append(
            s.liveliness().declare_subscriber(
                keys.alive_robots(o.fleet), self._on_alive, history=True
            )
        )
        for rid in self.spec.ids:
            self._cmd_pubs[rid] = TypedPublisher(s, keys.cmd_vel(o.fleet, rid))
            self._goal_pubs[rid] = TypedPublisher(s, keys.goal(o.fleet, rid), express=False)
        # Both modes listen to poses: the first ones fix the consensus goals.
        entities.append(
            subscribe_typed(
                s, keys.all_robots(o.fleet, "pose"), Pose, self._on_pose, self.drops, direct=True
            )
        )
        if o.mode == "centralized":
            entities.append(
                subscribe_typed(
                    s,
                    keys.all_robots(o.fleet, "sonar"),
                    SonarScan,
                    self._on_sonar,
                    self.drops,
                    direct=True,
                )
            )
        # The agents publish the limits their robots accept (CONFIG): commands stay within them.
        entities.append(
            subscribe_typed(
                s, keys.all_robots(o.fleet, "status"), RobotStatus, self._on_status, self.drops
            )
        )
        log.info(
            "master: %s mode, %s style, robots %s", o.mode, self.spec.style, list(self.spec.ids)
        )
        try:
            self._wait_for_robots()
            if self._stop.is_set():
                return 0
            self._fix_goals()
            # The token says "this master commands": declared once it can, so that agents
            # driving themselves after a failover hand back to a master that is ready.
            self._refuse_a_second_master()
            entities.append(s.liveliness().declare_token(keys.alive_master(o.fleet)))
            commanding = True
            log.info("master: commanding (token %s declared)", keys.alive_master(o.fleet))
            period_ns = int(1e9 / o.rate_hz)
            while not self._stop.is_set():
                with self._drive_lock:
                    due = self.group.goals_due(time.monotonic_ns())
                for rid, update in due.items():
                    self._publish_goal(rid, update)
                if o.mode == "sequential":
                    t0 = time.monotonic_ns()
                    self._sequential_round()
                    self._stop.wait(max(0.0, (t0 + period_ns - time.monotonic_ns()) / 1e9))
                else:
                    self._stop.wait(_WAIT_SLICE_S)
        finally:
            with self._tx_lock:
                self._closing = True
            # A last stop answering each robot's newest sample, so that the agents accept it.
            with self._lock:
                latest = dict(self._pose)
            for rid in self.spec.ids:
                self._send(rid, 0.0, 0.0, latest.get(rid), final=True)
            if commanding and self._stop.is_set():
                self._stand_down()
            for e in entities:
                e.undeclare()
            for pub in (*self._cmd_pubs.values(), *self._goal_pubs.values()):
                pub.undeclare()
            self._log_summary()
        return 0

    def _stand_down(self) -> None:
        """Tell the agents this master stops on purpose, before its token goes: they hold still
        instead of failing over. A crash sends no notice, so they fail over then."""
        notice = MasterStandDown(stamp_ns=time.time_ns(), reason="master stopped")
        pub = TypedPublisher(self.session, keys.master_stand_down(self.options.fleet))
        try:
            pub.put(notice, must_arrive=True)
            # The token's end travels apart from data: give the notice a head start.
            threading.Event().wait(_STAND_DOWN_LEAD_S)
        finally:
            pub.undeclare()
        log.info("master: stood down (agents hold still until a master is back)")

    def _log_summary(self) -> None:
        rounds = sorted(self.cycle_ns)
        median_ms = rounds[len(rounds) // 2] / 1e6 if rounds else 0.0
        log.info(
            "master: %d commands sent, %d invalid payloads dropped, robots lost %s, "
            "sequential round median %.1f ms",
            self.commands_sent,
            self.drops.count,
            sorted(self._lost),
            median_ms,
        )

    def _refuse_a_second_master(self) -> None:
        """Two masters would both command every robot: a master whose token is seen wins.

        Raises:
            MasterError: another master's liveliness token is alive in this fleet.
        """
        token = keys.alive_master(self.options.fleet)
        replies = self.session.liveliness().get(token, timeout=self.options.query_timeout_s)
        if any(r.ok is not None for r in replies):
            raise MasterError(
                f"another master already commands fleet {self.options.fleet!r} "
                f"(its token {token} is alive): stop it first"
            )

    # ------------------------------------------------------------------ e-stop latch
    def _on_estop(self, msg: EStop) -> None:
        """Log the first engage and a release; count the rest, a line a second at most."""
        heard = self.latch.hear(msg, time.time_ns())
        for line in counted_lines(heard, self._estop_lines):
            log.warning("master: %s", line)
        if heard.changed:
            log.warning("master: fleet e-stop %s", heard.word)

    def _fetch_estop_latch(self) -> None:
        latches = query_typed(
            self.session,
            keys.estop_latch(self.options.fleet),
            EStop,
            self.options.query_timeout_s,
            self.drops.drop,
        )
        engaged, _changed = self.latch.adopt(latch for latch, _key in latches)
        if engaged is not None:
            log.warning("master: the fleet's e-stop is ENGAGED (%s)", engaged.reason)

    def _on_latch_query(self, query: zenoh.Query) -> None:
        latch = self.latch.message(time.time_ns())
        query.reply(keys.estop_latch(self.options.fleet), encode(latch))

    # ------------------------------------------------------------------ start-up
    def _wait_for_robots(self) -> None:
        deadline_log = time.monotonic() + 5.0
        while not self._stop.is_set():
            with self._lock:
                missing = [r for r in self.spec.ids if r not in self._alive or r not in self._pose]
            if not missing:
                return
            if time.monotonic() > deadline_log:
                log.info("master: waiting for robots %s (liveliness and first pose)", missing)
                deadline_log = time.monotonic() + 5.0
            self._stop.wait(_WAIT_SLICE_S)

    def _fix_goals(self) -> None:
        """Goal style: adopt the goals the agents hold (the fleet's agreed goals, after a master
        restart) unless ``new_goals``; else the closed form from the first poses."""
        if self.spec.style == "goal":
            held = None if self.options.new_goals else self._held_goals()
            with self._drive_lock:
                if held is not None:
                    for rid, (gx, gy) in held.items():
                        self.group.drivers[rid].set_goal(gx, gy)
                    goals = held
                else:
                    goals = self.group.fix_goals()
            how = "adopted from the agents" if held is not None else "computed"
            for rid, (gx, gy) in goals.items():
                log.info("master: robot %d goal (%.3f, %.3f), %s", rid, gx, gy, how)
        self._goals_ready.set()

    def _held_goals(self) -> dict[int, tuple[float, float]] | None:
        """Every robot's goal as the agents hold it, or None when they give none, or none a
        majority agrees on.

        Each agent answers for its own robot (:func:`~fleet.security.provenance.one_per_robot`:
        one answer per robot, checked against its setter's signature); a robot whose agent
        gave none, or whose goal the others outvote, gets the goal their agreed centre gives
        (eq. 2, :meth:`~fleet.control.spec.FleetSpec.goals_from_held`)."""
        selector = keys.all_robots(self.options.fleet, "goal")
        answers = query_typed(
            self.session, selector, Goal, self.options.query_timeout_s, self.drops.drop
        )
        trusted = trusted_answers(answers, self.options.seal, self.drops.drop, "master")
        held = {rid: (g.x_m, g.y_m) for rid, g in trusted.items() if rid in self.spec.ids}
        if not held:
            return None
        found = self.spec.goals_from_held(held)
        if found is None:
            log.warning(
                "master: the agents' goals for %s agree on no centre: computing new goals",
                sorted(held),
            )
            return None
        goals, votes = found
        others = [rid for rid in self.spec.ids if goals[rid] != held.get(rid)]
        if others:
            log.warning(
                "master: robots %s get the goal the centre %d of %d agents' goals give "
                "(no agent answered for them, or theirs was outvoted)",
                others,
                votes,
                len(held),
            )
        return goals

    def _publish_goal(self, rid: int, update: GoalUpdate) -> None:
        if update.reached and update.reached_changed:
            log.info("master: robot %d reached its goal; told to stop", rid)
        goal = Goal(
            robot_id=rid,
            x_m=update.x_m,
            y_m=update.y_m,
            tolerance_m=update.tolerance_m,
            reached=update.reached,
            source="master",
            unreachable=update.unreachable,
        )
        with self._tx_lock:
            if self._closing:
                return
            try:
                self._goal_pubs[rid].put(self.options.seal.sign(goal))
            except zenoh.ZError as exc:
                log.warning("master: goal of robot %d not sent: %s", rid, exc)

    # ------------------------------------------------------------------ callbacks
    def _on_alive(self, sample: zenoh.Sample) -> None:
        rid = keys.robot_id_from_key(str(sample.key_expr))
        if rid is None or rid not in self.group.drivers:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(rid)
                self._lost.discard(rid)
                # A restarted agent counts its samples from 1 again.
                self._answered.pop(rid, None)
                self._pairs.forget(rid)
                log.info("master: robot %d is alive", rid)
            else:
                self._alive.discard(rid)
                self._lost.add(rid)
                log.warning("master: robot %d lost its liveliness; the others go on", rid)

    def _from_key(self, robot_id: int, key: str) -> bool:
        """The payload's robot id matches its key; a mismatch is dropped and counted."""
        if keys.robot_id_from_key(key) == robot_id and robot_id in self.group.drivers:
            return True
        self.drops.drop(key, f"payload for robot {robot_id} on {key}")
        return False

    def _on_pose(self, pose: Pose, key: str) -> None:
        if self._from_key(pose.robot_id, key):
            self._observe(pose)
            if self.options.mode == "centralized":
                with self._lock:
                    pair = self._pairs.pose(pose.robot_id, pose.seq, pose)
                self._maybe_control(pair)

    def _on_status(self, status: RobotStatus, key: str) -> None:
        if not self._from_key(status.robot_id, key):
            return
        if status.max_v_m_s > 0.0 and status.max_omega_rad_s > 0.0:
            limits = RobotLimits(status.max_v_m_s, status.max_omega_rad_s)
            with self._drive_lock:
                self.group.drivers[status.robot_id].set_limits(limits)

    def _on_sonar(self, sonar: SonarScan, key: str) -> None:
        if self._from_key(sonar.robot_id, key):
            with self._lock:
                pair = self._pairs.sonar(sonar.robot_id, sonar.seq, sonar)
            self._maybe_control(pair)

    def _observe(self, pose: Pose) -> None:
        """A robot's newest pose: for the replies (``_pose``) and for every driver."""
        arrived_ns = time.monotonic_ns()
        with self._drive_lock:
            self.group.observe_pose(PoseSample.from_pose(pose, arrived_ns))
            with self._lock:
                self._pose[pose.robot_id] = pose

    def _maybe_control(self, pair: tuple[Pose, SonarScan] | None) -> None:
        """Centralized: run the robot's controller on a sample both of whose halves are in,
        unless a newer sample of it was answered already."""
        if pair is None or not self._goals_ready.is_set():
            return
        pose, sonar = pair
        rid = pose.robot_id
        with self._lock:
            if self._answered.get(rid, -1) >= pose.seq:
                return
            self._answered[rid] = pose.seq
        self._control(rid, pose, sonar)

    # ------------------------------------------------------------------ control
    def _sequential_round(self) -> None:
        """Sequential: visit every robot in turn (query state, compute, publish)."""
        t0 = time.monotonic_ns()
        for rid in self.spec.ids:
            if self._stop.is_set():
                return
            with self._lock:
                lost = rid in self._lost
            if lost:
                continue  # a robot without liveliness would cost every round a query timeout
            state = self._query_state(rid)
            if state is None or state.sonar is None:
                continue
            self._observe(state.pose)
            with self._lock:
                last = self._last_cmd.get(rid)
            if last is not None and last[0] == state.pose.seq:
                # No new sample since the last visit: repeat that command rather than step the
                # controller twice on one scan (its timers and memory count scans).
                self._send(rid, last[1], last[2], state.pose)
                continue
            self._control(rid, state.pose, state.sonar)
        self.cycle_ns.append(time.monotonic_ns() - t0)
        if len(self.cycle_ns) > 10_000:
            del self.cycle_ns[:5_000]

    def _query_state(self, rid: int) -> State | None:
        selector = keys.state(self.options.fleet, rid)
        for reply in self.session.get(selector, timeout=self.options.query_timeout_s):
            if reply.ok is None:
                continue
            try:
                return decode(reply.ok.payload.to_bytes(), State)
            except SchemaError as exc:
                self.drops.drop(selector, str(exc))
        return None

    def _control(self, rid: int, pose: Pose, sonar: SonarScan) -> None:
        """The one control path of both modes: robot ``rid``'s driver on this sample."""
        n_ranges = len(sonar.ranges_m)
        model = self._sonar_model(rid, n_ranges)
        if n_ranges < model.n_sonars:
            self.drops.drop(
                keys.sonar(self.options.fleet, rid),
                f"{n_ranges} ranges for a {model.name} with {model.n_sonars} discs",
            )
            return
        with self._drive_lock:
            now = time.monotonic_ns()
            self.group.share_states(now, to=(rid,))
            result = self.group.step(
                PoseSample.from_pose(pose, now), SonarSample.from_scan(sonar), now
            )
            update = self.group.drivers[rid].goal_due(now)
            sightings = self._sightings(result.others, now)
            previous = self._stepped.get(rid, -1)
            self._stepped[rid] = pose.seq
        self._send(rid, result.v_m_s, result.omega_rad_s, pose, sightings, previous)
        if update is not None:
            self._publish_goal(rid, update)

    def _sightings(
        self, others: tuple[RobotSighting, ...], now_ns: int
    ) -> tuple[tuple[int, int, int, bool], ...]:
        """The command's ``sightings``: (robot id, pose seq, age ns, reached) of each robot the
        step avoided, read under the drive lock (the pose book it used)."""
        out = []
        for o in others:
            held = self.group.book.held(o.robot_id)
            if held is not None:
                out.append((o.robot_id, held.seq, max(0, now_ns - held.arrived_ns), o.reached))
        return tuple(out)

    def _sonar_model(self, rid: int, n_ranges: int) -> RobotModel:
        """Robot ``rid``'s model, on as many discs as the robot reports when its model has
        them (a P3-AT's rear ring that the scenario does not declare), logged once."""
        with self._drive_lock:
            driver = self.group.drivers[rid]
            declared = driver.model
            adopted = n_ranges > declared.n_sonars and driver.adopt_discs(n_ranges)
            model = driver.model
        if adopted:
            self.discs_adopted[rid] = model.n_sonars
            log.info(
                "master: robot %d reports %d sonar discs: its controller drives on all %d "
                "(the scenario declares %d)",
                rid,
                n_ranges,
                model.n_sonars,
                declared.n_sonars,
            )
        elif n_ranges > model.n_sonars and rid not in self._extra_discs_logged:
            self._extra_discs_logged.add(rid)
            log.warning(
                "robot %d reports %d sonar discs, its model %s has %d: using discs 0-%d",
                rid,
                n_ranges,
                model.name,
                model.n_sonars,
                model.n_sonars - 1,
            )
        return model

    def _send(
        self,
        rid: int,
        v: float,
        w: float,
        pose: Pose | None,
        sightings: tuple[tuple[int, int, int, bool], ...] | None = None,
        previous_seq: int = -1,
        final: bool = False,
    ) -> None:
        """Command robot ``rid``, answering ``pose``; once closing, only a ``final`` stop goes.
        ``sightings``, ``previous_seq``: what the step held (``VelocityCommand``'s), None and
        -1 for a command no step computed."""
        pub = self._cmd_pubs.get(rid)
        if pub is None or pose is None:
            return
        if self.latch.engaged:
            # The fleet is e-stopped: a robot that missed the e-stop must not be driven either.
            v = w = 0.0
        command = VelocityCommand(
            robot_id=rid,
            v_m_s=v,
            omega_rad_s=w,
            answers_seq=pose.seq,
            answers_stamp_ns=pose.stamp_ns,
            source="master",
            sightings=sightings,
            previous_seq=previous_seq,
        )
        with self._tx_lock:
            if self._closing and not final:
                return
            with self._lock:
                self._last_cmd[rid] = (pose.seq, v, w)
            try:
                # The final stop is the robot's last word from this master: never dropped.
                pub.put(command, must_arrive=final)
            except zenoh.ZError as exc:
                log.warning("master: command to robot %d not sent: %s", rid, exc)
                return
            self.commands_sent += 1


def run_master(options: MasterOptions) -> int:
    """Open a session, run the master until SIGINT/SIGTERM, and return the exit code: 130 after
    SIGINT, 143 after SIGTERM, also while the router is still out of reach.

    Raises:
        MasterError: a bad mode, or another master commands the fleet.
        BusError: the Zenoh session could not be opened.
        Stopped: a signal came before the session was open.
    """
    if options.mode not in ("centralized", "sequential"):
        # Before the session: a wrong mode must not wait for a router first.
        raise MasterError(f"master mode must be centralized or sequential, not {options.mode!r}")
    settings = options.zenoh
    if options.lease_ms is not None:
        settings = settings.model_copy(update={"lease_ms": options.lease_ms})
    with stop_on_signals() as stop, open_session(settings, stop=stop) as session:
        return stop.exit_code(Master(options, session, stop=stop).run())
