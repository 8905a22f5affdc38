"""Tests for fleet.agent.link: ArcosClient against fake robots over TCP, a pty and a loopback."""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from fleet.agent.errors import AgentError
from fleet.agent.link import ArcosClient, RobotSample, SonarBank
from fleet.agent.transport import parse_link
from fleet.schemas import arcos
from fleet.schemas.arcos import Command, Sip, StreamParser

N_DISCS = 16
DISCS_PER_SIP = 4


def sonar_raw(disc: int) -> int:
    return 1000 + 100 * disc


class FakeRobot:
    """An ARCOS robot stand-in: the sync state machine, then SIPs every ``sip_period_s``.

    ``handle`` and ``poll`` are transport-independent; ``serve`` runs them over any
    recv/send pair (a TCP socket or a pty master) until ``stop`` is set.
    """

    def __init__(
        self,
        subclass: str = "p3dx",
        *,
        start_open: bool = False,
        sip_period_s: float = 0.05,
        x_start_raw: int = 65500,
        config: arcos.RobotConfig | None = None,
        n_discs: int = N_DISCS,
    ) -> None:
        self.subclass = subclass
        self.config = config
        self.n_discs = n_discs
        self.stall_bump = 0
        self.sips_sent = 0
        self.state = "open" if start_open else "idle"
        self.sip_period_s = sip_period_s
        self.x_raw = x_start_raw
        self.next_disc = 0
        self.enabled = False
        self.cond = threading.Condition()
        self.commands: list[tuple[int, object]] = []  # every packet once synced
        self.sync_packets: list[int] = []
        self.sips_on = threading.Event()
        self.sips_on.set()
        self.stop = threading.Event()
        self.drop = threading.Event()  # close the connection (EOF for the client)
        self.parser = StreamParser()
        self._next_sip = 0.0

    # -- protocol logic
    def handle(self, body: bytes) -> list[bytes]:
        cmd, arg = arcos.decode_command(body)
        out: list[bytes] = []
        with self.cond:
            if self.state in ("idle", "sync1", "sync2"):
                self.sync_packets.append(cmd)
                expected = {"idle": 0, "sync1": 1, "sync2": 2}[self.state]
                if cmd != expected:
                    self.state = "idle"
                elif cmd == 0:
                    out.append(arcos.encode_command(0))
                    self.state = "sync1"
                elif cmd == 1:
                    out.append(arcos.encode_command(1))
                    self.state = "sync2"
                else:
                    out.append(arcos.encode_sync2_reply("TestBot", "Pioneer", self.subclass))
                    self.state = "ready"
            else:
                self.commands.append((cmd, arg))
                if cmd == Command.OPEN:
                    self.state = "open"
                elif cmd == Command.CLOSE:
                    self.state = "idle"
                    self.enabled = False
                elif cmd == Command.ENABLE:
                    self.enabled = arg == 1
                elif cmd == Command.CONFIG and self.config is not None:
                    out.append(arcos.encode_config(self.config))
            self.cond.notify_all()
        return out

    def sip(self) -> bytes:
        sonars = []
        for _ in range(DISCS_PER_SIP):
            sonars.append((self.next_disc, sonar_raw(self.next_disc)))
            self.next_disc = (self.next_disc + 1) % self.n_discs
        self.x_raw = (self.x_raw + 10) & 0xFFFF  # 16-bit like AMRISim; wraps at 65536
        sip = Sip(
            type=0x32,
            x_raw=self.x_raw,
            y_raw=0,
            th_raw=512,
            left_vel_raw=100,
            right_vel_raw=120,
            battery_dv=130,
            stall_bump=self.stall_bump,
            control=0,
            flags=0x1F if self.enabled else 0x1E,
            compass=0,
            sonars=tuple(sonars),
        )
        return arcos.encode_sip(sip)

    def poll(self) -> list[bytes]:
        now = time.monotonic()
        with self.cond:
            if self.state != "open" or not self.sips_on.is_set() or now < self._next_sip:
                return []
            self._next_sip = now + self.sip_period_s
            self.sips_sent += 1
            self.cond.notify_all()
            return [self.sip()]

    def serve(self, recv: Callable[[float], bytes | None], send: Callable[[bytes], None]) -> None:
        while not self.stop.is_set() and not self.drop.is_set():
            data = recv(0.01)
            if data is None:
                return
            for body in self.parser.feed(data):
                for packet in self.handle(body):
                    send(packet)
            for packet in self.poll():
                send(packet)

    # -- test helpers
    def wait_for(self, predicate: Callable[[], bool], timeout_s: float = 5.0) -> bool:
        with self.cond:
            return self.cond.wait_for(predicate, timeout_s)

    def has(self, cmd: int, arg: object) -> bool:
        return (cmd, arg) in self.commands


