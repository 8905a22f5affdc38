"""Argument parsing for ``fleet agent|echo|drive|status|estop``; the work is in the package.

:func:`add_parsers` adds the subcommands to the ``fleet`` CLI (``fleet/cli.py``). Every
subcommand takes ``--config``, ``--fleet`` and the Zenoh overrides ``--zenoh-connect``,
``--zenoh-listen``, ``--zenoh-mode`` and ``--multicast on|off``.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import math
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import zenoh

from fleet.agent.errors import AgentError
from fleet.agent.local import load_controller_factory
from fleet.agent.process import options_from_config, run_agent
from fleet.agent.statefile import default_state_dir
from fleet.agent.tools import (
    collect_status,
    drive,
    echo,
    estop_confirmed,
    fleet_name,
    format_status,
    resolve_zenoh,
    send_estop,
    wait_connected,
)
from fleet.bus import BusError, open_session
from fleet.control.navigator import NAVIGATORS
from fleet.schemas import keys
from fleet.schemas.config import FleetConfig, ZenohSettings, load_fleet_config

__all__ = ["add_parsers"]

DEFAULT_DECENTRALIZED_CONTROLLER = "fleet.agent.decentralized:make_controller"

_CONNECT_WAIT_S = 3.0


def _zenoh_args(p: argparse.ArgumentParser, *, config_required: bool = False) -> None:
    p.add_argument("--config", type=Path, required=config_required, metavar="FLEET.toml",
                   help="fleet config file (fleet name, Zenoh settings, robots)")  # fmt: skip
    p.add_argument("--fleet", default=None, metavar="NAME",
                   help="fleet name (default: the config's, else 'default')")  # fmt: skip
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable; "
                        "replaces the config's list)")  # fmt: skip
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; replaces the config's list)")  # fmt: skip
    p.add_argument("--zenoh-mode", choices=["peer", "client", "router"], default=None,
                   help="Zenoh mode (default: the config's, else peer)")  # fmt: skip
    p.add_argument("--multicast", choices=["on", "off"], default=None,
                   help="multicast scouting (default: the config's, else off)")  # fmt: skip


def _setup(args: argparse.Namespace) -> tuple[FleetConfig | None, ZenohSettings, str]:
    """The config (if any), the Zenoh settings with overrides, and the fleet name."""
    config = load_fleet_config(args.config) if args.config is not None else None
    settings = resolve_zenoh(
        config.zenoh if config is not None else None,
        connect=tuple(args.zenoh_connect),
        listen=tuple(args.zenoh_listen),
        mode=args.zenoh_mode,
        multicast=None if args.multicast is None else args.multicast == "on",
    )
    return config, settings, fleet_name(args.fleet, config)


@contextmanager
def _tool_session(settings: ZenohSettings) -> Iterator[zenoh.Session]:
    """An open session that has reached its connect endpoints (or waited 3 s for them)."""
    with open_session(settings) as session:
        if settings.connect and not wait_connected(session, _CONNECT_WAIT_S):
            print(f"fleet: warning: no Zenoh peer reached at {list(settings.connect)} yet",
                  file=sys.stderr)  # fmt: skip
        yield session


def _logging(level: str) -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(level=level.upper(), format="%(asctime)s %(name)s %(levelname)s "
                            "%(message)s")  # fmt: skip


def _fail(exc: Exception) -> int:
    print(f"fleet: error: {exc}", file=sys.stderr)
    return 2


def _cmd_agent(args: argparse.Namespace) -> int:
    _logging(args.log_level)
    config, settings, fleet = _setup(args)
    if config is None:
        return _fail(AgentError("fleet agent needs --config"))
    if not (math.isfinite(args.link_delay_ms) and args.link_delay_ms >= 0):
        return _fail(AgentError("--link-delay-ms must be finite and >= 0"))
    try:
        spec = args.controller
        if spec is None and (args.mode or config.mode) == "decentralized":
            # Decentralized means this agent runs consensus and its own controller.
            spec = DEFAULT_DECENTRALIZED_CONTROLLER
        factory = load_controller_factory(spec) if spec else None
        if spec == DEFAULT_DECENTRALIZED_CONTROLLER:
            factory = functools.partial(factory, navigator=args.navigator)
        elif args.navigator != "full" and spec:
            # A custom controller brings its own navigation; it would silently ignore this.
            return _fail(AgentError(f"--navigator applies to {DEFAULT_DECENTRALIZED_CONTROLLER} "
                                    f"only, not to {spec}"))  # fmt: skip
        options = options_from_config(
            config, args.robot, link=args.link, fleet=fleet, mode=args.mode,
            allow_teleop=args.allow_teleop, zenoh=settings, latency_out=args.latency_out,
            controller_factory=factory, link_delay_ns=round(args.link_delay_ms * 1e6),
            state_dir=None if args.no_pose_file else (args.state_dir or default_state_dir()),
            pose_from_sim=args.pose_from_sim,
        )  # fmt: skip
        return run_agent(options)
    except (AgentError, BusError) as exc:
        return _fail(exc)


def _cmd_echo(args: argparse.Namespace) -> int:
    _config, settings, fleet = _setup(args)
    keyexpr = args.keyexpr or keys.all_robots(fleet, "**")
    try:
        with _tool_session(settings) as session:
            echo(session, keyexpr, sys.stdout, count=args.count, duration_s=args.duration)
    except BusError as exc:
        return _fail(exc)
    except KeyboardInterrupt:
        return 0
    return 0


def _cmd_drive(args: argparse.Namespace) -> int:
    config, settings, fleet = _setup(args)
    if not (math.isfinite(args.v) and math.isfinite(args.omega)) or not args.duration > 0:
        return _fail(ValueError("--v and --omega must be finite and --for positive"))
    if config is not None and all(r.id != args.robot for r in config.robots):
        print(f"fleet drive: robot {args.robot} is not in {args.config.name}", file=sys.stderr)
        return 1
    try:
        with _tool_session(settings) as session:
            result = drive(session, fleet, args.robot, args.v, args.omega, args.duration)
    except BusError as exc:
        return _fail(exc)
    if not result.ok:
        print(f"fleet drive: {result.error}", file=sys.stderr)
        return 1
    print(f"robot {args.robot} of fleet {fleet}: its agent accepted {result.accepted} of "
          f"{result.sent} teleop commands (last ones zero)")  # fmt: skip
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    _config, settings, fleet = _setup(args)
    try:
        with _tool_session(settings) as session:
            rows = collect_status(session, fleet, wait_s=args.wait)
    except BusError as exc:
        return _fail(exc)
    if not rows:
        print(f"no live robots in fleet {fleet}", file=sys.stderr)
        return 1
    for row in rows:
        if args.json:
            body = row.status.model_dump(mode="json") if row.status else {"robot_id": row.robot_id}
            print(json.dumps(body))
        else:
            print(format_status(row))
    return 0


def _cmd_estop(args: argparse.Namespace) -> int:
    _config, settings, fleet = _setup(args)
    engaged = not args.release
    try:
        with _tool_session(settings) as session:
            result = estop_confirmed(session, fleet, engaged, reason=args.reason)
            # Keep repeating it a little, for agents that were still joining.
            send_estop(session, fleet, engaged, reason=args.reason, repeats=2)
    except BusError as exc:
        return _fail(exc)
    what = "ENGAGED" if engaged else "released"
    print(f"e-stop {what} for fleet {fleet}: confirmed by robots {list(result.confirmed)} "
          f"of live robots {list(result.alive)}")  # fmt: skip
    if not result.alive:
        print("fleet estop: no live agent answered", file=sys.stderr)
        return 1
    if result.missing:
        print(f"fleet estop: robots {list(result.missing)} did not confirm within 1 s",
              file=sys.stderr)  # fmt: skip
        return 1
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``agent``, ``echo``, ``drive``, ``status`` and ``estop`` to the CLI's subparsers."""
    p = sub.add_parser("agent", help="run one robot's agent (robot link <-> Zenoh, safety)")
    _zenoh_args(p, config_required=True)
    p.add_argument("--robot", type=int, required=True, metavar="ID", help="robot id")
    p.add_argument("--link", default=None, metavar="SPEC",
                   help="tcp:HOST:PORT or serial:/dev/ttyUSB0[@BAUD] (overrides the config)")  # fmt: skip
    p.add_argument("--mode", choices=["centralized", "sequential", "decentralized"],
                   default=None, help="control mode (default: the config's)")  # fmt: skip
    p.add_argument("--allow-teleop", action="store_true",
                   help="accept teleop commands (fleet drive)")  # fmt: skip
    p.add_argument("--latency-out", type=Path, default=None, metavar="FILE",
                   help="write a JSON latency summary here at exit")  # fmt: skip
    p.add_argument("--controller", default=None, metavar="MODULE:CALLABLE",
                   help="decentralized mode: factory of the local controller")  # fmt: skip
    p.add_argument("--navigator", choices=NAVIGATORS, default="full",
                   help="decentralized mode: full (the whole pipeline) or paper (the bare Fig. 5 "
                        "controller) for the built-in controller (default full)")  # fmt: skip
    p.add_argument("--link-delay-ms", type=float, default=0.0, metavar="MS",
                   help="emulate a slow uplink: delay everything this agent puts on Zenoh (pose, "
                        "sonar, status, consensus, goal, state replies) by MS ms (default 0)")  # fmt: skip
    p.add_argument("--state-dir", type=Path, default=None, metavar="DIR",
                   help="where the robot's pose file goes (written atomically >= 1/s and at exit; "
                        "a restarted agent resumes from it; default $FLEET_STATE_DIR, else "
                        "$XDG_STATE_HOME/fleet, else ~/.local/state/fleet)")  # fmt: skip
    p.add_argument("--pose-from-sim", action="store_true",
                   help="anchor the world pose to the simulator's true pose (SIM_STAT; MobileSim, "
                        "AMRISim, fleet sim) at every connection, over the pose file")  # fmt: skip
    p.add_argument("--no-pose-file", action="store_true",
                   help="neither read nor write a pose file (start from initial_pose or the "
                        "scenario start)")  # fmt: skip
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=_cmd_agent)

    p = sub.add_parser("echo", help="print messages under a key expression as JSON lines")
    p.add_argument("keyexpr", nargs="?", default=None,
                   help="Zenoh key expression (default: every robot topic of the fleet)")  # fmt: skip
    _zenoh_args(p)
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N messages")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds")  # fmt: skip
    p.set_defaults(func=_cmd_echo)

    p = sub.add_parser("drive", help="teleoperate one robot for a while (needs --allow-teleop)")
    _zenoh_args(p)
    p.add_argument("--robot", type=int, required=True, metavar="ID")
    p.add_argument("--v", type=float, required=True, metavar="M_S", help="linear speed (m/s)")
    p.add_argument("--omega", type=float, default=0.0, metavar="RAD_S",
                   help="angular speed (rad/s, + counter-clockwise)")  # fmt: skip
    p.add_argument("--for", dest="duration", type=float, required=True, metavar="SECONDS")
    p.set_defaults(func=_cmd_drive)

    p = sub.add_parser("status", help="one line per live robot")
    _zenoh_args(p)
    p.add_argument("--wait", type=float, default=1.0, metavar="S",
                   help="how long to collect (s, default 1)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="one JSON RobotStatus per line")
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser("estop", help="engage (or --release) the fleet's emergency stop")
    _zenoh_args(p)
    p.add_argument("--release", action="store_true", help="release instead of engage")
    p.add_argument("--reason", default="", help="free text carried in the message")
    p.set_defaults(func=_cmd_estop)
