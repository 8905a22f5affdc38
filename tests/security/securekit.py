"""Helpers of the security tests: certificates, a secured fleet config, real processes, an
observer session that keeps every robot's newest status and the simulator's truth.

Every session is on 127.0.0.1 with a fresh port, multicast scouting off; processes are started
with ``python -m fleet.cli`` and killed by PID at the end (``Procs.stop_all``).
"""

from __future__ import annotations

import os
import subprocess
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fleet.bus import subscribe_typed
from fleet.bus.session import DropCounter
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings
from fleet.schemas.messages import Pose, RobotStatus, SimTruth
from fleet.schemas.security import TlsFiles
from fleet.security.authority import init_ca, issue
from testkit import fleet_argv, stop_processes, wait_for

TWO_ROBOTS = """
name = "secure-two"
description = "Two robots far apart in open space; nothing moves them but the test's commands"
graph = "complete"
[[robots]]
id = 1
model = "p3dx"
start_m = [0.0, 0.0]
[[robots]]
id = 2
model = "p3dx"
start_m = [0.0, 5.0]
"""

NAMES = (
    ("router", "router"),
    ("master", "master"),
    ("robot", "robot-1"),
    ("robot", "robot-2"),
    ("operator", "operator"),
    ("sim", "sim"),
)


def make_certs(directory: Path, hosts: tuple[str, ...] = ()) -> Path:
    """A fleet CA in ``directory`` and every process's certificate (router also for ``hosts``)."""
    init_ca(directory, fleet="test")
    for role, name in NAMES:
        issue(directory, role, name, hosts=hosts if role == "router" else ())
    return directory


def tls_of(directory: Path, name: str) -> TlsFiles:
    """The TLS files of certificate ``name`` in ``directory``."""
    d = Path(directory)
    return TlsFiles(ca=str(d / "ca.crt"), cert=str(d / f"{name}.crt"), key=str(d / f"{name}.key"))


def client(endpoint: str, tls: TlsFiles | None) -> ZenohSettings:
    """Client settings for one endpoint (TLS when ``tls``)."""
    return ZenohSettings(mode="client", connect=(endpoint,), tls=tls)


def write_config(
    path: Path,
    fleet: str,
    endpoint: str,
    sim_base: int,
    *,
    scenario: str,
    mode: str = "centralized",
    extra: str = "",
    failover: bool = False,
) -> Path:
    """A secured fleet config next to ``certs/`` (the default [security] paths)."""
    path.write_text(
        f'fleet = "{fleet}"\nscenario = "{scenario}"\nmode = "{mode}"\n'
        f'[zenoh]\nconnect = ["{endpoint}"]\n'
        f"[safety]\ncommand_timeout_s = 0.5\nallow_teleop = true\n"
        f"[failover]\nenabled = {str(failover).lower()}\n"
        f"[security]\n"
        f'[[robots]]\nid = 1\nlink = "tcp:127.0.0.1:{sim_base}"\n'
        f'[[robots]]\nid = 2\nlink = "tcp:127.0.0.1:{sim_base + 1}"\n{extra}',
        encoding="utf-8",
    )
    return path


def fleet_cmd(*args: str, netns: str | None = None) -> list[str]:
    """argv for ``fleet ARGS`` with this interpreter (inside ``netns`` when given)."""
    argv = fleet_argv(*args)
    return ["ip", "netns", "exec", netns, *argv] if netns else argv


@dataclass
class Procs:
    """Started processes and their log files; :meth:`stop_all` terminates them by PID."""

    log_dir: Path
    started: list[tuple[str, subprocess.Popen, Path]] = field(default_factory=list)

    def start(
        self, name: str, argv: list[str], env: dict[str, str] | None = None
    ) -> subprocess.Popen:
        log = self.log_dir / f"{name}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                argv, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})}
            )
        self.started.append((name, proc, log))
        return proc

    def log(self, name: str) -> str:
        for n, _p, path in self.started:
            if n == name:
                return path.read_text(errors="replace")
        return ""

    def logs(self) -> str:
        return "\n".join(
            f"--- {n} (exit {p.poll()})\n{path.read_text(errors='replace')[-3000:]}"
            for n, p, path in self.started
        )

    def stop_all(self, timeout_s: float = 8.0) -> None:
        stop_processes([proc for _n, proc, _l in reversed(self.started)], timeout_s)


def agent_cmd(config: Path, rid: int) -> list[str]:
    """argv of robot ``rid``'s agent of the fleet ``config`` (no pose file)."""
    return fleet_cmd("agent", "--config", str(config), "--robot", str(rid), "--no-pose-file")


