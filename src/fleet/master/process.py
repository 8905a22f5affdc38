"""The master process: goals from consensus, then per-robot controllers in one of two modes.

- ``centralized``: the master subscribes to every robot's pose and sonar; the moment both of a
  sample (same ``seq``) are in, that robot's controller runs and its command goes out. Robots
  never wait for each other.
- ``sequential``: the paper's scheme: visit robot 1, 2, ..., N in turn, query its ``state``,
  compute, publish, move on.

Goals (goal style) are the closed form of eq. (2) from the robots' first poses, published on
``robot/<id>/goal`` at 2 Hz with the reached flag. Times are monotonic ns.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from dataclasses import dataclass, field

import zenoh

from fleet.bus import DropCounter, TypedPublisher, open_session, subscribe_typed
from fleet.control.fleet import SIP_PERIOD_S, RobotController, fleet_spec, sonar_fresh
from fleet.master.errors import MasterError
from fleet.schemas import keys
from fleet.schemas.config import Scenario, ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import Goal, Pose, SonarScan, State, VelocityCommand, decode

__all__ = ["Master", "MasterOptions", "run_master"]

log = logging.getLogger(__name__)

_GOAL_PERIOD_NS = 500_000_000
_WAIT_SLICE_S = 0.05


@dataclass(frozen=True)
class MasterOptions:
    """Everything the master needs.

    Attributes:
        fleet: fleet name (key prefix).
        scenario: the scenario (robots, graph, offsets, tolerance).
        mode: "centralized" or "sequential".
        style: consensus style override ("goal" or "online"), None for the scenario's.
        zenoh: Zenoh settings.
        query_timeout_s: sequential mode: how long to wait for one robot's state (s).
        rate_hz: sequential mode: rounds per second at most (a round that takes longer than
            1 / rate_hz starts the next at once, so the cycle grows with N and link delay).
    """

    fleet: str
    scenario: Scenario
    mode: str
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    style: str | None = None
    query_timeout_s: float = 0.5
    rate_hz: float = 10.0


class Master:
    """Runs the fleet's controllers from one process; see the module docstring."""

    def __init__(self, options: MasterOptions, session: zenoh.Session) -> None:
        if options.mode not in ("centralized", "sequential"):
            raise MasterError(
                f"master mode must be centralized or sequential, not {options.mode!r}"
            )
        self.options = options
        self.session = session
        self.spec = fleet_spec(options.scenario, style=options.style)
        self.ctrls = {rid: RobotController(self.spec, rid) for rid in self.spec.ids}
        self.drops = DropCounter()
        self._lock = threading.Lock()
        self._control_lock = threading.Lock()
        self._pose: dict[int, Pose] = {}
        self._sonar: dict[int, SonarScan] = {}
        self._answered: dict[int, int] = {}
        self._last_cmd: dict[int, tuple[int, float, float]] = {}
        self._alive: set[int] = set()
        self._lost: set[int] = set()
        self._reported_reached: set[int] = set()
        self._goals_ready = threading.Event()
        self._stop = threading.Event()
        self._cmd_pubs: dict[int, TypedPublisher] = {}
        self._goal_pubs: dict[int, TypedPublisher] = {}
        self.commands_sent = 0
        self.cycle_ns: list[int] = []

    def stop(self) -> None:
        """Ask :meth:`run` to return."""
        self._stop.set()

    @property
    def reached(self) -> dict[int, bool]:
        """Robot id -> reached flag."""
        return {rid: c.reached for rid, c in self.ctrls.items()}

    def run(self) -> int:
        """Serve until :meth:`stop`; returns the exit code (0)."""
        o, s = self.options, self.session
        entities: list = [s.liveliness().declare_token(keys.alive_master(o.fleet))]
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
            subscribe_typed(s, keys.all_robots(o.fleet, "pose"), Pose, self._on_pose, self.drops)
        )
        if o.mode == "centralized":
            entities.append(
                subscribe_typed(
                    s, keys.all_robots(o.fleet, "sonar"), SonarScan, self._on_sonar, self.drops
                )
            )
        log.info(
            "master: %s mode, %s style, robots %s", o.mode, self.spec.style, list(self.spec.ids)
        )
        try:
            self._wait_for_robots()
            if not self._stop.is_set():
                self._fix_goals()
            last_goal_ns = 0
            period_ns = int(1e9 / o.rate_hz)
            while not self._stop.is_set():
                if o.mode == "sequential":
                    t0 = time.monotonic_ns()
                    self._sequential_round()
                    self._stop.wait(max(0.0, (t0 + period_ns - time.monotonic_ns()) / 1e9))
                else:
                    self._stop.wait(_WAIT_SLICE_S)
                now = time.monotonic_ns()
                if now - last_goal_ns >= _GOAL_PERIOD_NS:
                    self._publish_goals()
                    last_goal_ns = now
        finally:
            # A last stop answering each robot's newest sample, so that the agents accept it.
            with self._lock:
                latest = dict(self._pose)
            for rid in self.spec.ids:
                self._send(rid, 0.0, 0.0, latest.get(rid))
            for e in entities:
                e.undeclare()
            for pub in (*self._cmd_pubs.values(), *self._goal_pubs.values()):
                pub.undeclare()
            self._log_summary()
        return 0

    def _log_summary(self) -> None:
        rounds = sorted(self.cycle_ns)
        median_ms = rounds[len(rounds) // 2] / 1e6 if rounds else 0.0
        log.info("master: %d commands sent, %d invalid payloads dropped, robots lost %s, "
                 "sequential round median %.1f ms", self.commands_sent, self.drops.count,
                 sorted(self._lost), median_ms)  # fmt: skip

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
        if self.spec.style == "goal":
            with self._lock:
                first = [(self._pose[r].x_m, self._pose[r].y_m) for r in self.spec.ids]
            for rid, g in zip(self.spec.ids, self.spec.goals_from(first), strict=True):
                self.ctrls[rid].set_goal(float(g[0]), float(g[1]))
                log.info("master: robot %d goal (%.3f, %.3f)", rid, g[0], g[1])
        self._goals_ready.set()
        self._publish_goals()

    def _publish_goals(self) -> None:
        tol = self.spec.tolerance_m
        for rid, ctrl in self.ctrls.items():
            goal = ctrl.goal
            if goal is None:
                continue
            self._goal_pubs[rid].put(Goal(robot_id=rid, x_m=goal[0], y_m=goal[1], tolerance_m=tol,
                                          reached=ctrl.reached, source="master"))  # fmt: skip

    # ------------------------------------------------------------------ callbacks
    def _on_alive(self, sample: zenoh.Sample) -> None:
        rid = keys.robot_id_from_key(str(sample.key_expr))
        if rid is None or rid not in self.ctrls:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(rid)
                self._lost.discard(rid)
                # A restarted agent counts its samples from 1 again.
                self._answered.pop(rid, None)
                log.info("master: robot %d is alive", rid)
            else:
                self._alive.discard(rid)
                self._lost.add(rid)
                log.warning("master: robot %d lost its liveliness; the others go on", rid)

    def _from_key(self, robot_id: int, key: str) -> bool:
        """The payload's robot id matches its key; a mismatch is dropped and counted."""
        if keys.robot_id_from_key(key) == robot_id and robot_id in self.ctrls:
            return True
        self.drops.drop(key, f"payload for robot {robot_id} on {key}")
        return False

    def _on_pose(self, pose: Pose, key: str) -> None:
        if self._from_key(pose.robot_id, key):
            with self._lock:
                self._pose[pose.robot_id] = pose
            if self.options.mode == "centralized":
                self._maybe_control(pose.robot_id)

    def _on_sonar(self, sonar: SonarScan, key: str) -> None:
        if self._from_key(sonar.robot_id, key):
            with self._lock:
                self._sonar[sonar.robot_id] = sonar
            self._maybe_control(sonar.robot_id)

    def _maybe_control(self, rid: int) -> None:
        """Centralized: run robot ``rid``'s controller once both halves of a sample are in."""
        if not self._goals_ready.is_set():
            return
        with self._lock:
            pose, sonar = self._pose.get(rid), self._sonar.get(rid)
            if pose is None or sonar is None or pose.seq != sonar.seq:
                return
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
            with self._lock:
                self._pose[rid] = state.pose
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
        """The one control path of both modes: robot ``rid``'s controller on this sample.

        Serialised: Zenoh may deliver samples of different robots on different threads, and in
        the online style one robot's step reads the others' consensus states.
        """
        ctrl = self.ctrls[rid]
        if len(sonar.ranges_m) != ctrl.model.n_sonars:
            self.drops.drop(keys.sonar(self.options.fleet, rid),
                            f"{len(sonar.ranges_m)} ranges for a {ctrl.model.name} with {ctrl.model.n_sonars} discs")  # fmt: skip
            return
        if not sonar_fresh(sonar.ages_s, ctrl.model.n_sonars):
            self._send(rid, 0.0, 0.0, pose)  # hold still until the whole ring has been read
            return
        with self._control_lock:
            self._control_locked(rid, ctrl, pose, sonar)

    def _control_locked(
        self, rid: int, ctrl: RobotController, pose: Pose, sonar: SonarScan
    ) -> None:
        neighbours = None
        if ctrl.online:
            with self._lock:
                poses = dict(self._pose)
            # Only the graph neighbours' states are needed: the cost stays flat in N.
            neighbours = {
                j: self.ctrls[j].info_state(p.x_m, p.y_m, p.theta_rad)
                for j, p in poses.items()
                if j in ctrl.weights
            }
            if any(j not in neighbours for j in ctrl.weights):
                return
        cmd = ctrl.step(
            pose.x_m, pose.y_m, pose.theta_rad, sonar.ranges_m, neighbours, pose.seq * SIP_PERIOD_S
        )
        self._send(rid, cmd.v_m_s, cmd.omega_rad_s, pose)
        if ctrl.reached and rid not in self._reported_reached:
            self._reported_reached.add(rid)
            log.info("master: robot %d reached its goal; told to stop", rid)
            self._publish_goals()
        elif not ctrl.reached:
            self._reported_reached.discard(rid)

    def _send(self, rid: int, v: float, w: float, pose: Pose | None) -> None:
        pub = self._cmd_pubs.get(rid)
        if pub is None or pose is None:
            return
        with self._lock:
            self._last_cmd[rid] = (pose.seq, v, w)
        try:
            pub.put(VelocityCommand(robot_id=rid, v_m_s=v, omega_rad_s=w, answers_seq=pose.seq,
                                    answers_stamp_ns=pose.stamp_ns, source="master"))  # fmt: skip
        except zenoh.ZError as exc:
            log.warning("master: command to robot %d not sent: %s", rid, exc)
            return
        self.commands_sent += 1


def run_master(options: MasterOptions) -> int:
    """Open a session, run the master until SIGINT/SIGTERM, and return the exit code."""
    with open_session(options.zenoh) as session:
        master = Master(options, session)

        def on_signal(_signum: int, _frame: object) -> None:
            master.stop()

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        return master.run()
