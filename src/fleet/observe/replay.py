"""``fleet replay``: a recording's sensor messages back on Zenoh, or its commands recomputed.

- :func:`replay` republishes every recorded pose, sonar scan and status (optionally one robot's)
  on ``fleet/<fleet>/<topic>`` at the recorded pace (log times) or ``time_scale`` x faster,
  holding the robots' recorded liveliness tokens, so that a master (or an agent's local controller
  fed by a test) runs against recorded inputs. Commands that come back on ``robot/*/cmd_vel`` are
  matched to the recorded ones by (robot, ``answers_seq``) and compared.
- :func:`check_inproc` (``--check``) runs the master's controller in process, no Zenoh: a
  :class:`~fleet.control.driver.DriverGroup` built from the attached scenario is fed the recorded
  poses and sonar scans in log-time order as the centralized master is (every pose to every
  driver, goals fixed from the first poses), and steps as the master did: once per recorded
  master's command, on the pose and sonar of the sample it answers, with the other robots'
  poses, ages and reached flags the command says the master's step held
  (``VelocityCommand.sightings``; :class:`_MasterSteps`). The recorder is another subscriber,
  whose arrival orders and times differ from the master's on a loaded box; recordings without
  sightings (older ones) are stepped on them, when both halves of a sample are in. It is a
  regression tool for the navigator: commands are compared with the recorded ones, largest
  difference reported, and apart those of each robot before the first of its samples the
  recording lacks (lost on the way to the recorder: a step that cannot be recomputed, after
  which the navigators may differ). Sequential recordings are compared the same way;
  decentralized ones are not supported. A recording it cannot check (decentralized, started
  mid-run, missing a robot's poses, sonar or commands) is refused with one line saying what is
  missing (:class:`ObserveError`).

Units: m/s and rad/s for the differences; times integer ns.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from pydantic import ValidationError

from fleet.bus import BusError, open_session
from fleet.control.driver import DriveResult, DriverGroup
from fleet.control.errors import ControlError
from fleet.control.neighbours import MAX_SIGHTING_AGE_S
from fleet.control.spec import fleet_spec
from fleet.control.values import PoseSample, SonarSample
from fleet.observe.errors import ObserveError
from fleet.observe.record import FLEET_METADATA, SCENARIO_ATTACHMENT
from fleet.observe.tap import Liveliness
from fleet.schemas import keys
from fleet.schemas.config import Scenario, ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.messages import (
    MESSAGE_TYPES,
    Message,
    Pose,
    RobotStatus,
    SonarScan,
    VelocityCommand,
    decode,
    encode,
)

__all__ = [
    "CheckResult",
    "Recorded",
    "Recording",
    "ReplayOptions",
    "ReplayReport",
    "check_inproc",
    "load_recording",
    "replay",
    "run_replay",
]

log = logging.getLogger(__name__)

_NS = 1_000_000_000
_REPLAYED = (Pose, SonarScan, RobotStatus)
_MAX_WAIT_S = 1.0  # a pause longer than this in the recording is waited out in slices
# A robot faster than this at its first recorded pose was driving already (m/s, rad/s): a run's
# robots stand still until the master's first command.
_AT_REST_M_S = 0.01
_AT_REST_RAD_S = 0.01
_FROM_START = (
    "--check needs a recording from the run's start (fleet run --record, or fleet record "
    "started before the agents)"
)


@dataclass(frozen=True)
class Recorded:
    """One recorded message: topic, log time (ns) and the validated model."""

    topic: str
    log_time_ns: int
    msg: Message


@dataclass(frozen=True)
class Recording:
    """A recording read back: metadata, the scenario if attached, messages in log-time order."""

    path: Path
    metadata: dict[str, str]
    scenario: Scenario | None
    messages: tuple[Recorded, ...]

    @property
    def fleet(self) -> str:
        """The recorded fleet's name ("default" if the file does not say)."""
        return self.metadata.get("fleet") or "default"


