"""``fleet bench estop``: from launching ``fleet estop`` to every agent's "e-stop ENGAGED".

One distributed run (:func:`fleet.runner.launch.run_distributed`: the run's router, ``fleet
sim``, N agents in decentralized mode, driving :func:`bench_scenario`'s lanes), and, once every
robot's link is up, K trials of each path, interleaved (the order rotates every round so that a
drifting load favours none): launch the path as a fresh process, wait until every agent has
logged "e-stop ENGAGED" for that trial (its ``--reason`` names it), release with ``fleet estop
--release``, go on. The latency of one robot in one trial is the agent's log time of that line
minus the wall-clock time just before the launch: both are this host's wall clock, the log's
to the millisecond (so each figure reads up to 1 ms low). The agents' log line is written in the
callback that stops the robot, after its stop command went to the robot link; nothing in the
product is there for the benchmark.

Paths:

- ``floor``: a bare ``python -c`` that imports zenoh, opens a client session and puts the bytes
  ``fleet estop`` puts (no argument parsing, no confirmation): what start-up costs at least;
- ``estop``: ``fleet estop --fleet F --zenoh-connect E`` (no fleet config);
- ``estop-config``: ``fleet estop --config fleet.toml`` (the run's config: what a deployment's
  operator types; the config is loaded with pydantic before the put);
- ``eager``: ``fleet estop`` with the imports it used to make before the stop forced first
  (pydantic, numpy, the message models, the router, every tool): the old import cost;
- ``old`` (with ``--old-src DIR``): ``fleet estop`` from another source tree, e.g. the one before
  this change (``git archive 1326b6e src | tar -x -C /tmp/old``, then ``--old-src /tmp/old/src``).

Outputs in ``--out`` (default ``benches/results/estop/``): ``table.txt`` (the table printed) and
``results.json`` (settings, machine, load, every trial's latencies per robot, the per-path
summary). A trial a robot missed (no line within 10 s) counts as missed, not as a latency.
"""

from __future__ import annotations

import json
import os
import platform
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from fleet.argtypes import comma_list, integer, one_of
from fleet.bench.args import add_output_options, bench_parser, runs_folder
from fleet.bench.scenarios import bench_scenario_toml
from fleet.bench.table import Column, Table
from fleet.runner.launch import HookVerdict, LaunchOptions, RunSnapshot, run_distributed
from fleet.runner.processes import ProcessGroup
from fleet.runner.report import Outcome, percentiles
from fleet.schemas import keys
from fleet.schemas.config import load_fleet_config, load_scenario
from fleet.tools.estop import estop_payload

__all__ = ["PATHS", "EstopTrials", "format_table", "main", "summarize"]

DEFAULT_OUT = Path("benches/results/estop")
PATHS = ("floor", "estop", "estop-config", "eager", "old")
_DEFAULT_PATHS = ("floor", "estop", "estop-config", "eager")
TARGET_MS = 150.0

# The floor: no fleet code at all, the same bytes on the same key.
_FLOOR = """import sys, zenoh
endpoint, key, payload = sys.argv[1], sys.argv[2], bytes.fromhex(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("connect/endpoints", '["' + endpoint + '"]')
with zenoh.open(conf) as session:
    session.put(key, payload, express=True, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.REAL_TIME)
"""
# The imports `fleet estop` made before its put until the e-stop had a module of its own.
_EAGER = """import sys
import numpy, pydantic, fleet.bus.router, fleet.bus.session, fleet.schemas.messages
import fleet.tools.cli, fleet.tools.ops
from fleet.cli import entry
entry(sys.argv[1:])
"""
_LINE = re.compile(
    r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) \S+ WARNING robot (\d+): "
    r"e-stop (ENGAGED|released) \((.*)\)$"
)
_TRIAL_TIMEOUT_S = 10.0
_SETTLE_S = 2.0
_PAUSE_S = 0.3


def _log_time_s(stamp: str) -> float:
    """A log line's ``asctime`` (local time, ms) as epoch seconds."""
    return datetime.strptime(stamp, "%Y-%m-%d %H:%M:%S,%f").timestamp()


