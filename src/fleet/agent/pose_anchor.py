"""Where the robot is at each connection, and whether the agent may believe it: the pose anchor.

A pure, thread-safe class with no Zenoh and no robot link (clocks are arguments), wired by
:mod:`fleet.agent.process`. The rules (README, "Pose: evidence, not truth"):

- **A simulator's link** (it answers SIM_STAT: MobileSim, AMRISim, ``fleet sim``): the agent
  anchors on the simulator's true pose at every connection, verified. Asked by default on a
  ``tcp:`` link (``pose_from_sim``; ``--no-pose-from-sim`` opts out); a ``serial:`` link leads
  to a real robot and is never asked. Every ``sim_check_s`` the agent asks again without
  blocking and, while the robot stands still (the agent decides when:
  :mod:`fleet.agent.process`), compares how the robot moved since the last such check by the
  simulator with how it moved by its belief, each in its own frame. Beyond ``jump_m`` or
  ``jump_deg``, plus what odometry may drift on the way (heading: ``DRIFT_DEG_PER_M`` per metre
  and ``DRIFT_TURN_FRAC`` of the turns; position: ``DRIFT_FRAC`` of the distance driven and what
  that heading drift carries sideways over it), the robot was moved
  (carried, SIM_SET_POSE): the jump is counted and the agent re-anchors on the simulator.
  Drift, as a real robot's odometry has it, is not a move: it is left to calibration and
  localization (re-anchoring on it would hide the simulator's odometry errors from what they
  are there to test).
- **A real robot** (no SIM_STAT answer, or not asked) at the agent's first connection:
  - a pose file younger than ``resume_max_age_s`` (and not from the future) that its agent did
    not write at a requested stop: a crash restart, resumed and verified, wherever it is. A
    crash mid-run disagrees with the configured start by design, so a young file is believed
    even then, and even with ``--assume-start`` (a service manager restarts a crashed agent
    with the arguments it started with).
  - ``--assume-start``: the configured start (``initial_pose``, else the scenario start),
    verified: the operator vouches for it.
  - anything else (an old file, a clean exit's, no file, an unreadable file):
    ``pose_unverified``. The belief is the old file's pose if there is one, else the
    configured start; the reason says which, and whether the file disagrees with an
    ``initial_pose`` the operator gave. The agent does not drive until an operator confirms
    (keep the belief) or sets the pose (``fleet pose confirm|set``).
- **A reconnect** of the same agent keeps its belief (the robot is assumed not to have moved
  while the cable was out), and its verification.

A ``set`` re-anchors the published pose; it is handed to the link thread
(:meth:`PoseAnchor.take_reanchor`), which owns the odometry frame, and counts as verified once
applied.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass

from fleet.agent.errors import AgentError
from fleet.agent.statefile import PoseRecord
from fleet.control.braking import braking_pose
from fleet.control.models import RobotModel
from fleet.schemas.config import FleetConfig, PoseConfig
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import Pose2D, relative, wrap_angle

__all__ = ["Anchor", "Jump", "PoseAnchor", "configured_start"]

log = logging.getLogger(__name__)

_NS = 1_000_000_000
# A pose file this far ahead of the wall clock (ns) is not a crash restart: the clocks jumped.
_FUTURE_TOLERANCE_NS = 5 * _NS
# What odometry may drift between two checks, per metre driven: 10 % of the distance and
# 10 deg (an uncalibrated Pioneer errs by a few percent; a 4 % wheel mismatch on a P3-DX's
# 0.357 m wheelbase turns its heading 6.4 deg per metre, docs/odometry.md).
DRIFT_FRAC = 0.1
DRIFT_DEG_PER_M = 10.0
# ... and 20 % of the angle turned: a skid-steered P3-AT's turns slip by several percent to tens
# of percent with the floor (Mandow et al. 2007, docs/odometry.md).
DRIFT_TURN_FRAC = 0.2


@dataclass(frozen=True)
class Anchor:
    """The anchor of one connection.

    Attributes:
        pose: the world pose (m, m, rad) of the connection's first sample, or None: keep the
            belief (a reconnect: the last published pose).
        source: "simulator", "state_file", "initial_pose", "scenario_start_assumed".
        verified: the agent may drive on this pose.
        why: one line saying why, for the log and the status note.
    """

    pose: Pose2D | None
    source: str
    verified: bool
    why: str


@dataclass(frozen=True)
class Jump:
    """The simulator's pose disagreed with the belief: the robot was moved."""

    distance_m: float
    angle_rad: float
    truth: Pose2D
    belief: Pose2D


