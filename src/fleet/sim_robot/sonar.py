"""Sonar ray casting and the ARCOS firing schedule.

A disc is modelled as a fan of rays spread evenly over its beam; it reports the nearest echo
of any of its rays (the first echo is what a Pioneer's time-of-flight sonar measures). A ray
that meets a surface at an incidence angle (from the surface normal) above the specular
limit is not echoed by that surface (the paper, section IV-A: curved or slanted obstacles are
missed from some angles). Ranges are m, angles rad, times integer ns.
"""

from __future__ import annotations

import math

import numpy as np

from fleet.sim_robot.errors import SimError
from fleet.sim_robot.geometry import ray_circle_hits, ray_rect_hits, unit

__all__ = [
    "ARRAY_SIZE",
    "FIRING_PERIOD_NS",
    "FiringSchedule",
    "beam_offsets",
    "cast_discs",
    "in_beam",
]

# One disc of each 8-disc array fires every 40 ms (a full sweep of an array takes 320 ms).
ARRAY_SIZE = 8
FIRING_PERIOD_NS = 40_000_000
# Discs sit within this distance (m) of their robot's centre (P3-AT: 0.28 m).
_DISC_RADIUS_M = 1.0


def beam_offsets(beam_rad: float, rays_per_beam: int) -> np.ndarray:
    """Ray angles (rad) relative to the disc heading, spread evenly across the full beam.

    Raises:
        SimError: ``rays_per_beam`` < 1 or the beam is not finite and positive.
    """
    if rays_per_beam < 1:
        raise SimError(f"rays_per_beam must be >= 1, got {rays_per_beam}")
    if not (math.isfinite(beam_rad) and beam_rad > 0.0):
        raise SimError(f"sonar beam must be a positive angle, got {beam_rad}")
    if rays_per_beam == 1:
        return np.zeros(1)
    return np.linspace(-0.5 * beam_rad, 0.5 * beam_rad, rays_per_beam)


def in_beam(
    origins: np.ndarray,
    heading_u: np.ndarray,
    cos_half: np.ndarray,
    sin_half: np.ndarray,
    reach: np.ndarray,
    centres: np.ndarray,
    bounds: np.ndarray,
) -> np.ndarray:
    """True where a shape's bounding circle may meet a disc's beam within its reach.

    A conservative narrow-beam test, elementwise over broadcast shapes: a shape (centre (..., 2),
    bounding radius ``bounds`` in m) can only echo a disc (origin (..., 2), unit heading
    (..., 2), cos and sin of its half beam width, at most pi/2, reach in m) if its circle comes
    within ``reach`` of the origin and meets the beam's cone: the centre is inside the cone,
    within ``bounds`` of the cone's edge ray, or within ``bounds`` of its apex. Trig-free,
    because it runs on every candidate pair.
    """
    wx = centres[..., 0] - origins[..., 0]
    wy = centres[..., 1] - origins[..., 1]
    ux, uy = heading_u[..., 0], heading_u[..., 1]
    along = wx * ux + wy * uy
    across = np.abs(wy * ux - wx * uy)
    dist2 = wx * wx + wy * wy
    # In the frame (along, across) the cone's upper edge is the ray along (cos, sin); the
    # centre is within `bounds` of that ray (or inside the cone) when its signed distance to
    # the edge line is at most `bounds` and it projects onto the ray's forward half.
    meets = (across * cos_half - along * sin_half <= bounds) & (
        along * cos_half + across * sin_half >= 0.0
    )
    meets |= dist2 <= bounds * bounds
    return meets & (dist2 <= (reach + bounds) ** 2)