class _LogTail:
    """New complete lines of one agent's log file since the last read."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0
        self._partial = ""

    def lines(self) -> list[str]:
        try:
            with self.path.open("r", encoding="utf-8", errors="replace") as fh:
                fh.seek(self._offset)
                text = fh.read()
                self._offset = fh.tell()
        except OSError:
            return []
        text = self._partial + text
        *done, self._partial = text.split("\n")
        return done


@dataclass
class _Release:
    tag: str
    proc: subprocess.Popen
    deadline_s: float
    released: set[int] = field(default_factory=set)


@dataclass
class _Trial:
    path: str
    tag: str
    launched_s: float
    proc: subprocess.Popen
    deadline_s: float
    engaged_s: dict[int, float] = field(default_factory=dict)


class EstopTrials:
    """A :data:`~fleet.runner.RunHook` that runs the trials once the robots are up and ends the
    run after the last one (or when the robots do not come up within ``startup_timeout_s``).

    After the run: :attr:`rows` (one per trial: path, robot id -> latency ms or None, exit code).
    """

    def __init__(
        self,
        out_dir: Path,
        fleet: str,
        ids: tuple[int, ...],
        paths: tuple[str, ...],
        trials: int,
        old_src: Path | None = None,
        startup_timeout_s: float = 60.0,
    ) -> None:
        self.out_dir = out_dir
        self.fleet = fleet
        self.ids = ids
        self.plan = [paths[(k + r) % len(paths)] for r in range(trials) for k in range(len(paths))]
        self.old_src = old_src
        self.startup_ns = int(startup_timeout_s * 1e9)
        self.rows: list[dict[str, Any]] = []
        self._first_ns: int | None = None
        self._ready_ns: int | None = None
        self._tails: dict[int, _LogTail] = {}
        self._endpoint = ""
        self._trial: _Trial | None = None
        self._release: _Release | None = None
        self._next_s = 0.0
        self._logs = out_dir / "estop-logs"

    def __call__(self, group: ProcessGroup, snap: RunSnapshot) -> HookVerdict:
        now_ns = snap.wall_ns
        if self._first_ns is None:
            self._first_ns = now_ns
        if self._ready_ns is None:
            up = all(
                rid in snap.statuses
                and snap.statuses[rid].link_up
                and not snap.statuses[rid].estopped
                for rid in self.ids
            )
            if up:
                self._ready_ns = now_ns
                self._start(group)
            elif now_ns - self._first_ns > self.startup_ns:
                return HookVerdict(stop=Outcome.FAILED, note="the robots did not come up")
            return HookVerdict()
        if now_ns - self._ready_ns < _SETTLE_S * 1e9:
            return HookVerdict()
        lines = [(rid, line) for rid, tail in self._tails.items() for line in tail.lines()]
        self._step(lines)
        if len(self.rows) == len(self.plan) and self._trial is None and self._release is None:
            return HookVerdict(stop=Outcome.TIMEOUT, note=f"{len(self.rows)} e-stop trials done")
        return HookVerdict()

    def _start(self, group: ProcessGroup) -> None:
        config = load_fleet_config(self.out_dir / "fleet.toml")
        self._endpoint = config.zenoh.connect[0]
        self._tails = {
            int(c.name.removeprefix("agent")): _LogTail(c.log_path)
            for c in group.children
            if c.name.startswith("agent")
        }
        self._logs.mkdir(parents=True, exist_ok=True)

    def _argv(self, path: str, tag: str) -> tuple[list[str], dict[str, str]]:
        """The command line of ``path`` for the trial ``tag``, and its extra environment."""
        flags = ["--fleet", self.fleet, "--zenoh-connect", self._endpoint, "--reason", tag]
        if path == "floor":
            payload = estop_payload(True, time.time_ns(), tag).hex()
            return [
                sys.executable,
                "-c",
                _FLOOR,
                self._endpoint,
                keys.estop(self.fleet),
                payload,
            ], {}
        if path == "estop-config":
            config = str(self.out_dir / "fleet.toml")
            return [
                sys.executable,
                "-m",
                "fleet.cli",
                "estop",
                "--config",
                config,
                "--reason",
                tag,
            ], {}
        if path == "eager":
            return [sys.executable, "-c", _EAGER, "estop", *flags], {}
        if path == "old":
            return [sys.executable, "-m", "fleet.cli", "estop", *flags], {
                "PYTHONPATH": str(self.old_src)
            }
        return [sys.executable, "-m", "fleet.cli", "estop", *flags], {}

    def _spawn(self, argv: list[str], env: dict[str, str], name: str) -> subprocess.Popen:
        with (self._logs / f"{name}.log").open("wb") as out:
            return subprocess.Popen(
                argv,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env={**os.environ, **env},
            )

    def _step(self, lines: list[tuple[int, str]]) -> None:
        """Advance the current trial or release by what the agents logged."""
        now_s = time.time()
        events = []
        for _rid, line in lines:
            m = _LINE.match(line.rstrip("\r"))
            if m is not None:
                events.append((int(m.group(2)), m.group(3), m.group(4), _log_time_s(m.group(1))))
        if self._trial is not None:
            self._engaging(self._trial, events, now_s)
        elif self._release is not None:
            self._releasing(self._release, events, now_s)
        elif len(self.rows) < len(self.plan) and now_s >= self._next_s:
            k = len(self.rows)
            path = self.plan[k]
            tag = f"bench-{path}-{k}"
            argv, env = self._argv(path, tag)
            launched_s = time.time()
            proc = self._spawn(argv, env, tag)
            self._trial = _Trial(path, tag, launched_s, proc, launched_s + _TRIAL_TIMEOUT_S)

    def _engaging(self, t: _Trial, events: list[tuple[int, str, str, float]], now_s: float) -> None:
        for rid, what, reason, at_s in events:
            if what == "ENGAGED" and reason == t.tag:
                t.engaged_s.setdefault(rid, at_s)
        exited = t.proc.poll() is not None
        if not ((exited and len(t.engaged_s) == len(self.ids)) or now_s > t.deadline_s):
            return
        if not exited:
            t.proc.kill()
        code = t.proc.wait(timeout=5.0)
        self.rows.append(
            {
                "path": t.path,
                "trial": len(self.rows),
                "exit_code": code,
                "latency_ms": {
                    str(rid): (
                        round((t.engaged_s[rid] - t.launched_s) * 1e3, 1)
                        if rid in t.engaged_s
                        else None
                    )
                    for rid in self.ids
                },
            }
        )
        self._trial = None
        tag = f"bench-release-{len(self.rows) - 1}"
        argv, env = self._argv("estop", tag)
        proc = self._spawn([*argv, "--release"], env, tag)
        self._release = _Release(tag, proc, now_s + _TRIAL_TIMEOUT_S)

    def _releasing(
        self, r: _Release, events: list[tuple[int, str, str, float]], now_s: float
    ) -> None:
        r.released.update(
            rid for rid, what, reason, _ in events if what == "released" and reason == r.tag
        )
        exited = r.proc.poll() is not None
        if not ((exited and r.released >= set(self.ids)) or now_s > r.deadline_s):
            return
        if not exited:
            r.proc.kill()
        r.proc.wait(timeout=5.0)
        self._release = None
        self._next_s = now_s + _PAUSE_S


def summarize(rows: list[dict[str, Any]], paths: tuple[str, ...]) -> list[dict[str, Any]]:
    """Per path: trials, robot figures pooled (p50, p99, max ms), misses, non-zero exits."""
    out = []
    for path in paths:
        mine = [r for r in rows if r["path"] == path]
        values = [v for r in mine for v in r["latency_ms"].values() if v is not None]
        missed = sum(1 for r in mine for v in r["latency_ms"].values() if v is None)
        slowest = [
            max(r["latency_ms"].values())
            for r in mine
            if all(v is not None for v in r["latency_ms"].values())
        ]
        out.append(
            {
                "path": path,
                "trials": len(mine),
                "latency_ms": percentiles(values) if values else None,
                "slowest_robot_p50_ms": percentiles(slowest)["p50"] if slowest else None,
                "missed": missed,
                "failed_exits": sum(1 for r in mine if r["exit_code"] != 0),
            }
        )
    return out


ESTOP_TABLE = Table(
    [
        Column("path", 14, "<"),
        Column("trials", 7, before=""),
        *(Column(h, 9, fmt=".1f", before="") for h in ("p50", "p99", "max")),
        Column("slowest p50", 13, fmt=".1f", before=""),
        Column("missed", 8, before=""),
        Column("exit!=0", 9, before=""),
    ]
)


def format_table(summary: list[dict[str, Any]], robots: int, load: tuple[float, float]) -> str:
    """The summary as a text table, the floor first."""
    title = (
        f"fleet bench estop: launch -> agent's 'e-stop ENGAGED' log line, {robots} agents, "
        f"ms (1-min load {load[0]:.2f} -> {load[1]:.2f}; target {TARGET_MS:g} ms on an idle box)"
    )
    rows = []
    for s in summary:
        lat = s["latency_ms"] or {}
        rows.append(
            [
                s["path"],
                s["trials"],
                lat.get("p50"),
                lat.get("p99"),
                lat.get("max"),
                s["slowest_robot_p50_ms"],
                s["missed"],
                s["failed_exits"],
            ]
        )
    return title + "\n" + ESTOP_TABLE.text(rows)


def main(argv: list[str] | None = None) -> int:
    """``fleet bench estop``; returns 0, or 1 when a trial missed a robot or the run failed."""
    p = bench_parser("estop", __doc__)
    p.add_argument(
        "--robots", type=integer(ge=2, le=48), default=3, metavar="N", help="agents (default 3)"
    )
    p.add_argument(
        "--trials",
        type=integer(ge=1, le=10_000),
        default=20,
        metavar="K",
        help="trials per path (default 20)",
    )
    p.add_argument(
        "--paths",
        type=comma_list(one_of(PATHS)),
        default=_DEFAULT_PATHS,
        metavar="PATH,...",
        help=f"paths to time, of {','.join(PATHS)} (default {','.join(_DEFAULT_PATHS)}; "
        "old needs --old-src)",
    )
    p.add_argument(
        "--old-src",
        type=Path,
        default=None,
        metavar="DIR",
        help="a source folder (holding fleet/) whose fleet estop is the 'old' path; adds it",
    )
    add_output_options(
        p,
        out_default=DEFAULT_OUT,
        out_help=f"results folder (default {DEFAULT_OUT})",
        keep_runs="logs of the run and of every launched process",
    )
    args = p.parse_args(argv)
    paths = tuple(dict.fromkeys(args.paths))
    if args.old_src is not None:
        if not (args.old_src / "fleet" / "cli.py").is_file():
            p.error(f"--old-src {args.old_src}: no fleet/cli.py there")
        paths = tuple(dict.fromkeys((*paths, "old")))
    elif "old" in paths:
        p.error("the old path needs --old-src DIR")
    with runs_folder(args.keep_runs, "estop") as runs_dir:
        result, hook, load = _run(runs_dir / "run", args.robots, paths, args.trials, args.old_src)
    summary = summarize(hook.rows, paths)
    table = format_table(summary, args.robots, load)
    doc = {
        "bench": "estop",
        "robots": args.robots,
        "trials_per_path": args.trials,
        "paths": list(paths),
        "target_ms": TARGET_MS,
        "outcome": str(result.outcome),
        "notes": result.report.get("notes", []),
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
        },
        "load_average_1min": list(load),
        "summary": summary,
        "trials": hook.rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.txt").write_text(table + "\n", encoding="utf-8")
    (args.out / "results.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(doc) if args.json else table)
    complete = len(hook.rows) == len(hook.plan)
    ok = complete and all(s["missed"] == 0 and s["failed_exits"] == 0 for s in summary)
    return 0 if ok else 1


def _run(
    run_dir: Path, n: int, paths: tuple[str, ...], trials: int, old_src: Path | None
) -> tuple[Any, EstopTrials, tuple[float, float]]:
    """The run with its trials; (its result, the hook with the rows, 1-min load before/after)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = run_dir / "scenario.toml"
    scenario_path.write_text(bench_scenario_toml(n), encoding="utf-8")
    scenario = load_scenario(str(scenario_path))
    fleet = f"estop{os.getpid()}"
    hook = EstopTrials(run_dir, fleet, scenario.ids, paths, trials, old_src)
    load0 = os.getloadavg()[0]
    print(f"fleet bench estop: {n} agents, {trials} trials of {', '.join(paths)}", file=sys.stderr)
    result = run_distributed(
        LaunchOptions(
            scenario_ref=str(scenario_path),
            scenario=scenario,
            mode="decentralized",
            out_dir=run_dir,
            progress=False,
            stop_on_goals=False,
            wall_limit_s=90.0 + trials * len(paths) * 2 * _TRIAL_TIMEOUT_S,
            hook=hook,
            fleet=fleet,
        )
    )
    return result, hook, (round(load0, 2), round(os.getloadavg()[0], 2))
