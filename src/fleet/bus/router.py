"""``fleet router``: the fleet's Zenoh router, a zenoh-python session in router mode.

Every fleet process is a client of it by default (``tcp/127.0.0.1:7447``, scouting off), so it
is the rendezvous of the fleet: start it first, on the machine whose address the others know
(its default listen endpoint is ``tcp/0.0.0.0:7447``). With mutual TLS (``tls`` in its settings,
from a fleet config's ``[security]``) it listens on TLS only (default ``tls/0.0.0.0:7447``),
requires a certificate signed by the fleet CA from every client, and applies the access-control
section it is given (``fleet.security.acl``, generated from the fleet config). ``fleet run``
opens its router with :func:`open_router` too.
"""

from __future__ import annotations

import json
import logging
import signal
import sys
import threading
from collections.abc import Iterable

import zenoh

from fleet.bus.session import BusError, zenoh_config
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles

__all__ = [
    "DEFAULT_LISTEN",
    "DEFAULT_TLS_LISTEN",
    "describe_router",
    "open_router",
    "router_settings",
    "run_router",
]

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_TLS_LISTEN = "tls/0.0.0.0:7447"


def router_settings(listen: Iterable[str] = (), tls: TlsFiles | None = None) -> ZenohSettings:
    """Router-mode settings: ``listen`` (default :data:`DEFAULT_LISTEN`, or
    :data:`DEFAULT_TLS_LISTEN` with ``tls``), no connect endpoints, multicast scouting off.

    Raises:
        BusError: ``tls`` is given with a listen endpoint that is not ``tls/``.
    """
    endpoints = tuple(listen) or ((DEFAULT_TLS_LISTEN,) if tls is not None else (DEFAULT_LISTEN,))
    if tls is not None:
        plain = [e for e in endpoints if not e.startswith("tls/")]
        if plain:
            raise BusError(f"a secured router listens on TLS only (tls/HOST:PORT), not {plain}")
    return ZenohSettings(
        mode="router", listen=endpoints, connect=(), multicast_scouting=False, tls=tls
    )


def open_router(settings: ZenohSettings, access_control: dict | None = None) -> zenoh.Session:
    """Open the router session (use it in a ``with`` block).

    Args:
        settings: router-mode settings (:func:`router_settings`).
        access_control: the Zenoh ``access_control`` section to apply, or None for none.

    Raises:
        BusError: not router mode, Zenoh refused the configuration, or it could not listen.
    """
    if settings.mode != "router":
        raise BusError(f"a router needs mode 'router', not {settings.mode!r}")
    conf = zenoh_config(settings)
    try:
        if access_control is not None:
            conf.insert_json5("access_control", json.dumps(access_control))
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise BusError(f"cannot open the zenoh router on {list(settings.listen)}: {exc}") from None


def describe_router(settings: ZenohSettings, access_control: dict | None) -> str:
    """One line: where the router listens, whether TLS and access control are on."""
    tls = "mutual TLS" if settings.tls is not None else "plain TCP, no authentication"
    acl = (
        f"access control: {len(access_control.get('rules', []))} rules, default "
        f"{access_control.get('default_permission', 'allow')}"
        if access_control
        else "no access control"
    )
    return f"fleet router: listening on {', '.join(settings.listen)} ({tls}; {acl})"


def run_router(
    settings: ZenohSettings,
    access_control: dict | None = None,
    *,
    stop: threading.Event | None = None,
) -> int:
    """Run the router until SIGINT or SIGTERM (from the main thread) or ``stop``; exit code 0.

    Prints :func:`describe_router`'s line on stdout once it listens.

    Raises:
        BusError: the router could not be opened.
    """
    stop = stop or threading.Event()
    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:

        def on_signal(_signum: int, _frame: object) -> None:
            stop.set()

        previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with open_router(settings, access_control) as session:
            print(describe_router(settings, access_control), flush=True)
            log.info("router %s up", session.info.zid())
            stop.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    print("fleet router: stopped", file=sys.stderr, flush=True)
    return 0
