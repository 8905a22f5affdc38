"""``fleet bench faults``: does the fleet finish the job when one of its processes fails?

Each run is a real distributed ``fleet run`` (simulator, one agent per robot, a master) into
which one fault is injected, once, while robots are moving (at least two robots faster than
``MOVING_M_S`` and ``inject_after_s`` of simulated time gone):

- ``master-kill``: SIGKILL of the master, never restarted: the agents fail over and finish;
- ``master-stop``: SIGSTOP of the master for ``pause_s``, then SIGCONT: its Zenoh lease runs
  out, the agents fail over, and it takes over again when it is back;
- ``master-restart``: SIGKILL of the master, restarted ``pause_s`` later: the agents fail over,
  the new master adopts the goals the agents hold and takes over again;
- ``agent-kill``: SIGKILL of robot ``agent_robot``'s agent, restarted at once: it resumes its
  pose (pose file) and gets its goal back from the fleet;
- ``sim-restart``: SIGKILL of the simulator, restarted at once: every robot restarts at its
  scenario start (a power cycle); the agents reconnect, anchor to the true pose (SIM_STAT), and
  drive to the same agreed goals;
- ``router-kill``: SIGKILL of the run's router (``fleet router``, a child process for this
  fault), restarted ``pause_s`` later: every robot stops (command timeout; an agent cut off from
  the router does not fail over, it would drive blind to the others), the processes reconnect by
  themselves and the robots continue;
- ``link-down``: where network namespaces can be made (root, ``ip``, veth pairs), robot
  ``agent_robot``'s agent runs in a namespace of its own (:mod:`fleet.runner.netns`: a LAN link
  to the router, a "serial cable" to the simulator) and its LAN link is set down for
  ``pause_s``, then up: that robot stops (command timeout) and holds still, since an agent cut
  off from the router does not fail over; the others drive on under the master; back on the
  LAN, it rejoins and continues. Elsewhere the fault is skipped, with the reason.

Per run: the time from the fault until every robot was stopped or driven by a new controller,
the time from the fault until every interrupted robot moved again, the time from the end of the
fault (kill, SIGCONT or restart) until every interrupted robot
moved again, contacts, whether every robot reached the goals agreed before the fault, the
largest final distance to those goals, and for ``agent-kill`` how far the killed robot's belief
ended off the truth (its agent's last pose file against the simulator: what a resume from the
pose file could not know). Targets: 0 contacts and every goal reached in every run;
resumption <= 1.5 s after the fault ends.

The robots that had reached their goal before the fault, or that never stopped, count as
resumed at once. A robot handed to another controller has resumed once it moves after that
handover: a later stop of its own (a NewWay turn changing sides) is navigation, not the fault.
For ``link-down`` only the cut-off robot counts: the others are meant to drive on, and any of
them that stops during the fault is noted. Times are the runner's wall clock (monotonic), at
the run's time scale.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from fleet.agent.errors import AgentError
from fleet.agent.statefile import read_pose
from fleet.argtypes import TIME_SCALE, comma_list, number, one_of
from fleet.bench.args import add_output_options, bench_parser
from fleet.bench.errors import BenchError
from fleet.bench.table import Column, Table
from fleet.runner.errors import RunError
from fleet.runner.launch import HookVerdict, LaunchOptions, RunSnapshot, run_distributed
from fleet.runner.netns import RobotNetns, robot_netns, unavailable_reason
from fleet.runner.processes import Child, ProcessGroup
from fleet.schemas.config import load_scenario

__all__ = ["FAULTS", "FaultInjector", "FaultResult", "main", "run_fault"]

FAULTS = (
    "master-kill",
    "master-stop",
    "master-restart",
    "agent-kill",
    "sim-restart",
    "router-kill",
    "link-down",
)
MOVING_M_S = 0.05  # a robot faster than this (m/s), or turning faster than MOVING_RAD_S, moves
MOVING_RAD_S = 0.15
STOPPED_M_S = 0.02  # ... one slower than this and turning slower than STOPPED_RAD_S stands
STOPPED_RAD_S = 0.05
# A stop that starts this long (s) after the end of the fault is navigation, not the fault.
FAULT_WINDOW_S = 1.5
RESUME_TARGET_S = 1.5
_NS = 1_000_000_000
VICTIM_ROBOT = 2  # whose agent agent-kill kills, whose link link-down cuts


@dataclass
class FaultResult:
    """What one fault run measured (times in s of wall clock); ``skipped``: why the fault
    could not be run here (``link-down`` without network namespaces), empty when it was."""

    fault: str
    injected: bool = False
    injected_at_sim_s: float | None = None
    to_stopped_or_handed_s: float | None = None
    resumed_after_end_s: float | None = None
    resumed_after_start_s: float | None = None
    contacts: int = 0
    all_reached: bool = False
    max_goal_error_m: float | None = None
    # agent-kill: how far the killed robot's belief was off the truth at the end (m).
    belief_error_m: float | None = None
    handovers: int = 0
    outcome: str = ""
    skipped: str = ""
    goals_before: dict[int, tuple[float, float]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def met(self) -> bool:
        """Every target met: injected, 0 contacts, all reached, resumed within 1.5 s."""
        return (
            self.injected
            and self.contacts == 0
            and self.all_reached
            and self.resumed_after_end_s is not None
            and self.resumed_after_end_s <= RESUME_TARGET_S
        )


class FaultInjector:
    """A :data:`~fleet.runner.launch.RunHook` that injects one fault and times the recovery.

    Args:
        fault: one of :data:`FAULTS`.
        pause_s: how long a stopped or killed process stays down (s, wall), for master-stop,
            master-restart and router-kill, and how long link-down's link is down.
        inject_after_s: earliest simulated time of the fault (s).
        agent_robot: whose agent ``agent-kill`` kills; whose link ``link-down`` cuts.
        link: for ``link-down``, the namespace of robot ``agent_robot``'s agent.
        state_dir: the run's agents' state directory, where ``agent-kill`` reads the killed
            robot's last pose file (its belief at the end).
    """

    def __init__(
        self,
        fault: str,
        pause_s: float = 3.0,
        inject_after_s: float = 4.0,
        agent_robot: int = VICTIM_ROBOT,
        link: RobotNetns | None = None,
        state_dir: Path | None = None,
    ) -> None:
        if fault not in FAULTS:
            raise BenchError(f"unknown fault {fault!r}; expected one of {', '.join(FAULTS)}")
        self.fault = fault
        self.pause_ns = round(pause_s * _NS)
        self.inject_after_s = inject_after_s
        self.agent_robot = agent_robot
        self.link = link
        self.state_dir = state_dir
        self.result = FaultResult(fault)
        self._t0_ns: int | None = None
        self._end_ns: int | None = None
        self._victim: Child | None = None
        self._reached_before: set[int] = set()
        self._handovers0: dict[int, int] = {}
        self._stopped_at: dict[int, int] = {}
        self._handed_at: dict[int, int] = {}
        self._resumed_at: dict[int, int] = {}
        self._open_stop: dict[int, int] = {}  # robot id -> since when it stands (ns)
        self._handovers_seen: dict[int, int] = {}  # robot id -> its handover count, once changed
        self._going: set[int] = set()  # handed over, and moving since the latest handover
        self._last: RunSnapshot | None = None

    def _victim_name(self) -> str:
        return {
            "agent-kill": f"agent{self.agent_robot}",
            "sim-restart": "sim",
            "router-kill": "router",
        }.get(self.fault, "master")

    def __call__(self, group: ProcessGroup, snap: RunSnapshot) -> HookVerdict:
        self._last = snap
        if self._t0_ns is None:
            self._maybe_inject(group, snap)
        elif self._end_ns is None:
            self._maybe_end(group, snap, self._t0_ns)
        if self._t0_ns is not None:
            self._observe(snap)
        down = self._victim_name()
        hold = self._recovering(snap)
        if self.fault == "link-down":
            return HookVerdict(hold=hold)  # every process stays up: only a link is cut
        if self._t0_ns is not None and (self._end_ns is None or self.fault == "master-kill"):
            return HookVerdict(frozenset({down}), hold=hold)
        return HookVerdict(hold=hold)

    def _recovering(self, snap: RunSnapshot) -> bool:
        """The recovery is still to be seen, so robots at their goals do not end the run: the
        fault has not ended, or ended less than its window ago, or a master that came back has
        not had every robot handed back yet (fast robots reach their goals in the meantime)."""
        if self._t0_ns is None:
            return False
        if self._end_ns is None or snap.wall_ns < self._end_ns + FAULT_WINDOW_S * _NS:
            return True
        if self.fault not in ("master-stop", "master-restart"):
            return False
        return any(
            s.handovers - self._handovers0.get(rid, 0) < 2 for rid, s in snap.statuses.items()
        )

    def _set_link(self, up: bool) -> bool:
        """link-down: set the robot's LAN link up or down; False (noted) when that failed."""
        if self.link is None:
            self.result.notes.append("no network namespace for this run")
            return False
        try:
            self.link.set_lan(up)
        except RunError as exc:
            self.result.notes.append(f"link not set {'up' if up else 'down'}: {exc}")
            return False
        return True

    def _maybe_inject(self, group: ProcessGroup, snap: RunSnapshot) -> None:
        moving = [r for r, v in snap.speeds_m_s.items() if v > MOVING_M_S]  # driving, not turning
        if snap.sim_time_s < self.inject_after_s or len(moving) < min(2, len(snap.speeds_m_s)):
            return
        if self.fault == "link-down":
            self._cut_link(snap)
            return
        victim = next((c for c in group.children if c.name == self._victim_name()), None)
        if victim is None:
            self.result.notes.append(f"no {self._victim_name()} process in this run")
            self._t0_ns = self._end_ns = snap.wall_ns
            return
        self._victim = victim
        self.result.goals_before = {r: (g.x_m, g.y_m) for r, g in snap.goals.items()}
        self._reached_before = {r for r, g in snap.goals.items() if g.reached}
        self._handovers0 = {r: s.handovers for r, s in snap.statuses.items()}
        sig = signal.SIGSTOP if self.fault == "master-stop" else signal.SIGKILL
        os.kill(victim.pid, sig)
        self._t0_ns = snap.wall_ns
        self.result.injected = True
        self.result.injected_at_sim_s = round(snap.sim_time_s, 2)
        if self.fault in ("master-kill",):
            self._end_ns = snap.wall_ns
        elif self.fault in ("agent-kill", "sim-restart"):
            group.restart(victim)
            self._end_ns = snap.wall_ns

    def _cut_link(self, snap: RunSnapshot) -> None:
        if not self._set_link(False):
            self._t0_ns = self._end_ns = snap.wall_ns
            return
        self._t0_ns = snap.wall_ns
        self.result.injected = True
        self.result.injected_at_sim_s = round(snap.sim_time_s, 2)
        self.result.goals_before = {r: (g.x_m, g.y_m) for r, g in snap.goals.items()}
        self._reached_before = {r for r, g in snap.goals.items() if g.reached}
        self._handovers0 = {r: s.handovers for r, s in snap.statuses.items()}

    def _maybe_end(self, group: ProcessGroup, snap: RunSnapshot, t0_ns: int) -> None:
        """End the fault ``pause_ns`` after it began at ``t0_ns``: the link back up, the
        victim resumed or restarted."""
        if snap.wall_ns - t0_ns < self.pause_ns:
            return
        if self.fault == "link-down":
            self._set_link(True)
            self._end_ns = snap.wall_ns
            return
        if self._victim is None:
            return
        if self.fault == "master-stop":
            os.kill(self._victim.pid, signal.SIGCONT)
        else:
            group.restart(self._victim)
        self._end_ns = snap.wall_ns

    def _observe(self, snap: RunSnapshot) -> None:
        now = snap.wall_ns
        window_end = None if self._end_ns is None else self._end_ns + FAULT_WINDOW_S * _NS
        for rid, v in snap.speeds_m_s.items():
            w = snap.turn_rates_rad_s.get(rid, 0.0)
            status = snap.statuses.get(rid)
            seen = self._handovers_seen.get(rid, self._handovers0.get(rid, 0))
            if status is not None and status.handovers != seen:
                self._handovers_seen[rid] = status.handovers
                self._handed_at.setdefault(rid, now)
                self._going.discard(rid)
            # Every interruption counts (a failover's and a hand-back's): the resumption is the
            # end of the last one that began within the fault's window. A robot seen moving
            # since its latest handover has resumed from it: a stop of its own now is
            # navigation (a NewWay turn changing sides stops a robot for an instant).
            if v < STOPPED_M_S and w < STOPPED_RAD_S:
                if (
                    rid not in self._open_stop
                    and rid not in self._going
                    and (window_end is None or now <= window_end)
                ):
                    self._open_stop[rid] = now
                    self._stopped_at.setdefault(rid, now)
                    self._resumed_at.pop(rid, None)
            elif v > MOVING_M_S or w > MOVING_RAD_S:
                if rid in self._open_stop:
                    del self._open_stop[rid]
                    self._resumed_at[rid] = now
                if rid in self._handovers_seen:
                    self._going.add(rid)

    def finish(self, report: dict) -> FaultResult:
        """Fill the result from the run's report once the run has ended."""
        r = self.result
        r.outcome = report["outcome"]
        r.contacts = int(report["collisions"])
        r.all_reached = bool(report["all_reached"])
        if self._last is not None:
            # What the robots that did not make it said last: the first clue to why.
            for robot in report["robots"]:
                status = self._last.statuses.get(robot["id"])
                if not robot["reached"] and status is not None:
                    r.notes.append(
                        f"robot {robot['id']} not reached: {status.phase}, "
                        f"controller {status.controller}, {status.note!r}"
                    )
        r.handovers = sum(int(s or 0) for s in report.get("handovers", {}).values())
        if r.goals_before:
            errors = [
                math.dist(robot["final"], r.goals_before[robot["id"]])
                for robot in report["robots"]
                if robot["id"] in r.goals_before
            ]
            r.max_goal_error_m = round(max(errors), 3) if errors else None
            if self.fault == "agent-kill":
                r.belief_error_m = self._belief_error(report)
            moved_goals = [
                rid
                for rid, g in r.goals_before.items()
                for robot in report["robots"]
                if robot["id"] == rid
                and robot["goal"] is not None
                and math.dist(robot["goal"], g) > 0.01
            ]
            if moved_goals:
                r.notes.append(f"goals of robots {moved_goals} changed after the fault")
        if not r.injected or self._t0_ns is None or self._end_ns is None:
            return r
        robots = set(r.goals_before) - self._reached_before
        if self.fault == "link-down":
            self._note_link_down(robots, self._t0_ns, self._end_ns)
            robots &= {self.agent_robot}
        affected = [rid for rid in robots if rid in self._stopped_at or rid in self._handed_at]
        first = [
            min(t for t in (self._stopped_at.get(rid), self._handed_at.get(rid)) if t is not None)
            for rid in affected
        ]
        r.to_stopped_or_handed_s = round((max(first) - self._t0_ns) / _NS, 3) if first else 0.0
        interrupted = [rid for rid in robots if rid in self._stopped_at]
        if any(rid not in self._resumed_at for rid in interrupted):
            never = sorted(rid for rid in interrupted if rid not in self._resumed_at)
            r.notes.append(f"robots {never} never moved again after the fault")
            reached_anyway = all(
                robot["reached"] for robot in report["robots"] if robot["id"] in never
            )
            if not reached_anyway:
                return r
        resumed = [self._resumed_at[rid] for rid in interrupted if rid in self._resumed_at]
        r.resumed_after_end_s = (
            round(max(0, max(resumed) - self._end_ns) / _NS, 3) if resumed else 0.0
        )
        r.resumed_after_start_s = round((max(resumed) - self._t0_ns) / _NS, 3) if resumed else 0.0
        return r

    def _belief_error(self, report: dict) -> float | None:
        """agent-kill: the killed robot's belief at the end (its agent's last pose file, written
        as it stopped) against its true final position (m); None without either. The resumed
        agent cannot know what its robot did after the newest sample in the file (a sample in
        flight, the simulator noticing the disconnect), and a heading off by that much turns
        the rest of its path: its belief carries that error to the goal."""
        rid = self.agent_robot
        final = next((r["final"] for r in report["robots"] if r["id"] == rid), None)
        suffix = f"-robot{rid}.json"
        files = sorted(self.state_dir.glob(f"*{suffix}")) if self.state_dir is not None else []
        if final is None or len(files) != 1:
            return None
        try:
            record = read_pose(files[0], files[0].name.removesuffix(suffix), rid)
        except AgentError as exc:
            self.result.notes.append(f"robot {rid}'s pose file not read: {exc}")
            return None
        return None if record is None else round(math.dist(final, (record.x_m, record.y_m)), 3)

    def _note_link_down(self, robots: set[int], t0: int, end_ns: int) -> None:
        """link-down's notes: the cut-off robot's own times, a failover of it (it must not
        fail over), and the other robots that stopped during the fault (the link was cut at
        ``t0`` and back at ``end_ns``, ns)."""
        r, rid = self.result, self.agent_robot
        stopped, resumed = self._stopped_at.get(rid), self._resumed_at.get(rid)
        if stopped is not None:
            back = ""
            if resumed is not None:
                back_s = max(0, resumed - end_ns) / _NS
                back = f", moving again {back_s:.2f} s after the link was back"
            r.notes.append(f"robot {rid} stopped {(stopped - t0) / _NS:.2f} s after the cut{back}")
        elif rid in robots:
            r.notes.append(f"robot {rid} did not stop while cut off")
        if rid in self._handed_at:
            r.notes.append(
                f"FINDING: robot {rid} failed over while cut off from the router "
                f"({(self._handed_at[rid] - t0) / _NS:.2f} s after the cut)"
            )
        others = sorted(o for o in robots - {rid} if o in self._stopped_at)
        if others:
            r.notes.append(f"robots {others} also stood still during the fault")