@contextlib.contextmanager
def tcp_robot(robot: FakeRobot) -> Iterator[int]:
    """Serve one connection at a time for ``robot`` on 127.0.0.1; yields the port."""
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(0.05)
    port = server.getsockname()[1]

    def run() -> None:
        while not robot.stop.is_set():
            try:
                conn, _ = server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:

                def recv(timeout_s: float, conn: socket.socket = conn) -> bytes | None:
                    ready, _, _ = select.select([conn], [], [], timeout_s)
                    if not ready:
                        return b""
                    try:
                        data = conn.recv(4096)
                    except OSError:
                        return None
                    return data or None

                def send(packet: bytes, conn: socket.socket = conn) -> None:
                    with contextlib.suppress(OSError):
                        conn.sendall(packet)

                robot.serve(recv, send)
            robot.drop.clear()

    thread = threading.Thread(target=run, name="fake-robot-tcp", daemon=True)
    thread.start()
    try:
        yield port
    finally:
        robot.stop.set()
        thread.join(timeout=5)
        server.close()
        assert not thread.is_alive()


@pytest.fixture
def robot() -> FakeRobot:
    return FakeRobot()


@pytest.fixture
def client_factory() -> Iterator[Callable[..., ArcosClient]]:
    clients: list[ArcosClient] = []

    def make(spec: str, **kwargs: object) -> ArcosClient:
        client = ArcosClient(parse_link(spec).open, **kwargs)  # type: ignore[arg-type]
        clients.append(client)
        return client

    yield make
    for c in clients:
        c.close()


# ----------------------------------------------------------------- wrong ports


def test_pty_that_never_answers() -> None:
    master, slave = os.openpty()
    path = os.ttyname(slave)
    try:
        client = ArcosClient(parse_link(f"serial:{path}").open, reply_timeout_s=0.2)
        with pytest.raises(AgentError) as info:
            client.connect(timeout_s=5.0)
        message = str(info.value)
        assert path in message
        assert "SYNC0" in message
        assert "3 attempts" in message
        assert not client.connected
        client.close()  # idempotent after a failed connect
    finally:
        os.close(master)
        os.close(slave)


def test_nonexistent_serial_port() -> None:
    client = ArcosClient(parse_link("serial:/dev/ttyDOESNOTEXIST").open)
    with pytest.raises(AgentError, match="/dev/ttyDOESNOTEXIST"):
        client.connect(timeout_s=1.0)


def test_tcp_nobody_listening() -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    client = ArcosClient(parse_link(f"tcp:127.0.0.1:{port}").open)
    with pytest.raises(AgentError, match=re.escape(f"127.0.0.1:{port}")):
        client.connect(timeout_s=1.0)


def test_a_robot_that_never_answers_is_given_up_once_the_agent_stops() -> None:
    """A port that accepts but never answers (a robot switched off behind a serial-to-TCP box):
    the stop ends the sync within a read slice, not after the 30 s connect timeout."""
    with socket.create_server(("127.0.0.1", 0)) as silent:
        port = silent.getsockname()[1]
        client = ArcosClient(parse_link(f"tcp:127.0.0.1:{port}").open, reply_timeout_s=10.0)
        stop = threading.Event()
        timer = threading.Timer(0.3, stop.set)
        timer.start()
        errors: list[AgentError] = []

        def connect() -> None:
            try:
                client.connect(timeout_s=30.0, abort=stop)
            except AgentError as exc:
                errors.append(exc)

        thread = threading.Thread(target=connect)
        thread.start()
        thread.join(timeout=10.0)  # a third of the timeout: it did not wait it out
        timer.cancel()
    assert not thread.is_alive()
    assert len(errors) == 1
    assert "the agent is stopping" in str(errors[0])


