"""``fleet bench step``: what one robot-step of a navigator costs, stage by stage.

A robot among N others within sensing range: a platoon of N + 1 robots (P3-DX and P3-AT, on a
1.1 m lattice round the origin, the N + 1 points nearest it, jittered by the seed) drives 30 m
down a walled corridor strewn with pillars, in process (the world steps at 50 Hz, every robot
reads its whole sonar ring and steps its :class:`~fleet.control.driver.RobotDriver` every
100 ms, one shared :class:`~fleet.control.driver.PoseBook`). Every robot-step in which the
robot has exactly N others in range (the pose book's filter: centre to centre within 5 m) is
a sample: each stage's time (the navigator's stage objects wrapped, the Stage protocol: a
stage skipped costs 0), their sum, the pose book's ``sightings`` (0 for a navigator that
reads no other robot, such as ``paper``) and the whole ``RobotDriver.step`` (the robot step:
sightings, sonar gate and the pipeline). Median, p99
and mean in µs per navigator (``full`` and ``paper`` side by side, the same scene and seed).
The per-stage clocks cost ~0.1 µs each; the robot step includes them.

``--profile`` also runs ``full`` at the middle N under cProfile (only the robot steps) and
writes the table of functions by own time, per robot-step, to ``profile_full.txt``.

Outputs in ``--out`` (default ``runs/bench-step-<timestamp>``): ``results.json`` (arguments,
machine, load, every row).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import math
import os
import platform
import pstats
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleet.argtypes import SEED, comma_list, integer
from fleet.bench.args import add_output_options, bench_parser
from fleet.bench.table import GROUP, Column, Table
from fleet.control.driver import PoseBook, RobotDriver
from fleet.control.neighbours import RobotSighting
from fleet.control.spec import fleet_spec
from fleet.control.stages import NavContext, Stage
from fleet.control.values import PoseSample, SonarSample
from fleet.schemas.config import Circle, NoiseConfig, Obstacles, RobotSpec, Scenario, Wall
from fleet.sim_robot.world import World

__all__ = ["NAVIGATORS", "StepRun", "build_parser", "format_tables", "main", "run_step", "scene"]

NAVIGATORS = ("full", "paper")
DEFAULT_ROBOTS = (3, 12, 48)
DEFAULT_STEPS = 200
SIGHTINGS = "sightings"
STAGES_TOTAL = "stages"
ROBOT_STEP = "robot step"
_SPACING_M = 1.1  # lattice pitch of the platoon (m): 48 others within 4.5 m of the centre
_JITTER_M = 0.1
_TRAVEL_M = 30.0  # goals this far ahead (m): no robot reaches within the default steps
_CORRIDOR_SIDE_M = 1.3  # walls this far beside the outer robots (m)
_PILLARS_PER_M2 = 0.06
_WORLD_DT_S = 0.02
_CONTROL_EVERY = 5  # world steps per control step (100 ms)


def scene(n_others: int, seed: int) -> tuple[Scenario, dict[int, tuple[float, float]]]:
    """The platoon of ``n_others`` + 1 robots and its corridor, and every robot's goal (m)."""
    rng = np.random.default_rng([seed, n_others])
    r = math.ceil(math.sqrt(n_others + 1)) + 1
    grid = [(i, j) for i in range(-r, r + 1) for j in range(-r, r + 1)]
    grid.sort(key=lambda p: (p[0] ** 2 + p[1] ** 2, math.atan2(p[1], p[0])))
    points = np.array(grid[: n_others + 1], dtype=float) * _SPACING_M
    points += rng.uniform(-_JITTER_M, _JITTER_M, points.shape)
    models = rng.choice(["p3dx", "p3dx", "p3at"], size=len(points))
    robots = tuple(
        RobotSpec(
            id=k + 1,
            model=str(models[k]),
            start_m=(round(float(x), 3), round(float(y), 3)),
            heading_deg=round(float(rng.uniform(-10.0, 10.0)), 1),
        )
        for k, (x, y) in enumerate(points)
    )
    side = float(np.abs(points[:, 1]).max()) + _CORRIDOR_SIDE_M
    x0, x1 = float(points[:, 0].min()) - 2.0, float(points[:, 0].max()) + _TRAVEL_M + 2.0
    n_pillars = round(_PILLARS_PER_M2 * (x1 - x0 - 4.0) * 2.0 * side)
    pillars = tuple(
        Circle(
            center_m=(
                round(float(rng.uniform(points[:, 0].max() + 1.5, x1)), 3),
                round(float(rng.uniform(-side + 0.5, side - 0.5)), 3),
            ),
            radius_m=round(float(rng.uniform(0.1, 0.25)), 3),
        )
        for _ in range(n_pillars)
    )
    walls = tuple(Wall(start_m=(x0, y), end_m=(x1, y)) for y in (-side, side))
    scenario = Scenario(
        name=f"step-{n_others}",
        description=f"a platoon of {n_others + 1} robots down a corridor of pillars",
        robots=robots,
        obstacles=Obstacles(circles=pillars, walls=walls),
        noise=NoiseConfig(sonar_range_std_m=0.01, odom_v_std_frac=0.01, odom_omega_std_frac=0.01),
    )
    goals = {rb.id: (rb.start_m[0] + _TRAVEL_M, rb.start_m[1]) for rb in robots}
    return scenario, goals


