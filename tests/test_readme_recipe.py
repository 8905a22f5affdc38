"""The README's by-hand recipe runs as written, and runs again in the same folder.

The shell block after ``<!-- recipe: by-hand -->`` in README.md is run line by line as real
processes: ``. .venv/bin/activate`` puts this interpreter's ``bin`` (where ``fleet`` is) first on
PATH, ``CMD &`` and ``for k in 1 2; do CMD & done`` start background processes, ``kill -INT
$(jobs -p)`` sends SIGINT to every one of them, and any other ``fleet ...`` line runs in the
foreground and must exit 0. The only changes: a temporary working directory holding a copy of
``deploy/fleet.sim.toml``, the ports 7447, 8101 and 8102 replaced by fresh ones in the
commands and in that copy, and ``FLEET_STATE_DIR`` (which the README documents) pointing into
the temporary directory.

The second run is the re-run trap of issue 19: the pose files of the first run say both robots
stand at their goals, while the new ``fleet sim`` puts them back at their starts. An agent on a
``tcp:`` link asks the simulator for the true pose at every connection (by default, the shipped
config does not say so), so the robots swap places again. At the end of each run every agent's
status says the truth in centralized mode too: phase ``reached``, reached, pose verified.
"""

from __future__ import annotations

import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from fleet.agent.statefile import read_pose
from fleet.bus import DropCounter, free_port, free_port_block, open_session, subscribe_typed
from fleet.control.consensus import scenario_goals
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings, load_fleet_config
from fleet.schemas.messages import Goal, RobotPhase, RobotStatus, SimTruth
from testkit import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
CONFIG = Path("deploy") / "fleet.sim.toml"
MARK = "<!-- recipe: by-hand -->"
_FOR = re.compile(r"for (\w+) in ([^;]+); do (.+) & done")
# Generous for case1 at time scale 2 (about 12 s of wall time) on a loaded 2-core box.
REACH_TIMEOUT_S = 180.0
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 20.0


def recipe_lines() -> list[str]:
    """The commands of the marked block, comments cut off."""
    text = README.read_text(encoding="utf-8")
    assert MARK in text, f"README.md has no {MARK!r} block"
    block = text.split(MARK, 1)[1].lstrip("\n")
    assert block.startswith("```sh\n"), f"{MARK} is not followed by a ```sh block"
    body = block.removeprefix("```sh\n").split("\n```", 1)[0]
    lines = [line.split(" #", 1)[0].strip() for line in body.splitlines()]
    return [line for line in lines if line and not line.startswith("#")]


@dataclass(frozen=True)
class Sighting:
    """Per robot: the simulator's truth (x m, y m) first seen, and when all had reached."""

    first: dict[int, tuple[float, float]]
    reached: dict[int, tuple[float, float]]


@dataclass
class Observer:
    """What the fleet says on Zenoh during one run: truth, goals and statuses per robot."""

    ids: tuple[int, ...]
    lock: threading.Lock = field(default_factory=threading.Lock)
    first_truth: dict[int, tuple[float, float]] = field(default_factory=dict)
    truth: dict[int, tuple[float, float]] = field(default_factory=dict)
    goals: dict[int, Goal] = field(default_factory=dict)
    statuses: dict[int, RobotStatus] = field(default_factory=dict)

    def on_truth(self, msg: SimTruth, _key: str) -> None:
        with self.lock:
            for r in msg.robots:
                self.first_truth.setdefault(r.robot_id, (r.x_m, r.y_m))
                self.truth[r.robot_id] = (r.x_m, r.y_m)

    def on_goal(self, msg: Goal, _key: str) -> None:
        with self.lock:
            self.goals[msg.robot_id] = msg

    def on_status(self, msg: RobotStatus, _key: str) -> None:
        with self.lock:
            self.statuses[msg.robot_id] = msg

    def all_up(self) -> bool:
        with self.lock:
            return all(i in self.statuses for i in self.ids)

    def all_reached(self) -> bool:
        with self.lock:
            return all(i in self.goals and self.goals[i].reached for i in self.ids)

    def all_say_reached(self) -> bool:
        """Every agent's own status: phase reached, reached, the pose verified."""
        with self.lock:
            return all(
                (s := self.statuses.get(i)) is not None
                and s.phase is RobotPhase.REACHED
                and s.reached
                and s.pose_verified
                for i in self.ids
            )

    def sighting(self) -> Sighting:
        with self.lock:
            return Sighting(dict(self.first_truth), dict(self.truth))


