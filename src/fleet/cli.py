"""The ``fleet`` command line: parses arguments and calls into the packages, nothing more."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn, TypeGuard

from fleet.argtypes import OneLineParser

if TYPE_CHECKING:
    from pydantic_core import ValidationError

__all__ = ["main"]


def _cmd_consensus(args: argparse.Namespace) -> int:
    from fleet.control.consensus import scenario_goals
    from fleet.schemas.config import load_scenario

    scenario = load_scenario(args.scenario)
    goals = scenario_goals(scenario, graph=args.graph)
    rows = [
        {
            "id": r.id,
            "start": [round(r.start_m[0], 6), round(r.start_m[1], 6)],
            "goal": [round(float(g[0]), 6), round(float(g[1]), 6)],
        }
        for r, g in zip(scenario.robots, goals, strict=True)
    ]
    if args.json:
        print(json.dumps({"robots": rows}))
        return 0
    print(
        f"scenario {scenario.name}: graph {args.graph or scenario.graph}, "
        f"consensus style {scenario.consensus}"
    )
    print(f"{'id':>3}  {'model':<5}  {'start x':>8} {'start y':>8}  {'goal x':>8} {'goal y':>8}")
    for r, row in zip(scenario.robots, rows, strict=True):
        sx, sy = row["start"]
        gx, gy = row["goal"]
        print(f"{r.id:>3}  {r.model:<5}  {sx:8.3f} {sy:8.3f}  {gx:8.3f} {gy:8.3f}")
    return 0


def _add_consensus(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("consensus", help="print each robot's start and consensus goal")
    p.add_argument("scenario", help="built-in scenario name or a TOML path")
    p.add_argument(
        "--graph",
        choices=["cycle", "complete", "line"],
        default=None,
        help="communication graph (default: the scenario's)",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_consensus)


def _add_sim(sub: argparse._SubParsersAction) -> None:
    from fleet.sim_robot.cli import add_parsers

    add_parsers(sub)


def _add_agent(sub: argparse._SubParsersAction) -> None:
    from fleet.agent.cli import add_parsers

    add_parsers(sub)


def _add_tools(sub: argparse._SubParsersAction) -> None:
    from fleet.tools.cli import add_parsers

    add_parsers(sub)


def _add_estop(sub: argparse._SubParsersAction) -> None:
    # A module of its own that loads nothing heavy before the stop is on the wire.
    from fleet.tools.estop import add_parser

    add_parser(sub)


def _add_console(sub: argparse._SubParsersAction) -> None:
    from fleet.tools.console import add_parser

    add_parser(sub)


def _add_master(sub: argparse._SubParsersAction) -> None:
    from fleet.master.cli import add_parsers

    add_parsers(sub)


def _add_run(sub: argparse._SubParsersAction) -> None:
    from fleet.runner.cli import add_parsers

    add_parsers(sub)


def _add_observe(sub: argparse._SubParsersAction) -> None:
    from fleet.observe.cli import add_parsers

    add_parsers(sub)


def _add_security(sub: argparse._SubParsersAction) -> None:
    from fleet.security.cli import add_parsers

    add_parsers(sub)


def _add_ros2(sub: argparse._SubParsersAction) -> None:
    # Loads without rclpy: the ros2 extra is needed only when the bridge runs.
    from fleet.ros2.cli import add_parser

    add_parser(sub)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    from fleet.bench.cli import add_bench_parsers

    bench = sub.add_parser(
        "bench",
        help="benchmarks: controller, sim, latency, nav, faults, soak, record, estop, tls, ros2",
    )
    add_bench_parsers(bench.add_subparsers(dest="bench", required=True))


# Subcommand -> the function that registers it. Only the chosen one is registered, so that an
# agent or master process never imports the simulator (or anything else it does not run).
_REGISTRARS = {
    "consensus": _add_consensus,
    "sim": _add_sim,
    "agent": _add_agent,
    "echo": _add_tools,
    "drive": _add_tools,
    "status": _add_tools,
    "calibrate": _add_tools,
    "estop": _add_estop,
    "console": _add_console,
    "master": _add_master,
    "run": _add_run,
    "record": _add_observe,
    "view": _add_observe,
    "replay": _add_observe,
    "bench": _add_bench,
    "ros2": _add_ros2,
    "router": _add_security,
    "keys": _add_security,
    "acl": _add_security,
}


_DESCRIPTION = (
    "Consensus with collision and obstacle avoidance for a fleet of Pioneer robots over Zenoh."
)
# Raw: the epilog's columns stay as written.
_EPILOG = """\
start here:
  fleet run case3 --mode centralized   the demo (make demo): simulator, 3 agents, a master;
                                       summary, report.json and figures under runs/
  fleet consensus case3                each robot's start and consensus goal
  fleet SUBCOMMAND --help              one subcommand's options (README.md: every command)
