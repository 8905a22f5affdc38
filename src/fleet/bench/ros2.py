"""``fleet bench ros2``: the latency ``fleet ros2`` adds, fleet pose -> ROS 2 subscriber, against a
plain Zenoh subscriber of the same poses in the same run, and the messages/s it carries.

One run per robot count N (default 3 and 24), each in a network namespace that has only
loopback (DDS kept there as in the tests): this process hosts the run's Zenoh router and a
synthetic pose publisher (N robots at ``--rate-hz`` each, 10 Hz by default, evenly spread; no
simulator, no agents), a plain Zenoh client subscriber, and a ROS 2 subscriber of every robot's
``RosAria/pose`` (best effort, as the bridge publishes); ``fleet ros2`` runs as its own process,
a client of that router, as on a lab machine. Each pose carries its sequence number in x, so
that both paths' arrival of the same pose are paired: latency = arrival - publication, on this
process's monotonic clock; "added" is the ROS 2 arrival minus the Zenoh arrival of the same
pose. A pose the ROS 2 subscriber never got within the window (plus 1 s) is a drop.

Outputs in ``--out`` (default ``benches/results/ros2/``): ``table.txt`` and ``results.json``.

Also the loopback-only DDS set-up and the third-party rclpy client that the ROS 2 tests use
(``tests/ros2``): a ROS 2 side in a network namespace with only loopback, discovery range
LOCALHOST, a fixed domain and a Fast DDS profile with a UDPv4 transport on 127.0.0.1, no
multicast, peer 127.0.0.1. rclpy is imported when a ROS 2 side is made, so that this module
loads without the ``ros2`` extra.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from fleet.argtypes import comma_list, integer, number
from fleet.bench.args import add_output_options, bench_parser
from fleet.bench.errors import BenchError
from fleet.bench.table import GROUP, Column, Table
from fleet.bench.window import proc_cpu_ticks
from fleet.runner.report import percentiles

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


def _unshare() -> list[str]:
    """``unshare`` with a new network namespace: as root ``-n``; otherwise ``-rn``, inside a
    new user namespace where this user is root (unprivileged user namespaces, on by default
    on most Linux distributions)."""
    return ["unshare", "-n"] if os.geteuid() == 0 else ["unshare", "-rn"]


def loopback_unavailable() -> str | None:
    """Why a ROS 2 side cannot run in a loopback-only namespace here, or None when it can: the
    ``ros2`` extra is absent, or ``unshare -n`` (``-rn`` when not root) fails."""
    if importlib.util.find_spec("rclpy") is None:
        return "the ros2 extra is not installed (pip install 'fleet[ros2]')"
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "no unshare or ip (util-linux, iproute2) on this machine"
    probe = subprocess.run(
        [*_unshare(), "ip", "link", "set", "lo", "up"],
        capture_output=True,
        text=True,
        timeout=10,
        check=False,
    )
    if probe.returncode != 0:
        how = " ".join(_unshare())
        return f"{how} fails (a network namespace for DDS on loopback): {probe.stderr.strip()}"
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
    cmd = [*_unshare(), "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *argv]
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
    except BaseException:
        # A timeout, Ctrl-C or a test's timeout: the namespaced group is in its own session
        # and never saw the signal, so it is killed here, whole.
        if proc.poll() is None:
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
    """A third-party rclpy node (its own context, no signal handlers, ``$ROS_DOMAIN_ID`` or
    ``domain_id``), spun on a thread."""

    def __init__(
        self, name: str, *, events_executor: bool = False, domain_id: int | None = None
    ) -> None:
        import rclpy
        import rclpy.node
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental.events_executor import EventsExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        rclpy.init(
            context=self.context,
            domain_id=domain_id,
            signal_handler_options=SignalHandlerOptions.NO,
        )
        self.node = rclpy.node.Node(name, context=self.context)
        make = EventsExecutor if events_executor else SingleThreadedExecutor
        self._executor = make(context=self.context)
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


DEFAULT_OUT = Path("benches/results/ros2")
_NS = 1_000_000_000
_DOMAIN_ID = 71
# Discovery and first samples: how long the ROS 2 subscriber may take to hear every robot (s).
_DISCOVERY_S = 30.0
# After the window, how long late poses are still waited for before they count as drops (s).
_DRAIN_S = 1.0


class _Arrivals:
    """Arrival times (monotonic ns) of each (robot, seq) on one path."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.at: dict[tuple[int, int], int] = {}

    def add(self, robot_id: int, seq: int) -> None:
        now = time.monotonic_ns()
        with self._lock:
            self.at.setdefault((robot_id, seq), now)

    def robots(self) -> set[int]:
        with self._lock:
            return {rid for rid, _ in self.at}


