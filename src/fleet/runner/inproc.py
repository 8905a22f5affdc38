"""``fleet run SCENARIO --inproc``: the same controllers and world in one process, in lockstep.

The world steps at 50 Hz; sonar discs fire as the real arrays do (one disc per 8-disc array
every 40 ms, :class:`~fleet.sim_robot.sonar.FiringSchedule`) into a per-disc bank; every 100 ms
(the SIP period) each robot's :class:`~fleet.control.fleet.RobotController` gets its odometry
pose and sonar bank and its command is applied at once. No Zenoh, no threads: deterministic for
a given seed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleet.control.fleet import RobotController, fleet_spec
from fleet.control.neighbours import RobotSighting
from fleet.runner.report import Outcome, RunRecorder, write_outputs
from fleet.schemas.config import Scenario
from fleet.sim_robot.sonar import FiringSchedule
from fleet.sim_robot.world import World

__all__ = ["InprocResult", "run_inproc"]

_WORLD_DT_S = 0.02
_FIRE_EVERY = 2  # world steps per sonar tick (40 ms)
_CONTROL_EVERY = 5  # world steps per control step (100 ms, the SIP period)


@dataclass(frozen=True)
class InprocResult:
    """The outcome, the report dict, the recorder and where the files went (None: not written)."""

    outcome: Outcome
    report: dict
    recorder: RunRecorder
    out_dir: Path | None


def run_inproc(
    scenario: Scenario,
    seed: int = 0,
    style: str | None = None,
    out_dir: Path | None = None,
    time_limit_s: float | None = None,
    navigator: str = "full",
) -> InprocResult:
    """Run ``scenario`` to the end (all reached, or its time limit) and build the report.

    ``style`` overrides the scenario's consensus style; ``out_dir`` (if given) receives
    report.json, trajectories.csv and the figures. ``navigator`` is "full" (the whole pipeline)
    or "paper" (the bare Fig. 5 controller).
    """
    wall0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    world = World(scenario, rng, dt_s=_WORLD_DT_S)
    spec = fleet_spec(scenario, style=style)
    ctrls = {rid: RobotController(spec, rid, navigator=navigator) for rid in spec.ids}
    recorder = RunRecorder(scenario, "inproc", spec.style, seed)
    recorder.navigator = navigator
    schedules = {rid: FiringSchedule(world.model(rid).n_sonars) for rid in spec.ids}
    banks = {rid: world.sonar_ranges(rid).copy() for rid in spec.ids}
    for rid in spec.ids:
        world.set_motors(rid, True)

    if spec.style == "goal":
        first = [(world.odometry(r).x_m, world.odometry(r).y_m) for r in spec.ids]
        for rid, g in zip(spec.ids, spec.goals_from(first), strict=True):
            ctrls[rid].set_goal(float(g[0]), float(g[1]))
            recorder.set_goal(rid, float(g[0]), float(g[1]))

    limit_s = time_limit_s if time_limit_s is not None else scenario.time_limit_s
    max_steps = math.ceil(limit_s / world.dt_s)
    outcome = Outcome.TIMEOUT
    for step in range(max_steps + 1):
        if step % _FIRE_EVERY == 0:
            fired = {rid: schedules[rid].next() for rid in spec.ids}
            for rid, ranges in world.sonar_batch(fired).items():
                banks[rid][fired[rid]] = ranges
        if step % _CONTROL_EVERY == 0:
            t_s = world.time_ns / 1e9
            _record(world, recorder, t_s)
            if _control(world, ctrls, banks, recorder, t_s):
                outcome = Outcome.REACHED
                break
        world.step()

    if spec.style == "online":
        _final_online_goals(ctrls, recorder)
    recorder.contacts_robot_robot = world.contact_events_robot_robot
    recorder.contacts_robot_obstacle = world.contact_events_robot_obstacle
    recorder.collisions = world.contact_events_robot_robot + world.contact_events_robot_obstacle
    report = recorder.report(outcome, time.perf_counter() - wall0)
    if out_dir is not None:
        write_outputs(recorder, report, out_dir)
    return InprocResult(outcome, report, recorder, out_dir)


def _control(world: World, ctrls: dict[int, RobotController], banks, recorder, t_s: float) -> bool:
    poses = {rid: world.odometry(rid) for rid in ctrls}
    # Every controller sees the others' states of the same instant (a synchronous update).
    xis = {
        rid: c.info_state(poses[rid].x_m, poses[rid].y_m, poses[rid].theta_rad)
        for rid, c in ctrls.items()
    }
    seen = {
        rid: RobotSighting(rid, p.x_m, p.y_m, p.theta_rad, p.v_m_s, p.omega_rad_s, 0.0,
                           ctrls[rid].model.radius_m, ctrls[rid].index + 1)
        for rid, p in poses.items()
    }  # fmt: skip
    for rid, ctrl in ctrls.items():
        p = poses[rid]
        others = [s for j, s in seen.items() if j != rid]
        t0 = time.perf_counter_ns()
        cmd = ctrl.step(p.x_m, p.y_m, p.theta_rad, banks[rid], xis if ctrl.online else None, t_s,
                        others)  # fmt: skip
        recorder.latency_ms.append((time.perf_counter_ns() - t0) / 1e6)
        recorder.cycle_ms.append(_CONTROL_EVERY * world.dt_s * 1e3)
        world.set_command(rid, cmd.v_m_s, cmd.omega_rad_s)
        recorder.mark_reached(rid, t_s, ctrl.reached)
    return all(c.reached for c in ctrls.values())


def _record(world: World, recorder: RunRecorder, t_s: float) -> None:
    clearances = world.obstacle_clearances()
    separations = world.robot_separations().min(axis=1)
    for k, rid in enumerate(world.ids):
        tr, od = world.truth(rid), world.odometry(rid)
        recorder.sample(t_s, rid, (tr.x_m, tr.y_m, tr.theta_rad, tr.v_m_s, tr.omega_rad_s),
                        (od.x_m, od.y_m, od.theta_rad), float(clearances[k]), float(separations[k]))  # fmt: skip
    recorder.contact_pairs.update(world.contact_pairs())


def _final_online_goals(ctrls: dict[int, RobotController], recorder: RunRecorder) -> None:
    """Online style: the goal is each robot centre's last target, its agreed formation slot."""
    for rid, c in ctrls.items():
        if c.goal is not None:
            recorder.set_goal(rid, c.goal[0], c.goal[1])
