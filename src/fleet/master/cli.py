"""``fleet master``: argument parsing only; the work is in :mod:`fleet.master.process`.

It takes the common options (:func:`fleet.bus.options.add_common_options`; ``--config`` is
required) and joins Zenoh with the ``master`` certificate under ``[security]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fleet.argtypes import RATE_HZ
from fleet.bus.options import add_common_options, common_setup, configure_logging
from fleet.control.navigator import NAVIGATORS
from fleet.master.errors import MasterError
from fleet.master.process import MasterOptions, run_master
from fleet.schemas.config import load_scenario
from fleet.security.provenance import seal_for

__all__ = ["add_parsers"]


def _cmd_master(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    # The config's settings (TLS with the master's certificate under [security]) with overrides.
    common = common_setup(args, cert_name="master")
    conf = common.config
    if conf is None:
        raise MasterError("fleet master needs --config")
    scenario = load_scenario(args.scenario, Path.cwd()) if args.scenario else conf.load_scenario()
    mode = args.mode or conf.mode
    if mode not in ("centralized", "sequential"):
        raise MasterError(
            f"{args.config}: mode {mode!r} runs no master (the agents drive "
            "themselves); give --mode centralized or sequential"
        )
    options = MasterOptions(
        fleet=common.fleet,
        scenario=scenario,
        mode=mode,
        zenoh=common.zenoh,
        style=args.consensus or conf.consensus,
        navigator=args.navigator,
        rate_hz=args.rate_hz or conf.control_rate_hz,
        lease_ms=conf.failover.master_lease_ms,
        new_goals=args.new_goals,
        seal=seal_for(conf, common.fleet, common.zenoh.tls, signs=True),
    )
    return run_master(options)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``master`` to the CLI's subparsers."""
    p = sub.add_parser("master", help="run the central controller (centralized or sequential)")
    add_common_options(p, config_required=True)
    p.add_argument(
        "--mode",
        choices=["centralized", "sequential"],
        default=None,
        help="default: the config's mode",
    )
    p.add_argument(
        "--scenario",
        default=None,
        metavar="SCENARIO",
        help="built-in scenario name or a TOML path (default: the config's)",
    )
    p.add_argument(
        "--consensus",
        choices=["goal", "online"],
        default=None,
        help="consensus style (default: the config's consensus, else the scenario's)",
    )
    p.add_argument(
        "--navigator",
        choices=NAVIGATORS,
        default="full",
        help="full (the whole pipeline) or paper (the bare Fig. 5 controller)",
    )
    p.add_argument(
        "--rate-hz",
        type=RATE_HZ,
        default=None,
        metavar="HZ",
        help="sequential mode: rounds per second at most (default: the config's control_rate_hz)",
    )
    p.add_argument(
        "--new-goals",
        action="store_true",
        help="goal style: compute new goals from the robots' poses instead of "
        "adopting the goals the agents hold (after a master restart)",
    )
    p.set_defaults(func=_cmd_master)
