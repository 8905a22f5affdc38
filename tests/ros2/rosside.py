"""The third-party ROS 2 client of the ROS 2 tests and ``fleet bench ros2``'s harness: an rclpy
node in a context of its own, spun on a thread, and the loopback-only DDS set-up.

Imported by ``harness.py``, which runs inside a network namespace that has only loopback.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import rclpy
import rclpy.node
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions

__all__ = ["LOOPBACK_PROFILE", "RosSide", "dds_env", "write_profile"]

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


def reliable(depth: int = 10, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class RosSide:
    """A third-party rclpy node (its own context, no signal handlers), spun on a thread."""

    def __init__(self, name: str) -> None:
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
        return self.node.create_subscription(
            msg_type, topic, callback, qos if qos is not None else qos_profile_sensor_data
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
