"""``fleet router`` and reachability (issue 11): a router routes between clients; a tool that
reaches no router exits non-zero naming the endpoint and "start `fleet router`"; a long-running
process says so loudly and connects once the router is up. ``fleet router`` takes the common
options: ``--zenoh-listen``, ``--zenoh-connect`` (a mesh of routers), ``--multicast``,
``--log-level``."""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import threading
import time

import pytest

from fleet.bus import BusError, connected, free_port, open_router, open_session, router_settings
from fleet.bus.router import DEFAULT_LISTEN, DEFAULT_TLS_LISTEN, describe_router
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles
from testkit import fleet_argv, wait_for


def test_defaults_reach_for_the_local_router():
    z = ZenohSettings()
    assert (z.mode, z.connect, z.multicast_scouting) == ("client", ("tcp/127.0.0.1:7447",), False)
    assert router_settings().listen == (DEFAULT_LISTEN,)
    assert DEFAULT_LISTEN == "tcp/0.0.0.0:7447"
    tls = TlsFiles(ca="/c", cert="/r.crt", key="/r.key")
    assert router_settings(tls=tls).listen == (DEFAULT_TLS_LISTEN,)
    with pytest.raises(BusError, match="TLS only"):
        router_settings(("tcp/127.0.0.1:1",), tls)
    with pytest.raises(BusError, match="TLS only"):
        router_settings(tls=tls, connect=("tcp/10.0.0.2:7447",))
    mesh = router_settings(("tcp/0.0.0.0:7448",), connect=("tcp/10.0.0.2:7447",), multicast=True)
    assert (mesh.mode, mesh.connect, mesh.multicast_scouting) == (
        "router",
        ("tcp/10.0.0.2:7447",),
        True,
    )
    assert "routers: tcp/10.0.0.2:7447; multicast scouting on)" in describe_router(mesh, None)


def _start_router(log, *args: str) -> subprocess.Popen:
    """A real ``fleet router ARGS`` process, stdout and stderr into ``log``."""
    with log.open("wb") as out:
        return subprocess.Popen(fleet_argv("router", *args), stdout=out, stderr=subprocess.STDOUT)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


def test_fleet_router_on_a_port_in_use_says_so_in_one_line():
    """The port is taken: one line naming the endpoint, no Rust source paths, exit 2."""
    port = free_port()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen()
        endpoint = f"tcp/127.0.0.1:{port}"
        with pytest.raises(BusError) as info:
            open_router(router_settings((endpoint,)))
        assert str(info.value) == f"cannot listen on {endpoint}: address in use"
        out = subprocess.run(
            fleet_argv("router", "--zenoh-listen", endpoint),
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"fleet router: cannot listen on {endpoint}: address in use"
    ], out.stderr


@pytest.mark.slow
def test_fleet_router_routes_between_clients(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router.log"
    router = _start_router(
        log, "--zenoh-listen", endpoint, "--multicast", "off", "--log-level", "warning"
    )
    try:
        assert wait_for(lambda: "listening on" in log.read_text(), 20.0), log.read_text()
        assert f"listening on {endpoint} (plain TCP" in log.read_text()
        assert "multicast" not in log.read_text()
        got = []
        settings = ZenohSettings(connect=(endpoint,))
        with open_session(settings, retry=False) as a, open_session(settings, retry=False) as b:
            assert connected(a)
            sub = a.declare_subscriber("t/x", lambda s: got.append(s.payload.to_bytes()))
            pub = b.declare_publisher("t/x")
            assert wait_for(lambda: pub.matching_status.matching, 5.0)
            pub.put(b"hello")
            assert wait_for(lambda: got == [b"hello"], 5.0)
            sub.undeclare()
            pub.undeclare()
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 128 + signal.SIGTERM
        # --log-level warning: the router's INFO line ("router <zid> up") was not written.
        assert " INFO " not in log.read_text(), log.read_text()
    finally:
        _stop(router)


@pytest.mark.slow
def test_routers_form_a_mesh_with_zenoh_connect(tmp_path):
    """A client of router A hears a client of router B: B (a real ``fleet router``) connects to
    A, which is not up yet when B starts (B keeps retrying)."""
    ep_a, ep_b = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    log = tmp_path / "router-b.log"
    router_b = _start_router(
        log, "--zenoh-listen", ep_b, "--zenoh-connect", ep_a, "--log-level", "debug"
    )
    try:
        assert wait_for(lambda: "listening on" in log.read_text(), 20.0), log.read_text()
        assert (
            f"listening on {ep_b} (plain TCP, no authentication; no access control; "
            f"routers: {ep_a})" in log.read_text()
        )
        # --log-level debug: the INFO line follows the status line (stdout flushed first).
        assert wait_for(lambda: " INFO " in log.read_text(), 5.0), log.read_text()
        got = []
        with (
            open_router(router_settings((ep_a,))),
            open_session(ZenohSettings(connect=(ep_a,)), retry=False) as a,
            open_session(ZenohSettings(connect=(ep_b,)), retry=False) as b,
        ):
            sub = a.declare_subscriber("t/mesh", lambda s: got.append(s.payload.to_bytes()))
            pub = b.declare_publisher("t/mesh")
            assert wait_for(lambda: pub.matching_status.matching, 15.0), log.read_text()
            pub.put(b"across")
            assert wait_for(lambda: got == [b"across"], 5.0)
            sub.undeclare()
            pub.undeclare()
        router_b.send_signal(signal.SIGTERM)
        assert router_b.wait(timeout=10) == 128 + signal.SIGTERM
    finally:
        _stop(router_b)


@pytest.mark.slow
def test_tools_without_a_router_exit_nonzero_and_say_start_fleet_router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = ("--zenoh-connect", endpoint)
    tools = {
        "status": fleet_argv("status", *base),
        "echo": fleet_argv("echo", "--count", "1", *base),
        "drive": fleet_argv("drive", "--robot", "1", "--v-m-s", "0.1", "--duration-s", "1", *base),
        "estop": fleet_argv("estop", *base),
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
        assert wait_for(lambda: "start `fleet router`" in caplog.text, 10.0)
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


def _tgkill(pid: int, tid: int, signum: int) -> None:
    """Send ``signum`` to thread ``tid`` of process ``pid`` (Linux tgkill), as the kernel may
    deliver a process's SIGINT to any thread that does not block it."""
    import ctypes
    import platform

    sys_tgkill = {"x86_64": 234, "aarch64": 131}[platform.machine()]
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(sys_tgkill, pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), f"tgkill({pid}, {tid}, {signum})")


@pytest.mark.slow
def test_fleet_router_stops_on_a_sigint_caught_by_one_of_zenohs_threads(tmp_path):
    """Ctrl-C reaches a process, and the kernel hands it to any of its threads: one of Zenoh's
    ones here. Python runs the handler only once the main thread runs again, so a main thread
    blocked in a wait without timeout would never stop."""
    import os

    log = tmp_path / "router.log"
    router = _start_router(log, "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    try:
        assert wait_for(lambda: "listening on" in log.read_text(), 20.0), log.read_text()
        others = [int(t) for t in os.listdir(f"/proc/{router.pid}/task") if int(t) != router.pid]
        assert others, "the router has no thread but its main one"
        _tgkill(router.pid, others[-1], signal.SIGINT)
        assert router.wait(timeout=10) == 128 + signal.SIGINT, log.read_text()
        assert "fleet router: stopped" in log.read_text()
    finally:
        _stop(router)
