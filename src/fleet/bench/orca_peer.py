"""The idealised ORCA peer of ``fleet bench nav``: RVO2 (pyrvo bindings) on the same scenarios.

Each robot is a holonomic disc of its model's enclosing radius
(:attr:`~fleet.control.models.RobotModel.radius_m`: p3dx 0.33 m, p3at 0.40 m) with perfect
knowledge of every position and velocity, no sensing, no acceleration limit and no heading. It
shares with the fleet's runs the starts, the goals (the closed form of eq. 2,
:func:`fleet.control.consensus.scenario_goals`), the goal tolerance, the time limit and the speed
limit, each robot's model's top speed (p3dx 1.2 m/s, p3at 0.7 m/s), what the fleet's governor
allows in the open.

- RVO2 steps 0.1 s; agents consider neighbours within 5 m (the sonar range), at most 10 of them,
  with time horizons of 3 s for agents and 1.5 s for obstacles.
- Static obstacles are RVO2 polygons in counter-clockwise order (``process_obstacles`` builds
  the obstacle tree): boxes as their rectangles, walls as rectangles of their thickness around
  the segment extended by half the thickness at each end (as the simulated world builds them),
  circles as 16-gons circumscribing the circle.
- Preferred velocity: from a global roadmap, as in RVO2's own Roadmap example, with perfect
  knowledge of the static obstacles (the peer is idealised; other robots are left to ORCA).
  Computed once per scenario and robot radius r (:func:`build_roadmap`):

  - Nodes: the obstacle corners pushed out by r + 0.1 m (``ROADMAP_MARGIN_M``): each
    rectangle's corners offset by that much along both of its axes, and the vertices of the
    octagon circumscribing each circle grown by that much. A node nearer than r + 0.01 m to
    another obstacle (neighbouring obstacles, pocket walls meeting at a corner) is tried again
    with the margin halved, then quartered, else dropped; coincident nodes are kept once.
  - Sight: two points see each other when the segment between them clears every edge of
    RVO2's obstacle polygons by r (exact segment-to-segment distances,
    :func:`segment_clearance`). RVO2's ``query_visibility`` is not used: it treats obstacle
    edges and the sight line as infinite lines, so it rejects clear sight lines that point at
    a distant obstacle, and robots circled a roadmap node they could not leave.
  - Distances: shortest roadmap distances between nodes over the sight graph
    (Floyd-Warshall), then from each node to each robot's goal through the nodes that goal
    sees.

  Every step, a robot's waypoint is, of its goal and the roadmap nodes it sees from where it
  stands (clearing obstacles by r - 2 cm, so that a robot ORCA holds against a wall still sees
  along it), the one with the least straight distance + roadmap distance to the goal; exact
  ties go to the farther point, so a robot standing on a node moves on. Its preferred velocity
  points at that waypoint at the robot's top speed, scaled by (that remaining distance) / 0.5 m
  inside the last 0.5 m, and is 0 once the goal is reached. A robot that sees no waypoint
  (pushed into an obstacle's margin) heads for the best one regardless, which is its goal
  itself where the roadmap does not reach it; the report counts the robot-steps of each kind
  (``roadmap``, with the node counts). A random perturbation below 1 mm/s (seeded: the bench
  passes the scenario index) is added, as RVO2's examples add, so that perfectly symmetric
  encounters (a head-on swap) do not stall.

  Before the roadmap, the preferred velocity pointed straight at the goal, as ORCA alone
  does: robots stalled face-on against convex obstacles and in U pockets (15% success on the
  bench's first 20 scenarios of seed 0, against 95% with the roadmap; 96.5% on the first 200),
  which made a weak baseline.
- A robot has reached its goal within the goal tolerance and keeps it while within twice the
  tolerance (the fleet navigator's hysteresis); the run ends when every robot holds its goal,
  or at the time limit.
- Contacts are events with the simulated world's hysteresis: a robot pair opens a contact when
  the discs overlap, a robot and an obstacle when the disc overlaps the obstacle's true shape
  (rectangle or circle), and the contact closes once the gap exceeds
  :data:`fleet.sim_robot.world.CONTACT_RELEASE_M` (3 cm). ORCA drives agents to exactly
  touching and RVO2 computes in float32, so overlaps up to 1 mm (``GRAZE_M``) are grazes, not
  contacts; the deepest overlap of each kind is reported (``max_overlap_m``). Separations and
  clearances are disc-to-disc and disc-to-shape gaps (0 when overlapping): the disc encloses
  the footprint, so they are conservative against the fleet's footprint-to-footprint figures.
"""

