"""Argument parsing for ``fleet record``, ``fleet view`` and ``fleet replay``; the work is in the
package. Every subcommand takes ``--config``, ``--fleet`` and the Zenoh overrides of the other
tools (``--zenoh-connect``, ``--zenoh-listen``, ``--zenoh-mode``, ``--multicast on|off``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from fleet.agent.tools import fleet_name, resolve_zenoh
from fleet.observe.errors import ObserveError
from fleet.schemas.config import (
    FleetConfig,
    Scenario,
    ZenohSettings,
    load_fleet_config,
    load_scenario,
)
from fleet.schemas.errors import SchemaError

__all__ = ["add_parsers"]


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, metavar="FLEET.toml",
                   help="fleet config file (fleet name, Zenoh settings, scenario)")  # fmt: skip
    p.add_argument("--fleet", default=None, metavar="NAME",
                   help="fleet name (default: the config's, else 'default')")  # fmt: skip
    p.add_argument("--scenario", default=None, metavar="SCENARIO",
                   help="scenario (built-in name or TOML) for obstacles and models "
                        "(default: the config's)")  # fmt: skip
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable; replaces the config's list)")  # fmt: skip
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (repeatable; replaces the config's list)")  # fmt: skip
    p.add_argument("--zenoh-mode", choices=["peer", "client", "router"], default=None,
                   help="Zenoh mode (default: the config's, else peer)")  # fmt: skip
    p.add_argument("--multicast", choices=["on", "off"], default=None,
                   help="multicast scouting (default: the config's, else off)")  # fmt: skip


@dataclass(frozen=True)
class _Setup:
    config: FleetConfig | None
    zenoh: ZenohSettings
    fleet: str
    scenario: Scenario | None
    scenario_ref: str


def _setup(args: argparse.Namespace) -> _Setup:
    config = load_fleet_config(args.config) if args.config is not None else None
    settings = resolve_zenoh(
        config.zenoh if config is not None else None,
        connect=tuple(args.zenoh_connect),
        listen=tuple(args.zenoh_listen),
        mode=args.zenoh_mode,
        multicast=None if args.multicast is None else args.multicast == "on",
    )
    scenario, ref = None, ""
    if args.scenario is not None:
        scenario, ref = load_scenario(args.scenario), str(args.scenario)
    elif config is not None:
        scenario, ref = config.load_scenario(), config.scenario
    return _Setup(config, settings, fleet_name(args.fleet, config), scenario, ref)


def _fail(exc: Exception) -> int:
    print(f"fleet: error: {exc}", file=sys.stderr)
    return 2


def _logging() -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO,
                            format="%(asctime)s %(name)s %(levelname)s %(message)s")  # fmt: skip


def _positive_or_none(value: float | None, name: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ObserveError(f"{name} must be finite and > 0, got {value}")


def _cmd_record(args: argparse.Namespace) -> int:
    from fleet.observe.record import RecordOptions, run_record

    _logging()
    try:
        _positive_or_none(args.duration_s, "--duration-s")
        s = _setup(args)
        out = args.out or Path(f"{s.fleet}.mcap")
        options = RecordOptions(
            fleet=s.fleet, out=out, zenoh=s.zenoh, scenario=s.scenario, scenario_ref=s.scenario_ref,
            mode=s.config.mode if s.config is not None else "",
            style=(s.config.consensus or "") if s.config is not None else "",
            duration_s=args.duration_s, scene_rate_hz=args.scene_rate_hz,
        )  # fmt: skip
        stats = run_record(options)
    except (ObserveError, SchemaError) as exc:
        return _fail(exc)
    print(f"recorded {stats.frames} messages ({stats.samples} samples, {stats.dropped_invalid} "
          f"invalid, {stats.dropped_full} dropped) of fleet {s.fleet} into {out}")  # fmt: skip
    return 0


def _cmd_view(args: argparse.Namespace) -> int:
    from fleet.observe.view import ViewOptions, run_view

    _logging()
    try:
        _positive_or_none(args.duration_s, "--duration-s")
        s = _setup(args)
        stats = run_view(ViewOptions(fleet=s.fleet, zenoh=s.zenoh, scenario=s.scenario,
                                     host=args.host, port=args.port, duration_s=args.duration_s,
                                     scene_rate_hz=args.scene_rate_hz))  # fmt: skip
    except (ObserveError, SchemaError) as exc:
        return _fail(exc)
    print(f"served {stats.frames} messages of fleet {s.fleet}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from fleet.observe.replay import ReplayOptions, check_inproc, run_replay

    _logging()
    try:
        _positive_or_none(args.rate, "--rate")
        if args.check:
            result = check_inproc(args.file, robot=args.robot, navigator=args.navigator,
                                  scenario=load_scenario(args.scenario) if args.scenario else None)  # fmt: skip
            print(json.dumps(result.summary()) if args.json else result.describe())
            return 0 if result.within(args.tolerance_v, args.tolerance_omega) else 1
        s = _setup(args)
        report = run_replay(ReplayOptions(path=args.file, fleet=s.fleet if (args.fleet or
                                          args.config) else None, zenoh=s.zenoh, rate=args.rate,
                                          robot=args.robot))  # fmt: skip
    except (ObserveError, SchemaError) as exc:
        return _fail(exc)
    print(json.dumps(report.summary()) if args.json else report.describe())
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``record``, ``view`` and ``replay`` to the CLI's subparsers."""
    p = sub.add_parser("record", help="record every message of the fleet into an MCAP file")
    _zenoh_args(p)
    p.add_argument("--out", type=Path, default=None, metavar="FILE.mcap",
                   help="the MCAP file (default <fleet>.mcap)")  # fmt: skip
    p.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: at Ctrl-C / SIGTERM)")  # fmt: skip
    p.add_argument("--scene-rate-hz", type=float, default=10.0, metavar="HZ",
                   help="most scene updates per robot per second (default 10)")  # fmt: skip
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("view", help="serve the fleet live to Foxglove (WebSocket)")
    _zenoh_args(p)
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    p.add_argument("--duration-s", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: at Ctrl-C / SIGTERM)")  # fmt: skip
    p.add_argument("--scene-rate-hz", type=float, default=10.0, metavar="HZ",
                   help="most scene updates per robot per second (default 10)")  # fmt: skip
    p.set_defaults(func=_cmd_view)

    p = sub.add_parser("replay", help="republish a recording's sensor messages, or --check it")
    p.add_argument("file", type=Path, metavar="FILE.mcap")
    _zenoh_args(p)
    p.add_argument("--rate", type=float, default=1.0, metavar="K",
                   help="K x the recorded pace (default 1)")  # fmt: skip
    p.add_argument("--robot", type=int, default=None, metavar="ID",
                   help="only this robot's messages (replay) / commands (check)")  # fmt: skip
    p.add_argument("--check", action="store_true",
                   help="recompute every recorded command with an in-process controller and "
                        "report the largest difference (exit 1 beyond the tolerances)")  # fmt: skip
    p.add_argument("--navigator", default="full", choices=["full", "paper"],
                   help="--check: the navigator the recorded master ran (default full)")  # fmt: skip
    p.add_argument("--tolerance-v", type=float, default=0.05, metavar="M_S",
                   help="--check: largest allowed speed difference (m/s, default 0.05)")  # fmt: skip
    p.add_argument("--tolerance-omega", type=float, default=0.1, metavar="RAD_S",
                   help="--check: largest allowed turn-rate difference (rad/s, default 0.1)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_replay)