def run_fault(
    fault: str,
    out_dir: Path,
    scenario: str = "case3",
    mode: str = "centralized",
    time_scale: float = 2.0,
    pause_s: float = 3.0,
    seed: int = 0,
) -> tuple[FaultResult, dict]:
    """One distributed run with ``fault`` injected; (the fault's result, the run's report).

    ``link-down`` where namespaces cannot be made: no run, a result with ``skipped`` set (the
    reason, also in its notes) and an empty report. Its namespace is removed after the run,
    whatever happened.
    """
    with contextlib.ExitStack() as stack:
        link = None
        if fault == "link-down":
            reason = unavailable_reason()
            if reason is None:
                try:
                    link = stack.enter_context(robot_netns(VICTIM_ROBOT))
                except RunError as exc:
                    reason = f"cannot make the robot's network namespace: {exc}"
            if reason is not None:
                return FaultResult(fault, skipped=reason, notes=[f"skipped: {reason}"]), {}
        injector = FaultInjector(fault, pause_s=pause_s, link=link, state_dir=out_dir / "state")
        options = LaunchOptions(
            scenario_ref=scenario,
            scenario=load_scenario(scenario),
            mode=mode,
            out_dir=out_dir,
            time_scale=time_scale,
            seed=seed,
            progress=False,
            # A killed agent must find its pose in its pose file, as on a
            # real robot; a restarted simulator's robots are found by SIM_STAT.
            pose_from_sim=fault != "agent-kill",
            router_process=fault == "router-kill",
            hook=injector,
            netns=link,
        )
        result = run_distributed(options)
        return injector.finish(result.report), result.report