@contextmanager
def observing(endpoint: str, fleet: str, ids: tuple[int, ...]) -> Iterator[Observer]:
    """A Zenoh client of the recipe's router, listening to truth, goals and statuses."""
    seen, drops = Observer(ids), DropCounter()
    settings = ZenohSettings(connect=(endpoint,), multicast_scouting=False)
    with open_session(settings, wait_s=START_TIMEOUT_S, retry=False) as session:
        subs = [
            subscribe_typed(session, keys.sim_truth(fleet), SimTruth, seen.on_truth, drops),
            subscribe_typed(session, keys.all_robots(fleet, "goal"), Goal, seen.on_goal, drops),
            subscribe_typed(
                session, keys.all_robots(fleet, "status"), RobotStatus, seen.on_status, drops
            ),
        ]
        try:
            yield seen
        finally:
            for sub in subs:
                sub.undeclare()
    assert drops.count == 0, "the fleet put payloads that do not decode"


class Recipe:
    """Runs the recipe's lines in ``workdir`` as a shell would, keeping every process's PID."""

    def __init__(self, workdir: Path, ports: dict[str, str], env: dict[str, str]) -> None:
        self.workdir, self.ports, self.env = workdir, ports, env
        self.jobs: list[tuple[str, subprocess.Popen]] = []  # this run's background jobs
        self.started: list[subprocess.Popen] = []  # every process, for the final clean-up
        self.runs = 0
        self.logs = workdir / "logs"
        self.logs.mkdir(exist_ok=True)

    def substitute(self, text: str) -> str:
        for old, new in self.ports.items():
            text = re.sub(rf"\b{old}\b", new, text)
        return text

    def start(self, command: str) -> None:
        argv = shlex.split(command)
        name = f"run{self.runs}-{len(self.jobs)}-{argv[1]}"
        with (self.logs / f"{name}.log").open("wb") as log:
            proc = subprocess.Popen(
                argv,
                cwd=self.workdir,
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        self.jobs.append((name, proc))
        self.started.append(proc)

    def foreground(self, command: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            shlex.split(command),
            cwd=self.workdir,
            env=self.env,
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            timeout=START_TIMEOUT_S,
            check=False,
        )

    def interrupt_jobs(self) -> dict[str, int | None]:
        """``kill -INT $(jobs -p)``, then wait for each; their exit codes (None: still up)."""
        for _, proc in self.jobs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes: dict[str, int | None] = {}
        for name, proc in self.jobs:
            try:
                codes[name] = proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                codes[name] = None
        return codes

    def kill_leftovers(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=STOP_TIMEOUT_S)

    def output(self) -> str:
        return "\n".join(
            f"--- {p.name}\n" + p.read_text(errors="replace")[-3000:]
            for p in sorted(self.logs.glob("*.log"))
        )

    def run(self, fleet: str, ids: tuple[int, ...], endpoint: str) -> Sighting:
        """Every line of the recipe, in order, watching the fleet from the router's start."""
        self.runs += 1
        self.jobs = []
        sighting: Sighting | None = None
        with ExitStack() as stack:
            seen: Observer | None = None
            for line in map(self.substitute, recipe_lines()):
                if line == ". .venv/bin/activate":
                    continue  # the PATH of self.env
                if seen is None and self.jobs:
                    # The router came first: watch from before the robots can move.
                    seen = stack.enter_context(observing(endpoint, fleet, ids))
                loop = _FOR.fullmatch(line)
                if loop:
                    var, values, body = loop.groups()
                    for value in values.split():
                        self.start(body.replace(f"${var}", value))
                elif line == "kill -INT $(jobs -p)":
                    assert seen is not None, "kill before anything started"
                    assert wait_for(seen.all_reached, REACH_TIMEOUT_S), (
                        f"goals {seen.goals}\n{self.output()}"
                    )
                    sighting = seen.sighting()
                    assert wait_for(seen.all_say_reached, START_TIMEOUT_S), (
                        f"statuses {seen.statuses}\n{self.output()}"
                    )
                    codes = self.interrupt_jobs()
                    bad = {name: code for name, code in codes.items() if code not in (0, 130)}
                    assert not bad, f"exit codes after SIGINT: {bad}\n{self.output()}"
                elif line.endswith(" &"):
                    self.start(line.removesuffix(" &"))
                elif line.startswith("fleet "):
                    assert seen is not None, f"{line}: no router started before it"
                    assert wait_for(seen.all_up, START_TIMEOUT_S), self.output()
                    done = self.foreground(line)
                    assert done.returncode == 0, f"{line}: {done}\n{self.output()}"
                    rows = [row.split(":")[0] for row in done.stdout.splitlines()]
                    assert rows == [f"robot {i}" for i in ids], done.stdout
                else:
                    pytest.fail(f"a README recipe line this test cannot run: {line!r}")
        assert sighting is not None, "the recipe never stopped its processes"
        return sighting


def test_the_by_hand_recipe_runs_twice_in_a_row(tmp_path: Path) -> None:
    lines = recipe_lines()
    assert lines[0] == ". .venv/bin/activate", lines
    bin_dir = Path(sys.executable).parent
    assert (bin_dir / "fleet").is_file(), f"no fleet script beside {sys.executable}"
    router_port, base = free_port(), free_port_block(2)
    ports = {"7447": str(router_port), "8101": str(base), "8102": str(base + 1)}
    shipped = (ROOT / CONFIG).read_text(encoding="utf-8")
    (tmp_path / "deploy").mkdir()
    copy = tmp_path / CONFIG
    recipe = Recipe(
        tmp_path,
        ports,
        {
            **os.environ,
            "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
            "VIRTUAL_ENV": str(bin_dir.parent),
            "FLEET_STATE_DIR": str(tmp_path / "state"),
        },
    )
    copy.write_text(recipe.substitute(shipped), encoding="utf-8")
    for old in ports:
        assert re.search(rf"\b{old}\b", shipped + "\n".join(lines)), f"port {old} no longer used"
    config = load_fleet_config(copy)
    scenario = config.load_scenario()
    ids = scenario.ids
    starts = {r.id: r.start_m for r in scenario.robots}
    goals = {
        rid: (float(g[0]), float(g[1]))
        for rid, g in zip(ids, scenario_goals(scenario), strict=True)
    }
    endpoint = f"tcp/127.0.0.1:{router_port}"
    try:
        for attempt in ("first", "second"):
            seen = recipe.run(config.fleet, ids, endpoint)
            for rid in ids:
                assert math.dist(seen.first[rid], starts[rid]) < 0.05, (
                    f"{attempt} run: robot {rid} did not start at {starts[rid]}: {seen.first[rid]}"
                )
                # Reached for real: the simulator's truth is at the consensus goal, across the
                # arena from the start (6 m in case1), not where a stale pose file said it was.
                assert math.dist(seen.reached[rid], goals[rid]) < 0.3, (
                    f"{attempt} run: robot {rid} reported reached at truth {seen.reached[rid]}, "
                    f"goal {goals[rid]}\n{recipe.output()}"
                )
            if attempt == "first":
                # The trap is set: pose files say the robots stand at their goals.
                for rid in ids:
                    record = read_pose(
                        tmp_path / "state" / f"{config.fleet}-robot{rid}.json", config.fleet, rid
                    )
                    assert record is not None
                    assert math.dist((record.x_m, record.y_m), goals[rid]) < 0.3, record
        anchored = sum(
            p.read_text(errors="replace").count("ANCHORED to the simulator's true pose")
            for p in recipe.logs.glob("run*-agent.log")
        )
        assert anchored >= 2 * len(ids), recipe.output()
    finally:
        recipe.kill_leftovers()
