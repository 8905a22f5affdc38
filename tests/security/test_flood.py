"""An e-stop flood from one robot certificate (issue 22, part 4), over a real ``fleet router``
with mutual TLS and the generated access control, a real ``fleet sim``, three real agents and a
real master.

Robot 2's certificate publishes e-stop engages as fast as one Python process can for
``FLOOD_S``. Engaging is its right, so the fleet stops; what must hold is the rest of the fleet's
traffic (robots 1 and 3 keep >= 9 poses/s and >= 9 commands/s, counted by an observer session
over the flood window), one operator release after the flood (the stop ends within 1 s and stays
ended), and the logs (a few hundred lines per process over the whole test).

Run as a script, this module is the flooding process (``python test_flood.py ENDPOINT CERTS
FLEET DURATION_S``): it prints how many engages it sent and the stamp of the last one.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from securekit import (
    Observer,
    Procs,
    client,
    fleet_cmd,
    make_certs,
    start_fleet,
    tls_of,
    write_config,
)

from fleet.bus import free_port, free_port_block, open_session
from fleet.schemas import keys
from fleet.security.authority import issue
from fleet.tools.estop import estop_confirmed, estop_payload
from testkit import wait_for

FLOOD_S = 10.0
OTHERS = (1, 3)  # the robots whose traffic must keep flowing (robot 2's certificate floods)
MIN_RATE_HZ = 9.0
MAX_LOG_LINES = 300  # per process, over the whole test
RELEASE_S = 1.0  # one release ends the stop within this (s)

THREE_ROBOTS = """
name = "secure-three"
description = "Three robots far apart in open space; no goals: the master commands zero"
graph = "complete"
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
[[robots]]
id = 2
model = "p3dx"
start_m = [0.0, 5.0]
[[robots]]
id = 3
model = "p3dx"
start_m = [5.0, 0.0]
"""


class Arrivals:
    """Arrival times (monotonic s) of raw samples on robot ``rid``'s pose and cmd_vel keys."""

    def __init__(self, session: zenoh.Session, fleet: str, robots: tuple[int, ...]) -> None:
        self._lock = threading.Lock()
        self.times: dict[tuple[str, int], list[float]] = {}
        self._subs = [
            session.declare_subscriber(key(fleet, rid), self._keep((name, rid)))
            for rid in robots
            for name, key in (("pose", keys.pose), ("cmd_vel", keys.cmd_vel))
        ]

    def _keep(self, what: tuple[str, int]):
        bucket = self.times.setdefault(what, [])

        def cb(_sample: zenoh.Sample) -> None:
            t = time.monotonic()
            with self._lock:
                bucket.append(t)

        return cb

    def rate_hz(self, what: tuple[str, int], t0: float, t1: float) -> float:
        """Samples per second that arrived between ``t0`` and ``t1`` (monotonic s)."""
        with self._lock:
            n = sum(1 for t in self.times.get(what, ()) if t0 <= t < t1)
        return n / (t1 - t0)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


@dataclass
class Fleet:
    fleet: str
    endpoint: str
    certs: Path
    config: Path
    procs: Procs
    operator: zenoh.Session
    observer: Observer


@pytest.fixture(scope="module")
def fleet3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    import numpy as np

    tmp_path = tmp_path_factory.mktemp("flood")
    certs = make_certs(tmp_path / "certs")
    issue(certs, "robot", "robot-3")
    (tmp_path / "three.toml").write_text(THREE_ROBOTS, encoding="utf-8")
    fleet = f"flood{os.getpid()}"
    endpoint = f"tls/127.0.0.1:{free_port()}"
    base = free_port_block(3, np.random.default_rng())
    third = f'[[robots]]\nid = 3\nlink = "tcp:127.0.0.1:{base + 2}"\n'
    config = write_config(
        tmp_path / "fleet.toml", fleet, endpoint, base, scenario="three.toml", extra=third
    )
    procs = Procs(tmp_path)
    operator = observer = None
    try:
        start_fleet(procs, config, endpoint, tmp_path / "three.toml", base, (1, 2, 3), master=True)
        operator = open_session(client(endpoint, tls_of(certs, "operator")), retry=False)
        observer = Observer(operator, fleet)
        up = wait_for(
            lambda: all(
                (s := observer.latest_status(r)) is not None and s.link_up for r in (1, 2, 3)
            ),
            60.0,
        )
        assert up, procs.logs()
        yield Fleet(fleet, endpoint, certs, config, procs, operator, observer)
    finally:
        if observer is not None:
            observer.close()
        if operator is not None:
            operator.close()
        procs.stop_all()


def _estopped(f: Fleet, robots: tuple[int, ...], engaged: bool, after_ns: int = 0) -> bool:
    """Every robot's newest status (stamped after ``after_ns``, monotonic) shows ``engaged``."""
    return all(
        (s := f.observer.latest_status(r)) is not None
        and s.stamp_ns > after_ns
        and s.estopped == engaged
        for r in robots
    )