def load_recording(path: Path) -> Recording:
    """Read a ``fleet record`` MCAP file (JSON channels; scene channels skipped).

    Raises:
        ObserveError: the file cannot be read, or a message fails its model.
    """
    path = Path(path)
    models: dict[str, type[Message]] = {**MESSAGE_TYPES, Liveliness.schema_name: Liveliness}
    out: list[Recorded] = []
    try:
        with path.open("rb") as fh:
            reader = make_reader(fh)
            meta: dict[str, str] = {}
            for m in reader.iter_metadata():
                if m.name == FLEET_METADATA:
                    meta = dict(m.metadata)
            scenario = None
            for a in reader.iter_attachments():
                if a.name == SCENARIO_ATTACHMENT:
                    scenario = Scenario.model_validate_json(bytes(a.data))
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                cls = models.get(schema.name) if schema is not None else None
                if cls is None or channel.message_encoding != "json":
                    continue
                out.append(
                    Recorded(
                        channel.topic, int(message.log_time), cls.model_validate_json(message.data)
                    )
                )
    except (OSError, McapError, ValidationError, ValueError) as exc:
        raise ObserveError(f"{path}: cannot read recording: {type(exc).__name__}: {exc}") from None
    return Recording(path, meta, scenario, tuple(out))


@dataclass
class CheckResult:
    """Recomputed (or replayed-into) commands against the recorded ones.

    Attributes:
        recorded: recorded commands (one per robot and answered sample).
        computed: commands computed now.
        matched: commands in both.
        max_dv_m_s, max_domega_rad_s: largest absolute differences.
        worst: (robot id, answers_seq) of the largest speed difference, None if nothing matched.
        p99_dv_m_s, p99_domega_rad_s: 99th percentiles of the differences.
        gap: (robot id, sample seq) of the first master's step the recording cannot redo (its
            sample, a pose it sighted, or its command lost on the way to the recorder), after
            which that robot's recomputed navigator may differ from the master's (one missed
            step can flip a decision for dozens of samples). None: none.
        complete: matched commands of each robot recomputed before its first such step, on
            the master's whole history.
        complete_max_dv_m_s, complete_max_domega_rad_s: their largest differences.
    """

    recorded: int = 0
    computed: int = 0
    matched: int = 0
    max_dv_m_s: float = 0.0
    max_domega_rad_s: float = 0.0
    p99_dv_m_s: float = 0.0
    p99_domega_rad_s: float = 0.0
    worst: tuple[int, int] | None = None
    gap: tuple[int, int] | None = None
    complete: int = 0
    complete_max_dv_m_s: float = 0.0
    complete_max_domega_rad_s: float = 0.0
    dv: list[float] = field(default_factory=list, repr=False)
    domega: list[float] = field(default_factory=list, repr=False)

    @staticmethod
    def compare(
        recorded: dict[tuple[int, int], tuple[float, float]],
        computed: dict[tuple[int, int], tuple[float, float]],
        complete: frozenset[tuple[int, int]] | None = None,
        gap: tuple[int, int] | None = None,
    ) -> CheckResult:
        """Match by (robot id, answers_seq) and measure the differences; ``complete``: the
        computed ones recomputed before the recording's first ``gap`` (None: all)."""
        r = CheckResult(recorded=len(recorded), computed=len(computed), gap=gap)
        worst = -1.0
        for k in sorted(recorded.keys() & computed.keys()):
            (v0, w0), (v1, w1) = recorded[k], computed[k]
            dv, dw = abs(v1 - v0), abs(w1 - w0)
            r.dv.append(dv)
            r.domega.append(dw)
            if dv > worst:
                worst, r.worst = dv, k
            if complete is None or k in complete:
                r.complete += 1
                r.complete_max_dv_m_s = max(r.complete_max_dv_m_s, dv)
                r.complete_max_domega_rad_s = max(r.complete_max_domega_rad_s, dw)
        r.matched = len(r.dv)
        if r.dv:
            r.max_dv_m_s, r.max_domega_rad_s = max(r.dv), max(r.domega)
            r.p99_dv_m_s = sorted(r.dv)[min(len(r.dv) - 1, int(0.99 * len(r.dv)))]
            r.p99_domega_rad_s = sorted(r.domega)[min(len(r.dv) - 1, int(0.99 * len(r.dv)))]
        return r

    def complete_within(self, tol_v_m_s: float, tol_omega_rad_s: float) -> bool:
        """Some command was recomputed on what the master held (before its robot's first gap),
        and every such one is within the tolerances."""
        return (
            self.complete > 0
            and self.complete_max_dv_m_s <= tol_v_m_s
            and self.complete_max_domega_rad_s <= tol_omega_rad_s
        )

    def fraction_within(self, tol_v_m_s: float, tol_omega_rad_s: float) -> float:
        """The share (0-1) of matched commands within both tolerances (0 if none matched)."""
        ok = sum(
            1
            for dv, dw in zip(self.dv, self.domega, strict=True)
            if dv <= tol_v_m_s and dw <= tol_omega_rad_s
        )
        return ok / self.matched if self.matched else 0.0

    def summary(self) -> dict[str, object]:
        """The figures as a JSON-ready dict."""
        return {
            "recorded": self.recorded,
            "computed": self.computed,
            "matched": self.matched,
            "max_dv_m_s": self.max_dv_m_s,
            "max_domega_rad_s": self.max_domega_rad_s,
            "p99_dv_m_s": self.p99_dv_m_s,
            "p99_domega_rad_s": self.p99_domega_rad_s,
            "worst": list(self.worst) if self.worst else None,
            "gap": list(self.gap) if self.gap else None,
            "complete": self.complete,
            "complete_max_dv_m_s": self.complete_max_dv_m_s,
            "complete_max_domega_rad_s": self.complete_max_domega_rad_s,
        }

    def describe(self) -> str:
        """One human line."""
        where = f" (robot {self.worst[0]}, sample {self.worst[1]})" if self.worst else ""
        gap = (
            ""
            if self.gap is None
            else f"; robot {self.gap[0]}'s step on sample {self.gap[1]} is not in the recording "
            f"(lost on the way to the recorder); before each robot's first such step "
            f"{self.complete} commands, largest difference |dv| "
            f"{self.complete_max_dv_m_s:.4f} m/s, |domega| {self.complete_max_domega_rad_s:.4f} "
            "rad/s"
        )
        return (
            f"commands: {self.matched} matched of {self.recorded} recorded, "
            f"{self.computed} computed; largest difference |dv| {self.max_dv_m_s:.4f} m/s"
            f"{where}, |domega| {self.max_domega_rad_s:.4f} rad/s; p99 |dv| "
            f"{self.p99_dv_m_s:.4f} m/s, |domega| {self.p99_domega_rad_s:.4f} rad/s{gap}"
        )


