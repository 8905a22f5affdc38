"""The README's command table and usage lines agree with ``fleet --help``.

Every subcommand ``fleet --help`` lists (and every ``fleet bench`` one) has a row in the table
under "## Commands"; every flag the README writes after ``fleet <subcommand>`` (in the table, in a
fenced ``sh`` block or in an inline code span anywhere) is in that subcommand's ``--help``, and
where the README spells out a flag's values as ``a|b`` they are among the flag's choices.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from clikit import help_usage, run_fleet_process
from clikit import subcommands as _subcommands
from fleet.schemas.config import load_fleet_config
from fleet.security.acl import acl_json5

pytestmark = pytest.mark.timeout(300)

README = Path(__file__).resolve().parents[1] / "README.md"
_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


@dataclass(frozen=True)
class Usage:
    """One place where the README writes a command line: its line number and its text."""

    line: int
    text: str


def _readme() -> str:
    return README.read_text(encoding="utf-8")


def _command_table() -> list[tuple[int, list[str]]]:
    """(line number, cells) of every row of the table under "## Commands"."""
    rows, in_section = [], False
    for number, line in enumerate(_readme().splitlines(), 1):
        if line.startswith("## "):
            in_section = line.strip() == "## Commands"
            continue
        if in_section and line.startswith("| `"):
            # "\|" is a literal bar inside a cell, not a cell border.
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            rows.append((number, [c.replace("\\|", "|") for c in cells]))
    return rows


def _spans(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def _usages() -> list[Usage]:
    """Every command line the README writes: ``fleet ...`` code spans, and ``fleet ...`` lines
    of fenced blocks (their ``# comment`` cut off); table rows that begin with ``...`` continue
    the commands the same row names."""
    found: list[Usage] = []
    text = _readme()
    fenced = False
    prose: list[str] = []
    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("```"):
            fenced = not fenced
            prose.append("")
            continue
        if fenced:
            if line.lstrip().startswith("fleet "):
                found.append(Usage(number, line.split(" #", 1)[0].strip()))
            prose.append("")
        else:
            prose.append(line)
    body = "\n".join(prose)
    for match in re.finditer(r"`([^`]+)`", body):
        span = " ".join(match.group(1).replace("\\|", "|").split())
        if span.startswith("fleet "):
            found.append(Usage(body.count("\n", 0, match.start()) + 1, span))
    for number, cells in _command_table():
        first = _spans(cells[0])
        if first and first[0].startswith("... "):
            rest = first[0].removeprefix("... ")
            for span in _spans(" ".join(cells[1:])):
                if re.fullmatch(r"fleet [a-z]+", span):
                    found.append(Usage(number, f"{span} {rest}"))
    return found


@functools.cache
def _usage_of(command: tuple[str, ...]) -> str:
    return help_usage(*command)


@functools.cache
def subcommands(*command: str) -> tuple[str, ...]:
    """The subcommands of ``fleet COMMAND --help``, asked once per test session."""
    return tuple(_subcommands(*command))


@functools.cache
def nested(command: str) -> tuple[str, ...]:
    """The subcommands of ``fleet COMMAND`` (``bench``'s, ``keys``'s), () when it has none."""
    # argparse may wrap the "..." onto the next line (a long list of subcommands).
    found = re.search(r"\{([a-z0-9_,-]+)\}\s+\.\.\.", _usage_of((command,)))
    return tuple(found.group(1).split(",")) if found else ()


def _command_of(text: str) -> tuple[str, ...] | None:
    """The (sub)command a usage line runs, e.g. ("bench", "nav"); None for output lines."""
    words = text.split()
    if len(words) < 2 or words[1] not in set(subcommands()):
        return None
    if len(words) > 2 and words[2] in nested(words[1]):
        return (words[1], words[2])
    return (words[1],)


def test_every_subcommand_has_a_row_in_the_command_table():
    named: dict[str, set[str]] = {}  # command -> the nested subcommands the table names
    for _, cells in _command_table():
        for span in _spans(cells[0]):
            words = span.split()
            if words[0] == "fleet" and len(words) > 1:
                inner = named.setdefault(words[1], set())
                if len(words) > 2 and not words[2].startswith(("-", "[")) and nested(words[1]):
                    inner.update(words[2].split("|"))
    missing = [c for c in subcommands() if c not in named]
    assert not missing, f"README's command table has no row for: {missing}"
    unknown = sorted(set(named) - set(subcommands()))
    assert not unknown, f"README's command table names commands fleet does not have: {unknown}"
    for command, inner in named.items():
        missing_inner = [c for c in nested(command) if c not in inner]
        assert not missing_inner, (
            f"README's command table lists no `fleet {command} {missing_inner}`"
        )
        unknown_inner = sorted(inner - set(nested(command)))
        assert not unknown_inner, f"README's table: `fleet {command}` has no {unknown_inner}"


def test_command_table_rows_are_commands():
    rows = _command_table()
    assert len(rows) >= 10, "the command table under '## Commands' was not found"
    for number, cells in rows:
        span = _spans(cells[0])[0]
        if span.startswith("... "):
            continue
        assert _command_of(span) is not None, f"README.md:{number}: {span!r} is not a command"


def test_every_flag_the_readme_names_is_in_the_subcommands_help():
    problems = []
    usages = _usages()
    assert any(u.text.startswith("fleet run ") for u in usages), "no usage lines found"
    for usage in usages:
        command = _command_of(usage.text)
        if command is None:
            continue  # program output quoted in the README, e.g. "fleet bench controller: p3dx"
        helptext = _usage_of(command)
        known = set(_FLAG.findall(helptext))
        words = usage.text.replace("[", " ").replace("]", " ").split()
        for i, word in enumerate(words):
            flag = word.split("=", 1)[0]
            if not _FLAG.fullmatch(flag):
                continue
            if flag not in known:
                problems.append(f"README.md:{usage.line}: fleet {' '.join(command)} has no {flag}")
                continue
            choices = re.search(re.escape(flag) + r" \{([^}]+)\}", helptext)
            if choices and i + 1 < len(words) and "|" in words[i + 1]:
                wrong = sorted(set(words[i + 1].split("|")) - set(choices.group(1).split(",")))
                if wrong:
                    problems.append(
                        f"README.md:{usage.line}: fleet {' '.join(command)} {flag} "
                        f"takes {{{choices.group(1)}}}, not {wrong}"
                    )
    assert not problems, "\n".join(problems)


def test_the_generated_access_control_shown_is_what_fleet_acl_prints() -> None:
    text = README.read_text(encoding="utf-8")
    start = text.index("<details><summary>generated access control")
    shown = text[text.index("```json5\n", start) + len("```json5\n") :]
    shown = shown[: shown.index("\n```")]
    config = load_fleet_config(README.parent / "deploy" / "fleet.example.toml")
    assert shown == acl_json5(config).rstrip("\n")


def test_fleet_help_is_a_description_and_commands_that_exist() -> None:
    """``fleet --help``: one line saying what fleet is, then three commands to start with."""
    out = run_fleet_process("--help").stdout  # the console script itself
    description = out.split("\n\n")[1]
    assert "\n" not in description.strip(), description
    assert "``" not in description, "the raw module docstring again"
    epilog = out.rsplit("options:", 1)[1].split("\n\n", 1)[1]
    shown = [line.split("  ", 2)[1] for line in epilog.splitlines() if line.startswith("  fleet ")]
    assert len(shown) == 3, epilog
    for command in shown:
        words = command.split()
        if words[1] == "SUBCOMMAND":
            continue
        found = _command_of(command)
        assert found is not None, f"fleet --help shows {command!r}, not a command"
        known = set(_FLAG.findall(_usage_of(found)))
        assert set(_FLAG.findall(command)) <= known, command
