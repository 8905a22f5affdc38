"""``fleet bench nav``: navigation success of the fleet's controllers against ORCA, on the same
seeded random scenarios.

Scenarios come from :func:`fleet.bench.nav_scenarios.nav_layout` (3-10 robots of both models,
boxes, circles, walls with one gap, U pockets, some robots starting inside a pocket that opens
away from their goal; solvable by construction; see that module's docstring); scenario k of seed
S depends on (S, k) only. ``--noise`` sets the world's noise: ``mild`` (the scenario's own small
draws: sonar, white odometry noise) or ``realistic`` (the simulator's
:data:`~fleet.schemas.config.REALISTIC_NOISE`: systematic odometry errors per robot, wheel
scales, wheelbase, a P3-AT's rotation slip; docs/odometry.md); ``--goal-tolerance-m`` replaces
the scenarios' 0.1 m tolerance. Each scenario is run by every selected controller:

- ``full`` and ``paper``: :func:`fleet.runner.inproc.run_inproc` with that navigator (the whole
  pipeline, or the bare Fig. 5 fuzzy controller), world noise seeded with k;
- with ``--localization RATE_HZ,STD_M,LATENCY_MS``, also ``full+loc`` (``paper+loc``): the same
  navigator fed the pose each robot's :class:`~fleet.control.localization.PoseFuser` makes of
  its odometry and the fixes of ``fleet sim --localization RATE_HZ,STD_M,LATENCY_MS``'s bridge
  (:mod:`fleet.sim_robot.localization`: the true pose, noise STD_M on x and y and sqrt(2) STD_M /
  0.3 m rad on the heading, each LATENCY_MS late), what an agent with ``[localization]``
  publishes; the fixes' noise is seeded apart from the world's;
- ``orca``: :func:`fleet.bench.orca_peer.run_orca`, the idealised peer (RVO2 holonomic discs with
  perfect state and obstacle map, preferred velocity from a global roadmap as in RVO2's Roadmap
  example; needs pyrvo, else it is reported as unavailable).

The table ends with one line saying what each controller shown is (``CONTROLLER_NOTES``).

Definitions, per run: *success* = every robot reached its goal and there was no contact of any
kind; *deadlock* = the time limit passed without every robot reached and without any contact (robots
waiting on each other or dithering; runs are not cut short: an early stop after 40 s without
progress turned 15 of 27 such runs of ``full``, which reach later, into deadlocks);
*contact rate* = fraction of runs with at least one contact, robot-robot and robot-obstacle
separately; *reach rate* = reached robots / robots, over all runs; *time ratio* = a reached
robot's time to goal / its straight-line lower bound (:func:`straight_line_time_s`: the
straight line from its start to its goal's tolerance circle driven from rest to rest at its
model's top speed within its acceleration and deceleration limits, a trapezoid or triangle
speed profile), pooled over robots and runs; *time / ORCA's* = the same robot's time to goal
over ORCA's in the same scenario, over the robots both reached; *min separation* = a run's smallest
footprint-to-footprint gap between robots (ORCA: disc to disc), summarised by its minimum and
median over runs; *true final error* = a reached robot's distance from its true final
position to its goal, *believed final error* = the same from the pose its controller believed
(odometry, or the fused pose; ORCA's state is the truth), both median and p90 over the reached
robots of all runs.

Targets, for ``full`` (or the first fleet navigator selected): success >= 98%, no robot-robot
contact in any run, success above ORCA's, median time ratio <= 2; for its ``+loc`` column, no
contact of any kind and a true final error p90 <= 0.03 m. The goal tolerance bounds the
believed error, so that p90 needs a tolerance below 0.03 m (``--goal-tolerance-m 0.02``).

Runs are spread over ``--jobs`` processes (``ProcessPoolExecutor``; one job runs in this
process). Outputs in ``--out`` (default ``runs/bench-nav-<timestamp>``): ``results.json`` (the
arguments, machine, generator statistics, what each controller is, summary, targets and every
run's row) and ``success_by_robots.png`` (success rate against robot count, one line per
controller).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.argtypes import SEED, comma_list, integer, number, one_of
from fleet.bench import orca_peer
from fleet.bench.args import add_output_options, bench_parser
from fleet.bench.nav_scenarios import (
    GOAL_TOLERANCE_M,
    MAX_ROBOTS,
    MIN_ROBOTS,
    NOISE_LEVELS,
    NavLayout,
    nav_layout,
    scenario_rng,
)
from fleet.bench.table import Column, Table
from fleet.control.models import RobotModel, get_model
from fleet.runner.inproc import MAX_FIX_RATE_HZ, InprocOptions, run_inproc
from fleet.sim_robot.cli import localization_spec
from fleet.sim_robot.localization import LocalizationSpec

__all__ = [
    "COLUMNS",
    "CONTROLLERS",
    "CONTROLLER_NOTES",
    "Task",
    "build_parser",
    "evaluate_targets",
    "format_table",
    "main",
    "plot_success_by_robots",
    "run_all",
    "run_task",
    "straight_line_time_s",
    "summarize",
]

CONTROLLERS = ("full", "paper", "orca")
FLEET_NAVIGATORS = ("full", "paper")
LOC_SUFFIX = "+loc"
# The table's columns in their order: a fleet navigator, then the same fed the fused pose.
COLUMNS = ("full", "full" + LOC_SUFFIX, "paper", "paper" + LOC_SUFFIX, "orca")
# What each column is, one line under the table (and in results.json).
CONTROLLER_NOTES = {
    "full": "our whole pipeline",
    "full" + LOC_SUFFIX: "the same, fed the pose fused from odometry and --localization",
    "paper": "the bare Fig. 5 controller",
    "paper" + LOC_SUFFIX: "the same, fed the pose fused from odometry and --localization",
    "orca": "RVO2 holonomic discs, perfect state and obstacle map, roadmap preferred velocity",
}
# Under the table: what the time ratios are against.
BOUND_NOTE = (
    "lower bound: each robot's straight line to its goal's tolerance circle, from rest to rest "
    "at its model's top speed within its acceleration and deceleration limits (ORCA has none); "
    "time / ORCA's: per robot, over the robots both reached"
)
DEFAULT_SCENARIOS = 200
TARGET_SUCCESS = 0.98
TARGET_TIME_RATIO = 2.0
TARGET_LOC_TRUE_ERROR_P90_M = 0.03
_PROGRESS_STEP = 0.05


@dataclass(frozen=True)
class Task:
    """One run: scenario ``index`` of ``seed``, ``controller``, limit x ``time_limit_scale``,
    the ``noise`` level, a goal tolerance (None: the scenarios' 0.1 m) and, for a fleet
    navigator, the localization stream its robots fuse (None: odometry alone)."""

    seed: int
    index: int
    controller: str
    time_limit_scale: float = 1.0
    noise: str = "mild"
    goal_tolerance_m: float | None = None
    localization: LocalizationSpec | None = None

    @property
    def column(self) -> str:
        """The table column of the run: the controller, ``+loc`` with localization."""
        return self.controller + (LOC_SUFFIX if self.localization is not None else "")


def straight_line_time_s(distance_m: float, model: RobotModel) -> float:
    """The least time (s) ``model`` needs to drive ``distance_m`` (m) in a straight line from
    rest to rest: accelerate at its acceleration limit a to its top speed v, cruise, brake at
    its deceleration limit b (a trapezoid); on a line too short to reach v, the triangle that
    peaks at sqrt(2 d a b / (a + b))."""
    d = max(0.0, distance_m)
    v, a, b = model.max_v_m_s, model.max_accel_m_s2, model.max_decel_m_s2
    ramps_m = v * v / (2.0 * a) + v * v / (2.0 * b)
    if d >= ramps_m:
        return (d - ramps_m) / v + v / a + v / b
    peak = math.sqrt(2.0 * d * a * b / (a + b))
    return peak / a + peak / b


def lower_bounds_s(layout: NavLayout, goal_tolerance_m: float) -> list[float]:
    """Each robot's lower bound on its time to goal (s): :func:`straight_line_time_s` of the
    line from its start to its goal's tolerance circle (it has reached once within it)."""
    distances = np.linalg.norm(layout.goals_m - layout.starts_m, axis=1) - goal_tolerance_m
    return [
        straight_line_time_s(float(d), get_model(name))
        for d, name in zip(distances, layout.models, strict=True)
    ]


def run_task(task: Task) -> dict[str, Any]:
    """Run ``task`` and return its row (plain JSON types); a run that raises gives a failed row
    with the error, so that one broken run does not lose the sweep."""
    layout = nav_layout(scenario_rng(task.seed, task.index))
    scenario = layout.scenario(
        f"nav-s{task.seed}-{task.index}",
        noise=task.noise,
        goal_tolerance_m=task.goal_tolerance_m or GOAL_TOLERANCE_M,
    )
    limit_s = layout.time_limit_s * task.time_limit_scale
    believed = None
    try:
        if task.controller == "orca":
            report = orca_peer.run_orca(scenario, seed=task.index, time_limit_s=limit_s)
        else:
            res = run_inproc(
                scenario,
                InprocOptions(
                    seed=task.index,
                    time_limit_s=limit_s,
                    navigator=task.controller,
                    localization=task.localization,
                ),
            )
            report, believed = res.report, res.believed
    # Any failure of one run (the navigator is under development) is recorded in its row and
    # counted as a failed run rather than ending the whole sweep.
    except Exception as exc:  # noqa: BLE001
        return _row(task, layout, limit_s, None, f"{type(exc).__name__}: {exc}")
    return _row(task, layout, limit_s, report, None, believed)


def _row(
    task: Task,
    layout: NavLayout,
    limit_s: float,
    report: dict[str, Any] | None,
    error: str | None,
    believed: dict[int, tuple[float, float, float]] | None = None,
) -> dict[str, Any]:
    """The compact row of one run (times in s, distances in m). ``believed``: each robot's
    final believed pose (None: the controller's state is the truth, as ORCA's)."""
    bound_s = lower_bounds_s(layout, task.goal_tolerance_m or GOAL_TOLERANCE_M)
    row: dict[str, Any] = {
        "scenario": task.index,
        "controller": task.column,
        "robots": layout.n_robots,
        "p3at": layout.n_p3at,
        "trapped": len(layout.trapped_ids),
        "pockets": len(layout.pocket_traps),
        "gap_walls": len(layout.gap_widths_m),
        "boxes": len(layout.boxes),
        "circles": len(layout.circles),
        "generator_attempts": layout.attempts,
        "time_limit_s": round(limit_s, 1),
        "lower_bound_s": [round(v, 3) for v in bound_s],
        "error": error,
    }
    row.update(
        _failed_figures(layout.n_robots) if report is None else _figures(report, bound_s, believed)
    )
    return row


def _failed_figures(n_robots: int) -> dict[str, Any]:
    """The figures of a run that raised: no success, nothing measured."""
    return {
        "outcome": "error",
        "success": False,
        "contacts_rr": 0,
        "contacts_ro": 0,
        "reached": 0,
        "deadlock": False,
        "time_to_goal_s": [None] * n_robots,
        "time_ratio": [None] * n_robots,
        "true_final_error_m": [None] * n_robots,
        "believed_final_error_m": [None] * n_robots,
        "min_separation_m": None,
        "min_obstacle_clearance_m": None,
        "wall_s": None,
    }


def _figures(
    report: dict[str, Any],
    bound_s: list[float],
    believed: dict[int, tuple[float, float, float]] | None,
) -> dict[str, Any]:
    """A run's figures from its report; ``bound_s``: each robot's lower bound on its time."""
    robots = report["robots"]
    rr = int(report["contacts"]["robot_robot"])
    ro = int(report["contacts"]["robot_obstacle"])
    times = [r["time_to_goal_s"] if r["reached"] else None for r in robots]
    seps = [r["min_robot_separation_m"] for r in robots if r["min_robot_separation_m"] is not None]
    clears = [
        r["min_obstacle_clearance_m"] for r in robots if r["min_obstacle_clearance_m"] is not None
    ]
    all_reached = bool(report["all_reached"])
    # The report's final pose is the truth's (the world's, or ORCA's own state).
    true_err = [r["final_error_m"] if r["reached"] else None for r in robots]
    believed_err = (
        true_err
        if believed is None
        else [
            round(math.dist(believed[r["id"]][:2], r["goal"]), 4) if r["reached"] else None
            for r in robots
        ]
    )
    figures = {
        "outcome": report["outcome"],
        "success": all_reached and rr + ro == 0,
        "contacts_rr": rr,
        "contacts_ro": ro,
        "reached": sum(1 for r in robots if r["reached"]),
        "deadlock": not all_reached and rr + ro == 0,
        "time_to_goal_s": times,
        "time_ratio": [
            None if t is None or b <= 0.0 else round(t / b, 4)
            for t, b in zip(times, bound_s, strict=True)
        ],
        "true_final_error_m": true_err,
        "believed_final_error_m": believed_err,
        "min_separation_m": min(seps) if seps else None,
        "min_obstacle_clearance_m": min(clears) if clears else None,
        "duration_s": report["duration_s"],
        "wall_s": report["wall_s"],
    }
    if "max_overlap_m" in report:
        figures["max_overlap_m"] = report["max_overlap_m"]
    return figures


def _rate(flags: Sequence[bool]) -> float | None:
    return round(sum(flags) / len(flags), 4) if flags else None


def summarize(rows: Sequence[dict[str, Any]], controllers: Sequence[str]) -> dict[str, Any]:
    """Per controller: the figures of the module docstring, by robot count and by feature."""
    out: dict[str, Any] = {}
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        if not mine:
            continue
        ratios = [v for r in mine for v in r["time_ratio"] if v is not None]
        # Rows of results written before the error columns have none.
        true_err = [v for r in mine for v in r.get("true_final_error_m", ()) if v is not None]
        believed = [v for r in mine for v in r.get("believed_final_error_m", ()) if v is not None]
        seps = [r["min_separation_m"] for r in mine if r["min_separation_m"] is not None]
        deadlocks = sum(r["deadlock"] for r in mine)
        by_n = {
            n: _rate([r["success"] for r in mine if r["robots"] == n])
            for n in range(MIN_ROBOTS, MAX_ROBOTS + 1)
        }
        out[c] = {
            "available": True,
            "runs": len(mine),
            "errors": sum(r["error"] is not None for r in mine),
            "success_rate": _rate([r["success"] for r in mine]),
            "contact_rate_robot_robot": _rate([r["contacts_rr"] > 0 for r in mine]),
            "contact_rate_robot_obstacle": _rate([r["contacts_ro"] > 0 for r in mine]),
            "contacts_robot_robot": sum(r["contacts_rr"] for r in mine),
            "contacts_robot_obstacle": sum(r["contacts_ro"] for r in mine),
            "reach_rate": round(
                sum(r["reached"] for r in mine) / sum(r["robots"] for r in mine), 4
            ),
            "deadlocks": deadlocks,
            "deadlock_rate": round(deadlocks / len(mine), 4),
            "time_ratio_median": round(float(np.median(ratios)), 3) if ratios else None,
            "time_ratio_p90": round(float(np.percentile(ratios, 90)), 3) if ratios else None,
            **_versus_orca(mine, rows),
            "true_final_error_median_m": _quantile(true_err, 50),
            "true_final_error_p90_m": _quantile(true_err, 90),
            "believed_final_error_median_m": _quantile(believed, 50),
            "believed_final_error_p90_m": _quantile(believed, 90),
            "min_separation_min_m": round(min(seps), 4) if seps else None,
            "min_separation_median_m": round(float(np.median(seps)), 4) if seps else None,
            "wall_s_total": round(sum(r["wall_s"] or 0.0 for r in mine), 1),
            "success_by_robots": {str(n): v for n, v in by_n.items() if v is not None},
            "runs_by_robots": {
                str(n): sum(r["robots"] == n for r in mine)
                for n in range(MIN_ROBOTS, MAX_ROBOTS + 1)
            },
            "success_trapped_start": _rate([r["success"] for r in mine if r["trapped"]]),
            "success_gap_wall": _rate([r["success"] for r in mine if r["gap_walls"]]),
            "success_no_pocket_no_wall": _rate(
                [r["success"] for r in mine if not r["pockets"] and not r["gap_walls"]]
            ),
        }
    return out


def _versus_orca(mine: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median and p90 of each robot's time to goal over ORCA's in the same scenario, over the
    robots both reached (None without ORCA rows, and for ORCA itself)."""
    orca = {r["scenario"]: r["time_to_goal_s"] for r in rows if r["controller"] == "orca"}
    if not orca:
        return {"time_vs_orca_median": None, "time_vs_orca_p90": None}
    pairs = [
        t / o
        for r in mine
        if r["controller"] != "orca" and r["scenario"] in orca
        for t, o in zip(r["time_to_goal_s"], orca[r["scenario"]], strict=True)
        if t is not None and o is not None and o > 0.0
    ]
    return {
        "time_vs_orca_median": round(float(np.median(pairs)), 3) if pairs else None,
        "time_vs_orca_p90": round(float(np.percentile(pairs, 90)), 3) if pairs else None,
    }


def _quantile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile of ``values`` (m) to 0.1 mm; None if empty."""
    return round(float(np.percentile(values, q)), 4) if values else None


def _subject(summary: dict[str, Any]) -> str | None:
    """The controller the targets are about: ``full``, else the first fleet navigator run."""
    return next((c for c in FLEET_NAVIGATORS if c in summary), None)


def evaluate_targets(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The bench's targets for :func:`_subject`, and with its ``+loc`` column those of
    localization: name, value, met (None: cannot be decided)."""
    c = _subject(summary)
    if c is None:
        return []
    return _navigation_targets(c, summary) + _localization_targets(c + LOC_SUFFIX, summary)


def _localization_targets(c: str, summary: dict[str, Any]) -> list[dict[str, Any]]:
    """With localization: no contact of any kind, and reached robots truly near their goals."""
    s = summary.get(c)
    if s is None:
        return []
    contacts = s["contacts_robot_robot"] + s["contacts_robot_obstacle"]
    p90 = s["true_final_error_p90_m"]
    return [
        {
            "target": f"{c}: 0 contacts",
            "value": contacts,
            "shown": str(contacts),
            "met": contacts == 0,
        },
        {
            "target": f"{c}: true final error p90 <= {TARGET_LOC_TRUE_ERROR_P90_M:g} m",
            "value": p90,
            "shown": _num(p90, ".3f"),
            "met": None if p90 is None else p90 <= TARGET_LOC_TRUE_ERROR_P90_M,
        },
    ]


def _navigation_targets(c: str, summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Success, no robot-robot contact, above ORCA, time ratio: for column ``c``."""
    s = summary[c]
    orca = summary.get("orca", {}).get("success_rate")
    ratio = s["time_ratio_median"]
    vs_orca = "n/a" if orca is None else f"{_pct(s['success_rate'])} vs {_pct(orca)}"
    return [
        {
            "target": f"{c}: success >= {TARGET_SUCCESS:.0%}",
            "value": s["success_rate"],
            "shown": _pct(s["success_rate"]),
            "met": s["success_rate"] >= TARGET_SUCCESS,
        },
        {
            "target": f"{c}: 0 robot-robot contacts",
            "value": s["contacts_robot_robot"],
            "shown": str(s["contacts_robot_robot"]),
            "met": s["contacts_robot_robot"] == 0,
        },
        {
            "target": f"{c}: success above ORCA's",
            "value": s["success_rate"],
            "orca": orca,
            "shown": vs_orca,
            "met": None if orca is None else s["success_rate"] > orca,
        },
        {
            "target": f"{c}: median time ratio <= {TARGET_TIME_RATIO:g}",
            "value": ratio,
            "shown": _num(ratio, ".2f"),
            "met": None if ratio is None else ratio <= TARGET_TIME_RATIO,
        },
    ]


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100.0 * v:.1f}%"


def _num(v: float | None, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


# The lines of the table: label, and the cell of a controller from its summary.
_FIGURES: tuple[tuple[str, Callable[[dict[str, Any]], str]], ...] = (
    ("success", lambda s: _pct(s["success_rate"])),
    ("contact rate robot-robot", lambda s: _pct(s["contact_rate_robot_robot"])),
    ("contact rate robot-obstacle", lambda s: _pct(s["contact_rate_robot_obstacle"])),
    ("robots reached", lambda s: _pct(s["reach_rate"])),
    ("deadlocks", lambda s: f"{s['deadlocks']} ({_pct(s['deadlock_rate'])})"),
    ("time / lower bound, median", lambda s: _num(s["time_ratio_median"], ".2f")),
    ("time / lower bound, p90", lambda s: _num(s["time_ratio_p90"], ".2f")),
    ("time / ORCA's, median", lambda s: _num(s.get("time_vs_orca_median"), ".2f")),
    ("time / ORCA's, p90", lambda s: _num(s.get("time_vs_orca_p90"), ".2f")),
    ("true final error m, median", lambda s: _num(s.get("true_final_error_median_m"), ".3f")),
    ("true final error m, p90", lambda s: _num(s.get("true_final_error_p90_m"), ".3f")),
    (
        "believed final error m, median",
        lambda s: _num(s.get("believed_final_error_median_m"), ".3f"),
    ),
    ("min separation m, min", lambda s: _num(s["min_separation_min_m"], ".3f")),
    ("min separation m, median", lambda s: _num(s["min_separation_median_m"], ".3f")),
    ("success, trapped start", lambda s: _pct(s["success_trapped_start"])),
    ("success, gap wall", lambda s: _pct(s["success_gap_wall"])),
    ("success, no pocket nor wall", lambda s: _pct(s["success_no_pocket_no_wall"])),
    ("runs (errors)", lambda s: f"{s['runs']} ({s['errors']})"),
    ("wall time s, total", lambda s: f"{s['wall_s_total']:.1f}"),
)


def format_table(
    summary: dict[str, Any], controllers: Sequence[str], targets: Sequence[dict[str, Any]]
) -> str:
    """Controllers side by side, one figure per line, then the targets line."""
    table = Table([Column("", 34, "<"), *(Column(c, 12, before="") for c in controllers)])
    summaries = [summary.get(c, {}) for c in controllers]
    lines = [
        table.text(
            [label, *(fmt(s) if s.get("available") else "n/a" for s in summaries)]
            for label, fmt in _FIGURES
        )
    ]
    lines.append("; ".join(f"{c}: {CONTROLLER_NOTES[c]}" for c in controllers))
    lines.append(BOUND_NOTE)
    for c in controllers:
        s = summary.get(c, {})
        if not s.get("available", True):
            lines.append(f"{c}: {s.get('note', 'unavailable')}")
    subjects = list(dict.fromkeys(t["target"].split(": ", 1)[0] for t in targets))
    for subject in subjects:
        parts = [
            f"{t['target'].split(': ', 1)[1]}: "
            f"{ {True: 'met', False: 'MISSED', None: 'n/a'}[t['met']] } ({t['shown']})"
            for t in targets
            if t["target"].startswith(subject + ": ")
        ]
        lines.append(f"targets ({subject}): " + "; ".join(parts))
    return "\n".join(lines)


def plot_success_by_robots(summary: dict[str, Any], controllers: Sequence[str], path: Path) -> Path:
    """Success rate (%) against robot count, one line per controller (headless, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for c in controllers:
        s = summary.get(c, {})
        if not s.get("available"):
            continue
        pts = sorted((int(n), v) for n, v in s["success_by_robots"].items())
        if pts:
            ax.plot([p[0] for p in pts], [100.0 * p[1] for p in pts], "o-", label=c)
    ax.set_xticks(range(MIN_ROBOTS, MAX_ROBOTS + 1))
    ax.set_ylim(-3, 103)
    ax.set_xlabel("robots")
    ax.set_ylabel("success (%): all reached, no contact")
    ax.set_title("fleet bench nav: success vs robot count")
    ax.grid(True, alpha=0.3)
    if ax.get_lines():
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_all(
    tasks: Sequence[Task], jobs: int, progress: bool = True
) -> tuple[list[dict[str, Any]], float]:
    """Every task's row (sorted by scenario, then controller order) and the elapsed wall s."""
    t0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    step = max(1, math.ceil(_PROGRESS_STEP * len(tasks)))

    def done(row: dict[str, Any]) -> None:
        rows.append(row)
        if progress and (len(rows) % step == 0 or len(rows) == len(tasks)):
            ok = sum(r["success"] for r in rows)
            print(
                f"fleet bench nav: {len(rows)}/{len(tasks)} runs ({len(rows) / len(tasks):.0%}), "
                f"{ok} successful, {time.monotonic() - t0:.0f} s",
                file=sys.stderr,
                flush=True,
            )

    if jobs == 1:
        for task in tasks:
            done(run_task(task))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures: list[Future] = [pool.submit(run_task, t) for t in tasks]
            for fut in as_completed(futures):
                done(fut.result())
    order = {c: i for i, c in enumerate(COLUMNS)}
    rows.sort(key=lambda r: (r["scenario"], order[r["controller"]]))
    return rows, time.monotonic() - t0


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``fleet bench nav``."""
    p = bench_parser("nav", __doc__)
    p.add_argument(
        "--scenarios",
        type=integer(ge=1, le=100_000),
        default=DEFAULT_SCENARIOS,
        metavar="N",
        help=f"random scenarios (default {DEFAULT_SCENARIOS})",
    )
    p.add_argument(
        "--seed",
        type=SEED,
        default=0,
        metavar="S",
        help="scenario seed; scenario k depends on (S, k) only (default 0)",
    )
    p.add_argument(
        "--jobs",
        type=integer(ge=1, le=256),
        default=os.cpu_count() or 1,
        metavar="J",
        help="worker processes (default: the CPU count)",
    )
    p.add_argument(
        "--navigator",
        type=comma_list(one_of(CONTROLLERS)),
        default=list(CONTROLLERS),
        metavar="C,C",
        help="controllers among full,paper,orca (default all three)",
    )
    p.add_argument(
        "--noise",
        choices=NOISE_LEVELS,
        default="mild",
        help="world noise: mild (each scenario's own small draws, white odometry noise) or "
        "realistic (the simulator's realistic preset: systematic odometry errors per robot) "
        "(default mild)",
    )
    p.add_argument(
        "--goal-tolerance-m",
        type=number(gt=0.0, le=1.0),
        default=None,
        metavar="M",
        help=f"goal tolerance of every scenario (default {GOAL_TOLERANCE_M:g} m)",
    )
    p.add_argument(
        "--localization",
        type=_localization,
        default=None,
        metavar="RATE_HZ,STD_M,LATENCY_MS",
        help="also run each fleet navigator (a '+loc' column) with every robot fusing the "
        "fixes of fleet sim --localization's bridge: fixes a second (<= 50 in process), "
        "noise std on x and y (m), latency (ms)",
    )
    p.add_argument(
        "--time-limit-scale",
        type=number(gt=0.0, le=100.0),
        default=1.0,
        metavar="F",
        help="multiply every scenario's time limit by F (default 1)",
    )
    add_output_options(
        p, out_default=None, out_help="results folder (default runs/bench-nav-<timestamp>)"
    )
    p.add_argument(
        "--merge",
        type=comma_list(Path),
        default=None,
        metavar="RESULTS.json,...",
        help="run nothing: summarise the rows of earlier runs together (runs are "
        "deterministic per scenario, so rows of separate runs of the same "
        "scenarios are the rows one run would give)",
    )
    return p


def _localization(text: str) -> LocalizationSpec:
    """``RATE_HZ,STD_M,LATENCY_MS`` as ``fleet sim --localization`` takes it, at most one fix
    per world step (argparse type)."""
    spec = localization_spec(text)
    if spec.rate_hz > MAX_FIX_RATE_HZ:
        raise argparse.ArgumentTypeError(
            f"{text!r}: RATE_HZ must be <= {MAX_FIX_RATE_HZ:g} in process (one fix per world step)"
        )
    return spec


def merge(paths: Sequence[Path], out_dir: Path, as_json: bool) -> int:
    """``--merge``: one table, results.json and figure from earlier results files.

    A row is kept once per (seed, scenario, controller); 2 if a file cannot be read.
    """
    rows: dict[tuple[object, ...], dict[str, Any]] = {}
    for path in paths:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            print(f"fleet bench nav: {path}: cannot read results: {exc}", file=sys.stderr)
            return 2
        seed = data.get("arguments", {}).get("seed")
        for r in data.get("rows", []):
            rows[(seed, r["scenario"], r["controller"])] = r
    merged = list(rows.values())
    controllers = [c for c in COLUMNS if any(r["controller"] == c for r in merged)]
    summary = summarize(merged, controllers)
    targets = evaluate_targets(summary)
    result = {
        "merged_from": [str(p) for p in paths],
        "controllers": {c: CONTROLLER_NOTES[c] for c in controllers},
        "summary": summary,
        "targets": targets,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(
        json.dumps({**result, "rows": merged}, indent=2) + "\n", encoding="utf-8"
    )
    figure = plot_success_by_robots(summary, controllers, out_dir / "success_by_robots.png")
    if as_json:
        print(json.dumps(result, indent=2))
    else:
        print(f"fleet bench nav: merged {len(merged)} runs from {len(paths)} files\n")
        print(format_table(summary, controllers, targets))
        print(f"results: {out_dir / 'results.json'}  {figure}")
    return 0


def _tasks(args: argparse.Namespace, runnable: Sequence[str]) -> list[Task]:
    """Every scenario x runnable controller x pose stream (odometry alone, and the fused pose
    for a fleet navigator with ``--localization``)."""
    streams: dict[str, tuple[LocalizationSpec | None, ...]] = {
        c: (None, args.localization) if args.localization and c in FLEET_NAVIGATORS else (None,)
        for c in runnable
    }
    return [
        Task(args.seed, k, c, args.time_limit_scale, args.noise, args.goal_tolerance_m, stream)
        for k in range(args.scenarios)
        for c in runnable
        for stream in streams[c]
    ]


def _arguments(args: argparse.Namespace, jobs: int, out_dir: Path) -> dict[str, Any]:
    """The run's arguments as results.json keeps them."""
    loc = args.localization
    return {
        "scenarios": args.scenarios,
        "seed": args.seed,
        "jobs": jobs,
        "navigator": list(dict.fromkeys(args.navigator)),
        "time_limit_scale": args.time_limit_scale,
        "noise": args.noise,
        "goal_tolerance_m": args.goal_tolerance_m or GOAL_TOLERANCE_M,
        "localization": None
        if loc is None
        else {
            "rate_hz": loc.rate_hz,
            "std_m": loc.std_m,
            "latency_ms": loc.latency_ms,
            "theta_std_rad": loc.theta_std_rad,
        },
        "out": str(out_dir),
    }


def _meta(orca_note: str | None, elapsed_s: float) -> dict[str, Any]:
    """The machine and the run's wall time."""
    return {
        "bench": "nav",
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_at_end": [round(v, 2) for v in os.getloadavg()],
        "orca": orca_note,
        "elapsed_wall_s": round(elapsed_s, 1),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _generator(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> dict[str, Any]:
    """How many draws the scenario generator needed (one column's rows: one per scenario)."""
    attempts = (
        [r["generator_attempts"] for r in rows if r["controller"] == columns[0]] if columns else []
    )
    return {
        "module": "fleet.bench.nav_scenarios",
        "attempts_mean": round(float(np.mean(attempts)), 3) if attempts else None,
        "attempts_max": max(attempts) if attempts else None,
        "first_draw_share": _rate([a == 1 for a in attempts]),
    }


def main(argv: list[str] | None = None) -> int:
    """``fleet bench nav``; returns 0, or 1 when a run raised an error."""
    args = build_parser().parse_args(argv)
    controllers = list(dict.fromkeys(args.navigator))  # a name given twice runs once
    out_dir: Path = args.out or Path("runs") / f"bench-nav-{time.strftime('%Y%m%d-%H%M%S')}"
    if args.merge:
        return merge(args.merge, out_dir, args.json)
    summary: dict[str, Any] = {}
    orca_note = None
    if "orca" in controllers:
        pyrvo, orca_note = orca_peer.load_pyrvo()
        if pyrvo is None:
            print(f"fleet bench nav: {orca_note}", file=sys.stderr)
            summary["orca"] = {"available": False, "note": orca_note}
    tasks = _tasks(args, [c for c in controllers if summary.get(c, {}).get("available", True)])
    columns = list(dict.fromkeys(t.column for t in tasks))
    controllers = [c for c in COLUMNS if c in columns or c in summary]
    jobs = min(args.jobs, max(1, len(tasks)))
    print(
        f"fleet bench nav: {args.scenarios} scenarios (seed {args.seed}, {args.noise} noise) x "
        f"{','.join(columns) or 'nothing'}, {jobs} jobs",
        file=sys.stderr,
        flush=True,
    )
    rows, elapsed_s = run_all(tasks, jobs)
    summary = {**summarize(rows, columns), **summary}
    targets = evaluate_targets(summary)
    meta, generator = _meta(orca_note, elapsed_s), _generator(rows, columns)
    arguments = _arguments(args, jobs, out_dir)
    result = {
        "arguments": arguments,
        "meta": meta,
        "generator": generator,
        "controllers": {c: CONTROLLER_NOTES[c] for c in controllers},
        "summary": summary,
        "targets": targets,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "results.json").write_text(
        json.dumps({**result, "rows": rows}, indent=2) + "\n", encoding="utf-8"
    )
    figure = plot_success_by_robots(summary, controllers, out_dir / "success_by_robots.png")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"fleet bench nav: {args.scenarios} scenarios (seed {args.seed}), {args.noise} "
            f"noise, goal tolerance {arguments['goal_tolerance_m']:g} m, {jobs} jobs; "
            f"Python {meta['python']} {meta['machine']}\n"
        )
        print(format_table(summary, controllers, targets))
        print(
            f"\nelapsed {elapsed_s:.1f} s; generator: {generator['attempts_mean']} draws per "
            f"scenario on average (max {generator['attempts_max']})"
        )
        print(f"results: {out_dir / 'results.json'}  {figure}")
    return 1 if any(r["error"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