def _recorded_commands(
    rec: Recording, robot: int | None
) -> dict[tuple[int, int], tuple[float, float]]:
    out: dict[tuple[int, int], tuple[float, float]] = {}
    for m in rec.messages:
        c = m.msg
        if isinstance(c, VelocityCommand) and c.source != "teleop" and robot in (None, c.robot_id):
            out.setdefault((c.robot_id, c.answers_seq), (c.v_m_s, c.omega_rad_s))
    return out


def check_inproc(
    path: Path,
    *,
    robot: int | None = None,
    navigator: str = "full",
    scenario: Scenario | None = None,
) -> CheckResult:
    """Recompute every recorded command in process (see the module docstring) and compare.

    Raises:
        ObserveError: unreadable file, no scenario (neither attached nor given), a recording
            the controller refuses, or one it cannot check (decentralized, started mid-run, no
            poses, sonar or commands of a robot, nothing to compare): the text says which.
    """
    rec = load_recording(path)
    flags: dict[int, bool] = {}
    sc, group = _checked_group(path, rec, scenario, navigator, flags)
    steps = _MasterSteps(group, rec, flags)
    computed: dict[tuple[int, int], tuple[float, float]] = {}
    complete: set[tuple[int, int]] = set()
    try:
        for m in rec.messages:
            done = steps.feed(m)
            if done is not None and robot in (None, done[0]):
                computed[done[:2]] = (done[2].v_m_s, done[2].omega_rad_s)
                if done[0] not in steps.gaps:
                    complete.add(done[:2])
    except ControlError as exc:
        raise ObserveError(f"{path}: {exc}") from None
    recorded = _recorded_commands(rec, robot)
    first_gap = min(steps.gaps.items(), key=lambda g: g[1][1], default=None)
    gap = None if first_gap is None else (first_gap[0], first_gap[1][0])
    result = CheckResult.compare(recorded, computed, frozenset(complete), gap)
    if result.matched == 0:
        raise ObserveError(f"{path}: cannot check: {_nothing_matched(rec, sc, robot, result)}")
    return result


