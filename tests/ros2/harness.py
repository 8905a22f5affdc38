"""The ROS 2 tests' harness: run inside a network namespace that has only loopback
(``unshare -n``, ``ip link set lo up``), it starts the fleet's processes and ``fleet ros2``,
checks them with a third-party rclpy node and a plain Zenoh session, and prints one JSON
object on its last line. Every process it starts is stopped by PID before it exits.

``python harness.py stream OUT_DIR``: ``fleet run case3``, the bridge, and a ROS 2 subscriber of
every robot's odometry and sonar, compared with the fleet's own Zenoh poses; then
``/fleet/estop`` True and False from ROS 2.

``python harness.py teleop OUT_DIR``: ``fleet sim`` with one robot, its agent with and then
without ``--allow-teleop``, the bridge, and a ROS 2 ``cmd_vel`` publisher.

``python harness.py secure OUT_DIR``: a secured fleet (mutual TLS, the router's access control)
of two robots, a bridge with the operator certificate on ROS_DOMAIN_ID D and one with the
simulator's on D + 1, each with its own ROS 2 ``/fleet/estop`` publisher.

``python harness.py link OUT_DIR [MODEL [ranges|scan]]``: ``fleet sim`` with three robots
(deploy/turtlebot3.toml, robot 2 of ``MODEL``, p3dx by default), ``ros_robot.py`` on robot 2's
port as a ROS 2 robot in ``/robot2`` (a Range a disc, or a LaserScan), agents 1 and 3 on the
simulator's ports and agent 2 on ``ros2:/robot2``, the master; until every robot reports
``reached``: goal errors from the simulator's truth, contacts.

``python harness.py cmdvel OUT_DIR``: ``fleet sim`` with one robot and ``ros_robot.py`` on it; a
ROS 2 ``cmd_vel`` publisher drives it, then falls silent (the node's cmd_vel timeout stops it).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from contextlib import ExitStack
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # testkit, simkit
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "security"))  # securekit

from geometry_msgs.msg import PointStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2, Range
from std_msgs.msg import Bool, String
from visualization_msgs.msg import MarkerArray

from fleet.bench.ros2 import RosSide, reliable_qos
from fleet.bus import DropCounter, free_port, free_port_block, open_session, subscribe_typed
from fleet.schemas import keys
from fleet.schemas.config import (
    Scenario,
    ZenohSettings,
    dump_scenario,
    load_scenario,
    parse_scenario,
)
from fleet.schemas.messages import Pose, RobotStatus, SimTruth
from fleet.signals import stop_on_signals
from testkit import fleet_argv, stop_processes, wait_for

_ROBOTS = (1, 2, 3)
_WINDOW_S = 5.0


class Procs:
    """Processes started with their output in ``OUT/<name>.log``; all stopped at close."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, *argv: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        with (self.out / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen(
                fleet_argv(*argv), stdout=log, stderr=subprocess.STDOUT, env=env or os.environ
            )
        self.procs.append(proc)
        return proc

    def log(self, name: str) -> str:
        path = self.out / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def close(self) -> None:
        stop_processes(self.procs)


