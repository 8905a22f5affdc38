"""``fleet bench latency``: the plumbing on tiny real runs and the bookkeeping;
speed is never asserted."""

import argparse
import json
import math

import pytest

from fleet.bench import cli, latency
from fleet.bench.scenarios import bench_scenario
from fleet.control.spec import fleet_spec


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
    code = latency.main(
        [
            "--robots",
            "2",
            "--modes",
            "centralized,decentralized",
            "--link-delay-ms",
            "20",
            "--duration-s",
            "2",
            "--out",
            str(out),
            "--keep-runs",
            str(tmp_path / "runs"),
        ]
    )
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
    assert (out / "scale_vs_robots.png").stat().st_size > 0
    assert central["cpu_percent_per_agent"]["role"] == "relay"
    assert decentral["cpu_percent_per_agent"]["role"] == "pipeline"
    assert central["master_cpu_ms_per_robot_step"] > 0.0
    assert decentral["master_cpu_ms_per_robot_step"] is None


def _row(mode: str, n: int, delay: float, lat: float, cyc: float) -> dict:
    p = {"p50": lat, "p99": 2 * lat, "max": 3 * lat}
    c = {"p50": cyc, "p99": cyc + 1, "max": cyc + 2}
    return {
        "mode": mode,
        "robots": n,
        "link_delay_ms": delay,
        "ok": True,
        "latency_ms": p,
        "cycle_ms": c,
        "neighbour_age_ms": p if mode == "decentralized" else None,
        "cpu_percent_per_agent": {
            "role": "pipeline" if mode == "decentralized" else "relay",
            "mean": 1.0,
            "max": 1.5,
        },
        "cpu_percent": {"master": 5.0},
        "master_cpu_ms_per_robot_step": 0.4 if mode != "decentralized" else None,
        "notes": [],
    }


def test_scale_targets_table_by_role_and_plot(tmp_path):
    """Issue 21's targets: N=3 latency, N=48 cycle, latency and neighbour age, CPU per agent;
    the table puts each row's CPU under its role; the scale figure is written."""
    rows = [
        _row("centralized", 3, 0.0, 0.9, 100.0),
        _row("decentralized", 3, 0.0, 0.8, 100.0),
        _row("centralized", 48, 0.0, 12.0, 130.0),
        _row("decentralized", 48, 0.0, 0.5, 110.0),
    ]
    rows[1]["cpu_percent_per_agent"]["mean"] = 2.0
    met = {t["target"]: t["met"] for t in latency.evaluate_scale_targets(rows)}
    assert met["centralized latency p50 at N=3 (ms) <= 1"] is True
    assert met["centralized latency p99 at N=3 (ms) <= 2"] is True  # 2 x 0.9
    assert met["decentralized latency p50 at N=3 (ms) <= 0.7"] is False
    assert met["centralized cycle p99 at N=48 (ms) <= 120"] is False  # 131
    assert met["decentralized cycle p99 at N=48 (ms) <= 120"] is True
    assert met["centralized latency p99 at N=48 (ms) <= 20"] is False  # 24
    assert met["neighbour age p99 at N=48 (ms) <= 300"] is True
    assert met["CPU per agent (pipeline), decentralized N=3 (%) <= 1.5"] is False
    assert met["CPU per agent (relay), centralized N=48 (%) <= 1.5"] is True
    lines = latency.format_table(rows).splitlines()
    header = lines[0]
    relay, pipeline = header.index("cpu relay"), header.index("pipeline")
    central, decentral = lines[2], lines[3]
    assert central[relay : relay + 9].strip() == "1.00"
    assert decentral[relay : relay + 9].strip() in ("", "-")
    assert decentral[pipeline : pipeline + 8].strip() == "2.00"
    assert "0.400" in central
    (path,) = latency.plot_scale(rows, tmp_path)
    assert path.name == "scale_vs_robots.png"
    assert path.stat().st_size > 0


def test_master_cpu_per_robot_step():
    # 10% of a core over 15 s is 1.5 s of CPU; over 3000 commands, 0.5 ms each.
    assert latency.master_ms_per_step(10.0, 15.0, 3000) == pytest.approx(0.5)
    assert latency.master_ms_per_step(None, 15.0, 3000) is None
    assert latency.master_ms_per_step(10.0, 15.0, 0) is None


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
    scale = latency.evaluate_scale_targets(rows)
    assert targets[len(targets) - len(scale) :] == scale
    targets = targets[: len(targets) - len(scale)]
    met = {
        t["target"].split(" ")[0] + str(t.get("value_ms", t.get("value"))): t["met"]
        for t in targets
        if "met" in t
    }
    assert met == {
        "centralized4.0": True,
        "centralized24.0": False,
        "decentralized1.2": True,
        "sequential6.0": False,
    }
    fit = next(t for t in targets if "fit" in t)
    assert fit["ms_per_robot"] == pytest.approx(50.0)
    table = latency.format_table(rows)
    assert len(table.splitlines()) == len(rows) + 3
    assert "sequential" in table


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


def _secure_row(mode: str, n: int, secure: bool, repeat: int, p50: float, ok: bool = True) -> dict:
    lat = {"p50": p50, "p99": 4 * p50, "max": 5 * p50}
    return {
        "mode": mode,
        "robots": n,
        "link_delay_ms": 0.0,
        "ok": ok,
        "secure": secure,
        "repeat": repeat,
        "outcome": "timeout",
        "latency_ms": lat if ok else None,
        "cycle_ms": {"p50": 100.0, "p99": 101.0, "max": 102.0} if ok else None,
        "commands": 50 if ok else 0,
        "load_average_1min": [1.0 + repeat, 1.5],
        "notes": [] if ok else ["process exited early"],
    }


