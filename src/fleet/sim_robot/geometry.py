"""Planar geometry on oriented rectangles, circles and rays, vectorized with numpy.

An oriented rectangle is given by its centre ``c`` (..., 2) in m, its half extents ``h`` (..., 2)
in m along its own x and y, and its unit x axis ``u`` (..., 2) = (cos yaw, sin yaw). Its y axis
is ``perp(u)`` = (-u_y, u_x). All functions broadcast over leading dimensions, so a (N, 1, 2)
array against a (1, M, 2) array gives an (N, M) answer. Nothing here allocates Python objects
per element: the world calls these every step for every robot.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "point_rect_distance",
    "ray_circle_hits",
    "ray_rect_hits",
    "rect_circle_overlap",
    "rect_pair_overlap",
    "rect_rect_distance",
    "rect_vertices",
    "rects_overlap",
    "unit",
]

# Ray direction components below this are treated as this, so the slab test never divides by 0
# (a ray exactly parallel to a face then gets a huge, finite slab time).
_TINY = 1e-12


def unit(theta_rad: np.ndarray | float) -> np.ndarray:
    """Unit vectors (..., 2) for headings ``theta_rad`` (rad)."""
    theta = np.asarray(theta_rad, dtype=float)
    out = np.empty((*theta.shape, 2))
    np.cos(theta, out=out[..., 0])
    np.sin(theta, out=out[..., 1])
    return out


def _to_local(p: np.ndarray, c: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates of points ``p`` in the frame of rectangles (``c``, ``u``)."""
    dx = p[..., 0] - c[..., 0]
    dy = p[..., 1] - c[..., 1]
    return dx * u[..., 0] + dy * u[..., 1], dy * u[..., 0] - dx * u[..., 1]