class FleetSide:
    """A Zenoh client of the run's router: every robot's poses, newest statuses, sim truth."""

    def __init__(
        self, stack: ExitStack, endpoint: str, fleet: str, settings: ZenohSettings | None = None
    ) -> None:
        settings = settings or ZenohSettings(connect=(endpoint,), multicast_scouting=False)
        self.session = stack.enter_context(open_session(settings, wait_s=10.0, retry=False))
        self._lock = threading.Lock()
        self.poses: dict[int, list[Pose]] = defaultdict(list)
        self.status: dict[int, RobotStatus] = {}
        self.status_at: dict[int, int] = {}
        self.truth: SimTruth | None = None
        drops = DropCounter()
        for sub in (
            subscribe_typed(self.session, keys.all_robots(fleet, "pose"), Pose, self._pose, drops),
            subscribe_typed(
                self.session, keys.all_robots(fleet, "status"), RobotStatus, self._status, drops
            ),
            subscribe_typed(self.session, keys.sim_truth(fleet), SimTruth, self._truth, drops),
        ):
            stack.callback(sub.undeclare)

    def _pose(self, msg: Pose, _key: str) -> None:
        with self._lock:
            self.poses[msg.robot_id].append(msg)

    def _status(self, msg: RobotStatus, _key: str) -> None:
        with self._lock:
            self.status[msg.robot_id] = msg
            self.status_at[msg.robot_id] = time.monotonic_ns()

    def all_linked(self, ids: tuple[int, ...]) -> bool:
        with self._lock:
            return all(rid in self.status and self.status[rid].link_up for rid in ids)

    def statuses_after(self, after_ns: int, ids: tuple[int, ...]) -> bool:
        """Whether every robot's newest status arrived after ``after_ns`` (monotonic ns)."""
        with self._lock:
            return all(self.status_at.get(rid, 0) > after_ns for rid in ids)

    def _truth(self, msg: SimTruth, _key: str) -> None:
        with self._lock:
            self.truth = msg

    def sim_time_ns(self) -> int | None:
        """The simulator's time in its newest truth message."""
        with self._lock:
            return self.truth.sim_time_ns if self.truth else None

    def all_reached(self, ids: tuple[int, ...]) -> bool:
        with self._lock:
            return all(rid in self.status and self.status[rid].reached for rid in ids)

    def newest_status(self, rid: int) -> RobotStatus | None:
        with self._lock:
            return self.status.get(rid)

    def all_estopped(self, engaged: bool, ids: tuple[int, ...]) -> bool:
        with self._lock:
            return all(rid in self.status and self.status[rid].estopped == engaged for rid in ids)

    def speeds(self) -> dict[int, float]:
        with self._lock:
            truth = self.truth
        return {r.robot_id: abs(r.v_m_s) for r in truth.robots} if truth else {}


def _yaw(msg: Odometry) -> float:
    q = msg.pose.pose.orientation
    return 2.0 * math.atan2(q.z, q.w)


def _match(ros: list[Odometry], fleet: list[Pose]) -> tuple[int, float]:
    """How many ROS odometry messages equal some fleet Pose of the same robot (x, y, theta, v,
    omega), and the largest difference of a matched one."""
    matched, worst = 0, 0.0
    for m in ros:
        p = m.pose.pose.position
        t = m.twist.twist
        best = min(
            (
                max(
                    abs(p.x - f.x_m),
                    abs(p.y - f.y_m),
                    abs(math.remainder(_yaw(m) - f.theta_rad, math.tau)),
                    abs(t.linear.x - f.v_m_s),
                    abs(t.angular.z - f.omega_rad_s),
                )
                for f in fleet
            ),
            default=math.inf,
        )
        if best < 1e-9:
            matched += 1
            worst = max(worst, best)
    return matched, worst


def _collect(ros: RosSide) -> tuple[dict[int, list[Odometry]], dict[int, list[PointCloud2]]]:
    odom: dict[int, list[Odometry]] = defaultdict(list)
    sonar: dict[int, list[PointCloud2]] = defaultdict(list)
    # Best effort as the bridge publishes, but deep: a stall of this test's own (Python) executor
    # on a loaded box must delay messages here, not overwrite them before they are counted.
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
    for rid in _ROBOTS:
        ros.subscribe(Odometry, f"/robot{rid}/RosAria/pose", odom[rid].append, deep)
        ros.subscribe(PointCloud2, f"/robot{rid}/RosAria/sonar", sonar[rid].append, deep)
    return odom, sonar


