"""Argument parsing for ``fleet sim``; the simulator itself is :mod:`fleet.sim_robot.server`.

:func:`add_parsers` adds the subcommand to the ``fleet`` CLI (``fleet/cli.py``); it takes the
common options (:func:`fleet.bus.options.add_common_options`) and joins Zenoh with the ``sim``
certificate under ``[security]``. :func:`run_server` runs the server in the foreground until
SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
from collections.abc import Callable, Sequence

from fleet.argtypes import (
    LINK_DELAY_MS,
    RATE_HZ,
    ROBOT_ID,
    SEED,
    TIME_SCALE,
    comma_list,
    number,
    port,
)
from fleet.bus.options import add_common_options, common_setup, configure_logging
from fleet.control.models import RobotLimits
from fleet.schemas.config import NOISE_PRESETS, Scenario, load_scenario
from fleet.signals import stop_on_signals
from fleet.sim_robot.errors import SimError
from fleet.sim_robot.localization import LocalizationSpec
from fleet.sim_robot.server import DEFAULT_PORT_BASE, SimOptions, SimServer
from fleet.sim_robot.world import OdometryErrors

__all__ = [
    "add_parsers",
    "arcos_exposure_warning",
    "localization_spec",
    "odometry_error",
    "run_server",
]

log = logging.getLogger(__name__)


def run_server(scenario: Scenario, options: SimOptions) -> int:
    """Run a :class:`SimServer` in the foreground until SIGINT/SIGTERM; returns an exit code:
    130 after SIGINT, 143 after SIGTERM, 1 if the server thread crashed.

    The robots' ports serve from the start; Zenoh (ground truth) is joined in the background,
    retrying until the router is up. Must be called from the main thread (it installs the
    signal handlers).

    Raises:
        SimError: a port is in use, or Zenoh refused the settings or could not listen.
    """
    with stop_on_signals() as stop:
        server = SimServer(scenario, options)
        try:
            server.start()
            # Bounded waits: a dead server thread or a failed Zenoh join is noticed too.
            while not stop.wait(0.2):
                if server.stopped.is_set() or server.zenoh_error is not None:
                    break
        finally:
            server.stop()
    if server.zenoh_error is not None:
        raise SimError(f"Zenoh: {server.zenoh_error}")
    return stop.exit_code(1 if server.crashed else 0)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``sim`` to the CLI's subparsers."""
    p = sub.add_parser("sim", help="simulate a scenario's robots as ARCOS robots on TCP ports")
    p.add_argument("scenario", help="built-in scenario name or a TOML path")
    add_common_options(p)
    _add_serving_options(p)
    _add_robot_options(p)
    p.set_defaults(func=_cmd_sim)


def _add_serving_options(p: argparse.ArgumentParser) -> None:
    """Where and how fast the simulator serves: ports, address, time scale, seed, Zenoh."""
    p.add_argument(
        "--port-base",
        type=port(any_free=True),
        default=DEFAULT_PORT_BASE,
        metavar="PORT",
        help="TCP port of the first robot (default 8101; 0: any free ports)",
    )
    p.add_argument(
        "--time-scale",
        type=TIME_SCALE,
        default=1.0,
        metavar="K",
        help="simulated seconds per wall second (default 1)",
    )
    p.add_argument("--seed", type=SEED, default=0, metavar="S", help="noise seed (default 0)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the robots' ARCOS ports listen on (default 127.0.0.1; 0.0.0.0 "
        "for agents on other machines)",
    )
    p.add_argument(
        "--no-zenoh",
        action="store_true",
        help="do not join Zenoh at all (no ground truth published)",
    )


def _add_robot_options(p: argparse.ArgumentParser) -> None:
    """What the simulated robots are like: sonar, noise, odometry errors, limits, CONFIG."""
    p.add_argument(
        "--rear-sonar",
        type=comma_list(ROBOT_ID),
        default=(),
        metavar="ID,...",
        help="robots that carry the rear sonar ring (a P3-AT then has 16 discs; also "
        "a scenario's rear_sonar = true)",
    )
    p.add_argument(
        "--noise",
        choices=tuple(NOISE_PRESETS),
        default=None,
        help="replace the scenario's [noise] with a preset: 'realistic' has the systematic "
        "odometry errors of real Pioneers (docs/odometry.md), 'none' a perfect world "
        "(default: the scenario's)",
    )
    p.add_argument(
        "--odometry-error",
        type=odometry_error,
        action="append",
        default=[],
        metavar="ID:LEFT,RIGHT,WHEELBASE[,SLIP]",
        help="exact systematic odometry errors of robot ID, as fractions instead of drawn "
        "ones: each wheel's encoder scale error, the wheelbase's, a skid-steer rotation slip "
        "(docs/odometry.md); repeat for more robots",
    )
    p.add_argument(
        "--localization",
        type=localization_spec,
        default=None,
        metavar="RATE_HZ,STD_M,LATENCY_MS",
        help="publish each robot's true pose with normal noise of STD_M m (heading: "
        "sqrt(2) STD_M / 0.3 m rad) on robot/<id>/localization, RATE_HZ times a second, "
        "LATENCY_MS after it was true, as a motion-capture bridge (needs Zenoh)",
    )
    p.add_argument(
        "--true-limits",
        type=_true_limits,
        action="append",
        default=[],
        metavar="ID:V_M_S,OMEGA_RAD_S",
        help="robot ID's motors give at most V_M_S m/s and OMEGA_RAD_S rad/s, whatever its "
        "CONFIG reports (repeat for several robots)",
    )
    p.add_argument(
        "--config-placeholders",
        action="store_true",
        help="answer CONFIG with 9999 as the speed ceilings and maxima, as AMRISim does",
    )
    p.add_argument(
        "--no-sim-stat",
        action="store_true",
        help="leave SIM_STAT unanswered, as a real robot does: the agents cannot ask for "
        "the true pose (tests their pose-file path)",
    )