class _MasterSteps:
    """The recorded master's steps, recomputed by ``group`` from the recording's messages fed
    in log-time order (:meth:`feed`).

    The recorder and the master are different subscribers: on a loaded box they get the
    samples in other orders and at other times, so which samples complete (a sonar scan
    overtaken by the next pose is never answered), which pose of another robot was the newest
    at a step and how old it was can differ, and a discrete navigator decision flipped by that
    persists for several samples. A master's command says what its step avoided
    (``VelocityCommand.sightings``); when the recording's commands do, the steps follow them:
    one per recorded command, on the recorded pose and sonar of the sample it answers, at its
    log time, with exactly those poses in the pose book, aged as at the master (every other
    robot too old to be sighted) and their reached flags as it saw them (``flags``, which the
    group's pose book reads), so that a robot's steps depend on the recording and its own
    history alone. A command the recorder missed is a step missed here, and so is one whose
    sample, or a pose it sighted, the recorder missed (:attr:`gaps`, which a command's
    ``previous_seq`` also reveals). Older recordings are stepped as their master would have on
    the recorder's arrivals.
    """

    def __init__(self, group: DriverGroup, rec: Recording, flags: dict[int, bool]) -> None:
        self.group = group
        self._flags = flags
        self._ids = set(group.drivers)
        self._by_commands = any(
            isinstance(m.msg, VelocityCommand) and m.msg.sightings is not None for m in rec.messages
        )
        self._poses: dict[tuple[int, int], Pose] = {}
        self._scans: dict[tuple[int, int], SonarScan] = {}
        # Each robot's newest pose and sonar scan.
        self._pose: dict[int, Pose] = {}
        self._scan: dict[int, SonarScan] = {}
        self._answered: dict[int, int] = {}
        self._goals_ready = False
        # Robot id -> (seq, log time ns) of its first master's step whose sample the
        # recording lacks: its later steps may differ from the master's.
        self.gaps: dict[int, tuple[int, int]] = {}

    def feed(self, m: Recorded) -> tuple[int, int, DriveResult] | None:
        """Take one recorded message; (robot id, sample seq, result) of the step it completes."""
        msg, now_ns = m.msg, m.log_time_ns
        if isinstance(msg, Pose) and msg.robot_id in self._ids:
            self._poses[(msg.robot_id, msg.seq)] = msg
            self._pose[msg.robot_id] = msg
            self._observe(msg, now_ns)
        elif isinstance(msg, SonarScan) and msg.robot_id in self._ids:
            self._scans[(msg.robot_id, msg.seq)] = msg
            self._scan[msg.robot_id] = msg
        elif (
            self._by_commands
            and isinstance(msg, VelocityCommand)
            and msg.sightings is not None
            and msg.robot_id in self._ids
        ):
            return self._step_as(msg, msg.sightings, now_ns)
        else:
            return None
        if self._by_commands:
            return None
        pose, scan = self._pose.get(msg.robot_id), self._scan.get(msg.robot_id)
        if pose is None or scan is None or pose.seq != scan.seq:
            return None
        return self._step(pose, scan, now_ns)

    def _step_as(
        self,
        cmd: VelocityCommand,
        sightings: tuple[tuple[int, int, int, bool], ...],
        now_ns: int,
    ) -> tuple[int, int, DriveResult] | None:
        """The step that computed the master's command ``cmd``. A step the recording cannot
        redo is noted as its robot's gap: a sample (or a sighted pose) lost on the way to the
        recorder, or a previous step whose command it lost."""
        rid, seq = cmd.robot_id, cmd.answers_seq
        pose, scan = self._poses.get((rid, seq)), self._scans.get((rid, seq))
        previous = cmd.previous_seq  # -1: the robot's first step (or not said)
        if self._goals_ready and previous >= 0 and previous != self._answered.get(rid, -1):
            self.gaps.setdefault(rid, (previous, now_ns))
        if (
            pose is None
            or scan is None
            or any((j, s) not in self._poses for j, s, _, _ in sightings)
        ):
            if self._goals_ready:
                self.gaps.setdefault(rid, (seq, now_ns))
            if pose is None or scan is None:
                return None
        self._show(rid, sightings, now_ns)
        return self._step(pose, scan, now_ns)

    def _observe(self, pose: Pose, now_ns: int) -> None:
        """Every pose to every driver; the goals once every robot has been seen."""
        self.group.observe_pose(PoseSample.from_pose(pose, now_ns))
        if not self._goals_ready and self._ids <= self._pose.keys():
            if self.group.spec.style == "goal":
                self.group.fix_goals()
            self._goals_ready = True

    def _step(
        self, pose: Pose, scan: SonarScan, now_ns: int
    ) -> tuple[int, int, DriveResult] | None:
        rid, group = pose.robot_id, self.group
        if not self._goals_ready or self._answered.get(rid, -1) >= pose.seq:
            return None
        self._answered[rid] = pose.seq
        if len(scan.ranges_m) != group.drivers[rid].model.n_sonars:
            return None
        group.share_states(now_ns, to=(rid,))
        res = group.step(PoseSample.from_pose(pose, now_ns), SonarSample.from_scan(scan), now_ns)
        return rid, pose.seq, res

    def _show(
        self, rid: int, sightings: tuple[tuple[int, int, int, bool], ...], now_ns: int
    ) -> None:
        """Put in the pose book what robot ``rid``'s step at the master held of the others:
        the sighted poses, aged as there (a sighted pose the recorder missed: the book's
        newest, so aged), with their reached flags; every other robot as too old to be
        sighted."""
        sighted = {j: (seq, age_ns) for j, seq, age_ns, _ in sightings}
        self._flags.clear()
        self._flags.update((j, reached) for j, _, _, reached in sightings)
        unseen_ns = round(MAX_SIGHTING_AGE_S * _NS) + 1
        book = self.group.book
        for j in self.group.spec.ids:
            held = book.held(j)
            if j == rid or held is None:
                continue
            seq, age_ns = sighted.get(j, (held.seq, unseen_ns))
            pose = self._poses.get((j, seq))
            arrived_ns = now_ns - age_ns
            # Into the book alone: robot j's own driver keeps its own newest pose.
            book.observe(
                replace(held, arrived_ns=arrived_ns)
                if pose is None
                else PoseSample.from_pose(pose, arrived_ns)
            )