@dataclass
class _Clock:
    """The current robot-step's times (ns) by name."""

    now: dict[str, int] = field(default_factory=dict)

    def add(self, name: str, ns: int) -> None:
        self.now[name] = self.now.get(name, 0) + ns


class _TimedStage:
    """A navigator's stage, unchanged, with its time added to the clock (the Stage protocol)."""

    def __init__(self, stage: Stage, clock: _Clock) -> None:
        self.stage, self.clock = stage, clock
        self.name, self.guard = stage.name, stage.guard
        self.reads_others = getattr(stage, "reads_others", True)

    def run(self, ctx: NavContext) -> None:
        t0 = time.perf_counter_ns()
        self.stage.run(ctx)
        self.clock.add(self.name, time.perf_counter_ns() - t0)


class _TimedBook(PoseBook):
    """The fleet's pose book, its :meth:`sightings` timed."""

    def __init__(self, spec: Any, reached: Callable[[int], bool], clock: _Clock) -> None:
        super().__init__(spec, reached=reached)
        self.clock = clock

    def sightings(
        self, robot_id: int, x_m: float, y_m: float, now_ns: int
    ) -> tuple[RobotSighting, ...]:
        t0 = time.perf_counter_ns()
        out = super().sightings(robot_id, x_m, y_m, now_ns)
        self.clock.add(SIGHTINGS, time.perf_counter_ns() - t0)
        return out


@dataclass
class StepRun:
    """One navigator at one N: its stage names in order and the samples (ns) by name."""

    navigator: str
    n_others: int
    stages: tuple[str, ...]
    samples: dict[str, list[int]]
    robots_sampled: int

    def row(self) -> dict[str, Any]:
        """The run's row: per name the median, p99 and mean (µs) of its samples."""
        names = (*self.stages, STAGES_TOTAL, SIGHTINGS, ROBOT_STEP)
        times = {}
        for name in names:
            us = np.asarray(self.samples.get(name, ()), dtype=float) / 1e3
            times[name] = (
                {"p50_us": None, "p99_us": None, "mean_us": None}
                if us.size == 0
                else {
                    "p50_us": round(float(np.median(us)), 2),
                    "p99_us": round(float(np.quantile(us, 0.99)), 2),
                    "mean_us": round(float(us.mean()), 2),
                }
            )
        return {
            "navigator": self.navigator,
            "robots_in_range": self.n_others,
            "samples": len(self.samples.get(ROBOT_STEP, ())),
            "robots_sampled": self.robots_sampled,
            "stages": list(self.stages),
            "times": times,
        }


