"""The idealised ORCA peer of ``fleet bench nav``: RVO2 (pyrvo bindings) on the same scenarios.

Each robot is a holonomic disc of its model's enclosing radius
(:attr:`~fleet.control.models.RobotModel.radius_m`: p3dx 0.33 m, p3at 0.40 m) with perfect
knowledge of every position and velocity, no sensing, no acceleration limit and no heading. It
shares with the fleet's runs the starts, the goals (the closed form of eq. 2,
:func:`fleet.control.consensus.scenario_goals`), the goal tolerance, the time limit and the speed
limit, the fleet's cruise speed ``PGains().cruise_m_s`` (0.4 m/s).

- RVO2 steps 0.1 s; agents consider neighbours within 5 m (the sonar range), at most 10 of them,
  with time horizons of 3 s for agents and 1.5 s for obstacles.
- Static obstacles are RVO2 polygons in counter-clockwise order (``process_obstacles`` builds
  the obstacle tree): boxes as their rectangles, walls as rectangles of their thickness around
  the segment extended by half the thickness at each end (as the simulated world builds them),
  circles as 16-gons circumscribing the circle.
- Preferred velocity: towards the goal at the cruise speed, scaled by distance / 0.5 m inside
  the last 0.5 m, 0 once the goal is reached; plus a random perturbation below 1 mm/s (seeded),
  as RVO2's own examples add, so that perfectly symmetric encounters (a head-on swap) do not
  stall.
- A robot has reached its goal within the goal tolerance and keeps it while within twice the
  tolerance (the fleet navigator's hysteresis); the run ends when every robot holds its goal,
  or at the time limit.
- Contacts are events with the simulated world's hysteresis: a robot pair opens a contact when
  the discs overlap, a robot and an obstacle when the disc overlaps the obstacle's true shape
  (rectangle or circle), and the contact closes once the gap exceeds
  :data:`fleet.sim_robot.world.CONTACT_RELEASE_M` (3 cm). ORCA drives agents to exactly
  touching and RVO2 computes in float32, so overlaps up to 1 mm (``GRAZE_M``) are grazes, not
  contacts; the deepest overlap of each kind is reported (``max_overlap_m``). Separations and clearances are
  disc-to-disc and disc-to-shape gaps (0 when overlapping): the disc encloses the footprint, so
  they are conservative against the fleet's footprint-to-footprint figures.
"""

from __future__ import annotations

import importlib.metadata
import math
import time
from types import ModuleType
from typing import Any

import numpy as np

from fleet.control.consensus import scenario_goals
from fleet.control.models import get_model
from fleet.control.position import PGains
from fleet.schemas.config import Scenario
from fleet.sim_robot.geometry import point_rect_distance, rect_vertices, unit
from fleet.sim_robot.world import CONTACT_RELEASE_M

__all__ = ["DT_S", "OrcaUnavailableError", "load_pyrvo", "run_orca"]

DT_S = 0.1
NEIGHBOR_DIST_M = 5.0
MAX_NEIGHBORS = 10
TIME_HORIZON_S = 3.0
TIME_HORIZON_OBST_S = 1.5
SLOW_RADIUS_M = 0.5
CIRCLE_SIDES = 16
PERTURB_M_S = 1e-3
# ORCA keeps agents exactly touching (its LP's boundary) and RVO2 computes in float32, so discs
# graze by a few µm; overlaps up to this depth (m) are not contacts (the deepest is reported).
GRAZE_M = 1e-3


class OrcaUnavailableError(RuntimeError):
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