def test_unknown_model_is_an_agent_error(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot(subclass="p9zz")
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        with pytest.raises(AgentError, match="p9zz"):
            client.connect(timeout_s=3.0)


def test_an_sh_robot_keeps_its_own_distance_unit(
    client_factory: Callable[..., ArcosClient],
) -> None:
    # A P3-DX-SH shares the P3-DX's model but counts positions in mm (DistConv 1.0, not 0.485).
    robot = FakeRobot(subclass="p3dx-sh")
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=3.0)
        try:
            assert client.model.name == "p3dx"
            assert client.factors == arcos.factors_for("p3dx-sh")
        finally:
            client.close()


# ----------------------------------------------------------------- fake robot over TCP


def read_samples(client: ArcosClient, n: int, timeout_s: float = 5.0) -> list[RobotSample]:
    out: list[RobotSample] = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        s = client.read_sip(0.2)
        if s is not None:
            out.append(s)
    assert len(out) == n, f"only {len(out)} SIPs in {timeout_s} s"
    return out


def read_until_error(client: ArcosClient, timeout_s: float = 5.0) -> AgentError:
    """Read SIPs until read_sip raises; fail if it does not within timeout_s."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            client.read_sip(0.1)
        except AgentError as exc:
            return exc
    pytest.fail(f"read_sip did not raise within {timeout_s} s")


def test_fake_robot_over_tcp(robot: FakeRobot, client_factory: Callable[..., ArcosClient]) -> None:
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)
        assert client.connected
        assert client.alive
        assert client.model_name == "p3dx"
        assert client.model.n_sonars == N_DISCS
        assert (client.robot_name, client.robot_class, client.subclass) == (
            "TestBot",
            "Pioneer",
            "p3dx",
        )
        assert robot.sync_packets == [0, 1, 2]
        assert robot.wait_for(lambda: robot.has(Command.ENABLE, 1) and robot.has(Command.SONAR, 1))
        assert robot.commands[0] == (Command.OPEN, None)

        before = client.sonar_ages_s(time.monotonic_ns())
        assert len(before) == N_DISCS

        samples = read_samples(client, 12)  # crosses the fake's 16-bit x wrap at 65536
        xs = [s.x_m for s in samples]
        assert all(b > a for a, b in itertools.pairwise(xs)), xs
        step = 10 * 0.485 / 1000
        assert xs[-1] - xs[0] == pytest.approx(step * (len(xs) - 1), rel=1e-6)
        assert abs(xs[0]) < 0.1  # starts near the 16-bit fake's 65500 = -36 units
        s = samples[-1]
        assert s.theta_rad == pytest.approx(512 * 0.001534)
        assert s.v_m_s == pytest.approx(0.11)
        assert s.omega_rad_s == pytest.approx((120 - 100) / 2 * 0.0056)
        assert s.battery_v == pytest.approx(13.0)
        assert len(s.sonar_m) == DISCS_PER_SIP
        assert client.sips_received >= 12
        assert client.packets_dropped == 0

        # sonar bank: every disc read after a full sweep, with the fake's ranges
        now = time.monotonic_ns()
        ranges = client.sonar_ranges_m()
        ages = client.sonar_ages_s(now)
        assert ranges.shape == (N_DISCS,)
        np.testing.assert_allclose(ranges, [sonar_raw(d) / 1000 for d in range(N_DISCS)])
        assert len(ages) == N_DISCS
        assert np.all(np.isfinite(ages))
        assert min(ages) >= 0
        assert max(ages) < 2.0

        client.send_velocity(0.3, 0.5)
        assert robot.wait_for(lambda: robot.has(Command.VEL, 300) and robot.has(Command.RVEL, 29))
        client.stop()
        assert robot.wait_for(lambda: robot.has(Command.VEL, 0) and robot.has(Command.RVEL, 0))

        n_before = len(robot.commands)
        client.close()
        assert robot.wait_for(lambda: robot.has(Command.CLOSE, None))
        tail = robot.commands[n_before:]
        assert tail.index((Command.ENABLE, 0)) < tail.index((Command.CLOSE, None))
        assert not client.connected
        client.close()  # idempotent
        with pytest.raises(AgentError):
            client.read_sip(0.1)


def test_sonar_bank_before_reading(
    robot: FakeRobot, client_factory: Callable[..., ArcosClient]
) -> None:
    robot.sips_on.clear()
    robot.sip_period_s = 0.05
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        with pytest.raises(AgentError, match="not connected"):
            client.sonar_ranges_m()
        # no SIP ever arrives: connect itself reports it
        with pytest.raises(AgentError, match="no SIP"):
            client.connect(timeout_s=1.0)
        robot.sips_on.set()
        client.connect(timeout_s=3.0)
        ranges = client.sonar_ranges_m()
        ages = client.sonar_ages_s(time.monotonic_ns())
        # nothing consumed yet: discs never read are at max range with infinite age
        assert np.all(ranges == client.model.sonar_max_m)
        assert np.all(np.isinf(ages))


def test_robot_already_open(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot(start_open=True)
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)
        assert client.model_name == "p3dx"
        assert robot.commands[0] == (Command.PULSE, None)  # SYNC0 seen as a pulse while open
        assert (Command.CLOSE, None) in robot.commands
        assert read_samples(client, 2)


def test_dead_link_when_sips_stop(
    robot: FakeRobot, client_factory: Callable[..., ArcosClient]
) -> None:
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5, dead_after_s=0.4)
        client.connect(timeout_s=5.0)
        read_samples(client, 2)
        robot.sips_on.clear()
        error = read_until_error(client)
        assert f"no SIP from 127.0.0.1:{port}" in str(error)
        assert not client.alive
        assert not client.connected
        # reconnect works once the robot talks again
        robot.sips_on.set()
        robot.drop.set()
        client.connect(timeout_s=5.0)
        assert read_samples(client, 2)


def test_dead_link_on_eof(robot: FakeRobot, client_factory: Callable[..., ArcosClient]) -> None:
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)
        read_samples(client, 1)
        robot.drop.set()
        assert f"127.0.0.1:{port}" in str(read_until_error(client))
        assert not client.alive
        client.close()


def test_writes_from_many_threads(
    robot: FakeRobot, client_factory: Callable[..., ArcosClient]
) -> None:
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)

        def spam(k: int) -> None:
            for i in range(50):
                client.send_velocity(0.001 * (k * 100 + i), 0.0)

        threads = [threading.Thread(target=spam, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=5)
        assert robot.wait_for(lambda: sum(c == Command.VEL for c, _ in robot.commands) >= 200)
        assert robot.parser.dropped == 0  # no interleaved packets


# ----------------------------------------------------------------- fake robot over a pty


def test_fake_robot_over_serial_pty(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot()
    master, slave = os.openpty()
    path = os.ttyname(slave)

    def recv(timeout_s: float) -> bytes | None:
        ready, _, _ = select.select([master], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(master, 4096) or None
        except OSError:
            return None

    def send(packet: bytes) -> None:
        with contextlib.suppress(OSError):
            os.write(master, packet)

    thread = threading.Thread(target=robot.serve, args=(recv, send), daemon=True)
    thread.start()
    try:
        client = client_factory(f"serial:{path}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)
        assert client.model_name == "p3dx"
        assert robot.has(Command.HOSTBAUD, 2)
        assert read_samples(client, 3)
        client.send_velocity(-0.2, -0.1)
        assert robot.wait_for(lambda: robot.has(Command.VEL, -200) and robot.has(Command.RVEL, -6))
        client.close()
        assert robot.wait_for(lambda: robot.has(Command.CLOSE, None))
    finally:
        robot.stop.set()
        thread.join(timeout=5)
        os.close(master)
        os.close(slave)
    assert not thread.is_alive()


# ----------------------------------------------------------------- keepalive (in-memory robot)


class LoopbackTransport:
    """A transport wired straight to a FakeRobot: no sockets, no timing."""

    name = "loopback"

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot
        self.parser = StreamParser()
        self.inbox = bytearray()
        self.written: list[tuple[int, object]] = []

    def write(self, data: bytes) -> None:
        for body in self.parser.feed(data):
            self.written.append(arcos.decode_command(body))
            for packet in self.robot.handle(body):
                self.inbox += packet

    def read(self, timeout_s: float) -> bytes:
        if not self.inbox and self.robot.state == "open":
            self.inbox += self.robot.sip()
        data, self.inbox = bytes(self.inbox), bytearray()
        return data

    def close(self) -> None:
        pass


def test_keepalive_resends_motion_and_pulses() -> None:
    transport = LoopbackTransport(FakeRobot())
    client = ArcosClient(lambda: transport, refresh_s=0.5)
    client.connect(timeout_s=2.0)
    assert client.read_sip(0.1) is not None
    transport.written.clear()

    now = time.monotonic_ns()
    client.keepalive(now)
    assert transport.written == []  # something went out just now (SONAR 1)
    client.keepalive(now + 600_000_000)
    assert transport.written == [(Command.PULSE, None)]

    transport.written.clear()
    client.send_velocity(0.2, math.radians(10))
    t_sent = time.monotonic_ns()
    assert transport.written == [(Command.VEL, 200), (Command.RVEL, 10)]
    client.keepalive(t_sent + 100_000_000)
    assert len(transport.written) == 2
    client.keepalive(t_sent + 600_000_000)
    assert transport.written[2:] == [(Command.VEL, 200), (Command.RVEL, 10)]  # no PULSE

    transport.written.clear()
    client.send_velocity(math.nan, 1.0)  # non-finite: stop
    assert transport.written == [(Command.VEL, 0), (Command.RVEL, 0)]
    client.close()
    assert transport.written[-2:] == [(Command.ENABLE, 0), (Command.CLOSE, None)]
    transport.written.clear()
    client.keepalive(time.monotonic_ns() + 10**10)  # closed: nothing
    assert transport.written == []


def test_sonar_bank() -> None:
    bank = SonarBank(3, 5.0)
    assert bank.n_discs == 3
    np.testing.assert_array_equal(bank.ranges_m(), [5.0, 5.0, 5.0])
    assert np.all(np.isinf(bank.ages_s(0)))
    assert bank.update(1, 1.25, 1_000_000_000)
    assert not bank.update(7, 1.0, 0)
    np.testing.assert_array_equal(bank.ranges_m(), [5.0, 1.25, 5.0])
    ages = bank.ages_s(3_500_000_000)
    assert ages[1] == pytest.approx(2.5)
    assert np.isinf(ages[0])
    assert np.isinf(ages[2])
    # A disc never read as the caller asks (a schema's stand-in for inf).
    assert bank.ages_s(3_500_000_000, never_s=1e9) == (1e9, 2.5, 1e9)


# ----------------------------------------------------------------- CONFIG, sonar rings, bursts


def low_config(subclass: str = "p3dx") -> arcos.RobotConfig:
    """A CONFIG reply whose ceilings are below the P3-DX model's (1.2 m/s, 300 deg/s)."""
    return arcos.RobotConfig(
        robot_type="Pioneer",
        subtype=subclass,
        serial="FAKE1",
        four_mots=0,
        rot_vel_top_deg_s=100,
        trans_vel_top_mm_s=1000,
        rot_accel_top_deg_s2=150,
        trans_accel_top_mm_s2=300,
        pwm_max=1000,
        name="TestBot",
        sip_cycle_ms=100,
        host_baud=0,
        aux1_baud=0,
        has_gripper=0,
        front_sonar=1,
        rear_sonar=1,
    )


