"""The agent's state files: the robot's world pose, and the e-stop latch, kept on disk so that a
restart resumes from them.

Small JSON files per fleet and robot in the state directory: ``<fleet>-robot<id>.json`` (the
pose, :class:`PoseRecord`) and ``<fleet>-robot<id>-estop.json`` (the latch, :class:`LatchRecord`),
validated when read. The latch file is written atomically: the bytes go to a temporary file
beside it, which is flushed and fsynced, renamed over the old file, and the directory fsynced;
a crash at any point leaves either the old or the new file, never a torn one. The pose file of
a moving robot is rewritten at every sample, in place (one ``pwrite`` into the older of two
slots, each with a CRC: :class:`~fleet.schemas.records.SlotWriter`), and fsynced at most once
per ``state_write_s`` (:class:`PoseWriter`).

The default directory is ``$FLEET_STATE_DIR``, else ``$XDG_STATE_HOME/fleet``, else
``~/.local/state/fleet``. Reading, writing and paths are :mod:`fleet.schemas.records`'s.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from fleet.agent.errors import AgentError
from fleet.control.estop_latch import EStopLatch
from fleet.control.log_throttle import LogThrottle
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import Pose2D, wrap_angle
from fleet.schemas.records import (
    SlotWriter,
    default_state_dir,
    read_record,
    robot_file,
    write_record,
)

__all__ = [
    "LatchFile",
    "LatchRecord",
    "PoseRecord",
    "PoseWriter",
    "default_state_dir",
    "latch_path",
    "load_pose",
    "read_latch",
    "read_pose",
    "state_path",
    "write_latch",
    "write_pose",
]

log = logging.getLogger(__name__)

_NS = 1_000_000_000
# What a pose file may say of the robot's twist (m/s, rad/s): beyond any Pioneer's.
_MAX_V_M_S = 3.0
_MAX_OMEGA_RAD_S = 10.0


class _RobotRecord(BaseModel):
    """What every state file says first: whose it is (checked when it is read)."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    fleet: str
    robot_id: int = Field(ge=1, le=10_000)


class PoseRecord(_RobotRecord):
    """The robot's last world pose (m, m, rad) as its agent knew it.

    ``wall_ns`` is the writer's wall clock (``time.time_ns()``, ns since the epoch) and
    ``seq`` the sample it came from. ``v_m_s``, ``omega_rad_s``: the robot's twist in that
    sample, from which a crash restart predicts where the robot came to rest
    (:func:`fleet.control.braking.braking_pose`). ``clean_exit``: written by an agent stopped
    on purpose (a signal), after which the robot may be moved at will: a restart from it is no
    crash restart.
    """

    schema_name: ClassVar[str] = "fleet.AgentPose"
    schema_version: ClassVar[int] = 1

    x_m: float
    y_m: float
    theta_rad: float
    wall_ns: int = Field(ge=0)
    seq: int = Field(ge=0)
    v_m_s: float = Field(default=0.0, ge=-_MAX_V_M_S, le=_MAX_V_M_S)
    omega_rad_s: float = Field(default=0.0, ge=-_MAX_OMEGA_RAD_S, le=_MAX_OMEGA_RAD_S)
    clean_exit: bool = False


def state_path(state_dir: Path, fleet: str, robot_id: int) -> Path:
    """The pose file of ``robot_id`` of ``fleet`` in ``state_dir``."""
    return robot_file(state_dir, fleet, robot_id)


def latch_path(state_dir: Path, fleet: str, robot_id: int) -> Path:
    """The e-stop latch file of ``robot_id`` of ``fleet`` in ``state_dir``."""
    return robot_file(state_dir, fleet, robot_id, "-estop")


class LatchRecord(_RobotRecord):
    """The fleet's e-stop as this robot's agent last held it: ``engaged``, with the engage's
    ``reason``; ``wall_ns`` is the writer's wall clock (``time.time_ns()``)."""

    schema_name: ClassVar[str] = "fleet.AgentEStopLatch"
    schema_version: ClassVar[int] = 1

    engaged: bool
    reason: str = ""
    wall_ns: int = Field(ge=0)


R = TypeVar("R", PoseRecord, LatchRecord)


def write_pose(path: Path, record: PoseRecord, *, sync: bool = True) -> None:
    """Write ``record`` to ``path`` atomically (temporary file, fsync, rename, fsync dir; no
    fsync unless ``sync``: see :func:`~fleet.schemas.records.write_record`).

    Raises:
        AgentError: the directory cannot be made or the file cannot be written.
    """
    _write(path, record, "pose file", sync=sync)


