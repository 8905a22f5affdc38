"""``fleet bench tls``: what the secured router's gateway costs, against Zenoh's own TLS.

Two secured routers run side by side, each a process of its own with the same fleet config
(``[security]``, a fresh CA in a temporary folder) and the same generated access control:

- ``direct``: a Zenoh router listening with mutual TLS itself (``fleet.bus.router.run_router``
  without a front: what ``fleet router`` ran before revocation);
- ``gateway``: ``fleet router --config``: the TLS gateway (revocation and role checks,
  ``fleet.security.gateway``) in front of an inner Zenoh router on 127.0.0.1.

Against each, this process opens two client sessions, robot 1's (publisher of its pose) and an
operator's (subscriber), and times ``--samples`` puts from publisher to subscriber through the
router (one process's clock at both ends: the put's stamp in the payload, the callback's time).
The paths are interleaved in rounds of :data:`ROUND`, so that a drifting load favours neither;
through the gateway a sample crosses it twice (publisher to router, router to subscriber).
It also times ``--opens`` session opens per path (TLS handshakes and Zenoh's, through the
gateway the inner hop's too).

Outputs in ``--out`` (default ``benches/results/tls/``): ``table.txt`` (the table printed) and
``results.json`` (settings, machine, load, the summary, every latency).
"""

from __future__ import annotations

import json
import os
import platform
import struct
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import zenoh

from fleet.argtypes import integer
from fleet.bench.args import add_output_options, bench_parser, runs_folder
from fleet.bench.table import Column, Table
from fleet.bus import BusError, free_port, open_session
from fleet.runner.report import percentiles
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles
from fleet.security.authority import init_ca, issue

__all__ = ["PATHS", "ROUND", "format_table", "main", "summarize"]

DEFAULT_OUT = Path("benches/results/tls")
PATHS = ("direct", "gateway")
ROUND = 50  # samples per path before switching to the other
_PERIOD_S = 0.005  # between two puts
_LOST_WAIT_S = 1.0  # how long a sample may take before it counts as lost
_FLEET = "tlsbench"
# The direct router: the same config, its TLS files and generated access control, no gateway.
_DIRECT = """import sys
from pathlib import Path
from fleet.bus.router import router_settings, run_router
from fleet.schemas.config import load_fleet_config
from fleet.security.acl import access_control
config = load_fleet_config(sys.argv[1])
tls = config.security.files("router", Path(config.source_dir))
sys.exit(run_router(router_settings((sys.argv[2],), tls), access_control(config)))
"""
_CONFIG = """fleet = "{fleet}"
scenario = "case1"
[zenoh]
connect = ["{endpoint}"]
[security]
[[robots]]
id = 1
link = "tcp:127.0.0.1:1"
"""


