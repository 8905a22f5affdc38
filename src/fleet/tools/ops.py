"""Operator tools on the fleet's Zenoh key space: echo, drive, status, e-stop.

Each tool takes an open Zenoh session (the CLI opens it in a ``with`` block) and an output
stream, so tests can run them in-process. Times in s at the interface, ns inside.
"""

from __future__ import annotations

import json
import math
import os
import queue
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any, TextIO, cast

import zenoh

from fleet.bus.session import DropCounter, subscribe_typed
from fleet.schemas import keys
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    Goal,
    Message,
    Pose,
    RobotStatus,
    VelocityCommand,
    decode_any,
    encode,
)
from fleet.signals import poll_until
from fleet.tools.watch import StatusWatch, alive_robots

__all__ = [
    "ROW_COLUMNS",
    "DriveResult",
    "FleetWatch",
    "RobotRow",
    "TeleopPlan",
    "collect_status",
    "drive",
    "echo",
    "echo_line",
    "format_status",
    "row_cells",
    "teleop_command",
    "teleop_publisher",
    "teleop_sender",
]

_NS = 1_000_000_000
# How long a tool waits for its publisher to find a subscriber before sending anyway (s).
_MATCH_WAIT_S = 2.0
_ECHO_QUEUE = 10_000
# collect_status waits for each robot in slices of this (s), so that a stop is seen within one.
_STOP_SLICE_S = 0.1


def echo_line(key: str, payload: bytes) -> str:
    """One JSON line for a sample: ``{"key", "schema", ...fields}`` or ``{"key", "error"}``."""
    try:
        msg: Message = decode_any(payload)
    except SchemaError as exc:
        return json.dumps({"key": key, "error": str(exc), "bytes": len(payload)})
    body: dict[str, Any] = {"key": key, "schema": msg.schema_name}
    body.update(msg.model_dump(mode="json"))
    return json.dumps(body)


