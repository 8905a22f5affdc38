"""The ``fleet bench`` subcommands: each one hands its remaining arguments to a bench's ``main``.

Each bench module owns its arguments and output (``main(argv: list[str] | None) -> int``), so it
also runs stand-alone (``python -m fleet.bench.controller --json``). A bench module is imported
only when its subcommand runs, which keeps ``fleet``'s start-up light.
"""

from __future__ import annotations

import argparse
import importlib
from functools import partial

__all__ = ["BENCHES", "add_bench_parsers"]

# (subcommand, module, help)
BENCHES: tuple[tuple[str, str, str], ...] = (
    ("controller", "fleet.bench.controller", "fuzzy controller cost per decision vs scikit-fuzzy"),
    ("sim", "fleet.bench.sim", "simulated world steps/s and sonar rays/s"),
    ("latency", "fleet.bench.latency", "end-to-end command latency"),
    ("nav", "fleet.bench.nav", "navigation success vs ORCA on random scenarios"),
    ("step", "fleet.bench.step", "navigator cost per robot-step, stage by stage, full vs paper"),
    ("faults", "fleet.bench.faults", "fault injection: master/agent/simulator/router failures"),
    ("soak", "fleet.bench.soak", "long run: memory growth, stale commands, process exits"),
    ("record", "fleet.bench.record", "fleet record CPU, messages/s and file size at N robots"),
    ("estop", "fleet.bench.estop", "fleet estop: launch to every agent's e-stop, vs the floor"),
    (
        "tls",
        "fleet.bench.tls",
        "secured router: put-to-subscriber latency, direct TLS vs its gateway",
    ),
    ("ros2", "fleet.bench.ros2", "fleet ros2: latency it adds, pose to ROS 2, vs plain Zenoh"),
)


def _run(module: str, args: argparse.Namespace) -> int:
    """Import ``module`` only now (keeps ``fleet`` start-up light) and call its ``main``."""
    return int(importlib.import_module(module).main(list(args.bench_args)) or 0)


def add_bench_parsers(bench_sub: argparse._SubParsersAction) -> None:
    """Register every bench under ``fleet bench`` (``bench_sub`` from add_subparsers)."""
    for name, module, help_text in BENCHES:
        # No '-' prefix and no -h here: every argument, options and --help included, must reach
        # the bench's own parser untouched (argparse.REMAINDER drops leading options).
        p = bench_sub.add_parser(name, help=help_text, add_help=False, prefix_chars="+")
        p.add_argument("bench_args", nargs="*", help="arguments of the bench (see its --help)")
        p.set_defaults(func=partial(_run, module))
