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
- Odometry is integrated from the robot's actual velocities, optionally with multiplicative
  noise per step. Here it is kept in the world frame, starting at the scenario start pose, so
  that truth and odometry can be compared (the Zenoh truth carries it); the ARCOS server
  reports it per connection relative to the pose at OPEN/SETO, starting at (0, 0, 0) as a
  real Pioneer or MobileSim does. :meth:`World.reset_odometry` sets it to (0, 0, 0). Ground
  truth is separate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fleet.control.models import RobotModel, get_model
from fleet.schemas.config import Scenario
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.geometry import (
    point_rect_distance,
    rect_circle_overlap,
    rect_pair_overlap,
    rect_rect_distance,
    rect_vertices,
    rects_overlap,
    unit,
)
from fleet.sim_robot.sonar import ARRAY_SIZE, beam_offsets, cast_discs

__all__ = ["CONTACT_RELEASE_M", "STALL_WINDOW_NS", "RobotState", "World"]

# Larger than the longest step a robot can take (1.2 m/s x 20 ms), so a robot stalled against a
# surface stays "touching" while it creeps.
CONTACT_RELEASE_M = 0.03
# A robot reports a stall if it was blocked within this window (one SIP period).
STALL_WINDOW_NS = 100_000_000
_MAX_DT_S = 0.02
_NO_PAIRS = np.zeros(0, dtype=np.int64)
# Up to this many pairs, exact overlap tests run one by one in scalar Python (bit-identical to
# the numpy tests, and cheaper than numpy's per-call overhead for so few).
_SCALAR_PAIRS = 16
# Pairs whose bounding circles are this much (m) apart cannot overlap: no exact test needed.
_BOUND_SLACK_M = 0.01


@dataclass(frozen=True)
class RobotState:
    """A planar pose (m, m, rad) with linear (m/s) and angular (rad/s) velocity."""

    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float


def _wrap(theta: np.ndarray) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


