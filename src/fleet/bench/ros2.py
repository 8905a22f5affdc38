"""``fleet bench ros2``: the latency the ROS 2 bridge adds, fleet pose -> ROS 2 subscriber.

Also the loopback-only DDS set-up and the third-party rclpy client that the ROS 2 tests use
(``tests/ros2``): a ROS 2 side in a network namespace with only loopback, discovery range
LOCALHOST, a fixed domain and a Fast DDS profile with a UDPv4 transport on 127.0.0.1, no
multicast, peer 127.0.0.1. rclpy is imported when a ROS 2 side is made, so that this module
loads without the ``ros2`` extra.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "LOOPBACK_PROFILE",
    "RosSide",
    "dds_env",
    "loopback_unavailable",
    "main",
    "reliable_qos",
    "run_in_loopback",
    "write_profile",
]

# Fast DDS: a UDPv4 transport on 127.0.0.1 only, no builtin transports (no shared memory, no
# other interface), unicast metatraffic on 127.0.0.1 (no multicast locators), peer 127.0.0.1.
LOOPBACK_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="fleet_test_loopback" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>udp_loopback</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </defaultUnicastLocatorList>
        <builtin>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


def write_profile(directory: Path) -> Path:
    """The loopback-only Fast DDS profile, written into ``directory``."""
    path = directory / "fastdds-loopback.xml"
    path.write_text(LOOPBACK_PROFILE, encoding="utf-8")
    return path


def loopback_unavailable() -> str | None:
    """Why a ROS 2 side cannot run in a loopback-only namespace here, or None when it can: the
    ``ros2`` extra is absent, or ``unshare -n`` fails (it needs root)."""
    if importlib.util.find_spec("rclpy") is None:
        return "the ros2 extra is not installed (pip install 'fleet[ros2]')"
    if os.geteuid() != 0:
        return "a network namespace (unshare -n) needs root"
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "no unshare or ip (util-linux, iproute2) on this machine"
    probe = subprocess.run(
        ["unshare", "-n", "ip", "link", "set", "lo", "up"],
        capture_output=True,
        text=True,
        timeout=10,
        check=False,
    )
    if probe.returncode != 0:
        return f"unshare -n fails: {probe.stderr.strip()}"
    return None


def run_in_loopback(
    argv: Sequence[str], env: dict[str, str], timeout_s: float
) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` in a fresh network namespace that has only loopback (up), with ``env``;
    its output captured. Its own process group: on a timeout the whole group is killed (by
    the group's id), so nothing it started outlives it.

    Raises:
        subprocess.TimeoutExpired: it ran longer than ``timeout_s`` (s).
    """
    cmd = ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *argv]
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
        raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def dds_env(profile: Path, domain_id: int) -> dict[str, str]:
    """The environment that keeps ROS 2 on loopback: discovery range, domain, Fast DDS profile
    (under both the current and the deprecated variable name)."""
    return {
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_DOMAIN_ID": str(domain_id),
        "FASTDDS_DEFAULT_PROFILES_FILE": str(profile),
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile),
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
    }


def reliable_qos(depth: int = 10, latched: bool = False) -> Any:
    """A reliable rclpy QoS profile, volatile or (``latched``) transient local."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class RosSide:
    """A third-party rclpy node (its own context, no signal handlers), spun on a thread."""

    def __init__(self, name: str) -> None:
        import rclpy
        import rclpy.node
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.node.Node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def subscribe(
        self, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: Any = None
    ) -> Any:
        from rclpy.qos import qos_profile_sensor_data

        return self.node.create_subscription(
            msg_type, topic, callback, qos if qos is not None else qos_profile_sensor_data
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