from __future__ import annotations

import importlib.metadata
import math
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np

from fleet.bench.errors import BenchError
from fleet.control.consensus import scenario_goals
from fleet.control.models import get_model
from fleet.schemas.config import Scenario
from fleet.sim_robot.geometry import point_rect_distance, rect_vertices, unit
from fleet.sim_robot.world import CONTACT_RELEASE_M

__all__ = [
    "DT_S",
    "ROADMAP_MARGIN_M",
    "OrcaUnavailableError",
    "Roadmap",
    "Shapes",
    "build_roadmap",
    "load_pyrvo",
    "run_orca",
    "segment_clearance",
]

DT_S = 0.1
NEIGHBOR_DIST_M = 5.0
MAX_NEIGHBORS = 10
TIME_HORIZON_S = 3.0
TIME_HORIZON_OBST_S = 1.5
SLOW_RADIUS_M = 0.5
CIRCLE_SIDES = 16
PERTURB_M_S = 1e-3
# Roadmap nodes stand this far (m) beyond the robot's radius from the obstacle corners.
ROADMAP_MARGIN_M = 0.1
ROADMAP_CIRCLE_SIDES = 8
_NODE_MARGIN_FRACTIONS = (1.0, 0.5, 0.25)  # of ROADMAP_MARGIN_M, tried in turn
_NODE_CLEAR_M = 0.01  # least clearance (m) of a node beyond the radius
_MIN_WAYPOINT_M = 1e-3  # a waypoint nearer than this (m) is passed
_TIE_BREAK = 1e-6  # per m of straight distance: exact ties go to the farther waypoint
_VIS_SLACK_M = 0.02  # a robot sees a waypoint when its path clears obstacles by radius - this
_FIRST_TRIES = 4  # best candidates per robot checked at once, before the rest
# ORCA keeps agents exactly touching (its LP's boundary) and RVO2 computes in float32, so discs
# graze by a few µm; overlaps up to this depth (m) are not contacts (the deepest is reported).
GRAZE_M = 1e-3


class OrcaUnavailableError(BenchError):
    """pyrvo (the RVO2 bindings) cannot be imported."""


def load_pyrvo() -> tuple[ModuleType | None, str]:
    """The ``pyrvo`` module, or None, and a note: its version, or why it is missing."""
    try:
        import pyrvo
    except ImportError as exc:
        return None, (
            f"ORCA peer skipped: {exc}. Install the bench extra: pip install -e '.[bench]' "
            "(pyrvo>=0.4)"
        )
    try:
        version = importlib.metadata.version("pyrvo")
    except importlib.metadata.PackageNotFoundError:
        version = "(version unknown)"
    return pyrvo, f"pyrvo {version}"


@dataclass(frozen=True, eq=False)
class Shapes:
    """The obstacles' true shapes (m): rectangles (centres ``rect_c`` (R, 2), half extents
    ``rect_h`` (R, 2), unit x axes ``rect_u`` (R, 2); boxes then walls) and circles (centres
    ``circ_c`` (C, 2), radii ``circ_r`` (C,))."""

    rect_c: np.ndarray
    rect_h: np.ndarray
    rect_u: np.ndarray
    circ_c: np.ndarray
    circ_r: np.ndarray

    @property
    def count(self) -> int:
        """Number of obstacles."""
        return self.rect_c.shape[0] + self.circ_r.shape[0]

    def gaps(self, pos: np.ndarray) -> np.ndarray:
        """(N, R + C) distance (m) from each point of ``pos`` (N, 2) to each obstacle's shape,
        rectangles then circles; negative inside a circle."""
        return np.concatenate(
            [
                point_rect_distance(
                    pos[:, None], self.rect_c[None], self.rect_h[None], self.rect_u[None]
                ),
                np.linalg.norm(pos[:, None] - self.circ_c[None], axis=2) - self.circ_r[None],
            ],
            axis=1,
        )


