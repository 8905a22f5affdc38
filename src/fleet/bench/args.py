"""argparse types and options shared by the benchmarks' command lines.

List flags use :func:`fleet.bus.options.comma_list` with these types as items.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["at_least", "non_negative_float", "one_of", "positive_float", "positive_int"]


def at_least(minimum: int) -> Callable[[str], int]:
    """An integer >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    return parse


positive_int = at_least(1)


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _finite(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _finite(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def one_of(names: Sequence[str]) -> Callable[[str], str]:
    """One of ``names``."""

    def parse(text: str) -> str:
        if text not in names:
            raise argparse.ArgumentTypeError(f"{text!r}: choose from {','.join(names)}")
        return text

    return parse


def add_output_options(
    p: argparse.ArgumentParser,
    *,
    out_default: Path | None,
    out_help: str,
    keep_runs: str | None = None,
) -> None:
    """``--out DIR`` (``out_help``), ``--json`` and, when ``keep_runs`` names what a run's folder
    holds, ``--keep-runs DIR``: the output options every benchmark takes."""
    p.add_argument("--out", type=Path, default=out_default, metavar="DIR", help=out_help)
    if keep_runs is not None:
        p.add_argument(
            "--keep-runs",
            type=Path,
            default=None,
            metavar="DIR",
            help=f"keep each run's folder ({keep_runs}) under DIR",
        )
    p.add_argument("--json", action="store_true", help="print the results as JSON")


def bench_parser(name: str, doc: str) -> argparse.ArgumentParser:
    """The parser of ``fleet bench NAME``, described by ``doc``'s first paragraph; options are
    never abbreviated (a renamed flag must not live on as a prefix of another)."""
    return argparse.ArgumentParser(
        prog=f"fleet bench {name}", description=doc.split("\n\n")[0], allow_abbrev=False
    )