def _obstacles(
    scenario: Scenario,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Rectangles (centres, half extents, unit x axes; boxes then walls) and circles (centres,
    radii) of ``scenario``, in m, built as the simulated world builds them."""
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
    rect_c = np.array(c, dtype=float).reshape(-1, 2)
    rect_h = np.array(h, dtype=float).reshape(-1, 2)
    rect_u = unit(np.array(yaw, dtype=float)).reshape(-1, 2)
    circ_c = np.array([k.center_m for k in obs.circles], dtype=float).reshape(-1, 2)
    circ_r = np.array([k.radius_m for k in obs.circles], dtype=float)
    return rect_c, rect_h, rect_u, circ_c, circ_r


def _polygons(rect_c, rect_h, rect_u, circ_c, circ_r) -> list[list[tuple[float, float]]]:
    """Every obstacle as a counter-clockwise polygon (circles as circumscribed 16-gons)."""
    polys = [
        [(float(x), float(y)) for x, y in quad] for quad in rect_vertices(rect_c, rect_h, rect_u)
    ]
    angles = math.tau * np.arange(CIRCLE_SIDES) / CIRCLE_SIDES
    for (cx, cy), r in zip(circ_c, circ_r, strict=True):
        # Vertices at r / cos(pi / K) put the polygon's edges on the circle, so it covers it.
        rv = r / math.cos(math.pi / CIRCLE_SIDES)
        polys.append([(float(cx + rv * math.cos(a)), float(cy + rv * math.sin(a))) for a in angles])
    return polys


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
    ``duration_s``, ``wall_s`` and ``robots`` (id, model, start, goal, final, reached,
    time_to_goal_s, path_length_m, min_robot_separation_m, min_obstacle_clearance_m).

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
    tol_m = scenario.goal_tolerance_m
    cruise = PGains().cruise_m_s
    starts = np.array([r.start_m for r in scenario.robots], dtype=float)
    goals = scenario_goals(scenario)
    radii = np.array([get_model(r.model).radius_m for r in scenario.robots])
    n = len(radii)
    rect_c, rect_h, rect_u, circ_c, circ_r = _obstacles(scenario)

    sim = pyrvo.RVOSimulator()
    sim.set_time_step(DT_S)
    for (x, y), r in zip(starts, radii, strict=True):
        sim.add_agent([float(x), float(y)], NEIGHBOR_DIST_M, MAX_NEIGHBORS, TIME_HORIZON_S,
                      TIME_HORIZON_OBST_S, float(r), cruise)  # fmt: skip
    for poly in _polygons(rect_c, rect_h, rect_u, circ_c, circ_r):
        sim.add_obstacle(poly)
    sim.process_obstacles()

    n_obs = rect_c.shape[0] + circ_r.shape[0]
    rr_open = np.zeros((n, n), dtype=bool)
    ro_open = np.zeros((n, n_obs), dtype=bool)
    rr_events = ro_events = 0
    reached = np.zeros(n, dtype=bool)
    reached_at = np.full(n, math.nan)
    path_m = np.zeros(n)
    min_sep = np.full(n, math.inf)
    min_clear = np.full(n, math.inf)
    upper = np.triu(np.ones((n, n), dtype=bool), 1)
    overlap_rr = overlap_ro = 0.0  # deepest overlaps (m), to tell grazes from real contacts
    pos = starts.copy()
    outcome = "timeout"
    t_s = 0.0
    max_steps = math.ceil(limit_s / DT_S - 1e-9)
    for step in range(max_steps + 1):
        t_s = step * DT_S
        last, pos = pos, np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
        path_m += np.linalg.norm(pos - last, axis=1)

        # Gaps (m, negative when overlapping): disc to disc, disc to obstacle shape.
        rr_gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - radii[:, None] - radii[None]
        np.fill_diagonal(rr_gap, math.inf)
        ro_gap = np.concatenate(
            [point_rect_distance(pos[:, None], rect_c[None], rect_h[None], rect_u[None]),
             np.linalg.norm(pos[:, None] - circ_c[None], axis=2) - circ_r[None]], axis=1,
        ) - radii[:, None]  # fmt: skip
        if n > 1:
            min_sep = np.minimum(min_sep, np.maximum(rr_gap.min(axis=1), 0.0))
        if n_obs:
            min_clear = np.minimum(min_clear, np.maximum(ro_gap.min(axis=1), 0.0))
        overlap_rr = max(overlap_rr, -float(rr_gap.min(initial=0.0)))
        overlap_ro = max(overlap_ro, -float(ro_gap.min(initial=0.0)))
        rr_touch = (rr_gap < -GRAZE_M) & upper
        rr_events += int((rr_touch & ~rr_open).sum())
        rr_open = rr_touch | (rr_open & (rr_gap <= CONTACT_RELEASE_M))
        ro_touch = ro_gap < -GRAZE_M
        ro_events += int((ro_touch & ~ro_open).sum())
        ro_open = ro_touch | (ro_open & (ro_gap <= CONTACT_RELEASE_M))

        dist = np.linalg.norm(goals - pos, axis=1)
        now = (reached & (dist <= 2.0 * tol_m)) | (dist <= tol_m)
        reached_at = np.where(now & ~reached, t_s, reached_at)
        reached = now
        if reached.all():
            outcome = "reached"
            break
        if step == max_steps:
            break
        speed = np.where(reached, 0.0, cruise * np.minimum(1.0, dist / SLOW_RADIUS_M))
        pref = (goals - pos) / np.maximum(dist, 1e-9)[:, None] * speed[:, None]
        angle = rng.uniform(0.0, math.tau, n)
        pref += rng.uniform(0.0, PERTURB_M_S, n)[:, None] * np.stack(
            [np.cos(angle), np.sin(angle)], axis=1
        )
        for i in range(n):
            sim.set_agent_pref_velocity(i, [float(pref[i, 0]), float(pref[i, 1])])
        sim.do_step()

    robots = [
        {
            "id": spec.id,
            "model": spec.model,
            "start": [round(float(v), 4) for v in starts[i]],
            "goal": [round(float(v), 4) for v in goals[i]],
            "final": [round(float(v), 4) for v in pos[i]],
            "final_error_m": round(float(np.linalg.norm(goals[i] - pos[i])), 4),
            "reached": bool(reached[i]),
            "time_to_goal_s": round(float(reached_at[i]), 3) if reached[i] else None,
            "path_length_m": round(float(path_m[i]), 4),
            "min_robot_separation_m": _finite(min_sep[i]),
            "min_obstacle_clearance_m": _finite(min_clear[i]),
        }
        for i, spec in enumerate(scenario.robots)
    ]
    return {
        "scenario": scenario.name,
        "navigator": "orca",
        "seed": seed,
        "outcome": outcome,
        "all_reached": bool(reached.all()),
        "collisions": rr_events + ro_events,
        "contacts": {"robot_robot": rr_events, "robot_obstacle": ro_events},
        "max_overlap_m": {
            "robot_robot": round(overlap_rr, 5),
            "robot_obstacle": round(overlap_ro, 5),
        },
        "duration_s": round(t_s, 3),
        "wall_s": round(time.perf_counter() - wall0, 3),
        "robots": robots,
    }


def _finite(value: float) -> float | None:
    return round(float(value), 4) if math.isfinite(value) else None