def _fmt(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


FAULTS_TABLE = Table(
    [
        Column("fault"),
        *(
            Column(header, fmt=_fmt)
            for header in (
                "injected at (sim s)",
                "stopped/handed (s)",
                "moving again (s)",
                "resumed after end (s)",
                "contacts",
                "all reached",
                "max goal error (m)",
                "belief error (m)",
                "handovers",
            )
        ),
        Column("met"),
    ]
)


def format_table(results: list[FaultResult]) -> str:
    """The fault runs side by side, with the targets in the header."""
    return FAULTS_TABLE.markdown(
        (
            r.fault,
            r.injected_at_sim_s,
            r.to_stopped_or_handed_s,
            r.resumed_after_start_s,
            r.resumed_after_end_s,
            r.contacts,
            r.all_reached,
            r.max_goal_error_m,
            r.belief_error_m,
            r.handovers,
            "skipped" if r.skipped else _fmt(r.met),
        )
        for r in results
    )


def main(argv: list[str] | None = None) -> int:
    """Run the fault runs; print the table (or JSON); exit 1 when a target is missed (a
    skipped fault misses none)."""
    p = bench_parser("faults", __doc__)
    p.add_argument("--scenario", default="case3", help="scenario (default case3)")
    p.add_argument(
        "--faults",
        type=comma_list(one_of(FAULTS)),
        default=FAULTS,
        metavar="F,F,...",
        help=f"faults among {','.join(FAULTS)} (default: all)",
    )
    p.add_argument(
        "--mode",
        default="centralized",
        choices=["centralized", "sequential"],
        help="the master's mode (default centralized)",
    )
    p.add_argument(
        "--time-scale",
        type=TIME_SCALE,
        default=2.0,
        help="simulated seconds per wall second (default 2)",
    )
    p.add_argument(
        "--pause-s",
        type=number(gt=0.0, le=60.0),
        default=3.0,
        help="how long a stopped or killed process stays down (s, default 3)",
    )
    add_output_options(p, out_default=None, out_help="output folder (default: a temp dir)")
    args = p.parse_args(argv)
    faults = list(dict.fromkeys(args.faults))  # a fault given twice runs once
    out = args.out or Path(tempfile.mkdtemp(prefix="fleet-faults-"))
    results = []
    for fault in faults:
        result, _report = run_fault(
            fault, out / fault, args.scenario, args.mode, args.time_scale, args.pause_s
        )
        results.append(result)
        if not args.json:
            verdict = "skipped" if result.skipped else "met" if result.met else "MISSED"
            print(f"{fault}: {verdict} {'; '.join(result.notes)}", file=sys.stderr)
    data = [dict(r.__dict__, met=r.met) for r in results]
    (out / "results.json").write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    if args.json:
        print(json.dumps(data, indent=2))
    else:
        print(format_table(results))
        print(f"\nresults: {out / 'results.json'}")
    return 0 if all(r.met or r.skipped for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