def _ros_subscriber(ros: RosSide, robot_ids: Sequence[int], arrivals: _Arrivals) -> None:
    from nav_msgs.msg import Odometry

    for rid in robot_ids:

        def on_odom(msg: Odometry, rid: int = rid) -> None:
            arrivals.add(rid, round(msg.pose.pose.position.x))

        ros.subscribe(Odometry, f"/robot{rid}/RosAria/pose", on_odom)


def _zenoh_subscriber(session: Any, fleet: str, arrivals: _Arrivals) -> Any:
    from fleet.schemas import keys
    from fleet.schemas.messages import Pose, decode

    def on_sample(sample: Any) -> None:
        pose = decode(sample.payload.to_bytes(), Pose)
        arrivals.add(pose.robot_id, round(pose.x_m))

    return session.declare_subscriber(keys.all_robots(fleet, "pose"), on_sample)


def _publish(
    session: Any, fleet: str, n: int, rate_hz: float, duration_s: float, first_seq: int
) -> dict[tuple[int, int], int]:
    """Poses of robots 1..n at ``rate_hz`` each, evenly spread, for ``duration_s`` (s); seq in
    x. Returns when each (robot, seq) was put (monotonic ns)."""
    from fleet.schemas import keys
    from fleet.schemas.messages import Pose, encode

    pubs = [session.declare_publisher(keys.pose(fleet, rid)) for rid in range(1, n + 1)]
    slot_ns = int(_NS / (rate_hz * n))
    sent: dict[tuple[int, int], int] = {}
    pause = threading.Event()
    start = time.monotonic_ns()
    for k in range(round(duration_s * rate_hz) * n):
        pause.wait(max(0.0, (start + k * slot_ns - time.monotonic_ns()) / _NS))
        rid, seq = k % n + 1, first_seq + k // n
        payload = encode(
            Pose(
                robot_id=rid, seq=seq, stamp_ns=time.monotonic_ns(), x_m=float(seq), y_m=0.0,
                theta_rad=0.0, v_m_s=0.0, omega_rad_s=0.0,
            )
        )  # fmt: skip
        sent[(rid, seq)] = time.monotonic_ns()
        pubs[rid - 1].put(payload)
    for pub in pubs:
        pub.undeclare()
    return sent


def _summary(
    sent: dict[tuple[int, int], int], zenoh: _Arrivals, ros: _Arrivals, window_s: float
) -> dict[str, Any]:
    z_ms = [(zenoh.at[k] - t) / 1e6 for k, t in sent.items() if k in zenoh.at]
    r_ms = [(ros.at[k] - t) / 1e6 for k, t in sent.items() if k in ros.at]
    added_ms = [(ros.at[k] - zenoh.at[k]) / 1e6 for k in sent if k in ros.at and k in zenoh.at]
    return {
        "sent": len(sent),
        "zenoh_received": len(z_ms),
        "ros_received": len(r_ms),
        "ros_drops": len(sent) - len(r_ms),
        "ros_msgs_per_s": round(len(r_ms) / window_s, 1),
        "zenoh_ms": percentiles(z_ms),
        "ros_ms": percentiles(r_ms),
        "added_ms": percentiles(added_ms),
    }