class World:
    """Every robot and obstacle of a scenario, advanced in fixed steps of ``dt_s`` (s).

    Robots are addressed by their scenario id. Methods given an unknown id raise
    :class:`SimError`.
    """

    def __init__(
        self,
        scenario: Scenario,
        rng: np.random.Generator,
        dt_s: float = _MAX_DT_S,
        rays_per_beam: int = 5,
    ) -> None:
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= _MAX_DT_S + 1e-12):
            raise SimError(f"dt_s must be in (0, {_MAX_DT_S}] s, got {dt_s}")
        self.scenario = scenario
        self._rng = rng
        self.dt_ns = round(dt_s * 1e9)
        self.dt_s = self.dt_ns / 1e9
        self.time_ns = 0
        self.ids: tuple[int, ...] = scenario.ids
        self._index = {rid: i for i, rid in enumerate(self.ids)}
        self.models: tuple[RobotModel, ...] = tuple(get_model(r.model) for r in scenario.robots)
        self._init_robots()
        self._init_obstacles()
        self._init_sonar(rays_per_beam)
        noise = scenario.noise
        self._range_std = noise.sonar_range_std_m
        self._dropout = noise.sonar_dropout_prob
        incidence = math.radians(noise.specular_max_incidence_deg)
        # A 90 deg limit sees everything; skip the test rather than compare against cos(90) ~ 6e-17.
        self._cos_incidence = 0.0 if incidence >= math.pi / 2 else math.cos(incidence)
        self._odom_v_std = noise.odom_v_std_frac
        self._odom_w_std = noise.odom_omega_std_frac
        n = len(self.ids)
        self._rr_contact = np.zeros((n, n), dtype=bool)
        self._ro_contact = np.zeros((n, len(self.obstacle_names)), dtype=bool)
        # Counts of open contacts, so that a contact-free step skips the bookkeeping.
        self._n_ro_contacts = 0
        self._n_rr_contacts = 0
        self.contact_events_robot_robot = 0
        self.contact_events_robot_obstacle = 0
        self._last_block_ns = np.full(n, -(2**62), dtype=np.int64)

    # ----------------------------------------------------------------------------- setup
    def _init_robots(self) -> None:
        specs = self.scenario.robots
        self._x = np.array([s.start_m[0] for s in specs], dtype=float)
        self._y = np.array([s.start_m[1] for s in specs], dtype=float)
        self._th = _wrap(np.array([s.heading_rad for s in specs], dtype=float))
        n = len(specs)
        self._v = np.zeros(n)
        self._w = np.zeros(n)
        self._v_cmd = np.zeros(n)
        self._w_cmd = np.zeros(n)
        self._enabled = np.zeros(n, dtype=bool)
        self._ox, self._oy, self._oth = self._x.copy(), self._y.copy(), self._th.copy()
        self._ov = np.zeros(n)
        self._ow = np.zeros(n)
        m = self.models
        # Largest velocity changes per step (m/s, rad/s).
        self._acc_dt = np.array([r.max_accel_m_s2 for r in m]) * self.dt_s
        self._dec_dt = np.array([r.max_decel_m_s2 for r in m]) * self.dt_s
        self._alpha_dt = np.array([r.max_alpha_rad_s2 for r in m]) * self.dt_s
        self._neg_alpha_dt = -self._alpha_dt
        self._half = np.array([[0.5 * r.length_m, 0.5 * r.width_m] for r in m])
        self._half_t: list[tuple[float, float]] = [(h[0], h[1]) for h in self._half.tolist()]
        self._bound = np.array([r.radius_m for r in m])
        # Footprints (centres, unit x axes, corners) at the current true poses, when computed.
        self._fp: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _init_obstacles(self) -> None:
        obs = self.scenario.obstacles
        centres, halves, yaws, names = [], [], [], []
        for i, box in enumerate(obs.boxes):
            centres.append(box.center_m)
            halves.append((0.5 * box.size_m[0], 0.5 * box.size_m[1]))
            yaws.append(math.radians(box.yaw_deg))
            names.append(f"box{i}")
        for i, wall in enumerate(obs.walls):
            (x0, y0), (x1, y1) = wall.start_m, wall.end_m
            length = math.hypot(x1 - x0, y1 - y0)
            centres.append((0.5 * (x0 + x1), 0.5 * (y0 + y1)))
            halves.append((0.5 * (length + wall.thickness_m), 0.5 * wall.thickness_m))
            yaws.append(math.atan2(y1 - y0, x1 - x0))
            names.append(f"wall{i}")
        self._obs_c = np.array(centres, dtype=float).reshape(-1, 2)
        self._obs_h = np.array(halves, dtype=float).reshape(-1, 2)
        self._obs_u = unit(np.array(yaws, dtype=float)).reshape(-1, 2)
        self._circ_c = np.array([c.center_m for c in obs.circles], dtype=float).reshape(-1, 2)
        self._circ_r = np.array([c.radius_m for c in obs.circles], dtype=float)
        names += [f"circle{i}" for i in range(len(obs.circles))]
        # Index order of obstacles everywhere: rectangles (boxes, walls), then circles.
        self.obstacle_names: tuple[str, ...] = tuple(names)
        self._n_rects = self._obs_c.shape[0]
        self._obs_bound = np.hypot(self._obs_h[:, 0], self._obs_h[:, 1])
        # Broad phase: squared sums of bounding radii, robot x obstacle and robot x robot.
        # Pairs farther apart than these cannot touch; the diagonal (and lower triangle) of
        # the robot matrix is -1 so that each pair is tested once and never with itself.
        all_c = np.concatenate((self._obs_c, self._circ_c))
        self._all_obs_x, self._all_obs_y = all_c[:, 0].copy(), all_c[:, 1].copy()
        all_bound = np.concatenate((self._obs_bound, self._circ_r))
        self._near_obs2 = (self._bound[:, None] + all_bound[None, :]) ** 2
        near_rr = (self._bound[:, None] + self._bound[None, :]) ** 2
        self._near_rr2 = np.where(np.triu(np.ones_like(near_rr, dtype=bool), 1), near_rr, -1.0)
        # Exact tests of fixed rectangles from scalar tuples; their corners never change.
        self._obs_t: list[tuple[tuple[float, float], ...]] = [
            ((c[0], c[1]), (h[0], h[1]), (u[0], u[1]))
            for c, h, u in zip(
                self._obs_c.tolist(), self._obs_h.tolist(), self._obs_u.tolist(), strict=True
            )
        ]
        self._obs_vertices = rect_vertices(self._obs_c, self._obs_h, self._obs_u)
        # Clearance overlap tests: pairs nearer than this (squared, m^2) get an exact test.
        slack = _BOUND_SLACK_M
        self._touch_obs2 = (self._bound[:, None] + self._obs_bound[None, :] + slack) ** 2
        touch_rr = (self._bound[:, None] + self._bound[None, :] + slack) ** 2
        self._touch_rr2 = np.where(np.eye(touch_rr.shape[0], dtype=bool), -1.0, touch_rr)

    def _init_sonar(self, rays_per_beam: int) -> None:
        xy, th, owner, offsets, lo, hi, base = [], [], [], [], [], [], []
        count = 0
        for i, m in enumerate(self.models):
            base.append(count)
            count += m.n_sonars
            xy.append(m.sonar_xy_m)
            th.append(m.sonar_heading_rad)
            owner.append(np.full(m.n_sonars, i))
            offsets.append(np.tile(beam_offsets(m.sonar_beam_rad, rays_per_beam), (m.n_sonars, 1)))
            lo.append(np.full(m.n_sonars, m.sonar_min_m))
            hi.append(np.full(m.n_sonars, m.sonar_max_m))
        self.rays_per_beam = rays_per_beam
        disc_xy = np.concatenate(xy)
        self._disc_x, self._disc_y = disc_xy[:, 0].copy(), disc_xy[:, 1].copy()
        self._disc_th = np.concatenate(th)
        self._disc_owner = np.concatenate(owner)
        self._disc_offsets = np.concatenate(offsets)
        self._disc_half_beam = np.abs(self._disc_offsets).max(axis=1)
        self._disc_min = np.concatenate(lo)
        self._disc_max = np.concatenate(hi)
        self._disc_base = np.array(base, dtype=np.int64)
        self._ring_size = np.array([m.n_sonars for m in self.models], dtype=np.int64)
        self._rings = [np.arange(m.n_sonars) for m in self.models]
        self._all_discs = np.arange(count)
        # Firing arrays of ARRAY_SIZE consecutive discs, robot by robot (see fire_sonars).
        arrays = [
            (i, first, min(ARRAY_SIZE, m.n_sonars - first))
            for i, m in enumerate(self.models)
            for first in range(0, m.n_sonars, ARRAY_SIZE)
        ]
        self._array_robot = np.array([a[0] for a in arrays], dtype=np.int64)
        self._array_first = np.array([a[1] for a in arrays], dtype=np.int64)
        self._array_size = np.array([a[2] for a in arrays], dtype=np.int64)
        self._fire_tick = np.zeros(len(self.models), dtype=np.int64)
        n = len(self.models)
        self._sonar_rects = (
            np.concatenate((self._obs_c, np.zeros((n, 2)))),
            np.concatenate((self._obs_h, self._half)),
            np.concatenate((self._obs_u, np.zeros((n, 2)))),
            np.concatenate((np.full(self._n_rects, -1), np.arange(n))),
            np.concatenate((self._obs_bound, self._bound)),
        )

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

    def truth(self, robot_id: int) -> RobotState:
        """True pose and velocity of ``robot_id``."""
        i = self.index(robot_id)
        return RobotState(
            float(self._x[i]), float(self._y[i]), float(self._th[i]), float(self._v[i]),
            float(self._w[i]),
        )  # fmt: skip

    def odometry(self, robot_id: int) -> RobotState:
        """Odometry pose of ``robot_id`` with the velocities its encoders measured last step."""
        i = self.index(robot_id)
        return RobotState(
            float(self._ox[i]), float(self._oy[i]), float(self._oth[i]), float(self._ov[i]),
            float(self._ow[i]),
        )  # fmt: skip

    def motors_enabled(self, robot_id: int) -> bool:
        """Whether ``robot_id``'s motors are enabled."""
        return bool(self._enabled[self.index(robot_id)])

    def is_stalled(self, robot_id: int, window_ns: int = STALL_WINDOW_NS) -> bool:
        """Whether ``robot_id`` was blocked (stalled) within the last ``window_ns`` ns."""
        return bool(self.time_ns - self._last_block_ns[self.index(robot_id)] <= window_ns)

    def in_contact(self, robot_id: int) -> bool:
        """Whether ``robot_id`` is currently touching an obstacle or another robot."""
        i = self.index(robot_id)
        return bool(self._ro_contact[i].any() or self._rr_contact[i].any())

    def contact_pairs(self) -> tuple[tuple[str, str], ...]:
        """Pairs currently touching, as ("robot<id>", "robot<id>" | "box<k>" | "wall<k>" | ...)."""
        pairs = []
        for i, j in zip(*np.nonzero(np.triu(self._rr_contact, 1)), strict=True):
            pairs.append((f"robot{self.ids[i]}", f"robot{self.ids[j]}"))
        for i, k in zip(*np.nonzero(self._ro_contact), strict=True):
            pairs.append((f"robot{self.ids[i]}", self.obstacle_names[k]))
        return tuple(pairs)

    # -------------------------------------------------------------------------- commands
    def set_command(self, robot_id: int, v_m_s: float, omega_rad_s: float) -> None:
        """Target velocities (m/s, rad/s), clamped to the model limits; non-finite means stop.

        Ignored while the robot's motors are disabled.
        """
        i = self.index(robot_id)
        if not self._enabled[i]:
            return
        self._v_cmd[i], self._w_cmd[i] = self.models[i].clamp(float(v_m_s), float(omega_rad_s))

    def set_motors(self, robot_id: int, enabled: bool) -> None:
        """Enable or disable the motors; either way the target velocity becomes 0."""
        i = self.index(robot_id)
        self._enabled[i] = bool(enabled)
        self._v_cmd[i] = 0.0
        self._w_cmd[i] = 0.0

    def set_pose(self, robot_id: int, x_m: float, y_m: float, theta_rad: float) -> None:
        """Move the TRUE pose (m, m, rad) of ``robot_id`` (SIM_SET_POSE); odometry is untouched.

        Raises:
            SimError: a non-finite coordinate.
        """
        i = self.index(robot_id)
        if not all(math.isfinite(a) for a in (x_m, y_m, theta_rad)):
            raise SimError(f"pose must be finite, got ({x_m}, {y_m}, {theta_rad})")
        self._x[i], self._y[i] = x_m, y_m
        self._th[i] = _wrap(np.float64(theta_rad))
        self._fp = None

    def reset_odometry(self, robot_id: int) -> None:
        """Set ``robot_id``'s odometry pose to (0, 0, 0) (ARCOS SETO)."""
        i = self.index(robot_id)
        self._ox[i] = self._oy[i] = self._oth[i] = 0.0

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

    def _footprints(self, x: np.ndarray, y: np.ndarray, th: np.ndarray):
        """Centres (N, 2) and unit x axes (N, 2) of footprints at poses (x, y, th)."""
        c = np.empty((x.shape[0], 2))
        c[:, 0], c[:, 1] = x, y
        return c, unit(th)

    def _footprint_cache(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (N, 2), unit x axes (N, 2) and corners (N, 4, 2) at the true poses (m)."""
        if self._fp is None:
            c, u = self._footprints(self._x, self._y, self._th)
            self._fp = (c, u, rect_vertices(c, self._half, u))
        return self._fp

    def _obstacle_pairs_overlap(
        self, i: np.ndarray, k: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> np.ndarray:
        """Overlap of robot i (at pose arrays x, y, th) with obstacle k, for each pair."""
        ks = k.tolist()
        if len(ks) <= _SCALAR_PAIRS and max(ks) < self._n_rects:
            xs, ys = x.tolist(), y.tolist()
            cs, ss = np.cos(th).tolist(), np.sin(th).tolist()
            half, obs = self._half_t, self._obs_t
            hits = [
                rect_pair_overlap((xs[a], ys[a]), half[a], (cs[a], ss[a]), *obs[b])
                for a, b in zip(i.tolist(), ks, strict=True)
            ]
            return np.array(hits, dtype=bool)
        c, u = self._footprints(x[i], y[i], th[i])
        h = self._half[i]
        out = np.empty(i.shape[0], dtype=bool)
        rect = k < self._n_rects
        if rect.any():
            kr = k[rect]
            out[rect] = rects_overlap(
                c[rect], h[rect], u[rect], self._obs_c[kr], self._obs_h[kr], self._obs_u[kr]
            )
        circ = ~rect
        if circ.any():
            kc = k[circ] - self._n_rects
            out[circ] = rect_circle_overlap(
                c[circ], h[circ], u[circ], self._circ_c[kc], self._circ_r[kc]
            )
        return out

    def _robot_pairs_overlap(
        self, i: np.ndarray, j: np.ndarray, x: np.ndarray, y: np.ndarray, th: np.ndarray
    ) -> np.ndarray:
        """Overlap of robots i and j (at pose arrays x, y, th), for each pair."""
        if i.shape[0] <= _SCALAR_PAIRS:
            xs, ys = x.tolist(), y.tolist()
            cs, ss = np.cos(th).tolist(), np.sin(th).tolist()
            half = self._half_t
            hits = [
                rect_pair_overlap(
                    (xs[a], ys[a]), half[a], (cs[a], ss[a]), (xs[b], ys[b]), half[b], (cs[b], ss[b])
                )
                for a, b in zip(i.tolist(), j.tolist(), strict=True)
            ]
            return np.array(hits, dtype=bool)
        ci, ui = self._footprints(x[i], y[i], th[i])
        cj, uj = self._footprints(x[j], y[j], th[j])
        return rects_overlap(ci, self._half[i], ui, cj, self._half[j], uj)

    def _near_robot_pairs(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pairs (i < j) of robots whose bounding circles overlap."""
        dx = x[:, None] - x[None, :]
        dy = y[:, None] - y[None, :]
        return np.nonzero(dx * dx + dy * dy < self._near_rr2)

    def _step_once(self) -> None:
        dt = self.dt_s
        x, y, th, v0, w0 = self._x, self._y, self._th, self._v, self._w
        # Targets are 0 while motors are disabled: set_motors zeroes them, set_command waits.
        v_t, w_t = self._v_cmd, self._w_cmd
        speeding_up = (np.abs(v_t) > np.abs(v0)) & (v_t * v0 >= 0.0)
        lim = np.where(speeding_up, self._acc_dt, self._dec_dt)
        v = v0 + np.minimum(np.maximum(v_t - v0, -lim), lim)
        w = w0 + np.minimum(np.maximum(w_t - w0, self._neg_alpha_dt), self._alpha_dt)
        mid = th + 0.5 * w * dt
        step = v * dt
        nx = x + step * np.cos(mid)
        ny = y + step * np.sin(mid)
        nth = _wrap(th + w * dt)
        changed = (v != 0.0) | (w != 0.0)

        # Robot x obstacle: bounding circles first, exact tests only for the few near pairs.
        blocked = np.zeros(len(self.ids), dtype=bool)
        ro_i, ro_k = _NO_PAIRS, _NO_PAIRS
        if self._near_obs2.shape[1]:
            dx = nx[:, None] - self._all_obs_x[None, :]
            dy = ny[:, None] - self._all_obs_y[None, :]
            ro_i, ro_k = np.nonzero(dx * dx + dy * dy < self._near_obs2)
        if ro_i.shape[0]:
            hit = self._obstacle_pairs_overlap(ro_i, ro_k, nx, ny, nth)
            ro_i, ro_k = ro_i[hit], ro_k[hit]
            if ro_i.shape[0]:
                # Pairs already overlapping before the step do not block (drive out freely).
                old = self._obstacle_pairs_overlap(ro_i, ro_k, x, y, th)
                stopper = ro_i[~old]
                blocked[stopper[changed[stopper]]] = True

        # Robot x robot: each pass reverts at least one moving robot, so n + 1 passes always
        # suffice; with every robot at its old pose only pre-existing overlaps remain.
        moved = ~blocked
        reverted = bool(blocked.any())
        rr_i, rr_j = _NO_PAIRS, _NO_PAIRS
        fx, fy, fth = nx, ny, nth
        for _ in range(len(self.ids) + 1):
            if reverted:
                fx, fy = np.where(moved, nx, x), np.where(moved, ny, y)
                fth = np.where(moved, nth, th)
            i, j = self._near_robot_pairs(fx, fy)
            if i.shape[0] == 0:
                break
            ov = self._robot_pairs_overlap(i, j, fx, fy, fth)
            i, j = i[ov], j[ov]
            if i.shape[0] == 0:
                break
            rr_i, rr_j = np.concatenate((rr_i, i)), np.concatenate((rr_j, j))
            new = ~self._robot_pairs_overlap(i, j, x, y, th)
            ends = np.concatenate((i[new], j[new]))
            newly = ends[moved[ends] & changed[ends]]
            if newly.shape[0] == 0:
                break
            moved[newly] = False
            reverted = True
        if reverted:
            blocked |= ~moved
            v[blocked] = 0.0
            w[blocked] = 0.0
            self._last_block_ns[blocked] = self.time_ns + self.dt_ns
            nx, ny, nth = np.where(moved, nx, x), np.where(moved, ny, y), np.where(moved, nth, th)
        self._x, self._y, self._th = nx, ny, nth
        self._fp = None
        self._v, self._w = v, w
        self._integrate_odometry(dt)
        self.time_ns += self.dt_ns
        self._update_contacts(ro_i, ro_k, rr_i, rr_j)

    def _integrate_odometry(self, dt: float) -> None:
        ov, ow = self._v, self._w
        if self._odom_v_std > 0.0:
            ov = ov * (1.0 + self._odom_v_std * self._rng.standard_normal(ov.shape[0]))
        if self._odom_w_std > 0.0:
            ow = ow * (1.0 + self._odom_w_std * self._rng.standard_normal(ow.shape[0]))
        mid = self._oth + 0.5 * ow * dt
        step = ov * dt
        self._ox = self._ox + step * np.cos(mid)
        self._oy = self._oy + step * np.sin(mid)
        self._oth = _wrap(self._oth + ow * dt)
        self._ov, self._ow = ov, ow

    def _update_contacts(
        self, ro_i: np.ndarray, ro_k: np.ndarray, rr_i: np.ndarray, rr_j: np.ndarray
    ) -> None:
        """Open contacts for overlapping pairs, close those now farther than the release gap.

        ``ro_i, ro_k`` are the robot-obstacle pairs and ``rr_i < rr_j`` the robot pairs that
        overlapped (attempted or actual) this step.
        """
        if ro_i.shape[0]:
            fresh = ~self._ro_contact[ro_i, ro_k]
            self.contact_events_robot_obstacle += int(fresh.sum())
        if self._n_ro_contacts or ro_i.shape[0]:
            stay = self._ro_contact.copy()
            stay[ro_i, ro_k] = False
            self._ro_contact[ro_i, ro_k] = True
            if stay.any():
                i, k = np.nonzero(stay)
                far = self._robot_obstacle_distance(i, k) > CONTACT_RELEASE_M
                self._ro_contact[i[far], k[far]] = False
            self._n_ro_contacts = int(self._ro_contact.sum())

        if rr_i.shape[0]:
            pairs = np.unique(np.stack((rr_i, rr_j), axis=1), axis=0)
            rr_i, rr_j = pairs[:, 0], pairs[:, 1]
            fresh = ~self._rr_contact[rr_i, rr_j]
            self.contact_events_robot_robot += int(fresh.sum())
        if self._n_rr_contacts or rr_i.shape[0]:
            stay = np.triu(self._rr_contact, 1)
            stay[rr_i, rr_j] = False
            self._rr_contact[rr_i, rr_j] = True
            self._rr_contact[rr_j, rr_i] = True
            if stay.any():
                i, j = np.nonzero(stay)
                c, u, _ = self._footprint_cache()
                h = self._half
                far = rect_rect_distance(c[i], h[i], u[i], c[j], h[j], u[j]) > CONTACT_RELEASE_M
                self._rr_contact[i[far], j[far]] = False
                self._rr_contact[j[far], i[far]] = False
            self._n_rr_contacts = int(np.triu(self._rr_contact, 1).sum())

    # ------------------------------------------------------------------------ clearances
    def _robot_obstacle_distance(self, i: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Footprint-to-obstacle distances (m) for pairs (robot index i, obstacle index k)."""
        c, u, _ = self._footprint_cache()
        c, u = c[i], u[i]
        h = self._half[i]
        out = np.empty(i.shape[0])
        rect = k < self._n_rects
        if rect.any():
            kr = k[rect]
            out[rect] = rect_rect_distance(
                c[rect], h[rect], u[rect], self._obs_c[kr], self._obs_h[kr], self._obs_u[kr]
            )
        if (~rect).any():
            kc = k[~rect] - self._n_rects
            d = point_rect_distance(self._circ_c[kc], c[~rect], h[~rect], u[~rect])
            out[~rect] = np.maximum(d - self._circ_r[kc], 0.0)
        return out

    def min_obstacle_clearance(self, robot_id: int) -> float:
        """Distance (m) from ``robot_id``'s footprint to the nearest obstacle.

        0 when overlapping, ``inf`` in a world without obstacles.
        """
        return float(self._clearances(np.array([self.index(robot_id)]))[0])

    def obstacle_clearances(self) -> np.ndarray:
        """:meth:`min_obstacle_clearance` of every robot at once, (N,) in scenario order (m)."""
        return self._clearances(np.arange(len(self.ids)))

    def _clearances(self, rows: np.ndarray) -> np.ndarray:
        c, u, v = self._footprint_cache()
        c, u, v = c[rows], u[rows], v[rows]
        h = self._half[rows]
        best = np.full(rows.shape[0], np.inf)
        if self._n_rects:
            # As rect_rect_distance (the fewest corner distances, 0 where overlapping), with the
            # obstacles' corners computed once and exact overlap tests for near pairs only.
            d = np.minimum(
                self._corner_distances(v, self._obs_c, self._obs_h, self._obs_u),
                self._corner_distances(self._obs_vertices, c, h, u).T,
            )
            dx = c[:, 0, None] - self._obs_c[None, :, 0]
            dy = c[:, 1, None] - self._obs_c[None, :, 1]
            i, k = np.nonzero(dx * dx + dy * dy < self._touch_obs2[rows, : self._n_rects])
            if i.shape[0]:
                over = self._rect_overlaps(i, k, (c, h, u), (self._obs_c, self._obs_h, self._obs_u))
                d[i[over], k[over]] = 0.0
            best = np.minimum(best, d.min(axis=1))
        if self._circ_r.shape[0]:
            d = point_rect_distance(self._circ_c[None], c[:, None], h[:, None], u[:, None])
            best = np.minimum(best, np.maximum(d - self._circ_r[None], 0.0).min(axis=1))
        return best

    @staticmethod
    def _corner_distances(
        corners: np.ndarray, c: np.ndarray, h: np.ndarray, u: np.ndarray
    ) -> np.ndarray:
        """(A, B): distance (m) from the nearest of the corners (A, 4, 2) of a to rectangle b."""
        return point_rect_distance(
            corners[:, None], c[None, :, None], h[None, :, None], u[None, :, None]
        ).min(axis=-1)

    @staticmethod
    def _rect_overlaps(
        i: np.ndarray,
        j: np.ndarray,
        a: tuple[np.ndarray, np.ndarray, np.ndarray],
        b: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> np.ndarray:
        """rects_overlap of rectangles a[i] and b[j] (centres, half extents, unit x axes), per pair."""
        if i.shape[0] > _SCALAR_PAIRS:
            return rects_overlap(*(p[i] for p in a), *(p[j] for p in b))
        ta = [p.tolist() for p in a]
        tb = [p.tolist() for p in b]
        hits = [
            rect_pair_overlap(*(tuple(p[r]) for p in ta), *(tuple(p[q]) for p in tb))
            for r, q in zip(i.tolist(), j.tolist(), strict=True)
        ]
        return np.array(hits, dtype=bool)

    def robot_separation(self, id_a: int, id_b: int) -> float:
        """Footprint-to-footprint distance (m) between two robots (exact; 0 when overlapping)."""
        ij = np.array([self.index(id_a), self.index(id_b)])
        c, u = self._footprints(self._x[ij], self._y[ij], self._th[ij])
        h = self._half[ij]
        return float(rect_rect_distance(c[:1], h[:1], u[:1], c[1:], h[1:], u[1:])[0])

    def robot_separations(self) -> np.ndarray:
        """(N, N) footprint-to-footprint distances (m) in scenario order; ``inf`` on the diagonal."""
        c, u, v = self._footprint_cache()
        h = self._half
        # As rect_rect_distance: the distance from i's corners to j and from j's to i are the
        # same matrix transposed; exact overlap tests only for pairs whose bounding circles meet.
        corner = self._corner_distances(v, c, h, u)
        d = np.minimum(corner, corner.T)
        dx = c[:, 0, None] - c[None, :, 0]
        dy = c[:, 1, None] - c[None, :, 1]
        i, j = np.nonzero(dx * dx + dy * dy < self._touch_rr2)
        if i.shape[0]:
            over = self._rect_overlaps(i, j, (c, h, u), (c, h, u))
            d[i[over], j[over]] = 0.0
        np.fill_diagonal(d, np.inf)
        return d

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
        rows, parts = [], []
        for rid, discs in requests.items():
            i = self.index(rid)
            rows.append(i)
            parts.append(
                self._rings[i] if discs is None else np.asarray(discs, dtype=np.int64).ravel()
            )
        counts = [p.shape[0] for p in parts]
        local = np.concatenate(parts)
        # Validate every index at once: each must fall inside its own robot's ring.
        bad = (local < 0) | (local >= np.repeat(self._ring_size.take(rows), counts))
        if bad.any():
            rid = list(requests)[int(np.searchsorted(np.cumsum(counts), np.argmax(bad), "right"))]
            raise SimError(f"robot {rid} was asked for discs outside its ring: {requests[rid]}")
        ranges = self._cast(local + np.repeat(self._disc_base.take(rows), counts))
        out, start = {}, 0
        for rid, count in zip(requests, counts, strict=True):
            out[rid] = ranges[start : start + count]
            start += count
        return out

    def sonar_all(self) -> dict[int, np.ndarray]:
        """Every disc of every robot: {robot_id: ranges (m)}."""
        ranges = self._cast(self._all_discs)
        return {
            rid: ranges[self._disc_base[i] : self._disc_base[i] + self.models[i].n_sonars]
            for i, rid in enumerate(self.ids)
        }

    def fire_sonars(
        self, robot_ids: Sequence[int] | None = None
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Fire the next disc of each 8-disc array of ``robot_ids`` (all when None), as ARCOS.

        Call it every ``FIRING_PERIOD_NS`` (40 ms) of simulated time: each array fires its
        discs in order (P3-DX: 0-7 front and 8-15 rear; P3-AT: 0-7), one per call, so a sweep
        takes 320 ms. Returns {robot_id: (disc indices, ranges in m)}.
        """
        rows = (
            np.arange(len(self.ids))
            if robot_ids is None
            else np.array([self.index(r) for r in robot_ids], dtype=np.int64)
        )
        if rows.shape[0] == 0:
            return {}
        if robot_ids is None:
            sel = np.ones(self._array_robot.shape[0], dtype=bool)
        else:
            wanted = np.zeros(len(self.ids), dtype=bool)
            wanted[rows] = True
            sel = wanted[self._array_robot]
        arr_robot = self._array_robot[sel]
        local = self._array_first[sel] + self._fire_tick[arr_robot] % self._array_size[sel]
        self._fire_tick[rows] += 1
        ranges = self._cast(self._disc_base[arr_robot] + local)
        # Arrays are stored robot by robot, so each robot's discs are one contiguous run.
        starts = np.searchsorted(arr_robot, rows)
        ends = np.searchsorted(arr_robot, rows, side="right")
        return {
            self.ids[r]: (local[a:b], ranges[a:b])
            for r, a, b in zip(rows.tolist(), starts.tolist(), ends.tolist(), strict=True)
        }

    def reset_sonar_cycle(self, robot_id: int) -> None:
        """Restart ``robot_id``'s firing sequence at the first disc of each array."""
        self._fire_tick[self.index(robot_id)] = 0

    def _cast(self, g: np.ndarray) -> np.ndarray:
        """Ranges (m) of the discs with global indices ``g``."""
        if g.shape[0] == 0:
            return np.zeros(0)
        # Every rectangle the sonar can see: the obstacles (fixed), then the robots' footprints.
        rect_c, rect_u = self._sonar_rects[0], self._sonar_rects[2]
        m = self._n_rects
        rect_c[m:, 0], rect_c[m:, 1] = self._x, self._y
        np.cos(self._th, out=rect_u[m:, 0])
        np.sin(self._th, out=rect_u[m:, 1])
        r = self._disc_owner.take(g)
        th = self._th.take(r)
        cos, sin = rect_u[m:, 0].take(r), rect_u[m:, 1].take(r)
        dx, dy = self._disc_x.take(g), self._disc_y.take(g)
        origins = np.empty((g.shape[0], 2))
        origins[:, 0] = self._x.take(r) + cos * dx - sin * dy
        origins[:, 1] = self._y.take(r) + sin * dx + cos * dy
        lo, hi = self._disc_min.take(g), self._disc_max.take(g)
        t = cast_discs(
            origins,
            th + self._disc_th.take(g),
            self._disc_offsets.take(g, axis=0),
            self._disc_half_beam.take(g),
            hi,
            r,
            rect_c[m:],
            self._sonar_rects,
            (self._circ_c, self._circ_r),
            self._cos_incidence,
        )
        hit = np.isfinite(t)
        if self._range_std > 0.0:
            t = t + self._range_std * self._rng.standard_normal(t.shape[0])
        # np.clip's semantics, without its wrapper's overhead.
        ranges = np.where(hit, np.minimum(np.maximum(t, lo), hi), hi)
        if self._dropout > 0.0:
            ranges = np.where(self._rng.random(t.shape[0]) < self._dropout, hi, ranges)
        return ranges