def test_config_read_and_limits_applied(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot(config=low_config())
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.5)
        client.connect(timeout_s=5.0)
        config = client.robot_config
        assert config is not None
        assert config.serial == "FAKE1"
        assert config.sonar_count == 16
        # TransVelTop 1.0 m/s, but it brakes at TransAccTop 0.3 m/s^2: no faster than the
        # footprint filter's roll-out covers that stop (2 a (H - t) = 0.468 m/s).
        assert client.limits.max_v_m_s == pytest.approx(0.468)
        assert client.limits.max_omega_rad_s == pytest.approx(math.radians(100))
        # Each set to the model's limit (P3-DX: accel 0.5, decel 0.8 m/s^2, 300 deg/s^2)
        # but never above the robot's ceiling.
        for cmd, arg in (
            (Command.SETV, 468),
            (Command.SETRV, 100),
            (Command.SETA, 300),
            (Command.SETA, -300),
            (Command.SETRA, 150),
        ):
            assert robot.wait_for(lambda c=cmd, a=arg: robot.has(c, a)), (cmd, arg)
        config_at = robot.commands.index((Command.CONFIG, None))
        assert config_at < robot.commands.index((Command.SETV, 468))


def test_no_config_reply_keeps_model_limits(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot()
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.3)
        client.connect(timeout_s=5.0)
        assert client.robot_config is None
        assert client.limits == client.model.limits
        assert robot.wait_for(lambda: robot.has(Command.SETV, 1200))