def _run_one(n: int, args: argparse.Namespace, workdir: Path) -> dict[str, Any]:
    """One run at ``n`` robots (inside the namespace): router, bridge, both subscribers."""
    from fleet.bus import free_port, open_session
    from fleet.schemas.config import ZenohSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fleet = f"bench{os.getpid()}n{n}"
    router_settings = ZenohSettings(mode="router", listen=(endpoint,), multicast_scouting=False)
    client = ZenohSettings(connect=(endpoint,), multicast_scouting=False)
    z_at, r_at = _Arrivals(), _Arrivals()
    with ExitStack() as stack:
        router = stack.enter_context(open_session(router_settings))
        listener = stack.enter_context(open_session(client, wait_s=5.0, retry=False))
        stack.callback(_zenoh_subscriber(listener, fleet, z_at).undeclare)
        ids = ",".join(str(i) for i in range(1, n + 1))
        log = stack.enter_context((workdir / f"bridge-{n}.log").open("wb"))
        bridge = subprocess.Popen(
            [sys.executable, "-m", "fleet.cli", "ros2", "--fleet", fleet, "--zenoh-connect",
             endpoint, "--robots", ids, "--log-level", "warning"],
            stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        stack.callback(_stop, bridge)
        ros = RosSide(f"bench_subscriber_{n}", events_executor=args.events_executor)
        stack.callback(ros.close)
        _ros_subscriber(ros, range(1, n + 1), r_at)
        # Warm-up: poses until the ROS 2 side hears every robot (discovery), not measured.
        deadline = time.monotonic_ns() + int(_DISCOVERY_S * _NS)
        seq = 1
        while len(r_at.robots()) < n and time.monotonic_ns() < deadline:
            _publish(router, fleet, n, args.rate_hz, 0.5, seq)
            seq += 1_000
        if len(r_at.robots()) < n:
            raise BenchError(f"N={n}: the ROS 2 subscriber heard {len(r_at.robots())} robots")
        ticks0 = proc_cpu_ticks(bridge.pid) or 0
        t0 = time.monotonic_ns()
        sent = _publish(router, fleet, n, args.rate_hz, args.duration_s, 10**6)
        window_s = (time.monotonic_ns() - t0) / _NS
        ticks = (proc_cpu_ticks(bridge.pid) or 0) - ticks0
        threading.Event().wait(_DRAIN_S)  # late poses still count; then the rest are drops
        row = {"robots": n, "rate_hz": args.rate_hz, "window_s": round(window_s, 2)}
        row |= _summary(sent, z_at, r_at, window_s)
        row["bridge_cpu_pct"] = round(100.0 * ticks / os.sysconf("SC_CLK_TCK") / window_s, 1)
    return row


def _floor_publisher(args: argparse.Namespace) -> int:
    """The DDS floor's publisher (its own process): Odometry on ``/floor<k>`` for robots
    1..N at ``--rate-hz`` each, evenly spread, x = the monotonic time of publication (ns; the
    clock is system-wide), until ``--duration-s`` after its subscriber matched."""
    from nav_msgs.msg import Odometry

    from fleet.ros2.node import qos_profiles

    n = args.floor_publisher
    ros = RosSide("bench_floor_publisher", events_executor=args.events_executor)
    try:
        pubs = [
            ros.node.create_publisher(Odometry, f"/floor{rid}", qos_profiles().sensor)
            for rid in range(1, n + 1)
        ]
        pause = threading.Event()
        for _ in range(int(_DISCOVERY_S / 0.05)):
            if all(p.get_subscription_count() > 0 for p in pubs):
                break
            pause.wait(0.05)
        slot_ns = int(_NS / (args.rate_hz * n))
        start = time.monotonic_ns()
        for k in range(int(args.duration_s * args.rate_hz * n)):
            pause.wait(max(0.0, (start + k * slot_ns - time.monotonic_ns()) / _NS))
            msg = Odometry()
            msg.pose.pose.position.x = float(time.monotonic_ns())
            pubs[k % n].publish(msg)
    finally:
        ros.close()
    return 0


def _run_floor(n: int, args: argparse.Namespace) -> dict[str, Any]:
    """The DDS floor at ``n`` robots: an rclpy publisher process -> the same kind of subscriber,
    no fleet in between: what one ROS 2 hop costs here."""
    from nav_msgs.msg import Odometry

    lat_ms: list[float] = []
    lock = threading.Lock()

    def on_odom(msg: Odometry) -> None:
        now = time.monotonic_ns()
        with lock:
            lat_ms.append((now - msg.pose.pose.position.x) / 1e6)

    ros = RosSide(f"bench_floor_{n}", events_executor=args.events_executor)
    try:
        for rid in range(1, n + 1):
            ros.subscribe(Odometry, f"/floor{rid}", on_odom)
        argv = [
            sys.executable, "-m", "fleet.bench.ros2", "--floor-publisher", str(n),
            "--rate-hz", str(args.rate_hz), "--duration-s", str(args.duration_s),
            *(["--events-executor"] if args.events_executor else []),
        ]  # fmt: skip
        subprocess.run(argv, check=True, timeout=args.duration_s + _DISCOVERY_S + 10.0)
        threading.Event().wait(_DRAIN_S)
    finally:
        ros.close()
    sent = int(args.duration_s * args.rate_hz * n)
    return {"floor_sent": sent, "floor_received": len(lat_ms), "floor_ms": percentiles(lat_ms)}


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10.0)


