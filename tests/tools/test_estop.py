"""``fleet estop``: its hand-built payload and settings equal the models', it loads nothing heavy
before the put, and it still engages, confirms and releases against a real router."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from fleet.bus import free_port, open_session, subscribe_estop
from fleet.bus.options import resolve_zenoh
from fleet.cli import build_parser
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings
from fleet.schemas.messages import EStop, RobotPhase, RobotStatus, decode, encode
from fleet.tools.estop import estop_payload, plain_settings
from testkit import fleet_argv, wait_for


@pytest.mark.parametrize("engaged", [True, False])
@pytest.mark.parametrize("reason", ["", "robot 2 heading for a person", "Not-Halt ü ✋", "x" * 300])
@pytest.mark.parametrize("stamp_ns", [0, 123_456_789, 2**63 - 1])
def test_payload_is_the_models_encoding(engaged: bool, reason: str, stamp_ns: int) -> None:
    payload = estop_payload(engaged, stamp_ns, reason)
    assert payload == encode(EStop(engaged=engaged, stamp_ns=stamp_ns, reason=reason))
    assert decode(payload, EStop) == EStop(engaged=engaged, stamp_ns=stamp_ns, reason=reason)


def test_payload_refuses_what_the_model_refuses() -> None:
    with pytest.raises(ValueError, match="stamp_ns"):
        estop_payload(True, -1)
    with pytest.raises(ValueError, match="stamp_ns"):
        estop_payload(True, 2**63)


FLAG_SETS = [
    [],
    ["--zenoh-connect", "tcp/10.0.0.1:7447"],
    ["--zenoh-connect", "tcp/10.0.0.1:7447,tcp/10.0.0.2:7447"],
    ["--zenoh-listen", "tcp/127.0.0.1:7500"],
    ["--zenoh-listen", "tcp/127.0.0.1:7500", "--zenoh-mode", "client"],
    ["--zenoh-listen", "tcp/127.0.0.1:7500", "--zenoh-connect", "tcp/10.0.0.1:7447"],
    ["--zenoh-mode", "peer"],
    ["--zenoh-mode", "router"],
    ["--zenoh-mode", "client"],
    ["--zenoh-mode", "peer", "--zenoh-connect", "tcp/10.0.0.1:7447"],
    ["--multicast", "on"],
    ["--multicast", "off", "--zenoh-mode", "peer"],
]


@pytest.mark.parametrize("flags", FLAG_SETS, ids=" ".join)
def test_plain_settings_are_resolve_zenohs(flags: list[str]) -> None:
    args = build_parser("estop").parse_args(["estop", *flags])
    want = resolve_zenoh(
        None,
        connect=tuple(args.zenoh_connect),
        listen=tuple(args.zenoh_listen),
        mode=args.zenoh_mode,
        multicast=None if args.multicast is None else args.multicast == "on",
    )
    assert isinstance(want, ZenohSettings)
    assert dataclasses.asdict(plain_settings(args)) == want.model_dump()


HEAVY = ("pydantic", "pydantic_core", "numpy", "fleet.schemas.messages", "fleet.schemas.config")


def test_nothing_heavy_before_the_put() -> None:
    """Everything the engage runs before its put is imported with the parser (module level):
    none of it may load pydantic, numpy or the message models."""
    code = (
        "import sys\n"
        "from fleet.cli import build_parser\n"
        "build_parser('estop')\n"
        "import fleet.tools.estop, fleet.bus.session, fleet.signals\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


class _ScriptedAgent:
    """Robot ``robot_id``'s side of the e-stop as the agent does it, on real Zenoh: a liveliness
    token, the e-stop subscription (engage and release keys) and a status at once on each
    change, with the time each EStop arrived."""

    def __init__(self, session: zenoh.Session, fleet: str, robot_id: int) -> None:
        self.session, self.fleet, self.robot_id = session, fleet, robot_id
        self.estopped = False
        self.heard: list[tuple[EStop, int]] = []
        self.lock = threading.Lock()
        self.token = session.liveliness().declare_token(keys.alive_robot(fleet, robot_id))
        self.pub = session.declare_publisher(keys.status(fleet, robot_id))
        self.subs = subscribe_estop(session, fleet, self._on_estop, lambda _k, _r: None)

    def _on_estop(self, msg: EStop) -> None:
        with self.lock:
            self.estopped = msg.engaged
            self.heard.append((msg, time.monotonic_ns()))
        self.pub.put(
            encode(
                RobotStatus(
                    robot_id=self.robot_id,
                    stamp_ns=time.monotonic_ns(),
                    model="p3dx",
                    mode="centralized",
                    phase=RobotPhase.ESTOPPED if msg.engaged else RobotPhase.IDLE,
                    link_up=True,
                    motors_enabled=True,
                    estopped=msg.engaged,
                )
            )
        )

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.pub.undeclare()
        self.token.undeclare()


@pytest.fixture
def router() -> Iterator[tuple[zenoh.Session, str, str]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fleet = f"estop{free_port()}"
    with open_session(ZenohSettings(mode="router", listen=(endpoint,))) as session:
        yield session, endpoint, fleet


def test_engages_confirms_and_releases(router: tuple[zenoh.Session, str, str]) -> None:
    session, endpoint, fleet = router
    agents = [_ScriptedAgent(session, fleet, rid) for rid in (1, 2)]
    # The confirmation window is wall time, which a loaded box stretches: what is tested is
    # that each robot confirms, not how soon (fleet bench estop measures that).
    base = ("--fleet", fleet, "--zenoh-connect", endpoint, "--confirm-s", "10")
    try:
        out = subprocess.run(
            fleet_argv("estop", *base, "--reason", "test"),
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert out.returncode == 0, out.stderr
        assert f"e-stop ENGAGED for fleet {fleet}: confirmed by robots [1, 2]" in out.stdout
        for agent in agents:
            assert agent.estopped
            # The first put and its four repeats, each the model's encoding of an engage.
            assert wait_for(lambda a=agent: len(a.heard) >= 5, 2.0)
            assert all(m.engaged and m.reason == "test" for m, _ in agent.heard)

        out = subprocess.run(
            fleet_argv("estop", *base, "--release"), capture_output=True, text=True, timeout=30
        )
        assert out.returncode == 0, out.stderr
        assert "e-stop released" in out.stdout
        assert wait_for(lambda: not any(a.estopped for a in agents), 2.0)
    finally:
        for agent in agents:
            agent.close()


def test_no_live_agent_is_exit_1(router: tuple[zenoh.Session, str, str]) -> None:
    _session, endpoint, fleet = router
    out = subprocess.run(
        fleet_argv("estop", "--fleet", fleet, "--zenoh-connect", endpoint),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 1
    assert "no live agent answered" in out.stderr
    assert "Traceback" not in out.stderr


def test_a_live_robot_that_does_not_confirm_is_named_with_the_window(
    router: tuple[zenoh.Session, str, str],
) -> None:
    session, endpoint, fleet = router
    token = session.liveliness().declare_token(keys.alive_robot(fleet, 4))  # alive, no status
    try:
        out = subprocess.run(
            fleet_argv(
                "estop", "--fleet", fleet, "--zenoh-connect", endpoint, "--confirm-s", "0.3"
            ),
            capture_output=True,
            text=True,
            timeout=30,
        )
    finally:
        token.undeclare()
    assert out.returncode == 1, out.stderr
    assert out.stdout == ""  # never "ENGAGED ... confirmed by robots []"
    assert out.stderr.startswith(
        f"fleet estop: e-stop NOT CONFIRMED for fleet {fleet}: no live robot of [4] confirmed "
        "it within 0.3 s: robots may still be moving"
    )


def test_no_router_is_one_line_exit_2() -> None:
    out = subprocess.run(
        fleet_argv("estop", "--zenoh-connect", f"tcp/127.0.0.1:{free_port()}"),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert out.stderr.startswith("fleet estop: no Zenoh router reachable")
    assert len(out.stderr.strip().splitlines()) == 1


def test_a_release_no_agent_answers_says_only_that_it_was_not_confirmed(
    router: tuple[zenoh.Session, str, str],
) -> None:
    _session, endpoint, fleet = router
    out = subprocess.run(
        fleet_argv("estop", "--release", "--fleet", fleet, "--zenoh-connect", endpoint),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 1
    assert out.stdout == ""
    assert out.stderr.startswith(
        f"fleet estop: release NOT CONFIRMED for fleet {fleet}: no live agent answered: "
    )
    assert len(out.stderr.splitlines()) == 1


def test_a_release_no_live_robot_confirms_names_them_and_the_window(
    router: tuple[zenoh.Session, str, str],
) -> None:
    session, endpoint, fleet = router
    token = session.liveliness().declare_token(keys.alive_robot(fleet, 4))  # alive, no status
    try:
        argv = ("estop", "--release", "--fleet", fleet, "--zenoh-connect", endpoint)
        out = subprocess.run(
            fleet_argv(*argv, "--confirm-s", "0.3"), capture_output=True, text=True, timeout=30
        )
    finally:
        token.undeclare()
    assert out.returncode == 1, out.stderr
    assert out.stdout == ""
    assert out.stderr.startswith(
        f"fleet estop: release NOT CONFIRMED for fleet {fleet}: no live robot of [4] confirmed it "
        "within 0.3 s"
    )
    assert len(out.stderr.splitlines()) == 1


def test_an_engage_no_agent_confirms_says_only_that(router: tuple[zenoh.Session, str, str]) -> None:
    _session, endpoint, fleet = router
    out = subprocess.run(
        fleet_argv("estop", "--fleet", fleet, "--zenoh-connect", endpoint, "--confirm-s", "0.3"),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 1
    assert out.stdout == ""  # never "ENGAGED ... confirmed by robots []"
    assert out.stderr.startswith(f"fleet estop: e-stop NOT CONFIRMED for fleet {fleet}: ")
    assert len(out.stderr.splitlines()) == 1