def _obstacles(scenario: Scenario) -> Shapes:
    """The obstacles of ``scenario``, in m, built as the simulated world builds them."""
    obs = scenario.obstacles
    c, h, yaw = [], [], []
    for box in obs.boxes:
        c.append(box.center_m)
        h.append((0.5 * box.size_m[0], 0.5 * box.size_m[1]))
        yaw.append(math.radians(box.yaw_deg))
    for wall in obs.walls:
        (x0, y0), (x1, y1) = wall.start_m, wall.end_m
        c.append((0.5 * (x0 + x1), 0.5 * (y0 + y1)))
        h.append((0.5 * (math.hypot(x1 - x0, y1 - y0) + wall.thickness_m), 0.5 * wall.thickness_m))
        yaw.append(math.atan2(y1 - y0, x1 - x0))
    return Shapes(
        rect_c=np.array(c, dtype=float).reshape(-1, 2),
        rect_h=np.array(h, dtype=float).reshape(-1, 2),
        rect_u=unit(np.array(yaw, dtype=float)).reshape(-1, 2),
        circ_c=np.array([k.center_m for k in obs.circles], dtype=float).reshape(-1, 2),
        circ_r=np.array([k.radius_m for k in obs.circles], dtype=float),
    )


def _polygons(shapes: Shapes) -> list[list[tuple[float, float]]]:
    """Every obstacle as a counter-clockwise polygon (circles as circumscribed 16-gons)."""
    polys = [
        [(float(x), float(y)) for x, y in quad]
        for quad in rect_vertices(shapes.rect_c, shapes.rect_h, shapes.rect_u)
    ]
    angles = math.tau * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
    for (cx, cy), r in zip(shapes.circ_c, shapes.circ_r, strict=True):
        # Vertices at r / cos(pi / K) put the polygon's edges on the circle, so it covers it.
        rv = r / math.cos(math.pi / CIRCLE_SIDES)
        polys.append([(float(cx + rv * math.cos(a)), float(cy + rv * math.sin(a))) for a in angles])
    return polys


@dataclass(frozen=True, eq=False)
class Roadmap:
    """Each robot's candidate waypoints and their roadmap distance to its goal.

    Attributes:
        points: per robot, (V + 1, 2) points (m): the roadmap nodes of its radius, then its goal.
        to_goal: per robot, (V + 1,) shortest roadmap distance (m) from each point to its goal
            (0 for the goal, inf where the roadmap does not reach it).
        edge_a, edge_b: (E, 2) ends (m) of every obstacle polygon's edges.
        nodes: number of roadmap nodes per robot radius (m, rounded to 1 mm).
    """

    points: tuple[np.ndarray, ...]
    to_goal: tuple[np.ndarray, ...]
    edge_a: np.ndarray
    edge_b: np.ndarray
    nodes: dict[float, int]


def segment_clearance(
    p: np.ndarray, q: np.ndarray, edge_a: np.ndarray, edge_b: np.ndarray
) -> np.ndarray:
    """Distance (m) from each segment ``p``-``q`` (..., 2) to the nearest edge.

    Edges run from ``edge_a`` to ``edge_b`` (E, 2); 0 where they cross, inf without edges;
    shape (...).
    """
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    if edge_a.shape[0] == 0:
        return np.full(np.broadcast_shapes(p.shape, q.shape)[:-1], math.inf)
    # Components apart, segments on the last axis but one, edges on the last: (..., 1) x (E,).
    px, py, qx, qy = p[..., 0, None], p[..., 1, None], q[..., 0, None], q[..., 1, None]
    ax, ay, bx, by = edge_a[:, 0], edge_a[:, 1], edge_b[:, 0], edge_b[:, 1]
    dx, dy, ex, ey = qx - px, qy - py, bx - ax, by - ay
    d_sq = np.maximum(dx * dx + dy * dy, 1e-18)
    e_sq = np.maximum(ex * ex + ey * ey, 1e-18)

    dist_sq = np.minimum(
        np.minimum(
            _to_segment_sq(ax, ay, px, py, dx, dy, d_sq),
            _to_segment_sq(bx, by, px, py, dx, dy, d_sq),
        ),
        np.minimum(
            _to_segment_sq(px, py, ax, ay, ex, ey, e_sq),
            _to_segment_sq(qx, qy, ax, ay, ex, ey, e_sq),
        ),
    )
    side_a = dx * (ay - py) - dy * (ax - px)
    side_b = dx * (by - py) - dy * (bx - px)
    side_p = ex * (py - ay) - ey * (px - ax)
    side_q = ex * (qy - ay) - ey * (qx - ax)
    hit = (side_a * side_b < 0.0) & (side_p * side_q < 0.0)
    return np.sqrt(np.where(hit, 0.0, dist_sq).min(axis=-1))


