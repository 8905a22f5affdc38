"""The measurement window of a fixed-length benchmark run, as a :data:`~fleet.runner.RunHook`.

A benchmark run (``fleet bench latency``, ``soak``, ``record``) ignores goals
(``LaunchOptions(stop_on_goals=False)``) and is ended by a :class:`BenchWindow`: the window opens
``settle_s`` (1 s) after every robot's status first shows an accepted command (the first commands
of a run hit first-use code paths; statuses come at 2 Hz), recording the statuses' counts then as
the warm-up and each process's CPU ticks, and closes ``duration_s`` of wall time later, ending the
run (outcome ``timeout``, with a note). It then holds each process's CPU percent over the window
(of one core; ``/proc/<pid>/stat`` utime + stime; the runner itself as ``runner``) and, per robot,
how many commands preceded the window, which :func:`steady_samples` drops from the agents' raw
latency windows. A run whose robots receive no command within the start-up timeout fails.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from fleet.bench.errors import BenchError
from fleet.runner.inproc import InprocResult
from fleet.runner.launch import HookVerdict, LaunchOptions, RunHook, RunSnapshot, run_distributed
from fleet.runner.processes import ProcessGroup
from fleet.runner.report import Outcome, percentiles

__all__ = ["BenchWindow", "proc_cpu_ticks", "run_windowed", "steady_samples"]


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


def steady_samples(data: dict, name: str, warmup_commands: int = 0) -> list[float]:
    """An agent latency summary's raw ``{name}_samples_ms`` window without its warm-up values.

    ``warmup_commands`` is the number of commands the agent accepted before the measurement
    window opened (:attr:`BenchWindow.warmup`); the raw window holds the newest values only, so
    only the warm-up values still in it are dropped.
    """
    raw = data.get(f"{name}_samples_ms")
    if not isinstance(raw, list):
        return []
    # ``samples`` commands were recorded in all; cycle times are one fewer than commands.
    total = int(data.get("samples", len(raw))) - (1 if name == "cycle" else 0)
    older = max(0, total - len(raw))  # values already pushed out of the window
    skip = min(len(raw), max(0, warmup_commands - older))
    return [float(v) for v in raw[skip:]]


class BenchWindow:
    """A :data:`~fleet.runner.RunHook` that ends a run ``duration_s`` (wall) after it settles.

    ``inner``: another hook (a memory sampler, say) called first on every poll; its verdict's
    ``may_be_down`` is passed on, and a stop it asks for ends the run (the window closes
    there). ``startup_timeout_s``: wall time from the first poll within which every robot must
    have received a command.

    After the run: :attr:`warmup` (robot id -> commands accepted before the window),
    :attr:`cpu_percent` (process name -> percent of one core over the window, None when unknown)
    :attr:`window_s` (the window's length, s) and :attr:`closed` (whether the window closed:
    not when the run ended another way, at its time limit say).
    """

    def __init__(
        self,
        duration_s: float,
        ids: tuple[int, ...],
        *,
        startup_timeout_s: float = 60.0,
        settle_s: float = 1.0,
        inner: RunHook | None = None,
    ) -> None:
        self.duration_ns = int(duration_s * 1e9)
        self.startup_ns = int(startup_timeout_s * 1e9)
        self.settle_ns = int(settle_s * 1e9)
        self.ids = ids
        self.inner = inner
        self.first_ns: int | None = None
        self.ready_ns: int | None = None
        self.start_ns: int | None = None
        self.ticks0: dict[str, int | None] = {}
        self.warmup: dict[int, int] = {}
        self.cpu_percent: dict[str, float | None] = {}
        self.window_s = 0.0
        self.closed = False

    def __call__(self, group: ProcessGroup, snap: RunSnapshot) -> HookVerdict:
        inner = self.inner(group, snap) if self.inner is not None else HookVerdict()
        down = inner.may_be_down
        now_ns = snap.wall_ns
        if inner.stop is not None:
            if self.start_ns is not None:
                self._close(group, now_ns - self.start_ns)
            return inner
        if self.first_ns is None:
            self.first_ns = now_ns
        accepted = {r: s.commands_accepted for r, s in snap.statuses.items()}
        if self.start_ns is None:
            if self.ready_ns is None and all(accepted.get(r, 0) > 0 for r in self.ids):
                self.ready_ns = now_ns
            if self.ready_ns is not None and now_ns - self.ready_ns >= self.settle_ns:
                self.start_ns = now_ns
                self.warmup = {rid: accepted[rid] for rid in self.ids}
                self.ticks0 = {c.name: proc_cpu_ticks(c.pid) for c in group.children}
                self.ticks0["runner"] = proc_cpu_ticks(os.getpid())
            elif self.ready_ns is None and now_ns - self.first_ns > self.startup_ns:
                waiting = [r for r in self.ids if accepted.get(r, 0) == 0]
                return HookVerdict(
                    down,
                    Outcome.FAILED,
                    f"robots {waiting} received no command within {self.startup_ns / 1e9:g} s",
                )
            return HookVerdict(down)
        elapsed_ns = now_ns - self.start_ns
        if elapsed_ns < self.duration_ns:
            return HookVerdict(down)
        self._close(group, elapsed_ns)
        return HookVerdict(
            down, Outcome.TIMEOUT, f"benchmark duration {self.duration_ns / 1e9:g} s (wall) elapsed"
        )

    def _close(self, group: ProcessGroup, elapsed_ns: int) -> None:
        hz = os.sysconf("SC_CLK_TCK")
        pids = {c.name: c.pid for c in group.children}
        pids["runner"] = os.getpid()
        for name, pid in pids.items():
            t0, t1 = self.ticks0.get(name), proc_cpu_ticks(pid)
            self.cpu_percent[name] = (
                None
                if t0 is None or t1 is None
                else round(100.0 * (t1 - t0) / hz / (elapsed_ns / 1e9), 2)
            )
        self.window_s = elapsed_ns / 1e9
        self.closed = True


def run_windowed(
    options: LaunchOptions, duration_s: float, inner: RunHook | None = None
) -> InprocResult:
    """A distributed run of ``options`` ended by a :class:`BenchWindow` of ``duration_s`` (wall).

    ``inner``: a hook run inside the window's (see :class:`BenchWindow`); ``options.hook`` must
    be None. The report also holds ``measured_wall_s`` (the window's length),
    ``warmup_commands`` (robot id -> commands before the window) and ``cpu_percent`` (process
    name -> percent of one core over the window), and its latency figures leave the warm-up
    out, as do the agents' summary files (``warmup_commands`` added). A run whose window never
    closed (it ended at its time limit, say) is ``failed``, with a note.

    Raises:
        BenchError: ``options.hook`` is set.
    """
    if options.hook is not None:
        raise BenchError("run_windowed sets the run's hook: pass yours as inner")
    window = BenchWindow(
        duration_s, options.scenario.ids, startup_timeout_s=options.startup_timeout_s, inner=inner
    )
    # The guard: start-up, the window and its settling, and time to stop the processes.
    wall_limit_s = options.startup_timeout_s + duration_s + window.settle_ns / 1e9 + 30.0
    result = run_distributed(
        dataclasses.replace(options, stop_on_goals=False, hook=window, wall_limit_s=wall_limit_s)
    )
    report = result.report
    report["measured_wall_s"] = round(window.window_s, 3)
    report["warmup_commands"] = {str(k): v for k, v in window.warmup.items()}
    report["cpu_percent"] = window.cpu_percent
    _steady_latency(report, options.out_dir, window.warmup)
    outcome = result.outcome
    if not window.closed and outcome is not Outcome.FAILED:
        outcome = Outcome.FAILED
        report["outcome"] = outcome.value
        report["notes"].append(f"the {duration_s:g} s measurement window never closed")
    (options.out_dir / "report.json").write_text(
        json.dumps(report, indent=2) + "\n", encoding="utf-8"
    )
    return dataclasses.replace(result, outcome=outcome)


def _steady_latency(report: dict, out_dir: Path, warmup: dict[int, int]) -> None:
    """The report's latency figures from the agents' samples after the warm-up; each agent's
    summary file gets its ``warmup_commands``."""
    lat: list[float] = []
    cyc: list[float] = []
    for rid, warm in warmup.items():
        path = out_dir / f"latency-robot{rid}.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # the runner noted the missing summary
        data["warmup_commands"] = warm
        path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
        lat += steady_samples(data, "latency", warm)
        cyc += steady_samples(data, "cycle", warm)
    if lat:
        cycle = percentiles(cyc)
        report["latency"] = {
            "sense_to_command_ms": percentiles(lat),
            "cycle_ms": {"p50": cycle["p50"], "p99": cycle["p99"]},
        }