def write_latch(path: Path, record: LatchRecord) -> None:
    """Write the e-stop latch ``record`` to ``path`` atomically, as :func:`write_pose`.

    Raises:
        AgentError: the directory cannot be made or the file cannot be written.
    """
    _write(path, record, "e-stop latch file")


def read_pose(path: Path, fleet: str, robot_id: int) -> PoseRecord | None:
    """The record in ``path``, None when there is no file.

    Raises:
        AgentError: the file cannot be read, is not a valid pose record, or belongs to
            another fleet or robot.
    """
    return _read(path, PoseRecord, fleet, robot_id, "pose file")


def read_latch(path: Path, fleet: str, robot_id: int) -> LatchRecord | None:
    """The e-stop latch in ``path``, None when there is no file.

    Raises:
        AgentError: as :func:`read_pose`.
    """
    return _read(path, LatchRecord, fleet, robot_id, "e-stop latch file")


def _write(path: Path, record: PoseRecord | LatchRecord, what: str, sync: bool = True) -> None:
    try:
        write_record(path, record, what, sync=sync)
    except SchemaError as exc:
        raise AgentError(str(exc)) from None


def _read(path: Path, model: type[R], fleet: str, robot_id: int, what: str) -> R | None:
    try:
        return read_record(path, model, fleet, robot_id, what)
    except SchemaError as exc:
        raise AgentError(str(exc)) from None


class LatchFile:
    """One robot's e-stop latch file: the latch its agent held when it went down, and the one it
    holds now (written by any thread).

    Args:
        path: the latch file (:func:`latch_path`).
        fleet, robot_id: whose latch it is.
        clock: the wall clock of ``wall_ns`` (ns since the epoch).
    """

    def __init__(
        self, path: Path, fleet: str, robot_id: int, clock: Callable[[], int] = time.time_ns
    ) -> None:
        self.path = path
        self._fleet = fleet
        self._robot_id = robot_id
        self._clock = clock
        self._lock = threading.Lock()

    def resume(self) -> LatchRecord | None:
        """The latch the file holds, None without a file; an unreadable file may have said
        "engaged", so it counts as engaged."""
        try:
            return read_latch(self.path, self._fleet, self._robot_id)
        except AgentError as exc:
            return LatchRecord(
                fleet=self._fleet,
                robot_id=self._robot_id,
                engaged=True,
                reason=f"unreadable latch file: {exc}",
                wall_ns=0,
            )

    def persist(self, latch: EStopLatch) -> None:
        """Write the latch as it holds now. Its state, not a message's, under a lock: of an
        engage and a release handled at once, the file ends as the latch does, whichever
        writes last.

        Raises:
            AgentError: the file cannot be written (the latch in memory still holds).
        """
        with self._lock:
            state = latch.state
            record = LatchRecord(
                fleet=self._fleet,
                robot_id=self._robot_id,
                engaged=state.engaged,
                reason=state.reason,
                wall_ns=self._clock(),
            )
            write_latch(self.path, record)


def load_pose(path: Path, fleet: str, robot_id: int) -> tuple[PoseRecord | None, str]:
    """(the pose file's record or None, why there is none usable: "" or the error, logged)."""
    try:
        record = read_pose(path, fleet, robot_id)
    except AgentError as exc:
        log.error("robot %d: pose file not used: %s", robot_id, exc)
        return None, f"pose file not used ({exc})"
    return record, ""


def _bounded(value: float, limit: float) -> float:
    """``value`` within +-``limit``; 0 for a non-finite one (a SIP never carries one)."""
    return min(max(value, -limit), limit) if math.isfinite(value) else 0.0