def _checked_group(
    path: Path, rec: Recording, scenario: Scenario | None, navigator: str, flags: dict[int, bool]
) -> tuple[Scenario, DriverGroup]:
    """The scenario (``scenario``, else the attached one) and the drivers that recompute the
    commands of ``rec``, read from ``path``; their sightings take a robot's reached flag from
    ``flags`` where it has one, else from its driver.

    Raises:
        ObserveError: no scenario, a decentralized run, a recording that starts mid-run, or a
            scenario the controller refuses.
    """
    sc = scenario or rec.scenario
    if sc is None:
        raise ObserveError(f"{path}: no scenario attached; pass --scenario")
    if rec.metadata.get("mode") == "decentralized":
        raise ObserveError(
            f"{path}: cannot check a decentralized run: its agents computed their commands "
            "and published none; --check takes a centralized or sequential run's recording"
        )
    _check_from_start(rec, sc)
    style = rec.metadata.get("consensus") or None
    try:
        group = DriverGroup(
            fleet_spec(sc, style=style),
            navigator=navigator,
            reached=lambda rid: flags.get(rid, group.drivers[rid].reached),
        )
    except ControlError as exc:
        raise ObserveError(f"{path}: {exc}") from None
    return sc, group


def _check_from_start(rec: Recording, scenario: Scenario) -> None:
    """Refuse a recording that starts mid-run: a robot already driving at its first pose.

    Raises:
        ObserveError: the first recorded pose of a robot moves, or a robot has no pose.
    """
    first: dict[int, Pose] = {}
    for m in rec.messages:
        if isinstance(m.msg, Pose):
            first.setdefault(m.msg.robot_id, m.msg)
    missing = [rid for rid in scenario.ids if rid not in first]
    if missing:
        raise ObserveError(
            f"{rec.path}: cannot check: no pose of robots {missing} in the recording (the "
            f"controller needs every robot's); {_FROM_START}"
        )
    for rid in scenario.ids:
        p = first[rid]
        if abs(p.v_m_s) > _AT_REST_M_S or abs(p.omega_rad_s) > _AT_REST_RAD_S:
            raise ObserveError(
                f"{rec.path}: cannot check: the recording starts mid-run: robot {rid}'s first "
                f"pose (sample {p.seq}) moves at {p.v_m_s:.2f} m/s, {p.omega_rad_s:.2f} rad/s, "
                f"so the goals and controller state before it are missing; {_FROM_START}"
            )


