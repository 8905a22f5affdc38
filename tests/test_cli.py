"""The ``fleet`` command line fails cleanly: one line on stderr, exit code 2, never a traceback.

Every subcommand that reads a fleet config (``--config FLEET.toml``) or a scenario file is run as
a real process (forked from the tests' CLI fork server, ``cliserver.py``) on a missing file, a
file that is not TOML and a file with one bad field.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import re
import subprocess
import time
from pathlib import Path

import pytest

import clikit
import fleet
from clikit import help_usage, run_fleet, subcommands
from fleet.bus import BusError
from fleet.cli import build_parser
from fleet.errors import FleetError

pytestmark = pytest.mark.timeout(600)

# Subcommand -> the other arguments it needs to get as far as reading its --config (each one
# also bounded in time, should a bad file ever be accepted).
CONFIG_COMMANDS: dict[str, tuple[str, ...]] = {
    "agent": ("--robot", "1"),
    "master": (),
    "echo": ("--duration-s", "1"),
    "drive": ("--robot", "1", "--v-m-s", "0", "--duration-s", "0.1"),
    "status": ("--wait-s", "0.1"),
    "calibrate": ("--robot", "1", "--dry-run"),
    "pose": ("confirm", "--robot", "1", "--timeout-s", "0.1"),
    "estop": (),
    "console": (),
    "ros2": (),
    "record": ("--duration-s", "0.1"),
    "view": ("--duration-s", "0.1", "--port", "0"),
    "replay": ("missing.mcap",),
    "router": ("--zenoh-listen", "tcp/127.0.0.1:0"),
    "acl": (),
    "sim": ("case1", "--no-zenoh", "--port-base", "0"),
    "run": ("case1", "--inproc", "--quiet"),  # the base config is read before the run
}
# Subcommand (and a label) -> the arguments after its positional SCENARIO file.
SCENARIO_COMMANDS: dict[str, tuple[str, ...]] = {
    "consensus": (),
    "run": ("--quiet",),  # a distributed run: the scenario is read before any process starts
    "run --inproc": ("--inproc", "--quiet"),
    "sim": ("--no-zenoh", "--port-base", "0"),
}
# Subcommands that read neither: each is listed with the reason.
NO_CONFIG_COMMANDS: dict[str, str] = {
    "bench": "benchmarks build their own scenarios and take no fleet config or scenario file",
    "keys": "makes certificates into a folder (init DIR, issue DIR ROLE NAME): no config file",
}

_BAD_CONFIG = """fleet = "x"
scenario = "case1"
mode = "bogus"

[[robots]]
id = 1
link = "tcp:127.0.0.1:8101"
"""
_BAD_SCENARIO = """name = "x"

[[robots]]
id = 1
model = "p9"
start_m = [0.0, 0.0]
"""
_NOT_TOML = 'fleet = "x"\nscenario = \n'
KINDS = ("missing", "not_toml", "bad_field")

_runs: dict[tuple[str, str, str], subprocess.CompletedProcess[str]] = {}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with one bad file of each kind, for configs and for scenarios."""
    root = tmp_path_factory.mktemp("cli")
    (root / "config-not_toml.toml").write_text(_NOT_TOML, encoding="utf-8")
    (root / "config-bad_field.toml").write_text(_BAD_CONFIG, encoding="utf-8")
    (root / "scenario-not_toml.toml").write_text(_NOT_TOML, encoding="utf-8")
    (root / "scenario-bad_field.toml").write_text(_BAD_SCENARIO, encoding="utf-8")
    return root


def _bad_run(
    workdir: Path, what: str, command: str, kind: str
) -> tuple[str, subprocess.CompletedProcess]:
    """(the bad file's name, the finished ``fleet`` process), each run once per session.

    ``what`` is "config" (the file is ``--config``) or "scenario" (the positional SCENARIO).
    """
    name = f"{what}-{kind}.toml"
    if (what, command, kind) not in _runs:
        if what == "config":
            argv = [command, "--config", name, *CONFIG_COMMANDS[command]]
        else:
            argv = [command.split()[0], name, *SCENARIO_COMMANDS[command]]
        _runs[what, command, kind] = run_fleet(*argv, cwd=workdir)
    return name, _runs[what, command, kind]


def _cases() -> list:
    cases = []
    for what, commands in (("config", CONFIG_COMMANDS), ("scenario", SCENARIO_COMMANDS)):
        for command in commands:
            cases.extend(
                pytest.param(what, command, kind, id=f"{command}-{what}-{kind}") for kind in KINDS
            )
    return cases


def test_every_subcommand_is_listed():
    """A new subcommand must be added to one of the lists above (or the test says which)."""
    listed = {*CONFIG_COMMANDS, *(c.split()[0] for c in SCENARIO_COMMANDS), *NO_CONFIG_COMMANDS}
    commands = subcommands()
    assert not sorted(set(commands) - listed), f"not in test_cli's lists: {set(commands) - listed}"
    assert not sorted(listed - set(commands)), f"not in fleet --help: {listed - set(commands)}"
    for command in commands:
        takes_config = re.search(r"(?<![\w-])--config\b", help_usage(command)) is not None
        assert takes_config == (command in CONFIG_COMMANDS), command


