"""``fleet bench latency``: sense-to-command latency and cycle time, sequential vs centralized vs
decentralized, against the number of robots and an emulated uplink delay.

Every combination mode x N x link delay is one real distributed run (:func:`run_distributed`):
``fleet sim``, one ``fleet agent`` per robot and, except in decentralized mode, ``fleet master``,
as separate processes on loopback Zenoh, at time scale 1, on :func:`bench_scenario` (N robots in
a row, cycle graph, no obstacles, driving for well over the run). The figures are those of
docs/design.md ("Timing and latency"), measured by the agents on their own monotonic clock:

- sense-to-command latency = command receipt - SIP arrival (``stamp_ns``) of the sample it
  answers; with ``--link-delay-ms D`` every agent's outgoing Zenoh traffic (pose, sonar, status,
  consensus states, goals, ``state`` replies) leaves D ms late (:mod:`fleet.agent.process`), so
  a master's commands include D; a decentralized agent's own commands do not;
- cycle time = interval between successive commands reaching a robot;
- decentralized only: neighbour information age = now - the sender's stamp of each neighbour's
  newest consensus state, per command (online style; one host, so one monotonic clock); the age
  since arrival (no clock sync needed, link delay excluded) is reported beside it.

A run's measurement window opens once every robot has accepted a command (start-up is left out:
the commands before it are dropped from the agents' raw windows) and lasts ``--duration-s`` of
wall time. CPU percent (of one core) of each process over the window comes from
``/proc/<pid>/stat`` (utime + stime). Percentiles pool every robot's values.

Outputs in ``--out`` (default ``benches/results/latency/``): ``results.json`` (the list of rows),
``summary.json`` (machine, settings, targets, rows), ``latency_vs_robots.png`` and
``cycle_vs_robots.png`` (p50 solid, p99 dotted, log scales). The runs' own folders (logs,
reports) go to a temporary folder that is removed afterwards, unless ``--keep-runs DIR``.

Cost of security (``--secure``): every cell mode x N x delay is run plain and secured (mutual TLS
and the generated access control on every link, ``LaunchOptions.secure``) back to back,
``--repeat K`` times, the order alternating (plain first in even repetitions, secured first in
odd ones) so that a load drifting over the sweep does not favour either. Each cell's row holds,
for plain and secured, the median over its K runs of the runs' p50 and p99 sense-to-command
latency, the paired differences secured - plain of p50 (and p99) per repetition with their
median, the 1-minute load averages seen, and the runs' own rows (``runs``). ``results.json`` is
then the list of cell rows, ``summary.json`` adds the target (TLS + ACL add <= 1 ms at p50, N =
3, no delay) and ``security_cost.png`` shows every run's p50 and p99.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fleet.argtypes import LINK_DELAY_MS, comma_list, integer, number, one_of
from fleet.bench.args import add_output_options, bench_parser, runs_folder
from fleet.bench.scenarios import ConsensusStyle, bench_scenario_toml
from fleet.bench.table import GROUP, Column, Rest, Table
from fleet.bench.window import run_windowed, steady_samples
from fleet.runner.launch import LaunchOptions
from fleet.runner.report import Outcome, percentiles
from fleet.schemas.config import load_scenario

__all__ = [
    "BenchRun",
    "Sweep",
    "compare_security",
    "evaluate_security",
    "evaluate_targets",
    "format_security_table",
    "format_table",
    "main",
    "run_one",
    "run_secure_sweep",
    "run_sweep",
]

MODES = ("sequential", "centralized", "decentralized")
DEFAULT_OUT = Path("benches/results/latency")
PAPER_MS_PER_ROBOT = 200.0
# Targets (2-core machine): centralized p99 latency at N=3 and N=24 without injected delay (ms);
# decentralized latency independent of N (p50 at the largest N / p50 at the smallest <= 2);
# with 50 ms injected delay, sequential / centralized cycle p50 at N=12 >= 8.
CENTRALIZED_P99_MS = {3: 5.0, 24: 20.0}
DECENTRALIZED_SPREAD = 2.0
SEQ_CENTRAL_RATIO = 8.0
RATIO_N = 12
RATIO_DELAY_MS = 50.0
# Speed and scale targets (issue 21): ms at N=3 without delay; at the largest N, the cycle and
# latency p99 (ms), the neighbour age p99 (ms); every agent's CPU (% of one core at 10 Hz).
SMALL_N = 3
SMALL_TARGETS_MS = (("centralized", "p50", 1.0), ("centralized", "p99", 2.0))
SMALL_DECENTRAL_P50_MS = 0.7
SCALE_N = 48
SCALE_CYCLE_P99_MS = 120.0
SCALE_LATENCY_P99_MS = 20.0
SCALE_AGE_P99_MS = 300.0
AGENT_CPU_PERCENT = 1.5
# Cost of security target: TLS + ACL add at most this much to the p50 latency (ms) at N robots.
SECURE_ADDED_P50_MS = 1.0
SECURE_N = 3


@dataclass(frozen=True)
class BenchRun:
    """Settings of one run: mode, robot count, link delay (ms), duration (s of wall time), and
    whether its links are secured (mutual TLS + access control)."""

    mode: str
    robots: int
    link_delay_ms: float
    duration_s: float
    secure: bool = False

    @property
    def name(self) -> str:
        """Folder name of the run."""
        return f"{self.mode}-n{self.robots}-d{self.link_delay_ms:g}" + (
            "-secure" if self.secure else ""
        )


def _agent_files(run_dir: Path, ids: Sequence[int]) -> dict[int, dict[str, Any]]:
    files: dict[int, dict[str, Any]] = {}
    for rid in ids:
        try:
            files[rid] = json.loads(
                (run_dir / f"latency-robot{rid}.json").read_text(encoding="utf-8")
            )
        except (OSError, ValueError):
            continue
    return files


def _raw(data: dict[str, Any], key: str) -> list[float]:
    raw = data.get(key)
    return [float(v) for v in raw] if isinstance(raw, list) else []


@dataclass
class _Pooled:
    """Every robot's steady samples pooled (ms), and one summary per robot."""

    latency: list[float] = dataclasses.field(default_factory=list)
    cycle: list[float] = dataclasses.field(default_factory=list)
    age: list[float] = dataclasses.field(default_factory=list)
    arrival: list[float] = dataclasses.field(default_factory=list)
    per_robot: list[dict[str, Any]] = dataclasses.field(default_factory=list)