def echo(
    session: zenoh.Session,
    keyexpr: str,
    out: TextIO,
    *,
    count: int | None = None,
    duration_s: float | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Print every sample under ``keyexpr`` as a JSON line until ``count`` lines, ``duration_s``
    (s) or ``stop``; returns the number of lines printed.

    Samples are queued by the Zenoh callback and printed here, so a slow terminal never blocks
    Zenoh; beyond 10,000 queued samples new ones are dropped.
    """
    pending: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=_ECHO_QUEUE)

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            pending.put_nowait((str(sample.key_expr), sample.payload.to_bytes()))
        except queue.Full:
            return

    stop = stop or threading.Event()
    deadline = None if duration_s is None else time.monotonic_ns() + int(duration_s * _NS)
    printed = 0
    sub = session.declare_subscriber(keyexpr, on_sample)
    try:
        while not stop.is_set() and (count is None or printed < count):
            if deadline is not None and time.monotonic_ns() >= deadline:
                break
            try:
                key, payload = pending.get(timeout=0.1)
            except queue.Empty:
                continue
            print(echo_line(key, payload), file=out, flush=True)
            printed += 1
    finally:
        sub.undeclare()
    return printed


def _wait_matching(pub: zenoh.Publisher, timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` (s) for a subscriber, so the first messages are not lost."""

    def matched() -> bool:
        # zenoh-python's stub says bool; 1.x returns a MatchingStatus (what the code reads).
        status = cast(zenoh.MatchingStatus, pub.matching_status)
        return status.matching

    return poll_until(matched, timeout_s)


@dataclass(frozen=True)
class DriveResult:
    """What ``fleet drive`` achieved.

    Attributes:
        sent: teleop commands published.
        accepted: how many the agent accepted (from its status counters), -1 if unknown.
        error: why it failed (None on success): no live agent, teleop off, none accepted.
    """

    sent: int
    accepted: int
    error: str | None

    @property
    def ok(self) -> bool:
        """True when the agent accepted the commands."""
        return self.error is None


@dataclass(frozen=True)
class TeleopPlan:
    """What ``fleet drive`` sends: (``v_m_s``, ``omega_rad_s``) at ``rate_hz`` for
    ``duration_s`` (s), each command valid for ``valid_s`` (s), then zero commands."""

    v_m_s: float
    omega_rad_s: float
    duration_s: float
    rate_hz: float = 10.0
    valid_s: float = 0.5


def drive(
    session: zenoh.Session,
    fleet: str,
    robot_id: int,
    plan: TeleopPlan,
    *,
    stop: threading.Event | None = None,
    wait_s: float = 2.0,
) -> DriveResult:
    """Teleoperate ``robot_id`` as ``plan`` says and tell whether its agent accepted it.

    First the robot must have a live agent (liveliness token, waited for ``wait_s`` s) whose
    status says it allows teleop; then the commands go out, each stamped with this process
    as sender, the wall-clock time of sending and the plan's validity; last, a status
    received after the final command must show teleop commands accepted.
    """
    stop = stop or threading.Event()
    watch = StatusWatch(session, fleet, robot_id)
    try:
        if robot_id not in alive_robots(session, fleet, wait_s):
            return DriveResult(0, -1, f"robot {robot_id}: no live agent")
        before = watch.wait(robot_id, 0, max(wait_s, 1.5))
        if before is not None and not before.allow_teleop:
            return DriveResult(
                0, -1, f"robot {robot_id}: its agent rejects teleop; start it with --allow-teleop"
            )
        sent = _send_teleop(session, fleet, robot_id, plan, stop)
        done_ns = time.monotonic_ns()
        after = watch.wait(robot_id, done_ns, max(wait_s, 1.5))
    finally:
        watch.close()
    if after is None:
        return DriveResult(sent, -1, f"robot {robot_id}: no status from its agent after driving")
    accepted = after.teleop_accepted - (before.teleop_accepted if before is not None else 0)
    if accepted <= 0:
        rejected = after.teleop_rejected - (before.teleop_rejected if before is not None else 0)
        why = " (it is e-stopped)" if after.estopped else ""
        if not after.allow_teleop:
            return DriveResult(
                sent, 0, f"robot {robot_id}: its agent rejects teleop; start it with --allow-teleop"
            )
        return DriveResult(
            sent,
            0,
            f"robot {robot_id}: its agent accepted none of {sent} teleop "
            f"commands ({rejected} rejected){why}",
        )
    return DriveResult(sent, accepted, None)


def teleop_sender(tool: str) -> str:
    """The sender a teleop command names: ``tool@host:pid`` (at most 100 characters)."""
    return f"{tool}@{socket.gethostname()}:{os.getpid()}"[:100]


def teleop_publisher(session: zenoh.Session, fleet: str, robot_id: int) -> zenoh.Publisher:
    """The publisher of teleop commands to ``robot_id``: express, real-time, never dropped."""
    return session.declare_publisher(
        keys.teleop(fleet, robot_id),
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.REAL_TIME,
    )


def teleop_command(
    robot_id: int, v_m_s: float, omega_rad_s: float, seq: int, *, sender: str, valid_s: float
) -> bytes:
    """One encoded teleop ``VelocityCommand``, stamped with the wall clock now and valid for
    ``valid_s`` (s) from then (the agent drops it after)."""
    return encode(
        VelocityCommand(
            robot_id=robot_id,
            v_m_s=v_m_s,
            omega_rad_s=omega_rad_s,
            answers_seq=seq,
            answers_stamp_ns=0,
            source="teleop",
            sender=sender,
            sent_ns=time.time_ns(),
            valid_s=valid_s,
        )
    )


def _send_teleop(
    session: zenoh.Session, fleet: str, robot_id: int, plan: TeleopPlan, stop: threading.Event
) -> int:
    """Publish the teleop commands and the final zeros; the number sent."""
    pub = teleop_publisher(session, fleet, robot_id)
    sender = teleop_sender("drive")

    def command(v: float, w: float, seq: int) -> bytes:
        return teleop_command(robot_id, v, w, seq, sender=sender, valid_s=plan.valid_s)

    sent = 0
    try:
        _wait_matching(pub, _MATCH_WAIT_S)
        period_ns = int(_NS / plan.rate_hz)
        start = time.monotonic_ns()
        end = start + int(plan.duration_s * _NS)
        for k in range(int(plan.duration_s * plan.rate_hz) + 1):
            tick = start + k * period_ns
            if tick >= end or stop.is_set():
                break
            stop.wait(max(0.0, (tick - time.monotonic_ns()) / _NS))
            pub.put(command(plan.v_m_s, plan.omega_rad_s, k))
            sent += 1
        # The stop is sent a few times: it is the one command that must land.
        for k in range(3):
            pub.put(command(0.0, 0.0, sent + k))
            sent += 1
            time.sleep(0.02)
    finally:
        pub.undeclare()
    return sent


@dataclass(frozen=True)
class RobotRow:
    """One robot: its id and its latest status (None if none arrived while collecting); for
    ``fleet console`` also its newest goal and pose, and whether its token is still there."""

    robot_id: int
    status: RobotStatus | None
    goal: Goal | None = None
    pose: Pose | None = None
    alive: bool = True


def collect_status(
    session: zenoh.Session,
    fleet: str,
    wait_s: float = 1.0,
    stop: threading.Event | None = None,
) -> list[RobotRow]:
    """Live robots (liveliness tokens) and their newest status, collected over ``wait_s`` (s).

    It returns early once every live robot has sent a status (they come at 2 Hz), and within
    ``_STOP_SLICE_S`` of ``stop`` (with what it has).
    """
    watch = StatusWatch(session, fleet)
    try:
        deadline = time.monotonic_ns() + int(wait_s * _NS)
        # Asked again until the window closes: on a loaded machine the first query can go out
        # before the routes to every agent are in place and come back empty.
        alive = alive_robots(session, fleet, wait_s, stop)
        for rid in sorted(alive):
            # In slices, so that a stop is seen; bounded by the deadline.
            for _ in range(int(wait_s / _STOP_SLICE_S) + 1):
                left_s = (deadline - time.monotonic_ns()) / _NS
                if (stop is not None and stop.is_set()) or left_s <= 0:
                    break
                if watch.wait(rid, 0, min(left_s, _STOP_SLICE_S)) is not None:
                    break
    finally:
        watch.close()
    return [RobotRow(rid, watch.newest(rid)) for rid in sorted(alive)]


_NO_STATUS = "alive, no status yet"


def _latency(s: RobotStatus) -> str:
    return f"p50 {s.latency_p50_ms:.2f} ms p99 {s.latency_p99_ms:.2f} ms"


def format_status(row: RobotRow) -> str:
    """One human line for a live robot (``fleet status``): model, mode, phase, link, then
    controller, goal, distance to it, reached, pose and its source (UNVERIFIED: the agent does
    not drive until ``fleet pose``), e-stop, effective limits, commands, latency, drops."""
    s = row.status
    if s is None:
        return f"robot {row.robot_id}: {_NO_STATUS}"
    link = "link up" if s.link_up else "LINK DOWN"
    age = "none" if s.last_command_age_s < 0 else f"{s.last_command_age_s:.2f} s"
    goal = f"({s.goal_x_m:.2f}, {s.goal_y_m:.2f}) m" if s.has_goal else "-"
    dist = f"{s.distance_to_goal_m:.2f} m" if s.distance_to_goal_m >= 0 else "-"
    source = (s.pose_source or "-") + ("" if s.pose_verified else " UNVERIFIED")
    if s.pose_jumps:
        source += f" ({s.pose_jumps} jumps)"
    limits = f"{s.max_v_m_s:.2f} m/s {s.max_omega_rad_s:.2f} rad/s"
    if s.limits_source:
        limits += f" ({s.limits_source}" + (
            f", lowered {s.limit_shortfalls}x)" if s.limit_shortfalls else ")"
        )
    controller = _CONTROLLER[s.controller] + ("+teleop" if s.allow_teleop else "")
    fields = (
        f"controller {controller}",
        f"goal {goal}",
        f"dist {dist}",
        f"reached {'yes' if s.reached else 'no'}",
        f"pose ({s.x_m:.3f}, {s.y_m:.3f}) m {s.theta_rad:.3f} rad",
        f"pose source {source}",
        f"e-stop {'ENGAGED' if s.estopped else '-'}",
        f"limits {limits}",
        f"last cmd {age}",
        f"latency {_latency(s)}",
        f"accepted {s.commands_accepted} rejected {s.commands_rejected}",
        f"dropped {s.dropped_invalid} invalid {s.dropped_packets} packets",
    )
    head = f"robot {s.robot_id}: {s.model} {s.mode} {s.phase.value} {link}"
    line = head + (" ESTOPPED" if s.estopped else "") + " | " + " | ".join(fields)
    return line + (f" | {s.note}" if s.note else "")


# fleet console's table: one cell per column of a row (row_cells).
ROW_COLUMNS = (
    "robot",
    "controller",
    "phase",
    "goal (m)",
    "to goal (m)",
    "pose source",
    "e-stop",
    "latency",
)
# RobotStatus.controller as an operator says it: the agent's own controller is "agent".
_CONTROLLER = {"master": "master", "local": "agent", "none": "none"}


def row_cells(row: RobotRow) -> tuple[str, ...]:
    """The cells of ``row`` under :data:`ROW_COLUMNS` (``fleet console``), "-" where unknown.

    Controller: who commands the robot (RobotStatus.controller: master, agent, none), with
    "+teleop" when its agent accepts teleop; distance to goal from the newest pose (else the
    status's); a robot whose token went is "gone" in the phase column.
    """
    s, g = row.status, row.goal
    goal = "-" if g is None else f"({g.x_m:.2f}, {g.y_m:.2f}){' reached' if g.reached else ''}"
    if s is None:
        phase = _NO_STATUS if row.alive else "gone"
        return (str(row.robot_id), "-", phase, goal, "-", "-", "-", "-")
    at = (row.pose.x_m, row.pose.y_m) if row.pose is not None else (s.x_m, s.y_m)
    to_goal = "-" if g is None else f"{math.dist(at, (g.x_m, g.y_m)):.2f}"
    source = (s.pose_source or "-") + ("" if s.pose_verified else " UNVERIFIED")
    controller = _CONTROLLER[s.controller] + ("+teleop" if s.allow_teleop else "")
    phase = s.phase.value + ("" if s.link_up else " LINK DOWN")
    return (
        str(row.robot_id),
        controller,
        phase if row.alive else f"gone (was {phase})",
        goal,
        to_goal,
        source,
        "ENGAGED" if s.estopped else "-",
        _latency(s),
    )


class FleetWatch:
    """Every robot of a fleet, live (``fleet console``): liveliness tokens (with history), the
    newest status, goal and pose of each; :meth:`rows` in robot order. Payloads that do not
    decode are dropped and counted (logged once per key)."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self._lock = threading.Lock()
        self._alive: set[int] = set()
        self._seen: set[int] = set()
        self._goals: dict[int, Goal] = {}
        self._poses: dict[int, Pose] = {}
        self.drops = DropCounter()
        self.statuses = StatusWatch(session, fleet)
        self._subs = [
            subscribe_typed(
                session, keys.all_robots(fleet, "goal"), Goal, self._on_goal, self.drops
            ),
            subscribe_typed(
                session, keys.all_robots(fleet, "pose"), Pose, self._on_pose, self.drops
            ),
            session.liveliness().declare_subscriber(
                keys.alive_robots(fleet), self._on_token, history=True
            ),
        ]

    def _on_goal(self, msg: Goal, _key: str) -> None:
        with self._lock:
            self._goals[msg.robot_id] = msg

    def _on_pose(self, msg: Pose, _key: str) -> None:
        with self._lock:
            self._poses[msg.robot_id] = msg

    def _on_token(self, sample: zenoh.Sample) -> None:
        rid = keys.robot_id_from_key(str(sample.key_expr))
        if rid is None:
            return
        with self._lock:
            self._seen.add(rid)
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(rid)
            else:
                self._alive.discard(rid)

    def rows(self) -> list[RobotRow]:
        """One row per robot seen (token or status), in id order."""
        statuses = {rid: st for rid, (st, _at) in self.statuses.latest.items()}
        with self._lock:
            ids = sorted(self._seen | set(statuses))
            return [
                RobotRow(
                    rid,
                    statuses.get(rid),
                    self._goals.get(rid),
                    self._poses.get(rid),
                    rid in self._alive,
                )
                for rid in ids
            ]

    def close(self) -> None:
        """Stop listening."""
        for sub in self._subs:
            sub.undeclare()
        self.statuses.close()