@pytest.mark.parametrize(("what", "command", "kind"), _cases())
def test_bad_file_is_one_line_and_exit_code_2(workdir: Path, what: str, command: str, kind: str):
    name, out = _bad_run(workdir, what, command, kind)
    lines = out.stderr.strip().splitlines()
    assert "Traceback" not in out.stderr + out.stdout, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    assert len(lines) == 1, out.stderr
    assert name in lines[0], lines[0]
    assert lines[0].startswith("fleet"), lines[0]


@pytest.mark.parametrize(("what", "command", "kind"), _cases())
def test_bad_file_line_names_the_subcommand(workdir: Path, what: str, command: str, kind: str):
    _, out = _bad_run(workdir, what, command, kind)
    assert out.stderr.startswith(f"fleet {command.split()[0]}: "), out.stderr


def test_master_refuses_a_decentralized_config(tmp_path: Path):
    """A fleet whose mode is decentralized has no master: one line, exit code 2."""
    config = tmp_path / "fleet.toml"
    config.write_text(_BAD_CONFIG.replace('"bogus"', '"decentralized"'), encoding="utf-8")
    # No router runs: the mode is checked before any Zenoh session is opened.
    out = run_fleet("master", "--config", str(config))
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("fleet master: "), lines[0]
    assert "decentralized" in lines[0], lines[0]
    assert str(config) in lines[0], lines[0]


def test_os_error_is_one_line_and_exit_code_2(tmp_path: Path):
    """An OSError that escapes a subcommand (here: --out below a plain file) is reported too."""
    (tmp_path / "plain").write_text("", encoding="utf-8")
    out = run_fleet("run", "case1", "--inproc", "--quiet", "--out", str(tmp_path / "plain" / "x"))
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("fleet run: "), lines[0]
    assert "plain" in lines[0], lines[0]


def test_every_package_error_is_a_fleet_error():
    """Each package's own error class (``fleet.<pkg>.errors``, and ``BusError``) derives from
    :class:`FleetError`, so ``fleet.cli.main`` catches them all."""
    found = {BusError}
    for info in pkgutil.iter_modules(fleet.__path__):
        if not info.ispkg:
            continue
        try:
            module = importlib.import_module(f"fleet.{info.name}.errors")
        except ModuleNotFoundError as exc:
            if exc.name != f"fleet.{info.name}.errors":
                raise
            continue
        found.update(
            value
            for value in vars(module).values()
            if isinstance(value, type)
            and issubclass(value, BaseException)
            and value.__module__ == module.__name__
        )
    assert len(found) >= 8, found
    not_rooted = sorted(c.__qualname__ for c in found if not issubclass(c, FleetError))
    assert not not_rooted, f"not derived from FleetError: {not_rooted}"


# Subcommands that touch Zenoh: each takes the one set of common options.
ZENOH_COMMANDS = (
    "sim",
    "agent",
    "master",
    "echo",
    "drive",
    "status",
    "calibrate",
    "estop",
    "console",
    "record",
    "view",
    "replay",
    "router",
    "run",
)
COMMON_OPTIONS = (
    "--config",
    "--fleet",
    "--zenoh-mode",
    "--zenoh-connect",
    "--zenoh-listen",
    "--multicast",
    "--log-level",
)
# Subcommands whose options are not checked here, each with the reason.
UNCHECKED_HELP: dict[str, str] = {}