def test_p3at_with_rear_ring_read_whole(client_factory: Callable[..., ArcosClient]) -> None:
    robot = FakeRobot("p3at", n_discs=16)
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.2)
        client.connect(timeout_s=5.0)
        assert client.model.n_sonars == 8  # until a rear disc reports
        read_samples(client, 6)  # 4 discs per SIP: every disc twice over
        assert client.model.n_sonars == 16
        ranges = client.sonar_ranges_m()
        assert ranges.shape == (16,)
        assert ranges.tolist() == pytest.approx([sonar_raw(d) / 1000 for d in range(16)])
        assert np.isfinite(client.sonar_ages_s(time.monotonic_ns())).all()
        assert client.sonar_outside == 0


def test_discs_outside_the_geometry_counted(
    client_factory: Callable[..., ArcosClient], caplog: pytest.LogCaptureFixture
) -> None:
    robot = FakeRobot("p3dx", n_discs=20)
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.2)
        client.connect(timeout_s=5.0)
        read_samples(client, 10)
        assert client.sonar_ranges_m().shape == (16,)
        assert client.sonar_outside >= 4
        assert sum("outside the p3dx geometry" in r.message for r in caplog.records) == 1


def test_burst_after_a_stall_hands_out_only_the_newest(
    client_factory: Callable[..., ArcosClient],
) -> None:
    robot = FakeRobot(sip_period_s=0.02)
    with tcp_robot(robot) as port:
        client = client_factory(f"tcp:127.0.0.1:{port}", reply_timeout_s=0.2)
        client.connect(timeout_s=5.0)
        first = read_samples(client, 2)[-1]
        # The reader stalls (as a frozen agent does) while the robot keeps sending.
        sent = robot.sips_sent
        bursts, superseded = client.sip_bursts, client.sips_superseded
        assert robot.wait_for(lambda: robot.sips_sent >= sent + 15)
        sample = client.read_sip(0.5)
        assert sample is not None
        assert sample.superseded >= 12
        assert client.sip_bursts == bursts + 1
        assert client.sips_superseded == superseded + sample.superseded
        # The odometry still went through every SIP: x advanced 10 units per SIP.
        per_sip_m = 10 * arcos.factors_for("p3dx").dist_conv / 1000
        assert sample.x_m - first.x_m == pytest.approx((sample.superseded + 1) * per_sip_m)
        nxt = client.read_sip(0.5)
        assert nxt is not None
        assert nxt.superseded <= 1
