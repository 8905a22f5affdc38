"""The per-robot agent process: robot link loop, Zenoh publishing and subscribing, safety.

Threads (all stopped through one :class:`threading.Event`):

- **link** (the caller of :meth:`Agent.run`): connects the :class:`~fleet.agent.link.ArcosClient`
  with backoff, reads SIPs, stamps each with ``time.monotonic_ns()`` at arrival and a ``seq``,
  maps the link's odometry (0 at every connection) into the world frame
  (:class:`~fleet.agent.odometry.WorldFrame`, anchored at each connection as the
  :class:`~fleet.agent.pose_anchor.PoseAnchor` decides: a simulator's true pose, a crash
  restart's pose file, or a pose held unverified until an operator confirms it), re-anchors
  when a simulator says the robot was moved or an operator sets its pose,
  calibrated and, under ``[localization]``, fused with the external fixes
  (:class:`~fleet.agent.odometry.PoseBelief`),
  keeps the newest pair for the ``state`` queryable, in decentralized mode runs the
  :class:`LocalController` (first: its command waits for nothing else), and publishes
  :class:`Pose` and :class:`SonarScan` (express); reconnects
  after the link drops, keeping the robot stopped (phase ``link_down``);
- **tick** (``output_rate_hz``, 10 Hz, and at the deadline of the command in force): sends
  the :class:`SafetyGate` output whenever it changes (so a timed-out command becomes a stop at
  its deadline), calls the client's keepalive so the robot's watchdog never trips, and
  publishes :class:`RobotStatus` at ``status_rate_hz``;
- **Zenoh callbacks**: ``cmd_vel`` commands go through the gate and, once accepted, are sent at
  once; an engaged ``estop`` stops the robot at once from the callback itself.

The gate decision and the write to the robot happen under one lock so that the robot always
receives the gate's latest output, in order.

The parts it wires, each testable alone: the pose (:class:`~fleet.agent.pose_keeper.PoseKeeper`),
the status (:func:`~fleet.agent.status.build_status`, pure), master failover
(:class:`~fleet.agent.failover.MasterWatch`, pure), the goals it holds
(:class:`~fleet.agent.goals.GoalBook`), the e-stop latch file
(:class:`~fleet.agent.statefile.LatchFile`) and the safety gate.

Link-delay emulation (``link_delay_ns`` > 0, ``fleet agent --link-delay-ms``): everything this
agent puts on Zenoh (pose, sonar, status, the decentralized controller's consensus states and
goals) goes through :class:`~fleet.bus.TypedPublisher` with that delay, and replies to ``state``
queries through :func:`~fleet.bus.reply_after`; all are put on the wire by the process's one
delay-line thread ``link_delay_ns`` after they were produced, in order. Incoming traffic
(``cmd_vel``, ``estop``, queries) is not delayed. Samples keep their SIP-arrival ``stamp_ns``, so
the delay shows in the sense-to-command latency of every command computed off the agent.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
from pydantic import ValidationError

from fleet.agent.errors import AgentError
from fleet.agent.failover import MasterWatch, Verdict
from fleet.agent.goals import GoalBook
from fleet.agent.latency import LatencyRecorder, write_summary
from fleet.agent.limit_monitor import LimitMonitor
from fleet.agent.link import ArcosClient, RobotSample
from fleet.agent.local import ControllerContext, ControllerFactory, LocalController
from fleet.agent.odometry import Pose2D
from fleet.agent.options import AgentOptions
from fleet.agent.pose_keeper import keep_pose
from fleet.agent.safety import GateDecision, Rejection, SafetyGate
from fleet.agent.statefile import LatchFile, latch_path
from fleet.agent.status import AnchorFacts, LinkFacts, StatusFacts, build_status
from fleet.agent.transport import parse_link
from fleet.bus import (
    BusError,
    DropCounter,
    TypedPublisher,
    open_session,
    query_typed,
    reply_after,
    subscribe_estop,
    subscribe_typed,
)
from fleet.control.estop_latch import EStopLatch, Heard, counted_lines
from fleet.control.log_throttle import LogThrottle
from fleet.control.models import P3DX, RobotModel
from fleet.control.spec import fleet_spec
from fleet.schemas import keys
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    EStop,
    Goal,
    Localization,
    MasterStandDown,
    Pose,
    PoseCommand,
    RobotStatus,
    SonarScan,
    State,
    VelocityCommand,
    decode,
    encode,
)
from fleet.security.provenance import robots_set_goals, seal_for, trusted_answers
from fleet.signals import stop_on_signals

__all__ = ["Agent", "run_agent"]

log = logging.getLogger(__name__)

# Fastest e-stop confirmations (statuses) for repeated engages or releases (ns).
_CONFIRM_EVERY_NS = 100_000_000

_NS = 1_000_000_000
# SonarScan forbids inf: a disc never read is reported with this age (s), as the schema says.
NEVER_READ_AGE_S = 1e9
_READ_SLICE_S = 0.2
# The state thread's period (s): a still robot's pose file and the fsyncs are that late at most.
_STATE_SLICE_S = 0.25
# Wheel speeds under these (m/s, rad/s): the robot stands still (a simulator's pose is compared).
_STILL_M_S = 0.02
_STILL_RAD_S = 0.02


class Agent:
    """One robot's agent on an open Zenoh session. Call :meth:`run` from one thread.

    Args:
        options: what to drive and how.
        session: an open Zenoh session; the caller owns it (and closes it after :meth:`run`).
    """

    def __init__(
        self, options: AgentOptions, session: zenoh.Session, stop: threading.Event | None = None
    ) -> None:
        self.options = options
        self._session = session
        link = dataclasses.replace(parse_link(options.link), model=options.link_model)
        self._client = ArcosClient(link.open, models=options.models)
        # Until the robot reports its model, clamp to the P3-DX limits: nothing is sent before
        # the link is up, and connecting sets the real model, which drops any earlier command.
        self.gate = SafetyGate(options.robot_id, P3DX, options.mode, options.safety)
        self.limit_monitor = LimitMonitor(options.robot_id, P3DX.limits)
        self._link_limits = P3DX.limits  # the link's limits the gate last took
        self.latency = LatencyRecorder(options.latency_window)
        self.contacts = 0
        self.loop_stalls = 0
        # Set by :meth:`stop`, or the process's StopEvent (``stop_on_signals``) given as ``stop``.
        self._stop = stop if stop is not None else threading.Event()
        self._tx_lock = threading.Lock()
        self._last_sent: tuple[float, float] | None = None
        self._sample_lock = threading.Lock()
        self._latest: tuple[Pose, SonarScan] | None = None
        self._latest_sample: RobotSample | None = None
        # Wakes the tick loop before its planned time (self._tick_wake_ns, monotonic ns): a
        # command that expires sooner, or the wind-down.
        self._tick_wake = threading.Event()
        self._tick_wake_ns = 0
        self._seq = 0
        self._twist = (0.0, 0.0)  # the last sample's (v m/s, omega rad/s), for the pose file
        # The anchor, the belief and the pose file; the gate drives only on a verified pose.
        self.pose_keeper = keep_pose(options, self.gate.set_pose_verified)
        self._fix_drops = DropCounter()
        self._ever_connected = False
        self._link_note = ""
        self._logged_rejections: set[str] = set()
        self._controller: LocalController | None = None
        # Serialises the controller's use (link thread) with a failover handover (tick thread).
        self._ctrl_lock = threading.Lock()
        self._goal_drops = DropCounter()
        # Signs the goals its own controller sets; checks every goal it hears.
        self.seal = seal_for(
            options.config,
            options.fleet,
            options.zenoh.tls,
            signs=robots_set_goals(options.config),
        )
        self.goals = GoalBook(options.fleet, options.robot_id, self._goal_drops, self.seal)
        self.latch = EStopLatch()  # the e-stop as this agent holds it; the gate enforces it
        self._estop_lines = LogThrottle()  # e-stops counted, not acted on: a line a second
        self._confirmed_ns = 0  # when the last e-stop confirmation (status) went out
        self._latch_file = (
            LatchFile(
                latch_path(options.state_dir, options.fleet, options.robot_id),
                options.fleet,
                options.robot_id,
            )
            if options.state_dir is not None
            else None
        )
        self._resume_latch()
        self.watch = MasterWatch()
        self._pose_pub: TypedPublisher | None = None
        self._sonar_pub: TypedPublisher | None = None
        self._status_pub: TypedPublisher | None = None

    # ------------------------------------------------------------------ properties

    @property
    def link_up(self) -> bool:
        """True while the robot link is connected."""
        return self._client.connected

    @property
    def published(self) -> int:
        """Pose and sonar messages published so far."""
        pubs = (self._pose_pub, self._sonar_pub)
        return sum(p.published for p in pubs if p is not None)

    @property
    def model(self) -> RobotModel:
        """The model the gate clamps to (the robot's once connected)."""
        return self.gate.model

    def stop(self) -> None:
        """Ask :meth:`run` to shut down (safe from signal handlers and other threads)."""
        self._stop.set()

    # ------------------------------------------------------------------ main

    def run(self) -> int:
        """Serve until :meth:`stop`; then stop the robot, close the link, undeclare. Exit code."""
        o = self.options
        s = self._session
        rid = o.robot_id
        delay = o.link_delay_ns
        self._pose_pub = TypedPublisher(s, keys.pose(o.fleet, rid), delay_ns=delay)
        self._sonar_pub = TypedPublisher(s, keys.sonar(o.fleet, rid), delay_ns=delay)
        self._status_pub = status_pub = TypedPublisher(
            s, keys.status(o.fleet, rid), express=False, delay_ns=delay
        )
        entities: list[Any] = [self._pose_pub, self._sonar_pub, status_pub]
        tick = threading.Thread(target=self._tick_loop, name=f"agent-{rid}-tick", daemon=True)
        saver = threading.Thread(target=self._state_loop, name=f"agent-{rid}-state", daemon=True)
        try:
            self._declare(entities)
            log.info(
                "robot %d: agent up (fleet %s, mode %s, link %s)", rid, o.fleet, o.mode, o.link
            )
            tick.start()
            if self.pose_keeper.writes_file:
                saver.start()
            self._link_loop()
        finally:
            self._wind_down(entities, status_pub, (tick, saver))
        return 0

    def _declare(self, entities: list[Any]) -> None:
        """Subscribe, declare the queryables and the robot's token, and build the local
        controller in decentralized mode; each entity joins ``entities`` as it is made, so
        that a failure half-way still undeclares the ones made."""
        o, s, rid = self.options, self._session, self.options.robot_id
        # On a Python thread of their own, not Zenoh's network thread: a command's write to
        # the robot may wait on the link, and the e-stop must not wait behind it.
        entities.append(s.declare_subscriber(keys.cmd_vel(o.fleet, rid), self._on_cmd_vel))
        entities.append(s.declare_subscriber(keys.teleop(o.fleet, rid), self._on_teleop))
        if self.pose_keeper.belief.fusing:
            entities.append(
                subscribe_typed(
                    s,
                    keys.localization(o.fleet, rid),
                    Localization,
                    self._on_localization,
                    self._fix_drops,
                )
            )
        entities.extend(subscribe_estop(s, o.fleet, self._on_estop, self.gate.drop_invalid))
        self._fetch_estop_latch()
        entities.append(s.declare_queryable(keys.estop_latch(o.fleet), self._on_latch_query))
        entities.append(s.declare_queryable(keys.state(o.fleet, rid), self._on_state_query))
        # Its own robot's goal only: the others' come from the start-up query (a restart's
        # majority), and a controller that needs them (decentralized, failover) subscribes
        # itself. Every robot's, at 2 Hz each, cost a relaying agent at N = 48 more CPU
        # than its own robot's samples.
        entities.append(
            subscribe_typed(
                s,
                keys.goal(o.fleet, rid),
                Goal,
                self.goals.hear,
                self._goal_drops,
                skip_repeats=True,  # resent unchanged at 2 Hz; hear() keeps the newest
            )
        )
        self._fetch_goals()  # after subscribing: no goal published meanwhile is missed
        entities.append(s.declare_queryable(keys.goal(o.fleet, rid), self._on_goal_query))
        entities.append(s.liveliness().declare_token(keys.alive_robot(o.fleet, rid)))
        if o.mode == "decentralized" and o.controller_factory is not None:
            self._controller = o.controller_factory(self._context())
        else:
            # Watched whether or not failover is on: the status tells the master is alive.
            entities.append(
                subscribe_typed(
                    s,
                    keys.master_stand_down(o.fleet),
                    MasterStandDown,
                    self._on_stand_down,
                    self._goal_drops,
                )
            )
            entities.append(
                s.liveliness().declare_subscriber(
                    keys.alive_master(o.fleet), self._on_master_alive, history=True
                )
            )
        entities.append(
            subscribe_typed(
                s,
                keys.pose_command(o.fleet, rid),
                PoseCommand,
                self._on_pose_command,
                self._goal_drops,
            )
        )

    def _wind_down(
        self,
        entities: list[Any],
        status_pub: TypedPublisher,
        threads: tuple[threading.Thread, ...],
    ) -> None:
        """Stop the threads, undeclare, stop the robot and close the link, say so, and write
        the pose file and the latency summary."""
        # Stopped on request (a signal, stop()): the last pose file write says so.
        requested = self._stop.is_set()
        self._stop.set()
        self._tick_wake.set()
        for thread in threads:
            if thread.is_alive():
                thread.join(timeout=2.0)
        # Undeclare first so that no command from the wire can follow the final stop.
        for entity in reversed(entities):
            if entity is not status_pub:
                entity.undeclare()
        self._shutdown_link()
        self._publish_status(time.monotonic_ns())  # phase "stopped": the robot stands
        status_pub.undeclare()
        # The last write: a link thread still in its sample (not joined in time) writes no more.
        self._save_pose(force=True, clean_exit=requested, last=True)
        with self._ctrl_lock:
            if self._controller is not None:
                self._controller.close()
        if self.options.latency_out is not None:
            write_summary(self.options.latency_out, self.summary())
            log.info(
                "robot %d: latency summary written to %s",
                self.options.robot_id,
                self.options.latency_out,
            )

    def summary(self) -> dict[str, Any]:
        """The JSON latency summary (docs/design.md, "Timing and latency", plus counters)."""
        c = self.gate.counters()
        # A local controller may add its own figures (the decentralized one: neighbour ages).
        extra: Callable[[], dict[str, Any]] | None = getattr(
            self._controller, "latency_extra", None
        )
        return self.latency.summary(
            robot_id=self.options.robot_id,
            mode=self.options.mode,
            commands_accepted=c.accepted,
            commands_rejected=c.rejected,
            rejected_by=c.rejected_by,
            dropped_invalid=c.dropped_invalid,
            published=self.published,
            link_delay_ms=self.options.link_delay_ns / 1e6,
            **(extra() if callable(extra) else {}),
        )

    # ------------------------------------------------------------------ link loop

    def _link_loop(self) -> None:
        first_s, longest_s = self.options.backoff_s
        backoff_s = first_s
        while not self._stop.is_set():
            try:
                self._client.connect(timeout_s=self.options.connect_timeout_s, abort=self._stop)
            except AgentError as exc:
                self._link_note = str(exc)
                log.warning(
                    "robot %d: connect failed: %s (retry in %.2f s)",
                    self.options.robot_id,
                    exc,
                    backoff_s,
                )
                self._stop.wait(backoff_s)
                backoff_s = min(2.0 * backoff_s, longest_s)
                continue
            backoff_s = first_s
            try:
                self._on_connected()
                self._read_loop()
            except AgentError as exc:
                self._link_note = str(exc)
                log.warning("robot %d: link lost: %s", self.options.robot_id, exc)
            finally:
                # Never resume motion commanded before the drop.
                self.gate.clear_command()

    def _on_connected(self) -> None:
        client = self._client
        # Nothing drives the robot before this connection is anchored (up to 1 s of SIM_STAT).
        self.pose_keeper.unanchor()
        self.gate.set_model(client.model)
        self.gate.set_limits(client.limits)
        self._link_limits = client.limits
        lim = self.gate.limits
        self.limit_monitor.reset(lim, client.limits_source)
        log.info(
            "robot %d: limits %.3f m/s, %.3f rad/s (%s)",
            self.options.robot_id,
            lim.max_v_m_s,
            lim.max_omega_rad_s,
            "model and robot CONFIG"
            if client.robot_config is not None
            else "model; the robot sent no CONFIG",
        )
        # The odometry restarted at this connection: the next sample re-anchors it.
        self._anchor_connection()
        self._ever_connected = True
        self._link_note = ""
        with self._tx_lock:
            # A (re)connected robot starts stopped and stays so until a fresh accepted command.
            client.stop()
            self._last_sent = (0.0, 0.0)
        log.info(
            "robot %d: link up to %s (%s)", self.options.robot_id, client.name, client.model_name
        )

    def _anchor_connection(self) -> None:
        """Anchor this connection's odometry as the pose anchor decides; say so, loudly."""
        rid = self.options.robot_id
        # A link that does not answer within 1 s (the client warns) is a real robot.
        keeper = self.pose_keeper
        sim_pose = self._client.request_sim_pose() if keeper.anchor.asks_sim else None
        anchor = keeper.anchor_connection(
            sim_pose, time.monotonic_ns(), time.time_ns(), self._client.model
        )
        if anchor.pose is None:
            log.info("robot %d: reconnected: %s", rid, anchor.why)
        elif anchor.verified:
            log.warning("robot %d: %s", rid, anchor.why)
        else:
            log.error(
                "robot %d: POSE UNVERIFIED: %s; not driving until `fleet pose confirm|set "
                "--robot %d`",
                rid,
                anchor.why,
                rid,
            )

    def _check_pose(self, odom: Pose2D, now_ns: int, *, fresh: bool, still: bool) -> None:
        """On the link thread, before ``odom`` is mapped: apply an operator's pose, compare a
        simulator's answer with the belief (re-anchor on a jump), ask the simulator again.

        The answer is compared only while the robot stands ``still`` (its wheels report no
        motion), and not after a burst (not ``fresh``): the answer's moment and the sample's
        differ by up to a simulator batch and the agent's lag, which on a moving robot (at
        ``--time-scale`` 5, 0.7 s of simulated turning seen) would pass for a move."""
        rid, keeper = self.options.robot_id, self.pose_keeper
        if keeper.apply_operator_set(odom):
            log.warning("robot %d: %s", rid, keeper.anchor.why)
            self._publish_status(time.monotonic_ns())
        truth = self._client.take_sim_pose()
        if keeper.compare_sim(truth, odom, comparable=fresh and still):
            log.warning("robot %d was moved: %s", rid, keeper.anchor.why)
        if keeper.anchor.check_due(now_ns):
            try:
                self._client.ask_sim_pose()
            except AgentError as exc:
                log.debug("robot %d: SIM_STAT not sent: %s", rid, exc)

    def _read_loop(self) -> None:
        while not self._stop.is_set():
            sample = self._client.read_sip(_READ_SLICE_S)
            if sample is not None:
                self._on_sample(sample)

    def _on_sample(self, sample: RobotSample) -> None:
        o = self.options
        self._contact(sample)
        self._follow_late_config()
        # The robot doing less than it is told for a while lowers the limits (LimitMonitor).
        measured = (sample.v_m_s, sample.omega_rad_s)
        monitor = self.limit_monitor
        if monitor.observe(sample.t_ns, self._client.motion, measured, sample.in_contact):
            self.gate.lower_limits(self.limit_monitor.limits)
        if sample.superseded and sample.gap_s * _NS > self.gate.timeout_ns:
            self._stall_stop(
                f"{sample.superseded + 1} SIPs in one burst after {sample.gap_s:.2f} s"
            )
        self._seq += 1
        self._twist = (sample.v_m_s, sample.omega_rad_s)
        stamp = sample.t_ns
        odom = (sample.x_m, sample.y_m, sample.theta_rad)
        self.pose_keeper.anchor.travel(odom)
        still = abs(sample.v_m_s) < _STILL_M_S and abs(sample.omega_rad_s) < _STILL_RAD_S
        self._check_pose(odom, stamp, fresh=not sample.superseded, still=still)
        x_m, y_m, theta_rad = self.pose_keeper.belief.to_world(stamp, odom)
        pose = Pose(
            robot_id=o.robot_id,
            seq=self._seq,
            stamp_ns=stamp,
            x_m=x_m,
            y_m=y_m,
            theta_rad=theta_rad,
            v_m_s=sample.v_m_s,
            omega_rad_s=sample.omega_rad_s,
        )
        ranges = self._client.sonar_ranges_m()
        sonar = SonarScan(
            robot_id=o.robot_id,
            seq=self._seq,
            stamp_ns=stamp,
            # 16 discs once a rear ring reports; a model's name is one the schema knows.
            model=self._client.model.name,
            # Python floats straight from numpy (tolist), not one float() per disc.
            ranges_m=tuple(ranges[:32].tolist()),
            ages_s=self._client.sonar_ages_s(stamp, NEVER_READ_AGE_S)[:32],
        )
        with self._sample_lock:
            self._latest = (pose, sonar)
            self._latest_sample = sample
        # A local controller answers first: its command's latency does not wait for the puts.
        self._run_controller(pose, sonar)
        if self._pose_pub is not None and self._sonar_pub is not None:
            try:
                self._pose_pub.put(pose)
                self._sonar_pub.put(sonar)
            except zenoh.ZError as exc:
                log.warning("robot %d: sample %d not published: %s", o.robot_id, self._seq, exc)
        # The pose file last, on this thread: one pwrite, no other thread woken per sample.
        self._save_pose(force=False)

    def _follow_late_config(self) -> None:
        """A CONFIG reply that came after the connection (the robot was slow to answer) lowers
        the limits of the gate, the monitor and the status as one at connect would have."""
        limits = self._client.limits
        if limits == self._link_limits:
            return
        self._link_limits = limits
        self.gate.lower_limits(limits)
        self.limit_monitor.reset(self.gate.limits, self._client.limits_source)
        log.info(
            "robot %d: limits %.3f m/s, %.3f rad/s (a late CONFIG)",
            self.options.robot_id,
            self.gate.limits.max_v_m_s,
            self.gate.limits.max_omega_rad_s,
        )

    def _contact(self, sample: RobotSample) -> None:
        """A stall or bumper stops the robot at once and counts as a contact."""
        with self._tx_lock:
            rising = self.gate.set_contact(sample.in_contact)
            if rising and self._client.connected:
                try:
                    self._client.stop(hard=True)
                    self._last_sent = (0.0, 0.0)
                except AgentError as exc:
                    log.debug("robot %d: contact stop not sent: %s", self.options.robot_id, exc)
        if rising:
            self.contacts += 1
            log.warning(
                "robot %d: CONTACT %d: %s%s%s; stopped",
                self.options.robot_id,
                self.contacts,
                "stall " if sample.stalled else "",
                f"front bumpers 0x{sample.front_bumpers:02x} " if sample.front_bumpers else "",
                f"rear bumpers 0x{sample.rear_bumpers:02x}" if sample.rear_bumpers else "",
            )

    def _stall_stop(self, why: str) -> None:
        """The agent itself stalled: forget the command in force and stop before anything else."""
        self.gate.clear_command()
        with self._tx_lock:
            self._send_locked((0.0, 0.0))
        self._note_stall(why)

    def _note_stall(self, why: str) -> None:
        self.loop_stalls += 1
        log.warning("robot %d: agent stalled (%s): stop first", self.options.robot_id, why)

    # ------------------------------------------------------------------ pose file

    def _state_loop(self) -> None:
        # Each sample's pose is written by the link thread (_on_sample): what a kill loses is
        # the motion since the newest sample. This thread writes a still or unlinked robot's
        # file every state_write_s and makes the writes durable (fsync) off the link thread.
        while not self._stop.wait(_STATE_SLICE_S):
            self._save_pose(force=False, timed_only=True)
            self.pose_keeper.flush(time.monotonic_ns())

    def _save_pose(
        self, force: bool, clean_exit: bool = False, timed_only: bool = False, last: bool = False
    ) -> None:
        self.pose_keeper.save(
            self._twist,
            self._seq,
            time.monotonic_ns(),
            time.time_ns(),
            force=force,
            clean_exit=clean_exit,
            timed_only=timed_only,
            last=last,
        )

    def _run_controller(self, pose: Pose, sonar: SonarScan) -> None:
        with self._ctrl_lock:
            controller = self._controller
            if controller is None:
                return
            result = controller.on_sample(pose, sonar)
        if result is not None:
            self._judge_local(pose, result)
        with self._ctrl_lock:
            # A controller replaced meanwhile (a failover) was closed: it publishes no more. A
            # plugin written before the hook has none (it publishes in on_sample).
            after = getattr(controller, "after_sample", None)
            if self._controller is controller and callable(after):
                after()

    def _judge_local(self, pose: Pose, result: tuple[float, float]) -> None:
        """The local controller's command answering ``pose``, through the gate to the robot."""
        try:
            cmd = VelocityCommand(
                robot_id=pose.robot_id,
                v_m_s=result[0],
                omega_rad_s=result[1],
                answers_seq=pose.seq,
                answers_stamp_ns=pose.stamp_ns,
                source="agent",
            )
        except ValidationError as exc:
            # A non-finite command from the controller is treated like garbage on the wire.
            self.gate.drop_invalid("local controller", str(exc.errors()[0].get("msg")))
            return
        self._apply(lambda now: self.gate.submit(cmd, now, local=True), "local controller")

    def _shutdown_link(self) -> None:
        client = self._client
        if client.connected:
            try:
                with self._tx_lock:
                    client.stop()
            except AgentError as exc:
                log.info("robot %d: final stop not sent: %s", self.options.robot_id, exc)
        # ENABLE 0, ~100 ms, CLOSE; idempotent and quiet on a dead link.
        client.close()
        log.info("robot %d: link closed", self.options.robot_id)

    # ------------------------------------------------------------------ commands

    def _send_locked(self, out: tuple[float, float]) -> None:
        """Send ``out`` to the robot; the caller holds ``_tx_lock``."""
        if not self._client.connected:
            return
        if out != (0.0, 0.0) and self.gate.frozen(time.monotonic_ns()):
            out = (0.0, 0.0)  # decided before a freeze, sent after it: a stop goes first
        try:
            self._client.send_velocity(*out)
            self._last_sent = out
        except AgentError as exc:
            # The link loop sees the dead link on its next read and reconnects.
            log.debug("robot %d: velocity not sent: %s", self.options.robot_id, exc)
        self._stop_after_freeze_locked()

    def _stop_after_freeze_locked(self) -> None:
        """Send a stop when the agent froze since the gate's last check; the caller holds
        ``_tx_lock``. No check can be atomic with the write that follows it: a freeze between
        the two lets out one write decided before it (the command the robot was already
        executing). The stop follows that write at once, before the lock lets anything else
        out."""
        client = self._client
        if (
            not client.connected
            or client.motion == (0.0, 0.0)
            or not self.gate.frozen(time.monotonic_ns())
        ):
            return
        try:
            self._client.send_velocity(0.0, 0.0)
            self._last_sent = (0.0, 0.0)
        except AgentError as exc:
            log.debug("robot %d: stop not sent: %s", self.options.robot_id, exc)

    def _apply(
        self, judge: Callable[[int], GateDecision | None], source: str
    ) -> GateDecision | None:
        """Run ``judge(now_ns)`` (a gate call) and send the gate's output, under the tx lock."""
        with self._tx_lock:
            now = time.monotonic_ns()
            decision = judge(now)
            # A command refused after a freeze sends the stop (the gate's output is zero).
            if decision is not None and (decision.accepted or decision.reason is Rejection.FROZEN):
                self._send_locked(self.gate.output(now))
        if decision is None:
            return None
        if decision.accepted:
            deadline_ns = self.gate.deadline_ns()
            if deadline_ns is not None and deadline_ns < self._tick_wake_ns:
                self._tick_wake.set()
            if decision.age_ns is not None:
                self.latency.record(now, decision.age_ns)
        else:
            reason = f"{source}:{decision.source}:{decision.reason}"
            if reason not in self._logged_rejections:
                self._logged_rejections.add(reason)
                hint = ""
                if decision.source == "teleop" and decision.reason is Rejection.SOURCE:
                    hint = "; teleop is off: start the agent with --allow-teleop"
                log.warning(
                    "robot %d: rejected %s command from %s: %s (first of its kind)%s",
                    self.options.robot_id,
                    decision.source or "a",
                    source,
                    decision.reason,
                    hint,
                )
        return decision

    def _on_localization(self, fix: Localization, _key: str) -> None:
        self.pose_keeper.belief.on_fix(fix, time.monotonic_ns(), time.time_ns())

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        self._on_command(sample, teleop=False)

    def _on_teleop(self, sample: zenoh.Sample) -> None:
        self._on_command(sample, teleop=True)

    def _on_command(self, sample: zenoh.Sample, *, teleop: bool) -> None:
        """A command from ``cmd_vel`` (master or agent) or ``teleop`` (teleop only): the router's
        access control tells senders apart by key, so a source on the other key is dropped."""
        key = str(sample.key_expr)
        data = sample.payload.to_bytes()

        def judge(now: int) -> GateDecision | None:
            try:
                cmd = decode(data, VelocityCommand)
            except SchemaError as exc:
                self.gate.drop_invalid(key, str(exc))
                return None
            if (cmd.source == "teleop") != teleop:
                self.gate.drop_invalid(key, f"a {cmd.source} command does not belong on {key}")
                return None
            return self.gate.submit(cmd, now)

        self._apply(judge, key)

    def _on_estop(self, msg: EStop) -> None:
        """Act on the first engage and on a release; count the rest (a flood of engages must
        not write the latch file, burst statuses or log a line each)."""
        with self._tx_lock:
            heard = self.latch.hear(msg, time.time_ns())
            self.gate.set_estop(self.latch.engaged)
            # The first engage stops the robot at once; a later one again if it still moves
            # (a stop that did not get through is retried by the sender's repeats).
            moving = self._client.motion != (0.0, 0.0)
            if self._client.connected and (
                heard is Heard.ENGAGED or (heard is Heard.HELD and moving)
            ):
                try:
                    # Stop at once from the callback: VEL 0, RVEL 0 and ARCOS STOP.
                    self._client.stop(hard=True)
                    self._last_sent = (0.0, 0.0)
                except AgentError as exc:
                    log.debug("robot %d: e-stop not sent: %s", self.options.robot_id, exc)
        rid = self.options.robot_id
        for line in counted_lines(heard, self._estop_lines):
            log.warning("robot %d: %s", rid, line)
        now_ns = time.monotonic_ns()
        if not heard.changed:
            # A repeat still wants its confirmation (`fleet estop` waits for the status), at
            # most one per _CONFIRM_EVERY_NS however many come.
            if (
                heard in (Heard.HELD, Heard.IDLE)
                and now_ns - self._confirmed_ns >= _CONFIRM_EVERY_NS
            ):
                self._confirmed_ns = now_ns
                self._publish_status(now_ns)
            return
        log.warning("robot %d: e-stop %s (%s)", rid, heard.word, msg.reason or "no reason given")
        # On disk before the confirmation: an e-stop the operator saw confirmed survives a
        # crash right after (the robot stopped above already; only the status waits the fsyncs).
        self._persist_latch()
        # The status is the confirmation `fleet estop` waits for: send it now, not in 0.5 s.
        self._confirmed_ns = now_ns
        self._publish_status(now_ns)

    def _on_pose_command(self, cmd: PoseCommand, key: str) -> None:
        """An operator's word on the pose (``fleet pose``): confirm keeps the belief, set
        re-anchors (on the link thread, at the next sample); either lets the robot drive."""
        rid = self.options.robot_id
        if cmd.robot_id != rid:
            self._goal_drops.drop(key, f"pose command for robot {cmd.robot_id} on {key}")
            return
        if not self.link_up:
            log.warning("robot %d: pose %s ignored: the link is not up", rid, cmd.action)
            return
        if self.pose_keeper.operator_command(cmd) and cmd.action == "confirm":
            log.warning("robot %d: %s", rid, self.pose_keeper.anchor.why)
            self._publish_status(time.monotonic_ns())

    def _resume_latch(self) -> None:
        """An e-stop this agent held when it went down still holds: no other process need be
        alive to remember it, and only a release that reaches this agent clears it."""
        if self._latch_file is None:
            return
        record = self._latch_file.resume()
        if record is None or not self.latch.resume(record.engaged, record.reason):
            return
        self.gate.set_estop(self.latch.engaged)
        log.warning(
            "robot %d: the e-stop is ENGAGED (%s), as this agent held it before it stopped "
            "(%s): staying stopped until a release (fleet estop --release) reaches it",
            self.options.robot_id,
            record.reason or "no reason given",
            self._latch_file.path,
        )

    def _persist_latch(self) -> None:
        """Write the e-stop as the latch now holds it, for :meth:`_resume_latch` after a
        restart."""
        if self._latch_file is None:
            return
        try:
            self._latch_file.persist(self.latch)
        except AgentError as exc:
            # The latch in memory still holds; only a restart would forget it.
            log.error("robot %d: %s", self.options.robot_id, exc)

    def _fetch_estop_latch(self) -> None:
        """An agent that starts while the fleet's e-stop is engaged stays stopped: it asks the
        fleet (the other agents, the master) before it takes any command."""
        rid = self.options.robot_id
        try:
            latches = query_typed(
                self._session,
                keys.estop_latch(self.options.fleet),
                EStop,
                1.0,
                self.gate.drop_invalid,
            )
        except BusError as exc:
            log.warning("robot %d: e-stop latch not asked: %s", rid, exc)
            return
        with self._tx_lock:
            engaged, changed = self.latch.adopt(latch for latch, _key in latches)
            self.gate.set_estop(self.latch.engaged)
        if changed:
            self._persist_latch()
        if engaged is not None:
            log.warning(
                "robot %d: the fleet's e-stop is ENGAGED (%s): staying stopped until it "
                "is released",
                rid,
                engaged.reason or "no reason given",
            )

    def _on_latch_query(self, query: zenoh.Query) -> None:
        latch = self.latch.message(time.time_ns())
        query.reply(keys.estop_latch(self.options.fleet), encode(latch))

    # ------------------------------------------------------------------ goals and failover

    def _failover_factory(self) -> ControllerFactory | None:
        """The factory of the controller that takes over from a lost master; None without
        failover."""
        o = self.options
        # Only with a router to lose: without connect endpoints (multicast peers) an agent
        # cannot tell a dead master from its own isolation, and must not drive blind.
        enabled = o.mode != "decentralized" and o.config.failover.enabled and bool(o.zenoh.connect)
        return o.controller_factory if enabled else None

    def _context(self) -> ControllerContext:
        o = self.options
        held = self.goals.get(o.robot_id)
        return ControllerContext(
            session=self._session,
            fleet=o.fleet,
            robot_id=o.robot_id,
            config=o.config,
            link_delay_ns=o.link_delay_ns,
            goal=None if held is None else (held.x_m, held.y_m),
            seal=self.seal,
        )

    def _fetch_goals(self) -> None:
        """Ask the fleet for the goals it holds: each agent answers its own robot's (the
        master's or its own, signed by the setter). A restarted agent gets its robot's agreed
        goal back from the others' (goal style, eq. 2: :meth:`FleetSpec.goals_from_held`),
        trusting no answer that does not verify and no centre a majority does not give."""
        o = self.options
        try:
            answers = query_typed(
                self._session, keys.all_robots(o.fleet, "goal"), Goal, 1.0, self._goal_drops.drop
            )
        except BusError as exc:
            log.warning("robot %d: goals not fetched: %s", o.robot_id, exc)
            return
        who = f"robot {o.robot_id}"
        for goal in trusted_answers(answers, self.seal, self._goal_drops.drop, who).values():
            self.goals.recall(goal)
        own = self.goals.get(o.robot_id)
        if own is None:
            self._derive_own_goal()
        else:
            setter = self.seal.setter(own)
            log.warning(
                "robot %d: the fleet holds its goal (%.3f, %.3f): kept (%s)",
                o.robot_id,
                own.x_m,
                own.y_m,
                "as heard" if setter is None else f"set by {setter.role} {setter.name!r}",
            )

    def _derive_own_goal(self) -> None:
        """This robot's goal from the others' agreed centre, if they agree (goal style)."""
        o = self.options
        held = {rid: g for rid, g in self.goals.held().items() if rid != o.robot_id}
        spec = fleet_spec(o.config.load_scenario(), style=o.config.consensus)
        if spec.style != "goal" or o.robot_id not in spec.ids or not held:
            return
        found = spec.goals_from_held({rid: (g.x_m, g.y_m) for rid, g in held.items()})
        if found is None:
            log.warning(
                "robot %d: the fleet's goals %s give no centre a majority agrees on: "
                "waiting for the setter's goal or agreeing anew",
                o.robot_id,
                sorted(held),
            )
            return
        goals, votes = found
        x_m, y_m = goals[o.robot_id]
        sample = next(iter(held.values()))
        self.goals.recall(
            Goal(
                robot_id=o.robot_id,
                x_m=x_m,
                y_m=y_m,
                tolerance_m=sample.tolerance_m,
                source=sample.source,
            )
        )
        log.warning(
            "robot %d: the fleet holds its goal (%.3f, %.3f): kept (the centre %d of %d "
            "robots' goals give)",
            o.robot_id,
            x_m,
            y_m,
            votes,
            len(held),
        )

    def _on_goal_query(self, query: zenoh.Query) -> None:
        """Answer with this robot's own goal (its setter's), if the query covers it."""
        found = self.goals.answer(query.key_expr)
        if found is not None:
            query.reply(found[0], encode(found[1]))

    def _on_stand_down(self, notice: MasterStandDown, _key: str) -> None:
        self.watch.on_stand_down()
        log.warning(
            "robot %d: the master STANDS DOWN (%s): holding still until a master is back, "
            "no failover",
            self.options.robot_id,
            notice.reason or "no reason given",
        )

    def _on_master_alive(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        self.watch.on_token(alive)
        log.warning(
            "robot %d: master %s", self.options.robot_id, "token seen" if alive else "token GONE"
        )

    def _arbitrate(self) -> None:
        """Master failover, on the tick thread: who commands the robot follows the master's
        liveliness token (:class:`~fleet.agent.failover.MasterWatch`)."""
        factory = self._failover_factory()
        if factory is None:
            return
        now = time.monotonic_ns()
        decision = self.watch.decide(now, self._isolated())
        if decision.rejoined:
            # Back on the router: was the e-stop engaged meanwhile?
            threading.Thread(
                target=self._fetch_estop_latch,
                daemon=True,
                name=f"agent-{self.options.robot_id}-latch",
            ).start()
        if decision.verdict is Verdict.TAKE_OVER:
            self._take_over(now, factory)
        elif decision.verdict is Verdict.HAND_BACK:
            self._hand_back()

    def _isolated(self) -> bool:
        """No router reachable (the settings connect to one: see ``_failover_factory``)."""
        try:
            return not any(True for _ in self._session.info.routers_zid())
        except zenoh.ZError:
            return True

    def _take_over(self, now_ns: int, factory: ControllerFactory) -> None:
        rid = self.options.robot_id
        ctx = self._context()
        try:
            # Built before the switch: the robot stands (command timeout) meanwhile, and a
            # controller that cannot be built leaves the master's rules in place.
            controller = factory(ctx)
        except Exception:  # any failure: stay stopped, retry in 1 s
            self.watch.take_over_failed(now_ns)
            log.exception(
                "robot %d: master lost, but the local controller failed to start: holding still",
                rid,
            )
            return
        with self._ctrl_lock, self._tx_lock:
            self.gate.set_local(True)
            self._send_locked((0.0, 0.0))
            self._controller = controller
            self.watch.took_over()
        log.warning(
            "robot %d: HANDOVER master -> local controller (master lost; goal %s)",
            rid,
            "held by the fleet" if ctx.goal is not None else "to agree on",
        )
        self._publish_status(time.monotonic_ns())

    def _hand_back(self) -> None:
        with self._ctrl_lock:
            with self._tx_lock:
                controller, self._controller = self._controller, None
                self.gate.set_local(False)
                self._send_locked((0.0, 0.0))
                self.watch.handed_back()
            if controller is not None:
                controller.close()
        why = "master back" if self.watch.master_alive else "router unreachable: holding still"
        log.warning(
            "robot %d: HANDOVER local controller -> master (%s)", self.options.robot_id, why
        )
        self._publish_status(time.monotonic_ns())

    def _on_state_query(self, query: zenoh.Query) -> None:
        with self._sample_lock:
            latest = self._latest
        if latest is None:
            query.reply_err(b"no sample from the robot yet")
            return
        pose, sonar = latest
        with self._sample_lock:
            sample = self._latest_sample
        lim = self.gate.limits
        state = State(
            pose=pose,
            sonar=sonar,
            max_v_m_s=lim.max_v_m_s,
            max_omega_rad_s=lim.max_omega_rad_s,
            stalled=sample.stalled if sample is not None else False,
            front_bumpers=sample.front_bumpers if sample is not None else 0,
            rear_bumpers=sample.rear_bumpers if sample is not None else 0,
        )
        # With link-delay emulation the reply goes out link_delay_ns later, from the delay line.
        reply_after(
            query,
            keys.state(self.options.fleet, self.options.robot_id),
            encode(state),
            self.options.link_delay_ns,
        )

    # ------------------------------------------------------------------ tick loop

    def _tick_loop(self) -> None:
        period_ns = int(_NS / self.options.output_rate_hz)
        status_every_ns = int(_NS / self.options.status_rate_hz)
        next_ns = time.monotonic_ns()
        next_status_ns = next_ns
        while not self._stop.is_set():
            now = time.monotonic_ns()
            try:
                self._tick(now)
            except Exception:  # this loop is the command timeout: it must live on
                log.exception("robot %d: tick failed: stopping the robot", self.options.robot_id)
                self.gate.clear_command()
                with self._tx_lock:
                    self._send_locked((0.0, 0.0))
            if now >= next_status_ns:
                self._publish_status(now)
                next_status_ns = now + status_every_ns
            if now >= next_ns:
                # After a stall, skip the missed ticks instead of bursting to catch up.
                next_ns = max(next_ns + period_ns, time.monotonic_ns())
            wake_ns = self.gate.wake_ns(now, next_ns)
            # A command accepted meanwhile that expires sooner wakes the loop (_apply).
            self._tick_wake_ns = wake_ns
            self._tick_wake.wait(max(0, wake_ns - time.monotonic_ns()) / _NS)
            self._tick_wake.clear()

    def _tick(self, now_ns: int) -> None:
        client = self._client
        self._beat(now_ns)
        handovers = self.watch.handovers
        self._arbitrate()
        # A handover's own time is not a stall of the loop; a freeze meanwhile is.
        self._beat(time.monotonic_ns(), check=self.watch.handovers == handovers)
        if not client.connected:
            return
        with self._tx_lock:
            out = self.gate.output(now_ns)
            if out != self._last_sent:
                self._send_locked(out)
            # The keepalive resends the last motion: never after a freeze (checked on both
            # sides, as every write is).
            self._stop_after_freeze_locked()
            try:
                client.keepalive(now_ns)
            except AgentError as exc:
                log.debug("robot %d: keepalive not sent: %s", self.options.robot_id, exc)
            self._stop_after_freeze_locked()

    def _beat(self, now_ns: int, check: bool = True) -> None:
        """The tick loop's beat (the gate's freeze check). After a freeze (SIGSTOP, swap, a
        debugger) it stops the robot before anything else: until this beat the gate refused
        every command, whichever thread woke first."""
        with self._tx_lock:
            stalled_ns = self.gate.beat(now_ns, check=check)
            if stalled_ns:
                self._send_locked((0.0, 0.0))
        if stalled_ns and self._client.connected:
            self._note_stall(f"its loop did not run for {stalled_ns / _NS:.2f} s")

    def status(self, now_ns: int) -> RobotStatus:
        """The agent's status at ``now_ns`` (what goes out on ``keys.status`` at 2 Hz)."""
        return build_status(self.status_facts(now_ns))

    def status_facts(self, now_ns: int) -> StatusFacts:
        """What the status says at ``now_ns``, read from the agent's parts."""
        o, gate = self.options, self.gate
        with self._sample_lock:
            latest, sample = self._latest, self._latest_sample
        controller = self._controller
        link = self._link_facts()
        anchor = self.pose_keeper.anchor
        return StatusFacts(
            robot_id=o.robot_id,
            mode=o.mode,
            stamp_ns=now_ns,
            stopping=self._stop.is_set(),
            link=link,
            anchor=AnchorFacts(anchor.verified, anchor.why, anchor.source, anchor.jumps),
            latest=latest,
            sample=sample,
            report=controller.report() if controller is not None else None,
            goal=self.goals.get(o.robot_id),
            counters=gate.counters(),
            latency=self.latency.latency(),
            cycle=self.latency.cycle(),
            estopped=gate.estopped,
            moving=gate.output(now_ns) != (0.0, 0.0),
            last_command_age_s=gate.last_command_age_s(now_ns),
            limits=gate.limits,
            teleop_counts=gate.teleop_counts,
            allow_teleop=o.safety.allow_teleop,
            published=self.published,
            contacts=self.contacts,
            loop_stalls=self.loop_stalls,
            localization=self.pose_keeper.belief.source(now_ns),
            limits_source=self.limit_monitor.source,
            limit_shortfalls=self.limit_monitor.shortfalls,
            master_alive=self.watch.master_alive,
            stood_down=self.watch.stood_down,
            handovers=self.watch.handovers,
        )

    def _link_facts(self) -> LinkFacts:
        """The robot link's part of the status."""
        return LinkFacts(
            up=self.link_up,
            ever_connected=self._ever_connected,
            note=self._link_note,
            model_name=self._client.model_name,
            dropped_packets=self._client.packets_dropped + self._client.bad_sips,
            sip_bursts=self._client.sip_bursts,
            sips_superseded=self._client.sips_superseded,
        )

    def _publish_status(self, now_ns: int) -> None:
        if self._status_pub is None:
            return
        try:
            self._status_pub.put(self.status(now_ns))
        except zenoh.ZError as exc:
            # Keep the tick loop (and with it the command timeout) alive whatever Zenoh does.
            log.warning("robot %d: status not published: %s", self.options.robot_id, exc)


def run_agent(options: AgentOptions) -> int:
    """Run one agent until SIGINT or SIGTERM (from the main thread); the process exit code.

    Opens the Zenoh session in a ``with`` block, shuts down cleanly on either signal (robot
    stopped, motors disabled, link closed, latency summary written) and returns 130 after
    SIGINT, 143 after SIGTERM (0 when stopped otherwise). A signal while the router is still
    out of reach ends the process too.

    Raises:
        BusError: the Zenoh session could not be opened.
        Stopped: a signal came before the session was open.
    """
    with stop_on_signals() as stop, open_session(options.zenoh, stop=stop) as session:
        return stop.exit_code(Agent(options, session, stop=stop).run())
