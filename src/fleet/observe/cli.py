"""Argument parsing for ``fleet record``, ``fleet view`` and ``fleet replay`` (``--check``,
``--render``); the work is in the package. Every subcommand takes the common options
(:func:`fleet.bus.options.add_common_options`), joins Zenoh with the ``operator`` certificate
under ``[security]``, and takes ``--scenario`` for obstacles and models.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

from fleet.argtypes import DURATION_S, RATE_HZ, ROBOT_ID, TIME_SCALE, number, port
from fleet.bus.options import add_common_options, common_setup, configure_logging
from fleet.schemas.config import FleetConfig, Scenario, ZenohSettings, load_scenario

__all__ = ["add_parsers"]


def _add_options(p: argparse.ArgumentParser) -> None:
    add_common_options(p)
    p.add_argument(
        "--scenario",
        default=None,
        metavar="SCENARIO",
        help="scenario (built-in name or TOML) for obstacles and models (default: the config's)",
    )


@dataclass(frozen=True)
class _Setup:
    config: FleetConfig | None
    zenoh: ZenohSettings
    fleet: str
    scenario: Scenario | None
    scenario_ref: str


def _setup(args: argparse.Namespace) -> _Setup:
    common = common_setup(args, cert_name="operator")
    config = common.config
    scenario, ref = None, ""
    if args.scenario is not None:
        scenario, ref = load_scenario(args.scenario), str(args.scenario)
    elif config is not None:
        scenario, ref = config.load_scenario(), config.scenario
    return _Setup(config, common.zenoh, common.fleet, scenario, ref)


def _cmd_record(args: argparse.Namespace) -> int:
    from fleet.observe.record import RecordOptions, run_record

    configure_logging(args.log_level)
    s = _setup(args)
    out = args.out or Path(f"{s.fleet}.mcap")
    options = RecordOptions(
        fleet=s.fleet,
        out=out,
        zenoh=s.zenoh,
        scenario=s.scenario,
        scenario_ref=s.scenario_ref,
        mode=s.config.mode if s.config is not None else "",
        style=(s.config.consensus or "") if s.config is not None else "",
        duration_s=args.duration_s,
        scene_rate_hz=args.scene_rate_hz,
    )
    stats, code = run_record(options)
    print(
        f"recorded {stats.frames} messages ({stats.samples} samples, {stats.dropped_invalid} "
        f"invalid, {stats.dropped_full} dropped) of fleet {s.fleet} into {out}"
    )
    return code


def _cmd_view(args: argparse.Namespace) -> int:
    from fleet.observe.view import ViewOptions, run_view

    configure_logging(args.log_level)
    s = _setup(args)
    stats, code = run_view(
        ViewOptions(
            fleet=s.fleet,
            zenoh=s.zenoh,
            scenario=s.scenario,
            host=args.host,
            port=args.port,
            duration_s=args.duration_s,
            scene_rate_hz=args.scene_rate_hz,
        )
    )
    print(f"served {stats.frames} messages of fleet {s.fleet}")
    return code


def _cmd_replay(args: argparse.Namespace) -> int:
    from fleet.observe.replay import ReplayOptions, check_inproc, run_replay

    configure_logging(args.log_level)
    if args.render is not None:
        from fleet.observe.render import render_recording

        print(render_recording(args.file, args.render, at_s=args.at_s).describe())
        return 0
    if args.check:
        result = check_inproc(
            args.file,
            robot=args.robot,
            navigator=args.navigator,
            scenario=load_scenario(args.scenario) if args.scenario else None,
        )
        print(json.dumps(result.summary()) if args.json else result.describe())
        # Commands after a robot's first gap (a sample the recorder lost) may differ; those
        # before it are recomputed on exactly what the master held.
        return 0 if result.complete_within(args.tolerance_v_m_s, args.tolerance_omega_rad_s) else 1
    s = _setup(args)
    recorded_fleet = args.fleet is None and args.config is None
    report = run_replay(
        ReplayOptions(
            path=args.file,
            fleet=None if recorded_fleet else s.fleet,
            zenoh=s.zenoh,
            time_scale=args.time_scale,
            robot=args.robot,
        )
    )
    print(json.dumps(report.summary()) if args.json else report.describe())
    return 0


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options ``fleet record`` and ``fleet view`` share: how long, how often."""
    p.add_argument(
        "--duration-s",
        type=DURATION_S,
        default=None,
        metavar="S",
        help="stop after S seconds (default: at Ctrl-C / SIGTERM)",
    )
    p.add_argument(
        "--scene-rate-hz",
        type=RATE_HZ,
        default=10.0,
        metavar="HZ",
        help="most scene updates per robot per second (default 10)",
    )


def _add_record(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("record", help="record every message of the fleet into an MCAP file")
    _add_options(p)
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE.mcap",
        help="the MCAP file (default <fleet>.mcap)",
    )
    _add_run_options(p)
    p.set_defaults(func=_cmd_record)


def _add_view(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("view", help="serve the fleet live to Foxglove (WebSocket)")
    _add_options(p)
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    p.add_argument(
        "--port",
        type=port(any_free=True),
        default=8765,
        help="WebSocket port (default 8765; 0: any free port)",
    )
    _add_run_options(p)
    p.set_defaults(func=_cmd_view)


# --check's tolerances: flag, default, metavar, what it bounds.
_TOLERANCES = (
    ("--tolerance-v-m-s", 0.05, "M_S", "speed difference (m/s, default 0.05)"),
    ("--tolerance-omega-rad-s", 0.1, "RAD_S", "turn-rate difference (rad/s, default 0.1)"),
)


def _add_check_options(p: argparse.ArgumentParser) -> None:
    """``--render``'s instant and ``--check``'s navigator and tolerances."""
    p.add_argument(
        "--at-s",
        type=number(ge=0.0),
        default=None,
        metavar="S",
        help="--render: the scene S seconds after the first message (default: the end)",
    )
    p.add_argument(
        "--navigator",
        default="full",
        choices=["full", "paper"],
        help="--check: the navigator the recorded master ran (default full)",
    )
    for flag, default, metavar, what in _TOLERANCES:
        p.add_argument(
            flag,
            type=number(ge=0.0),
            default=default,
            metavar=metavar,
            help=f"--check: largest allowed {what}",
        )


def _add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="republish a recording's sensor messages, or --check it")
    p.add_argument("file", type=Path, metavar="FILE.mcap", help="the recording (fleet record)")
    _add_options(p)
    p.add_argument(
        "--time-scale",
        type=TIME_SCALE,
        default=1.0,
        metavar="K",
        help="recorded seconds per wall second: K x the recorded pace (default 1)",
    )
    p.add_argument(
        "--robot",
        type=ROBOT_ID,
        default=None,
        metavar="ID",
        help="only this robot's messages (replay) / commands (check)",
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument(
        "--check",
        action="store_true",
        help="recompute every recorded command with an in-process controller and "
        "report the largest difference (exit 1 beyond the tolerances)",
    )
    what.add_argument(
        "--render",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="draw the recorded scene (top-down, matplotlib) into OUT.png; no Zenoh",
    )
    _add_check_options(p)
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_cmd_replay)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``record``, ``view`` and ``replay`` to the CLI's subparsers."""
    _add_record(sub)
    _add_view(sub)
    _add_replay(sub)
