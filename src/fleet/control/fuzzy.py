"""Sonar-based fuzzy avoidance controller, paper section IV-B (Fig. 5, 6, 7).

Inputs are the sonar ranges, the pose, the goal and the robot number; outputs (v, ω).

Predicates (Fig. 5 legend) come from static safety regions after the bubble-rebound method
(Fig. 6): a *front* detection function over the front discs (|heading| <= 35°) and a *side*
detection function over the side discs (35° < |heading| <= 95°), each with its own thresholds.
Each predicate is a graded membership in [0, 1]:

- FO  front obstacle: max over front discs of ramp(r_i; B_i, band).
- TP  turn possible: the side region on the side the P controller turns to is free.
- GV  goal visible: the disc looking toward the goal reads beyond min(goal distance, gv range).
- S   start: supplied by the caller (the first alignment toward the goal).
- U   U-shape: front and both side regions blocked.

``ramp(r; B, band)`` is 1 for r <= B and 0 for r >= B + band. Rule strengths use min for AND and
1 - μ for NOT; the output is the zero-order Sugeno weighted average of the rule consequents. With
``crisp=True`` every membership is a step at its threshold, exactly one rule fires, and the output
is exactly the table's row. Distances in m, angles in rad, speeds in m/s and rad/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from functools import lru_cache
from typing import NamedTuple

from fleet.control.models import RobotModel
from fleet.control.position import PGains, p_control

__all__ = [
    "AvoidanceConfig",
    "Decision",
    "FuzzyContext",
    "FuzzyInput",
    "Predicates",
    "Regions",
    "Rule",
    "RuleFiring",
    "build_regions",
    "evaluate",
    "fire_rules",
    "new_way",
]

_FRONT_MAX_RAD = math.radians(35.0)
_SIDE_MAX_RAD = math.radians(95.0)


class Rule(IntEnum):
    """The seven rows of the paper's Fig. 5, in table order (:attr:`number` is the paper's 1-7).

    The value indexes :attr:`Decision.strengths` and the consequent tuples.
    """

    FREE_TURN = 0  # FOx & TPo -> P control
    OBSTACLE_GOAL_VISIBLE = 1  # FOo & GVo -> P control
    NO_TURN_HIDDEN = 2  # FOx & TPx & Sx & GVx -> v P control, ω = 0
    NO_TURN_VISIBLE = 3  # FOx & TPx & Sx & GVo -> P control
    U_SHAPE = 4  # FOo & GVx & U -> v = 0, 180° rotation
    START_INVERSE = 5  # FOx & TPx & So -> P control, inverse rotation to align to the goal
    NEW_WAY = 6  # FOo & GVx & no U -> v = 0.015 x robot number, NewWay steering

    @property
    def number(self) -> int:
        """The row's number in Fig. 5 (1 to 7)."""
        return int(self) + 1


@dataclass(frozen=True)
class AvoidanceConfig:
    """Tuning of the avoidance controller; each value's unit and source.

    Attributes:
        front_near_m: front discs within 15° of forward: range (m) at which the front region
            is occupied (tuned; the paper's Fig. 6 region is static but not dimensioned).
        front_wide_m: the other front discs (m, tuned).
        side_front_m: side discs within 60° of forward (m, tuned).
        side_m: the other side discs (m, tuned).
        band_m: width of the graded ramp above each threshold (m, tuned; crisp = 0).
        gv_range_m: how far the goal-visible corridor looks (m, tuned).
        corridor_margin_m: that corridor's margin beyond the body's half width (m, tuned).
        newway_speed_m_s: NewWay linear speed per robot number (m/s, paper Fig. 5: 0.015).
        k_beta: NewWay turn rate per rad of β (1/s, tuned; the paper gives β, not the gain).
        omega_avoid_max_rad_s: NewWay turn-rate cap (rad/s, tuned).
        u_turn_omega_rad_s: the U-shape rule's 180° rotation rate (rad/s, tuned).
        stop_distance_m: a front echo this near stops forward motion (m, tuned; bumper guard).
        turn_deadband_rad: heading errors below this need no turn, for TP (rad, tuned).
        speed_offset_frac: cruise speed lowered by this fraction per robot number (paper IV-C:
            "slightly different linear speed outputs"; the fraction is tuned).
        governed_offset_frac: the same for a governed speed (the full navigator, whose
            turn-taking and ORCA break ties as well; tuned).
        crisp: step memberships: exactly one Fig. 5 row fires (the table as printed).
        gains: the P controller of III-B (k_v, k_ω in 1/s, cruise cap in m/s; tuned).
    """

    front_near_m: float = 0.8
    front_wide_m: float = 0.7
    side_front_m: float = 0.5
    side_m: float = 0.4
    band_m: float = 0.15
    gv_range_m: float = 1.5
    corridor_margin_m: float = 0.1
    newway_speed_m_s: float = 0.015
    k_beta: float = 1.5
    omega_avoid_max_rad_s: float = 1.0
    u_turn_omega_rad_s: float = 0.8
    stop_distance_m: float = 0.2
    turn_deadband_rad: float = math.radians(10.0)
    speed_offset_frac: float = 0.05
    governed_offset_frac: float = 0.0
    crisp: bool = False
    gains: PGains = field(default_factory=PGains)