def _log_lines(f: Fleet) -> dict[str, int]:
    names = ("master", "agent1", "agent2", "agent3")
    return {n: f.procs.log(n).count("\n") for n in names}


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_estop_flood_from_one_robot_certificate(fleet3: Fleet):
    f = fleet3
    arrivals = Arrivals(f.operator, f.fleet, OTHERS)
    try:
        # The master commands every robot (zero: no goals) before the flood starts.
        assert wait_for(
            lambda: (
                arrivals.rate_hz(("cmd_vel", 1), time.monotonic() - 1.0, time.monotonic()) > 5.0
            ),
            30.0,
        ), f.procs.logs()
        flood = subprocess.Popen(
            [sys.executable, __file__, f.endpoint, str(f.certs), f.fleet, str(FLOOD_S)],
            stdout=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(Path(__file__).parent.parent)},
        )
        try:
            out, _ = flood.communicate(timeout=FLOOD_S + 30.0)
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait(5.0)
        assert flood.returncode == 0, out
        fields = dict(line.split("=", 1) for line in out.split())
        t0, t1 = float(fields["start_s"]), float(fields["end_s"])
        sent, last_wall_ns = int(fields["sent"]), int(fields["last_wall_ns"])
        print(f"flood: {sent} engages in {t1 - t0:.1f} s ({sent / (t1 - t0):.0f}/s)")
        rates = {w: arrivals.rate_hz(w, t0, t1) for w in sorted(arrivals.times)}
        print("during the flood (per s):", {f"{n}{r}": round(v, 1) for (n, r), v in rates.items()})
        assert _estopped(f, (1, 2, 3), True), f.procs.logs()
        # One release, once the flood's engages are older than the latch's skew tolerance.
        from fleet.control.estop_latch import SKEW_TOLERANCE_NS

        assert wait_for(lambda: time.time_ns() > last_wall_ns + SKEW_TOLERANCE_NS, 5.0)
        released_ns = time.monotonic_ns()
        result = estop_confirmed(f.operator, f.fleet, False, confirm_s=RELEASE_S)
        took_s = (time.monotonic_ns() - released_ns) / 1e9
        print(f"release confirmed by {result.confirmed} of {result.alive} in {took_s:.2f} s")
        assert result.confirmed == (1, 2, 3), f.procs.logs()
        # It stays released: statuses sent 2 s after the release still show it.
        later_ns = released_ns + 2_000_000_000
        assert wait_for(
            lambda: all(
                (s := f.observer.latest_status(r)) is not None and s.stamp_ns > later_ns
                for r in (1, 2, 3)
            ),
            10.0,
        )
        assert _estopped(f, (1, 2, 3), False), f.procs.logs()
        lines = _log_lines(f)
        print("log lines:", lines)
        for (name, rid), rate in rates.items():
            assert rate >= MIN_RATE_HZ, (name, rid, rates)
        assert max(lines.values()) <= MAX_LOG_LINES, lines
    finally:
        arrivals.close()


@pytest.mark.slow
def test_a_release_with_a_robot_certificate_says_only_that_it_was_denied(fleet3: Fleet):
    f = fleet3
    assert estop_confirmed(f.operator, f.fleet, True, reason="test", confirm_s=10.0).confirmed
    text = f.config.read_text(encoding="utf-8")
    robot2 = text.replace(
        "[security]\n", '[security]\ncert = "certs/robot-2.crt"\nkey = "certs/robot-2.key"\n'
    )
    as_robot2 = f.config.with_name("as-robot-2.toml")
    as_robot2.write_text(robot2, encoding="utf-8")
    argv = fleet_cmd("estop", "--release", "--config", str(as_robot2), "--confirm-s", "1")
    out = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert out.returncode == 1, out.stderr
    assert out.stdout == ""
    assert out.stderr.startswith(f"fleet estop: release DENIED for fleet {f.fleet}: "), out.stderr
    assert "robot-2.crt is a robot certificate" in out.stderr
    assert len(out.stderr.splitlines()) == 1
    assert _estopped(f, (1, 2, 3), True)
    # The operator's release, by the same command, is confirmed.
    out = subprocess.run(
        fleet_cmd("estop", "--release", "--config", str(f.config), "--confirm-s", "10"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(
        f"e-stop released for fleet {f.fleet}: confirmed by robots [1, 2, 3]"
    )


def _flood(endpoint: str, certs: Path, fleet: str, duration_s: float) -> None:
    """Publish e-stop engages with robot 2's certificate as fast as possible."""
    with open_session(client(endpoint, tls_of(certs, "robot-2")), retry=False) as s:
        pub = s.declare_publisher(
            keys.estop(fleet),
            congestion_control=zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        start_s = time.monotonic()
        end_s = start_s + duration_s
        sent = 0
        stamp_ns = time.time_ns()
        while time.monotonic() < end_s:
            stamp_ns = time.time_ns()
            pub.put(estop_payload(True, stamp_ns, "flood"))
            sent += 1
        end_s = time.monotonic()
        pub.undeclare()
    print(f"sent={sent} start_s={start_s} end_s={end_s} last_wall_ns={stamp_ns}", flush=True)


if __name__ == "__main__":
    _flood(sys.argv[1], Path(sys.argv[2]), sys.argv[3], float(sys.argv[4]))