def start_fleet(
    procs: Procs,
    config: Path,
    endpoint: str,
    scenario: Path,
    base: int,
    robot_ids: tuple[int, ...],
    *,
    master: bool = False,
) -> None:
    """Start a secured fleet's processes, in order: the router on ``endpoint`` (waited for
    until it listens), the simulator of ``scenario`` with ports from ``base``, an agent per
    robot of ``robot_ids`` and, with ``master``, the master."""
    cfg = ("--config", str(config))
    router = procs.start("router", fleet_cmd("router", *cfg, "--zenoh-listen", endpoint))
    assert wait_for(lambda: "listening on" in procs.log("router"), 20.0), procs.logs()
    assert router.poll() is None
    procs.start("sim", fleet_cmd("sim", str(scenario), *cfg, "--port-base", str(base)))
    for rid in robot_ids:
        procs.start(f"agent{rid}", agent_cmd(config, rid))
    if master:
        procs.start("master", fleet_cmd("master", *cfg))


class Observer:
    """An (operator) session's view: newest status and pose per robot, newest truth."""

    def __init__(self, session: zenoh.Session, fleet: str) -> None:
        self.lock = threading.Lock()
        self.status: dict[int, RobotStatus] = {}
        self.pose: dict[int, Pose] = {}
        self.truth: SimTruth | None = None
        self.drops = DropCounter()
        self._subs = [
            subscribe_typed(
                session,
                keys.all_robots(fleet, "status"),
                RobotStatus,
                self._keep(self.status),
                self.drops,
            ),
            subscribe_typed(
                session, keys.all_robots(fleet, "pose"), Pose, self._keep(self.pose), self.drops
            ),
            subscribe_typed(session, keys.sim_truth(fleet), SimTruth, self._on_truth, self.drops),
        ]

    def _keep(self, bucket: dict) -> Callable[[object, str], None]:
        def cb(msg: object, _key: str) -> None:
            with self.lock:
                bucket[msg.robot_id] = msg

        return cb

    def _on_truth(self, msg: SimTruth, _key: str) -> None:
        with self.lock:
            self.truth = msg

    def accepted(self, rid: int) -> int:
        with self.lock:
            st = self.status.get(rid)
            return -1 if st is None else st.commands_accepted

    def latest_status(self, rid: int) -> RobotStatus | None:
        with self.lock:
            return self.status.get(rid)

    def latest_pose(self, rid: int) -> Pose | None:
        with self.lock:
            return self.pose.get(rid)

    def true_xy(self, rid: int) -> tuple[float, float] | None:
        with self.lock:
            if self.truth is None:
                return None
            for r in self.truth.robots:
                if r.robot_id == rid:
                    return (r.x_m, r.y_m)
        return None

    def true_speed(self, rid: int) -> float | None:
        with self.lock:
            if self.truth is None:
                return None
            for r in self.truth.robots:
                if r.robot_id == rid:
                    return abs(r.v_m_s)
        return None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def forge_cert(directory: Path, common_name: str, role: str) -> TlsFiles:
    """A certificate with CN ``common_name`` and OU ``role`` signed by the CA in ``directory``,
    made with the cryptography API directly (``fleet keys issue`` refuses a CN that does not fit
    its role); written as ``forged-<CN>-<role>.crt``/``.key``; its TLS files."""
    import datetime as dt

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    d = Path(directory)
    ca = x509.load_pem_x509_certificate((d / "ca.crt").read_bytes())
    ca_key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), password=None)
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    subject = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, role),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
    )
    stem = d / f"forged-{common_name}-{role}"
    crt, pem = stem.with_suffix(".crt"), stem.with_suffix(".key")
    crt.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    pem.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return TlsFiles(ca=str(d / "ca.crt"), cert=str(crt), key=str(pem))


def start_secured_router(procs: Procs, config: Path, endpoint: str) -> subprocess.Popen:
    """``fleet router --config CONFIG --zenoh-listen ENDPOINT`` (through its gateway), once it
    says it listens."""
    from testkit import wait_for

    router = procs.start(
        "router", fleet_cmd("router", "--config", str(config), "--zenoh-listen", endpoint)
    )
    if not wait_for(
        lambda: "listening on" in procs.log("router") or router.poll() is not None, 20.0
    ):
        raise RuntimeError(procs.logs())
    if router.poll() is not None:
        raise RuntimeError(procs.logs())
    return router