@dataclass(frozen=True)
class Regions:
    """Static safety regions of one model: (disc index, heading rad, threshold m) per region."""

    front: tuple[tuple[int, float, float], ...]
    left: tuple[tuple[int, float, float], ...]
    right: tuple[tuple[int, float, float], ...]
    headings: tuple[float, ...]
    half_beam_rad: float
    max_range_m: float
    half_width_m: float
    disc_x_m: tuple[float, ...]
    disc_y_m: tuple[float, ...]
    # Per disc, for _goal_visible: heading, position (m) and the cos and sin of the beam's left
    # (h + half beam) and right (h - half beam) edges, where most goal directions clamp to.
    beam_edges: tuple[tuple[float, float, float, float, float, float, float], ...]


def build_regions(model: RobotModel, config: AvoidanceConfig) -> Regions:
    """Assign every disc of ``model`` to the front or a side region with its threshold (Fig. 6)."""
    front, left, right = [], [], []
    headings = tuple(float(h) for h in model.sonar_heading_rad)
    for i, h in enumerate(headings):
        a = abs(h)
        if a <= _FRONT_MAX_RAD:
            thr = config.front_near_m if a <= math.radians(15.0) else config.front_wide_m
            front.append((i, h, thr))
        elif a <= _SIDE_MAX_RAD:
            thr = config.side_front_m if a <= math.radians(60.0) else config.side_m
            (left if h > 0 else right).append((i, h, thr))
    half_beam = 0.5 * model.sonar_beam_rad
    disc_x = tuple(float(v) for v in model.sonar_xy_m[:, 0])
    disc_y = tuple(float(v) for v in model.sonar_xy_m[:, 1])
    edges = tuple(
        (
            h,
            dx,
            dy,
            math.cos(h + half_beam),
            math.sin(h + half_beam),
            math.cos(h + -half_beam),
            math.sin(h + -half_beam),
        )
        for h, dx, dy in zip(headings, disc_x, disc_y, strict=True)
    )
    return Regions(
        front=tuple(front),
        left=tuple(left),
        right=tuple(right),
        headings=headings,
        half_beam_rad=half_beam,
        max_range_m=model.sonar_max_m,
        half_width_m=0.5 * model.width_m,
        disc_x_m=disc_x,
        disc_y_m=disc_y,
        beam_edges=edges,
    )


class FuzzyInput(NamedTuple):
    """What one decision reads: the scan, the pose, the goal and the robot's own inputs.

    Immutable; a named tuple rather than a frozen dataclass because one is built for every
    decision of every robot, and a tuple is built four times faster.

    Attributes:
        ranges_m: the sonar ranges (m), one per disc of the model, in disc order.
        x_m, y_m, theta_rad: the robot's pose (m, rad).
        goal_x_m, goal_y_m: the goal (m).
        robot_number: 1 for the first robot, 2 for the second, ... (NewWay speed and the
            per-robot speed offset).
        start: the S input of Fig. 5.
        side_hint: the NewWay side chosen earlier in the manoeuvre (+1/-1, 0 for none), see
            :func:`new_way`.
        cruise_m_s: the full navigator's governed speed (m/s, :mod:`fleet.control.governor`,
            braking for the goal): the P controller drives at it times cos(Δθ); None: the
            paper's P law k_v Δr cos(Δθ) within the gains' fixed cruise.
    """

    ranges_m: Sequence[float]
    x_m: float
    y_m: float
    theta_rad: float
    goal_x_m: float
    goal_y_m: float
    robot_number: int
    start: bool
    side_hint: int = 0
    cruise_m_s: float | None = None


