"""``fleet run SCENARIO --mode M``: the whole distributed system as separate OS processes.

The runner opens the fleet's router (:func:`fleet.bus.open_router`, what ``fleet router`` runs)
on a fresh loopback port (multicast scouting off); ``fleet sim``, one ``fleet agent`` per robot
and, except in decentralized mode, ``fleet master`` are its clients. The runner records the
simulator's ground truth and the goals, shows a progress line, stops when every robot has held
its goal for a second (simulated) or the scenario's time limit (simulated) passes, then stops
every child (SIGTERM, then SIGKILL) and writes the report.

A run normally stops on goals; with ``stop_on_goals`` off it goes on until its
:data:`RunHook` stops it (a benchmark's measurement window, :mod:`fleet.bench.window`) or the
time limit passes. ``link_delay_ms`` is passed to every agent as ``--link-delay-ms``
(link-delay emulation, see :mod:`fleet.agent.process`).

Secured runs (``LaunchOptions.secure``, ``fleet run --secure``, ``fleet bench latency --secure``)
make a fresh fleet CA and every process's certificate in ``<out>/certs``
(:func:`fleet.security.authority.issue_fleet`: router, master, sim, ``robot-<id>`` per robot,
operator), write a ``[security]`` section into the run's ``fleet.toml``, and open the runner's
router on a ``tls/`` endpoint with mutual TLS and the access control generated from that config
(:func:`fleet.security.acl.access_control`), as ``fleet router --config`` does. Every child reads
its certificate from the config (``FLEET_CERT_NAME`` set to its own name: ``sim``, ``master``,
``robot-<id>``; ``operator`` for ``--record`` / ``--view``). The runner's own monitoring
subscriptions are local to the router session, as in a plain run, so they cross no TLS link.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import shutil
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zenoh

from fleet.bus import (
    DropCounter,
    free_port,
    free_port_block,
    open_router,
    open_session,
    router_settings,
    subscribe_typed,
)
from fleet.runner.errors import RunError
from fleet.runner.inproc import InprocResult
from fleet.runner.netns import NetnsGroup, RobotNetns
from fleet.runner.processes import Child, ProcessGroup
from fleet.runner.report import Outcome, RunRecorder, progress_line, write_outputs
from fleet.schemas import keys
from fleet.schemas.config import (
    BUILTIN_SCENARIOS,
    FleetConfig,
    FleetRobot,
    Scenario,
    ZenohSettings,
    dump_fleet_config,
    load_fleet_config,
)
from fleet.schemas.constants import DECENTRALIZED_CONTROLLER, SIP_PERIOD_S
from fleet.schemas.messages import Goal, RobotStatus, SimTruth
from fleet.schemas.security import CERT_NAME_ENV, SecurityConfig, TlsFiles, tls_endpoint
from fleet.security.acl import access_control
from fleet.security.authority import CA_CERT, issue_fleet
from fleet.security.limits import downsampling
from fleet.signals import poll_until, stop_on_signals
from fleet.sim_robot.world import World

__all__ = [
    "HookVerdict",
    "LaunchOptions",
    "RunHook",
    "RunSnapshot",
    "run_distributed",
]

log = logging.getLogger(__name__)

_POLL_S = 0.05
# A run stops on goals once every robot has held its goal this long (s, simulated): a robot
# that arrives fast may overshoot past the goal's hold band (a late stop on a loaded machine)
# and drive back, and the run must not end on the moment it passed through.
_SETTLE_S = 1.0


@dataclass(frozen=True)
class LaunchOptions:
    """A distributed run.

    Attributes:
        scenario_ref: built-in scenario name or TOML path (passed on to the children).
        scenario: the loaded scenario.
        mode: centralized, sequential or decentralized.
        out_dir: where report, CSV, figures and process logs go.
        time_scale: simulated seconds per wall second.
        seed: simulator seed.
        consensus: consensus style override ("goal" or "online"), None for the scenario's.
        navigator: a pipeline name (``fleet.control.navigator.NAVIGATORS``), passed to the master
            and, in decentralized mode, the agents (``--navigator``).
        progress: print a progress line on stderr.
        startup_timeout_s: wall time allowed for every robot to show up.
        stop_on_goals: stop once every robot holds its goal; off, the run goes on until
            ``hook`` stops it or the time limit passes.
        wall_limit_s: end the run (outcome ``timeout``) after this much wall time (s) whatever
            happens (None: start-up timeout + twice the scenario's time limit at the time scale
            + 10 s, a guard should the simulator stall).
        link_delay_ms: link-delay emulation passed to every agent (``--link-delay-ms``, ms).
        pose_from_sim: the agents anchor to the simulator's true pose at every connection
            (``--pose-from-sim``), so that a restarted simulator's robots are found; off
            (``--no-pose-from-sim --assume-start``), the agents start at the scenario's starts
            and a restarted agent resumes from its pose file, as after a crash on a real robot.
        router_process: run the fleet's router as a child process (``fleet router``, named
            "router") that the runner joins as a client, instead of in the runner itself, so
            that it can be killed and restarted (``fleet bench faults``).
        hook: called on the runner's thread every poll (50 ms) with the process group and a
            :class:`RunSnapshot`; it may stop, kill and restart children (fault injection) and
            returns a :class:`HookVerdict`: the children allowed to be down at that moment, and
            whether to end the run now.
        secure: mutual TLS and access control on every link (see the module docstring);
            certificates in ``<out>/certs`` (replaced if the folder exists). Not with
            ``router_process``.
        fleet: the fleet name (None: a fresh ``runNNNNNN``, so that runs side by side never
            hear each other).
        router_listen: more endpoints for the run's router to listen on (``tls/`` in a secured
            run), so that tools on other hosts can join the run.
        router_connect: routers for the run's router to connect to (it joins their network).
        multicast: multicast scouting on the run's router (default off).
        base_config: a fleet config whose ``[safety]``, ``[failover]`` and ``control_rate_hz``
            (the ones it sets) go into the run's ``fleet.toml``; its robots' links and Zenoh
            settings do not (the run's robots are the simulator's).
        netns: robot ``netns.robot_id``'s agent runs in that network namespace (made by the
            caller, :func:`fleet.runner.netns.robot_netns`): it joins the router over its LAN
            link (the router listens on ``netns.lan_host`` too) and its robot over its serial
            link (the simulator listens on ``netns.serial_host``, every robot's link goes
            there), so that its LAN link can be cut (``fleet bench faults``). Not with
            ``secure``.
    """

    scenario_ref: str
    scenario: Scenario
    mode: str
    out_dir: Path
    time_scale: float = 1.0
    seed: int = 0
    consensus: str | None = None
    navigator: str = "full"
    progress: bool = True
    startup_timeout_s: float = 60.0
    stop_on_goals: bool = True
    wall_limit_s: float | None = None
    link_delay_ms: float = 0.0
    record: bool = False
    view_port: int | None = None
    pose_from_sim: bool = True
    router_process: bool = False
    hook: RunHook | None = field(default=None, compare=False)
    secure: bool = False
    fleet: str | None = None
    router_listen: tuple[str, ...] = ()
    router_connect: tuple[str, ...] = ()
    multicast: bool = False
    base_config: FleetConfig | None = None
    netns: RobotNetns | None = None


@dataclass(frozen=True)
class RunSnapshot:
    """What a :data:`RunHook` sees of a distributed run.

    Attributes:
        wall_ns: the runner's monotonic clock (ns).
        sim_time_s: the simulator's time (s) in its newest truth message.
        speeds_m_s: robot id -> true speed |v| (m/s), newest truth.
        turn_rates_rad_s: robot id -> true turn rate |omega| (rad/s), newest truth.
        positions_m: robot id -> true position (x, y) (m), newest truth.
        goals: robot id -> newest goal message.
        statuses: robot id -> newest agent status.
        collisions: contact events so far (simulator truth).
    """

    wall_ns: int
    sim_time_s: float
    speeds_m_s: dict[int, float]
    turn_rates_rad_s: dict[int, float]
    positions_m: dict[int, tuple[float, float]]
    goals: dict[int, Goal]
    statuses: dict[int, RobotStatus]
    collisions: int


@dataclass(frozen=True)
class HookVerdict:
    """A :data:`RunHook`'s answer to one poll.

    Attributes:
        may_be_down: names of the children allowed to be down (stopped, killed) now.
        stop: end the run now with this outcome (None: go on).
        note: why the run ends, put in the report's notes (with ``stop``).
        hold: the run does not end on goals yet: the hook still watches something happen
            (a fault's recovery); the time limits still end it.
    """

    may_be_down: frozenset[str] = frozenset()
    stop: Outcome | None = None
    note: str = ""
    hold: bool = False


RunHook = Callable[[ProcessGroup, RunSnapshot], HookVerdict]


def _absolute_ref(ref: str) -> str:
    """A built-in name as is, a path made absolute: children resolve paths from other folders."""
    return ref if ref in BUILTIN_SCENARIOS else str(Path(ref).resolve())


@dataclass(frozen=True)
class _RunSite:
    """Where one run's processes meet.

    Attributes:
        fleet: the run's fleet name.
        endpoint: the run's router (``tcp/`` or, secured, ``tls/127.0.0.1:<port>``).
        port_base: robot k's simulator link listens on ``port_base + k``.
        config: the run's fleet.toml, which every child reads.
        truth_endpoint: where the simulator sends its ground truth: the router, or with
            ``router_process`` the runner's own listener.
    """

    fleet: str
    endpoint: str
    port_base: int
    config: Path
    truth_endpoint: str


def _fleet_toml(o: LaunchOptions, site: _RunSite) -> str:
    """The run's fleet.toml; ``o.secure`` adds ``[security]`` (certificates in ``certs/``
    beside it, the section's defaults); the robots' links go to the simulator (on the
    namespaced robot's serial host with ``o.netns``); ``o.base_config``'s safety, failover and
    sequential rate (those it sets) are kept."""
    kept = {"safety", "failover", "control_rate_hz"}
    base = o.base_config
    inherited = {} if base is None else {k: getattr(base, k) for k in base.model_fields_set & kept}
    link_host = "127.0.0.1" if o.netns is None else o.netns.serial_host
    # Validated, not constructed: mode and consensus are the caller's strings.
    config = FleetConfig.model_validate(
        {
            "fleet": site.fleet,
            "scenario": _absolute_ref(o.scenario_ref),
            "mode": o.mode,
            "consensus": o.consensus or o.scenario.consensus,
            "zenoh": ZenohSettings(
                mode="client", connect=(site.endpoint,), multicast_scouting=False
            ),
            "robots": tuple(
                FleetRobot(id=rid, link=f"tcp:{link_host}:{site.port_base + k}")
                for k, rid in enumerate(o.scenario.ids)
            ),
            **({"security": SecurityConfig()} if o.secure else {}),
            **inherited,
        }
    )
    return "# Written by fleet run: every process of this run reads it.\n" + dump_fleet_config(
        config
    )


@dataclass(frozen=True)
class _Security:
    """A secured run's router side: its TLS files, the access control and the rate limits
    (``downsampling``) it applies, as ``fleet router --config`` does."""

    tls: TlsFiles
    access_control: dict
    downsampling: list[dict]


def _secure_setup(o: LaunchOptions, config: Path) -> _Security:
    """Make ``<out>/certs`` (a new CA and every process's certificate, replacing an old folder)
    for the fleet of the run's ``config`` and generate its access control.

    Raises:
        RunError: with ``router_process`` (not supported), or the files cannot be made.
    """
    if o.router_process:
        raise RunError(
            "a secured run opens its router in the runner: secure and "
            "router_process do not go together"
        )
    fc = load_fleet_config(config)
    certs = o.out_dir / "certs"
    try:
        if certs.is_dir():
            shutil.rmtree(certs)
        issued = issue_fleet(
            certs, [r.id for r in fc.robots], fleet=fc.fleet, hosts=_router_hosts(o)
        )
    except OSError as exc:
        raise RunError(f"cannot make the run's certificates in {certs}: {exc}") from None
    router = issued["router"]
    tls = TlsFiles(
        ca=str((certs / CA_CERT).resolve()),
        cert=str(router.cert.resolve()),
        key=str(router.key.resolve()),
    )
    return _Security(tls, access_control(fc, o.scenario), downsampling(fc))


def _start(o: LaunchOptions, group: ProcessGroup, name: str, args: list[str], cert: str) -> Child:
    """Start child ``name``; in a secured run with ``FLEET_CERT_NAME`` = ``cert``, its
    certificate's name (so that an inherited value cannot give it another's)."""
    if o.secure:
        return group.start(name, args, {CERT_NAME_ENV: cert})
    return group.start(name, args)


class _Monitor:
    """Ground truth and goals from Zenoh into a :class:`RunRecorder` (on the runner's thread)."""

    def __init__(self, scenario: Scenario, recorder: RunRecorder) -> None:
        self.scenario = scenario
        self.recorder = recorder
        self.inbox: queue.Queue = queue.Queue(maxsize=10_000)
        self.drops = DropCounter()
        # A private world used only as a geometry probe for clearances and separations.
        self.probe = World(scenario, np.random.default_rng(0))
        self.sim_time_s = 0.0
        self.truth_seen = 0
        self.goals: dict[int, Goal] = {}
        self.dist: dict[int, float] = {}
        self.accepted: dict[int, int] = {}  # robot id -> commands accepted, from its status
        self.statuses: dict[int, RobotStatus] = {}

    def on_truth(self, msg: SimTruth, _key: str) -> None:
        self._offer(msg)

    def on_goal(self, msg: Goal, _key: str) -> None:
        self._offer(msg)

    def on_status(self, msg: RobotStatus, _key: str) -> None:
        self._offer(msg)

    def _offer(self, msg: object) -> None:
        try:
            self.inbox.put_nowait(msg)
        except queue.Full:
            self.drops.drop("monitor", "inbox full")

    def drain(self) -> None:
        """Process everything received so far."""
        for _ in range(self.inbox.qsize()):
            try:
                msg = self.inbox.get_nowait()
            except queue.Empty:
                return
            if isinstance(msg, SimTruth):
                self._truth(msg)
            elif isinstance(msg, RobotStatus):
                self.accepted[msg.robot_id] = msg.commands_accepted
                self.statuses[msg.robot_id] = msg
                if msg.robot_id in self.recorder.tracks:
                    self.recorder.robot_reported_contacts[msg.robot_id] = msg.contacts
                    self.recorder.robot_handovers[msg.robot_id] = msg.handovers
            elif isinstance(msg, Goal) and msg.robot_id in self.recorder.tracks:
                self.goals[msg.robot_id] = msg
                self.recorder.set_goal(msg.robot_id, msg.x_m, msg.y_m)
                self.recorder.mark_reached(msg.robot_id, self.sim_time_s, msg.reached)

    def snapshot(self) -> RunSnapshot:
        """The newest truth, goals and statuses, for a :data:`RunHook`."""
        speeds: dict[int, float] = {}
        turns: dict[int, float] = {}
        positions: dict[int, tuple[float, float]] = {}
        for rid, track in self.recorder.tracks.items():
            if track.rows:
                row = track.rows[-1]  # (t, x, y, theta, v, omega, odom x, y, theta)
                speeds[rid] = abs(float(row[4]))
                turns[rid] = abs(float(row[5]))
                positions[rid] = (float(row[1]), float(row[2]))
        return RunSnapshot(
            time.monotonic_ns(),
            self.sim_time_s,
            speeds,
            turns,
            positions,
            dict(self.goals),
            dict(self.statuses),
            self.recorder.collisions,
        )

    def _truth(self, msg: SimTruth) -> None:
        self.truth_seen += 1
        self.sim_time_s = msg.sim_time_ns / 1e9
        rec, probe = self.recorder, self.probe
        robots = [r for r in msg.robots if r.robot_id in rec.tracks]
        for r in robots:
            probe.set_pose(r.robot_id, r.x_m, r.y_m, r.theta_rad)
        # All pairs at once (vectorized): per-pair calls cost ~165 ms per message at 24 robots.
        index = {rid: k for k, rid in enumerate(self.scenario.ids)}
        rows = np.array([index[r.robot_id] for r in robots], dtype=int)
        seps = probe.robot_separations()[np.ix_(rows, rows)]  # inf on the diagonal
        clear = probe.obstacle_clearances()[rows]
        for k, r in enumerate(robots):
            sep = float(seps[k].min())
            rec.sample(
                self.sim_time_s,
                r.robot_id,
                (r.x_m, r.y_m, r.theta_rad, r.v_m_s, r.omega_rad_s),
                (r.odom_x_m, r.odom_y_m, r.odom_theta_rad),
                float(clear[k]),
                sep,
            )
            goal = rec.tracks[r.robot_id].goal
            if goal is not None:
                self.dist[r.robot_id] = math.dist(goal, (r.x_m, r.y_m))
        rec.collisions = msg.contacts_robot_robot + msg.contacts_robot_obstacle
        rec.contact_pairs.update(msg.contact_pairs)


def run_distributed(options: LaunchOptions) -> InprocResult:
    """Run the distributed system on ``options.scenario`` and write the report.

    Raises:
        RunError: the options do not go together, or the processes could not be started.
    """
    o = options
    _refuse_mismatched(o)
    wall0 = time.perf_counter()
    o.out_dir.mkdir(parents=True, exist_ok=True)
    site = _plan_site(o)
    site.config.write_text(_fleet_toml(o, site), encoding="utf-8")
    security = _secure_setup(o, site.config) if o.secure else None
    recorder = RunRecorder(o.scenario, o.mode, o.consensus or o.scenario.consensus, o.seed)
    recorder.navigator = o.navigator
    monitor = _Monitor(o.scenario, recorder)
    group = (
        ProcessGroup(o.out_dir / "logs")
        if o.netns is None
        else NetnsGroup(o.out_dir / "logs", {f"agent{o.netns.robot_id}": o.netns.namespace})
    )
    outcome = _run_processes(o, site, security, group, monitor)
    if outcome is Outcome.REACHED and not recorder.all_reached:
        outcome = Outcome.TIMEOUT
    _collect_latency(recorder, o.out_dir, o.scenario.ids)
    recorder.dropped_invalid += monitor.drops.count
    report = recorder.report(outcome, time.perf_counter() - wall0)
    report["time_scale"] = o.time_scale
    if o.secure:
        report["secure"] = True
    if o.link_delay_ms > 0:
        report["link_delay_ms"] = o.link_delay_ms
    report["processes"] = {
        c.name: {"pid": c.pid, "exit_code": c.exited(), "log": str(c.log_path)}
        for c in group.children
    }
    write_outputs(recorder, report, o.out_dir)
    return InprocResult(outcome, report, recorder, o.out_dir)


def _refuse_mismatched(o: LaunchOptions) -> None:
    """Raise :class:`RunError` for options that do not go together."""
    if o.netns is not None and o.secure:
        raise RunError(
            "a robot in a network namespace is for plain runs: netns and secure do not go together"
        )
    if o.secure and (o.router_connect or o.multicast):
        raise RunError(
            "a secured run's router joins no other router and does no multicast scouting "
            "(its access control covers this run's processes only)"
        )


def _plan_site(o: LaunchOptions) -> _RunSite:
    """The run's fleet name (``o.fleet`` or a fresh one), router port and robot link ports;
    announced on stderr with ``o.progress``."""
    rng = np.random.default_rng()
    fleet = o.fleet or f"run{rng.integers(1_000_000):06d}"
    endpoint = f"{'tls' if o.secure else 'tcp'}/127.0.0.1:{free_port()}"
    port_base = free_port_block(len(o.scenario.robots), rng)
    if o.progress:
        # Tools joining from elsewhere need the fleet name and where the router listens.
        where = ", ".join((endpoint, *o.router_listen))
        sys.stderr.write(f"fleet run: fleet {fleet}, router on {where}\n")
    # With a router process (which may be killed), truth comes straight from the simulator
    # over a link of its own, so that the runner sees the robots while the router is down.
    truth = f"tcp/127.0.0.1:{free_port()}" if o.router_process else endpoint
    return _RunSite(fleet, endpoint, port_base, o.out_dir / "fleet.toml", truth)


def _run_processes(
    o: LaunchOptions,
    site: _RunSite,
    security: _Security | None,
    group: ProcessGroup,
    monitor: _Monitor,
) -> Outcome:
    """Open the hub, subscribe ``monitor``, start every child, supervise the run and stop
    them all (also when anything on the way raises)."""
    with contextlib.ExitStack() as stack:
        interrupted = stack.enter_context(stop_on_signals())
        # Also when the hub's router child is up but its session is not (a signal meanwhile).
        stack.callback(group.stop)
        session = stack.enter_context(_open_hub(o, group, site.endpoint, security, interrupted))
        truth_session = session
        if o.router_process:
            truth_session = stack.enter_context(
                open_session(ZenohSettings(mode="peer", listen=(site.truth_endpoint,)))
            )
        entities = _subscribe_monitor(monitor, site.fleet, session, truth_session)
        try:
            _start_observers(o, group, session, site)
            _start_children(o, group, site)
            return _supervise(o, group, monitor, interrupted)
        finally:
            group.stop()
            monitor.drain()
            for e in entities:
                e.undeclare()


def _subscribe_monitor(
    monitor: _Monitor, fleet: str, session: zenoh.Session, truth_session: zenoh.Session
) -> list[zenoh.Subscriber]:
    """``monitor``'s subscriptions: the simulator's truth (on ``truth_session``), every
    robot's goal and status (always: the robots' own contact counters go into the report)."""
    d = monitor.drops
    return [
        subscribe_typed(truth_session, keys.sim_truth(fleet), SimTruth, monitor.on_truth, d),
        subscribe_typed(session, keys.all_robots(fleet, "goal"), Goal, monitor.on_goal, d),
        subscribe_typed(
            session, keys.all_robots(fleet, "status"), RobotStatus, monitor.on_status, d
        ),
    ]


def _router_hosts(o: LaunchOptions) -> tuple[str, ...]:
    """The hosts of the run's extra listen endpoints, for the router's certificate (so that
    tools on other hosts can verify it); wildcard addresses name no host and are left out."""
    hosts = []
    for endpoint in o.router_listen:
        host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
        if host and host not in ("0.0.0.0", "::", "localhost", "127.0.0.1"):
            hosts.append(host)
    return tuple(dict.fromkeys(hosts))


def _open_hub(
    o: LaunchOptions,
    group: ProcessGroup,
    endpoint: str,
    security: _Security | None,
    stop: threading.Event,
) -> zenoh.Session:
    """The runner's session: the run's router itself (fleet.bus.router, as ``fleet router``;
    with ``security``, TLS only, mTLS and the access control), or with ``router_process`` a
    client of a ``fleet router`` child, which it waits for until ``stop``; every child is its
    client."""
    if security is not None:
        listen = (endpoint, *(tls_endpoint(e) for e in o.router_listen))
        settings = router_settings(
            listen,
            security.tls,
            connect=tuple(tls_endpoint(e) for e in o.router_connect),
            multicast=o.multicast,
        )
        return open_router(settings, security.access_control, security.downsampling)
    listen = (endpoint, *_lan_endpoints(o, endpoint), *o.router_listen)
    if not o.router_process:
        return open_router(router_settings(listen, connect=o.router_connect, multicast=o.multicast))
    argv = ["router", "--zenoh-listen", ",".join(listen)]
    if o.router_connect:
        argv += ["--zenoh-connect", ",".join(o.router_connect)]
    argv += ["--multicast", "on" if o.multicast else "off"]
    group.start("router", argv)
    return open_session(ZenohSettings(mode="client", connect=(endpoint,)), retry=True, stop=stop)


def _lan_endpoints(o: LaunchOptions, endpoint: str) -> tuple[str, ...]:
    """The router's endpoint on a namespaced robot's LAN link (same port), if there is one."""
    if o.netns is None:
        return ()
    return (f"tcp/{o.netns.lan_host}:{endpoint.rsplit(':', 1)[1]}",)


def _start_observers(
    o: LaunchOptions,
    group: ProcessGroup,
    session: zenoh.Session,
    site: _RunSite,
    timeout_s: float = 30.0,
) -> None:
    """``--record``: ``fleet record`` into ``<out>/run.mcap``; ``--view``: ``fleet view`` on
    ``view_port``. Started first (so stopped last) and, for the recorder, waited for (its
    liveliness token) so that the file holds the run from its first message."""
    config = str(site.config)
    if o.view_port is not None:
        argv = ["view", "--config", config, "--port", str(o.view_port)]
        _start(o, group, "view", argv, "operator")
    if not o.record:
        return
    token = f"{keys.fleet_prefix(site.fleet)}/alive/recorder"
    argv = ["record", "--config", config, "--out", str(o.out_dir / "run.mcap")]
    child = _start(o, group, "recorder", argv, "operator")
    up = False

    def settled() -> bool:
        nonlocal up
        up = any(r.ok is not None for r in session.liveliness().get(token, timeout=1.0))
        return up or child.exited() is not None

    poll_until(settled, timeout_s, period_s=_POLL_S)
    if not up:
        raise RunError(f"fleet record did not start (log {child.log_path})")


def _start_children(o: LaunchOptions, group: ProcessGroup, site: _RunSite) -> None:
    """Start the simulator, every robot's agent and, except in decentralized mode, the master."""
    _start(o, group, "sim", _sim_argv(o, site), "sim")
    for rid in o.scenario.ids:
        _start(o, group, f"agent{rid}", _agent_argv(o, site, rid), f"robot-{rid}")
    if o.mode != "decentralized":
        _start(o, group, "master", _master_argv(o, site), "master")


def _sim_argv(o: LaunchOptions, site: _RunSite) -> list[str]:
    argv = ["sim", _absolute_ref(o.scenario_ref), "--port-base", str(site.port_base)]
    argv += ["--time-scale", str(o.time_scale), "--seed", str(o.seed), "--fleet", site.fleet]
    argv += ["--zenoh-connect", site.truth_endpoint]
    if o.secure:
        # A secured simulator takes its TLS files from the config (--fleet and the endpoint win).
        argv += ["--config", str(site.config)]
    if o.netns is not None:
        # A namespaced robot reaches the simulator over its serial link only.
        argv += ["--host", o.netns.serial_host]
    return argv


def _agent_argv(o: LaunchOptions, site: _RunSite, robot_id: int) -> list[str]:
    # Pose files go with the run (a fresh one for each run, so they are never resumed), and
    # the user's state directory stays for the real robots.
    argv = ["agent", "--config", str(site.config), "--robot", str(robot_id), "--mode", o.mode]
    argv += ["--latency-out", str(o.out_dir / f"latency-robot{robot_id}.json")]
    argv += ["--state-dir", str(o.out_dir / "state")]
    # Without SIM_STAT an agent is as on a real robot: placed at its start, and after a
    # kill resumed from its pose file (a crash restart wins over --assume-start).
    argv += ["--pose-from-sim"] if o.pose_from_sim else ["--no-pose-from-sim", "--assume-start"]
    if o.link_delay_ms > 0:
        argv += ["--link-delay-ms", f"{o.link_delay_ms:g}"]
    if o.mode == "decentralized":
        argv += ["--controller", DECENTRALIZED_CONTROLLER]
    # Every agent's own controller (decentralized mode, or a failover) uses the run's.
    argv += ["--navigator", o.navigator]
    if o.netns is not None and robot_id == o.netns.robot_id:
        argv += ["--zenoh-connect", ",".join(_lan_endpoints(o, site.endpoint))]
    return argv


def _master_argv(o: LaunchOptions, site: _RunSite) -> list[str]:
    # The SIP period shrinks with the time scale; so does the sequential round period
    # (a base config's control_rate_hz, if it sets one, else one round per SIP).
    base = o.base_config
    rate_hz = (
        base.control_rate_hz
        if base is not None and "control_rate_hz" in base.model_fields_set
        else 1.0 / SIP_PERIOD_S
    )
    rate = f"{rate_hz * o.time_scale:g}"
    return [
        *("master", "--config", str(site.config), "--mode", o.mode),
        *("--rate-hz", rate, "--navigator", o.navigator),
    ]


def _supervise(
    o: LaunchOptions, group: ProcessGroup, monitor: _Monitor, interrupted: threading.Event
) -> Outcome:
    sc = o.scenario
    # Wall-clock guard on top of the simulated limit, in case the simulator stalls.
    wall_limit_s = (
        o.wall_limit_s
        if o.wall_limit_s is not None
        else o.startup_timeout_s + 2.0 * sc.time_limit_s / o.time_scale + 10.0
    )
    t0 = time.monotonic()
    deadline = t0 + wall_limit_s
    next_progress = t0
    rec = monitor.recorder
    verdict = HookVerdict()
    held_since_s: float | None = None  # every robot holds its goal since (simulated s)
    # Bounded by the deadline; the count only backs it up (each pass waits _POLL_S at least).
    for _ in range(int(wall_limit_s / _POLL_S) + 1):
        if interrupted.wait(_POLL_S):
            _progress_end(o)
            rec.notes.append("interrupted")
            return Outcome.INTERRUPTED
        monitor.drain()
        if o.hook is not None:
            verdict = o.hook(group, monitor.snapshot())
        # A child that died counts even when the hook ends the run at the same poll.
        dead = [c for c in group.dead() if c.name not in verdict.may_be_down]
        if dead:
            _progress_end(o)
            names = ", ".join(f"{c.name} (exit {c.exited()}, log {c.log_path})" for c in dead)
            rec.notes.append(f"process exited early: {names}")
            log.error("fleet run: process exited early: %s", names)
            return Outcome.FAILED
        if verdict.stop is not None:
            _progress_end(o)
            if verdict.note:
                rec.notes.append(verdict.note)
            return verdict.stop
        now = time.monotonic()
        if now >= deadline:
            break
        if monitor.truth_seen == 0 and now - t0 > o.startup_timeout_s:
            rec.notes.append("no ground truth from the simulator")
            return Outcome.FAILED
        all_held = rec.all_reached and len(monitor.goals) == len(sc.robots)
        if not all_held:
            held_since_s = None
        elif held_since_s is None:
            held_since_s = monitor.sim_time_s
        if (
            o.stop_on_goals
            and not verdict.hold
            and held_since_s is not None
            and monitor.sim_time_s - held_since_s >= _SETTLE_S
        ):
            _progress(o, monitor, now - t0)
            _progress_end(o)
            return Outcome.REACHED
        if monitor.sim_time_s >= sc.time_limit_s:
            _progress_end(o)
            rec.notes.append(f"time limit {sc.time_limit_s:g} s (simulated) reached")
            return Outcome.TIMEOUT
        if now >= next_progress:
            _progress(o, monitor, now - t0)
            next_progress = now + 1.0
    _progress_end(o)
    rec.notes.append("wall-clock limit reached")
    return Outcome.TIMEOUT


def _progress(o: LaunchOptions, monitor: _Monitor, wall_s: float) -> None:
    if not o.progress:
        return
    rec = monitor.recorder
    line = progress_line(
        monitor.sim_time_s,
        sum(t.reached for t in rec.tracks.values()),
        {rid: monitor.dist.get(rid) for rid in rec.tracks},
        wall_s,
    )
    sys.stderr.write(f"\r  {line}   ")
    sys.stderr.flush()


def _progress_end(o: LaunchOptions) -> None:
    if o.progress:
        sys.stderr.write("\n")
        sys.stderr.flush()


def _raw_samples(data: dict, name: str) -> list[float]:
    raw = data.get(f"{name}_samples_ms")
    return [float(v) for v in raw] if isinstance(raw, list) else []


def _collect_latency(recorder: RunRecorder, out: Path, ids) -> None:
    """Pool the agents' latency summaries (their raw sample windows) into the report."""
    lat: list[float] = []
    cyc: list[float] = []
    for rid in ids:
        path = out / f"latency-robot{rid}.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            recorder.notes.append(f"no latency summary from robot {rid}: {exc}")
            continue
        lat += _raw_samples(data, "latency")
        cyc += _raw_samples(data, "cycle")
        recorder.published += int(data.get("published", 0))
        recorder.dropped_invalid += int(data.get("dropped_invalid", 0))
    recorder.latency_ms = lat
    recorder.cycle_ms = cyc