def _nothing_matched(
    rec: Recording, scenario: Scenario, robot: int | None, result: CheckResult
) -> str:
    """Why no recorded command met a recomputed one."""
    whose = f" of robot {robot}" if robot is not None else ""
    if result.recorded == 0:
        return f"no master's commands (cmd_vel){whose} in the recording to compare"
    if result.computed == 0:
        scanned = {m.msg.robot_id for m in rec.messages if isinstance(m.msg, SonarScan)}
        unscanned = [rid for rid in scenario.ids if rid not in scanned]
        if unscanned:
            return f"no sonar scan of robots {unscanned} in the recording: nothing to recompute"
        return (
            f"no command{whose} recomputed: the recorded sonar scans do not fit the "
            "scenario's robot models (pass the recorded run's --scenario)"
        )
    return (
        f"none of the {result.recorded} recorded commands{whose} answers a sample recomputed "
        f"here ({result.computed}): pass the recorded run's --scenario"
    )


@dataclass(frozen=True)
class ReplayOptions:
    """A replay onto Zenoh.

    Attributes:
        path: the MCAP file.
        fleet: the fleet to publish as (None: the recorded one).
        zenoh: Zenoh settings.
        time_scale: recorded seconds per wall second, K x the recorded pace (> 0).
        robot: only this robot's messages (None: all).
        settle_s: pause after declaring the tokens, before the first message (s).
        linger_s: wait this long after the last message for the last commands (s).
    """

    path: Path
    fleet: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    time_scale: float = 1.0
    robot: int | None = None
    settle_s: float = 1.0
    linger_s: float = 0.5