@dataclass(frozen=True, slots=True)
class FuzzyContext:
    """The fixed part of every decision of one robot: its model, the tuning and the regions.

    Built once by whoever decides (:class:`fleet.control.rules.PaperRules`, the controller
    benchmark); :meth:`of` derives the regions from the model and the tuning.
    """

    regions: Regions
    model: RobotModel
    config: AvoidanceConfig

    @classmethod
    def of(cls, model: RobotModel, config: AvoidanceConfig) -> FuzzyContext:
        """The context of ``model`` under ``config``, its regions built by :func:`build_regions`."""
        return cls(build_regions(model, config), model, config)


@dataclass(frozen=True)
class Predicates:
    """Memberships in [0, 1] of the Fig. 5 inputs, and the side-region occupancies."""

    fo: float
    tp: float
    gv: float
    s: float
    u: float
    left: float
    right: float


@dataclass(frozen=True)
class Decision:
    """One controller output: speeds, the strongest rule, all strengths and the inputs.

    ``new_way_side`` is the side NewWay chose (+1 left, -1 right), 0 when it did not fire.
    """

    v_m_s: float
    omega_rad_s: float
    rule: Rule
    strengths: tuple[float, ...]
    predicates: Predicates
    goal_distance_m: float
    goal_bearing_rad: float
    new_way_side: int = 0


def _occupied(r: float, thr: float, band: float, crisp: bool) -> float:
    if crisp or band <= 0.0:
        return 1.0 if r <= thr else 0.0
    if r <= thr:
        return 1.0
    if r >= thr + band:
        return 0.0
    return (thr + band - r) / band


def _region(ranges: Sequence[float], region, band: float, crisp: bool) -> float:
    # _occupied inlined (runs for 3 regions every decision); nothing exceeds 1, so stop there.
    best = 0.0
    step = crisp or band <= 0.0
    for i, _h, thr in region:
        r = ranges[i]
        if r <= thr:
            return 1.0
        if step or r >= thr + band:
            continue
        m = (thr + band - r) / band
        if m > best:
            best = m
    return best


def _goal_visible(
    ranges: Sequence[float], regions: Regions, bearing: float, dist: float, cfg: AvoidanceConfig
) -> float:
    """GV: no echo nearer than the goal inside the corridor the body sweeps toward the goal.

    Each echo is placed at its range along the edge of its beam nearest the goal direction; it
    blocks when it lies ahead along that direction, nearer than the goal, and within the body's
    half width plus ``corridor_margin_m`` of the line. Directions no disc covers (the P3-AT has
    no rear ring) count as visible.
    """
    band = cfg.band_m
    need = min(dist, cfg.gv_range_m) - band
    step = cfg.crisp or band <= 0.0
    half_corridor = regions.half_width_m + cfg.corridor_margin_m
    half_beam = regions.half_beam_rad
    ux, uy = math.cos(bearing), math.sin(bearing)
    cos, sin, remainder, tau, pi = math.cos, math.sin, math.remainder, math.tau, math.pi
    blocked = 0.0
    # This loop is about half of a decision's cost (fleet/bench/controller.py), so wrap_angle, the
    # clamp to the beam and _occupied are inlined; each keeps the exact float semantics
    # (min(a, b) is ``b if b < a else a``, max(a, b) is ``b if b > a else a``). A goal outside
    # the beam clamps to an edge, whose cos and sin are the regions' (the same floats).
    for i, (h, dx, dy, c_left, s_left, c_right, s_right) in enumerate(regions.beam_edges):
        gap = remainder(bearing - h, tau)
        if gap == -pi:
            gap = pi
        if gap >= half_beam:
            c_edge, s_edge = c_left, s_left
        elif gap <= -half_beam:
            c_edge, s_edge = c_right, s_right
        else:
            edge = h + gap
            c_edge, s_edge = cos(edge), sin(edge)
        r = ranges[i]
        px = dx + r * c_edge
        py = dy + r * s_edge
        along = px * ux + py * uy
        if along <= 0.0 or abs(py * ux - px * uy) > half_corridor:
            continue
        if along <= need:
            return 0.0  # fully blocked; nothing can block more
        if step or along >= need + band:
            continue
        m = (need + band - along) / band
        if m > blocked:
            blocked = m
    return 1.0 - blocked