"""


class _SubcommandParser(OneLineParser):
    """A subcommand's parser (and, as argparse makes nested ones of its parent's class, a
    nested one's): no abbreviated flags either."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**{"allow_abbrev": False, **kwargs})


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: every subcommand, or only ``command``'s when it is a known one."""
    parser = OneLineParser(
        prog="fleet",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    # No abbreviated flags: a renamed flag's old name is an error, not a prefix of the new one.
    sub = parser.add_subparsers(
        dest="command",
        required=True,
        parser_class=_SubcommandParser,
    )
    chosen = (
        [_REGISTRARS[command]]
        if command in _REGISTRARS
        else list(dict.fromkeys(_REGISTRARS.values()))
    )
    for register in chosen:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fleet`` console script.

    Any :class:`~fleet.errors.FleetError` (every package's own error class derives from it), and a
    pydantic ``ValidationError`` or ``OSError`` that escapes a subcommand, ends the process with
    one line ``fleet <subcommand>: <message>`` on stderr and exit code 2, never a traceback. A
    stop asked for by a signal ends it quietly with 128 + the signal (130 for Ctrl-C, 143 for
    SIGTERM), a reader that went away (``fleet status | head -1``) with 141, as for SIGPIPE.
    Callable in process (tests, benches); the process's own entry is :func:`entry`.
    """
    from fleet.errors import FleetError
    from fleet.signals import Stopped

    args_list = list(sys.argv[1:] if argv is None else argv)
    command = args_list[0] if args_list and not args_list[0].startswith("-") else None
    args = build_parser(command).parse_args(args_list)
    try:
        return int(args.func(args) or 0)
    except Stopped as exc:
        return exc.exit_code
    except KeyboardInterrupt:
        return 128 + signal.SIGINT
    except BrokenPipeError:
        _silence_stdout()
        return 128 + signal.SIGPIPE
    # pydantic is not imported here (it costs ``fleet estop`` its start-up): a ValidationError,
    # a ValueError, can only come from a subcommand that loaded it.
    except (FleetError, ValueError, OSError) as exc:
        if _is_validation_error(exc):
            message = f"{exc.title}: " + "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or '<input>'}: {e['msg']}"
                for e in exc.errors()
            )
        elif isinstance(exc, ValueError):
            raise
        else:
            message = str(exc) or type(exc).__name__
        print(f"fleet {args.command}: {' '.join(message.split())}", file=sys.stderr)
        return 2


def entry(argv: Sequence[str] | None = None) -> NoReturn:
    """The ``fleet`` process: :func:`main`, then exit with its code.

    While an attempt at a Zenoh session that a stop gave up still runs
    (``fleet.bus.session.opening_abandoned``), the process exits at once, without the
    interpreter's finalization, which could then abort it. Everything the subcommand owned is
    closed by now; the log and the standard streams are flushed first.
    """
    code = main(argv)
    session = sys.modules.get("fleet.bus.session")
    if session is not None and session.opening_abandoned():
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        os._exit(code)
    sys.exit(code)


def _is_validation_error(exc: BaseException) -> TypeGuard[ValidationError]:
    """Whether ``exc`` is a pydantic ``ValidationError`` (False when pydantic was never loaded)."""
    core = sys.modules.get("pydantic_core")
    return core is not None and isinstance(exc, core.ValidationError)


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so that the interpreter's flush at exit does not fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


if __name__ == "__main__":
    entry()
