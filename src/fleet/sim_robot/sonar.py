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
from fleet.sim_robot.geometry import ray_circle_hits, ray_rect_hits

__all__ = ["ARRAY_SIZE", "FIRING_PERIOD_NS", "FiringSchedule", "beam_offsets", "cast_rays"]

# One disc of each 8-disc array fires every 40 ms (a full sweep of an array takes 320 ms).
ARRAY_SIZE = 8
FIRING_PERIOD_NS = 40_000_000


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


def cast_rays(
    origins: np.ndarray,
    dirs: np.ndarray,
    ray_owner: np.ndarray,
    rects: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    circles: tuple[np.ndarray, np.ndarray],
    cos_min_incidence: float,
) -> np.ndarray:
    """Distance (m) to the nearest echoing surface along each ray, ``inf`` when none.

    Args:
        origins, dirs: (R, 2) ray origins (m) and unit directions.
        ray_owner: (R,) index of the robot carrying each ray; a ray never sees its own body.
        rects: (centres (K, 2), half extents (K, 2), unit x axes (K, 2), owner (K,)) of every
            rectangle (obstacles have owner -1, robot footprints their robot index).
        circles: (centres (C, 2), radii (C,)).
        cos_min_incidence: cosine of the specular limit; surfaces hit with a smaller |cos| of
            the incidence angle are not seen (0 sees everything).
    """
    best = np.full(origins.shape[0], np.inf)
    if origins.shape[0] == 0:
        return best
    o = origins[:, None, :]
    d = dirs[:, None, :]
    rc, rh, ru, rown = rects
    if rc.shape[0]:
        t, cos_inc = ray_rect_hits(o, d, rc[None], rh[None], ru[None])
        hidden = ray_owner[:, None] == rown[None, :]
        if cos_min_incidence > 0.0:
            hidden |= cos_inc < cos_min_incidence
        best = np.minimum(best, np.where(hidden, np.inf, t).min(axis=1))
    cc, cr = circles
    if cc.shape[0]:
        t, cos_inc = ray_circle_hits(o, d, cc[None], cr[None])
        if cos_min_incidence > 0.0:
            t = np.where(cos_inc < cos_min_incidence, np.inf, t)
        best = np.minimum(best, t.min(axis=1))
    return best


class FiringSchedule:
    """Which discs of one robot fire at each 40 ms tick: one disc of each 8-disc array, in order.

    Disc k belongs to array k // 8 (P3-DX: 0-7 front, 8-15 rear; P3-AT: 0-7 front only).
    """

    def __init__(self, n_discs: int) -> None:
        if n_discs < 1:
            raise SimError(f"a sonar ring needs at least one disc, got {n_discs}")
        self._n = n_discs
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