def _stream_checks(ros: RosSide, fleet: FleetSide) -> dict[str, Any]:
    odom, sonar = _collect(ros)
    # Past the start-up transient (processes still importing, discovery): a second of stream.
    started = wait_for(lambda: all(len(odom[r]) >= 10 and sonar[r] for r in _ROBOTS), 60.0)
    if not started or fleet.sim_time_ns() is None:
        return {"started": False}

    def counts() -> dict[int, tuple[int, int, int]]:
        return {r: (len(odom[r]), len(sonar[r]), len(fleet.poses[r])) for r in _ROBOTS}

    # Rates on the robots' clock (the simulator's time, from its truth), not the wall clock: a
    # loaded box slows the simulated world and with it the 10 Hz of every robot's SIPs.
    counts0, sim0 = counts(), fleet.sim_time_ns() or 0
    time.sleep(_WINDOW_S)  # a fixed measuring window, not a wait for a condition
    counts1, sim1 = counts(), fleet.sim_time_ns() or 0
    dt_s = (sim1 - sim0) / 1e9
    out: dict[str, Any] = {"started": True, "window_sim_s": dt_s, "robots": {}}
    for r in _ROBOTS:
        got = list(odom[r])
        # A message can reach ROS 2 before this process's own Zenoh subscriber has it: wait
        # (bounded) until the fleet side holds every pose the ROS side has.
        wait_for(lambda got=got, r=r: _match(got, list(fleet.poses[r]))[0] == len(got), 5.0)
        matched, worst = _match(got, list(fleet.poses[r]))
        rates = [(c1 - c0) / dt_s for c0, c1 in zip(counts0[r], counts1[r], strict=True)]
        out["robots"][str(r)] = {
            "odom_hz": rates[0],
            "sonar_hz": rates[1],
            "fleet_hz": rates[2],
            "odom": len(got),
            "matched": matched,
            "worst": worst,
            "frame": got[-1].header.frame_id,
            "child": got[-1].child_frame_id,
            "sonar_frame": sonar[r][-1].header.frame_id,
            "sonar_points": max(c.width for c in sonar[r]),
        }
    return out


def _extras_checks(ros: RosSide) -> dict[str, Any]:
    """Goal, status, a disc's Range (--sonar-ranges) and the markers, as a late subscriber."""
    got: dict[str, list[Any]] = defaultdict(list)
    ros.subscribe(PointStamped, "/robot1/goal", got["goal"].append, reliable_qos(1, True))
    ros.subscribe(String, "/robot1/status", got["status"].append, reliable_qos())
    ros.subscribe(Range, "/robot1/RosAria/sonar/disc3", got["range"].append)
    ros.subscribe(MarkerArray, "/fleet/markers", got["markers"].append, reliable_qos(1, True))
    wait_for(lambda: all(got[k] for k in ("goal", "status", "range", "markers")), 10.0)
    goal = got["goal"][-1] if got["goal"] else None
    status = json.loads(got["status"][-1].data) if got["status"] else {}
    rng = got["range"][-1] if got["range"] else None
    markers = got["markers"][-1].markers if got["markers"] else []
    return {
        "goal": [goal.header.frame_id, goal.point.x, goal.point.y] if goal else None,
        "status_goal": [status.get("goal_x_m"), status.get("goal_y_m")],
        "status_keys": sorted(status),
        "range": [rng.header.frame_id, rng.min_range, rng.max_range] if rng else None,
        "markers": sorted({(m.ns, m.id) for m in markers}),
        "marker_frames": sorted({m.header.frame_id for m in markers}),
    }