def new_way(
    ranges: Sequence[float],
    regions: Regions,
    goal_bearing_rad: float,
    cfg: AvoidanceConfig,
    side_hint: int = 0,
) -> tuple[int, float]:
    """The NewWay function of Fig. 7.

    The detecting sonar is the front disc deepest inside its region (smallest range/threshold).
    The robot passes on the side
    (+1 left, -1 right) that has no obstacle; if both sides have one, on the goal's side (ties go
    right, so two robots meeting head-on both keep right). ``side_hint`` (+1/-1, 0 for none) is
    the side chosen earlier in the same avoidance manoeuvre: when both sides are blocked it wins
    over the goal's side, so that the robot does not swing back and forth as it turns. The new
    steering angle β is the
    smallest rotation that frees the detecting sonar: the heading gap, toward the chosen side, to
    the first disc whose reading is free; if none is free, to the disc with the furthest reading.

    Returns:
        (side, beta_rad).
    """
    band, crisp = cfg.band_m, cfg.crisp
    det_i, det_h, det_depth = -1, 0.0, math.inf
    for i, h, thr in regions.front:
        depth = ranges[i] / thr  # how far inside its region the reading is (< 1: inside)
        if depth < det_depth:
            det_i, det_h, det_depth = i, h, depth
    left_blocked = right_blocked = False
    for i, h, thr in (*regions.front, *regions.left, *regions.right):
        if _occupied(ranges[i], thr, band, crisp) >= 0.5:
            if h > 0:
                left_blocked = True
            elif h < 0:
                right_blocked = True
    if left_blocked and not right_blocked:
        side = -1
    elif right_blocked and not left_blocked:
        side = 1
    elif side_hint:
        side = 1 if side_hint > 0 else -1
    else:
        side = 1 if goal_bearing_rad > math.radians(5.0) else -1
    free_m = cfg.front_near_m + band
    candidates = sorted(
        (h - det_h, i)
        for i, h in enumerate(regions.headings)
        if (h - det_h) * side > 0 and abs(h) <= _SIDE_MAX_RAD
    )
    if side < 0:
        candidates.reverse()
    beta, furthest = side * math.radians(90.0), -1.0
    for gap, i in candidates:
        if ranges[i] >= free_m:
            return side, gap
        if ranges[i] > furthest:
            furthest, beta = ranges[i], gap
    if det_i < 0:
        return side, side * math.radians(90.0)
    return side, beta


@lru_cache(maxsize=64, typed=True)
def _uncapped_gains(k_v: float, k_omega: float) -> PGains:
    # One PGains per config instead of one per decision; the cruise cap is applied after
    # p_control (min(min(v, cap), top) is min(min(v, top), cap) for cap <= top).
    return PGains(k_v, k_omega, math.inf)


_RULES = tuple(Rule)


@dataclass(frozen=True)
class RuleFiring:
    """The Fig. 5 inputs of one decision, each rule's strength and its crisp consequent.

    ``v_m_s[k]`` and ``omega_rad_s[k]`` are rule k's output (m/s, rad/s, in :class:`Rule`
    order); NewWay's are 0 when it does not fire (its ring scan is skipped then).
    """

    predicates: Predicates
    strengths: tuple[float, ...]
    v_m_s: tuple[float, ...]
    omega_rad_s: tuple[float, ...]
    goal_distance_m: float
    goal_bearing_rad: float
    new_way_side: int