def _pool(files: dict[int, dict[str, Any]], rep: dict[str, Any], ids: Sequence[int]) -> _Pooled:
    """The agents' latency files pooled, each robot's warm-up commands left out."""
    cpu, warmup = rep["cpu_percent"], rep["warmup_commands"]
    pooled = _Pooled()
    for rid in ids:
        data = files.get(rid)
        if data is None:
            continue
        warm = int(warmup.get(str(rid), 0))
        lat_r = steady_samples(data, "latency", warm)
        cyc_r = steady_samples(data, "cycle", warm)
        pooled.latency += lat_r
        pooled.cycle += cyc_r
        pooled.age += _raw(data, "neighbour_age_samples_ms")
        pooled.arrival += _raw(data, "neighbour_arrival_age_samples_ms")
        pooled.per_robot.append(
            {
                "id": rid,
                "commands": len(lat_r),
                "latency_ms": percentiles(lat_r),
                "cycle_ms": percentiles(cyc_r),
                "cpu_percent": cpu.get(f"agent{rid}"),
            }
        )
    return pooled


def run_one(run: BenchRun, run_dir: Path, style: ConsensusStyle = "online") -> dict[str, Any]:
    """One run and its row (see the module docstring); never raises for a failed run.

    A run that fails (outcome ``failed``, or no samples) gives a row with ``ok`` false and null
    figures, with the run's notes.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()[0]
    scenario_path = run_dir / "scenario.toml"
    scenario_path.write_text(bench_scenario_toml(run.robots, style=style), encoding="utf-8")
    scenario = load_scenario(str(scenario_path))
    result = run_windowed(
        LaunchOptions(
            scenario_ref=str(scenario_path),
            scenario=scenario,
            mode=run.mode,
            out_dir=run_dir,
            consensus=style,
            progress=False,
            link_delay_ms=run.link_delay_ms,
            secure=run.secure,
        ),
        run.duration_s,
    )
    rep = result.report
    files = _agent_files(run_dir, scenario.ids)
    pooled = _pool(files, rep, scenario.ids)
    cpu = rep["cpu_percent"]
    agent_cpu = [v for k, v in cpu.items() if k.startswith("agent") and v is not None]
    ok = result.outcome is not Outcome.FAILED and bool(pooled.latency) and len(files) == run.robots
    decentral = run.mode == "decentralized"
    window_s = rep.get("measured_wall_s")
    notes = list(rep.get("notes", []))
    if decentral and not pooled.age:
        notes.append(f"{style} style: no neighbour information used while driving (age 0)")
    return {
        "mode": run.mode,
        "robots": run.robots,
        "link_delay_ms": run.link_delay_ms,
        "ok": ok,
        "outcome": rep.get("outcome"),
        "consensus": style,
        "measured_wall_s": rep.get("measured_wall_s"),
        "run_wall_s": rep.get("wall_s"),
        "commands": len(pooled.latency),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "latency_ms": percentiles(pooled.latency) if ok else None,
        "cycle_ms": percentiles(pooled.cycle) if ok else None,
        "neighbour_age_ms": percentiles(pooled.age) if ok and decentral else None,
        "neighbour_age_since_arrival_ms": percentiles(pooled.arrival) if ok and decentral else None,
        "cpu_percent_per_agent": {
            # A decentralized agent runs the pipeline; any other only relays (SIPs out,
            # commands in).
            "role": "pipeline" if decentral else "relay",
            "mean": round(float(np.mean(agent_cpu)), 2) if agent_cpu else None,
            "max": round(float(np.max(agent_cpu)), 2) if agent_cpu else None,
        },
        "master_cpu_ms_per_robot_step": master_ms_per_step(
            cpu.get("master"), window_s, len(pooled.latency)
        ),
        "cpu_percent": cpu,
        "per_robot": pooled.per_robot,
        "notes": notes,
    }


def master_ms_per_step(
    cpu_percent: float | None, window_s: float | None, commands: int
) -> float | None:
    """The master's CPU (ms of one core) per robot-step: its CPU over the window over the
    commands the agents accepted in it (one per robot-step); None without a master."""
    if cpu_percent is None or not window_s or commands <= 0:
        return None
    return round(cpu_percent / 100.0 * window_s * 1e3 / commands, 4)


@dataclass(frozen=True)
class Sweep:
    """What a sweep runs: every delay x N x mode (in that nesting), each for ``duration_s`` s
    of wall time, in the consensus ``style``."""

    modes: Sequence[str]
    robots: Sequence[int]
    delays_ms: Sequence[float]
    duration_s: float
    style: ConsensusStyle = "online"

    def cells(self) -> list[tuple[str, int, float]]:
        """(mode, N, delay) of every cell, in the sweep's order."""
        return [(m, n, d) for d in self.delays_ms for n in self.robots for m in self.modes]