def _estop_checks(ros: RosSide, fleet: FleetSide) -> dict[str, Any]:
    pub = ros.node.create_publisher(Bool, "/fleet/estop", reliable_qos())
    wait_for(lambda: pub.get_subscription_count() > 0, 10.0)
    t0 = time.monotonic()
    pub.publish(Bool(data=True))
    engaged = wait_for(lambda: fleet.all_estopped(True, _ROBOTS), 5.0)
    engage_s = time.monotonic() - t0
    still = wait_for(lambda: max(fleet.speeds().values(), default=1.0) < 1e-3, 10.0)
    latched: list[bool] = []
    ros.subscribe(Bool, "/fleet/estop", lambda m: latched.append(m.data), reliable_qos(1, True))
    wait_for(lambda: latched, 5.0)
    pub.publish(Bool(data=False))
    released = wait_for(lambda: fleet.all_estopped(False, _ROBOTS), 5.0)
    return {
        "engaged": bool(engaged),
        "engage_s": engage_s,
        "stopped": bool(still),
        "speeds": fleet.speeds(),
        "latched": latched[:1],
        "released": bool(released),
    }


def stream(out: Path) -> dict[str, Any]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fleet_name = f"ros{os.getpid()}"
    procs = Procs(out)
    with ExitStack() as stack:
        stack.callback(procs.close)
        procs.start(
            "run", "run", "case3", "--fleet", fleet_name, "--zenoh-listen", endpoint,
            "--out", str(out / "run"), "--quiet",
        )  # fmt: skip
        fleet = FleetSide(stack, endpoint, fleet_name)
        bridge = procs.start(
            "bridge", "ros2", "--fleet", fleet_name, "--zenoh-connect", endpoint,
            "--robots", ",".join(map(str, _ROBOTS)), "--sonar-ranges",
        )  # fmt: skip
        ros = RosSide("third_party")
        stack.callback(ros.close)
        result = _stream_checks(ros, fleet)
        if result.get("started"):
            result["extras"] = _extras_checks(ros)
            result["estop"] = _estop_checks(ros, fleet)
        bridge.terminate()
        result["bridge_exit"] = bridge.wait(timeout=10.0)
    result["bridge_log"] = procs.log("bridge")[-3000:]
    return result


def main() -> int:
    from fleet.bench.ros2 import require_loopback_only

    require_loopback_only()  # never a ROS 2 participant outside the test's namespace
    mode, out = sys.argv[1], Path(sys.argv[2])
    out.mkdir(parents=True, exist_ok=True)
    with stop_on_signals():
        modes = {"stream": stream, "teleop": teleop, "secure": secure, "cmdvel": cmdvel}
        result = link(out, *sys.argv[3:]) if mode == "link" else modes[mode](out)
    print(json.dumps(result))
    return 0


def teleop(out: Path) -> dict[str, Any]:
    from simkit import Rig

    procs = Procs(out)
    result: dict[str, Any] = {}
    with Rig(out, ()) as rig, ExitStack() as stack:
        stack.callback(procs.close)
        ros = RosSide("teleop_client")
        stack.callback(ros.close)
        pub = ros.node.create_publisher(Twist, "/robot1/RosAria/cmd_vel", reliable_qos())
        bridge = procs.start("bridge", "ros2", "--config", str(rig.cfg), env=rig.env)
        wait_for(lambda: pub.get_subscription_count() > 0, 20.0)
        for allow in (True, False):
            agent_argv = ["agent", "--config", str(rig.cfg), "--robot", "1", "--no-pose-file"]
            name = f"agent-{'allow' if allow else 'deny'}"
            agent = rig.start(name, *agent_argv, *(["--allow-teleop"] if allow else []))
            wait_for(lambda n=name: "link up" in rig.log(n), 30.0)
            truth0 = rig.truth()
            start = (truth0.x_m, truth0.y_m) if truth0 else (math.nan, math.nan)
            t_end = time.monotonic() + 2.0
            twist = Twist()
            twist.linear.x, twist.angular.z = 0.3, 0.0

            def drive(t_end: float = t_end, msg: Twist = twist) -> bool:
                pub.publish(msg)
                return time.monotonic() >= t_end

            wait_for(drive, 5.0, poll_s=0.1)  # 10 Hz cmd_vel for 2 s
            wait_for(lambda: rig.truth() is not None and abs(rig.truth().v_m_s) < 1e-3, 20.0)
            end = rig.truth()
            moved = math.hypot(end.x_m - start[0], end.y_m - start[1]) if end else math.nan
            status = next(
                (
                    json.loads(line)
                    for line in subprocess.run(
                        fleet_argv("status", "--config", str(rig.cfg), "--json"),
                        capture_output=True, text=True, timeout=30, env=rig.env,
                    ).stdout.splitlines()
                ),
                {},
            )  # fmt: skip
            result["allow" if allow else "deny"] = {
                "moved_m": moved,
                "teleop_accepted": status.get("teleop_accepted"),
                "teleop_rejected": status.get("teleop_rejected"),
            }
            stop_processes([agent])
        garbage = Twist()
        garbage.linear.x = math.nan
        for _ in range(5):
            pub.publish(garbage)
        result["garbage_logged"] = wait_for(
            lambda: procs.log("bridge").count("cmd_vel not finite") == 1, 5.0
        )
        bridge.send_signal(signal.SIGINT)
        result["bridge_exit"] = bridge.wait(timeout=10.0)
    result["bridge_log"] = procs.log("bridge")[-3000:]
    return result