class PoseWriter:
    """Writes the robot's pose file when it moved (1 cm, 0.01 rad) in a new sample (``seq``),
    ``every_s`` passed, or on demand; times are arguments (monotonic ``now_ns``, wall
    ``wall_ns``). Thread-safe: the link thread writes at its samples, the state thread when
    the robot is still and for :meth:`flush`.

    A moving robot's file follows its samples (10 per second of robot time), not a wall-clock
    period: what moved since the last write is what a crash restart cannot know, and a wall
    period is several samples of motion at a time scale above 1 or on a loaded box. Each write
    is one ``pwrite`` into the file's older slot (:class:`~fleet.schemas.records.SlotWriter`:
    no JSON file renamed into place per sample, no fsync on the writer's thread). The writes
    are made durable by :meth:`flush` at most ``every_s`` after the last durable one, and at
    once by a forced write: a restarted agent reads the newest slot, a rebooted machine one at
    most ``every_s`` old (or, rarely, none: the robot then waits for an operator).

    Args:
        path: the pose file.
        fleet, robot_id: whose pose it is.
        every_s: longest interval between writes, and between durable writes (s).
    """

    def __init__(self, path: Path, fleet: str, robot_id: int, every_s: float) -> None:
        self.path = path
        self._fleet = fleet
        self._robot_id = robot_id
        self._every_ns = int(every_s * _NS)
        self._file = SlotWriter(path, "pose file")
        self._lock = threading.Lock()
        # (pose, sample seq, now_ns) of the last write.
        self._written: tuple[Pose2D, int, int] | None = None
        self._synced_ns: int | None = None
        self._unsynced = False
        self._closed = False
        self._failures = LogThrottle(period_s=60.0)

    def due(self, pose: Pose2D, seq: int, now_ns: int) -> bool:
        """Whether ``pose`` of sample ``seq`` at ``now_ns`` should be written."""
        last = self._written
        if last is None or self._timed(now_ns):
            return True
        (lx, ly, lth), last_seq, _at_ns = last
        moved = (
            math.hypot(pose[0] - lx, pose[1] - ly) >= 0.01 or abs(wrap_angle(pose[2] - lth)) >= 0.01
        )
        return moved and seq != last_seq

    def _timed(self, now_ns: int) -> bool:
        """Whether ``every_s`` has passed since the last write (or there was none)."""
        last = self._written
        return last is None or now_ns - last[2] >= self._every_ns

    def save(
        self,
        pose: Pose2D,
        twist: tuple[float, float],
        seq: int,
        now_ns: int,
        wall_ns: int,
        *,
        force: bool,
        clean_exit: bool = False,
        timed_only: bool = False,
        last: bool = False,
    ) -> None:
        """Write ``pose`` and ``twist`` (m/s, rad/s; sample ``seq``) if :meth:`due` (only the
        ``every_s`` part with ``timed_only``: the state thread's writes, so that it never
        writes a sample's pose the link thread is still making) or ``force``; never a sample
        older than the last written, unless forced. A forced write is made durable at once.
        ``last``: the agent's final write (``clean_exit``: before a requested stop): the file
        is closed and every later write refused, so that nothing overwrites it. A failed write
        is logged."""
        with self._lock:
            if self._closed:
                return
            if not force:
                written = self._written
                if written is not None and seq < written[1]:
                    return
                if not (self._timed(now_ns) if timed_only else self.due(pose, seq, now_ns)):
                    return
            record = PoseRecord(
                fleet=self._fleet,
                robot_id=self._robot_id,
                x_m=pose[0],
                y_m=pose[1],
                theta_rad=pose[2],
                wall_ns=wall_ns,
                seq=seq,
                v_m_s=_bounded(twist[0], _MAX_V_M_S),
                omega_rad_s=_bounded(twist[1], _MAX_OMEGA_RAD_S),
                clean_exit=clean_exit,
            )
            try:
                durable = self._file.write(record)
            except SchemaError as exc:
                self._warn(str(exc))
                durable = None
            if durable is not None:
                self._written = (pose, seq, now_ns)
                if durable:
                    self._synced_ns, self._unsynced = now_ns, False
                elif force:
                    self._sync_locked(now_ns)
                else:
                    self._unsynced = True
            if last:
                self._file.close()
                self._closed = True

    def flush(self, now_ns: int) -> None:
        """Make the writes durable if ``every_s`` passed since the last durable one. The fsync
        runs outside the writer's lock (on a duplicate descriptor): an fsync of 100 ms on a
        slow disk must not hold up the link thread's next write."""
        with self._lock:
            if self._closed or not self._unsynced:
                return
            if self._synced_ns is not None and now_ns - self._synced_ns < self._every_ns:
                return
            fd = self._file.sync_handle()
            if fd is None:
                return
            self._unsynced = False
        try:
            self._file.sync_fd(fd)
        except SchemaError as exc:
            with self._lock:
                self._warn(str(exc))
                # Lost writes are not reported twice: lay the file out anew at the next write.
                self._file.close()
                self._unsynced = True
            return
        with self._lock:
            self._synced_ns = now_ns

    def close(self) -> None:
        """Close the file and refuse every later write."""
        with self._lock:
            self._file.close()
            self._closed = True

    def _warn(self, why: str) -> None:
        """A failed write or sync, logged once a minute at most (it may fail at every sample)."""
        count = self._failures.hit("pose file")
        if count is not None:
            log.warning("robot %d: %s (%d such since the last line)", self._robot_id, why, count)

    def _sync_locked(self, now_ns: int) -> None:
        try:
            self._file.sync()
        except SchemaError as exc:
            self._warn(str(exc))
            self._unsynced = True
            return
        self._synced_ns = now_ns
        self._unsynced = False