def rect_vertices(c: np.ndarray, h: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Corners (..., 4, 2) of rectangles, counter-clockwise from (+x, +y)."""
    ax, ay = u[..., 0] * h[..., 0], u[..., 1] * h[..., 0]  # half length along the x axis
    bx, by = -u[..., 1] * h[..., 1], u[..., 0] * h[..., 1]  # half width along the y axis
    shape = np.broadcast_shapes(c.shape, h.shape, u.shape)
    out = np.empty((*shape[:-1], 4, 2))
    cx, cy = c[..., 0], c[..., 1]
    out[..., 0, 0], out[..., 0, 1] = cx + ax + bx, cy + ay + by
    out[..., 1, 0], out[..., 1, 1] = cx - ax + bx, cy - ay + by
    out[..., 2, 0], out[..., 2, 1] = cx - ax - bx, cy - ay - by
    out[..., 3, 0], out[..., 3, 1] = cx + ax - bx, cy + ay - by
    return out


def rects_overlap(
    ca: np.ndarray, ha: np.ndarray, ua: np.ndarray, cb: np.ndarray, hb: np.ndarray, ub: np.ndarray
) -> np.ndarray:
    """Separating-axis test: True where rectangle a and rectangle b overlap (touching is not).

    Only the four face normals of the two rectangles can separate them, and because both
    frames are orthonormal the projected radii only need |cos| and |sin| of the relative yaw.
    """
    cos = np.abs(ua[..., 0] * ub[..., 0] + ua[..., 1] * ub[..., 1])
    sin = np.abs(ua[..., 0] * ub[..., 1] - ua[..., 1] * ub[..., 0])
    dx = cb[..., 0] - ca[..., 0]
    dy = cb[..., 1] - ca[..., 1]
    hax, hay, hbx, hby = ha[..., 0], ha[..., 1], hb[..., 0], hb[..., 1]
    sep = np.abs(dx * ua[..., 0] + dy * ua[..., 1]) >= hax + hbx * cos + hby * sin
    sep |= np.abs(dy * ua[..., 0] - dx * ua[..., 1]) >= hay + hbx * sin + hby * cos
    sep |= np.abs(dx * ub[..., 0] + dy * ub[..., 1]) >= hbx + hax * cos + hay * sin
    sep |= np.abs(dy * ub[..., 0] - dx * ub[..., 1]) >= hby + hax * sin + hay * cos
    return ~sep


def rect_pair_overlap(
    ca: tuple[float, float],
    ha: tuple[float, float],
    ua: tuple[float, float],
    cb: tuple[float, float],
    hb: tuple[float, float],
    ub: tuple[float, float],
) -> bool:
    """:func:`rects_overlap` of one pair of rectangles given as (x, y) tuples (m; unit axes).

    The same arithmetic in the same order in scalar Python, so the answer is bit-identical; for
    a handful of pairs it is much cheaper than numpy's per-call overhead.
    """
    uax, uay = ua
    ubx, uby = ub
    hax, hay = ha
    hbx, hby = hb
    cos = abs(uax * ubx + uay * uby)
    sin = abs(uax * uby - uay * ubx)
    dx = cb[0] - ca[0]
    dy = cb[1] - ca[1]
    return not (
        abs(dx * uax + dy * uay) >= hax + hbx * cos + hby * sin
        or abs(dy * uax - dx * uay) >= hay + hbx * sin + hby * cos
        or abs(dx * ubx + dy * uby) >= hbx + hax * cos + hay * sin
        or abs(dy * ubx - dx * uby) >= hby + hax * sin + hay * cos
    )


def point_rect_distance(p: np.ndarray, c: np.ndarray, h: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Distance (m) from points ``p`` to rectangles; 0 for points inside."""
    lx, ly = _to_local(p, c, u)
    qx = np.maximum(np.abs(lx) - h[..., 0], 0.0)
    qy = np.maximum(np.abs(ly) - h[..., 1], 0.0)
    return np.hypot(qx, qy)


def rect_circle_overlap(
    c: np.ndarray, h: np.ndarray, u: np.ndarray, cc: np.ndarray, r: np.ndarray
) -> np.ndarray:
    """True where rectangles and circles (centre ``cc``, radius ``r``) overlap."""
    return point_rect_distance(cc, c, h, u) < r


def rect_rect_distance(
    ca: np.ndarray, ha: np.ndarray, ua: np.ndarray, cb: np.ndarray, hb: np.ndarray, ub: np.ndarray
) -> np.ndarray:
    """Distance (m) between rectangles a and b; 0 where they overlap.

    For two disjoint convex polygons the closest pair of points always includes a vertex of
    one of them, so the minimum of the 8 vertex-to-rectangle distances is exact.
    """
    va = rect_vertices(ca, ha, ua)
    vb = rect_vertices(cb, hb, ub)
    exp = (slice(None),) * (ca.ndim - 1) + (None, slice(None))
    d_ab = point_rect_distance(va, cb[exp], hb[exp], ub[exp]).min(axis=-1)
    d_ba = point_rect_distance(vb, ca[exp], ha[exp], ua[exp]).min(axis=-1)
    dist = np.minimum(d_ab, d_ba)
    return np.where(rects_overlap(ca, ha, ua, cb, hb, ub), 0.0, dist)


def ray_rect_hits(
    o: np.ndarray, d: np.ndarray, c: np.ndarray, h: np.ndarray, u: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Slab test of rays (origin ``o``, unit direction ``d``) against rectangles.

    Returns ``(t, cos_inc)``: the distance (m) along the ray to the entry face (``inf`` when
    missed, 0 when the origin is inside) and |cos| of the incidence angle between the ray and
    that face's normal (1 for an origin inside).
    """
    ox, oy = _to_local(o, c, u)
    dx = d[..., 0] * u[..., 0] + d[..., 1] * u[..., 1]
    dy = d[..., 1] * u[..., 0] - d[..., 0] * u[..., 1]
    sx = np.where(np.abs(dx) < _TINY, _TINY, dx)
    sy = np.where(np.abs(dy) < _TINY, _TINY, dy)
    hx, hy = h[..., 0], h[..., 1]
    tx1, tx2 = (-hx - ox) / sx, (hx - ox) / sx
    ty1, ty2 = (-hy - oy) / sy, (hy - oy) / sy
    near_x, near_y = np.minimum(tx1, tx2), np.minimum(ty1, ty2)
    t_near = np.maximum(near_x, near_y)
    t_far = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    hit = t_near <= t_far
    inside = hit & (t_near < 0.0) & (t_far >= 0.0)
    t = np.where(hit & (t_near >= 0.0), t_near, np.inf)
    t = np.where(inside, 0.0, t)
    cos_inc = np.where(near_x > near_y, np.abs(dx), np.abs(dy))
    cos_inc = np.where(inside, 1.0, cos_inc)
    return t, cos_inc


def ray_circle_hits(
    o: np.ndarray, d: np.ndarray, cc: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rays (origin ``o``, unit direction ``d``) against circles, solved analytically.

    Returns ``(t, cos_inc)`` as :func:`ray_rect_hits`; the normal at the hit is radial.
    """
    fx = o[..., 0] - cc[..., 0]
    fy = o[..., 1] - cc[..., 1]
    b = fx * d[..., 0] + fy * d[..., 1]
    q = fx * fx + fy * fy - r * r
    disc = b * b - q
    root = np.sqrt(np.maximum(disc, 0.0))
    t_near = -b - root
    inside = q < 0.0
    t = np.where((disc >= 0.0) & (t_near >= 0.0), t_near, np.inf)
    t = np.where(inside, 0.0, t)
    # At the entry point the radial normal n satisfies n . d = (b + t) / r = -root / r.
    cos_inc = np.where(inside, 1.0, root / r)
    return t, cos_inc
