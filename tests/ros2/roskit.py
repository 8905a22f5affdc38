"""Shared by the ROS 2 tests: ``harness.py`` run in a loopback-only network namespace, and the
skip that says why where such a namespace cannot be made."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import pytest

from fleet.bench.ros2 import dds_env, loopback_unavailable, run_in_loopback, write_profile

__all__ = ["HARNESS", "in_namespace", "run_harness"]

HARNESS = Path(__file__).with_name("harness.py")
_UNAVAILABLE = loopback_unavailable()
in_namespace = pytest.mark.skipif(_UNAVAILABLE is not None, reason=_UNAVAILABLE or "")


def run_harness(
    tmp_path: Path, domain_id: int, mode: str, *args: str, timeout_s: float = 100.0
) -> dict[str, Any]:
    """``harness.py MODE OUT ARGS`` in a namespace with only loopback, discovery range
    LOCALHOST, ROS_DOMAIN_ID ``domain_id`` and the loopback-only Fast DDS profile: the JSON it
    prints last."""
    env = {**os.environ, **dds_env(write_profile(tmp_path), domain_id)}
    argv = [sys.executable, str(HARNESS), mode, str(tmp_path / "out"), *args]
    done = run_in_loopback(argv, env, timeout_s=timeout_s)
    assert done.returncode == 0, done.stderr[-4000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