def _secure_fleet(stack: ExitStack, root: Path, procs: Procs) -> tuple[Path, FleetSide, str]:
    """Router, simulator and two agents of a secured fleet; (config, observer, fleet name)."""
    from securekit import TWO_ROBOTS, make_certs, write_config

    from fleet.bus import free_port_block

    make_certs(root / "certs")
    (root / "two.toml").write_text(TWO_ROBOTS, encoding="utf-8")
    fleet_name, endpoint = f"sec{os.getpid()}", f"tls/127.0.0.1:{free_port()}"
    base = free_port_block(2)
    config = write_config(root / "fleet.toml", fleet_name, endpoint, base, scenario="two.toml")
    cfg = ("--config", str(config))
    procs.start("router", "router", *cfg, "--zenoh-listen", endpoint)
    wait_for(lambda: "listening on" in procs.log("router"), 20.0)
    procs.start("sim", "sim", str(root / "two.toml"), *cfg, "--port-base", str(base))
    for rid in (1, 2):
        procs.start(f"agent{rid}", "agent", *cfg, "--robot", str(rid), "--no-pose-file")
    from securekit import client, tls_of

    settings = client(endpoint, tls_of(root / "certs", "operator"))
    fleet = FleetSide(stack, endpoint, fleet_name, settings)
    return config, fleet, fleet_name


def secure(out: Path) -> dict[str, Any]:
    domain = int(os.environ["ROS_DOMAIN_ID"])
    procs = Procs(out)
    ids = (1, 2)
    with ExitStack() as stack:
        stack.callback(procs.close)
        config, fleet, _name = _secure_fleet(stack, out, procs)
        up = wait_for(lambda: fleet.all_linked(ids), 60.0)
        bridges = {
            "operator": procs.start("bridge-operator", "ros2", "--config", str(config)),
            "sim": procs.start(
                "bridge-sim", "ros2", "--config", str(config),
                env={**os.environ, "FLEET_CERT_NAME": "sim", "ROS_DOMAIN_ID": str(domain + 1)},
            ),
        }  # fmt: skip
        pubs = {}
        for who, dom in (("operator", domain), ("sim", domain + 1)):
            ros = RosSide(f"estop_{who}", domain_id=dom)
            stack.callback(ros.close)
            pubs[who] = ros.node.create_publisher(Bool, "/fleet/estop", reliable_qos())
        wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 20.0)
        pubs["operator"].publish(Bool(data=True))
        engaged = wait_for(lambda: fleet.all_estopped(True, ids), 5.0)
        pubs["sim"].publish(Bool(data=False))
        denied = wait_for(lambda: "release NOT CONFIRMED" in procs.log("bridge-sim"), 10.0)
        after_ns = time.monotonic_ns()
        wait_for(lambda: fleet.statuses_after(after_ns, ids), 5.0)
        still = fleet.all_estopped(True, ids)
        pubs["operator"].publish(Bool(data=False))
        released = wait_for(lambda: fleet.all_estopped(False, ids), 5.0)
        for bridge in bridges.values():
            bridge.terminate()
        exits = {who: b.wait(timeout=10.0) for who, b in bridges.items()}
    return {
        "up": bool(up),
        "engaged": bool(engaged),
        "denied_logged": bool(denied),
        "still_estopped": still,
        "released": bool(released),
        "bridge_exits": exits,
        "bridge_sim_log": procs.log("bridge-sim")[-2000:],
    }


