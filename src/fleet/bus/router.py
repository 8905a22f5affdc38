"""``fleet router``: the fleet's Zenoh router, a zenoh-python session in router mode.

Every fleet process is a client of it by default (``tcp/127.0.0.1:7447``, scouting off), so it
is the rendezvous of the fleet: start it first, on the machine whose address the others know
(its default listen endpoint is ``tcp/0.0.0.0:7447``). With mutual TLS (``tls`` in its settings,
from a fleet config's ``[security]``) it listens on TLS only (default ``tls/0.0.0.0:7447``),
requires a certificate signed by the fleet CA from every client, and applies the access-control
section it is given (``fleet.security.acl``, generated from the fleet config). ``fleet run``
opens its router with :func:`open_router` too.

With a ``front`` (:class:`Front`; ``fleet router`` with ``[security]`` passes the TLS gateway
of ``fleet.security.gateway``), the front listens on the router's endpoints and the Zenoh router
itself listens behind it, where the front's :meth:`Front.behind` says.

Routers can form a mesh: a router given ``connect`` endpoints (``fleet router --zenoh-connect``)
connects to those routers and routes between its clients and theirs; it keeps retrying one that
is not up yet, in the background, so start order does not matter.
"""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import threading
from collections.abc import Iterable
from typing import Protocol

import zenoh

from fleet.bus.session import BusError, open_failed, zenoh_config
from fleet.schemas.config import ZenohSettings
from fleet.schemas.security import TlsFiles
from fleet.signals import StopEvent, stop_on_signals

__all__ = [
    "DEFAULT_LISTEN",
    "DEFAULT_TLS_LISTEN",
    "Front",
    "describe_router",
    "open_router",
    "router_settings",
    "run_router",
]

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
DEFAULT_TLS_LISTEN = "tls/0.0.0.0:7447"


class Front(Protocol):
    """Something that listens on the router's endpoints in its stead and passes the clients it
    accepts on to the router (a context manager, entered before the router opens)."""

    def behind(self, settings: ZenohSettings) -> ZenohSettings:
        """The settings of the Zenoh router behind this (entered) front, given the router's."""
        ...

    def __enter__(self) -> object: ...

    def __exit__(self, *exc: object) -> None: ...


# How often the router's main thread wakes to run a signal's handler (s).
_SIGNAL_POLL_S = 0.2


def router_settings(
    listen: Iterable[str] = (),
    tls: TlsFiles | None = None,
    *,
    connect: Iterable[str] = (),
    multicast: bool = False,
) -> ZenohSettings:
    """Router-mode settings.

    Args:
        listen: endpoints to listen on (default :data:`DEFAULT_LISTEN`, or
            :data:`DEFAULT_TLS_LISTEN` with ``tls``).
        tls: mutual TLS with these files; every endpoint must then be ``tls/``.
        connect: other routers to connect to (a mesh); default none.
        multicast: multicast scouting, so that peers and clients on the LAN find this router.

    Raises:
        BusError: ``tls`` is given with a listen or connect endpoint that is not ``tls/``.
    """
    endpoints = tuple(listen) or ((DEFAULT_TLS_LISTEN,) if tls is not None else (DEFAULT_LISTEN,))
    routers = tuple(connect)
    if tls is not None:
        plain = [e for e in (*endpoints, *routers) if not e.startswith("tls/")]
        if plain:
            raise BusError(f"a secured router uses TLS only (tls/HOST:PORT), not {plain}")
    return ZenohSettings(
        mode="router", listen=endpoints, connect=routers, multicast_scouting=multicast, tls=tls
    )


def open_router(
    settings: ZenohSettings,
    access_control: dict | None = None,
    downsampling: list[dict] | None = None,
) -> zenoh.Session:
    """Open the router session (use it in a ``with`` block).

    Args:
        settings: router-mode settings (:func:`router_settings`).
        access_control: the Zenoh ``access_control`` section to apply, or None for none.
        downsampling: the Zenoh ``downsampling`` section (rate limits,
            :mod:`fleet.security.limits`), or None for none.

    Raises:
        BusError: not router mode, Zenoh refused the configuration, or it could not listen.
    """
    if settings.mode != "router":
        raise BusError(f"a router needs mode 'router', not {settings.mode!r}")
    conf = zenoh_config(settings)
    try:
        if access_control is not None:
            conf.insert_json5("access_control", json.dumps(access_control))
        if downsampling is not None:
            conf.insert_json5("downsampling", json.dumps(downsampling))
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        what = f"cannot open the zenoh router on {list(settings.listen)}"
        raise BusError(open_failed(what, exc)) from None


def describe_router(
    settings: ZenohSettings, access_control: dict | None, *, front: Front | None = None
) -> str:
    """One line: where the router listens, whether TLS and access control are on, and (when
    set) the routers it connects to and multicast scouting."""
    tls = "mutual TLS" if settings.tls is not None else "plain TCP, no authentication"
    if front is not None:
        tls += " at its gateway, which checks revocation and roles"
    acl = (
        f"access control: {len(access_control.get('rules', []))} rules, default "
        f"{access_control.get('default_permission', 'allow')}"
        if access_control
        else "no access control"
    )
    extra = f"; routers: {', '.join(settings.connect)}" if settings.connect else ""
    extra += "; multicast scouting on" if settings.multicast_scouting else ""
    return f"fleet router: listening on {', '.join(settings.listen)} ({tls}; {acl}{extra})"


def run_router(
    settings: ZenohSettings,
    access_control: dict | None = None,
    *,
    downsampling: list[dict] | None = None,
    stop: threading.Event | None = None,
    front: Front | None = None,
) -> int:
    """Run the router until SIGINT or SIGTERM (from the main thread) or ``stop``; the exit code:
    130 after SIGINT, 143 after SIGTERM, 0 after ``stop``. With ``front``, the router listens
    behind it (:meth:`Front.behind`) and the front on ``settings.listen``.

    Prints :func:`describe_router`'s line on stdout once it listens.

    Raises:
        BusError: the router could not be opened.
        FleetError: the front could not start (its own error).
    """
    stop = stop or threading.Event()
    signalled: StopEvent | None = None
    with contextlib.ExitStack() as stack:
        # Python lets only the main thread set signal handlers (tests run routers in threads).
        if threading.current_thread() is threading.main_thread():
            signalled = stack.enter_context(stop_on_signals(stop.set))
        inner = settings
        if front is not None:
            # First, so that its exit cleans up whatever fails after.
            stack.enter_context(front)
            inner = front.behind(settings)
        session = stack.enter_context(open_router(inner, access_control, downsampling))
        print(describe_router(settings, access_control, front=front), flush=True)
        log.info("router %s up", session.info.zid())
        # Waits with a timeout: a SIGINT the kernel hands to one of Zenoh's threads runs its
        # Python handler only once the main thread runs bytecode, which a wait without a
        # timeout never lets it do (the router then ignored Ctrl-C).
        while not stop.wait(_SIGNAL_POLL_S):
            pass
    print("fleet router: stopped", file=sys.stderr, flush=True)
    return signalled.exit_code() if signalled is not None else 0
