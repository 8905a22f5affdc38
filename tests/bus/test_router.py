"""``fleet router`` and reachability (issue 11): a router routes between clients; a tool that
reaches no router exits non-zero naming the endpoint and "start `fleet router`"; a long-running
process says so loudly and connects once the router is up."""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading
import time

import pytest

from fleet.bus import BusError, connected, free_port, open_router, open_session, router_settings
from fleet.bus.router import DEFAULT_LISTEN, DEFAULT_TLS_LISTEN
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles


def _wait(pred, timeout_s=10.0):
    ev = threading.Event()
    for _ in range(int(timeout_s / 0.02)):
        if pred():
            return True
        ev.wait(0.02)
    return bool(pred())


def _fleet(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli", *args]


def test_defaults_reach_for_the_local_router():
    z = ZenohSettings()
    assert (z.mode, z.connect, z.multicast_scouting) == ("client", ("tcp/127.0.0.1:7447",), False)
    assert router_settings().listen == (DEFAULT_LISTEN,)
    assert DEFAULT_LISTEN == "tcp/0.0.0.0:7447"
    tls = TlsFiles(ca="/c", cert="/r.crt", key="/r.key")
    assert router_settings(tls=tls).listen == (DEFAULT_TLS_LISTEN,)
    with pytest.raises(BusError, match="TLS only"):
        router_settings(("tcp/127.0.0.1:1",), tls)


@pytest.mark.slow
def test_fleet_router_routes_between_clients(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    with log.open("wb") as out:
        router = subprocess.Popen(
            _fleet("router", "--listen", endpoint), stdout=out, stderr=subprocess.STDOUT
        )
    try:
        assert _wait(lambda: "listening on" in log.read_text(), 20.0), log.read_text()
        assert f"listening on {endpoint} (plain TCP" in log.read_text()
        got = []
        settings = ZenohSettings(connect=(endpoint,))
        with open_session(settings, retry=False) as a, open_session(settings, retry=False) as b:
            assert connected(a)
            sub = a.declare_subscriber("t/x", lambda s: got.append(s.payload.to_bytes()))
            pub = b.declare_publisher("t/x")
            assert _wait(lambda: pub.matching_status.matching, 5.0)
            pub.put(b"hello")
            assert _wait(lambda: got == [b"hello"], 5.0)
            sub.undeclare()
            pub.undeclare()
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 0
    finally:
        if router.poll() is None:
            router.kill()
            router.wait(timeout=10)


@pytest.mark.slow
def test_tools_without_a_router_exit_nonzero_and_say_start_fleet_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = ("--zenoh-connect", endpoint)
    tools = {
        "status": _fleet("status", *base),
        "echo": _fleet("echo", "--count", "1", *base),
        "drive": _fleet("drive", "--robot", "1", "--v-m-s", "0.1", "--duration-s", "1", *base),
        "estop": _fleet("estop", *base),
    }
    procs = {
        n: subprocess.Popen(a, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for n, a in tools.items()
    }
    try:
        for name, proc in procs.items():
            _out, err = proc.communicate(timeout=30)
            assert proc.returncode != 0, name
            assert endpoint in err, (name, err)
            assert "start `fleet router`" in err, (name, err)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


def test_long_running_client_says_so_then_connects(caplog):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result: dict[str, object] = {}

    def opener() -> None:
        try:
            result["session"] = open_session(ZenohSettings(connect=(endpoint,)), wait_s=0.5)
        except BusError as exc:  # pragma: no cover - reported below
            result["error"] = exc

    caplog.set_level(logging.ERROR, logger="fleet.bus.session")
    thread = threading.Thread(target=opener, daemon=True)
    thread.start()
    try:
        assert _wait(lambda: "start `fleet router`" in caplog.text, 10.0)
        assert endpoint in caplog.text
        assert thread.is_alive()  # still trying
        with open_router(router_settings((endpoint,))):
            thread.join(timeout=15.0)
            assert "session" in result, result
            assert connected(result["session"])
    finally:
        session = result.get("session")
        if session is not None:
            session.close()


def test_peer_with_nobody_to_reach_is_refused_for_tools():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    with pytest.raises(BusError, match="start `fleet router`"):
        open_session(ZenohSettings(mode="peer", connect=(endpoint,)), wait_s=0.5, retry=False)
    assert time.monotonic() - t0 < 5.0
