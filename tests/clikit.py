"""Helpers for tests of the ``fleet`` command line: it runs as a subprocess, its help in process."""

from __future__ import annotations

import atexit
import contextlib
import functools
import io
import json
import os
import re
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from fleet.cli import main
from testkit import fleet_argv

__all__ = [
    "TIMEOUT_S",
    "fleet_command",
    "help_usage",
    "run_fleet",
    "run_fleet_process",
    "subcommands",
]

# Generous: a loaded 2-core box takes about a second to start the CLI and fail on a bad file.
TIMEOUT_S = 60.0


def fleet_command(*args: str) -> list[str]:
    """The argv of ``fleet ARGS``: the venv's console script, else ``python -m fleet.cli``."""
    script = Path(sys.executable).with_name("fleet")
    if script.is_file():
        return [str(script), *args]
    return fleet_argv(*args)


def run_fleet_process(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``fleet ARGS`` (the console script) to completion (or :data:`TIMEOUT_S`), with stdin
    closed: a whole interpreter of its own."""
    return subprocess.run(
        fleet_command(*args),
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )


def run_fleet(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``fleet ARGS`` to completion (or :data:`TIMEOUT_S`) in a process forked from this
    test process's fork server (``cliserver.py``): a real process with its own stdin (closed),
    output and exit code, without the interpreter's start and imports."""
    return _fork_server().run(list(args), Path.cwd() if cwd is None else cwd)


class _ForkServer:
    """One ``cliserver.py`` process, started on first use and ended with this process."""

    def __init__(self) -> None:
        self._proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("cliserver.py"))],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self._lock = threading.Lock()
        # Replies read from the pipe's descriptor and split here: a buffered readline() could
        # take both replies of a fast child ("pid", then "code") at once, and select() would
        # then wait on an empty pipe for the second one, which sits in the buffer.
        self._pending = b""
        atexit.register(self.close)

    def _read(self, deadline: float) -> dict[str, int] | None:
        """The server's next reply, or None when ``deadline`` (monotonic s) passes first."""
        out = self._proc.stdout
        if out is None:
            raise RuntimeError("the CLI fork server has no stdout")
        fd = out.fileno()
        while b"\n" not in self._pending:
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                return None
            chunk = os.read(fd, 4096)
            if not chunk:
                raise RuntimeError(f"the CLI fork server exited ({self._proc.poll()})")
            self._pending += chunk
        line, self._pending = self._pending.split(b"\n", 1)
        return json.loads(line)

    def run(self, argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
        with self._lock, tempfile.TemporaryDirectory(prefix="fleet-cli-") as tmp:
            out, err = Path(tmp, "stdout"), Path(tmp, "stderr")
            request = {"argv": argv, "cwd": str(cwd), "stdout": str(out), "stderr": str(err)}
            stdin = self._proc.stdin
            if stdin is None:
                raise RuntimeError("the CLI fork server has no stdin")
            stdin.write(json.dumps(request) + "\n")
            stdin.flush()
            deadline = time.monotonic() + TIMEOUT_S
            started = self._read(deadline)
            if started is None:
                raise RuntimeError("the CLI fork server did not fork in time")
            done = self._read(deadline)
            if done is None:
                with contextlib.suppress(ProcessLookupError):  # it may end meanwhile
                    os.kill(started["pid"], signal.SIGKILL)
                self._read(time.monotonic() + TIMEOUT_S)
                raise subprocess.TimeoutExpired(["fleet", *argv], TIMEOUT_S)
            return subprocess.CompletedProcess(
                ["fleet", *argv],
                done["code"],
                out.read_text(encoding="utf-8", errors="replace"),
                err.read_text(encoding="utf-8", errors="replace"),
            )

    def close(self) -> None:
        if self._proc.stdin is not None:
            self._proc.stdin.close()  # EOF: the server ends
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait(timeout=5.0)


@functools.cache
def _fork_server() -> _ForkServer:
    return _ForkServer()


@functools.cache
def help_usage(*args: str) -> str:
    """The ``usage:`` block of ``fleet ARGS --help`` (every option argparse knows is in it).

    Printed in this process by ``fleet.cli.main`` (a bench's own parser included), at a fixed
    width: a process per subcommand cost the suite ~40 s. ``test_readme`` runs the console
    script's ``--help`` as a real process."""
    argv = [*args, "--help"]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), _columns(80):
        try:
            main(argv)
        except SystemExit as exc:
            if exc.code not in (0, None):
                raise RuntimeError(f"fleet {' '.join(args)} --help exited {exc.code}") from exc
        else:
            raise RuntimeError(f"fleet {' '.join(args)} --help did not exit")
    return out.getvalue().split("\n\n", 1)[0]


@contextlib.contextmanager
def _columns(width: int) -> Iterator[None]:
    """argparse wraps help to $COLUMNS (else the terminal's): fixed, as in a pipe."""
    saved = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(width)
    try:
        yield
    finally:
        if saved is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = saved


def subcommands(*args: str) -> list[str]:
    """The subcommands ``fleet ARGS --help`` lists in its usage line's ``{a,b,...}``."""
    found = re.search(r"\{([a-z0-9_,-]+)\}", help_usage(*args))
    if found is None:
        raise RuntimeError(f"fleet {' '.join(args)} --help lists no subcommands")
    return found.group(1).split(",")