def _progress(run: BenchRun, repeat: int | None, row: dict[str, Any], total_s: float) -> str:
    """The stderr line after a run (``repeat``: its repetition in a secure sweep)."""
    cell = f"{run.mode} N={run.robots} delay={run.link_delay_ms:g} ms"
    lat, cyc = row["latency_ms"], row["cycle_ms"]
    if repeat is None:
        figs = (
            f"latency p50 {lat['p50']:.2f} p99 {lat['p99']:.2f} ms, cycle p50 {cyc['p50']:.1f} ms"
            if row["ok"]
            else f"FAILED: {row['notes']}"
        )
        return f"{cell}: {figs} (run {row['run_wall_s']:.1f} s, total {total_s:.0f} s)"
    figs = (
        f"latency p50 {lat['p50']:.3f} p99 {lat['p99']:.3f} ms"
        if row["ok"]
        else f"FAILED: {row['notes']}"
    )
    kind = "secure" if run.secure else "plain "
    return (
        f"{cell} rep {repeat} {kind}: {figs} (load {row['load_average_1min']}, total "
        f"{total_s:.0f} s)"
    )


def _run_plan(
    plan: Sequence[tuple[BenchRun, int | None]], runs_dir: Path, style: ConsensusStyle, log: bool
) -> list[dict[str, Any]]:
    """Each (run, repetition or None) of ``plan`` and its row; stops after an interrupted run.

    A repetition k adds ``secure`` and ``repeat`` to the row and ``-r<k>`` to the folder name.
    """
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    for i, (run, k) in enumerate(plan, 1):
        row = run_one(run, runs_dir / (run.name if k is None else f"{run.name}-r{k}"), style=style)
        if k is not None:
            row["secure"] = run.secure
            row["repeat"] = k
        rows.append(row)
        if log:
            line = _progress(run, k, row, time.monotonic() - t0)
            print(f"[{i}/{len(plan)}] {line}", file=sys.stderr, flush=True)
        if row["outcome"] == str(Outcome.INTERRUPTED):
            print("fleet bench latency: interrupted; rows so far are kept", file=sys.stderr)
            break
    return rows


def run_sweep(sweep: Sweep, runs_dir: Path, log: bool = True) -> list[dict[str, Any]]:
    """Every cell of ``sweep`` once, one row each; stops after an interrupted run.

    SIGINT/SIGTERM during a run ends that run (the runner catches them); the sweep then returns
    the rows so far.
    """
    plan = [(BenchRun(m, n, d, sweep.duration_s), None) for m, n, d in sweep.cells()]
    return _run_plan(plan, runs_dir, sweep.style, log)


def run_secure_sweep(
    sweep: Sweep, runs_dir: Path, repeat: int = 1, log: bool = True
) -> list[dict[str, Any]]:
    """Every cell of ``sweep``, ``repeat`` times, plain and secured back to back.

    Repetition k runs plain then secured when k is even, secured then plain when it is odd. Each
    row is :func:`run_one`'s with ``secure`` and ``repeat`` (k) added; the folders are
    ``<run name>-r<k>``. Stops after an interrupted run, returning the rows so far.
    """
    plan: list[tuple[BenchRun, int | None]] = []
    for m, n, d in sweep.cells():
        for k in range(repeat):
            order = (False, True) if k % 2 == 0 else (True, False)
            plan += [(BenchRun(m, n, d, sweep.duration_s, secure=sec), k) for sec in order]
    return _run_plan(plan, runs_dir, sweep.style, log)


def _median(values: Sequence[float]) -> float | None:
    return round(float(np.median(values)), 4) if len(values) else None


