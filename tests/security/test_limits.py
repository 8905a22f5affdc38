"""The router's generated rate limits (``fleet.security.limits``): e-stop engages are
downsampled per session at the router's ingress, releases and other keys are not (real
router and client sessions on 127.0.0.1)."""

from __future__ import annotations

import collections
import threading
import time
from pathlib import Path

import pytest
from securekit import make_certs, write_config
from zenoh import CongestionControl

from fleet.bus import BusError, free_port, open_router, open_session, router_settings
from fleet.schemas import keys
from fleet.schemas.config import ZenohSettings, load_fleet_config
from fleet.security.limits import ESTOP_ENGAGE_HZ, downsampling
from testkit import wait_for

FLOOD_S = 2.0
N_RELEASES = 2000


def _limits(tmp_path: Path) -> list[dict]:
    (tmp_path / "certs").mkdir()
    path = write_config(tmp_path / "fleet.toml", "lim", "tls/127.0.0.1:7447", 9000, scenario="fig2")
    return downsampling(load_fleet_config(path))


def test_the_section_limits_only_engages_on_the_fleets_estop_key(tmp_path: Path):
    (item,) = _limits(tmp_path)
    assert item["flows"] == ["ingress"]
    assert item["rules"] == [{"key_expr": keys.estop("lim"), "freq": ESTOP_ENGAGE_HZ}]


@pytest.mark.slow
def test_each_session_gets_its_own_engage_rate_at_the_router(tmp_path: Path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    limits = _limits(tmp_path)
    plain = ZenohSettings(mode="client", connect=(endpoint,))
    counts: collections.Counter[tuple[str, bytes]] = collections.Counter()
    lock = threading.Lock()

    def count(sample) -> None:
        with lock:
            counts[(str(sample.key_expr), sample.payload.to_bytes())] += 1

    with (
        open_router(router_settings((endpoint,)), downsampling=limits),
        open_session(plain, retry=False) as observer,
        open_session(plain, retry=False) as one,
        open_session(plain, retry=False) as two,
    ):
        sub = observer.declare_subscriber(f"{keys.fleet_prefix('lim')}/**", count)
        engage, release = keys.estop("lim"), keys.estop_release("lim")
        assert wait_for(lambda: (one.put(release, b"x"), counts[(release, b"x")] > 0)[1], 5.0)

        def flood(session, tag: bytes) -> None:
            pub = session.declare_publisher(engage)
            end_s = time.monotonic() + FLOOD_S
            while time.monotonic() < end_s:
                pub.put(tag)
            pub.undeclare()

        def releases(session) -> None:
            pub = session.declare_publisher(release, congestion_control=CongestionControl.BLOCK)
            for _ in range(N_RELEASES):
                pub.put(b"r")
            pub.put(b"end")  # behind the others on one reliable, blocking publisher
            pub.undeclare()

        floods = [
            threading.Thread(target=flood, args=(one, b"1")),
            threading.Thread(target=flood, args=(two, b"2")),
            threading.Thread(target=releases, args=(two,)),
        ]
        for t in floods:
            t.start()
        for t in floods:
            t.join(FLOOD_S + 10.0)
        assert wait_for(lambda: counts[(release, b"end")] > 0, 10.0)
        sub.undeclare()
    bound = ESTOP_ENGAGE_HZ * FLOOD_S + 5
    assert 1 <= counts[(engage, b"1")] <= bound, counts
    assert 1 <= counts[(engage, b"2")] <= bound, counts
    # Not limited: every release (from a session whose engages were limited) got through.
    assert counts[(release, b"r")] == N_RELEASES, counts


def test_a_bad_section_is_a_bus_error():
    with pytest.raises(BusError, match="cannot open the zenoh router"):
        open_router(router_settings((f"tcp/127.0.0.1:{free_port()}",)), downsampling=[{"x": 1}])


def test_fleet_router_passes_the_limits_with_the_acl(tmp_path: Path, monkeypatch):
    """``fleet router`` with [security] runs with the fleet's downsampling; ``--no-acl`` with
    neither (what it would run is captured, no router is opened)."""
    from fleet.cli import build_parser
    from fleet.security import cli

    make_certs(tmp_path / "certs")
    config = write_config(
        tmp_path / "fleet.toml", "t", "tls/127.0.0.1:7447", 8101, scenario="case1"
    )
    ran: list = []
    monkeypatch.setattr(
        cli,
        "run_router",
        lambda _settings, acl, *, downsampling, **_front: ran.append((acl, downsampling)),
    )
    base = ["router", "--config", str(config), "--zenoh-listen", "tcp/127.0.0.1:7999"]
    for extra in (["--fleet", "other"], ["--no-acl"]):
        args = build_parser("router").parse_args([*base, *extra])
        args.func(args)
    (acl, limits), (no_acl, no_limits) = ran
    assert acl is not None
    assert limits is not None
    assert limits[0]["rules"] == [{"key_expr": keys.estop("other"), "freq": ESTOP_ENGAGE_HZ}]
    assert (no_acl, no_limits) == (None, None)