class _Timer:
    """Latencies (ms) of the stamped samples one subscriber receives."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.arrived: dict[int, float] = {}

    def on_sample(self, sample: zenoh.Sample) -> None:
        now_ns = time.perf_counter_ns()
        seq, sent_ns = struct.unpack("<qq", bytes(sample.payload.to_bytes())[:16])
        with self._lock:
            self.arrived[seq] = (now_ns - sent_ns) / 1e6

    def count(self) -> int:
        with self._lock:
            return len(self.arrived)


def _tls(certs: Path, name: str) -> TlsFiles:
    return TlsFiles(
        ca=str(certs / "ca.crt"), cert=str(certs / f"{name}.crt"), key=str(certs / f"{name}.key")
    )


def _client(endpoint: str, tls: TlsFiles) -> ZenohSettings:
    return ZenohSettings(mode="client", connect=(endpoint,), tls=tls)


def _start_routers(root: Path, stack: ExitStack) -> dict[str, str]:
    """Both routers, each with its config and log under ``root``, once they listen; path ->
    endpoint."""
    certs = root / "certs"
    init_ca(certs, fleet=_FLEET)
    for role, name in (("router", "router"), ("robot", "robot-1"), ("operator", "operator")):
        issue(certs, role, name)
    endpoints = {}
    for path in PATHS:
        endpoint = f"tls/127.0.0.1:{free_port()}"
        config = root / f"{path}.toml"
        config.write_text(_CONFIG.format(fleet=_FLEET, endpoint=endpoint), encoding="utf-8")
        gateway = ["-m", "fleet.cli", "router", "--config", str(config), "--zenoh-listen"]
        head = ["-c", _DIRECT, str(config)] if path == "direct" else gateway
        argv = [sys.executable, *head, endpoint]
        log = (root / f"{path}.log").open("wb")
        stack.callback(log.close)
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        stack.callback(_stop, proc)
        endpoints[path] = endpoint
    for path, endpoint in endpoints.items():
        # A robot session that reaches the router: it listens (through its gateway or not).
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            try:
                open_session(
                    _client(endpoint, _tls(certs, "robot-1")), wait_s=2.0, retry=False
                ).close()
                break
            except BusError:  # not up yet; the deadline bounds the wait
                time.sleep(0.2)
        else:
            raise RuntimeError(
                f"the {path} router did not come up: {(root / f'{path}.log').read_text()}"
            )
    return endpoints


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM, then SIGKILL after 10 s."""
    if proc.poll() is None:
        proc.terminate()
    try:
        proc.wait(10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5.0)


def _stamped(seq: int) -> bytes:
    return struct.pack("<qq", seq, time.perf_counter_ns())