_SCALE_ERROR = number(gt=-0.5, lt=0.5)
_SLIP = number(ge=0.0, lt=0.9)


def odometry_error(text: str) -> tuple[int, OdometryErrors]:
    """argparse type of ``--odometry-error ID:LEFT,RIGHT,WHEELBASE[,SLIP]`` (fractions)."""
    rid_text, sep, values = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r}: give ID:LEFT,RIGHT,WHEELBASE[,SLIP]")
    rid = int(_fields(text, [rid_text.strip()], (("ID", ROBOT_ID),))[0])
    parts: Sequence[str] = [v.strip() for v in values.split(",")]
    if len(parts) not in (3, 4):
        raise argparse.ArgumentTypeError(
            f"{text!r}: give 3 or 4 values LEFT,RIGHT,WHEELBASE[,SLIP], not {len(parts)}"
        )
    kinds = (("LEFT", _SCALE_ERROR), ("RIGHT", _SCALE_ERROR), ("WHEELBASE", _SCALE_ERROR))
    values = _fields(text, parts, (*kinds, ("SLIP", _SLIP))[: len(parts)])
    return rid, OdometryErrors(*values)


_STD_M = number(gt=0.0, le=1.0)


def localization_spec(text: str) -> LocalizationSpec:
    """argparse type of ``--localization RATE_HZ,STD_M,LATENCY_MS``."""
    parts = [v.strip() for v in text.split(",")]
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: give RATE_HZ,STD_M,LATENCY_MS")
    kinds = (("RATE_HZ", RATE_HZ), ("STD_M", _STD_M), ("LATENCY_MS", LINK_DELAY_MS))
    return LocalizationSpec(*_fields(text, parts, kinds))


def _fields(
    text: str, parts: Sequence[str], kinds: Sequence[tuple[str, Callable[[str], float]]]
) -> list[float]:
    """Each of ``parts`` parsed by its kind's type; an error names the flag's text and field."""
    values = []
    for part, (name, parse) in zip(parts, kinds, strict=True):
        try:
            values.append(parse(part))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {name} {exc}") from None
    return values


_SPEED = number(gt=0.0, le=100.0)


def _true_limits(text: str) -> tuple[int, RobotLimits]:
    """``ID:V_M_S,OMEGA_RAD_S`` -> (robot id, its true limits)."""
    robot, sep, speeds = text.partition(":")
    values = comma_list(_SPEED)(speeds) if sep else ()
    if len(values) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: give ID:V_M_S,OMEGA_RAD_S, e.g. 1:1.0,1.7")
    return ROBOT_ID(robot), RobotLimits(values[0], values[1])


def arcos_exposure_warning(host: str, ports: str) -> str | None:
    """The warning for ARCOS ports (``ports``, e.g. "8101-8103") listening on ``host``, or None
    when ``host`` is a loopback address (or ``localhost``): ARCOS has no authentication, as
    MobileSim's has none, so whoever reaches a port drives that robot."""
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: only localhost is surely loopback
        loopback = host == "localhost"
    if loopback:
        return None
    return (
        f"the ARCOS ports {ports} on {host} have NO authentication: anyone who "
        "reaches them can drive the robots and set their poses (SIM_SET_POSE). Keep --host "
        "127.0.0.1 and reach them by an SSH tunnel (ssh -L) or from a network namespace "
        "(README, Deployment: ARCOS has no authentication)"
    )


def _cmd_sim(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    scenario = load_scenario(args.scenario)
    if args.noise is not None:
        scenario = scenario.model_copy(update={"noise": NOISE_PRESETS[args.noise]})
    errors = dict(args.odometry_error)
    if len(errors) < len(args.odometry_error):
        raise SimError("--odometry-error: a robot is given twice")
    unknown = sorted(set(errors) - set(scenario.ids))
    if unknown:
        raise SimError(
            f"--odometry-error: no robot {unknown} in scenario {scenario.name!r}; "
            f"ids: {list(scenario.ids)}"
        )
    if args.localization is not None and args.no_zenoh:
        raise SimError("--localization publishes on Zenoh: it cannot go with --no-zenoh")
    # With [security]: TLS with the 'sim' certificate.
    common = common_setup(args, cert_name="sim")
    options = SimOptions(
        port_base=args.port_base,
        host=args.host,
        time_scale=args.time_scale,
        seed=args.seed,
        fleet=common.fleet,
        zenoh=None if args.no_zenoh else common.zenoh,
        rear_sonar=args.rear_sonar,
        odometry_errors=errors,
        localization=args.localization,
        true_limits=dict(args.true_limits),
        config_placeholders=args.config_placeholders,
        sim_stat=not args.no_sim_stat,
    )
    base, n = args.port_base, len(scenario.ids)
    ports = f"{base}-{base + n - 1}" if base else f"(free ports, {n})"
    warning = arcos_exposure_warning(args.host, ports)
    if warning is not None:
        log.warning("%s", warning)
    return run_server(scenario, options)