def format_table(summary: dict[str, Any]) -> str:
    """The table ``fleet bench ros2`` prints: one row per robot count."""
    table = Table(
        [
            Column("N", 3),
            Column("sent", 6),
            Column("zenoh p50", 9, fmt=".3f", before=GROUP),
            Column("p99", 7, fmt=".3f"),
            Column("ros2 p50", 9, fmt=".3f", before=GROUP),
            Column("p99", 7, fmt=".3f"),
            Column("added p50", 9, fmt=".3f", before=GROUP),
            Column("p99", 7, fmt=".3f"),
            Column("DDS floor p50", 13, fmt=".3f", before=GROUP),
            Column("p99", 7, fmt=".3f"),
            Column("msg/s", 7, fmt=".1f", before=GROUP),
            Column("drops", 5),
            Column("bridge CPU%", 11, fmt=".1f"),
        ]
    )
    rows = [
        (
            r["robots"], r["sent"], r["zenoh_ms"]["p50"], r["zenoh_ms"]["p99"],
            r["ros_ms"]["p50"], r["ros_ms"]["p99"], r["added_ms"]["p50"], r["added_ms"]["p99"],
            r["floor_ms"]["p50"], r["floor_ms"]["p99"], r["ros_msgs_per_s"], r["ros_drops"],
            r["bridge_cpu_pct"],
        )
        for r in summary["rows"]
    ]  # fmt: skip
    m = summary["meta"]
    notes = [
        "latencies in ms, publication -> subscriber callback (same process, monotonic clock); "
        "added: ROS 2 arrival minus Zenoh arrival of the same pose; DDS floor: an rclpy "
        "publisher process -> the same subscriber, no fleet (one ROS 2 hop here)",
        f"synthetic poses at {m['rate_hz']:g} Hz per robot for {m['duration_s']:g} s; Python "
        f"{m['python']} {m['machine']}, {m['cpus']} CPUs, load average {m['load_average']}",
    ]
    return table.text(rows, notes=notes)


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``fleet bench ros2``."""
    p = bench_parser("ros2", __doc__)
    p.add_argument(
        "--robots",
        type=comma_list(integer(ge=1, le=100)),
        default=[3, 24],
        metavar="N,N,...",
        help="robot counts (default 3,24)",
    )
    p.add_argument(
        "--duration-s",
        type=number(gt=0.0, le=600.0),
        default=20.0,
        metavar="S",
        help="measurement window per robot count (s, default 20)",
    )
    p.add_argument(
        "--rate-hz",
        type=number(gt=0.0, le=100.0),
        default=10.0,
        metavar="HZ",
        help="poses per second per robot (default 10, the agents' rate)",
    )
    p.add_argument(
        "--events-executor",
        action="store_true",
        help="the ROS 2 subscriber spins rclpy's experimental EventsExecutor (C++) instead of "
        "the SingleThreadedExecutor",
    )
    p.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    p.add_argument(
        "--floor-publisher", type=integer(ge=0, le=100_000), default=0, help=argparse.SUPPRESS
    )
    add_output_options(p, out_default=DEFAULT_OUT, out_help="results folder")
    return p


def _inside(args: argparse.Namespace) -> int:
    """The runs, in the namespace: one JSON line of rows on stdout."""
    workdir = Path(args.out)
    rows = [_run_one(n, args, workdir) | _run_floor(n, args) for n in args.robots]
    print(json.dumps(rows))
    return 0


def require_loopback_only() -> None:
    """Refuse to start ROS 2 here unless this is a namespace with loopback alone and DDS kept
    to this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``): no DDS packet may leave.

    Raises:
        BenchError: another interface is up here, or discovery is not kept local.
    """
    try:
        # This namespace's interfaces (sysfs would show the one it was mounted in).
        interfaces = sorted(name for _index, name in socket.if_nameindex())
    except OSError as exc:
        raise BenchError(f"cannot list the network interfaces: {exc}") from None
    if interfaces != ["lo"]:
        raise BenchError(
            f"ROS 2 runs only in a loopback-only namespace (interfaces here: {interfaces}); "
            "run `fleet bench ros2` without the internal flags"
        )
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        raise BenchError("ROS 2 runs only with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST")


def main(argv: list[str] | None = None) -> int:
    """``fleet bench ros2``: re-runs itself (``--inside``) in a loopback-only namespace."""
    args = build_parser().parse_args(argv)
    if args.floor_publisher or args.inside:
        require_loopback_only()
    if args.floor_publisher:
        return _floor_publisher(args)
    if args.inside:
        return _inside(args)
    reason = loopback_unavailable()
    if reason is not None:
        raise BenchError(reason)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="fleet-bench-ros2-") as tmp:
        env = {**os.environ, **dds_env(write_profile(Path(tmp)), _DOMAIN_ID)}
        argv_inside = [
            sys.executable, "-m", "fleet.bench.ros2", "--inside", "--out", tmp,
            "--robots", ",".join(map(str, args.robots)), "--duration-s", str(args.duration_s),
            "--rate-hz", str(args.rate_hz),
            *(["--events-executor"] if args.events_executor else []),
        ]  # fmt: skip
        timeout_s = len(args.robots) * (args.duration_s + _DISCOVERY_S + 30.0)
        done = run_in_loopback(argv_inside, env, timeout_s)
        if done.returncode != 0:
            raise BenchError(f"the run in the namespace failed: {done.stderr.strip()[-500:]}")
    summary = {
        "meta": {
            "bench": "ros2",
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "load_average": [round(x, 2) for x in os.getloadavg()],
            "duration_s": args.duration_s,
            "rate_hz": args.rate_hz,
            "total_wall_s": round(time.monotonic() - t0, 1),
            "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        },
        "rows": json.loads(done.stdout.strip().splitlines()[-1]),
    }
    text = format_table(summary)
    (args.out / "results.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    (args.out / "table.txt").write_text(text + "\n", encoding="utf-8")
    print(json.dumps(summary, indent=2) if args.json else text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
