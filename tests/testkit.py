"""Helpers shared by the whole test suite: waiting on a condition, a loopback Zenoh pair,
stopping processes, and an independent reference for the consensus goals of eq. (2).

Import them as ``from testkit import wait_for`` (``tests/conftest.py`` says why that works).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import TypeVar

import numpy as np
import zenoh

from fleet.bus import free_port, open_session
from fleet.schemas.config import ZenohSettings

__all__ = [
    "fleet_argv",
    "reference_goals",
    "stop_process",
    "stop_processes",
    "wait_for",
    "zenoh_pair",
]

T = TypeVar("T")


def fleet_argv(*args: str) -> list[str]:
    """The argv that runs ``fleet ARGS`` with this interpreter (``python -m fleet.cli``)."""
    return [sys.executable, "-m", "fleet.cli", *args]


def wait_for(pred: Callable[[], T], timeout_s: float = 10.0, poll_s: float = 0.02) -> T:
    """Evaluate ``pred`` every ``poll_s`` (s) until it is truthy or ``timeout_s`` (s) pass.

    Returns the value ``pred`` returned last: the first truthy one, else the falsy one of its
    evaluation at (or just after) the deadline, so that ``assert wait_for(...)`` fails exactly
    when the condition never held. Only ``pred`` is called again: it may act (re-send a
    message, say) as well as check, but no run is ever repeated.
    """
    if timeout_s < 0.0 or poll_s <= 0.0:
        raise ValueError(f"timeout_s {timeout_s} must be >= 0 and poll_s {poll_s} > 0")
    # An Event nobody sets: its wait() is a bounded pause on the monotonic clock.
    pause = threading.Event()
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        remaining = deadline - time.monotonic()
        if value or remaining <= 0.0:
            return value
        pause.wait(min(poll_s, remaining))


@contextmanager
def zenoh_pair(listener_mode: str = "peer") -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """Two Zenoh sessions on a fresh 127.0.0.1 port, multicast scouting off: (listener, client).

    ``listener_mode`` is "peer" or "router" (a router also routes between later clients); the
    other session is a client connected to it (``ZenohSettings``' mode for a connecting one).
    """
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(
            ZenohSettings(mode=listener_mode, listen=(endpoint,), multicast_scouting=False)
        ) as listener,
        open_session(ZenohSettings(connect=(endpoint,), multicast_scouting=False)) as other,
    ):
        yield listener, other


def stop_processes(procs: Sequence[subprocess.Popen], timeout_s: float = 8.0) -> None:
    """SIGTERM every process still running, then wait for each; SIGKILL those that outlast
    ``timeout_s`` (s). All are signalled first so that they shut down side by side."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=timeout_s)


def stop_process(proc: subprocess.Popen, timeout_s: float = 8.0) -> int:
    """:func:`stop_processes` for one process; its exit code."""
    stop_processes([proc], timeout_s)
    return proc.wait(timeout=timeout_s)


def reference_goals(
    adjacency: np.ndarray, starts_m: np.ndarray, offsets_m: np.ndarray
) -> np.ndarray:
    """The goals eq. (2) converges to, computed here independently of ``fleet.control``.

    x_i* = w^T (x(0) - δ) + δ_i with w the left null vector of L = D - A (w^T L = 0,
    sum(w) = 1), found from the SVD of L^T (the code under test solves a least-squares
    system instead). On a balanced graph w is uniform: the offset-corrected average.

    Raises:
        ValueError: 0 is not a simple eigenvalue of L (the graph is not strongly connected).
    """
    a = np.asarray(adjacency, dtype=float)
    lap = np.diag(a.sum(axis=1)) - a
    _u, sigma, vt = np.linalg.svd(lap.T)
    if sigma[-1] > 1e-9 or (len(sigma) > 1 and sigma[-2] < 1e-9):
        raise ValueError(f"L has no simple zero eigenvalue (singular values {sigma})")
    w = vt[-1] / vt[-1].sum()
    starts = np.asarray(starts_m, dtype=float)
    offsets = np.asarray(offsets_m, dtype=float)
    return (w @ (starts - offsets))[None, :] + offsets
