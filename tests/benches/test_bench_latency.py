"""``fleet bench latency``: the plumbing on tiny real runs and the bookkeeping; speed is never asserted."""

import argparse
import json
import math
import os

import pytest

from benches import cli, latency
from fleet.control.fleet import fleet_spec
from fleet.runner.launch import proc_cpu_ticks, steady_samples
from fleet.runner.random_scenarios import bench_scenario


def _positive_percentiles(p: dict) -> None:
    for key in ("p50", "p99", "max"):
        assert math.isfinite(p[key])
        assert p[key] > 0.0
    assert p["p50"] <= p["p99"] <= p["max"]


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_two_robot_runs_give_positive_numbers(tmp_path):
    """Two 2-robot runs of 2 s (centralized, decentralized) with a small injected delay."""
    out = tmp_path / "out"
    code = latency.main([
        "--robots", "2", "--modes", "centralized,decentralized", "--link-delay-ms", "20",
        "--duration-s", "2", "--out", str(out), "--keep-runs", str(tmp_path / "runs"),
    ])  # fmt: skip
    assert code == 0
    rows = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert [(r["mode"], r["robots"], r["link_delay_ms"]) for r in rows] == [
        ("centralized", 2, 20.0),
        ("decentralized", 2, 20.0),
    ]
    for row in rows:
        assert row["ok"], row["notes"]
        assert row["commands"] > 0
        assert row["measured_wall_s"] >= 2.0
        _positive_percentiles(row["latency_ms"])
        _positive_percentiles(row["cycle_ms"])
        cpu = row["cpu_percent_per_agent"]
        assert cpu["mean"] is not None
        assert cpu["mean"] > 0.0
        assert {p["id"] for p in row["per_robot"]} == {1, 2}
    central, decentral = rows
    assert central["neighbour_age_ms"] is None
    assert central["cpu_percent"]["master"] > 0.0
    _positive_percentiles(decentral["neighbour_age_ms"])
    assert "master" not in decentral["cpu_percent"]
    # The master's commands answer delayed poses: their latency includes the injected delay.
    assert central["latency_ms"]["p50"] >= 20.0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["rows"] == rows
    assert (out / "latency_vs_robots.png").stat().st_size > 0
    assert (out / "cycle_vs_robots.png").stat().st_size > 0


def _row(mode: str, n: int, delay: float, lat: float, cyc: float) -> dict:
    p = {"p50": lat, "p99": 2 * lat, "max": 3 * lat}
    c = {"p50": cyc, "p99": cyc + 1, "max": cyc + 2}
    return {"mode": mode, "robots": n, "link_delay_ms": delay, "ok": True, "latency_ms": p,
            "cycle_ms": c, "neighbour_age_ms": p if mode == "decentralized" else None,
            "cpu_percent_per_agent": {"mean": 1.0, "max": 1.5}, "cpu_percent": {"master": 5.0},
            "notes": []}  # fmt: skip


def test_targets_and_table_from_rows():
    rows = [
        _row("centralized", 3, 0.0, 2.0, 100.0),
        _row("centralized", 24, 0.0, 12.0, 100.0),
        _row("decentralized", 3, 0.0, 0.5, 100.0),
        _row("decentralized", 24, 0.0, 0.6, 100.0),
        _row("sequential", 3, 50.0, 100.0, 150.0),
        _row("sequential", 12, 50.0, 100.0, 600.0),
        _row("centralized", 12, 50.0, 51.0, 100.0),
    ]
    targets = latency.evaluate_targets(rows)
    met = {t["target"].split(" ")[0] + str(t.get("value_ms", t.get("value"))): t["met"]
           for t in targets if "met" in t}  # fmt: skip
    assert met == {"centralized4.0": True, "centralized24.0": False, "decentralized1.2": True,
                   "sequential6.0": False}  # fmt: skip
    fit = next(t for t in targets if "fit" in t)
    assert fit["ms_per_robot"] == pytest.approx(50.0)
    table = latency.format_table(rows)
    assert len(table.splitlines()) == len(rows) + 3
    assert "sequential" in table


def test_steady_samples_drops_the_warmup_still_in_the_window():
    data = {"samples": 5, "warmup_commands": 2, "latency_samples_ms": [9, 8, 1, 2, 3],
            "cycle_samples_ms": [90, 100, 101, 99]}  # fmt: skip
    assert steady_samples(data, "latency") == [1.0, 2.0, 3.0]
    assert steady_samples(data, "cycle") == [101.0, 99.0]
    # Older values already pushed out of a bounded window count towards the warm-up.
    data = {"samples": 10, "warmup_commands": 7, "latency_samples_ms": [1, 2, 3, 4, 5]}
    assert steady_samples(data, "latency") == [3.0, 4.0, 5.0]
    assert steady_samples({}, "latency") == []


def test_cpu_ticks_of_this_process():
    ticks = proc_cpu_ticks(os.getpid())
    assert ticks is not None
    assert ticks >= 0
    assert proc_cpu_ticks(2**22 + 12345) is None


@pytest.mark.parametrize("n", [2, 3, 24])
def test_bench_scenario_drives_far_without_crossing(n):
    sc = bench_scenario(n)
    assert len(sc.robots) == n
    assert sc.consensus == "online"
    spec = fleet_spec(sc, style="goal")
    goals = spec.goals_from([r.start_m for r in sc.robots])
    for r, g in zip(sc.robots, goals, strict=True):
        assert g[0] == pytest.approx(r.start_m[0])  # its own lane
        assert abs(g[1] - r.start_m[1]) >= 9.9  # about 25 s of driving at 0.4 m/s


def test_registered_under_fleet_bench():
    parser = argparse.ArgumentParser()
    cli.add_bench_parsers(parser.add_subparsers(dest="bench"))
    args = parser.parse_args(["latency", "--robots", "2"])
    assert args.bench_args == ["--robots", "2"]
