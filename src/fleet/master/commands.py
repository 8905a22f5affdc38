"""``fleet master``: argument parsing only; the work is in :mod:`fleet.master.process`."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from fleet.control.navigator import NAVIGATORS
from fleet.master.process import MasterOptions, run_master
from fleet.schemas.config import ZenohSettings, load_fleet_config, load_scenario

__all__ = ["add_parsers"]


def _cmd_master(args: argparse.Namespace) -> int:
    logging.basicConfig(level=getattr(logging, args.log_level.upper()),
                        format="%(asctime)s %(levelname)s %(message)s")  # fmt: skip
    conf = load_fleet_config(args.config)
    scenario = load_scenario(args.scenario, Path.cwd()) if args.scenario else conf.load_scenario()
    z = conf.zenoh
    settings = ZenohSettings(
        mode=z.mode,
        listen=tuple(args.zenoh_listen) if args.zenoh_listen else z.listen,
        connect=tuple(args.zenoh_connect) if args.zenoh_connect else z.connect,
        multicast_scouting=z.multicast_scouting,
    )
    mode = args.mode or conf.mode
    options = MasterOptions(fleet=conf.fleet, scenario=scenario, mode=mode, zenoh=settings,
                            style=args.style or conf.consensus, navigator=args.navigator,
                            rate_hz=args.rate_hz or conf.control_rate_hz)  # fmt: skip
    return run_master(options)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``master`` to the CLI's subparsers."""
    p = sub.add_parser("master", help="run the central controller (centralized or sequential)")
    p.add_argument("--config", type=Path, required=True, metavar="FLEET.toml")
    p.add_argument("--mode", choices=["centralized", "sequential"], default=None,
                   help="default: the config's mode")  # fmt: skip
    p.add_argument("--scenario", default=None, help="override the config's scenario")
    p.add_argument("--style", choices=["goal", "online"], default=None,
                   help="consensus style (default: the scenario's)")  # fmt: skip
    p.add_argument("--navigator", choices=NAVIGATORS, default="full",
                   help="full (the whole pipeline) or paper (the bare Fig. 5 controller)")  # fmt: skip
    p.add_argument("--rate-hz", type=float, default=None,
                   help="sequential rounds per second at most (default: the config's control_rate_hz)")  # fmt: skip
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=_cmd_master)
