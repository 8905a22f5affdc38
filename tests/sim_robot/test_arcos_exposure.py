"""``fleet sim --host`` other than loopback warns that ARCOS has no authentication."""

from __future__ import annotations

import subprocess

import pytest

from fleet.bus import free_port
from fleet.sim_robot.cli import arcos_exposure_warning
from testkit import fleet_argv


@pytest.mark.parametrize("host", ["127.0.0.1", "127.0.0.2", "::1", "localhost"])
def test_loopback_is_quiet(host: str):
    assert arcos_exposure_warning(host, "8101-8102") is None


@pytest.mark.parametrize("host", ["0.0.0.0", "::", "192.168.1.5", "robot-lab.local"])
def test_any_other_host_warns_and_points_at_the_readme(host: str):
    warning = arcos_exposure_warning(host, "8101-8102")
    assert warning is not None
    assert f"ARCOS ports 8101-8102 on {host} have NO authentication" in warning
    assert "ssh -L" in warning
    assert "README, Deployment: ARCOS has no authentication" in warning


def test_fleet_sim_logs_it_before_it_listens():
    """An address this box does not have (198.18.0.0/15, the tests' own range): the warning is
    logged, then the bind fails with one line and nothing listens beyond loopback."""
    out = subprocess.run(
        fleet_argv(
            "sim",
            "case1",
            "--no-zenoh",
            "--host",
            "198.18.255.254",
            "--port-base",
            str(free_port()),
        ),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert "have NO authentication" in out.stderr
    assert "on 198.18.255.254" in out.stderr
    assert "Traceback" not in out.stderr
    assert out.stderr.splitlines()[-1].startswith("fleet sim: ")
