"""``fleet ros2``'s command line: it loads without rclpy, and a missing extra is one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

# Runs fleet.cli.main with rclpy unimportable (None in sys.modules: import raises ImportError).
_WITHOUT_RCLPY = (
    "import sys; sys.modules['rclpy'] = None; from fleet.cli import main; "
    "sys.exit(main(sys.argv[1:]))"
)


def _fleet_without_rclpy(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", _WITHOUT_RCLPY, *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def test_help_loads_without_rclpy() -> None:
    done = _fleet_without_rclpy("ros2", "--help")
    assert done.returncode == 0, done.stderr
    assert "--namespace" in done.stdout
    assert "--sonar-ranges" in done.stdout


def test_missing_extra_is_one_line_exit_2() -> None:
    done = _fleet_without_rclpy("ros2", "--robots", "1")
    assert done.returncode == 2
    assert done.stderr == "fleet ros2: needs the ros2 extra (pip install 'fleet[ros2]')\n"


def test_bad_namespace_and_no_robots_are_one_line_errors() -> None:
    for args, text in (
        (("--robots", "1", "--namespace", "/robot"), "must contain {id}"),
        ((), "which robots?"),
    ):
        done = subprocess.run(
            [sys.executable, "-m", "fleet.cli", "ros2", *args],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        assert done.returncode == 2, done.stderr
        assert done.stderr.startswith("fleet ros2: ")
        assert text in done.stderr
        assert len(done.stderr.splitlines()) == 1


def test_the_bench_refuses_ros2_outside_a_loopback_only_namespace() -> None:
    from fleet.bench.errors import BenchError
    from fleet.bench.ros2 import main

    # This test process has more than loopback (or no LOCALHOST range): the internal flags
    # that would start a ROS 2 participant here are refused.
    with pytest.raises(BenchError, match=r"loopback-only|LOCALHOST"):
        main(["--inside", "--robots", "1", "--duration-s", "1"])
