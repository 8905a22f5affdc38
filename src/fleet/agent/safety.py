"""The agent's safety gate: which velocity commands may move the robot, and for how long.

A pure, thread-safe class with no Zenoh and no robot link, so every rule is unit tested alone:

- payloads that fail to decode are dropped and counted (``dropped_invalid``), never obeyed;
- commands are clamped to the robot's speed limits (the model's, lowered to what the robot's
  CONFIG reports: :meth:`SafetyGate.set_limits`);
- a command answering a sample older than ``command_timeout_s`` on the agent's monotonic clock is
  stale and rejected; so is one that claims to answer a sample from the future;
- sources: centralized/sequential accept ``master`` (and ``teleop`` with ``allow_teleop``);
  decentralized accepts ``agent`` from the in-process controller only (and ``teleop`` with
  ``allow_teleop``); ``agent`` from the wire is always rejected, so no other process can pose as
  the robot's own controller;
- teleop commands answer no sample (``answers_stamp_ns = 0``); they carry the sender's wall-clock
  stamp ``sent_ns`` and a validity ``valid_s``: one older than ``min(valid_s,
  command_timeout_s)`` on arrival (agent's wall clock; laptops keep NTP time) is expired and
  dropped, one without a stamp too; an accepted one holds until that validity ends;
- while the robot reports a contact (stall or bumper, :meth:`SafetyGate.set_contact`) the
  output is zero and commands are rejected;
- with no fresh accepted command the output is zero (stop);
- an engaged e-stop rejects everything and outputs zero until it is released;
- after a freeze of the agent (its tick loop, :meth:`SafetyGate.beat`, silent for longer than
  the command timeout: SIGSTOP, swap, a debugger) the first output is a stop, whichever thread
  wakes first: a command arriving before the tick loop has beaten again is rejected
  (``frozen``) and drops the command in force, so that :meth:`SafetyGate.output` is zero. The
  agent checks :meth:`SafetyGate.frozen` before and after each write: a freeze that falls
  between the check and the write lets out that one write (decided before the freeze), and
  the stop follows it at once.
- so does an unverified pose (:meth:`SafetyGate.set_pose_verified`): the agent does not know
  where the robot is, so nothing may drive it until an operator confirms or sets the pose.

All times are integer nanoseconds of the agent's monotonic clock (``time.monotonic_ns``).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

from fleet.control.models import RobotLimits, RobotModel
from fleet.schemas.config import SafetyConfig
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import VelocityCommand, decode

__all__ = [
    "GateCounters",
    "GateDecision",
    "Mode",
    "Rejection",
    "SafetyGate",
    "allowed_sources",
]

log = logging.getLogger(__name__)

Mode = Literal["centralized", "sequential", "decentralized"]


class Rejection(StrEnum):
    """Why a decoded command was not accepted."""

    STALE = "stale"
    FUTURE = "future"
    SOURCE = "source"
    WRONG_ROBOT = "wrong_robot"
    ESTOPPED = "estopped"
    EXPIRED = "expired"
    CONTACT = "contact"
    FROZEN = "frozen"
    POSE_UNVERIFIED = "pose_unverified"


# A teleop stamp this far ahead of the agent's wall clock (ns) is from the future.
_CLOCK_TOLERANCE_NS = 1_000_000_000


@dataclass(frozen=True)
class GateDecision:
    """The gate's answer to one command.

    Attributes:
        accepted: the command is now the one the robot follows.
        reason: why it was rejected (None when accepted).
        v_m_s, omega_rad_s: the clamped command (m/s, rad/s); 0 when rejected.
        age_ns: ``now - answers_stamp_ns`` (ns) for sample-answering sources, None for teleop.
        source: the command's source ("master", "agent", "teleop").
    """

    accepted: bool
    reason: Rejection | None
    v_m_s: float = 0.0
    omega_rad_s: float = 0.0
    age_ns: int | None = None
    source: str | None = None


@dataclass(frozen=True)
class GateCounters:
    """Totals since the gate was made; ``rejected_by`` maps each :class:`Rejection` to a count."""

    accepted: int
    rejected: int
    dropped_invalid: int
    rejected_by: dict[str, int]


def allowed_sources(mode: Mode, allow_teleop: bool) -> frozenset[str]:
    """Command sources accepted in ``mode`` (``agent`` only ever from the in-process controller)."""
    base = {"agent"} if mode == "decentralized" else {"master"}
    if allow_teleop:
        base.add("teleop")
    return frozenset(base)


@dataclass(frozen=True)
class _Active:
    v_m_s: float
    omega_rad_s: float
    arrived_ns: int
    deadline_ns: int


class SafetyGate:
    """Validates, clamps and times out velocity commands for one robot; holds the e-stop.

    Args:
        robot_id: the robot this agent drives; commands for another id are rejected.
        model: limits used to clamp commands.
        mode: fleet mode, which decides the accepted sources.
        safety: command timeout (s) and whether teleop is allowed.
    """

    def __init__(self, robot_id: int, model: RobotModel, mode: Mode, safety: SafetyConfig) -> None:
        self.robot_id = robot_id
        self.mode: Mode = mode
        self.timeout_ns = int(safety.command_timeout_s * 1e9)
        self._allow_teleop = safety.allow_teleop
        self.sources = allowed_sources(mode, safety.allow_teleop)
        self._model = model
        self._limits = model.limits
        self._contact = False
        self._teleop_accepted = 0
        self._teleop_rejected = 0
        self._lock = threading.Lock()
        self._active: _Active | None = None
        self._last_accept_ns: int | None = None
        self._estopped = False
        self._pose_verified = True
        self._accepted = 0
        self._dropped_invalid = 0
        self._rejected_by: dict[str, int] = {r.value: 0 for r in Rejection}
        self._logged_sources: set[str] = set()
        self._beat_ns: int | None = None  # the tick loop's last beat

    @property
    def model(self) -> RobotModel:
        """The model whose limits clamp commands."""
        return self._model

    def set_model(self, model: RobotModel) -> None:
        """Clamp to ``model`` from now on (the link reports the real model when it connects).

        Drops the active command, which was clamped to the previous model's limits.
        """
        with self._lock:
            self._model = model
            self._limits = model.limits
            self._active = None

    @property
    def limits(self) -> RobotLimits:
        """The speed limits (m/s, rad/s) commands are clamped to."""
        return self._limits

    def set_limits(self, limits: RobotLimits) -> None:
        """Clamp to ``limits`` tightened by the model's from now on (the robot's CONFIG)."""
        with self._lock:
            self._limits = self._model.limits.tighter(limits)
            self._active = None

    def lower_limits(self, limits: RobotLimits) -> None:
        """Clamp to ``limits`` (tightened by the current ones: never raised) from now on, the
        command in force included: measured limits lowered while the robot drives
        (:class:`~fleet.agent.limit_monitor.LimitMonitor`) need not stop it."""
        with self._lock:
            self._limits = self._limits.tighter(limits)
            active = self._active
            if active is not None:
                v, w = self._limits.clamp(active.v_m_s, active.omega_rad_s)
                self._active = _Active(v, w, active.arrived_ns, active.deadline_ns)

    def beat(self, now_ns: int, *, check: bool = True) -> int:
        """The agent's tick loop is alive at ``now_ns``. With ``check``: the gap (ns) since the
        previous beat when it exceeded the command timeout (a freeze: the command in force
        is dropped, so the output is a stop), else 0. ``check=False`` only moves the beat on
        (time the loop spent on purpose, a handover, is no freeze)."""
        with self._lock:
            last = self._beat_ns
            self._beat_ns = now_ns
            gap_ns = now_ns - last if last is not None else 0
            if not check or gap_ns <= self.timeout_ns:
                return 0
            self._active = None
            return gap_ns

    def frozen(self, now_ns: int) -> bool:
        """True when the tick loop has not beaten for longer than the command timeout at
        ``now_ns`` (the agent froze and has not ticked since); the command in force is then
        dropped. Checked just before a write, so that a command decided before a freeze does
        not go out after it, and just after, for a freeze between that check and the write."""
        with self._lock:
            return self._frozen_locked(now_ns)

    def _frozen_locked(self, now_ns: int) -> bool:
        if self._beat_ns is None or now_ns - self._beat_ns <= self.timeout_ns:
            return False
        self._active = None
        return True

    @property
    def in_contact(self) -> bool:
        """True while the robot reports a stall or a bumper."""
        return self._contact

    def set_contact(self, contact: bool) -> bool:
        """The robot reports a contact (stall or bumper) or no longer; True on a new contact.

        A new contact drops the active command: the robot stops and moves again only on a
        command accepted after the contact has cleared.
        """
        with self._lock:
            rising = contact and not self._contact
            self._contact = contact
            if contact:
                self._active = None
        return rising

    @property
    def teleop_counts(self) -> tuple[int, int]:
        """(accepted, rejected) teleop commands so far."""
        return self._teleop_accepted, self._teleop_rejected

    @property
    def estopped(self) -> bool:
        """True while an e-stop is held."""
        return self._estopped

    def drop_invalid(self, source: str, reason: str) -> None:
        """Count one undecodable payload from ``source``; log the reason once per source."""
        with self._lock:
            self._dropped_invalid += 1
            first = source not in self._logged_sources
            self._logged_sources.add(source)
        if first:
            log.warning("dropped invalid payload on %s: %s", source, reason)

    def submit_payload(
        self, data: bytes, now_ns: int, source: str, wall_ns: int | None = None
    ) -> GateDecision | None:
        """Decode a ``cmd_vel`` payload and :meth:`submit` it; None when it did not decode."""
        try:
            cmd = decode(data, VelocityCommand)
        except SchemaError as exc:
            self.drop_invalid(source, str(exc))
            return None
        return self.submit(cmd, now_ns, wall_ns=wall_ns)

    def submit(
        self,
        cmd: VelocityCommand,
        now_ns: int,
        *,
        local: bool = False,
        wall_ns: int | None = None,
    ) -> GateDecision:
        """Judge ``cmd`` arriving at ``now_ns``; ``local`` marks the in-process controller.

        ``wall_ns`` is the agent's wall clock (``time.time_ns()``, the default) against which
        teleop stamps are checked.
        """
        wall = time.time_ns() if wall_ns is None else wall_ns
        reason, age_ns = self._judge(cmd, now_ns, local)
        teleop_left_ns = 0
        if reason is None and cmd.source == "teleop":
            reason, teleop_left_ns = self._judge_teleop(cmd, wall)
        with self._lock:
            if reason is None and (
                cmd.source not in self.sources or local != (cmd.source == "agent")
            ):
                # Again under the lock: a failover switch (set_local) racing this command wins,
                # so the controller handing over never leaves a command in force.
                reason = Rejection.SOURCE
            if reason is None and self._estopped:
                # Checked under the lock so that an e-stop racing this command always wins.
                reason = Rejection.ESTOPPED
            if reason is None and self._contact:
                reason = Rejection.CONTACT
            if reason is None and self._frozen_locked(now_ns):
                # The agent was frozen and its tick loop has not run since: stop first.
                reason = Rejection.FROZEN
            if reason is None and not self._pose_verified:
                reason = Rejection.POSE_UNVERIFIED
            if cmd.source == "teleop":
                if reason is None:
                    self._teleop_accepted += 1
                else:
                    self._teleop_rejected += 1
            if reason is not None:
                self._rejected_by[reason.value] += 1
                return GateDecision(False, reason, age_ns=age_ns, source=cmd.source)
            v, w = self._limits.clamp(cmd.v_m_s, cmd.omega_rad_s)
            if cmd.source == "teleop":
                deadline = now_ns + teleop_left_ns
            else:
                # Valid only while the sample it answers is fresh: at most timeout of blind driving.
                deadline = cmd.answers_stamp_ns + self.timeout_ns
            self._active = _Active(v, w, now_ns, deadline)
            self._last_accept_ns = now_ns
            self._accepted += 1
        return GateDecision(True, None, v, w, age_ns, source=cmd.source)

    def _judge_teleop(self, cmd: VelocityCommand, wall_ns: int) -> tuple[Rejection | None, int]:
        """(reason, ns of validity left) for a teleop command at the agent's wall time."""
        if cmd.sent_ns <= 0 or cmd.valid_s <= 0.0:
            return Rejection.EXPIRED, 0  # no stamp, no validity: nothing says it is fresh
        age_ns = wall_ns - cmd.sent_ns
        if age_ns < -_CLOCK_TOLERANCE_NS:
            return Rejection.FUTURE, 0
        valid_ns = min(int(cmd.valid_s * 1e9), self.timeout_ns)
        left_ns = valid_ns - max(age_ns, 0)
        if left_ns <= 0:
            return Rejection.EXPIRED, 0
        return None, left_ns

    def _judge(
        self, cmd: VelocityCommand, now_ns: int, local: bool
    ) -> tuple[Rejection | None, int | None]:
        if cmd.robot_id != self.robot_id:
            return Rejection.WRONG_ROBOT, None
        if cmd.source not in self.sources or local != (cmd.source == "agent"):
            return Rejection.SOURCE, None
        if cmd.source == "teleop":
            return None, None
        age_ns = now_ns - cmd.answers_stamp_ns
        if age_ns < 0:
            return Rejection.FUTURE, age_ns
        if age_ns > self.timeout_ns:
            return Rejection.STALE, age_ns
        return None, age_ns

    def output(self, now_ns: int) -> tuple[float, float]:
        """The velocity to send now (m/s, rad/s): the active command while fresh, else zero."""
        with self._lock:
            active = self._active
            if self._estopped or self._contact or not self._pose_verified or active is None:
                return 0.0, 0.0
            if now_ns >= active.deadline_ns:
                self._active = None
                return 0.0, 0.0
            return active.v_m_s, active.omega_rad_s

    def deadline_ns(self) -> int | None:
        """When the command in force expires (monotonic ns), None without one."""
        with self._lock:
            active = self._active
            return None if active is None else active.deadline_ns

    def wake_ns(self, now_ns: int, next_tick_ns: int) -> int:
        """When the agent's tick loop should wake next (monotonic ns): at its next tick, or
        sooner at the deadline of the command in force, so that the robot stops when the
        silence reaches the command timeout, not up to a tick later. A deadline at or before
        ``now_ns`` was this tick's to handle."""
        deadline_ns = self.deadline_ns()
        if deadline_ns is not None and now_ns < deadline_ns < next_tick_ns:
            return deadline_ns
        return next_tick_ns

    def commanding(self, now_ns: int) -> bool:
        """True while a fresh accepted command (possibly zero) is in force."""
        with self._lock:
            active = self._active
            return not self._estopped and active is not None and now_ns < active.deadline_ns

    def set_estop(self, engaged: bool) -> bool:
        """Engage or release the e-stop; True when the state changed.

        Engaging drops the active command, so release never resumes an old command: the robot
        moves again only after a new accepted one.
        """
        with self._lock:
            changed = engaged != self._estopped
            self._estopped = engaged
            if engaged:
                self._active = None
        return changed

    def set_pose_verified(self, verified: bool) -> None:
        """Whether the robot's pose is verified; unverified drops the active command, rejects
        every command and outputs zero."""
        with self._lock:
            self._pose_verified = verified
            if not verified:
                self._active = None

    @property
    def pose_verified(self) -> bool:
        """False while commands are rejected for an unverified pose."""
        return self._pose_verified

    def set_local(self, local: bool) -> None:
        """Accept the in-process controller (``local``, master failover) or the mode's own
        sources from now on.

        Drops the active command, so the controller handing over never commands the robot in
        the same cycle as the one taking over: the robot holds still until the new one's first
        accepted command.
        """
        with self._lock:
            mode: Mode = "decentralized" if local else self.mode
            self.sources = allowed_sources(mode, self._allow_teleop)
            self._active = None

    def clear_command(self) -> None:
        """Forget the active command (the link dropped: never resume motion from before)."""
        with self._lock:
            self._active = None

    def last_command_age_s(self, now_ns: int) -> float:
        """Seconds since the last accepted command, -1 when none yet."""
        last = self._last_accept_ns
        return -1.0 if last is None else max(0.0, (now_ns - last) / 1e9)

    def counters(self) -> GateCounters:
        """Accepted, rejected and dropped totals."""
        with self._lock:
            by = dict(self._rejected_by)
            return GateCounters(self._accepted, sum(by.values()), self._dropped_invalid, by)