@dataclass
class ReplayReport:
    """What a replay published, and the commands that came back compared with the recorded."""

    published: int
    wall_s: float
    check: CheckResult

    def summary(self) -> dict[str, object]:
        """The figures as a JSON-ready dict."""
        return {
            "published": self.published,
            "wall_s": round(self.wall_s, 3),
            "commands": self.check.summary(),
        }

    def describe(self) -> str:
        """Two human lines."""
        return f"replayed {self.published} messages in {self.wall_s:.1f} s\n{self.check.describe()}"


def _events(rec: Recording, robot: int | None) -> Iterator[tuple[Recorded, int]]:
    """The replayed messages of ``robot`` (None: every robot's), each with its robot's id."""
    for m in rec.messages:
        msg = m.msg
        if isinstance(msg, _REPLAYED) and robot in (None, msg.robot_id):
            yield m, msg.robot_id


def replay(session: zenoh.Session, options: ReplayOptions, stop: threading.Event) -> ReplayReport:
    """Republish the recording on ``session`` (see the module docstring) until its end or ``stop``.

    Raises:
        ObserveError: unreadable file or a bad time scale.
    """
    o = options
    if not o.time_scale > 0:
        raise ObserveError(f"time scale must be > 0, got {o.time_scale}")
    rec = load_recording(o.path)
    fleet = o.fleet or rec.fleet
    prefix = keys.fleet_prefix(fleet)
    robots = sorted({rid for _, rid in _events(rec, o.robot)})
    computed: dict[tuple[int, int], tuple[float, float]] = {}
    lock = threading.Lock()

    def on_cmd(sample: zenoh.Sample) -> None:
        try:
            c = decode(sample.payload.to_bytes(), VelocityCommand)
        except SchemaError as exc:
            log.debug("replay: undecodable command: %s", exc)
            return
        with lock:
            computed.setdefault((c.robot_id, c.answers_seq), (c.v_m_s, c.omega_rad_s))

    entities: list = [session.declare_subscriber(keys.all_robots(fleet, "cmd_vel"), on_cmd)]
    entities += [session.liveliness().declare_token(keys.alive_robot(fleet, r)) for r in robots]
    pubs: dict[str, zenoh.Publisher] = {}
    published = 0
    t0 = time.monotonic_ns()
    try:
        stop.wait(o.settle_s)
        events = [m for m, _ in _events(rec, o.robot)]
        start_wall = time.monotonic_ns()
        first = events[0].log_time_ns if events else 0
        for m in events:
            if stop.is_set():
                break
            due = start_wall + round((m.log_time_ns - first) / o.time_scale)
            for _ in range(int((due - time.monotonic_ns()) / (_MAX_WAIT_S * _NS)) + 2):
                wait_s = (due - time.monotonic_ns()) / _NS
                if wait_s <= 0 or stop.wait(min(wait_s, _MAX_WAIT_S)):
                    break
            pub = pubs.get(m.topic)
            if pub is None:
                pub = session.declare_publisher(
                    prefix + m.topic, express=True, congestion_control=zenoh.CongestionControl.BLOCK
                )
                pubs[m.topic] = pub
            pub.put(encode(m.msg))
            published += 1
        stop.wait(o.linger_s)
    finally:
        for e in (*entities, *pubs.values()):
            e.undeclare()
    with lock:
        got = {k: v for k, v in computed.items() if o.robot in (None, k[0])}
    check = CheckResult.compare(_recorded_commands(rec, o.robot), got)
    return ReplayReport(published, (time.monotonic_ns() - t0) / _NS, check)


def run_replay(options: ReplayOptions) -> ReplayReport:
    """Open a session and :func:`replay` (the CLI's entry); Ctrl-C stops it early.

    Raises:
        ObserveError: the session or the file could not be opened.
    """
    stop = threading.Event()
    try:
        with open_session(options.zenoh) as session:
            return replay(session, options, stop)
    except BusError as exc:
        raise ObserveError(str(exc)) from None
    except KeyboardInterrupt:
        stop.set()
        raise ObserveError("replay interrupted") from None
