"""``fleet run SCENARIO --mode M``: the whole distributed system as separate OS processes.

The runner opens a Zenoh session in router mode on a fresh loopback port (multicast scouting
off); ``fleet sim``, one ``fleet agent`` per robot and, except in decentralized mode, ``fleet
master`` connect to it. The runner records the simulator's ground truth and the goals, shows a
progress line, stops when every robot holds its goal or the scenario's time limit (simulated)
passes, then stops every child (SIGTERM, then SIGKILL) and writes the report.

Benchmark runs (``LaunchOptions.duration_s``, used by ``fleet bench latency``) ignore goals: the
measurement window opens 1 s after every robot's status shows accepted commands (so start-up is
left out) and closes ``duration_s`` of wall time later (outcome ``timeout`` with a note). The report
then also holds, per child, the CPU percent over the window (``/proc/<pid>/stat`` utime + stime)
and, per robot, how many commands preceded the window (``warmup_commands``), which
:func:`steady_samples` drops from the agents' raw latency windows. ``link_delay_ms`` is passed
to every agent as ``--link-delay-ms`` (link-delay emulation, see :mod:`fleet.agent.process`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fleet.bus import DropCounter, free_port, open_session, subscribe_typed
from fleet.runner.errors import RunError
from fleet.runner.inproc import InprocResult
from fleet.runner.processes import ProcessGroup
from fleet.runner.report import Outcome, RunRecorder, write_outputs
from fleet.schemas import keys
from fleet.schemas.config import BUILTIN_SCENARIOS, Scenario, ZenohSettings
from fleet.schemas.messages import Goal, RobotStatus, SimTruth
from fleet.sim_robot.world import World

__all__ = [
    "LaunchOptions",
    "free_port_block",
    "proc_cpu_ticks",
    "run_distributed",
    "steady_samples",
]

log = logging.getLogger(__name__)

DECENTRALIZED_CONTROLLER = "fleet.agent.decentralized:make_controller"
_POLL_S = 0.05


@dataclass(frozen=True)
class LaunchOptions:
    """A distributed run.

    Attributes:
        scenario_ref: built-in scenario name or TOML path (passed on to the children).
        scenario: the loaded scenario.
        mode: centralized, sequential or decentralized.
        out_dir: where report, CSV, figures and process logs go.
        time_scale: simulated seconds per wall second.
        seed: simulator seed.
        style: consensus style override, None for the scenario's.
        navigator: "full" or "paper", passed to the master and, in decentralized mode, the
            agents (``--navigator``).
        progress: print a progress line on stderr.
        startup_timeout_s: wall time allowed for every robot to show up.
        duration_s: benchmark run: stop this much wall time (s) after every robot's status shows
            accepted commands, whatever the goals (None: stop on goals or the time limit).
        link_delay_ms: link-delay emulation passed to every agent (``--link-delay-ms``, ms).
    """

    scenario_ref: str
    scenario: Scenario
    mode: str
    out_dir: Path
    time_scale: float = 1.0
    seed: int = 0
    style: str | None = None
    navigator: str = "full"
    progress: bool = True
    startup_timeout_s: float = 60.0
    duration_s: float | None = None
    link_delay_ms: float = 0.0
    record: bool = False
    view_port: int | None = None


def proc_cpu_ticks(pid: int) -> int | None:
    """utime + stime (clock ticks, ``os.sysconf("SC_CLK_TCK")`` per s) of ``pid`` from /proc.

    None when the process is gone or /proc is unavailable.
    """
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    except OSError:
        return None
    # Fields after the command name (in parentheses, which may hold spaces): state is field 3,
    # utime and stime are fields 14 and 15.
    fields = stat[stat.rfind(")") + 2 :].split()
    try:
        return int(fields[11]) + int(fields[12])
    except (IndexError, ValueError):
        return None


def steady_samples(data: dict, name: str) -> list[float]:
    """An agent summary's raw ``{name}_samples_ms`` window without its warm-up values.

    ``data["warmup_commands"]`` (set by the runner from the report's ``warmup_commands``) is the
    number of commands accepted before the measurement window opened; the raw window holds the
    newest values only, so only the warm-up values still in it are dropped.
    """
    raw = data.get(f"{name}_samples_ms")
    if not isinstance(raw, list):
        return []
    warm = int(data.get("warmup_commands", 0))
    # ``samples`` commands were recorded in all; cycle times are one fewer than commands.
    total = int(data.get("samples", len(raw))) - (1 if name == "cycle" else 0)
    older = max(0, total - len(raw))  # values already pushed out of the window
    skip = min(len(raw), max(0, warm - older))
    return [float(v) for v in raw[skip:]]


def free_port_block(n: int, rng: np.random.Generator, attempts: int = 200) -> int:
    """A base port b such that b .. b+n-1 were all free on 127.0.0.1 a moment ago.

    Raises:
        RunError: no such block found.
    """
    for _ in range(attempts):
        base = int(rng.integers(20_000, 60_000 - n))
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RunError(f"no block of {n} free TCP ports found on 127.0.0.1")


def _absolute_ref(ref: str) -> str:
    """A built-in name as is, a path made absolute: children resolve paths from other folders."""
    return ref if ref in BUILTIN_SCENARIOS else str(Path(ref).resolve())


def _fleet_toml(
    fleet: str, scenario_ref: str, mode: str, style: str, endpoint: str, base: int, ids
) -> str:
    robots = "\n".join(f'[[robots]]\nid = {rid}\nlink = "tcp:127.0.0.1:{base + k}"\n'
                       for k, rid in enumerate(ids))  # fmt: skip
    return (
        "# Written by fleet run: every process of this run reads it.\n"
        f'fleet = "{fleet}"\nscenario = {json.dumps(scenario_ref)}\nmode = "{mode}"\nconsensus = "{style}"\n\n'
        f'[zenoh]\nmode = "peer"\nconnect = ["{endpoint}"]\nmulticast_scouting = false\n\n'
        f"{robots}"
    )


class _Monitor:
    """Ground truth and goals from Zenoh into a :class:`RunRecorder` (on the runner's thread)."""

    def __init__(self, scenario: Scenario, recorder: RunRecorder) -> None:
        self.scenario = scenario
        self.recorder = recorder
        self.inbox: queue.Queue = queue.Queue(maxsize=10_000)
        self.drops = DropCounter()
        # A private world used only as a geometry probe for clearances and separations.
        self.probe = World(scenario, np.random.default_rng(0))
        self.sim_time_s = 0.0
        self.truth_seen = 0
        self.goals: dict[int, Goal] = {}
        self.dist: dict[int, float] = {}
        self.accepted: dict[int, int] = {}  # robot id -> commands accepted, from its status
        # Benchmark runs (duration_s): filled in by _BenchWindow.
        self.warmup: dict[int, int] = {}
        self.window_s = 0.0
        self.cpu_percent: dict[str, float | None] = {}

    def on_truth(self, msg: SimTruth, _key: str) -> None:
        self._offer(msg)

    def on_goal(self, msg: Goal, _key: str) -> None:
        self._offer(msg)

    def on_status(self, msg: RobotStatus, _key: str) -> None:
        self._offer(msg)

    def _offer(self, msg: object) -> None:
        try:
            self.inbox.put_nowait(msg)
        except queue.Full:
            self.drops.drop("monitor", "inbox full")

    def drain(self) -> None:
        """Process everything received so far."""
        for _ in range(self.inbox.qsize()):
            try:
                msg = self.inbox.get_nowait()
            except queue.Empty:
                return
            if isinstance(msg, SimTruth):
                self._truth(msg)
            elif isinstance(msg, RobotStatus):
                self.accepted[msg.robot_id] = msg.commands_accepted
                if msg.robot_id in self.recorder.tracks:
                    self.recorder.robot_reported_contacts[msg.robot_id] = msg.contacts
            elif isinstance(msg, Goal) and msg.robot_id in self.recorder.tracks:
                self.goals[msg.robot_id] = msg
                self.recorder.set_goal(msg.robot_id, msg.x_m, msg.y_m)
                self.recorder.mark_reached(msg.robot_id, self.sim_time_s, msg.reached)

    def _truth(self, msg: SimTruth) -> None:
        self.truth_seen += 1
        self.sim_time_s = msg.sim_time_ns / 1e9
        rec, probe = self.recorder, self.probe
        robots = [r for r in msg.robots if r.robot_id in rec.tracks]
        for r in robots:
            probe.set_pose(r.robot_id, r.x_m, r.y_m, r.theta_rad)
        # All pairs at once (vectorized): per-pair calls cost ~165 ms per message at 24 robots.
        index = {rid: k for k, rid in enumerate(self.scenario.ids)}
        rows = np.array([index[r.robot_id] for r in robots], dtype=int)
        seps = probe.robot_separations()[np.ix_(rows, rows)]  # inf on the diagonal
        clear = probe.obstacle_clearances()[rows]
        for k, r in enumerate(robots):
            sep = float(seps[k].min())
            rec.sample(self.sim_time_s, r.robot_id, (r.x_m, r.y_m, r.theta_rad, r.v_m_s, r.omega_rad_s),
                       (r.odom_x_m, r.odom_y_m, r.odom_theta_rad), float(clear[k]), sep)  # fmt: skip
            goal = rec.tracks[r.robot_id].goal
            if goal is not None:
                self.dist[r.robot_id] = math.dist(goal, (r.x_m, r.y_m))
        rec.collisions = msg.contacts_robot_robot + msg.contacts_robot_obstacle
        rec.contact_pairs.update(tuple(p) for p in msg.contact_pairs)


def run_distributed(options: LaunchOptions) -> InprocResult:
    """Run the distributed system on ``options.scenario`` and write the report.

    Raises:
        RunError: the processes could not be started.
    """
    o = options
    wall0 = time.perf_counter()
    sc = o.scenario
    style = o.style or sc.consensus
    out = o.out_dir
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng()
    fleet = f"run{rng.integers(1_000_000):06d}"
    zport = free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    base = free_port_block(len(sc.robots), rng)
    config = out / "fleet.toml"
    config.write_text(
        _fleet_toml(fleet, _absolute_ref(o.scenario_ref), o.mode, style, endpoint, base, sc.ids),
        encoding="utf-8",
    )
    recorder = RunRecorder(sc, o.mode, style, o.seed)
    recorder.navigator = o.navigator
    monitor = _Monitor(sc, recorder)
    group = ProcessGroup(out / "logs")
    outcome = Outcome.FAILED
    interrupted = threading.Event()

    def on_signal(_signum: int, _frame: object) -> None:
        interrupted.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    hub = ZenohSettings(mode="router", listen=(endpoint,), multicast_scouting=False)
    try:
        with open_session(hub) as session:
            entities = [
                subscribe_typed(
                    session, keys.sim_truth(fleet), SimTruth, monitor.on_truth, monitor.drops
                ),
                subscribe_typed(
                    session, keys.all_robots(fleet, "goal"), Goal, monitor.on_goal, monitor.drops
                ),
            ]
            # Status always: the robots' own contact counters go into the report.
            entities.append(subscribe_typed(session, keys.all_robots(fleet, "status"),
                                            RobotStatus, monitor.on_status, monitor.drops))  # fmt: skip
            try:
                _start_observers(o, group, session, fleet, config)
                _start_children(o, group, fleet, endpoint, base, config)
                outcome = _supervise(o, group, monitor, interrupted)
            finally:
                group.stop()
                monitor.drain()
                for e in entities:
                    e.undeclare()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if outcome is Outcome.REACHED and not recorder.all_reached:
        outcome = Outcome.TIMEOUT
    _collect_latency(recorder, out, sc.ids, monitor.warmup)
    recorder.dropped_invalid += monitor.drops.count
    report = recorder.report(outcome, time.perf_counter() - wall0)
    report["time_scale"] = o.time_scale
    if o.duration_s is not None:
        report["link_delay_ms"] = o.link_delay_ms
        report["measured_wall_s"] = round(monitor.window_s, 3)
        report["warmup_commands"] = {str(k): v for k, v in monitor.warmup.items()}
        report["cpu_percent"] = monitor.cpu_percent
    report["processes"] = {c.name: {"pid": c.pid, "exit_code": c.exited(), "log": str(c.log_path)}
                           for c in group.children}  # fmt: skip
    write_outputs(recorder, report, out)
    return InprocResult(outcome, report, recorder, out)


def _start_observers(o: LaunchOptions, group: ProcessGroup, session, fleet: str,
                     config: Path, timeout_s: float = 30.0) -> None:  # fmt: skip
    """``--record``: ``fleet record`` into ``<out>/run.mcap``; ``--view``: ``fleet view`` on
    ``view_port``. Started first (so stopped last) and, for the recorder, waited for (its
    liveliness token) so that the file holds the run from its first message."""
    if o.view_port is not None:
        group.start("view", ["view", "--config", str(config), "--port", str(o.view_port)])
    if not o.record:
        return
    token = f"{keys.fleet_prefix(fleet)}/alive/recorder"
    child = group.start("recorder", ["record", "--config", str(config), "--out",
                                     str(o.out_dir / "run.mcap")])  # fmt: skip
    pause = threading.Event()
    for _ in range(int(timeout_s / _POLL_S)):
        if any(r.ok is not None for r in session.liveliness().get(token, timeout=1.0)):
            return
        if child.exited() is not None:
            break
        pause.wait(_POLL_S)
    raise RunError(f"fleet record did not start (log {child.log_path})")


def _start_children(o: LaunchOptions, group: ProcessGroup, fleet: str, endpoint: str, base: int,
                    config: Path) -> None:  # fmt: skip
    sc = o.scenario
    group.start("sim", ["sim", _absolute_ref(o.scenario_ref), "--port-base", str(base), "--time-scale",
                        str(o.time_scale), "--seed", str(o.seed), "--fleet", fleet,
                        "--zenoh-connect", endpoint])  # fmt: skip
    for rid in sc.ids:
        # Pose files go with the run: a run's fleet name is fresh, so they are never resumed,
        # and the user's state directory stays for the real robots.
        args = ["agent", "--config", str(config), "--robot", str(rid), "--mode", o.mode,
                "--latency-out", str(o.out_dir / f"latency-robot{rid}.json"),
                "--state-dir", str(o.out_dir / "state")]  # fmt: skip
        if o.link_delay_ms > 0:
            args += ["--link-delay-ms", f"{o.link_delay_ms:g}"]
        if o.mode == "decentralized":
            args += ["--controller", DECENTRALIZED_CONTROLLER, "--navigator", o.navigator]
        group.start(f"agent{rid}", args)
    if o.mode != "decentralized":
        # The SIP period shrinks with the time scale; so does the sequential round period.
        rate = f"{10.0 * o.time_scale:g}"
        group.start("master", ["master", "--config", str(config), "--mode", o.mode, "--rate-hz",
                               rate, "--navigator", o.navigator])  # fmt: skip


class _BenchWindow:
    """The measurement window of a benchmark run (``LaunchOptions.duration_s``).

    It opens ``settle_s`` after every robot's status first shows an accepted command (the first
    commands of a run hit first-use code paths; statuses come at 2 Hz), recording the statuses'
    counts then as the warm-up and each process's CPU ticks, and closes ``duration_s`` of wall
    time later, setting the monitor's CPU percents (of one core; children and the runner itself)
    and the window length.
    """

    def __init__(self, duration_s: float, ids: tuple[int, ...], settle_s: float = 1.0) -> None:
        self.duration_ns = int(duration_s * 1e9)
        self.settle_ns = int(settle_s * 1e9)
        self.ids = ids
        self.ready_ns: int | None = None
        self.start_ns: int | None = None
        self.ticks0: dict[str, int | None] = {}

    def update(self, group: ProcessGroup, monitor: _Monitor, now_ns: int) -> bool:
        """Open or close the window at ``now_ns`` (monotonic); True once it is closed."""
        if self.start_ns is None:
            if self.ready_ns is None and all(monitor.accepted.get(r, 0) > 0 for r in self.ids):
                self.ready_ns = now_ns
            if self.ready_ns is not None and now_ns - self.ready_ns >= self.settle_ns:
                self.start_ns = now_ns
                monitor.warmup = {rid: monitor.accepted[rid] for rid in self.ids}
                self.ticks0 = {c.name: proc_cpu_ticks(c.pid) for c in group.children}
                self.ticks0["runner"] = proc_cpu_ticks(os.getpid())
            return False
        elapsed_ns = now_ns - self.start_ns
        if elapsed_ns < self.duration_ns:
            return False
        hz = os.sysconf("SC_CLK_TCK")
        cpu: dict[str, float | None] = {}
        pids = {c.name: c.pid for c in group.children}
        pids["runner"] = os.getpid()
        for name, pid in pids.items():
            t0, t1 = self.ticks0.get(name), proc_cpu_ticks(pid)
            cpu[name] = (None if t0 is None or t1 is None
                           else round(100.0 * (t1 - t0) / hz / (elapsed_ns / 1e9), 2))  # fmt: skip
        monitor.cpu_percent = cpu
        monitor.window_s = elapsed_ns / 1e9
        return True


def _supervise(
    o: LaunchOptions, group: ProcessGroup, monitor: _Monitor, interrupted: threading.Event
) -> Outcome:
    sc = o.scenario
    # Wall-clock guard on top of the simulated limit, in case the simulator stalls.
    wall_limit = o.startup_timeout_s + 2.0 * sc.time_limit_s / o.time_scale + 10.0
    window = None
    if o.duration_s is not None:
        wall_limit = o.startup_timeout_s + o.duration_s + 10.0
        window = _BenchWindow(o.duration_s, sc.ids)
    t0 = time.monotonic()
    next_progress = t0
    rec = monitor.recorder
    for _ in range(int(wall_limit / _POLL_S) + 1):
        if interrupted.wait(_POLL_S):
            _progress_end(o)
            rec.notes.append("interrupted")
            return Outcome.INTERRUPTED
        monitor.drain()
        dead = group.dead()
        if dead:
            _progress_end(o)
            names = ", ".join(f"{c.name} (exit {c.exited()}, log {c.log_path})" for c in dead)
            rec.notes.append(f"process exited early: {names}")
            log.error("fleet run: process exited early: %s", names)
            return Outcome.FAILED
        now = time.monotonic()
        if monitor.truth_seen == 0 and now - t0 > o.startup_timeout_s:
            rec.notes.append("no ground truth from the simulator")
            return Outcome.FAILED
        if window is not None:
            if window.update(group, monitor, time.monotonic_ns()):
                _progress_end(o)
                rec.notes.append(f"benchmark duration {o.duration_s:g} s (wall) elapsed")
                return Outcome.TIMEOUT
            if window.start_ns is None and now - t0 > o.startup_timeout_s:
                _progress_end(o)
                waiting = [r for r in sc.ids if monitor.accepted.get(r, 0) == 0]
                rec.notes.append(f"robots {waiting} received no command within "
                                 f"{o.startup_timeout_s:g} s")  # fmt: skip
                return Outcome.FAILED
        elif rec.all_reached and len(monitor.goals) == len(sc.robots):
            _progress(o, monitor, now - t0)
            _progress_end(o)
            return Outcome.REACHED
        if monitor.sim_time_s >= sc.time_limit_s:
            _progress_end(o)
            rec.notes.append(f"time limit {sc.time_limit_s:g} s (simulated) reached")
            return Outcome.TIMEOUT
        if now >= next_progress:
            _progress(o, monitor, now - t0)
            next_progress = now + 1.0
    _progress_end(o)
    rec.notes.append("wall-clock limit reached")
    return Outcome.TIMEOUT


def _progress(o: LaunchOptions, monitor: _Monitor, wall_s: float) -> None:
    if not o.progress:
        return
    rec = monitor.recorder
    n_reached = sum(t.reached for t in rec.tracks.values())
    dists = " ".join(f"{rid}:{monitor.dist.get(rid, math.nan):.2f}" for rid in rec.tracks)
    sys.stderr.write(f"\r  t={monitor.sim_time_s:6.1f} s  reached {n_reached}/{len(rec.tracks)}  "
                     f"distance to goal [m] {dists}  wall {wall_s:5.1f} s   ")  # fmt: skip
    sys.stderr.flush()


def _progress_end(o: LaunchOptions) -> None:
    if o.progress:
        sys.stderr.write("\n")
        sys.stderr.flush()


def _collect_latency(
    recorder: RunRecorder, out: Path, ids, warmup: dict[int, int] | None = None
) -> None:
    """Pool the agents' latency summaries (raw samples when present) into the report.

    ``warmup`` (benchmark runs): robot id -> commands before the measurement window; those are
    left out, and the count is added to the agent's summary file as ``warmup_commands``.
    """
    lat: list[float] = []
    cyc: list[float] = []
    for rid in ids:
        path = out / f"latency-robot{rid}.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            recorder.notes.append(f"no latency summary from robot {rid}: {exc}")
            continue
        if warmup:
            data["warmup_commands"] = int(warmup.get(rid, 0))
            path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        lat += steady_samples(data, "latency")
        cyc += steady_samples(data, "cycle")
        recorder.published += int(data.get("published", 0))
        recorder.dropped_invalid += int(data.get("dropped_invalid", 0))
    recorder.latency_ms = lat
    recorder.cycle_ms = cyc
