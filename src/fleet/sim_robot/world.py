"""The simulated physical world: unicycle robots, static obstacles, sonar, contacts, odometry.

Pure numpy, no I/O, deterministic given the ``numpy.random.Generator`` it is built with.

Conventions (all SI: m, rad, m/s, rad/s; time is an integer count of ns since the start):
- Robots are unicycles (the P3-AT's skid steer is approximated as one) limited by their
  model's speeds and accelerations, integrated with a midpoint heading at ``dt_s`` (<= 20 ms).
- A robot's footprint is its model's ``length_m`` x ``width_m`` rectangle centred on its pose.
- Obstacles are boxes, circles and walls; a wall is a rectangle ``thickness_m`` thick around
  its segment, extended by half its thickness at both ends so that walls meeting at a corner
  close it.
- Blocking: a robot whose next pose would overlap an obstacle or another robot does not move
  that step and its velocity drops to 0 (a stall, as a Pioneer pushing a box). It then creeps
  up to the surface as it re-accelerates, so it comes to rest touching it within a few mm. A
  robot already overlapping something (e.g. placed there by :meth:`World.set_pose`) may move
  freely so that it can be driven out.
- Contacts are counted as events: a pair (robot-robot or robot-obstacle) starts touching when
  a step finds their footprints overlapping (attempted or actual) and stops touching once
  they are more than ``CONTACT_RELEASE_M`` apart; the hysteresis makes a robot resting
  against, or pushing into, a box count once.
- Odometry is integrated as a Pioneer's encoders measure the motion (docs/odometry.md): each
  step's true motion is split into the two wheels' travel (over the robot's true effective
  wheelbase, less a skid-steered robot's rotation slip), each wheel's travel is scaled by its
  encoder's error, and the odometry integrates those readings over the wheelbase it assumes
  (ARIA's DiffConvFactor). The errors (:class:`OdometryErrors`) are systematic: drawn once per
  robot from the world's seed and the robot id (``NoiseConfig.odom_*_error_*``), or given
  exactly (``odometry_errors``, :meth:`World.set_odometry_errors`); white multiplicative noise
  per step (``odom_v_std_frac``, ``odom_omega_std_frac``) comes on top. Here it is kept in
  the world frame, starting at the scenario start pose, so
  that truth and odometry can be compared (the Zenoh truth carries it); the ARCOS server
  reports it per connection relative to the pose at OPEN/SETO, starting at (0, 0, 0) as a
  real Pioneer or MobileSim does. :meth:`World.reset_odometry` sets it to (0, 0, 0). Ground
  truth is separate.

The world is a facade over its parts, each for one thing: :class:`~.kinematics.Kinematics`
(motion, odometry and its errors), :class:`~.contacts.Contacts` (blocking, contact events),
:class:`~.clearances.Clearances` (distances) and :class:`~.sonar_ring.SonarRing` (discs,
firing order, the cast), over the fixed :mod:`~.shapes`.

In-process runs step it well over a hundred times faster than real time, and with a handful
of robots numpy's per-call overhead outweighs the arithmetic: so the world keeps its hot paths
on flat 1-D arrays, tests the few near pairs' overlaps in scalar Python,
and reuses what depends on the poses alone (sonar echoes, clearances) while no robot moves,
as well as a whole step of a fleet that stays exactly as it is. None of it changes a number:
the same seed gives the same trajectories, contacts and ranges, bit for bit,
as computing everything every time.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence

import numpy as np

from fleet.control.models import RobotModel, get_model
from fleet.schemas.config import Scenario
from fleet.sim_robot.clearances import Clearances
from fleet.sim_robot.contacts import CONTACT_RELEASE_M, Contacts
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.kinematics import (
    SKID_STEER_MODELS,
    Kinematics,
    OdometryErrors,
    RobotState,
    draw_odometry_errors,
    odometry_wheelbase_m,
)
from fleet.sim_robot.shapes import Bodies, Obstacles
from fleet.sim_robot.sonar_ring import SonarRing

__all__ = [
    "CONTACT_RELEASE_M",
    "SKID_STEER_MODELS",
    "STALL_WINDOW_NS",
    "OdometryErrors",
    "RobotState",
    "World",
    "draw_odometry_errors",
    "odometry_wheelbase_m",
]

# A robot reports a stall if it was blocked within this window (one SIP period).
STALL_WINDOW_NS = 100_000_000
_MAX_DT_S = 0.02


class World:
    """Every robot and obstacle of a scenario, advanced in fixed steps of ``dt_s`` (s).

    Robots are addressed by their scenario id. Methods given an unknown id raise
    :class:`SimError`. The robots ``rear_ring`` names carry the rear sonar ring
    (``get_model(name, rear_ring=True)``: a P3-AT then has 16 discs).
    """

    def __init__(
        self,
        scenario: Scenario,
        rng: np.random.Generator,
        dt_s: float = _MAX_DT_S,
        rays_per_beam: int = 5,
        odometry_errors: Mapping[int, OdometryErrors] | None = None,
        rear_ring: Collection[int] = (),
    ) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= _MAX_DT_S + 1e-12):
            raise SimError(f"dt_s must be in (0, {_MAX_DT_S}] s, got {dt_s}")
        self.scenario = scenario
        self.dt_ns = round(dt_s * 1e9)
        self.dt_s = self.dt_ns / 1e9
        self.time_ns = 0
        self.ids: tuple[int, ...] = scenario.ids
        self._index = {rid: i for i, rid in enumerate(self.ids)}
        self.models: tuple[RobotModel, ...] = tuple(
            get_model(r.model, rear_ring=r.id in rear_ring, defined=scenario.models)
            for r in scenario.robots
        )
        obstacles, bodies = Obstacles(scenario.obstacles), Bodies(self.models)
        # Index order of obstacles everywhere: rectangles (boxes, walls), then circles.
        self.obstacle_names: tuple[str, ...] = obstacles.names
        self._kin = Kinematics(scenario, self.models, rng, self.dt_s, odometry_errors or {})
        self._contacts = Contacts(obstacles, bodies)
        self._clearances = Clearances(self._kin, obstacles, bodies)
        self._sonar = SonarRing(
            self._kin, self.models, (obstacles, bodies), scenario.noise, rng, rays_per_beam
        )
        self.rays_per_beam = rays_per_beam
        # The last step left every pose and velocity as it was, touching nothing, and no
        # command or pose has changed since: the next step would compute the same numbers
        # again (a parked or deadlocked fleet), so it only advances time and odometry.
        self._fixed = False

    # ------------------------------------------------------------------------- accessors
    def index(self, robot_id: int) -> int:
        """Position of ``robot_id`` in scenario order (0-based).

        Raises:
            SimError: no robot has that id.
        """
        try:
            return self._index[robot_id]
        except KeyError:
            raise SimError(f"no robot {robot_id!r} in this world; ids: {list(self.ids)}") from None

    def model(self, robot_id: int) -> RobotModel:
        """The model of ``robot_id``."""
        return self.models[self.index(robot_id)]

    @property
    def time_s(self) -> float:
        """Simulated time (s) since the start."""
        return self.time_ns / 1e9

    @property
    def contact_events_robot_robot(self) -> int:
        """Robot-robot contacts begun so far."""
        return self._contacts.events_robot_robot

    @property
    def contact_events_robot_obstacle(self) -> int:
        """Robot-obstacle contacts begun so far."""
        return self._contacts.events_robot_obstacle

    def truth(self, robot_id: int) -> RobotState:
        """True pose and velocity of ``robot_id``."""
        return self._kin.truth(self.index(robot_id))

    def odometry(self, robot_id: int) -> RobotState:
        """Odometry pose of ``robot_id`` with the velocities its encoders measured last step."""
        return self._kin.odometry(self.index(robot_id))

    def odometry_errors(self, robot_id: int) -> OdometryErrors:
        """The systematic odometry errors of ``robot_id`` (drawn or given)."""
        return self._kin.odometry_errors[self.index(robot_id)]

    def set_odometry_errors(self, robot_id: int, errors: OdometryErrors) -> None:
        """Give ``robot_id`` these systematic odometry errors from the next step on."""
        self._kin.set_odometry_errors(self.index(robot_id), errors)
        self._fixed = False

    def motors_enabled(self, robot_id: int) -> bool:
        """Whether ``robot_id``'s motors are enabled."""
        return bool(self._kin.enabled[self.index(robot_id)])

    def is_stalled(self, robot_id: int, window_ns: int = STALL_WINDOW_NS) -> bool:
        """Whether ``robot_id`` was blocked (stalled) within the last ``window_ns`` ns."""
        return bool(self.time_ns - self._kin.last_block_ns[self.index(robot_id)] <= window_ns)

    def in_contact(self, robot_id: int) -> bool:
        """Whether ``robot_id`` is currently touching an obstacle or another robot."""
        return self._contacts.in_contact(self.index(robot_id))

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        """Pairs currently touching, as ("robot<id>", "robot<id>" | "box<k>" | "wall<k>" | ...)."""
        return self._contacts.pairs(self.ids)

    # -------------------------------------------------------------------------- commands
    def set_command(self, robot_id: int, v_m_s: float, omega_rad_s: float) -> None:
        """Target velocities (m/s, rad/s), clamped to the model limits; non-finite means stop.

        Ignored while the robot's motors are disabled.
        """
        i = self.index(robot_id)
        if not self._kin.enabled[i]:
            return
        v, w = self.models[i].clamp(float(v_m_s), float(omega_rad_s))
        if self._kin.set_command(i, v, w):
            self._fixed = False

    def set_motors(self, robot_id: int, enabled: bool) -> None:
        """Enable or disable the motors; either way the target velocity becomes 0."""
        self._kin.set_motors(self.index(robot_id), enabled)
        self._fixed = False

    def set_pose(self, robot_id: int, x_m: float, y_m: float, theta_rad: float) -> None:
        """Move the TRUE pose (m, m, rad) of ``robot_id`` (SIM_SET_POSE); odometry is untouched.

        Raises:
            SimError: a non-finite coordinate.
        """
        i = self.index(robot_id)
        if not all(math.isfinite(a) for a in (x_m, y_m, theta_rad)):
            raise SimError(f"pose must be finite, got ({x_m}, {y_m}, {theta_rad})")
        self._kin.set_pose(i, x_m, y_m, theta_rad)
        self._fixed = False

    def reset_odometry(self, robot_id: int) -> None:
        """Set ``robot_id``'s odometry pose to (0, 0, 0) (ARCOS SETO)."""
        self._kin.reset_odometry(self.index(robot_id))
        self._fixed = False

    # ---------------------------------------------------------------------------- motion
    def step(self, n: int = 1) -> None:
        """Advance the world by ``n`` steps of ``dt_s``.

        Raises:
            SimError: ``n`` is negative.
        """
        if n < 0:
            raise SimError(f"cannot step a negative number of times ({n})")
        for _ in range(n):
            self._step_once()

    def _step_once(self) -> None:
        kin = self._kin
        if self._fixed:
            kin.step_odometry()
            self.time_ns += self.dt_ns
            return
        x, y, th, v0, w0 = kin.x, kin.y, kin.th, kin.v, kin.w
        motion = kin.propose()
        block = self._contacts.resolve(x, y, th, motion)
        still = kin.commit(motion, block.moved, self.time_ns + self.dt_ns)
        self.time_ns += self.dt_ns
        self._contacts.update(block, kin.x, kin.y, kin.th)
        self._fixed = (
            still
            and kin.v.tobytes() == v0.tobytes()
            and kin.w.tobytes() == w0.tobytes()
            and not block.touching
            and not self._contacts.open
        )

    # ------------------------------------------------------------------------ clearances
    def min_obstacle_clearance(self, robot_id: int) -> float:
        """Distance (m) from ``robot_id``'s footprint to the nearest obstacle.

        0 when overlapping, ``inf`` in a world without obstacles.
        """
        return float(self._clearances.get()[0][self.index(robot_id)])

    def obstacle_clearances(self) -> np.ndarray:
        """:meth:`min_obstacle_clearance` of every robot at once, (N,) in scenario order (m)."""
        return self._clearances.get()[0].copy()

    def robot_separation(self, id_a: int, id_b: int) -> float:
        """Footprint-to-footprint distance (m) between two robots (exact; 0 when overlapping)."""
        return self._clearances.separation(self.index(id_a), self.index(id_b))

    def robot_separations(self) -> np.ndarray:
        """(N, N) footprint-to-footprint distances (m), scenario order; ``inf`` on the diagonal."""
        return self._clearances.get()[1].copy()

    # ----------------------------------------------------------------------------- sonar
    def sonar_ranges(self, robot_id: int, discs: np.ndarray | None = None) -> np.ndarray:
        """Ranges (m) of ``robot_id``'s discs (indices ``discs``, all when None), in that order.

        Each is the nearest echo within the model's beam, clipped to [sonar_min_m, sonar_max_m];
        no echo (or a dropout) reads sonar_max_m.
        """
        return self.sonar_batch({robot_id: discs})[robot_id]

    def sonar_batch(self, requests: Mapping[int, np.ndarray | None]) -> dict[int, np.ndarray]:
        """Ranges (m) for several robots in one vectorized cast: {robot_id: disc indices or None}.

        Raises:
            SimError: an unknown robot id or a disc index outside the robot's ring.
        """
        if not requests:
            return {}
        sonar = self._sonar
        rings = []
        for rid, discs in requests.items():
            i = self.index(rid)
            rings.append((i, sonar.local_discs(i, discs)))
        # Every index must fall inside its own robot's ring (checked once all ids are known).
        for (i, local), rid in zip(rings, requests, strict=True):
            if local and (min(local) < 0 or max(local) >= sonar.sizes[i]):
                raise SimError(f"robot {rid} was asked for discs outside its ring: {requests[rid]}")
        return dict(zip(requests, sonar.batch(rings), strict=True))

    def sonar_all(self) -> dict[int, np.ndarray]:
        """Every disc of every robot: {robot_id: ranges (m)}."""
        return dict(zip(self.ids, self._sonar.all(), strict=True))

    def fire_sonars(
        self, robot_ids: Sequence[int] | None = None
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Fire the next disc of each 8-disc array of ``robot_ids`` (all when None), as ARCOS.

        Call it every ``FIRING_PERIOD_NS`` (40 ms) of simulated time: each array fires its
        discs in order (P3-DX: 0-7 front and 8-15 rear; P3-AT: 0-7), one per call, so a sweep
        takes 320 ms. Returns {robot_id: (disc indices, ranges in m)}.
        """
        rows = None
        if robot_ids is not None:
            rows = np.array([self.index(r) for r in robot_ids], dtype=np.int64)
            if rows.shape[0] == 0:
                return {}
        return {self.ids[r]: (discs, ranges) for r, discs, ranges in self._sonar.fire(rows)}

    def reset_sonar_cycle(self, robot_id: int) -> None:
        """Restart ``robot_id``'s firing sequence at the first disc of each array."""
        self._sonar.reset_cycle(self.index(robot_id))