def _to_segment_sq(
    x: np.ndarray,
    y: np.ndarray,
    x0: np.ndarray,
    y0: np.ndarray,
    vx: np.ndarray,
    vy: np.ndarray,
    v_sq: np.ndarray,
) -> np.ndarray:
    """Squared distance (m²) from points (``x``, ``y``) to segments from (``x0``, ``y0``) along
    (``vx``, ``vy``) of squared length ``v_sq`` (> 0), broadcast together."""
    t = np.clip(((x - x0) * vx + (y - y0) * vy) / v_sq, 0.0, 1.0)
    gx, gy = x0 + t * vx - x, y0 + t * vy - y
    return gx * gx + gy * gy


def _roadmap_nodes(shapes: Shapes, radius_m: float) -> np.ndarray:
    """Roadmap nodes (V, 2) for discs of ``radius_m`` (m): see the module docstring."""
    rect_c, rect_h, rect_u = shapes.rect_c, shapes.rect_h, shapes.rect_u
    circ_c, circ_r = shapes.circ_c, shapes.circ_r
    angles = math.tau * np.arange(ROADMAP_CIRCLE_SIDES) / ROADMAP_CIRCLE_SIDES
    octagon = np.stack([np.cos(angles), np.sin(angles)], axis=1) / math.cos(
        math.pi / ROADMAP_CIRCLE_SIDES
    )
    # RVO2's circle is the circumscribed 16-gon: its vertices stand this far from the centre.
    circ_reach = circ_r / math.cos(math.pi / CIRCLE_SIDES)
    tries = []
    for frac in _NODE_MARGIN_FRACTIONS:
        offset = radius_m + frac * ROADMAP_MARGIN_M
        rect_nodes = rect_vertices(rect_c, rect_h + offset, rect_u).reshape(-1, 2)
        circ_nodes = (circ_c[:, None] + (circ_r[:, None, None] + offset) * octagon).reshape(-1, 2)
        tries.append(np.vstack([rect_nodes, circ_nodes]))
    cand = np.stack(tries)  # (F, K, 2): the corner nodes at each margin tried
    clear = np.full(cand.shape[:2], math.inf)
    if rect_c.shape[0]:
        d = point_rect_distance(cand[:, :, None], rect_c, rect_h, rect_u)
        clear = np.minimum(clear, d.min(axis=2))
    if circ_r.shape[0]:
        d = np.linalg.norm(cand[:, :, None] - circ_c, axis=3) - circ_reach
        clear = np.minimum(clear, d.min(axis=2))
    ok = clear >= radius_m + _NODE_CLEAR_M
    keep = np.nonzero(ok.any(axis=0))[0]
    nodes = cand[ok.argmax(axis=0)[keep], keep]
    # Pocket walls share corners: identical nodes are kept once.
    return np.unique(np.round(nodes, 6), axis=0)


def build_roadmap(
    polygons: list[list[tuple[float, float]]], shapes: Shapes, goals: np.ndarray, radii: np.ndarray
) -> Roadmap:
    """The roadmap of the module docstring, once per scenario.

    ``polygons`` are RVO2's obstacles (m, counter-clockwise), ``shapes`` the obstacles' true
    shapes, ``goals`` (N, 2) the robots' goals (m) and ``radii`` (N,) their radii (m).
    """
    edge_a = np.array([v for poly in polygons for v in poly], dtype=float).reshape(-1, 2)
    edge_b = np.array([v for poly in polygons for v in (*poly[1:], poly[0])], dtype=float)
    edge_b = edge_b.reshape(-1, 2)
    n = len(radii)
    points: list[np.ndarray] = [np.zeros((1, 2))] * n
    to_goal: list[np.ndarray] = [np.zeros(1)] * n
    counts: dict[float, int] = {}
    for radius in np.unique(radii):
        r = float(radius)
        nodes = _roadmap_nodes(shapes, r)
        v = nodes.shape[0]
        counts[round(r, 3)] = v
        seen = segment_clearance(nodes[:, None], nodes[None], edge_a, edge_b) >= r
        graph = np.where(seen, np.linalg.norm(nodes[:, None] - nodes[None], axis=2), math.inf)
        np.fill_diagonal(graph, 0.0)
        for k in range(v):  # Floyd-Warshall: all-pairs shortest roadmap distances
            np.minimum(graph, graph[:, k : k + 1] + graph[k : k + 1, :], out=graph)
        mine = np.nonzero(radii == radius)[0]
        first_leg = np.where(
            segment_clearance(goals[mine, None], nodes[None], edge_a, edge_b) >= r,
            np.linalg.norm(goals[mine, None] - nodes[None], axis=2),
            math.inf,
        )  # (robots of this radius, V)
        via = (first_leg[:, :, None] + graph[None]).min(axis=1) if v else first_leg
        for row, i in enumerate(mine):
            points[i] = np.vstack([nodes, goals[i][None]])
            to_goal[i] = np.append(via[row], 0.0)
    return Roadmap(
        points=tuple(points), to_goal=tuple(to_goal), edge_a=edge_a, edge_b=edge_b, nodes=counts
    )