# --------------------------------------------------------------------------- mode "link"

_REPO = Path(__file__).resolve().parents[2]
_ROS_ROBOT = Path(__file__).with_name("ros_robot.py")
_LINKED = 2  # the robot a ros2: link drives
# A ROS 2 robot lives on the wall clock (its cmd_vel timeout, the link's 10 Hz cmd_vel): the
# simulated world runs at the same pace.
_LINK_TIME_SCALE = 1.0
_REACH_S = 120.0


def start_ros_robot(procs: Procs, name: str, port: int, *argv: str) -> subprocess.Popen:
    """``ros_robot.py --port PORT ARGV`` with its output in ``OUT/<name>.log``, stopped (by PID)
    with the other processes."""
    cmd = [sys.executable, str(_ROS_ROBOT), "--port", str(port), *argv]
    with (procs.out / f"{name}.log").open("wb") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    procs.procs.append(proc)
    return proc


def link_scenario(out: Path, model: str) -> Scenario:
    """deploy/turtlebot3.toml with robot 2 of ``model``, validated and written to
    ``OUT/scenario.toml``."""
    base = load_scenario(_REPO / "deploy" / "turtlebot3.toml")
    robots = tuple(
        r.model_copy(update={"model": model}) if r.id == _LINKED else r for r in base.robots
    )
    text = dump_scenario(base.model_copy(update={"robots": robots}))
    scenario = parse_scenario(text, f"deploy/turtlebot3.toml with robot {_LINKED} a {model}")
    (out / "scenario.toml").write_text(text, encoding="utf-8")
    return scenario


def link_config(out: Path, fleet: str, endpoint: str, port_base: int, ids: tuple[int, ...]) -> Path:
    """The run's fleet.toml: robot 2 on ``ros2:/robot2``, the others on the simulator's ports
    (robot k's is ``port_base`` + its index); every process a client of ``endpoint``."""
    lines = [
        f'fleet = "{fleet}"',
        f'scenario = "{out / "scenario.toml"}"',
        'mode = "centralized"',
        "[zenoh]",
        'mode = "client"',
        f'connect = ["{endpoint}"]',
        "multicast_scouting = false",
    ]
    for k, rid in enumerate(ids):
        link = f"ros2:/robot{rid}" if rid == _LINKED else f"tcp:127.0.0.1:{port_base + k}"
        lines += ["[[robots]]", f"id = {rid}", f'link = "{link}"']
    path = out / "fleet.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _start_link_fleet(
    procs: Procs, stack: ExitStack, out: Path, scenario: Scenario, robot_args: tuple[str, ...]
) -> tuple[FleetSide, subprocess.Popen]:
    """Router, simulator, the ROS 2 robot on robot 2's port, every agent and the master; the
    run's observer and the ROS 2 robot's process."""
    ids = scenario.ids
    endpoint, fleet_name = f"tcp/127.0.0.1:{free_port()}", f"link{os.getpid()}"
    port_base = free_port_block(len(ids))
    config = str(link_config(out, fleet_name, endpoint, port_base, ids))
    procs.start("router", "router", "--zenoh-listen", endpoint)
    wait_for(lambda: "listening on" in procs.log("router"), 20.0)
    fleet = FleetSide(stack, endpoint, fleet_name)
    procs.start(
        "sim", "sim", str(out / "scenario.toml"), "--port-base", str(port_base),
        "--fleet", fleet_name, "--zenoh-connect", endpoint,
        "--time-scale", f"{_LINK_TIME_SCALE:g}",
    )  # fmt: skip
    wait_for(lambda: f"robot {ids[-1]} (" in procs.log("sim"), 30.0)  # every port listens
    ns = f"/robot{_LINKED}"
    port = port_base + ids.index(_LINKED)
    robot = start_ros_robot(procs, "ros_robot", port, "--ns", ns, *robot_args)
    for rid in ids:
        procs.start(
            f"agent{rid}", "agent", "--config", config, "--robot", str(rid),
            "--no-pose-from-sim", "--assume-start", "--no-pose-file",
        )  # fmt: skip
    rate_hz = f"{10.0 * _LINK_TIME_SCALE:g}"  # one round per SIP, as fleet run does
    procs.start("master", "master", "--config", config, "--rate-hz", rate_hz)
    return fleet, robot