def fire_rules(inp: FuzzyInput, ctx: FuzzyContext) -> RuleFiring:
    """Memberships, rule strengths (min for AND, 1 - μ for NOT) and consequents of Fig. 5.

    :func:`evaluate` averages these consequents.
    """
    ranges_m, robot_number, regions, cfg = inp.ranges_m, inp.robot_number, ctx.regions, ctx.config
    gains = cfg.gains
    if inp.cruise_m_s is None:
        scale = max(0.1, 1.0 - cfg.speed_offset_frac * (robot_number - 1))
        cruise = gains.cruise_m_s * scale
    else:
        scale = max(0.1, 1.0 - cfg.governed_offset_frac * (robot_number - 1))
        cruise = inp.cruise_m_s * scale
    v_p, w_p, dist, bearing = p_control(
        inp.x_m,
        inp.y_m,
        inp.theta_rad,
        inp.goal_x_m,
        inp.goal_y_m,
        _uncapped_gains(gains.k_v, gains.k_omega),
        ctx.model,
    )
    # Governed, the cap itself brakes for the goal (fleet.control.governor), so the P law keeps
    # only its heading factor, and a far subgoal (a route point) is not slowed for.
    v_p = min(v_p, cruise) if inp.cruise_m_s is None else cruise * max(0.0, math.cos(bearing))
    band, crisp = cfg.band_m, cfg.crisp

    fo = _region(ranges_m, regions.front, band, crisp)
    left = _region(ranges_m, regions.left, band, crisp)
    right = _region(ranges_m, regions.right, band, crisp)
    turning = 1.0 if abs(bearing) > cfg.turn_deadband_rad else 0.0
    tp = 1.0 - turning * (left if bearing > 0 else right)
    gv = _goal_visible(ranges_m, regions, bearing, dist, cfg)
    s = 1.0 if inp.start else 0.0
    u = min(fo, left, right)
    fox, tpx, gvx, sx, ux = 1.0 - fo, 1.0 - tp, 1.0 - gv, 1.0 - s, 1.0 - u

    turn_sign = 1.0 if bearing >= 0.0 else -1.0
    w_inverse = -turn_sign * gains.k_omega * (math.tau - abs(bearing))
    # Rule 3 drives straight past the blocked side; with the goal abeam cos(Δθ) ~ 0 would stop
    # it there for good, so its P speed keeps at least half of k_v Δr.
    v_along = min(cruise, max(v_p, 0.5 * gains.k_v * dist))
    w_u = turn_sign * cfg.u_turn_omega_rad_s
    s7 = min(fo, gvx, ux)
    side, v_nw, w_nw = 0, 0.0, 0.0
    if s7 > 0.0:  # NewWay scans the ring: only when its rule fires
        side, beta = new_way(ranges_m, regions, bearing, cfg, inp.side_hint)
        w_nw = max(-cfg.omega_avoid_max_rad_s, min(cfg.omega_avoid_max_rad_s, cfg.k_beta * beta))
        v_nw = cfg.newway_speed_m_s * robot_number
    # The paper's Fig. 5, one row per rule, numbered as there: (strength, v, ω).
    fig5 = (
        (min(fox, tp), v_p, w_p),  # 1  FOx & TPo                -> P control, P control
        (min(fo, gv), v_p, w_p),  # 2  FOo & GVo                -> P control, P control
        (min(fox, tpx, sx, gvx), v_along, 0.0),  # 3  FOx & TPx & Sx & GVx -> P control, 0
        (min(fox, tpx, sx, gv), v_p, w_p),  # 4  FOx & TPx & Sx & GVo   -> P control, P control
        (min(fo, gvx, u), 0.0, w_u),  # 5  FOo & GVx & U-shape      -> 0, 180° rotation
        (min(fox, tpx, s), v_p, w_inverse),  # 6  FOx & TPx & So  -> P control, inverse rotation
        (s7, v_nw, w_nw),  # 7  FOo & GVx & no U-shape   -> 0.015 x robot number, NewWay
    )
    return RuleFiring(
        predicates=Predicates(fo=fo, tp=tp, gv=gv, s=s, u=u, left=left, right=right),
        strengths=tuple(row[0] for row in fig5),
        v_m_s=tuple(row[1] for row in fig5),
        omega_rad_s=tuple(row[2] for row in fig5),
        goal_distance_m=dist,
        goal_bearing_rad=bearing,
        new_way_side=side,
    )


def _average(w: Sequence[float], c: Sequence[float], total: float) -> float:
    """The 7 consequents ``c`` weighted by the strengths ``w`` (summing to ``total``)."""
    # Unrolled: this average runs twice on every decision of every robot.
    return (
        w[0] * c[0]
        + w[1] * c[1]
        + w[2] * c[2]
        + w[3] * c[3]
        + w[4] * c[4]
        + w[5] * c[5]
        + w[6] * c[6]
    ) / total


def evaluate(inp: FuzzyInput, ctx: FuzzyContext) -> Decision:
    """One decision of the fuzzy avoidance controller (Fig. 5 rules, zero-order Sugeno)."""
    f = fire_rules(inp, ctx)
    ranges_m, cfg = inp.ranges_m, ctx.config
    w, vk, ok = f.strengths, f.v_m_s, f.omega_rad_s
    total = w[0] + w[1] + w[2] + w[3] + w[4] + w[5] + w[6]
    if total > 0.0:
        v = _average(w, vk, total)
        omega = _average(w, ok, total)
    else:
        v = omega = 0.0
    # Safety beyond the paper: never advance onto something already at the bumper.
    for i, _h, _thr in ctx.regions.front:
        if ranges_m[i] <= cfg.stop_distance_m:
            v = 0.0
            break
    v, omega = ctx.model.clamp(v, omega)
    best = w.index(max(w))  # the first strongest, as max(range(7), key=...) picks it
    return Decision(
        v_m_s=v,
        omega_rad_s=omega,
        rule=_RULES[best],
        strengths=w,
        predicates=f.predicates,
        goal_distance_m=f.goal_distance_m,
        goal_bearing_rad=f.goal_bearing_rad,
        new_way_side=f.new_way_side,
    )