def _fmt(pose: Pose2D) -> str:
    return f"({pose[0]:.3f}, {pose[1]:.3f}) m {math.degrees(pose[2]):.1f} deg"


def configured_start(config: FleetConfig, robot_id: int) -> tuple[Pose2D, str]:
    """(the robot's configured start (m, m, rad), "initial_pose" when its ``[[robots]]`` entry
    gives one, else "scenario_start_assumed": the scenario's start). A robot the scenario does
    not name starts at (0, 0, 0) (odometry frame = world frame), with a warning.

    Raises:
        AgentError: the scenario, needed for the start pose, cannot be loaded.
    """
    given = any(r.id == robot_id and r.initial_pose is not None for r in config.robots)
    source = "initial_pose" if given else "scenario_start_assumed"
    try:
        return config.initial_pose_for(robot_id), source
    except SchemaError as exc:
        raise AgentError(
            f"robot {robot_id}: cannot load scenario {config.scenario!r} for its start pose "
            f"({exc}); give initial_pose in its [[robots]] entry"
        ) from None
    except KeyError:
        log.warning(
            "robot %d is not in scenario %r and has no initial_pose: odometry frame = world frame",
            robot_id,
            config.scenario,
        )
        return (0.0, 0.0, 0.0), source


class PoseAnchor:
    """Decides the anchor at each connection and tracks whether the pose is verified.

    Args:
        config: the fleet's ``[pose]`` section (ages, check period, jump thresholds).
        start: the configured start (x m, y m, theta rad): ``initial_pose`` or the scenario's.
        start_source: "initial_pose" (the operator gave it) or "scenario_start_assumed".
        record: the pose file's record, None without one.
        file_note: why there is no usable record (an unreadable file), "" otherwise.
        asks_sim: ask the link for SIM_STAT at every connection.
        assume_start: trust ``start`` on a link without SIM_STAT (``--assume-start``).
    """

    def __init__(
        self,
        config: PoseConfig,
        *,
        start: Pose2D,
        start_source: str,
        record: PoseRecord | None,
        file_note: str = "",
        asks_sim: bool,
        assume_start: bool = False,
    ) -> None:
        self._config = config
        self._start = start
        self._start_source = start_source
        self._record = record
        self._file_note = file_note
        self.asks_sim = asks_sim
        self._assume_start = assume_start
        self._lock = threading.Lock()
        self._connected_once = False
        self._sim_link = False
        self._verified = False
        self._source = "none"
        self._why = "the pose is not anchored yet (connecting)"
        self._jumps = 0
        # (truth, belief, odometry path m and turn rad since the connection) at the last check,
        # or at the connection's anchor on a simulator: what the next check is compared with.
        self._ref: tuple[Pose2D, Pose2D, float, float] | None = None
        self._last_odom: Pose2D | None = None
        self._path_m = self._turned_rad = 0.0
        # The next answer is compared with the belief itself (a connection SIM_STAT did not
        # anchor), not motion against motion.
        self._absolute_check = False
        self._next_check_ns: int | None = None
        self._reanchor: Pose2D | None = None

    # ------------------------------------------------------------------ state

    @property
    def verified(self) -> bool:
        """The agent may drive on its pose."""
        with self._lock:
            return self._verified

    @property
    def source(self) -> str:
        """Where the pose came from: simulator, state_file, initial_pose, operator, ..."""
        with self._lock:
            return self._source

    @property
    def why(self) -> str:
        """One line: why the pose is (not) verified."""
        with self._lock:
            return self._why

    @property
    def jumps(self) -> int:
        """Times the simulator's pose disagreed with the belief beyond the thresholds."""
        with self._lock:
            return self._jumps

    @property
    def sim_link(self) -> bool:
        """The link answered SIM_STAT at its last connection."""
        with self._lock:
            return self._sim_link

    # ------------------------------------------------------------------ connections

    def on_connect(
        self,
        sim_pose: Pose2D | None,
        now_ns: int,
        wall_ns: int,
        model: RobotModel | None = None,
    ) -> Anchor:
        """The link (re)connected; ``sim_pose`` is the simulator's answer to SIM_STAT (None: not
        asked or no answer), ``now_ns`` the monotonic and ``wall_ns`` the wall clock;
        ``model``: the connected robot's, whose limits put a crash restart's robot where its
        stop ended (None: at the pose file's pose)."""
        with self._lock:
            first = not self._connected_once
            self._connected_once = True
            self._sim_link = sim_pose is not None
            self._reanchor = None
            # Anchored on the simulator: belief = truth, at the path's start (0 m).
            self._ref = None if sim_pose is None else (sim_pose, sim_pose, 0.0, 0.0)
            # The odometry restarts at this connection, and the path driven with it.
            self._last_odom = None
            self._path_m = self._turned_rad = 0.0
            if sim_pose is not None:
                self._absolute_check = False
                self._next_check_ns = now_ns + self._period_ns
                anchor = Anchor(
                    sim_pose,
                    "simulator",
                    True,
                    f"ANCHORED to the simulator's true pose {_fmt(sim_pose)} (SIM_STAT)",
                )
            else:
                # Asked and not answered (yet): a simulator's late answer still counts, and is
                # compared with the belief as it stands (absolutely: no reference to move from).
                self._next_check_ns = now_ns + self._period_ns if self.asks_sim else None
                self._absolute_check = self.asks_sim
                if first:
                    anchor = self._first_without_sim(wall_ns, model)
                else:
                    anchor = Anchor(None, self._source, self._verified, self._why)
            self._verified, self._source, self._why = anchor.verified, anchor.source, anchor.why
            return anchor

    def _first_without_sim(self, wall_ns: int, model: RobotModel | None) -> Anchor:
        cfg, start, rec = self._config, self._start, self._record
        if rec is not None and self._crash_restart(rec, wall_ns):
            return self._resume(rec, wall_ns, model)
        if self._assume_start:
            return Anchor(
                start,
                self._start_source,
                True,
                f"ASSUMING the robot stands at its start {_fmt(start)} (--assume-start)",
            )
        if rec is None:
            why = self._file_note or "no pose file"
            return Anchor(
                start,
                self._start_source,
                False,
                f"{why}; the robot may not stand at its start {_fmt(start)}: "
                "confirm or set it (fleet pose)",
            )
        pose = (rec.x_m, rec.y_m, rec.theta_rad)
        age_ns = wall_ns - rec.wall_ns
        if rec.clean_exit and 0 <= age_ns < cfg.resume_max_age_s * _NS:
            age = f"written at a clean exit {age_ns / _NS:.0f} s ago (the robot may have moved)"
        elif age_ns >= 0:
            age = f"{age_ns / _NS:.0f} s old (> {cfg.resume_max_age_s:g} s)"
        else:
            age = f"{-age_ns / _NS:.0f} s in the future"
        why = f"pose file {age}"
        if self._start_source == "initial_pose" and self._differs(pose, start):
            why += f", and it disagrees with initial_pose {_fmt(start)}"
        return Anchor(
            pose, "state_file", False, f"{why}: holding {_fmt(pose)} unverified (fleet pose)"
        )

    @staticmethod
    def _resume(rec: PoseRecord, wall_ns: int, model: RobotModel | None) -> Anchor:
        """A crash restart: the robot rests where the stop from the file's twist ended (its
        link stopped it when the agent died); what it drove between the last write and the
        crash is what no restart can know."""
        written = (rec.x_m, rec.y_m, rec.theta_rad)
        pose = written
        if model is not None and (rec.v_m_s or rec.omega_rad_s):
            pose = braking_pose(written, rec.v_m_s, rec.omega_rad_s, model)
        age_s = max(wall_ns - rec.wall_ns, 0) / _NS
        stop = (
            ""
            if pose == written
            else f", {math.dist(pose[:2], written[:2]):.2f} m on from {_fmt(written)} "
            f"(its stop from {rec.v_m_s:.2f} m/s, {rec.omega_rad_s:.2f} rad/s)"
        )
        return Anchor(
            pose,
            "state_file",
            True,
            f"RESUMING from pose file at {_fmt(pose)}{stop}: a crash restart, written "
            f"{age_s:.1f} s ago",
        )

    def _crash_restart(self, record: PoseRecord, wall_ns: int) -> bool:
        age_ns = wall_ns - record.wall_ns
        young = -_FUTURE_TOLERANCE_NS <= age_ns < self._config.resume_max_age_s * _NS
        return young and not record.clean_exit

    # ------------------------------------------------------------------ operator

    def confirm(self, sender: str = "") -> None:
        """An operator vouches for the pose the agent holds."""
        with self._lock:
            self._reanchor = None
            self._verified = True
            self._source = "operator"
            self._why = f"pose confirmed by the operator{f' ({sender})' if sender else ''}"

    def request_set(self, pose: Pose2D) -> None:
        """An operator says the robot is at ``pose``: the link thread re-anchors there
        (:meth:`take_reanchor`), and the pose is verified once it did."""
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"pose must be finite, got {pose}")
        with self._lock:
            self._reanchor = (pose[0], pose[1], wrap_angle(pose[2]))

    def take_reanchor(self) -> Pose2D | None:
        """The pose an operator set, once (link thread); it is verified from now on."""
        with self._lock:
            pose, self._reanchor = self._reanchor, None
            if pose is not None:
                self._ref = None
                self._verified = True
                self._source = "operator"
                self._why = f"pose set by the operator to {_fmt(pose)}"
            return pose

    # ------------------------------------------------------------------ simulator check

    @property
    def _period_ns(self) -> int:
        return int(self._config.sim_check_s * _NS)

    def check_due(self, now_ns: int) -> bool:
        """Time to ask the simulator again (true at most once per ``sim_check_s``)."""
        with self._lock:
            due = self._next_check_ns
            if due is None or now_ns < due:
                return False
            self._next_check_ns = now_ns + self._period_ns
            return True

    def travel(self, odom: Pose2D) -> None:
        """The link's odometry pose of a new sample: the distance and turn it drove since the
        previous one count toward the drift a check allows."""
        with self._lock:
            last = self._last_odom
            self._last_odom = odom
            if last is not None:
                self._path_m += math.hypot(odom[0] - last[0], odom[1] - last[1])
                self._turned_rad += abs(wrap_angle(odom[2] - last[2]))

    def on_sim_pose(self, truth: Pose2D, belief: Pose2D) -> Jump | None:
        """Compare the simulator's answer with the belief, the robot standing still.

        A :class:`Jump` (counted) when the
        robot's motion since the last check differs between the two beyond the thresholds and
        the drift allowed on the way, after which the caller re-anchors on ``truth``; None
        otherwise. The first check after an operator's pose sets the reference; a connection
        anchored on the simulator is one."""
        with self._lock:
            path_m, turned_rad = self._path_m, self._turned_rad
            ref = self._ref
            self._ref = (truth, belief, path_m, turned_rad)
            if ref is None and self._absolute_check:
                # No reference: as if the belief had been the truth when the robot stood here.
                ref = (belief, belief, path_m, turned_rad)
            self._absolute_check = False
            if ref is None:
                return None
            by_truth = relative(ref[0], truth)
            by_belief = relative(ref[1], belief)
            driven_m = max(0.0, path_m - ref[2])
            turned_deg = math.degrees(max(0.0, turned_rad - ref[3]))
            distance_m = math.hypot(by_truth[0] - by_belief[0], by_truth[1] - by_belief[1])
            angle_rad = abs(wrap_angle(by_truth[2] - by_belief[2]))
            cfg = self._config
            drift_rad = math.radians(DRIFT_DEG_PER_M * driven_m + DRIFT_TURN_FRAC * turned_deg)
            # A heading off by up to drift_rad carries the position sideways as the robot drives.
            allowed_m = cfg.jump_m + driven_m * (DRIFT_FRAC + math.sin(min(drift_rad, math.pi / 2)))
            allowed_rad = math.radians(cfg.jump_deg) + drift_rad
            beyond = distance_m > allowed_m or angle_rad > allowed_rad
            if not beyond:
                return None
            self._ref = (truth, truth, path_m, turned_rad)
            self._jumps += 1
            self._source = "simulator"
            self._verified = True
            self._why = (
                f"the simulator says {_fmt(truth)}, the belief was {_fmt(belief)}: since the "
                f"last check it moved {distance_m:.2f} m and {math.degrees(angle_rad):.0f} deg "
                f"otherwise than its odometry says, after {driven_m:.2f} m driven (jump "
                f"{self._jumps}): re-anchored to the simulator"
            )
        return Jump(distance_m, angle_rad, truth, belief)

    def _beyond(self, distance_m: float, angle_rad: float) -> bool:
        cfg = self._config
        return distance_m > cfg.jump_m or angle_rad > math.radians(cfg.jump_deg)

    def _differs(self, a: Pose2D, b: Pose2D) -> bool:
        return self._beyond(math.hypot(a[0] - b[0], a[1] - b[1]), abs(wrap_angle(a[2] - b[2])))
