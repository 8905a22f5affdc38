"""The ``fleet bench`` subcommands: each one hands its remaining arguments to a bench's ``main``.

Each bench module owns its arguments and output (``main(argv: list[str] | None) -> int``), so it
also runs stand-alone (``python -m benches.controller --json``). Optional benches are listed
with the modules that may provide them and registered only when one of those modules exists.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from functools import partial

__all__ = ["BENCHES", "add_bench_parsers"]

# (subcommand, candidate modules in order of preference, help): the first candidate that exists
# provides the subcommand, which is left out when none does.
BENCHES: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("controller", ("benches.controller",), "fuzzy controller cost per decision vs scikit-fuzzy"),
    ("sim", ("benches.sim", "fleet.sim_robot.bench"), "simulated world steps/s and sonar rays/s"),
    ("latency", ("benches.latency",), "end-to-end command latency"),
    ("nav", ("benches.nav",), "navigation success vs ORCA on random scenarios"),
    ("faults", ("benches.faults",), "fault injection: master/agent/simulator/router failures"),
    ("soak", ("benches.soak",), "long run: memory growth, stale commands, process exits"),
    ("record", ("benches.record",), "fleet record CPU, messages/s and file size at N robots"),
)


def _exists(module: str) -> bool:
    """Whether ``module`` can be imported, without importing it (its parents are imported)."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # a parent package is missing
        return False


def _run(module: str, args: argparse.Namespace) -> int:
    """Import ``module`` only now (keeps ``fleet`` start-up light) and call its ``main``."""
    main = getattr(importlib.import_module(module), "main", None)
    if not callable(main):
        print(f"fleet bench: {module} has no main(argv)", file=sys.stderr)
        return 2
    return int(main(list(args.bench_args)) or 0)


def add_bench_parsers(bench_sub: argparse._SubParsersAction) -> None:
    """Register every available bench under ``fleet bench`` (``bench_sub`` from add_subparsers)."""
    for name, candidates, help_text in BENCHES:
        module = next((m for m in candidates if _exists(m)), None)
        if module is None:
            continue
        # No '-' prefix and no -h here: every argument, options and --help included, must reach
        # the bench's own parser untouched (argparse.REMAINDER drops leading options).
        p = bench_sub.add_parser(name, help=help_text, add_help=False, prefix_chars="+")
        p.add_argument("bench_args", nargs="*", help="arguments of the bench (see its --help)")
        p.set_defaults(func=partial(_run, module))
