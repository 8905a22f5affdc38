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
  noise per step. It starts at the scenario start pose in the world frame (not at (0, 0, 0)
  as a real Pioneer does) so that poses reported by every robot share one frame;
  :meth:`World.reset_odometry` (ARCOS SETO) sets it to (0, 0, 0). Ground truth is separate.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from fleet.control.models import RobotModel, get_model
from fleet.schemas.config import Scenario
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.geometry import (
    point_rect_distance,
    rect_circle_overlap,
    rect_rect_distance,
    rects_overlap,
    unit,
)
from fleet.sim_robot.sonar import beam_offsets, cast_rays

__all__ = ["CONTACT_RELEASE_M", "STALL_WINDOW_NS", "RobotState", "World"]

# Larger than the longest step a robot can take (1.2 m/s x 20 ms), so a robot stalled against a
# surface stays "touching" while it creeps.
CONTACT_RELEASE_M = 0.03
# A robot reports a stall if it was blocked within this window (one SIP period).
STALL_WINDOW_NS = 100_000_000
_MAX_DT_S = 0.02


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
        self._acc = np.array([r.max_accel_m_s2 for r in m])
        self._dec = np.array([r.max_decel_m_s2 for r in m])
        self._alpha = np.array([r.max_alpha_rad_s2 for r in m])
        self._half = np.array([[0.5 * r.length_m, 0.5 * r.width_m] for r in m])
        self._bound = np.array([r.radius_m for r in m])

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
        self._disc_xy = np.concatenate(xy)
        self._disc_th = np.concatenate(th)
        self._disc_owner = np.concatenate(owner)
        self._disc_offsets = np.concatenate(offsets)
        self._disc_min = np.concatenate(lo)
        self._disc_max = np.concatenate(hi)
        self._disc_base = np.array(base, dtype=np.int64)
        self._all_discs = np.arange(count)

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
        return np.stack((x, y), axis=-1), unit(th)

    def _obstacle_overlap(self, c: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(N, K) overlaps of footprints (centres ``c``, axes ``u``) with every obstacle."""
        h = self._half[:, None]
        rect = rects_overlap(
            c[:, None], h, u[:, None], self._obs_c[None], self._obs_h[None], self._obs_u[None]
        )
        circ = rect_circle_overlap(
            c[:, None], h, u[:, None], self._circ_c[None], self._circ_r[None]
        )
        return np.concatenate((rect, circ), axis=1)

    def _robot_overlap(self, c: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(N, N) overlaps between footprints, False on the diagonal."""
        h = self._half
        # Cheap bounding-circle rejection first: most pairs are far apart.
        dist = np.hypot(c[:, None, 0] - c[None, :, 0], c[:, None, 1] - c[None, :, 1])
        near = dist < self._bound[:, None] + self._bound[None, :]
        np.fill_diagonal(near, False)
        out = np.zeros_like(near)
        if near.any():
            i, j = np.nonzero(near)
            out[i, j] = rects_overlap(c[i], h[i], u[i], c[j], h[j], u[j])
        return out

    def _step_once(self) -> None:
        dt = self.dt_s
        v_t = np.where(self._enabled, self._v_cmd, 0.0)
        w_t = np.where(self._enabled, self._w_cmd, 0.0)
        speeding_up = (np.abs(v_t) > np.abs(self._v)) & (v_t * self._v >= 0.0)
        lim = np.where(speeding_up, self._acc, self._dec) * dt
        v = self._v + np.clip(v_t - self._v, -lim, lim)
        w = self._w + np.clip(w_t - self._w, -self._alpha * dt, self._alpha * dt)
        mid = self._th + 0.5 * w * dt
        nx = self._x + v * dt * np.cos(mid)
        ny = self._y + v * dt * np.sin(mid)
        nth = _wrap(self._th + w * dt)
        changed = (v != 0.0) | (w != 0.0)

        n = len(self.ids)
        c_new, u_new = self._footprints(nx, ny, nth)
        ro_new = self._obstacle_overlap(c_new, u_new)
        blocked = np.zeros(n, dtype=bool)
        if ro_new.any():
            ro_old = self._obstacle_overlap(*self._footprints(self._x, self._y, self._th))
            blocked = (ro_new & ~ro_old).any(axis=1) & changed
        moved = ~blocked
        rr_hit = np.zeros((n, n), dtype=bool)
        rr_old = None
        # Each pass reverts at least one moving robot, so n + 1 passes always suffice; a world
        # with every robot at its old pose has no overlaps other than pre-existing ones.
        for _ in range(n + 1):
            c_f, u_f = self._footprints(
                np.where(moved, nx, self._x), np.where(moved, ny, self._y),
                np.where(moved, nth, self._th),
            )  # fmt: skip
            rr = self._robot_overlap(c_f, u_f)
            if not rr.any():
                break
            if rr_old is None:
                rr_old = self._robot_overlap(*self._footprints(self._x, self._y, self._th))
            rr &= ~rr_old
            rr_hit |= rr
            newly = moved & changed & rr.any(axis=1)
            if not newly.any():
                break
            moved &= ~newly
        blocked |= ~moved
        v[blocked] = 0.0
        w[blocked] = 0.0
        self._last_block_ns[blocked] = self.time_ns + self.dt_ns
        self._x = np.where(moved, nx, self._x)
        self._y = np.where(moved, ny, self._y)
        self._th = np.where(moved, nth, self._th)
        self._v, self._w = v, w
        self._integrate_odometry(dt)
        self.time_ns += self.dt_ns
        rr_cand = rr_hit if rr_old is None else rr_hit | rr_old
        self._update_contacts(ro_new, rr_cand)

    def _integrate_odometry(self, dt: float) -> None:
        ov, ow = self._v, self._w
        if self._odom_v_std > 0.0:
            ov = ov * (1.0 + self._odom_v_std * self._rng.standard_normal(ov.shape[0]))
        if self._odom_w_std > 0.0:
            ow = ow * (1.0 + self._odom_w_std * self._rng.standard_normal(ow.shape[0]))
        mid = self._oth + 0.5 * ow * dt
        self._ox = self._ox + ov * dt * np.cos(mid)
        self._oy = self._oy + ov * dt * np.sin(mid)
        self._oth = _wrap(self._oth + ow * dt)
        self._ov, self._ow = ov, ow

    def _update_contacts(self, ro_cand: np.ndarray, rr_cand: np.ndarray) -> None:
        """Open contacts for overlapping pairs, close those now farther than the release gap."""
        new_ro = ro_cand & ~self._ro_contact
        self.contact_events_robot_obstacle += int(new_ro.sum())
        stay = self._ro_contact & ~ro_cand
        self._ro_contact |= ro_cand
        if stay.any():
            i, k = np.nonzero(stay)
            far = self._robot_obstacle_distance(i, k) > CONTACT_RELEASE_M
            self._ro_contact[i[far], k[far]] = False

        new_rr = np.triu(rr_cand & ~self._rr_contact, 1)
        self.contact_events_robot_robot += int(new_rr.sum())
        stay = np.triu(self._rr_contact & ~rr_cand, 1)
        self._rr_contact |= rr_cand
        if stay.any():
            i, j = np.nonzero(stay)
            c, u = self._footprints(self._x, self._y, self._th)
            h = self._half
            far = rect_rect_distance(c[i], h[i], u[i], c[j], h[j], u[j]) > CONTACT_RELEASE_M
            self._rr_contact[i[far], j[far]] = False
            self._rr_contact[j[far], i[far]] = False

    # ------------------------------------------------------------------------ clearances
    def _robot_obstacle_distance(self, i: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Footprint-to-obstacle distances (m) for pairs (robot index i, obstacle index k)."""
        c, u = self._footprints(self._x[i], self._y[i], self._th[i])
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
        i = self.index(robot_id)
        k = np.arange(len(self.obstacle_names))
        if k.shape[0] == 0:
            return math.inf
        return float(self._robot_obstacle_distance(np.full(k.shape[0], i), k).min())

    def robot_separation(self, id_a: int, id_b: int) -> float:
        """Footprint-to-footprint distance (m) between two robots (exact; 0 when overlapping)."""
        ij = np.array([self.index(id_a), self.index(id_b)])
        c, u = self._footprints(self._x[ij], self._y[ij], self._th[ij])
        h = self._half[ij]
        return float(rect_rect_distance(c[:1], h[:1], u[:1], c[1:], h[1:], u[1:])[0])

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
        parts = []
        for rid, discs in requests.items():
            i = self.index(rid)
            n = self.models[i].n_sonars
            if discs is None:
                local = np.arange(n)
            else:
                local = np.asarray(discs, dtype=np.int64).reshape(-1)
                if local.size and (local.min() < 0 or local.max() >= n):
                    raise SimError(f"robot {rid} has discs 0..{n - 1}, asked for {local.tolist()}")
            parts.append(self._disc_base[i] + local)
        flat = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
        ranges = self._cast(flat)
        out, start = {}, 0
        for rid, idx in zip(requests, parts, strict=True):
            out[rid] = ranges[start : start + idx.shape[0]]
            start += idx.shape[0]
        return out

    def sonar_all(self) -> dict[int, np.ndarray]:
        """Every disc of every robot: {robot_id: ranges (m)}."""
        ranges = self._cast(self._all_discs)
        return {
            rid: ranges[self._disc_base[i] : self._disc_base[i] + self.models[i].n_sonars]
            for i, rid in enumerate(self.ids)
        }

    def _cast(self, g: np.ndarray) -> np.ndarray:
        """Ranges (m) of the discs with global indices ``g``."""
        if g.shape[0] == 0:
            return np.zeros(0)
        r = self._disc_owner[g]
        th = self._th[r]
        cos, sin = np.cos(th), np.sin(th)
        dx, dy = self._disc_xy[g, 0], self._disc_xy[g, 1]
        origins = np.stack((self._x[r] + cos * dx - sin * dy, self._y[r] + sin * dx + cos * dy), 1)
        angles = (th + self._disc_th[g])[:, None] + self._disc_offsets[g]
        b = angles.shape[1]
        c_rob, u_rob = self._footprints(self._x, self._y, self._th)
        rects = (
            np.concatenate((self._obs_c, c_rob)),
            np.concatenate((self._obs_h, self._half)),
            np.concatenate((self._obs_u, u_rob)),
            np.concatenate((np.full(self._n_rects, -1), np.arange(len(self.ids)))),
        )
        t = cast_rays(
            np.repeat(origins, b, axis=0),
            unit(angles).reshape(-1, 2),
            np.repeat(r, b),
            rects,
            (self._circ_c, self._circ_r),
            self._cos_incidence,
        )
        t = t.reshape(-1, b).min(axis=1)
        hit = np.isfinite(t)
        if self._range_std > 0.0:
            t = t + self._range_std * self._rng.standard_normal(t.shape[0])
        lo, hi = self._disc_min[g], self._disc_max[g]
        ranges = np.where(hit, np.clip(t, lo, hi), hi)
        if self._dropout > 0.0:
            ranges = np.where(self._rng.random(t.shape[0]) < self._dropout, hi, ranges)
        return ranges