def _measure(endpoints: dict[str, str], certs: Path, samples: int) -> dict[str, list[float | None]]:
    """Per path, the latency (ms) of each of ``samples`` puts, None for one lost."""
    key = keys.pose(_FLEET, 1)
    with ExitStack() as stack:
        publishers: dict[str, zenoh.Publisher] = {}
        timers: dict[str, _Timer] = {}
        for path, endpoint in endpoints.items():
            operator = stack.enter_context(
                open_session(_client(endpoint, _tls(certs, "operator")), wait_s=5.0, retry=False)
            )
            robot = stack.enter_context(
                open_session(_client(endpoint, _tls(certs, "robot-1")), wait_s=5.0, retry=False)
            )
            timers[path] = _Timer()
            stack.callback(operator.declare_subscriber(key, timers[path].on_sample).undeclare)
            publishers[path] = robot.declare_publisher(key, express=True)
            stack.callback(publishers[path].undeclare)
        for path, publisher in publishers.items():
            _warm_up(path, publisher, timers[path])
        sent: dict[str, list[int]] = {path: [] for path in PATHS}
        seq = 0
        for r in range((samples + ROUND - 1) // ROUND):
            order = PATHS if r % 2 == 0 else PATHS[::-1]
            for path in order:
                for _ in range(min(ROUND, samples - len(sent[path]))):
                    publishers[path].put(_stamped(seq))
                    sent[path].append(seq)
                    seq += 1
                    time.sleep(_PERIOD_S)
        deadline = time.monotonic() + _LOST_WAIT_S
        while time.monotonic() < deadline and any(timers[p].count() < len(sent[p]) for p in PATHS):
            time.sleep(0.02)
        return {path: [timers[path].arrived.get(n) for n in sent[path]] for path in PATHS}


def _warm_up(path: str, publisher: zenoh.Publisher, timer: _Timer) -> None:
    """Put until one sample arrives (the subscription has reached the router), at most 10 s;
    the warm-up samples (negative sequence numbers) are then forgotten."""
    for n in range(1, 501):
        publisher.put(_stamped(-n))
        time.sleep(0.02)
        if timer.count():
            timer.arrived.clear()
            return
    raise RuntimeError(f"no sample arrived through the {path} router in 10 s")


def _opens(endpoints: dict[str, str], certs: Path, opens: int) -> dict[str, list[float]]:
    """Per path, the time (ms) to open a robot's client session, ``opens`` times, interleaved."""
    out: dict[str, list[float]] = {path: [] for path in PATHS}
    for _ in range(opens):
        for path in PATHS:
            t0 = time.perf_counter()
            session = open_session(
                _client(endpoints[path], _tls(certs, "robot-1")), wait_s=5.0, retry=False
            )
            out[path].append((time.perf_counter() - t0) * 1e3)
            session.close()
    return out


def summarize(
    latency_ms: dict[str, list[float | None]], open_ms: dict[str, list[float]]
) -> list[dict[str, Any]]:
    """Per path: samples, latency percentiles (ms), lost, session-open percentiles (ms)."""
    out = []
    for path in PATHS:
        got = [v for v in latency_ms[path] if v is not None]
        out.append(
            {
                "path": path,
                "samples": len(latency_ms[path]),
                "latency_ms": percentiles(got),
                "lost": len(latency_ms[path]) - len(got),
                "open_ms": percentiles(open_ms[path]),
            }
        )
    return out


TLS_TABLE = Table(
    [
        Column("path", 9, "<"),
        Column("samples", 8, before=""),
        *(Column(h, 8, fmt=".2f", before="") for h in ("p50", "p99", "max")),
        Column("lost", 6, before=""),
        *(Column(h, 10, fmt=".1f", before="") for h in ("open p50", "open p99")),
    ]
)


def format_table(summary: list[dict[str, Any]], load: tuple[float, float]) -> str:
    """The summary as a text table, direct first; latencies and opens in ms."""
    title = (
        "fleet bench tls: put -> subscriber through a secured router, direct Zenoh TLS vs its "
        f"gateway, ms (1-min load {load[0]:.2f} -> {load[1]:.2f})"
    )
    rows = [
        [
            s["path"],
            s["samples"],
            s["latency_ms"]["p50"],
            s["latency_ms"]["p99"],
            s["latency_ms"]["max"],
            s["lost"],
            s["open_ms"]["p50"],
            s["open_ms"]["p99"],
        ]
        for s in summary
    ]
    return title + "\n" + TLS_TABLE.text(rows)


def main(argv: list[str] | None = None) -> int:
    """``fleet bench tls``; returns 0, or 1 when a sample was lost."""
    p = bench_parser("tls", __doc__)
    p.add_argument(
        "--samples",
        type=integer(ge=ROUND, le=1_000_000),
        default=2000,
        metavar="N",
        help=f"timed puts per path (default 2000, at least {ROUND})",
    )
    p.add_argument(
        "--opens",
        type=integer(ge=1, le=10_000),
        default=20,
        metavar="K",
        help="timed session opens per path (default 20)",
    )
    add_output_options(
        p,
        out_default=DEFAULT_OUT,
        out_help=f"results folder (default {DEFAULT_OUT})",
        keep_runs="the certificates, configs and both routers' logs",
    )
    args = p.parse_args(argv)
    load0 = os.getloadavg()[0]
    with runs_folder(args.keep_runs, "tls") as root, ExitStack() as stack:
        endpoints = _start_routers(root, stack)
        latency_ms = _measure(endpoints, root / "certs", args.samples)
        open_ms = _opens(endpoints, root / "certs", args.opens)
    load = (load0, os.getloadavg()[0])
    summary = summarize(latency_ms, open_ms)
    table = format_table(summary, load)
    doc = {
        "bench": "tls",
        "samples_per_path": args.samples,
        "opens_per_path": args.opens,
        "period_s": _PERIOD_S,
        "machine": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
        },
        "load_average_1min": list(load),
        "summary": summary,
        "latency_ms": latency_ms,
        "open_ms": open_ms,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.txt").write_text(table + "\n", encoding="utf-8")
    (args.out / "results.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(doc) if args.json else table)
    return 0 if all(s["lost"] == 0 for s in summary) else 1


if __name__ == "__main__":
    sys.exit(main())