def _goal_errors(fleet: FleetSide, scenario: Scenario) -> dict[str, Any]:
    """Per robot: the simulator's true position against the goal its agent holds, and that goal
    against eq. (2)'s closed form (``testkit.reference_goals``)."""
    import numpy as np

    from fleet.control.spec import fleet_spec
    from testkit import reference_goals

    spec = fleet_spec(scenario)
    starts = np.array([r.start_m for r in scenario.robots], dtype=float)
    expected = reference_goals(spec.adjacency, starts, spec.offsets_m)
    truth = fleet.truth
    true_xy = {r.robot_id: (r.x_m, r.y_m) for r in truth.robots} if truth else {}
    out: dict[str, Any] = {}
    for k, rid in enumerate(scenario.ids):
        status = fleet.newest_status(rid)
        goal = (status.goal_x_m, status.goal_y_m) if status and status.has_goal else None
        xy = true_xy.get(rid)
        out[str(rid)] = {
            "goal": goal,
            "true": xy,
            "goal_error_m": math.dist(xy, goal) if xy and goal else None,
            "goal_vs_eq2_m": math.dist(goal, expected[k]) if goal else None,
        }
    return out


def link(out: Path, model: str = "p3dx", sensors: str = "ranges") -> dict[str, Any]:
    """Mode "link": robot 2 of ``model`` a ROS 2 robot with one Range a disc (``sensors``
    "ranges") or a LaserScan ("scan")."""
    if sensors not in ("ranges", "scan"):
        raise ValueError(f"sensors {sensors!r} is neither 'ranges' nor 'scan'")
    scenario = link_scenario(out, model)
    ids = scenario.ids
    procs = Procs(out)
    result: dict[str, Any] = {
        "model": model,
        "sensors": sensors,
        "tolerance_m": scenario.goal_tolerance_m,
    }
    with ExitStack() as stack:
        stack.callback(procs.close)
        robot_args = ("--scenario", str(out / "scenario.toml"))
        robot_args += ("--scan",) if sensors == "scan" else ()
        fleet, robot = _start_link_fleet(procs, stack, out, scenario, robot_args)
        # Time to reach: from every agent's link up (the master's goals come right after).
        wait_for(lambda: fleet.all_linked(ids) or robot.poll() is not None, 60.0)
        result["linked"] = fleet.all_linked(ids)
        result["ros_robot_up"] = "up:" in procs.log("ros_robot")
        t0, sim0 = time.monotonic(), fleet.sim_time_ns() or 0
        reached = wait_for(lambda: fleet.all_reached(ids), _REACH_S if result["linked"] else 0.0)
        result["reach_wall_s"] = time.monotonic() - t0
        result["reach_sim_s"] = ((fleet.sim_time_ns() or 0) - sim0) / 1e9
        result["reached"] = {
            str(rid): bool((s := fleet.newest_status(rid)) and s.reached) for rid in ids
        }
        result["all_reached"] = bool(reached)
        # Goal errors where the robots come to rest.
        result["still"] = bool(
            reached and wait_for(lambda: max(fleet.speeds().values(), default=1.0) < 1e-3, 10.0)
        )
        result["robots"] = _goal_errors(fleet, scenario)
        truth = fleet.truth
        result["contacts_robot_robot"] = truth.contacts_robot_robot if truth else None
        result["contacts_robot_obstacle"] = truth.contacts_robot_obstacle if truth else None
        robot.terminate()
        result["ros_robot_exit"] = robot.wait(timeout=10.0)
    result["agent2_log"] = procs.log(f"agent{_LINKED}")[-3000:]
    result["ros_robot_log"] = procs.log("ros_robot")[-2000:]
    return result


