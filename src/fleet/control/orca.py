"""Optimal reciprocal collision avoidance (ORCA) on the robots' hand positions.

ORCA (van den Berg, Guy, Lin and Manocha, "Reciprocal n-body collision avoidance", ISRR 2009;
the RVO2 library) gives each agent, for every neighbour, a half-plane of velocities that keeps
the pair collision-free for ``time_horizon_s`` if both pick from theirs; each agent then takes
the velocity nearest its preferred one inside all its half-planes (a 2-D linear program).

ORCA assumes holonomic discs. A differential-drive robot is not one, but its hand point is: by
eq. (3)-(6) of the paper, h = r + L (cos θ, sin θ) moves exactly as the single integrator
dh/dt = u when (v, ω) is given by eq. (5). So each robot is the disc centred on its hand with
the radius of the circle enclosing its footprint grown by L (the centre is within L of the
hand), ORCA picks u, and eq. (5) gives (v, ω). The robot's speed limits bound u to a rectangle
in the body frame (forward = v, lateral = L ω), which enters the linear program as hard
half-planes; the neighbours' half-planes are soft: when they cannot all be met, the velocity
that violates them least is taken (RVO2's third linear program).

Units: m, s, m/s. Vectors are (x, y) tuples in the world (odometry) frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

__all__ = ["HalfPlane", "OrcaNeighbour", "orca_half_plane", "solve_velocity", "velocity_box"]

_EPS = 1e-9


class HalfPlane(NamedTuple):
    """Velocities v with det(direction, v - point) >= 0: the left of the directed line.

    Immutable; a named tuple rather than a frozen dataclass because one is built per
    neighbour and limit every control step, and a tuple is built several times faster.
    """

    point: tuple[float, float]
    direction: tuple[float, float]

    def violation(self, v: tuple[float, float]) -> float:
        """How far (m/s) ``v`` lies outside the half-plane; <= 0 inside."""
        return _det(self.direction, (self.point[0] - v[0], self.point[1] - v[1]))


class OrcaNeighbour(NamedTuple):
    """Another disc as ORCA sees it: position (m), velocity (m/s), radius (m).

    ``responsibility`` is this agent's share of the avoidance: 0.5 for a neighbour running the
    same law (reciprocal), 1.0 for one that will not move out of the way (stopped, parked).
    A named tuple, as :class:`HalfPlane`.
    """

    position: tuple[float, float]
    velocity: tuple[float, float]
    radius_m: float
    responsibility: float = 0.5


def _det(a: tuple[float, float], b: tuple[float, float]) -> float:
    return a[0] * b[1] - a[1] * b[0]


def _dot(a: tuple[float, float], b: tuple[float, float]) -> float:
    return a[0] * b[0] + a[1] * b[1]


def orca_half_plane(
    position: tuple[float, float],
    velocity: tuple[float, float],
    radius_m: float,
    other: OrcaNeighbour,
    time_horizon_s: float,
    time_step_s: float,
) -> HalfPlane:
    """The ORCA half-plane of this agent with respect to ``other`` (RVO2 ``computeNewVelocity``).

    Outside the combined radius the velocity obstacle is the truncated cone of relative
    velocities that collide within ``time_horizon_s``; the relative velocity is pushed out of it
    by the smallest change u, of which this agent takes ``other.responsibility``. Already
    overlapping, the pair is separated within one ``time_step_s``.
    """
    rel_p = (other.position[0] - position[0], other.position[1] - position[1])
    rel_v = (velocity[0] - other.velocity[0], velocity[1] - other.velocity[1])
    # _dot and _det written out (same operations): this runs per neighbour and step.
    dist_sq = rel_p[0] * rel_p[0] + rel_p[1] * rel_p[1]
    r = radius_m + other.radius_m
    r_sq = r * r
    if dist_sq > r_sq:
        inv_t = 1.0 / time_horizon_s
        w = (rel_v[0] - inv_t * rel_p[0], rel_v[1] - inv_t * rel_p[1])
        w_len_sq = w[0] * w[0] + w[1] * w[1]
        dot1 = w[0] * rel_p[0] + w[1] * rel_p[1]
        if dot1 < 0.0 and dot1 * dot1 > r_sq * w_len_sq:
            # Nearest boundary point is on the cut-off circle.
            w_len = math.sqrt(w_len_sq)
            unit_w = (w[0] / w_len, w[1] / w_len)
            direction = (unit_w[1], -unit_w[0])
            k = r * inv_t - w_len
            u = (k * unit_w[0], k * unit_w[1])
        else:
            # Nearest boundary point is on a leg of the cone.
            leg = math.sqrt(dist_sq - r_sq)
            px, py = rel_p
            if px * w[1] - py * w[0] > 0.0:
                direction = ((px * leg - py * r) / dist_sq, (px * r + py * leg) / dist_sq)
            else:
                direction = (-(px * leg + py * r) / dist_sq, -(-px * r + py * leg) / dist_sq)
            dot2 = rel_v[0] * direction[0] + rel_v[1] * direction[1]
            u = (dot2 * direction[0] - rel_v[0], dot2 * direction[1] - rel_v[1])
    else:
        inv_t = 1.0 / time_step_s
        w = (rel_v[0] - inv_t * rel_p[0], rel_v[1] - inv_t * rel_p[1])
        w_len = math.hypot(*w)
        if w_len < _EPS:
            # Coincident centres at equal velocity: separate along an arbitrary fixed axis.
            unit_w = (1.0, 0.0)
            w_len = 0.0
        else:
            unit_w = (w[0] / w_len, w[1] / w_len)
        direction = (unit_w[1], -unit_w[0])
        k = r * inv_t - w_len
        u = (k * unit_w[0], k * unit_w[1])
    share = other.responsibility
    return HalfPlane((velocity[0] + share * u[0], velocity[1] + share * u[1]), direction)


def velocity_box(
    theta_rad: float, min_forward_m_s: float, max_forward_m_s: float, max_lateral_m_s: float
) -> list[HalfPlane]:
    """Hard half-planes of the hand velocities a robot at heading ``theta_rad`` can take.

    By eq. (4) the hand velocity has forward component v and lateral component L ω, so the
    limits v in [min_forward, max_forward] and |ω| <= ω_max bound it to a rectangle in the
    body frame (``max_lateral_m_s`` = L ω_max). It contains u = 0 when min_forward <= 0.
    """
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    e, n = (c, s), (-s, c)
    return [
        HalfPlane((max_forward_m_s * c, max_forward_m_s * s), n),
        HalfPlane((min_forward_m_s * c, min_forward_m_s * s), (-n[0], -n[1])),
        HalfPlane((max_lateral_m_s * n[0], max_lateral_m_s * n[1]), (-e[0], -e[1])),
        HalfPlane((-max_lateral_m_s * n[0], -max_lateral_m_s * n[1]), e),
    ]


def _lp1(
    lines: Sequence[HalfPlane],
    k: int,
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
) -> tuple[float, float] | None:
    """Optimum on line ``k`` subject to lines 0..k-1 and the speed circle; None if infeasible."""
    line = lines[k]
    p, d = line.point, line.direction
    dot = _dot(p, d)
    disc = dot * dot + radius * radius - _dot(p, p)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    t_left, t_right = -dot - root, -dot + root
    for i in range(k):
        # _det(d, od) and _det(od, p - op) written out (the same operations): the LP's inner loop.
        (o_x, o_y), (od_x, od_y) = lines[i]
        denom = d[0] * od_y - d[1] * od_x
        numer = od_x * (p[1] - o_y) - od_y * (p[0] - o_x)
        if abs(denom) <= _EPS:
            if numer < 0.0:
                return None
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return None
    if direction_opt:
        t = t_right if _dot(opt, d) > 0.0 else t_left
    else:
        t = _dot(d, (opt[0] - p[0], opt[1] - p[1]))
        t = min(max(t, t_left), t_right)
    return (p[0] + t * d[0], p[1] + t * d[1])


def _lp2(
    lines: Sequence[HalfPlane],
    radius: float,
    opt: tuple[float, float],
    direction_opt: bool,
) -> tuple[int, tuple[float, float]]:
    """Nearest velocity to ``opt`` in every line and the circle; (index of first failure, v)."""
    if direction_opt:
        result = (opt[0] * radius, opt[1] * radius)
    elif _dot(opt, opt) > radius * radius:
        n = math.hypot(*opt)
        result = (opt[0] / n * radius, opt[1] / n * radius)
    else:
        result = opt
    for i, ((pt_x, pt_y), (d_x, d_y)) in enumerate(lines):
        # line.violation(result) written out (the same operations).
        if d_x * (pt_y - result[1]) - d_y * (pt_x - result[0]) > 0.0:
            found = _lp1(lines, i, radius, opt, direction_opt)
            if found is None:
                return i, result
            result = found
    return len(lines), result


def _lp3(
    lines: Sequence[HalfPlane], n_hard: int, begin: int, radius: float, result: tuple[float, float]
) -> tuple[float, float]:
    """Infeasible soft lines: keep the hard ones, minimise the largest soft violation."""
    distance = 0.0
    for i in range(begin, len(lines)):
        li = lines[i]
        if li.violation(result) <= distance:
            continue
        projected = list(lines[:n_hard])
        for j in range(n_hard, i):
            lj = lines[j]
            det = _det(li.direction, lj.direction)
            if abs(det) <= _EPS:
                if _dot(li.direction, lj.direction) > 0.0:
                    continue
                point = (0.5 * (li.point[0] + lj.point[0]), 0.5 * (li.point[1] + lj.point[1]))
            else:
                t = _det(lj.direction, (li.point[0] - lj.point[0], li.point[1] - lj.point[1]))
                t /= det
                point = (li.point[0] + t * li.direction[0], li.point[1] + t * li.direction[1])
            dx, dy = lj.direction[0] - li.direction[0], lj.direction[1] - li.direction[1]
            norm = math.hypot(dx, dy)
            if norm <= _EPS:
                continue
            projected.append(HalfPlane(point, (dx / norm, dy / norm)))
        fail, candidate = _lp2(projected, radius, (-li.direction[1], li.direction[0]), True)
        if fail >= len(projected):
            result = candidate
        distance = li.violation(result)
    return result


def solve_velocity(
    preferred: tuple[float, float],
    max_speed_m_s: float,
    hard: Sequence[HalfPlane],
    soft: Sequence[HalfPlane],
) -> tuple[float, float]:
    """The velocity nearest ``preferred`` within the speed circle, the hard and the soft lines.

    ``hard`` must be feasible together (e.g. :func:`velocity_box`, which contains 0); ``soft``
    are the neighbours' ORCA half-planes, relaxed as little as possible when they conflict.
    """
    lines = [*hard, *soft]
    fail, result = _lp2(lines, max_speed_m_s, preferred, False)
    if fail < len(lines):
        if fail < len(hard):
            # The hard set alone with the circle: solve it, then relax the soft lines from there.
            fail_h, result = _lp2(list(hard), max_speed_m_s, preferred, False)
            if fail_h < len(hard):
                return (0.0, 0.0)
            return _lp3(lines, len(hard), len(hard), max_speed_m_s, result)
        result = _lp3(lines, len(hard), fail, max_speed_m_s, result)
    return result