def _side(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Plain or secured side of a cell: medians over its ok runs of their p50 and p99 (ms)."""
    ok = [r for r in runs if r["ok"]]
    p50 = [r["latency_ms"]["p50"] for r in ok]
    p99 = [r["latency_ms"]["p99"] for r in ok]
    return {
        "runs": len(runs),
        "ok_runs": len(ok),
        "latency_p50_ms": _median(p50),
        "latency_p99_ms": _median(p99),
        "latency_p50_ms_runs": p50,
        "latency_p99_ms_runs": p99,
        "cycle_p50_ms": _median([r["cycle_ms"]["p50"] for r in ok]),
        "commands": sum(r["commands"] for r in ok),
    }


def compare_security(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per cell (mode, N, delay, in first-seen order) from :func:`run_secure_sweep`'s
    rows: both sides (:func:`_side`), the paired differences secured - plain per repetition
    (``added_p50_ms_pairs``, ``added_p99_ms_pairs``, ms) and their medians, the load averages
    (1 min) seen before and after the cell's runs, and the runs' rows. ``ok``: every run ok."""
    cells: dict[tuple[str, int, float], list[dict[str, Any]]] = {}
    for r in rows:
        cells.setdefault((r["mode"], r["robots"], r["link_delay_ms"]), []).append(r)
    out = []
    for (mode, n, delay), runs in cells.items():
        by_rep: dict[int, dict[bool, dict[str, Any]]] = {}
        for r in runs:
            by_rep.setdefault(r["repeat"], {})[r["secure"]] = r
        d50, d99 = [], []
        for k in sorted(by_rep):
            pair = by_rep[k]
            if pair.get(False, {}).get("ok") and pair.get(True, {}).get("ok"):
                plain, sec = pair[False]["latency_ms"], pair[True]["latency_ms"]
                d50.append(round(sec["p50"] - plain["p50"], 4))
                d99.append(round(sec["p99"] - plain["p99"], 4))
        loads = [v for r in runs for v in r["load_average_1min"]]
        out.append(
            {
                "mode": mode,
                "robots": n,
                "link_delay_ms": delay,
                "ok": bool(d50) and all(r["ok"] for r in runs),
                "pairs": len(d50),
                "plain": _side([r for r in runs if not r["secure"]]),
                "secure": _side([r for r in runs if r["secure"]]),
                "added_p50_ms": _median(d50),
                "added_p99_ms": _median(d99),
                "added_p50_ms_pairs": d50,
                "added_p99_ms_pairs": d99,
                "load_average_1min": {"min": min(loads), "max": max(loads)} if loads else None,
                "notes": [
                    f"{'secure' if r['secure'] else 'plain'} rep {r['repeat']}: {note}"
                    for r in runs
                    if not r["ok"]
                    for note in r["notes"]
                ],
                "runs": list(runs),
            }
        )
    return out


def evaluate_security(cells: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The cost-of-security target for every ok cell at N = :data:`SECURE_N` without delay: the
    median paired p50 difference <= :data:`SECURE_ADDED_P50_MS`. ``within_noise``: the paired
    differences have both signs (or are all 0), so the cost is below what the runs resolve
    (None with one pair)."""
    out = []
    for c in cells:
        if not (c["ok"] and c["robots"] == SECURE_N and c["link_delay_ms"] == 0.0):
            continue
        pairs = c["added_p50_ms_pairs"]
        noise = None if len(pairs) < 2 else min(pairs) <= 0.0 <= max(pairs)
        out.append(
            {
                "target": f"TLS + ACL add <= {SECURE_ADDED_P50_MS:g} ms at p50, "
                f"{c['mode']} N={SECURE_N}, no delay",
                "value_ms": c["added_p50_ms"],
                "pairs_ms": pairs,
                "within_noise": noise,
                "met": c["added_p50_ms"] <= SECURE_ADDED_P50_MS,
            }
        )
    return out


# The first cells of every latency table: mode, robot count, injected delay.
_RUN_COLUMNS = (
    Column("mode", 13, "<"),
    Column("N", 3),
    Column("delay", 5, fmt="g"),
)
SECURITY_TABLE = Table(
    [
        *_RUN_COLUMNS,
        Column("plain p50", 9, fmt=".3f", before=GROUP),
        Column("p99", 7, fmt=".2f"),
        Column("secure p50", 10, fmt=".3f", before=GROUP),
        Column("p99", 7, fmt=".2f"),
        Column("added p50", 9, fmt="+.3f", before=GROUP),
        Column("range", 15),
        Column("p99", 7, fmt="+.2f"),
        Column("pairs", 5, before=GROUP),
        Column("load", 9),
    ]
)


def _failed(row: dict[str, Any]) -> list[object]:
    """A failed run's (or cell's) line: its first cells, then why."""
    return [
        row["mode"],
        row["robots"],
        row["link_delay_ms"],
        Rest("failed: " + "; ".join(row["notes"])[:80]),
    ]


def _security_cells(c: dict[str, Any]) -> list[object]:
    if not c["ok"]:
        return _failed(c)
    pl, se, pairs = c["plain"], c["secure"], c["added_p50_ms_pairs"]
    load = c["load_average_1min"]
    return [
        c["mode"],
        c["robots"],
        c["link_delay_ms"],
        pl["latency_p50_ms"],
        pl["latency_p99_ms"],
        se["latency_p50_ms"],
        se["latency_p99_ms"],
        c["added_p50_ms"],
        f"{min(pairs):+.3f}..{max(pairs):+.3f}",
        c["added_p99_ms"],
        c["pairs"],
        f"{load['min']:.1f}-{load['max']:.1f}",
    ]


def format_security_table(cells: Sequence[dict[str, Any]]) -> str:
    """One line per cell: plain and secured p50 / p99 (medians over runs), the added p50 and p99
    (median paired difference) with the paired p50 differences' range, the load seen."""
    return SECURITY_TABLE.text(
        (_security_cells(c) for c in cells),
        notes=[
            "(ms, medians over the repetitions; added = secured - plain, paired per "
            "repetition; range = of the paired p50 differences; load = 1-min load average)"
        ],
    )


def _find(rows: Sequence[dict[str, Any]], mode: str, n: int, delay: float) -> dict | None:
    for r in rows:
        if r["mode"] == mode and r["robots"] == n and r["link_delay_ms"] == delay and r["ok"]:
            return r
    return None


def _target(name: str, value: float, limit: float) -> dict[str, Any]:
    """A target at most ``limit``: its name, measured value, met."""
    return {"target": f"{name} <= {limit:g}", "value": round(value, 3), "met": value <= limit}


def evaluate_scale_targets(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 21's targets these rows decide (no delay): latency at N=3, the cycle, latency and
    neighbour age at N=48 in both modes, and each run's mean CPU per agent."""
    out: list[dict[str, Any]] = []
    small = _find(rows, "centralized", SMALL_N, 0.0)
    for mode, q, limit in SMALL_TARGETS_MS:
        if small is not None:
            v = small["latency_ms"][q]
            out.append(_target(f"{mode} latency {q} at N={SMALL_N} (ms)", v, limit))
    dec = _find(rows, "decentralized", SMALL_N, 0.0)
    if dec is not None:
        v = dec["latency_ms"]["p50"]
        out.append(
            _target(f"decentralized latency p50 at N={SMALL_N} (ms)", v, SMALL_DECENTRAL_P50_MS)
        )
    for mode in ("centralized", "decentralized"):
        r = _find(rows, mode, SCALE_N, 0.0)
        if r is None:
            continue
        out.append(
            _target(
                f"{mode} cycle p99 at N={SCALE_N} (ms)", r["cycle_ms"]["p99"], SCALE_CYCLE_P99_MS
            )
        )
        out.append(
            _target(
                f"{mode} latency p99 at N={SCALE_N} (ms)",
                r["latency_ms"]["p99"],
                SCALE_LATENCY_P99_MS,
            )
        )
        if r["neighbour_age_ms"] is not None:
            out.append(
                _target(
                    f"neighbour age p99 at N={SCALE_N} (ms)",
                    r["neighbour_age_ms"]["p99"],
                    SCALE_AGE_P99_MS,
                )
            )
    for r in rows:
        cpu = r["cpu_percent_per_agent"] if r["ok"] and r["link_delay_ms"] == 0.0 else {}
        if cpu.get("mean") is not None:
            name = f"CPU per agent ({cpu.get('role', 'agent')}), {r['mode']} N={r['robots']} (%)"
            out.append(_target(name, cpu["mean"], AGENT_CPU_PERCENT))
    return out


def evaluate_targets(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's targets that these rows can decide: name, measured value, limit, met
    (:func:`evaluate_scale_targets` after the earlier ones)."""
    out: list[dict[str, Any]] = []
    for n, limit in CENTRALIZED_P99_MS.items():
        r = _find(rows, "centralized", n, 0.0)
        if r is not None:
            v = r["latency_ms"]["p99"]
            out.append(
                {
                    "target": f"centralized p99 latency at N={n}, no delay <= {limit:g} ms",
                    "value_ms": v,
                    "met": v <= limit,
                }
            )
    dec = sorted(
        (r for r in rows if r["mode"] == "decentralized" and r["ok"] and r["link_delay_ms"] == 0.0),
        key=lambda r: r["robots"],
    )
    if len(dec) >= 2:
        lo, hi = dec[0], dec[-1]
        spread = hi["latency_ms"]["p50"] / max(lo["latency_ms"]["p50"], 1e-6)
        out.append(
            {
                "target": f"decentralized latency independent of N: p50 at N={hi['robots']} / "
                f"p50 at N={lo['robots']} <= {DECENTRALIZED_SPREAD:g}",
                "value": round(spread, 3),
                "p50_ms_by_n": {r["robots"]: r["latency_ms"]["p50"] for r in dec},
                "p99_ms_by_n": {r["robots"]: r["latency_ms"]["p99"] for r in dec},
                "met": spread <= DECENTRALIZED_SPREAD,
            }
        )
    seq = _find(rows, "sequential", RATIO_N, RATIO_DELAY_MS)
    cen = _find(rows, "centralized", RATIO_N, RATIO_DELAY_MS)
    if seq is not None and cen is not None:
        ratio = seq["cycle_ms"]["p50"] / max(cen["cycle_ms"]["p50"], 1e-6)
        out.append(
            {
                "target": f"sequential / centralized cycle p50 at N={RATIO_N}, "
                f"{RATIO_DELAY_MS:g} ms delay >= {SEQ_CENTRAL_RATIO:g}",
                "value": round(ratio, 3),
                "met": ratio >= SEQ_CENTRAL_RATIO,
            }
        )
    for delay in sorted({r["link_delay_ms"] for r in rows}):
        pts = sorted(
            (r["robots"], r["cycle_ms"]["p50"])
            for r in rows
            if r["mode"] == "sequential" and r["ok"] and r["link_delay_ms"] == delay
        )
        if len(pts) >= 2:
            n = np.array([p[0] for p in pts], dtype=float)
            c = np.array([p[1] for p in pts], dtype=float)
            slope, icpt = np.polyfit(n, c, 1)
            resid = c - (slope * n + icpt)
            r2 = 1.0 - float(resid @ resid) / max(float(((c - c.mean()) ** 2).sum()), 1e-12)
            out.append(
                {
                    "fit": f"sequential cycle p50 vs N at {delay:g} ms delay",
                    "ms_per_robot": round(float(slope), 3),
                    "intercept_ms": round(float(icpt), 3),
                    "r2": round(r2, 4),
                }
            )
    return out + evaluate_scale_targets(rows)


LATENCY_TABLE = Table(
    [
        *_RUN_COLUMNS,
        Column("lat p50", 8, fmt=".2f", before=GROUP),
        Column("p99", 8, fmt=".2f"),
        Column("max", 8, fmt=".2f"),
        Column("cyc p50", 8, fmt=".1f", before=GROUP),
        Column("p99", 8, fmt=".1f"),
        Column("max", 8, fmt=".1f"),
        Column("nbr age p50", 11, fmt=".1f", before=GROUP),
        Column("p99", 7, fmt=".1f"),
        Column("cpu relay", 9, fmt=".2f", before=GROUP),
        Column("pipeline", 8, fmt=".2f"),
        Column("master", 6, fmt=".1f"),
        Column("ms/step", 7, fmt=".3f"),
    ]
)


def _latency_cells(r: dict[str, Any]) -> list[object]:
    if not r["ok"]:
        return _failed(r)
    lat, cyc, age = r["latency_ms"], r["cycle_ms"], r["neighbour_age_ms"] or {}
    return [
        r["mode"],
        r["robots"],
        r["link_delay_ms"],
        *(lat[k] for k in ("p50", "p99", "max")),
        *(cyc[k] for k in ("p50", "p99", "max")),
        age.get("p50"),
        age.get("p99"),
        *_cpu_by_role(r["cpu_percent_per_agent"]),
        r["cpu_percent"].get("master"),
        r.get("master_cpu_ms_per_robot_step"),
    ]


def _cpu_by_role(cpu: dict[str, Any]) -> tuple[float | None, float | None]:
    """(relay, pipeline): the mean CPU per agent in its role's column, None in the other."""
    mean = cpu.get("mean")
    return (None, mean) if cpu.get("role") == "pipeline" else (mean, None)


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per row: latency and cycle p50/p99/max, neighbour age, CPU per agent."""
    return LATENCY_TABLE.text(
        (_latency_cells(r) for r in rows),
        notes=[
            "(ms; delay = injected uplink delay per agent, ms; cpu = % of one core over "
            "the window, per agent that relays (master modes) or runs the pipeline "
            "(decentralized), and the master's; ms/step = master CPU per robot-step; "
            "nbr age = decentralized neighbour information age)"
        ],
    )


def plot(rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Latency and cycle time against N, one colour per mode, one marker per delay (log scales)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"sequential": "tab:red", "centralized": "tab:blue", "decentralized": "tab:green"}
    markers = ["o", "s", "^", "D", "v"]
    delays = sorted({r["link_delay_ms"] for r in rows})
    paths = []
    for field, title, fname in (
        ("latency_ms", "sense-to-command latency", "latency_vs_robots.png"),
        ("cycle_ms", "cycle time", "cycle_vs_robots.png"),
    ):
        fig, ax = plt.subplots(figsize=(9.5, 4.8))
        for mode in MODES:
            for k, d in enumerate(delays):
                pts = sorted(
                    (r["robots"], r[field])
                    for r in rows
                    if r["ok"] and r["mode"] == mode and r["link_delay_ms"] == d
                )
                if not pts:
                    continue
                n = [p[0] for p in pts]
                colour, marker = colours[mode], markers[k % len(markers)]
                ax.plot(
                    n,
                    [max(p[1]["p50"], 1e-3) for p in pts],
                    "-",
                    color=colour,
                    marker=marker,
                    label=f"{mode}, {d:g} ms delay (p50)",
                )
                p99 = [max(p[1]["p99"], 1e-3) for p in pts]
                ax.plot(n, p99, ":", color=colour, marker=marker, alpha=0.6)
        ns = sorted({r["robots"] for r in rows})
        if field == "cycle_ms" and ns:
            ax.plot(
                ns,
                [PAPER_MS_PER_ROBOT * n for n in ns],
                "--",
                color="grey",
                label="paper: 200 ms per robot (sequential)",
            )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(ns, [str(n) for n in ns])
        ax.minorticks_off()
        ax.set_xlabel("robots N")
        ax.set_ylabel(f"{title} (ms)")
        ax.set_title(f"{title} vs N (solid p50, dotted p99)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
        fig.tight_layout()
        path = out_dir / fname
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return [*paths, *plot_scale(rows, out_dir)]


def plot_scale(rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """``scale_vs_robots.png``: latency p50 and p99 (left) and cycle p99 (right) against N,
    centralized and decentralized, at the sweep's smallest injected delay (the targets'
    is none), with the issue's targets dashed; none without such a row."""
    rows = [r for r in rows if r["ok"] and r["mode"] in ("centralized", "decentralized")]
    if not rows:
        return []
    delay = min(r["link_delay_ms"] for r in rows)
    rows = [r for r in rows if r["link_delay_ms"] == delay]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"centralized": "tab:blue", "decentralized": "tab:green"}
    fig, (ax_lat, ax_cyc) = plt.subplots(1, 2, figsize=(11.0, 4.5))
    for mode, colour in colours.items():
        pts = sorted((r["robots"], r) for r in rows if r["mode"] == mode)
        if not pts:
            continue
        n = [p[0] for p in pts]
        for q, style in (("p50", "-o"), ("p99", ":s")):
            lat = [max(p[1]["latency_ms"][q], 1e-3) for p in pts]
            ax_lat.plot(n, lat, style, color=colour, label=f"{mode} {q}")
        ax_cyc.plot(
            n, [p[1]["cycle_ms"]["p99"] for p in pts], ":s", color=colour, label=f"{mode} p99"
        )
    ax_lat.axhline(SCALE_LATENCY_P99_MS, ls="--", color="grey", label=f"target p99 at N={SCALE_N}")
    ax_cyc.axhline(SCALE_CYCLE_P99_MS, ls="--", color="grey", label="target p99")
    ns = sorted({r["robots"] for r in rows})
    for ax, title in ((ax_lat, "sense-to-command latency (ms)"), (ax_cyc, "cycle time (ms)")):
        ax.set_xscale("log")
        ax.set_xticks(ns, [str(k) for k in ns])
        ax.minorticks_off()
        ax.set_xlabel("robots N")
        ax.set_ylabel(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    ax_lat.set_yscale("log")
    ax_lat.set_title(f"latency vs N ({delay:g} ms injected delay)", fontsize=10)
    ax_cyc.set_title("cycle p99 vs N (SIP period 100 ms)", fontsize=10)
    fig.tight_layout()
    path = out_dir / "scale_vs_robots.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def plot_security(cells: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """``security_cost.png``: every run's p50 (filled) and p99 (hollow) latency, plain and
    secured side by side per ok cell, the medians as short bars (log scale); none without an ok
    cell."""
    cells = [c for c in cells if c["ok"]]
    if not cells:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(cells) + 2.0), 4.5))
    sides = (("plain", "tab:blue", -0.15), ("secure", "tab:orange", 0.15))
    for x, c in enumerate(cells):
        for side, colour, dx in sides:
            s = c[side]
            label = side if x == 0 else None
            for field, filled in (("latency_p50_ms", True), ("latency_p99_ms", False)):
                runs = [max(v, 1e-3) for v in s[f"{field}_runs"]]
                ax.plot(
                    [x + dx] * len(runs),
                    runs,
                    "o",
                    color=colour,
                    alpha=0.8,
                    markerfacecolor=colour if filled else "none",
                    label=(f"{label} p50" if filled else f"{label} p99") if label else None,
                )
                if s[field] is not None:
                    ax.plot(
                        [x + dx - 0.08, x + dx + 0.08],
                        [max(s[field], 1e-3)] * 2,
                        "-",
                        color=colour,
                        linewidth=2,
                    )
    ax.set_xticks(
        range(len(cells)),
        [f"{c['mode']}\nN={c['robots']}, {c['link_delay_ms']:g} ms" for c in cells],
    )
    ax.set_xlim(-0.5, len(cells) - 0.5)
    ax.set_yscale("log")
    ax.set_ylabel("sense-to-command latency (ms)")
    ax.set_title("plain vs mutual TLS + ACL\n(dots: runs, bars: medians)", fontsize=10)
    ax.grid(True, which="both", axis="y", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "security_cost.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]


def _meta(args: argparse.Namespace, wall_s: float) -> dict[str, Any]:
    return {
        "bench": "latency",
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_at_end": list(os.getloadavg()),
        "duration_s": args.duration_s,
        "consensus": args.consensus,
        "time_scale": 1.0,
        "total_wall_s": round(wall_s, 1),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def _write(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> None:
    """``results.json`` (the rows) and ``summary.json`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def _print(
    args: argparse.Namespace, summary: dict[str, Any], lines: list[str], figures: list[Path]
) -> None:
    """The summary as JSON with ``--json``, else ``lines`` (the table, the targets) and where
    the results and figures are."""
    if args.json:
        print(json.dumps(summary, indent=2))
        return
    for line in lines:
        print(line)
    print(f"results: {args.out / 'results.json'}  " + "  ".join(str(f) for f in figures))


def _sweep(args: argparse.Namespace) -> Sweep:
    return Sweep(args.modes, args.robots, args.link_delay_ms, args.duration_s, args.consensus)


_NOISE = {
    None: "one pair: noise unknown",
    True: "within noise (pairs of both signs)",
    False: "above noise (every pair the same sign)",
}


def _main_secure(args: argparse.Namespace) -> int:
    """``fleet bench latency --secure``: the paired sweep, its table, files and target."""
    n_cells = len(args.robots) * len(args.modes) * len(args.link_delay_ms)
    print(
        f"fleet bench latency --secure: {n_cells} cells x {args.repeat} x (plain, secured) = "
        f"{2 * n_cells * args.repeat} runs of {args.duration_s:g} s (+ start-up each)",
        file=sys.stderr,
    )
    t0 = time.monotonic()
    with runs_folder(args.keep_runs, "latency") as runs_dir:
        rows = run_secure_sweep(_sweep(args), runs_dir, repeat=args.repeat)
    cells = compare_security(rows)
    targets = evaluate_security(cells)
    meta = {**_meta(args, time.monotonic() - t0), "secure": True, "repeat": args.repeat}
    summary = {"meta": meta, "targets": targets, "rows": cells}
    _write(args.out, cells, summary)
    figures = [] if args.no_plots else plot_security(cells, args.out)
    lines = [
        f"target {'MET' if t['met'] else 'MISSED'}: {t['target']} (measured "
        f"{t['value_ms']:+.3f} ms; paired p50 differences {t['pairs_ms']} ms; "
        f"{_NOISE[t['within_noise']]})"
        for t in targets
    ]
    _print(args, summary, [format_security_table(cells), *lines], figures)
    return 0 if rows and all(r["ok"] for r in rows) else 1


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``fleet bench latency``."""
    p = bench_parser("latency", __doc__)
    p.add_argument(
        "--robots",
        type=comma_list(integer(ge=2, le=100)),
        default=[3, 6, 12, 24],
        metavar="N,N,...",
        help="robot counts (default 3,6,12,24)",
    )
    p.add_argument(
        "--modes",
        type=comma_list(one_of(MODES)),
        default=list(MODES),
        metavar="M,M,...",
        help="modes (default sequential,centralized,decentralized)",
    )
    p.add_argument(
        "--link-delay-ms",
        type=comma_list(LINK_DELAY_MS),
        default=[0.0, 50.0],
        metavar="D,D,...",
        help="injected uplink delays per agent, ms (default 0,50)",
    )
    p.add_argument(
        "--duration-s",
        type=number(gt=0.0, le=3600.0),
        default=20.0,
        metavar="S",
        help="measurement window per run, s of wall time (default 20)",
    )
    p.add_argument(
        "--consensus",
        choices=["online", "goal"],
        default="online",
        help="consensus style (default online: neighbour states used every sample)",
    )
    add_output_options(
        p,
        out_default=DEFAULT_OUT,
        out_help=f"results folder (default {DEFAULT_OUT})",
        keep_runs="logs, report",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument(
        "--secure",
        action="store_true",
        help="cost of security: run every cell plain and with mutual TLS + access "
        "control back to back, and compare",
    )
    p.add_argument(
        "--repeat",
        type=integer(ge=1, le=100),
        default=1,
        metavar="K",
        help="with --secure: K plain/secured pairs per cell, the order alternating (default 1)",
    )
    return p


def _target_line(t: dict[str, Any]) -> str:
    """A target (met or missed, with its measure) or a fit, as printed under the table."""
    if "met" in t:
        shown = t.get("value_ms", t.get("value"))
        return f"target {'MET' if t['met'] else 'MISSED'}: {t['target']} (measured {shown})"
    return f"{t['fit']}: {t['ms_per_robot']} ms per robot + {t['intercept_ms']} ms (R² {t['r2']})"


def main(argv: list[str] | None = None) -> int:
    """``fleet bench latency``; returns the exit code (0, or 1 when a run failed)."""
    p = build_parser()
    args = p.parse_args(argv)
    if args.repeat != 1 and not args.secure:
        p.error("--repeat goes with --secure (plain and secured runs alternate)")
    if args.secure:
        return _main_secure(args)
    n_runs = len(args.robots) * len(args.modes) * len(args.link_delay_ms)
    print(
        f"fleet bench latency: {n_runs} runs of {args.duration_s:g} s (+ start-up each)",
        file=sys.stderr,
    )
    t0 = time.monotonic()
    with runs_folder(args.keep_runs, "latency") as runs_dir:
        rows = run_sweep(_sweep(args), runs_dir)
    targets = evaluate_targets(rows)
    summary = {"meta": _meta(args, time.monotonic() - t0), "targets": targets, "rows": rows}
    _write(args.out, rows, summary)
    figures = [] if args.no_plots else plot(rows, args.out)
    _print(args, summary, [format_table(rows), *(_target_line(t) for t in targets)], figures)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