def _subparser_names() -> list[str]:
    """Every subcommand ``build_parser`` registers (in process: no ``fleet --help`` run)."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[command]


@pytest.mark.parametrize("command", ZENOH_COMMANDS)
def test_zenoh_subcommands_take_the_common_options(command: str):
    flags = {f for a in _subparser(command)._actions for f in a.option_strings}
    missing = [o for o in COMMON_OPTIONS if o not in flags]
    assert not missing, f"fleet {command} lacks {missing}"


def test_every_option_has_help_text():
    missing = []
    for command in subcommands():
        if command in UNCHECKED_HELP:
            continue
        stack = [(command, _subparser(command))]
        while stack:
            name, parser = stack.pop()
            for action in parser._actions:
                if isinstance(action, argparse._SubParsersAction):
                    stack.extend((f"{name} {k}", p) for k, p in action.choices.items())
                elif not action.help and not isinstance(action, argparse._HelpAction):
                    missing.append(f"fleet {name} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, "no help text: " + ", ".join(missing)


def test_renamed_flags_are_gone_and_not_abbreviations():
    """Durations end in -s, speeds carry their units; an old name is an error, not a prefix."""
    for argv in (
        ["drive", "--robot", "1", "--v", "0.1", "--for", "1"],
        ["echo", "--duration", "1"],
        ["status", "--wait", "1"],
    ):
        with pytest.raises(SystemExit):
            build_parser(argv[0]).parse_args(argv)
    args = build_parser("drive").parse_args(
        ["drive", "--robot", "1", "--v-m-s", "0.1", "--omega-rad-s", "0.2", "--duration-s", "1"]
    )
    assert (args.v_m_s, args.omega_rad_s, args.duration_s) == (0.1, 0.2, 1.0)


def test_calibrate_dry_run_stores_nothing_but_reads_the_state_dir(tmp_path: Path):
    """``--dry-run`` ("store nothing") reaches the plan; the state dir is still the agent's,
    whose applied calibration the estimate undoes."""
    from fleet.tools.cli import _calibration_plan

    argv = ["calibrate", "--robot", "1", "--state-dir", str(tmp_path)]
    for extra, store in (([], True), (["--dry-run"], False)):
        plan = _calibration_plan(build_parser("calibrate").parse_args(argv + extra))
        assert (plan.store, plan.state_dir) == (store, tmp_path)


def test_list_flags_take_commas():
    args = build_parser("sim").parse_args(
        ["sim", "case1", "--rear-sonar", "1,2", "--zenoh-connect", "tcp/a:1, tcp/b:2"]
    )
    assert args.rear_sonar == (1, 2)
    assert args.zenoh_connect == ("tcp/a:1", "tcp/b:2")
    for bad in ("1,,2", "", "x"):
        with pytest.raises(SystemExit):
            build_parser("sim").parse_args(["sim", "case1", "--rear-sonar", bad])


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_router_refuses_another_zenoh_mode(mode: str):
    """A router is a router: one line naming the flag, exit code 2, before any Zenoh session."""
    out = run_fleet("router", "--zenoh-mode", mode, "--zenoh-listen", "tcp/127.0.0.1:0")
    assert "Traceback" not in out.stderr, out.stderr
    assert out.returncode == 2, (out.returncode, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("fleet router: --zenoh-mode "), lines[0]
    assert mode in lines[0], lines[0]


def test_router_keys_and_acl_flags():
    """--listen and --host are gone (no prefix of the new names either); the new ones parse, and
    keys and acl take --log-level but no Zenoh flag (they open no session)."""
    for argv in (
        ["router", "--listen", "tcp/127.0.0.1:7447"],
        ["keys", "issue", "d", "router", "router", "--host", "h"],
        ["keys", "issue", "d", "router", "router", "--hosts", "a,,b"],
        ["keys", "init", "d", "--zenoh-connect", "tcp/a:1"],
        ["acl", "--config", "f.toml", "--zenoh-mode", "client"],
    ):
        with pytest.raises(SystemExit):
            build_parser(argv[0]).parse_args(argv)
    args = build_parser("router").parse_args(
        [
            "router",
            "--zenoh-listen",
            "tcp/127.0.0.1:1,tcp/127.0.0.1:2",
            "--zenoh-connect",
            "tcp/10.0.0.2:7447",
            "--multicast",
            "off",
            "--log-level",
            "debug",
            "--fleet",
            "lab",
            "--no-acl",
        ]
    )
    assert args.zenoh_listen == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    assert args.zenoh_connect == ("tcp/10.0.0.2:7447",)
    assert (args.multicast, args.log_level, args.fleet, args.no_acl) == (
        "off",
        "debug",
        "lab",
        True,
    )
    args = build_parser("keys").parse_args(
        ["keys", "issue", "d", "router", "router", "--hosts", "10.0.0.5, robot1.lab"]
    )
    assert args.hosts == ("10.0.0.5", "robot1.lab")
    for argv in (
        ["keys", "init", "d", "--log-level", "warning"],
        ["keys", "issue", "d", "robot", "robot-1", "--log-level", "error"],
        ["acl", "--config", "f.toml", "--fleet", "x", "--log-level", "debug"],
    ):
        assert build_parser(argv[0]).parse_args(argv).log_level == argv[-1]


@pytest.mark.parametrize("command", sorted(_subparser_names()))
def test_a_bad_choice_is_one_line_naming_the_flag(command: str, capsys):
    """argparse's own errors are one line too (fleet.argtypes.OneLineParser), not the usage."""
    argv = {
        "consensus": ["consensus", "--graph", "ring"],
        "bench": ["bench", "loud"],
        "keys": ["keys", "init", "--log-level", "loud"],
    }.get(command, [command, "--log-level", "loud"])
    with pytest.raises(SystemExit) as info:
        build_parser(command).parse_args(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"fleet {command}"), err
    assert "invalid choice" in err, err
    assert err.endswith("--help)\n"), err


def test_the_fork_server_client_reads_two_replies_that_came_at_once() -> None:
    # A child that fails at once makes the server write "pid" and "code" together; both must
    # be read, the second from what the first read already took off the pipe.
    r, w = os.pipe()

    class _Proc:
        stdout = os.fdopen(r, "r")

        def poll(self) -> None:
            return None

    client = object.__new__(clikit._ForkServer)
    client._proc = _Proc()  # type: ignore[assignment]
    client._pending = b""
    os.write(w, b'{"pid": 7}\n{"code": 2}\n')
    deadline = time.monotonic() + 5.0
    assert client._read(deadline) == {"pid": 7}
    assert client._read(deadline) == {"code": 2}
    assert client._read(time.monotonic()) is None  # nothing more: no wait beyond the deadline
    os.close(w)
    _Proc.stdout.close()
