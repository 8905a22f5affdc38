"""One driver of a robot's navigator and online consensus, whoever calls it.

The master (centralized and sequential), the decentralized agent and the in-process runner all
drive robots from the same inputs: the robot's newest pose and sonar, the other robots' poses
(on the wire anyway, used for robot-robot avoidance) and, in the online style, the graph
neighbours' information states. A :class:`RobotDriver` turns them into a command, so that the
rules below exist once:

- sonar gate: a ring not wholly read within ``STALE_SONAR_S`` (``fleet.control.spec``) holds
  the robot still;
- robot time: sample ``seq`` x ``SIP_PERIOD_S``, the clock of the online consensus;
- goal style: without a goal (consensus still running) the robot holds still;
- online style: every graph neighbour's state ξ_j, one older than ``stale_after_s`` since its
  arrival counting as missing (the robot then holds still);
- other robots: every robot of the fleet within ``SENSING_RANGE_M`` (centre to centre) whose
  pose arrived at most ``MAX_SIGHTING_AGE_S`` ago, aged on this process's clock (the only
  filter of sightings: the navigator extrapolates what it is handed);
- goal publication pace: every 0.5 s, and at once when the reached flag changes.

A :class:`DriverGroup` drives every robot of a fleet from one process (master, in-process
runner): one shared :class:`PoseBook`, neighbour states handed between its drivers, goals from
the first poses (:func:`first_pose_goals`, the closed form of eq. 2).

Pure: no middleware, no threads, no clock read. Times are integer ns of the caller's monotonic
clock (simulated time in-process), arrival times included: no clock is shared between laptops,
so a remote stamp is never compared with a local time here. Callers serialise their calls.
Units: m, rad, s.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from fleet.control.errors import ControlError
from fleet.control.fuzzy import AvoidanceConfig
from fleet.control.models import RobotLimits, RobotModel, with_discs
from fleet.control.navigator import Navigator, NavStatus
from fleet.control.neighbours import MAX_SIGHTING_AGE_S, SENSING_RANGE_M, RobotSighting
from fleet.control.online import OnlineTracker, hand_state
from fleet.control.spec import FleetSpec, sonar_fresh
from fleet.control.values import NavInput, PoseSample, SonarSample
from fleet.schemas.constants import SIP_PERIOD_S

__all__ = [
    "GOAL_PERIOD_NS",
    "STALE_STATE_S",
    "DriveResult",
    "DriverGroup",
    "GoalUpdate",
    "PoseBook",
    "RobotDriver",
    "first_pose_goals",
]

GOAL_PERIOD_NS = 500_000_000  # goals go out at 2 Hz (and at once when the reached flag flips)
# A neighbour's online state older than this (s since its arrival) holds the robot still.
STALE_STATE_S = 1.0

_REASON_SONAR = "waiting for a full sonar sweep"
_REASON_GOAL = "waiting for a goal"


@dataclass(frozen=True)
class DriveResult:
    """What one :meth:`RobotDriver.step` decided.

    Attributes:
        v_m_s, omega_rad_s: the command (m/s, rad/s); (0, 0) when held.
        status: the navigator's status, None when the robot was held before it ran.
        reason: why the robot is held ("" when the navigator ran), e.g. "waiting for a full
            sonar sweep", "waiting for a goal", "waiting for neighbours [2]".
        robot_time_s: the sample's time on the robot's clock (s): seq x SIP period.
        waiting_for: neighbour ids whose online states are missing or stale.
        neighbour_ages_s: online style: neighbour id -> age (s, since its arrival here) of the
            state used.
        others: the other robots handed to the navigator (none to one none of whose stages
            reads them, such as ``paper``: ``Navigator.sees_robots``).
    """

    v_m_s: float
    omega_rad_s: float
    status: NavStatus | None
    reason: str
    robot_time_s: float
    waiting_for: tuple[int, ...] = ()
    neighbour_ages_s: Mapping[int, float] = field(default_factory=dict)
    others: tuple[RobotSighting, ...] = ()

    @property
    def held(self) -> bool:
        """The robot was held still before the navigator ran."""
        return self.status is None


@dataclass(frozen=True)
class GoalUpdate:
    """A goal to publish now (m), with the reached flag and whether that flag just changed,
    and whether the controller found the goal unreachable."""

    x_m: float
    y_m: float
    tolerance_m: float
    reached: bool
    reached_changed: bool
    unreachable: bool = False


class PoseBook:
    """The newest pose of every robot of a fleet, stamped with its arrival on this process's clock.

    Shared by the drivers of one process (:class:`DriverGroup`), so that each pose is stored
    once. The one filter of the other robots a navigator sees (:meth:`sightings`). A robot's
    reached flag is looked up when its sighting is built: ``reached`` (robot id -> flag) reads
    the flags where they live (a driver group's own drivers); without it the book keeps the
    flags the goal messages carry (:meth:`observe_reached`).
    """

    def __init__(self, spec: FleetSpec, reached: Callable[[int], bool] | None = None) -> None:
        self.spec = spec
        self._seen: dict[int, PoseSample] = {}
        self._heard: dict[int, bool] = {}
        # Robot id -> (the sample, the instant, the reached flag) a sighting was built of.
        self._sighted: dict[int, tuple[PoseSample, int, bool, RobotSighting]] = {}
        self._flags_heard = reached is None
        self._reached = self._heard_reached if reached is None else reached

    def observe_reached(self, robot_id: int, reached: bool) -> None:
        """Record whether ``robot_id`` holds its goal (its goal message's flag).

        Raises:
            ControlError: this book looks the flags up elsewhere (given ``reached``).
        """
        if not self._flags_heard:
            raise ControlError("this pose book reads the reached flags of its own drivers")
        self._heard[robot_id] = bool(reached)

    def observe(self, sample: PoseSample) -> None:
        """Record a robot's pose, which arrived at ``sample.arrived_ns`` (this clock, ns).

        Raises:
            ControlError: the robot is not in the fleet.
        """
        self.spec.index(sample.robot_id)  # raises for a robot outside the fleet
        self._seen[sample.robot_id] = sample

    def held(self, robot_id: int) -> PoseSample | None:
        """The newest pose sample of ``robot_id`` (what its sighting is built of), None before
        its first."""
        return self._seen.get(robot_id)

    def position(self, robot_id: int) -> tuple[float, float] | None:
        """The newest position (m) of ``robot_id``, None before its first pose."""
        seen = self._seen.get(robot_id)
        return None if seen is None else (seen.x_m, seen.y_m)

    def sightings(
        self, robot_id: int, x_m: float, y_m: float, now_ns: int
    ) -> tuple[RobotSighting, ...]:
        """The robots ``robot_id`` at (``x_m``, ``y_m``) should avoid at ``now_ns``.

        Every other robot of the fleet whose newest pose is within ``SENSING_RANGE_M`` (centre to
        centre, bound included) and arrived at most ``MAX_SIGHTING_AGE_S`` before ``now_ns``;
        ``age_s`` is that time since arrival (s), never negative; ``reached`` its flag now.
        """
        out = []
        cache = self._sighted
        reach2 = SENSING_RANGE_M**2
        for k, rid in enumerate(self.spec.ids):
            seen = self._seen.get(rid)
            if rid == robot_id or seen is None:
                continue
            age_s = max(0, now_ns - seen.arrived_ns) / 1e9
            if age_s > MAX_SIGHTING_AGE_S:
                continue
            if (seen.x_m - x_m) ** 2 + (seen.y_m - y_m) ** 2 > reach2:
                continue
            reached = self._reached(rid)
            # The drivers of one process ask at one instant: each sighting is built once.
            hit = cache.get(rid)
            if hit is not None and hit[0] is seen and hit[1] == now_ns and hit[2] == reached:
                out.append(hit[3])
                continue
            sighting = RobotSighting(
                rid,
                seen.x_m,
                seen.y_m,
                seen.theta_rad,
                seen.v_m_s,
                seen.omega_rad_s,
                age_s,
                self.spec.models[k].radius_m,
                k + 1,
                reached,
            )
            cache[rid] = (seen, now_ns, reached, sighting)
            out.append(sighting)
        return tuple(out)

    def _heard_reached(self, robot_id: int) -> bool:
        return self._heard.get(robot_id, False)


def first_pose_goals(
    spec: FleetSpec, positions_m: Mapping[int, Sequence[float]]
) -> dict[int, tuple[float, float]]:
    """Robot id -> goal (m): the closed form of eq. (2) from every robot's first position.

    Raises:
        ControlError: a robot of the fleet has no position.
    """
    missing = [rid for rid in spec.ids if rid not in positions_m]
    if missing:
        raise ControlError(f"no first pose of robots {missing}: goals need every robot's")
    goals = spec.goals_from([tuple(positions_m[rid])[:2] for rid in spec.ids])
    return {rid: (float(g[0]), float(g[1])) for rid, g in zip(spec.ids, goals, strict=True)}


class RobotDriver:
    """Drives robot ``robot_id``: the rules of the module docstring around its navigator.

    ``navigator`` is a pipeline name of ``fleet.control.navigator.NAVIGATORS``;
    ``stale_after_s`` bounds the age of a neighbour's online state (s since arrival);
    ``book`` is a pose book shared with other drivers of the same process (a private one by
    default). The driver owns the robot's :class:`~fleet.control.navigator.Navigator` and, in
    the online style, its :class:`~fleet.control.online.OnlineTracker` (``tracker``, None in the
    goal style).
    """

    def __init__(
        self,
        spec: FleetSpec,
        robot_id: int,
        navigator: str = "full",
        config: AvoidanceConfig | None = None,
        stale_after_s: float = STALE_STATE_S,
        book: PoseBook | None = None,
    ) -> None:
        self.spec = spec
        self.robot_id = robot_id
        self.index = spec.index(robot_id)
        self.neighbours: tuple[int, ...] = tuple(spec.neighbours(robot_id))
        self._pipeline, self._config = navigator, config
        self.navigator = self._new_navigator()
        self.tracker = self._new_tracker()
        self.book = book if book is not None else PoseBook(spec)
        self._stale_after_ns = round(stale_after_s * 1e9)
        self._states: dict[int, tuple[np.ndarray, int]] = {}
        self._own: PoseSample | None = None
        # (when, (reached, unreachable) flags) of the last goal published.
        self._goal_sent: tuple[int, tuple[bool, bool]] | None = None
        self.last: DriveResult | None = None
        # Scans with more discs than the model (a ring the scenario does not declare).
        self.scans_truncated = 0

    @property
    def model(self) -> RobotModel:
        """The robot's model."""
        return self.spec.models[self.index]

    @property
    def online(self) -> bool:
        """True in the online (hand-position consensus) style."""
        return self.tracker is not None

    @property
    def goal(self) -> tuple[float, float] | None:
        """The current goal of the robot centre (m), None before one is set; moves every step
        in the online style."""
        return self.navigator.goal

    @property
    def reached(self) -> bool:
        """The goal (goal style) or the formation slot (online style) is reached."""
        return self.navigator.reached

    @property
    def unreachable(self) -> bool:
        """The goal was found unreachable (never reported as reached)."""
        return self.navigator.unreachable

    def set_goal(self, x_m: float, y_m: float) -> None:
        """Set the goal (m), goal style."""
        self.navigator.set_goal(x_m, y_m)

    def observe_pose(self, sample: PoseSample) -> None:
        """Any robot's pose (this one's or another's), arrived at ``sample.arrived_ns`` here.

        Raises:
            ControlError: the robot is not in the fleet.
        """
        self.book.observe(sample)
        if sample.robot_id == self.robot_id:
            self._note_own(sample)

    def set_limits(self, limits: RobotLimits) -> None:
        """The robot's own speed limits (its CONFIG, as its agent publishes them): commands
        stay within them where they are tighter than the model's."""
        self.navigator.set_limits(limits)

    def adopt_discs(self, n_discs: int) -> bool:
        """The robot reports ``n_discs`` sonar discs (a P3-AT's rear ring that the scenario
        does not declare): drive on all of them when its model has a ring of that many
        (:func:`~fleet.control.models.with_discs`). The navigator is rebuilt on that model,
        with the same goal and limits (call it on the first scan: the navigator's memory
        starts over, and so does the online state, from the next pose). True when the model
        changed."""
        model = with_discs(self.model, n_discs)
        if model is None or model.n_sonars == self.model.n_sonars:
            return False
        goal, limits = self.goal, self.navigator.limits
        k = self.index
        models = (*self.spec.models[:k], model, *self.spec.models[k + 1 :])
        self.spec = replace(self.spec, models=models)
        self.navigator = self._new_navigator()
        self.navigator.set_limits(limits)
        self.tracker = self._new_tracker()
        if goal is not None and self.tracker is None:
            self.navigator.set_goal(*goal)
        return True

    def observe_reached(self, robot_id: int, reached: bool) -> None:
        """Whether another robot holds its goal (its goal message), for making way."""
        self.book.observe_reached(robot_id, reached)

    def observe_state(
        self, robot_id: int, xi_xy: Sequence[float] | np.ndarray, arrived_ns: int
    ) -> None:
        """A neighbour's online information state ξ_j (m), arrived at ``arrived_ns`` (ns).

        States of robots this one does not listen to are ignored.
        """
        if robot_id in self.neighbours:
            self._states[robot_id] = (np.array(xi_xy[:2], dtype=float), int(arrived_ns))

    @property
    def has_pose(self) -> bool:
        """This robot's own pose has been seen (observed or stepped on)."""
        return self._own is not None

    def info_state(self) -> np.ndarray:
        """This robot's information state ξ_i (m) to share with its neighbours: the online
        state (:class:`~fleet.control.online.OnlineTracker`); in the goal style h_i - δ_i of
        the newest pose (eq. 3).

        Raises:
            ControlError: no pose of this robot seen yet (:attr:`has_pose`).
        """
        own = self._own
        if own is None:
            raise ControlError(f"robot {self.robot_id} has no information state before its pose")
        if self.tracker is None:
            offset_m = self.spec.offsets_m[self.index]
            return hand_state(own.x_m, own.y_m, own.theta_rad, self.spec.hand_length_m, offset_m)
        # A tracker rebuilt since the newest pose (adopt_discs) starts from that pose.
        self.tracker.start(own.x_m, own.y_m, own.theta_rad)
        return self.tracker.state()

    def step(self, pose: PoseSample, scan: SonarSample, now_ns: int) -> DriveResult:
        """The command answering this robot's sample ``pose.seq`` (its pose, and its sonar).

        ``now_ns`` is the time of the step on the caller's clock, the one arrival times use.
        """
        self._note_own(pose)
        robot_time_s = pose.seq * SIP_PERIOD_S
        ranges_m, ages_s = scan.ranges_m, scan.ages_s
        n_discs = self.model.n_sonars
        if len(ranges_m) > n_discs:
            # A ring the scenario does not declare (a P3-AT's rear ring): the model's discs
            # come first (0-7 front), so the navigator sees exactly the geometry it knows.
            self.scans_truncated += 1
            ranges_m, ages_s = ranges_m[:n_discs], ages_s[:n_discs]
        if not sonar_fresh(ages_s, n_discs):
            return self._hold(robot_time_s, _REASON_SONAR)
        if self.tracker is None and self.goal is None:
            return self._hold(robot_time_s, _REASON_GOAL)
        hand: tuple[float, float] | None = None
        may_reach = True
        ages: dict[int, float] = {}
        if self.tracker is not None:
            fresh = {j: s for j, s in self._states.items() if now_ns - s[1] <= self._stale_after_ns}
            missing = tuple(j for j in self.neighbours if j not in fresh)
            if missing:
                return self._hold(robot_time_s, f"waiting for neighbours {list(missing)}", missing)
            ages = {j: max(0, now_ns - fresh[j][1]) / 1e9 for j in self.neighbours}
            neighbour_xi = {j: fresh[j][0] for j in self.neighbours}
            target = self.tracker.step(
                pose.x_m, pose.y_m, pose.theta_rad, neighbour_xi, robot_time_s
            )
            self.navigator.set_goal(*target.goal_m)
            hand, may_reach = target.hand_m_s, target.settled
        others = (
            self.book.sightings(self.robot_id, pose.x_m, pose.y_m, now_ns)
            if self.navigator.sees_robots
            else ()
        )
        cmd = self.navigator.step(
            NavInput(
                pose.x_m, pose.y_m, pose.theta_rad, ranges_m, robot_time_s, others, hand, may_reach
            )
        )
        self.last = DriveResult(
            cmd.v_m_s,
            cmd.omega_rad_s,
            cmd.status,
            "",
            robot_time_s,
            neighbour_ages_s=ages,
            others=others,
        )
        return self.last

    def goal_due(self, now_ns: int) -> GoalUpdate | None:
        """The goal to publish at ``now_ns``, or None: at most every 0.5 s, and at once when the
        reached or unreachable flag changed. A returned update counts as published."""
        goal = self.goal
        if goal is None:
            return None
        flags = (self.reached, self.unreachable)
        sent = self._goal_sent
        if sent is not None and now_ns - sent[0] < GOAL_PERIOD_NS and sent[1] == flags:
            return None
        self._goal_sent = (now_ns, flags)
        changed = sent is not None and sent[1][0] != flags[0]
        return GoalUpdate(goal[0], goal[1], self.spec.tolerance_m, flags[0], changed, flags[1])

    def _new_navigator(self) -> Navigator:
        return Navigator(
            self.model,
            self.index + 1,
            self.spec.tolerance_m,
            self._config,
            pipeline=self._pipeline,
            hand_length_m=self.spec.hand_length_m,
        )

    def _new_tracker(self) -> OnlineTracker | None:
        if self.spec.style != "online":
            return None
        return OnlineTracker(self.spec, self.robot_id, self.navigator.cruise_m_s)

    def _note_own(self, pose: PoseSample) -> None:
        """Keep this robot's newest pose; the online state starts at the first one seen
        (eq. 3), not at the first step."""
        self._own = pose
        if self.tracker is not None:
            self.tracker.start(pose.x_m, pose.y_m, pose.theta_rad)

    def _hold(self, robot_time_s: float, reason: str, waiting: tuple[int, ...] = ()) -> DriveResult:
        self.last = DriveResult(0.0, 0.0, None, reason, robot_time_s, waiting)
        return self.last


class DriverGroup:
    """The drivers of every robot of a fleet in one process (the master, the in-process runner).

    They share one :class:`PoseBook`, which reads each robot's reached flag from its driver
    when it builds a sighting; :meth:`share_states` hands each driver its neighbours' current
    online states, as a decentralized agent would receive them.
    """

    def __init__(
        self,
        spec: FleetSpec,
        navigator: str = "full",
        config: AvoidanceConfig | None = None,
        reached: Callable[[int], bool] | None = None,
    ) -> None:
        self.spec = spec
        # ``reached``: where the sightings' flags come from instead of the drivers (a replay
        # gives the flags its recorded master's steps saw).
        self.book = PoseBook(spec, reached=reached or self._reached)
        self.drivers = {
            rid: RobotDriver(spec, rid, navigator, config, book=self.book) for rid in spec.ids
        }

    def observe_pose(self, sample: PoseSample) -> None:
        """A robot's pose, arrived at ``sample.arrived_ns`` (ns), for every driver.

        Raises:
            ControlError: the robot is not in the fleet.
        """
        self._driver(sample.robot_id).observe_pose(sample)

    def share_states(self, now_ns: int, to: Iterable[int] | None = None) -> None:
        """Online style: give every driver (or those in ``to``) its neighbours' current states.

        All states are read before any driver steps when called once per control instant (a
        synchronous update, as in-process); the master calls it just before each robot's step.
        """
        if self.spec.style != "online":
            return
        for rid in self.drivers if to is None else to:
            driver = self.drivers[rid]
            for j in driver.neighbours:
                if self.drivers[j].has_pose:
                    driver.observe_state(j, self.drivers[j].info_state(), now_ns)

    def fix_goals(self) -> dict[int, tuple[float, float]]:
        """Goal style: set every robot's goal from the poses seen so far (closed form, eq. 2).

        Raises:
            ControlError: a robot has not been seen yet.
        """
        seen = {rid: p for rid in self.spec.ids if (p := self.book.position(rid)) is not None}
        goals = first_pose_goals(self.spec, seen)
        for rid, (x, y) in goals.items():
            self.drivers[rid].set_goal(x, y)
        return goals

    def step(self, pose: PoseSample, scan: SonarSample, now_ns: int) -> DriveResult:
        """Robot ``pose.robot_id``'s :meth:`RobotDriver.step`.

        Raises:
            ControlError: the robot is not in the fleet.
        """
        return self._driver(pose.robot_id).step(pose, scan, now_ns)

    def goals_due(self, now_ns: int) -> dict[int, GoalUpdate]:
        """Robot id -> goal to publish at ``now_ns`` (see :meth:`RobotDriver.goal_due`)."""
        due = {rid: d.goal_due(now_ns) for rid, d in self.drivers.items()}
        return {rid: u for rid, u in due.items() if u is not None}

    def _driver(self, robot_id: int) -> RobotDriver:
        driver = self.drivers.get(robot_id)
        if driver is None:
            raise ControlError(f"robot {robot_id} is not in this fleet {list(self.spec.ids)}")
        return driver

    def _reached(self, robot_id: int) -> bool:
        return self.drivers[robot_id].reached