def run_step(
    navigator: str, n_others: int, steps: int, seed: int, profile: cProfile.Profile | None = None
) -> StepRun:
    """Drive :func:`scene` ``(n_others, seed)`` for ``steps`` control steps with ``navigator``
    and time every robot-step that has ``n_others`` robots in range (see the module docstring);
    with ``profile``, only the robot steps run under it."""
    scenario, goals = scene(n_others, seed)
    world = World(scenario, np.random.default_rng(seed), dt_s=_WORLD_DT_S)
    spec = fleet_spec(scenario)
    clock = _Clock()
    drivers: dict[int, RobotDriver] = {}
    book = _TimedBook(spec, lambda rid: drivers[rid].reached, clock)
    for rid in spec.ids:
        driver = RobotDriver(spec, rid, navigator, book=book)
        driver.navigator.stages = tuple(_TimedStage(s, clock) for s in driver.navigator.stages)
        driver.set_goal(*goals[rid])
        drivers[rid] = driver
        world.set_motors(rid, True)
    stage_names = tuple(s.name for s in drivers[spec.ids[0]].navigator.stages)
    samples: dict[str, list[int]] = {}
    sampled: set[int] = set()
    for seq in range(steps):
        now_ns = world.time_ns
        rings = world.sonar_all()
        poses = {}
        for rid in spec.ids:
            od = world.odometry(rid)
            poses[rid] = PoseSample(
                rid, seq, od.x_m, od.y_m, od.theta_rad, od.v_m_s, od.omega_rad_s, now_ns
            )
            book.observe(poses[rid])
        for rid, driver in drivers.items():
            ranges = tuple(rings[rid].tolist())
            scan = SonarSample(ranges, (0.0,) * len(ranges))
            clock.now = {}
            if profile is not None:
                profile.enable()
            t0 = time.perf_counter_ns()
            res = driver.step(poses[rid], scan, now_ns)
            elapsed = time.perf_counter_ns() - t0
            if profile is not None:
                profile.disable()
            world.set_command(rid, res.v_m_s, res.omega_rad_s)
            # The pose book's own filter, untimed: a navigator that reads no robot asks none.
            me = poses[rid]
            if len(PoseBook.sightings(book, rid, me.x_m, me.y_m, now_ns)) != n_others:
                continue
            sampled.add(rid)
            times = clock.now
            times[STAGES_TOTAL] = sum(times.get(name, 0) for name in stage_names)
            times[ROBOT_STEP] = elapsed
            for name in (*stage_names, STAGES_TOTAL, SIGHTINGS, ROBOT_STEP):
                samples.setdefault(name, []).append(times.get(name, 0))
        world.step(_CONTROL_EVERY)
    return StepRun(navigator, n_others, stage_names, samples, len(sampled))


def _us(value: object) -> str:
    return "-" if value is None else f"{value:.1f}"


def format_tables(rows: Sequence[dict[str, Any]]) -> str:
    """One table per N: a line per stage (then the stages' sum, the sightings and the whole
    robot step), median and p99 (µs) per navigator side by side; then the full/paper ratios."""
    navs = list(dict.fromkeys(r["navigator"] for r in rows))
    columns = [Column("N", 3), Column("stage", 16, "<", before="  ")]
    for nav in navs:
        columns += [
            Column(f"{nav} p50 µs", 13, fmt=_us, before=GROUP),
            Column(f"{nav} p99 µs", 13, fmt=_us),
        ]
    table = Table(columns)
    out = []
    notes = []
    for n in dict.fromkeys(r["robots_in_range"] for r in rows):
        at = {r["navigator"]: r for r in rows if r["robots_in_range"] == n}
        names = list(
            dict.fromkeys(name for r in at.values() for name in r["stages"] if name is not None)
        )
        lines = []
        for name in (*names, STAGES_TOTAL, SIGHTINGS, ROBOT_STEP):
            cells: list[object] = [n, name]
            for nav in navs:
                t = at[nav]["times"].get(name) if nav in at else None
                cells += [None, None] if t is None else [t["p50_us"], t["p99_us"]]
            lines.append(cells)
        out.append(table.text(lines))
        counts = ", ".join(
            f"{nav} {at[nav]['samples']} samples of {at[nav]['robots_sampled']} robots"
            for nav in navs
            if nav in at
        )
        notes.append(f"N={n}: {counts}{_ratio(at)}")
    return "\n\n".join(out) + "\n\n" + "\n".join(notes)


