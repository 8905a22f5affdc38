"""``fleet bench ros2``: its table, and one short real run (loopback-only namespace)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.bench import ros2
from fleet.cli import main

_FIGURES = {"p50": 1.0, "p99": 2.0, "max": 3.0}


def test_table_has_both_paths_side_by_side() -> None:
    row = {
        "robots": 3, "sent": 30, "zenoh_ms": _FIGURES, "ros_ms": _FIGURES, "added_ms": _FIGURES,
        "floor_ms": _FIGURES, "ros_msgs_per_s": 30.0, "ros_drops": 0, "bridge_cpu_pct": 4.0,
    }  # fmt: skip
    meta = {"rate_hz": 10.0, "duration_s": 1.0, "python": "3.11", "machine": "x", "cpus": 2}
    text = ros2.format_table({"meta": {**meta, "load_average": [1.0]}, "rows": [row]})
    header = text.splitlines()[0]
    for name in ("zenoh p50", "ros2 p50", "added p50", "DDS floor p50", "msg/s", "drops"):
        assert name in header
    assert "load average [1.0]" in text


@pytest.mark.slow
@pytest.mark.skipif(
    ros2.loopback_unavailable() is not None, reason=str(ros2.loopback_unavailable())
)
def test_short_run_pairs_every_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        ["bench", "ros2", "--robots", "2", "--duration-s", "1", "--out", str(tmp_path), "--json"]
    )
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    (row,) = summary["rows"]
    assert row["robots"] == 2
    assert row["sent"] == 20  # 2 robots x 10 Hz x 1 s
    assert row["zenoh_received"] == row["sent"]
    assert row["ros_received"] > 0
    assert row["floor_received"] > 0
    assert (tmp_path / "table.txt").is_file()
    assert json.loads((tmp_path / "results.json").read_text())["rows"] == summary["rows"]


@pytest.mark.skipif(
    ros2.loopback_unavailable() is not None, reason=ros2.loopback_unavailable() or ""
)
def test_without_root_the_namespace_comes_from_a_user_namespace(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A lab's own machine runs the tests as a user: unshare -rn (this user root in a new user
    # namespace) gives the same loopback-only network namespace as root's unshare -n.
    monkeypatch.setattr(ros2.os, "geteuid", lambda: 1000)
    assert ros2.loopback_unavailable() is None
    probe = "import socket; print([name for _, name in socket.if_nameindex()])"
    done = ros2.run_in_loopback(["python3", "-c", probe], {"PATH": "/usr/bin:/bin"}, 20.0)
    assert done.returncode == 0, done.stderr
    assert done.args[:2] == ["unshare", "-rn"]
    assert done.stdout.strip() == "['lo']"
