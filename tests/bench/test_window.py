"""The benchmark window (``fleet.bench.window``): when it opens and closes, what it measures."""

import os
from pathlib import Path
from types import SimpleNamespace

from fleet.bench.window import BenchWindow, proc_cpu_ticks, steady_samples
from fleet.runner.launch import HookVerdict, RunSnapshot
from fleet.runner.processes import ProcessGroup
from fleet.runner.report import Outcome

S = 1_000_000_000  # ns per s


def _snap(t_s: float, accepted: dict[int, int]) -> RunSnapshot:
    # The window reads only commands_accepted from a status.
    statuses = {rid: SimpleNamespace(commands_accepted=n) for rid, n in accepted.items()}
    return RunSnapshot(int(t_s * S), 0.0, {}, {}, {}, {}, statuses, 0)  # type: ignore[arg-type]


def test_window_opens_after_settling_and_closes_after_the_duration(tmp_path: Path) -> None:
    group = ProcessGroup(tmp_path)
    w = BenchWindow(2.0, (1, 2), settle_s=1.0)
    assert w(group, _snap(0.0, {1: 0, 2: 0})) == HookVerdict()
    assert w(group, _snap(0.5, {1: 3, 2: 1})).stop is None  # both ready: settling starts
    assert w.start_ns is None
    assert w(group, _snap(1.6, {1: 9, 2: 8})).stop is None  # settled: the window opens
    assert w.warmup == {1: 9, 2: 8}
    assert w(group, _snap(3.5, {1: 30, 2: 30})).stop is None
    verdict = w(group, _snap(3.6, {1: 31, 2: 31}))
    assert verdict.stop is Outcome.TIMEOUT
    assert "2 s" in verdict.note
    assert abs(w.window_s - 2.0) < 1e-9
    assert set(w.cpu_percent) == {"runner"}
    assert w.cpu_percent["runner"] is not None


def test_window_fails_a_run_whose_robots_get_no_command(tmp_path: Path) -> None:
    group = ProcessGroup(tmp_path)
    w = BenchWindow(2.0, (1, 2), startup_timeout_s=5.0)
    assert w(group, _snap(0.0, {1: 4})).stop is None
    assert w(group, _snap(5.0, {1: 4})).stop is None
    verdict = w(group, _snap(5.1, {1: 4}))
    assert verdict.stop is Outcome.FAILED
    assert "[2]" in verdict.note


def test_window_passes_on_the_inner_hooks_processes(tmp_path: Path) -> None:
    calls = []

    def inner(_group: ProcessGroup, snap: RunSnapshot) -> HookVerdict:
        calls.append(snap.wall_ns)
        return HookVerdict(frozenset({"master"}))

    w = BenchWindow(1.0, (1,), inner=inner)
    assert w(ProcessGroup(tmp_path), _snap(0.0, {})).may_be_down == frozenset({"master"})
    assert calls == [0]


def test_steady_samples_drops_the_warmup_still_in_the_window() -> None:
    data = {
        "samples": 5,
        "latency_samples_ms": [9, 8, 1, 2, 3],
        "cycle_samples_ms": [90, 100, 101, 99],
    }
    assert steady_samples(data, "latency", 2) == [1.0, 2.0, 3.0]
    assert steady_samples(data, "cycle", 2) == [101.0, 99.0]
    assert steady_samples(data, "latency") == [9.0, 8.0, 1.0, 2.0, 3.0]
    # Older values already pushed out of a bounded window count towards the warm-up.
    data = {"samples": 10, "latency_samples_ms": [1, 2, 3, 4, 5]}
    assert steady_samples(data, "latency", 7) == [3.0, 4.0, 5.0]
    assert steady_samples({}, "latency", 3) == []


def test_cpu_ticks_of_this_process() -> None:
    ticks = proc_cpu_ticks(os.getpid())
    assert ticks is not None
    assert ticks >= 0
    assert proc_cpu_ticks(2**22 + 12345) is None


def test_an_inner_hooks_stop_ends_the_run_and_closes_an_open_window(tmp_path: Path) -> None:
    stop_at_s = 3.0

    def inner(_group: ProcessGroup, snap: RunSnapshot) -> HookVerdict:
        if snap.wall_ns >= stop_at_s * S:
            return HookVerdict(frozenset({"sim"}), Outcome.FAILED, "inner says stop")
        return HookVerdict()

    group = ProcessGroup(tmp_path)
    w = BenchWindow(10.0, (1,), settle_s=1.0, inner=inner)
    assert w(group, _snap(0.0, {1: 1})).stop is None
    assert w(group, _snap(1.0, {1: 5})).stop is None  # the window opens
    verdict = w(group, _snap(3.0, {1: 20}))
    assert verdict == HookVerdict(frozenset({"sim"}), Outcome.FAILED, "inner says stop")
    assert w.closed
    assert abs(w.window_s - 2.0) < 1e-9


def test_a_window_that_never_opened_is_not_closed(tmp_path: Path) -> None:
    w = BenchWindow(1.0, (1,))
    w(ProcessGroup(tmp_path), _snap(0.0, {1: 0}))
    assert not w.closed
    assert w.cpu_percent == {}