def _ratio(at: dict[str, dict[str, Any]]) -> str:
    """'; full/paper robot step at the median: R' when both were run, else ''."""
    if "full" not in at or "paper" not in at:
        return ""
    full = at["full"]["times"][ROBOT_STEP]["p50_us"]
    paper = at["paper"]["times"][ROBOT_STEP]["p50_us"]
    if not full or not paper:
        return ""
    return f"; full/paper robot step at the median: {full / paper:.2f}x"


def _profile_text(profile: cProfile.Profile, steps: int) -> str:
    """The profile's functions by own time (top 30), with the number of robot-steps."""
    buf = io.StringIO()
    stats = pstats.Stats(profile, stream=buf)
    stats.sort_stats("tottime").print_stats(30)
    return f"cProfile of {steps} robot-steps (divide times by that for one)\n" + buf.getvalue()


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``fleet bench step``."""
    p = bench_parser("step", __doc__)
    p.add_argument(
        "--robots",
        type=comma_list(integer(ge=1, le=200)),
        default=DEFAULT_ROBOTS,
        metavar="N,N",
        help="robots in range of the robot timed (default 3,12,48)",
    )
    p.add_argument(
        "--steps",
        type=integer(ge=1, le=100_000),
        default=DEFAULT_STEPS,
        metavar="K",
        help=f"control steps of every robot per run (default {DEFAULT_STEPS}: 20 s)",
    )
    p.add_argument(
        "--seed", type=SEED, default=0, metavar="S", help="scene and noise seed (default 0)"
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="also profile full's robot steps at the middle N (profile_full.txt in --out)",
    )
    add_output_options(
        p, out_default=None, out_help="results folder (default runs/bench-step-<timestamp>)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """``fleet bench step``; returns 0."""
    args = build_parser().parse_args(argv)
    out_dir: Path = args.out or Path("runs") / f"bench-step-{time.strftime('%Y%m%d-%H%M%S')}"
    load_start = [round(v, 2) for v in os.getloadavg()]
    t0 = time.perf_counter()
    rows = []
    for n in dict.fromkeys(args.robots):
        for nav in NAVIGATORS:
            print(f"fleet bench step: {nav}, N={n}", file=sys.stderr, flush=True)
            rows.append(run_step(nav, n, args.steps, args.seed).row())
    out_dir.mkdir(parents=True, exist_ok=True)
    if args.profile:
        middle = sorted(set(args.robots))[len(set(args.robots)) // 2]
        profile = cProfile.Profile()
        run = run_step("full", middle, args.steps, args.seed, profile)
        text = _profile_text(profile, len(run.samples.get(ROBOT_STEP, ())))
        (out_dir / "profile_full.txt").write_text(f"N={middle}, {text}", encoding="utf-8")
    result = {
        "arguments": {"robots": list(args.robots), "steps": args.steps, "seed": args.seed},
        "meta": {
            "bench": "step",
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "load_average_at_start": load_start,
            "load_average_at_end": [round(v, 2) for v in os.getloadavg()],
            "elapsed_wall_s": round(time.perf_counter() - t0, 1),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        },
        "rows": rows,
    }
    (out_dir / "results.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        meta = result["meta"]
        print(
            f"fleet bench step: {args.steps} control steps per run, seed {args.seed}; Python "
            f"{meta['python']} {meta['machine']}, {meta['cpus']} CPUs, load {load_start} at "
            f"start, {meta['load_average_at_end']} at end\n"
        )
        print(format_tables(rows))
        print(f"\nresults: {out_dir / 'results.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