def cast_discs(
    origins: np.ndarray,
    headings: np.ndarray,
    offsets: np.ndarray,
    half_beam: np.ndarray,
    reach: np.ndarray,
    owner: np.ndarray,
    robot_xy: np.ndarray,
    rects: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    circles: tuple[np.ndarray, np.ndarray],
    cos_min_incidence: float,
) -> np.ndarray:
    """Distance (m) to the nearest echoing surface seen by each disc's rays, ``inf`` when none.

    Broad phases keep the cost proportional to what the beams can see rather than to discs x
    shapes: :func:`in_beam` drops shapes outside each disc's cone, and only the rest are ray
    cast. With many discs and shapes, shapes out of reach of a robot's centre are first
    dropped for all its discs (it gives the same pairs: a disc lies within 1 m of its robot).
    Gathers use ``take`` (much faster than fancy indexing of 2-D arrays) and every
    trigonometric function is evaluated per disc, never per pair.

    Args:
        origins: (G, 2) disc positions in the world (m).
        headings: (G,) disc headings in the world (rad).
        offsets: (G, B) ray angles relative to the heading (rad).
        half_beam: (G,) half of each disc's beam width (rad), covering ``offsets``.
        reach: (G,) distance (m) beyond which echoes do not matter (the maximum range).
        owner: (G,) index of the robot carrying each disc; a disc never sees its own body.
        robot_xy: (N, 2) robot centres (m), indexed by ``owner``; every disc of a robot must
            lie within 1 m of its centre.
        rects: (centres (K, 2), half extents (K, 2), unit x axes (K, 2), owner (K,),
            bounding radii (K,)) of every rectangle (obstacles have owner -1, robot
            footprints their robot index).
        circles: (centres (C, 2), radii (C,)).
        cos_min_incidence: cosine of the specular limit; surfaces hit with a smaller |cos| of
            the incidence angle are not seen (0 sees everything).
    """
    best = np.full(origins.shape[0], np.inf)
    if origins.shape[0] == 0:
        return best
    heading_u = unit(headings)
    ray_u = unit(headings[:, None] + offsets)
    cos_half, sin_half = np.cos(half_beam), np.sin(half_beam)
    rc, rh, ru, rown, rbound = rects
    cc, cr = circles
    beams = (origins, heading_u, cos_half, sin_half, reach, owner, robot_xy)
    for centres, bounds, own in ((rc, rbound, rown), (cc, cr, None)):
        if centres.shape[0] == 0:
            continue
        if origins.shape[0] * centres.shape[0] <= _DENSE_PAIRS:
            g, k = _dense_candidates(beams, centres, bounds, own)
        else:
            g, k = _sparse_candidates(beams, centres, bounds, own)
        if g.shape[0] == 0:
            continue
        o = origins.take(g, axis=0)[:, None, :]
        d = ray_u.take(g, axis=0)
        if own is not None:
            t, cos_inc = ray_rect_hits(
                o, d, rc.take(k, axis=0)[:, None], rh.take(k, axis=0)[:, None],
                ru.take(k, axis=0)[:, None],
            )  # fmt: skip
        else:
            t, cos_inc = ray_circle_hits(o, d, cc.take(k, axis=0)[:, None], cr.take(k)[:, None])
        if cos_min_incidence > 0.0:
            t = np.where(cos_inc < cos_min_incidence, np.inf, t)
        np.minimum.at(best, g, t.min(axis=1))
    return best


# Up to this many disc x shape pairs, all of them go straight to the beam test.
_DENSE_PAIRS = 1024

_Beams = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _dense_candidates(
    beams: _Beams, centres: np.ndarray, bounds: np.ndarray, own: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """(disc, shape) index pairs that pass :func:`in_beam`, testing every pair.

    ``beams`` are :func:`cast_discs`'s (origins, unit headings, cos and sin of the half beams,
    reach, owner, robot centres); ``own`` the robot owning each shape (None: no robot does).
    """
    origins, heading_u, cos_half, sin_half, reach, owner, _ = beams
    meets = in_beam(
        origins[:, None], heading_u[:, None], cos_half[:, None], sin_half[:, None],
        reach[:, None], centres[None], bounds[None],
    )  # fmt: skip
    if own is not None:
        meets &= owner[:, None] != own[None, :]
    return meets.nonzero()


def _sparse_candidates(
    beams: _Beams, centres: np.ndarray, bounds: np.ndarray, own: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_dense_candidates`, dropping shapes out of reach of each robot's centre first."""
    origins, heading_u, cos_half, sin_half, reach, owner, rxy = beams
    reach_max = float(reach.max()) + _DISC_RADIUS_M
    dx = centres[None, :, 0] - rxy[:, 0, None]
    dy = centres[None, :, 1] - rxy[:, 1, None]
    near = dx * dx + dy * dy <= (reach_max + bounds[None, :]) ** 2
    if own is not None:
        near &= np.arange(rxy.shape[0])[:, None] != own[None, :]
    g, k = np.nonzero(near.take(owner, axis=0))
    keep = in_beam(
        origins.take(g, axis=0), heading_u.take(g, axis=0), cos_half.take(g),
        sin_half.take(g), reach.take(g), centres.take(k, axis=0), bounds.take(k),
    )  # fmt: skip
    return g[keep], k[keep]


class FiringSchedule:
    """Which discs of one robot fire at each 40 ms tick: one disc of each 8-disc array, in order.

    Disc k belongs to array k // 8 (P3-DX: 0-7 front, 8-15 rear; P3-AT: 0-7 front only). The
    world's :meth:`~fleet.sim_robot.world.World.fire_sonars` runs the same schedule for many
    robots at once; this class serves callers that schedule one robot at a time.
    """

    def __init__(self, n_discs: int) -> None:
        if n_discs < 1:
            raise SimError(f"a sonar ring needs at least one disc, got {n_discs}")
        self._arrays = np.arange(0, n_discs, ARRAY_SIZE)
        self._sizes = np.minimum(ARRAY_SIZE, n_discs - self._arrays)
        self._tick = 0

    def reset(self) -> None:
        """Start again from the first disc of each array."""
        self._tick = 0

    def next(self) -> np.ndarray:
        """Disc indices that fire at this tick, then advance to the next tick."""
        discs = self._arrays + self._tick % self._sizes
        self._tick += 1
        return discs
