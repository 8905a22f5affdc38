"""Root conftest: makes the suite's shared helpers (``tests/testkit.py``) importable everywhere.

The helpers live in ``testkit`` rather than here because ``from conftest import ...`` is not
reliable: the conftests below (``tests/agent/conftest.py``) are also modules named ``conftest``
and pytest swaps ``sys.modules["conftest"]`` as it loads each one. pytest's default "prepend"
import mode already puts this folder on ``sys.path`` when it loads this file; the insert below
keeps ``import testkit`` working under any import mode.
"""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

_HERE = str(Path(__file__).resolve().parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)


def _worker_port_range() -> str | None:
    """Under pytest-xdist, this worker's own slice of 20000-31999 ($FLEET_PORT_RANGE): workers
    never draw the same port, and processes the tests start inherit the slice."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if not worker.startswith("gw") or count < 2:
        return None
    size = 12_000 // count
    low = 20_000 + int(worker[2:]) * size
    return f"{low}-{low + size - 1}"


_RANGE = _worker_port_range()
if _RANGE is not None:
    os.environ["FLEET_PORT_RANGE"] = _RANGE


# Tests that run whole fleets with injected faults, or make network namespaces in this one
# (addresses from one /15), run one at a time on one xdist worker (``--dist loadgroup``).
_ONE_AT_A_TIME = ("tests/bench/test_faults.py", "tests/deploy/test_netns.py")


# Modules whose tests share one costly module-scoped set-up (a whole recorded run, a bench,
# a secured router): each module's tests go to one worker, so the set-up runs once.
_SHARED_SETUP = (
    "tests/observe/test_run_record.py",
    "tests/bench/test_controller.py",
    "tests/security/test_attacks.py",
    "tests/security/test_flood.py",
    "tests/security/test_goal_lies.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.nodeid.startswith(_ONE_AT_A_TIME):
            item.add_marker(pytest.mark.xdist_group("one-at-a-time"))
        elif item.nodeid.startswith(_SHARED_SETUP):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::", 1)[0]))
    # The one-at-a-time group first: minutes on one worker, it set the end of the suite when
    # xdist handed it out late. The rest keeps its order, which spreads the multi-process runs
    # among light tests (all of them at once loaded the box enough for contacts in crossing4).
    items.sort(key=lambda item: not item.nodeid.startswith(_ONE_AT_A_TIME))


# Agents the tests start keep their state files (pose, e-stop latch) in a folder of this test
# process, never in the user's ~/.local/state/fleet, unless a test names one itself.
if "FLEET_STATE_DIR" not in os.environ:
    _STATE_DIR = tempfile.mkdtemp(prefix="fleet-test-state-")
    os.environ["FLEET_STATE_DIR"] = _STATE_DIR
    atexit.register(shutil.rmtree, _STATE_DIR, ignore_errors=True)