# --------------------------------------------------------------------------- mode "cmdvel"


def _drive_for(pub: Any, twist: Twist, duration_s: float) -> None:
    """Publish ``twist`` at 10 Hz for ``duration_s`` (s)."""
    t_end = time.monotonic() + duration_s

    def publish() -> bool:
        pub.publish(twist)
        return time.monotonic() >= t_end

    wait_for(publish, duration_s + 5.0, poll_s=0.1)


def cmdvel(out: Path) -> dict[str, Any]:
    from simkit import Rig

    procs = Procs(out)
    result: dict[str, Any] = {}
    with Rig(out, ()) as rig, ExitStack() as stack:
        stack.callback(procs.close)
        wait_for(lambda: "robot 1 (" in rig.log("sim"), 30.0)
        robot = start_ros_robot(procs, "ros_robot", rig.base, "--ns", "/robot1")
        ros = RosSide("cmdvel_client")
        stack.callback(ros.close)
        odom: list[Odometry] = []
        ranges: list[Range] = []
        ros.subscribe(Odometry, "/robot1/odom", odom.append)
        ros.subscribe(Range, "/robot1/sonar/disc0", ranges.append)
        pub = ros.node.create_publisher(Twist, "/robot1/cmd_vel", reliable_qos())
        result["up"] = bool(wait_for(lambda: pub.get_subscription_count() > 0 and odom, 30.0))
        garbage = Twist()
        garbage.linear.x = math.nan
        _drive_for(pub, garbage, 0.5)
        result["garbage_speed"] = abs(rig.truth().v_m_s) if rig.truth() else None
        twist = Twist()
        twist.linear.x = 0.3
        speeds: list[float] = []

        def drive_and_watch(t_end: float = time.monotonic() + 1.5) -> bool:
            pub.publish(twist)
            truth = rig.truth()
            speeds.append(abs(truth.v_m_s) if truth else 0.0)
            return time.monotonic() >= t_end

        wait_for(drive_and_watch, 10.0, poll_s=0.1)
        silent_at = time.monotonic()
        still = wait_for(lambda: rig.truth() is not None and abs(rig.truth().v_m_s) < 1e-3, 10.0)
        result["stopped_after_s"] = time.monotonic() - silent_at if still else None
        # The simulator (time scale 5) may stop the robot first, by its own 2 s (sim) watchdog,
        # while a loaded box stalls the node: the node's timeout then fires when it runs again.
        wait_for(lambda: "cmd_vel timeout: stopped" in procs.log("ros_robot"), 5.0)
        result["max_speed_m_s"] = max(speeds, default=0.0)
        last = odom[-1]
        result["odom_frames"] = [last.header.frame_id, last.child_frame_id]
        result["odom_v_m_s"] = max(m.twist.twist.linear.x for m in odom)
        result["range"] = [ranges[-1].min_range, ranges[-1].max_range] if ranges else None
        robot.terminate()
        result["ros_robot_exit"] = robot.wait(timeout=10.0)
    result["ros_robot_log"] = procs.log("ros_robot")[-2000:]
    return result


if __name__ == "__main__":
    sys.exit(main())