def _waypoints(
    roadmap: Roadmap, robots: np.ndarray, pos: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each robot index of ``robots`` at ``pos`` (M, 2) (m) with ``radii`` (M,) (m): its
    waypoint (M, 2) (m), its remaining roadmap distance (M,) (m) and whether it sees it (M,).

    Candidates are tried in order of straight + roadmap distance, the best ``_FIRST_TRIES`` of
    every robot at once, then the rest of the robots that saw none of those.
    """
    m = len(robots)
    target = pos.copy()
    remaining = np.zeros(m)
    seen = np.zeros(m, dtype=bool)
    ranked: list[tuple[np.ndarray, np.ndarray]] = []
    for row, i in enumerate(robots):
        pts, to_goal = roadmap.points[i], roadmap.to_goal[i]
        d = np.linalg.norm(pts - pos[row], axis=1)
        total = d + to_goal
        usable = np.nonzero(np.isfinite(total) & (d >= _MIN_WAYPOINT_M))[0]
        order = usable[np.argsort(total[usable] - _TIE_BREAK * d[usable], kind="stable")]
        ranked.append((order, total))
        if order.size:  # the fallback: the best candidate, seen or not
            target[row], remaining[row] = pts[order[0]], total[order[0]]
    need = radii - _VIS_SLACK_M
    first = np.repeat(pos[:, None], _FIRST_TRIES, axis=1)
    for row, i in enumerate(robots):
        top = ranked[row][0][:_FIRST_TRIES]
        first[row, : top.size] = roadmap.points[i][top]
    clear = segment_clearance(pos[:, None], first, roadmap.edge_a, roadmap.edge_b)
    for row, i in enumerate(robots):
        order, total = ranked[row]
        ok = np.nonzero(clear[row, : min(order.size, _FIRST_TRIES)] >= need[row])[0]
        if not ok.size and order.size > _FIRST_TRIES:
            rest = order[_FIRST_TRIES:]
            more = segment_clearance(
                pos[row], roadmap.points[i][rest], roadmap.edge_a, roadmap.edge_b
            )
            ok = np.nonzero(more >= need[row])[0] + _FIRST_TRIES
        if ok.size:
            j = order[ok[0]]
            target[row], remaining[row], seen[row] = roadmap.points[i][j], total[j], True
    return target, remaining, seen


class _Watch:
    """What a run's steps show (module docstring): contact events with their hysteresis, the
    least gaps and deepest overlaps, each robot's reach (with its hysteresis) and path length,
    and how often a robot saw its waypoint."""

    def __init__(
        self,
        shapes: Shapes,
        starts: np.ndarray,
        goals: np.ndarray,
        radii: np.ndarray,
        top_m_s: np.ndarray,
    ):
        n = len(radii)
        self.shapes, self.starts, self.goals, self.radii = shapes, starts, goals, radii
        self.top_m_s = top_m_s  # (N,) each robot's top speed (m/s)
        self.rr_open = np.zeros((n, n), dtype=bool)
        self.ro_open = np.zeros((n, shapes.count), dtype=bool)
        self.rr_events = self.ro_events = 0
        self.reached = np.zeros(n, dtype=bool)
        self.reached_at = np.full(n, math.nan)
        self.path_m = np.zeros(n)
        self.min_sep = np.full(n, math.inf)
        self.min_clear = np.full(n, math.inf)
        self.upper = np.triu(np.ones((n, n), dtype=bool), 1)
        self.overlap_rr = self.overlap_ro = 0.0  # deepest (m), to tell grazes from contacts
        self.pos = starts.copy()
        self.waypoint_steps = {"seen": 0, "unseen": 0}

    def see(self, pos: np.ndarray, t_s: float, tol_m: float) -> None:
        """The robots stand at ``pos`` (N, 2) (m) at ``t_s`` (s); ``tol_m``: goal tolerance."""
        radii, n = self.radii, len(self.radii)
        self.path_m += np.linalg.norm(pos - self.pos, axis=1)
        self.pos = pos
        # Gaps (m, negative when overlapping): disc to disc, disc to obstacle shape.
        rr_gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - radii[:, None] - radii[None]
        np.fill_diagonal(rr_gap, math.inf)
        ro_gap = self.shapes.gaps(pos) - radii[:, None]
        if n > 1:
            self.min_sep = np.minimum(self.min_sep, np.maximum(rr_gap.min(axis=1), 0.0))
        if self.shapes.count:
            self.min_clear = np.minimum(self.min_clear, np.maximum(ro_gap.min(axis=1), 0.0))
        self.overlap_rr = max(self.overlap_rr, -float(rr_gap.min(initial=0.0)))
        self.overlap_ro = max(self.overlap_ro, -float(ro_gap.min(initial=0.0)))
        rr_touch = (rr_gap < -GRAZE_M) & self.upper
        self.rr_events += int((rr_touch & ~self.rr_open).sum())
        self.rr_open = rr_touch | (self.rr_open & (rr_gap <= CONTACT_RELEASE_M))
        ro_touch = ro_gap < -GRAZE_M
        self.ro_events += int((ro_touch & ~self.ro_open).sum())
        self.ro_open = ro_touch | (self.ro_open & (ro_gap <= CONTACT_RELEASE_M))
        dist = np.linalg.norm(self.goals - pos, axis=1)
        now = (self.reached & (dist <= 2.0 * tol_m)) | (dist <= tol_m)
        self.reached_at = np.where(now & ~self.reached, t_s, self.reached_at)
        self.reached = now

    def robots(self, scenario: Scenario) -> list[dict[str, Any]]:
        """Each robot's entry of the report."""
        starts, goals, pos, reached = self.starts, self.goals, self.pos, self.reached
        return [
            {
                "id": spec.id,
                "model": spec.model,
                "start": [round(float(v), 4) for v in starts[i]],
                "goal": [round(float(v), 4) for v in goals[i]],
                "final": [round(float(v), 4) for v in pos[i]],
                "final_error_m": round(float(np.linalg.norm(goals[i] - pos[i])), 4),
                "reached": bool(reached[i]),
                "time_to_goal_s": round(float(self.reached_at[i]), 3) if reached[i] else None,
                "path_length_m": round(float(self.path_m[i]), 4),
                "min_robot_separation_m": _finite(self.min_sep[i]),
                "min_obstacle_clearance_m": _finite(self.min_clear[i]),
            }
            for i, spec in enumerate(scenario.robots)
        ]


def _simulator(pyrvo: ModuleType, watch: _Watch, polygons: list[list[tuple[float, float]]]) -> Any:
    """RVO2's simulator with one agent per robot (at its start) and the obstacle polygons."""
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(DT_S)
    for (x, y), r, top in zip(watch.starts, watch.radii, watch.top_m_s, strict=True):
        sim.add_agent(
            [float(x), float(y)],
            NEIGHBOR_DIST_M,
            MAX_NEIGHBORS,
            TIME_HORIZON_S,
            TIME_HORIZON_OBST_S,
            float(r),
            float(top),
        )
    for poly in polygons:
        sim.add_obstacle(poly)
    sim.process_obstacles()
    return sim


def _preferred(roadmap: Roadmap, watch: _Watch, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) preferred velocities (m/s): towards each moving robot's waypoint, slowing in the
    last :data:`SLOW_RADIUS_M`, plus the random perturbation; counts the waypoints seen."""
    n, pos, radii = len(watch.radii), watch.pos, watch.radii
    pref = np.zeros((n, 2))
    moving = np.nonzero(~watch.reached)[0]
    target, remaining_m, seen = _waypoints(roadmap, moving, pos[moving], radii[moving])
    watch.waypoint_steps["seen"] += int(seen.sum())
    watch.waypoint_steps["unseen"] += int((~seen).sum())
    heading = target - pos[moving]
    norm = np.maximum(np.hypot(heading[:, 0], heading[:, 1]), 1e-9)[:, None]
    speed = (watch.top_m_s[moving] * np.minimum(1.0, remaining_m / SLOW_RADIUS_M))[:, None]
    pref[moving] = heading / norm * speed
    angle = rng.uniform(0.0, math.tau, n)
    pref += rng.uniform(0.0, PERTURB_M_S, n)[:, None] * np.stack(
        [np.cos(angle), np.sin(angle)], axis=1
    )
    return pref


def run_orca(
    scenario: Scenario,
    seed: int = 0,
    time_limit_s: float | None = None,
    pyrvo: ModuleType | None = None,
) -> dict[str, Any]:
    """Run ``scenario`` with ORCA (see the module docstring) and report like ``run_inproc``.

    ``time_limit_s`` (s, simulated) overrides the scenario's; ``seed`` seeds the perturbation.
    Returns a dict with the fleet report's summary keys: ``outcome`` ("reached" or "timeout"),
    ``all_reached``, ``collisions``, ``contacts`` {"robot_robot", "robot_obstacle"},
    ``duration_s``, ``wall_s`` and ``robots`` (id, model, start, goal, final, final_error_m,
    reached, time_to_goal_s, path_length_m, min_robot_separation_m, min_obstacle_clearance_m),
    plus ``max_overlap_m`` {"robot_robot", "robot_obstacle"} (the deepest overlaps, grazes
    included) and ``roadmap`` {"nodes": per radius, "waypoint_steps": {"seen", "unseen"}}.

    Raises:
        OrcaUnavailableError: pyrvo is not installed (and none was passed).
    """
    if pyrvo is None:
        pyrvo, note = load_pyrvo()
        if pyrvo is None:
            raise OrcaUnavailableError(note)
    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    limit_s = scenario.time_limit_s if time_limit_s is None else time_limit_s
    models = [get_model(r.model) for r in scenario.robots]
    radii = np.array([m.radius_m for m in models])
    top_m_s = np.array([m.max_v_m_s for m in models])
    shapes = _obstacles(scenario)
    starts = np.array([r.start_m for r in scenario.robots], dtype=float)
    watch = _Watch(shapes, starts, scenario_goals(scenario), radii, top_m_s)
    polygons = _polygons(shapes)
    sim = _simulator(pyrvo, watch, polygons)
    roadmap = build_roadmap(polygons, shapes, watch.goals, radii)
    outcome = "timeout"
    t_s = 0.0
    max_steps = math.ceil(limit_s / DT_S - 1e-9)
    for step in range(max_steps + 1):
        t_s = step * DT_S
        pos = np.array([sim.get_agent_position(i).to_tuple() for i in range(len(radii))])
        watch.see(pos, t_s, scenario.goal_tolerance_m)
        if watch.reached.all():
            outcome = "reached"
            break
        if step == max_steps:
            break
        for i, (vx, vy) in enumerate(_preferred(roadmap, watch, rng)):
            sim.set_agent_pref_velocity(i, [float(vx), float(vy)])
        sim.do_step()
    return {
        "scenario": scenario.name,
        "navigator": "orca",
        "seed": seed,
        "outcome": outcome,
        "all_reached": bool(watch.reached.all()),
        "collisions": watch.rr_events + watch.ro_events,
        "contacts": {"robot_robot": watch.rr_events, "robot_obstacle": watch.ro_events},
        "max_overlap_m": {
            "robot_robot": round(watch.overlap_rr, 5),
            "robot_obstacle": round(watch.overlap_ro, 5),
        },
        "roadmap": {
            "nodes": {str(r): v for r, v in roadmap.nodes.items()},
            "waypoint_steps": watch.waypoint_steps,
        },
        "duration_s": round(t_s, 3),
        "wall_s": round(time.perf_counter() - wall0, 3),
        "robots": watch.robots(scenario),
    }


def _finite(value: float) -> float | None:
    return round(float(value), 4) if math.isfinite(value) else None
