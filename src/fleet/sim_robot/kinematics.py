"""The robots' motion: unicycle kinematics, odometry and its errors (:mod:`~.world` uses it).

Robots are unicycles (the P3-AT's skid steer is approximated as one) limited by their model's
speeds and accelerations, integrated with a midpoint heading at ``dt_s``. Odometry is
integrated as a Pioneer's encoders measure the motion (docs/odometry.md): each step's true
motion is split into the two wheels' travel (over the robot's true effective wheelbase, less a
skid-steered robot's rotation slip), each wheel's travel is scaled by its encoder's error, and
the odometry integrates those readings over the wheelbase it assumes (ARIA's DiffConvFactor).
The errors (:class:`OdometryErrors`) are systematic: drawn once per robot from the world's
seed and the robot id, or given exactly; white multiplicative noise per step comes on top.
SI units throughout (m, rad, m/s, rad/s); times are integer ns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import numpy as np

from fleet.control.models import RobotModel, arcos_factors
from fleet.schemas.config import NoiseConfig, Scenario
from fleet.sim_robot.errors import SimError

__all__ = [
    "SKID_STEER_MODELS",
    "Kinematics",
    "Motion",
    "OdometryErrors",
    "RobotState",
    "draw_odometry_errors",
    "odometry_wheelbase_m",
    "wrap",
]

# Models that steer by skidding: the rotation slip applies to them (NoiseConfig).
SKID_STEER_MODELS = frozenset({"p3at"})
# Bounds of an odometry error: a wheel or wheelbase scale error within +-50 %, a slip below 90 %.
_MAX_SCALE_ERROR = 0.5
_MAX_SLIP = 0.9
# A drawn slip is clipped to [0, this].
_MAX_DRAWN_SLIP = 0.5
# Mixed into the world's seed for the per-robot odometry error draws ("odom" in ASCII), so
# that they are a stream of their own, independent of the world's noise and of robot order.
_ODOMETRY_SEED_KEY = 0x6F646F6D


@dataclass(frozen=True)
class OdometryErrors:
    """Systematic odometry errors of one robot (fractions; all 0: odometry is exact).

    Attributes:
        left_frac, right_frac: the left (right) encoder reports ``1 + e`` times the wheel's true
            travel (a wheel ``1 / (1 + e)`` times its nominal diameter).
        wheelbase_frac: the robot's true effective wheelbase is ``1 + e`` times the one its
            odometry assumes, so the odometry overstates turns by ``1 + e``.
        slip_frac: rotation slip of a skid-steered robot: it turns ``1 - s`` times what its
            encoders say (the odometry overstates turns by ``1 / (1 - s)``).

    Raises:
        SimError: a value outside (-0.5, 0.5) (scales) or [0, 0.9) (slip), or not finite.
    """

    left_frac: float = 0.0
    right_frac: float = 0.0
    wheelbase_frac: float = 0.0
    slip_frac: float = 0.0

    def __post_init__(self) -> None:
        scales = (self.left_frac, self.right_frac, self.wheelbase_frac)
        if not all(math.isfinite(e) and abs(e) < _MAX_SCALE_ERROR for e in scales):
            raise SimError(
                f"odometry scale errors must be within +-{_MAX_SCALE_ERROR}, got left "
                f"{self.left_frac}, right {self.right_frac}, wheelbase {self.wheelbase_frac}"
            )
        if not (math.isfinite(self.slip_frac) and 0.0 <= self.slip_frac < _MAX_SLIP):
            raise SimError(f"rotation slip must be in [0, {_MAX_SLIP}), got {self.slip_frac}")

    @property
    def is_zero(self) -> bool:
        """No error at all: the odometry is the true motion."""
        return not (self.left_frac or self.right_frac or self.wheelbase_frac or self.slip_frac)

    @property
    def ed(self) -> float:
        """UMBmark's Ed, the ratio of the right to the left wheel's true diameter."""
        return (1.0 + self.left_frac) / (1.0 + self.right_frac)

    @property
    def eb(self) -> float:
        """UMBmark's Eb, the true effective wheelbase over the assumed one, slip included:
        the factor by which the odometry overstates a turn (equal wheels)."""
        return (1.0 + self.wheelbase_frac) / (1.0 - self.slip_frac)

    def encoder_map(self, wheelbase_m: float) -> tuple[float, float, float, float]:
        """``(ss, st, ts, tt)``: the odometry's (v, ω) = ((ss, st), (ts, tt)) (v, ω) of the
        true (v, ω), for a robot whose odometry assumes ``wheelbase_m`` (m).

        The true motion needs wheel travels ``v -+ Eb b ω / 2``; the encoders read them times
        ``1 + left`` and ``1 + right``; the odometry turns their mean and difference (over
        ``b``) back into (v, ω).
        """
        a, c, k, b = 1.0 + self.right_frac, 1.0 + self.left_frac, self.eb, wheelbase_m
        return 0.5 * (a + c), 0.25 * (a - c) * k * b, (a - c) / b, 0.5 * (a + c) * k

    def __str__(self) -> str:
        return (
            f"left {self.left_frac:+.3%}, right {self.right_frac:+.3%}, wheelbase "
            f"{self.wheelbase_frac:+.3%}, slip {self.slip_frac:.3%} (Ed {self.ed:.5f}, "
            f"Eb {self.eb:.5f})"
        )


def odometry_wheelbase_m(model: RobotModel) -> float:
    """The wheelbase (m) a Pioneer's odometry assumes: ``2 / DiffConvFactor`` of ARIA's
    params (P3-DX 0.357 m; P3-AT 0.588 m, an effective one that already covers its usual slip);
    a model a scenario defines gives its own."""
    return 2.0 / (1000.0 * arcos_factors(model).diff_conv)


def draw_odometry_errors(
    noise: NoiseConfig, seed: object, robot_id: int, model: RobotModel
) -> OdometryErrors:
    """``robot_id``'s systematic odometry errors drawn from ``noise`` and the world's ``seed``
    (the ``SeedSequence`` of its generator): the same robot id and seed give the same errors,
    whatever the other robots.

    Raises:
        SimError: errors are to be drawn and ``seed`` is no ``SeedSequence``.
    """
    stds = (
        noise.odom_wheel_scale_error_std_frac,
        noise.odom_wheelbase_error_std_frac,
        noise.odom_skid_slip_std_frac,
    )
    skid = model.name in SKID_STEER_MODELS
    if not any(stds) and not (skid and noise.odom_skid_slip_mean_frac):
        return OdometryErrors()
    if not isinstance(seed, np.random.SeedSequence):
        raise SimError("drawing odometry errors needs a generator seeded from a SeedSequence")
    child = np.random.SeedSequence(
        seed.entropy, spawn_key=(*seed.spawn_key, _ODOMETRY_SEED_KEY, int(robot_id))
    )
    z = np.random.default_rng(child).standard_normal(4).tolist()
    wheel, base, slip_std = stds
    bound = _MAX_SCALE_ERROR - 1e-6
    left, right, wb = (
        min(max(std * x, -bound), bound) for std, x in zip((wheel, wheel, base), z[:3], strict=True)
    )
    slip = noise.odom_skid_slip_mean_frac + slip_std * z[3] if skid else 0.0
    return OdometryErrors(left, right, wb, min(max(slip, 0.0), _MAX_DRAWN_SLIP))


@dataclass(frozen=True)
class RobotState:
    """A planar pose (m, m, rad) with linear (m/s) and angular (rad/s) velocity."""

    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float


_Angles = TypeVar("_Angles", np.ndarray, np.float64)


def wrap(theta: _Angles) -> _Angles:
    """Angles wrapped to [-pi, pi)."""
    return (theta + math.pi) % (2.0 * math.pi) - math.pi


class Motion(NamedTuple):
    """One step's intended motion of every robot (N,): the velocities (m/s, rad/s) it reaches
    and the poses (m, m, rad) it would end at, and whether it moves at all."""

    v: np.ndarray
    w: np.ndarray
    x: np.ndarray
    y: np.ndarray
    th: np.ndarray
    changed: np.ndarray


class Kinematics:
    """Every robot's true pose and velocity, its targets and motors, and its odometry.

    The arrays (N,) are in scenario order: true pose ``x``, ``y`` (m), ``th`` (rad) and
    velocity ``v`` (m/s), ``w`` (rad/s); odometry pose ``ox``, ``oy``, ``oth`` and the
    velocities its encoders measured ``ov``, ``ow``. A step replaces them (never changes them
    in place), so that a caller may keep a step's arrays. ``pose_epoch`` counts changes of any
    true pose: what depends on the poses only (sonar echoes, clearances) is kept per epoch, so
    a still world (robots parked or deadlocked) does not compute it again.

    Raises:
        SimError: (constructor) odometry errors given for robots not in ``ids``.
    """

    def __init__(
        self,
        scenario: Scenario,
        models: Sequence[RobotModel],
        rng: np.random.Generator,
        dt_s: float,
        odometry_errors: Mapping[int, OdometryErrors],
    ) -> None:
        specs = scenario.robots
        self.dt_s = dt_s
        self._rng = rng
        self.x = np.array([s.start_m[0] for s in specs], dtype=float)
        self.y = np.array([s.start_m[1] for s in specs], dtype=float)
        self.th = wrap(np.array([s.heading_rad for s in specs], dtype=float))
        n = len(specs)
        self.v = np.zeros(n)
        self.w = np.zeros(n)
        self.v_cmd = np.zeros(n)
        self.w_cmd = np.zeros(n)
        self.enabled = np.zeros(n, dtype=bool)
        self.ox, self.oy, self.oth = self.x.copy(), self.y.copy(), self.th.copy()
        self.ov = np.zeros(n)
        self.ow = np.zeros(n)
        # Largest velocity changes per step (m/s, rad/s).
        self._acc_dt = np.array([r.max_accel_m_s2 for r in models]) * dt_s
        self._dec_dt = np.array([r.max_decel_m_s2 for r in models]) * dt_s
        self._alpha_dt = np.array([r.max_alpha_rad_s2 for r in models]) * dt_s
        self._neg_alpha_dt = -self._alpha_dt
        self.last_block_ns = np.full(n, -(2**62), dtype=np.int64)
        self.pose_epoch = 0
        # truth() and odometry() of every robot, until the state changes.
        self._truth: list[RobotState] | None = None
        self._odometry: list[RobotState] | None = None
        noise = scenario.noise
        self._odom_v_std = noise.odom_v_std_frac
        self._odom_w_std = noise.odom_omega_std_frac
        ids = scenario.ids
        unknown = sorted(set(odometry_errors) - set(ids))
        if unknown:
            raise SimError(f"odometry errors given for robots {unknown}, not in this world")
        seed = getattr(rng.bit_generator, "seed_seq", None)
        self._wheelbase_m = [odometry_wheelbase_m(m) for m in models]
        self.odometry_errors = [
            odometry_errors[rid]
            if rid in odometry_errors
            else draw_odometry_errors(noise, seed, rid, model)
            for rid, model in zip(ids, models, strict=True)
        ]
        self._update_encoder_map()
        # Without odometry noise the odometry pose is the true pose, bit for bit, until a robot
        # is blocked (it then integrates a zero velocity, the truth reverts) or a pose is set:
        # until then it shares the truth's arrays instead of integrating the same numbers.
        self._odom_is_truth = (
            self._odom_v_std == 0.0 and self._odom_w_std == 0.0 and not self._odom_systematic
        )

    def _update_encoder_map(self) -> None:
        """The per-robot (v, ω) map of :meth:`OdometryErrors.encoder_map`, as (N,) arrays."""
        rows = [
            e.encoder_map(b) for e, b in zip(self.odometry_errors, self._wheelbase_m, strict=True)
        ]
        self._enc_ss, self._enc_st, self._enc_ts, self._enc_tt = (
            np.array(col) for col in zip(*rows, strict=True)
        )
        self._odom_systematic = not all(e.is_zero for e in self.odometry_errors)

    # ------------------------------------------------------------------------- state
    def truth(self, i: int) -> RobotState:
        """True pose and velocity of the robot at index ``i``."""
        if self._truth is None:
            self._truth = _states(self.x, self.y, self.th, self.v, self.w)
        return self._truth[i]

    def odometry(self, i: int) -> RobotState:
        """Odometry pose of robot ``i`` with the velocities its encoders measured last step."""
        if self._odometry is None:
            self._odometry = _states(self.ox, self.oy, self.oth, self.ov, self.ow)
        return self._odometry[i]

    def set_odometry_errors(self, i: int, errors: OdometryErrors) -> None:
        """Give robot ``i`` these systematic odometry errors from the next step on."""
        self.odometry_errors[i] = errors
        self._update_encoder_map()
        if self._odom_systematic:
            self._own_odometry()

    def set_command(self, i: int, v_m_s: float, omega_rad_s: float) -> bool:
        """Target velocities of robot ``i`` (m/s, rad/s, within its limits); whether they
        changed."""
        # The sign of a zero target never changes a step's numbers: == is enough here.
        changed = bool(v_m_s != self.v_cmd[i] or omega_rad_s != self.w_cmd[i])
        self.v_cmd[i], self.w_cmd[i] = v_m_s, omega_rad_s
        return changed

    def set_motors(self, i: int, enabled: bool) -> None:
        """Enable or disable robot ``i``'s motors; either way its target velocity becomes 0."""
        self.enabled[i] = bool(enabled)
        self.v_cmd[i] = 0.0
        self.w_cmd[i] = 0.0

    def set_pose(self, i: int, x_m: float, y_m: float, theta_rad: float) -> None:
        """Move robot ``i``'s true pose (m, m, rad); its odometry is untouched."""
        self._own_odometry()
        self.x[i], self.y[i] = x_m, y_m
        self.th[i] = wrap(np.float64(theta_rad))
        self.pose_epoch += 1
        self._truth = self._odometry = None

    def reset_odometry(self, i: int) -> None:
        """Set robot ``i``'s odometry pose to (0, 0, 0)."""
        self._own_odometry()
        self.ox[i] = self.oy[i] = self.oth[i] = 0.0
        self._odometry = None

    def _own_odometry(self) -> None:
        """Give the odometry arrays of their own, to be changed apart from the truth."""
        if self._odom_is_truth:
            self.ox, self.oy, self.oth = self.ox.copy(), self.oy.copy(), self.oth.copy()
            self._odom_is_truth = False

    # ------------------------------------------------------------------------ motion
    def propose(self) -> Motion:
        """This step's motion towards the targets, within the accelerations, unblocked."""
        dt = self.dt_s
        x, y, th, v0, w0 = self.x, self.y, self.th, self.v, self.w
        # Targets are 0 while motors are disabled: set_motors zeroes them, set_command waits.
        v_t, w_t = self.v_cmd, self.w_cmd
        speeding_up = (np.abs(v_t) > np.abs(v0)) & (v_t * v0 >= 0.0)
        lim = np.where(speeding_up, self._acc_dt, self._dec_dt)
        v = v0 + np.minimum(np.maximum(v_t - v0, -lim), lim)
        w = w0 + np.minimum(np.maximum(w_t - w0, self._neg_alpha_dt), self._alpha_dt)
        mid = th + 0.5 * w * dt
        step = v * dt
        nx = x + step * np.cos(mid)
        ny = y + step * np.sin(mid)
        nth = wrap(th + w * dt)
        return Motion(v, w, nx, ny, nth, (v != 0.0) | (w != 0.0))

    def commit(self, motion: Motion, moved: np.ndarray | None, now_ns: int) -> bool:
        """Make ``motion`` the new state, but for the robots not ``moved`` (None: all moved):
        those stay where they were, stopped, blocked at ``now_ns``. Whether no pose changed."""
        x, y, th = self.x, self.y, self.th
        v, w, nx, ny, nth, changed = motion
        if moved is not None:
            blocked = ~moved
            v[blocked] = 0.0
            w[blocked] = 0.0
            self.last_block_ns[blocked] = now_ns
            nx, ny, nth = np.where(moved, nx, x), np.where(moved, ny, y), np.where(moved, nth, th)
        still = not (moved is not None or changed.any()) and (
            nx.tobytes() == x.tobytes()
            and ny.tobytes() == y.tobytes()
            and nth.tobytes() == th.tobytes()
        )
        if not still:
            self.pose_epoch += 1
        self.x, self.y, self.th = nx, ny, nth
        self.v, self.w = v, w
        if self._odom_is_truth and moved is None:
            # The same numbers _integrate_odometry would compute: mid, step and heading alike.
            self.ox, self.oy, self.oth = nx, ny, nth
            self.ov, self.ow = v, w
        else:
            self._own_odometry()
            self._integrate_odometry(self.dt_s)
        self._truth = self._odometry = None
        return still

    def step_odometry(self) -> None:
        """A step of a fleet that stays exactly as it is: the odometry integrates alone."""
        if not self._odom_is_truth:
            self._integrate_odometry(self.dt_s)
            self._odometry = None

    def _integrate_odometry(self, dt: float) -> None:
        ov, ow = self.v, self.w
        if self._odom_systematic:
            # What the encoders read of the true motion (a linear map, see encoder_map).
            ov, ow = self._enc_ss * ov + self._enc_st * ow, self._enc_ts * ov + self._enc_tt * ow
        if self._odom_v_std > 0.0:
            ov = ov * (1.0 + self._odom_v_std * self._rng.standard_normal(ov.shape[0]))
        if self._odom_w_std > 0.0:
            ow = ow * (1.0 + self._odom_w_std * self._rng.standard_normal(ow.shape[0]))
        mid = self.oth + 0.5 * ow * dt
        step = ov * dt
        self.ox = self.ox + step * np.cos(mid)
        self.oy = self.oy + step * np.sin(mid)
        self.oth = wrap(self.oth + ow * dt)
        self.ov, self.ow = ov, ow


def _states(*arrays: np.ndarray) -> list[RobotState]:
    """Every robot's RobotState from (x, y, θ, v, ω) arrays: built once per step and shared
    (they are immutable), since controllers and recorders ask for them robot by robot."""
    return [RobotState(*row) for row in zip(*(a.tolist() for a in arrays), strict=True)]