def test_secure_sweep_alternates_plain_and_secured(monkeypatch, tmp_path):
    seen = []

    def fake_run_one(run, run_dir, style="online"):
        seen.append((run.secure, run_dir.name))
        return _secure_row(run.mode, run.robots, run.secure, 0, 2.0)

    monkeypatch.setattr(latency, "run_one", fake_run_one)
    sweep = latency.Sweep(["centralized"], [3], [0.0], 1.0)
    rows = latency.run_secure_sweep(sweep, tmp_path, repeat=3, log=False)
    assert [s for s, _ in seen] == [False, True, True, False, False, True]
    assert [name for _, name in seen][:2] == ["centralized-n3-d0-r0", "centralized-n3-d0-secure-r0"]
    assert [(r["secure"], r["repeat"]) for r in rows] == [
        (False, 0),
        (True, 0),
        (True, 1),
        (False, 1),
        (False, 2),
        (True, 2),
    ]


def test_security_cells_targets_and_table_from_rows():
    rows = [
        _secure_row("centralized", 3, False, 0, 2.0),
        _secure_row("centralized", 3, True, 0, 2.5),
        _secure_row("centralized", 3, True, 1, 2.0),
        _secure_row("centralized", 3, False, 1, 2.2),
        _secure_row("centralized", 3, False, 2, 2.1),
        _secure_row("centralized", 3, True, 2, 2.4),
        _secure_row("decentralized", 3, False, 0, 0.5),
        _secure_row("decentralized", 3, True, 0, 2.0),
        _secure_row("centralized", 6, False, 0, 3.0),
        _secure_row("centralized", 6, True, 0, 3.0, ok=False),
    ]
    cells = latency.compare_security(rows)
    assert [(c["mode"], c["robots"]) for c in cells] == [
        ("centralized", 3),
        ("decentralized", 3),
        ("centralized", 6),
    ]
    cen, dec, failed = cells
    assert cen["ok"]
    assert cen["pairs"] == 3
    assert cen["added_p50_ms_pairs"] == pytest.approx([0.5, -0.2, 0.3])
    assert cen["added_p50_ms"] == pytest.approx(0.3)
    assert cen["added_p99_ms"] == pytest.approx(1.2)
    assert cen["plain"]["latency_p50_ms"] == pytest.approx(2.1)
    assert cen["secure"]["latency_p50_ms"] == pytest.approx(2.4)
    assert cen["secure"]["latency_p99_ms"] == pytest.approx(9.6)
    assert cen["load_average_1min"] == {"min": 1.0, "max": 3.0}
    assert len(cen["runs"]) == 6
    assert dec["added_p50_ms"] == pytest.approx(1.5)
    assert not failed["ok"]
    assert failed["pairs"] == 0
    assert failed["notes"] == ["secure rep 0: process exited early"]
    targets = latency.evaluate_security(cells)
    assert [(t["target"].split(", ")[1], t["met"], t["within_noise"]) for t in targets] == [
        ("centralized N=3", True, True),
        ("decentralized N=3", False, None),
    ]
    table = latency.format_security_table(cells)
    lines = table.splitlines()
    assert len(lines) == len(cells) + 3
    assert "plain p50" in lines[0]
    assert "secure p50" in lines[0]
    assert "+0.300" in lines[2]
    assert "failed" in lines[4]


def test_repeat_goes_with_secure():
    with pytest.raises(SystemExit) as exc:
        latency.main(["--repeat", "2", "--robots", "2"])
    assert exc.value.code == 2


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_secure_bench_runs_plain_and_secured(tmp_path, capsys):
    """One 2-robot centralized cell, plain and secured, 1 s each: the plumbing, not the speed."""
    out, runs = tmp_path / "out", tmp_path / "runs"
    code = latency.main(
        [
            "--secure",
            "--robots",
            "2",
            "--modes",
            "centralized",
            "--link-delay-ms",
            "0",
            "--duration-s",
            "1",
            "--out",
            str(out),
            "--keep-runs",
            str(runs),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    cells = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert len(cells) == 1
    cell = cells[0]
    assert cell["ok"], cell["notes"]
    assert (cell["mode"], cell["robots"], cell["link_delay_ms"], cell["pairs"]) == (
        "centralized",
        2,
        0.0,
        1,
    )
    for side in ("plain", "secure"):
        assert cell[side]["ok_runs"] == 1
        assert cell[side]["commands"] > 0
        assert 0.0 < cell[side]["latency_p50_ms"] <= cell[side]["latency_p99_ms"]
    assert cell["added_p50_ms"] == pytest.approx(
        cell["secure"]["latency_p50_ms"] - cell["plain"]["latency_p50_ms"], abs=1e-3
    )
    assert [(r["secure"], r["repeat"]) for r in cell["runs"]] == [(False, 0), (True, 0)]
    assert "[security]" in (runs / "centralized-n2-d0-secure-r0" / "fleet.toml").read_text()
    assert "[security]" not in (runs / "centralized-n2-d0-r0" / "fleet.toml").read_text()
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["meta"]["secure"] is True
    assert summary["meta"]["repeat"] == 1
    assert summary["rows"] == cells
    assert summary["targets"] == []  # the target is at N = 3
    assert "secure p50" in printed
    assert "plain p50" in printed
    assert (out / "security_cost.png").stat().st_size > 0
