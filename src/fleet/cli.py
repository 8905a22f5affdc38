"""The ``fleet`` command line: parses arguments and calls into the packages, nothing more."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

__all__ = ["main"]


def _cmd_consensus(args: argparse.Namespace) -> int:
    from fleet.control.consensus import scenario_goals
    from fleet.schemas.config import load_scenario

    scenario = load_scenario(args.scenario)
    goals = scenario_goals(scenario, graph=args.graph)
    rows = [
        {"id": r.id, "start": [round(r.start_m[0], 6), round(r.start_m[1], 6)],
         "goal": [round(float(g[0]), 6), round(float(g[1]), 6)]}
        for r, g in zip(scenario.robots, goals, strict=True)
    ]  # fmt: skip
    if args.json:
        print(json.dumps({"robots": rows}))
        return 0
    print(f"scenario {scenario.name}: graph {args.graph or scenario.graph}, "
          f"consensus style {scenario.consensus}")  # fmt: skip
    print(f"{'id':>3}  {'model':<5}  {'start x':>8} {'start y':>8}  {'goal x':>8} {'goal y':>8}")
    for r, row in zip(scenario.robots, rows, strict=True):
        sx, sy = row["start"]
        gx, gy = row["goal"]
        print(f"{r.id:>3}  {r.model:<5}  {sx:8.3f} {sy:8.3f}  {gx:8.3f} {gy:8.3f}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="fleet", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("consensus", help="print each robot's start and consensus goal")
    p.add_argument("scenario", help="built-in scenario name or a TOML path")
    p.add_argument("--graph", choices=["cycle", "complete", "line"], default=None)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_consensus)

    from fleet.sim_robot.server import build_parser as add_sim_parser

    add_sim_parser(sub)

    from fleet.agent.commands import add_parsers as add_agent_parsers

    add_agent_parsers(sub)

    from fleet.master.commands import add_parsers as add_master_parsers

    add_master_parsers(sub)

    from fleet.runner.commands import add_parsers as add_run_parsers

    add_run_parsers(sub)

    bench = sub.add_parser("bench", help="benchmarks: controller (and sim, latency when present)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    from benches.cli import add_bench_parsers

    add_bench_parsers(bench_sub)

    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fleet`` console script."""
    from fleet.control.errors import ControlError
    from fleet.runner.errors import RunError
    from fleet.schemas.errors import SchemaError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (SchemaError, ControlError, RunError) as exc:
        print(f"fleet: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
