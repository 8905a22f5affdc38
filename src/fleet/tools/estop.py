"""``fleet estop``: the fleet's emergency stop, on the wire before anything it need not load.

An operator who sees a robot heading for a person has no faster software path than this, and
almost all of its time from launch to the robots is start-up. So the stop goes first:

1. the flags (the common options);
2. the Zenoh settings: without ``--config`` straight from the flags (:func:`plain_settings`, the
   same settings as :func:`fleet.bus.options.resolve_zenoh` gives, a test checks it); with it,
   the fleet config is loaded as for every tool (pydantic: a secured fleet pays for that);
3. the session (a client of its router, 3 s), a status subscriber (raw samples, so that no
   agent's confirmation is missed), and the put: an ``EStop`` built here in msgpack
   (:func:`estop_payload`, byte for byte what ``encode(EStop(...))`` gives, a test checks it);
4. only then the message models, the live robots, two more puts 50 ms apart, each live robot's
   status showing the change (1 s), two last puts for agents still joining, and the printing.

This module imports the standard library, zenoh, msgpack and the light parts of ``fleet.bus``
and ``fleet.tools``; nothing here may import pydantic or numpy at module level.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import zenoh

from fleet.argtypes import number
from fleet.bus.options import add_common_options, common_setup, configure_logging, fleet_name
from fleet.bus.session import CONNECT_WAIT_S, open_session
from fleet.schemas import keys
from fleet.schemas.constants import DEFAULT_ROUTER_ENDPOINT
from fleet.schemas.wire import pack_map
from fleet.signals import Stopped, stop_on_signals
from fleet.tools.watch import StatusWatch, alive_robots

if TYPE_CHECKING:
    from fleet.schemas.config import ZenohSettings

__all__ = [
    "EstopResult",
    "PlainZenoh",
    "add_parser",
    "estop_confirmed",
    "estop_payload",
    "plain_settings",
    "put_estop",
]

_NS = 1_000_000_000
_CERT_NAME = "operator"
# fleet.schemas.messages.EStop's schema name and version (the test checks them).
_SCHEMA = "fleet.EStop"
_VERSION = 1
# Puts after the first: (how many, period s) while confirming, and after it.
_CONFIRM_REPEATS = (2, 0.05)
_LAST_REPEATS = (2, 0.1)


def estop_payload(engaged: bool, stamp_ns: int, reason: str = "") -> bytes:
    """``encode(EStop(engaged=..., stamp_ns=..., reason=...))`` without pydantic: the same msgpack
    map, keys in the same order (``schema``, ``version``, then the fields).

    Raises:
        ValueError: ``stamp_ns`` outside what EStop allows (0 .. 2**63 - 1).
    """
    if not 0 <= stamp_ns <= 2**63 - 1:
        raise ValueError(f"stamp_ns must be in 0 .. 2**63 - 1, got {stamp_ns}")
    body = {
        "schema": _SCHEMA,
        "version": _VERSION,
        "engaged": bool(engaged),
        "stamp_ns": int(stamp_ns),
        "reason": str(reason),
    }
    return pack_map(body)


def put_estop(session: zenoh.Session, fleet: str, engaged: bool, reason: str = "") -> None:
    """Put one EStop(``engaged``) now: express, real-time priority, never dropped. Stamped with
    this host's wall clock: a release clears the engages stamped before it
    (:mod:`fleet.control.estop_latch`).

    Engage and release have keys of their own (access control lets operators alone release).
    """
    session.put(
        keys.estop(fleet) if engaged else keys.estop_release(fleet),
        estop_payload(engaged, time.time_ns(), reason),
        express=True,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.REAL_TIME,
    )


@dataclass(frozen=True)
class EstopResult:
    """Which live robots confirmed an e-stop change (their status shows it) in time."""

    engaged: bool
    alive: tuple[int, ...]
    confirmed: tuple[int, ...]

    @property
    def missing(self) -> tuple[int, ...]:
        """Live robots that did not confirm."""
        return tuple(r for r in self.alive if r not in self.confirmed)


def estop_confirmed(
    session: zenoh.Session,
    fleet: str,
    engaged: bool,
    *,
    reason: str = "",
    confirm_s: float = 1.0,
    alive_wait_s: float = 1.0,
    stop: threading.Event | None = None,
    put: bool = True,
) -> EstopResult:
    """Engage (or release) the e-stop at once, then collect, within ``confirm_s`` (s) of the
    put, the live robots whose status shows ``estopped == engaged``. ``put=False``: the caller
    has just put it (``fleet ros2`` orders a release behind later engages itself); only the
    confirmation, and an engage's repeats.

    The first put goes out before anything else; statuses are listened to from just before it
    (an agent confirms at once). An engage is put twice more 50 ms apart, and twice 0.1 s apart
    after the confirmation, for agents that were still joining. A release is put once: repeated,
    it could undo an engage another operator made meanwhile, and an agent that missed it stays
    stopped, which is safe (it is reported as not confirmed). ``stop`` (set by a signal) cuts the
    waits short; the puts already made stand.
    """
    stop = stop or threading.Event()
    watch = StatusWatch(session, fleet)
    try:
        sent_ns = time.monotonic_ns()
        if put:
            put_estop(session, fleet, engaged, reason)
        alive = alive_robots(session, fleet, alive_wait_s, stop=stop)
        if engaged:
            _repeat(session, fleet, engaged, reason, _CONFIRM_REPEATS, stop)
        deadline = sent_ns + int(confirm_s * _NS)
        confirmed = {
            rid
            for rid in sorted(alive)
            if not stop.is_set()
            and watch.wait(
                rid,
                sent_ns,
                max(0.0, (deadline - time.monotonic_ns()) / _NS),
                lambda st: st.estopped == engaged,
            )
            is not None
        }
        if engaged:
            _repeat(session, fleet, engaged, reason, _LAST_REPEATS, stop)
    finally:
        watch.close()
    return EstopResult(engaged, tuple(sorted(alive)), tuple(sorted(confirmed)))


def _repeat(
    session: zenoh.Session,
    fleet: str,
    engaged: bool,
    reason: str,
    plan: tuple[int, float],
    stop: threading.Event,
) -> None:
    count, period_s = plan
    for _ in range(count):
        # Repeated even once stopped (Ctrl-C twice in a panic must not cut an engage short).
        stop.wait(period_s)
        put_estop(session, fleet, engaged, reason)


@dataclass(frozen=True)
class PlainZenoh:
    """The Zenoh settings of a process given no ``--config``, as plain data: the fields of
    :class:`fleet.schemas.config.ZenohSettings` that :func:`fleet.bus.session.zenoh_config`
    reads, with no TLS and Zenoh's default lease."""

    mode: str
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    multicast_scouting: bool
    tls: None = None
    lease_ms: None = None


def plain_settings(args: argparse.Namespace) -> PlainZenoh:
    """The settings ``resolve_zenoh(None, ...)`` makes of the common options when no
    ``--config`` is given: a client of ``tcp/127.0.0.1:7447`` by default; given only
    ``--zenoh-listen``, a peer; a mode other than client connects nowhere by default."""
    connect, listen = tuple(args.zenoh_connect), tuple(args.zenoh_listen)
    mode = args.zenoh_mode or ("peer" if listen and not connect else "client")
    if not connect:
        connect = (DEFAULT_ROUTER_ENDPOINT,) if mode == "client" else ()
    multicast = args.multicast == "on" if args.multicast is not None else False
    return PlainZenoh(mode, listen, connect, multicast)


def _target(args: argparse.Namespace) -> tuple[PlainZenoh | ZenohSettings, str]:
    """(Zenoh settings, fleet name): from the flags alone, or with the fleet config."""
    if args.config is None:
        return plain_settings(args), fleet_name(args.fleet, None)
    s = common_setup(args, _CERT_NAME)
    return s.zenoh, s.fleet


def _cmd_estop(args: argparse.Namespace) -> int:
    engaged = not args.release
    with stop_on_signals() as stop:
        configure_logging(args.log_level)
        settings, fleet = _target(args)
        try:
            session = open_session(settings, wait_s=CONNECT_WAIT_S, retry=False, stop=stop)
        except Stopped:
            what = "e-stop" if engaged else "release"
            print(f"fleet estop: interrupted while connecting: NO {what} was sent", file=sys.stderr)
            raise
        with session:
            result = estop_confirmed(
                session, fleet, engaged, reason=args.reason, confirm_s=args.confirm_s, stop=stop
            )
    if not result.confirmed and not stop.is_set():
        # No robot confirmed: say only that, and why (never "released ... []" first).
        print(
            f"fleet estop: {_unconfirmed(settings, result, engaged, fleet, args.confirm_s)}",
            file=sys.stderr,
        )
        return 1
    what = "ENGAGED" if engaged else "released"
    print(
        f"e-stop {what} for fleet {fleet}: confirmed by robots {list(result.confirmed)} "
        f"of live robots {list(result.alive)}"
    )
    if stop.is_set():  # the waits were cut short: the puts made stand, nothing more to say
        return stop.exit_code(0)
    if not result.alive:
        print("fleet estop: no live agent answered", file=sys.stderr)
        return 1
    if result.missing:
        print(
            f"fleet estop: robots {list(result.missing)} did not confirm within "
            f"{args.confirm_s:g} s",
            file=sys.stderr,
        )
        return 1
    return 0


def _unconfirmed(
    settings: PlainZenoh | ZenohSettings,
    result: EstopResult,
    engaged: bool,
    fleet: str,
    confirm_s: float,
) -> str:
    """What a stop or release no live robot confirmed means: a release from a certificate that
    is not an operator's was DENIED (the router drops it); anything else is NOT CONFIRMED, with
    what was seen (the message went out; what it did is unknown)."""
    cert = settings.tls.cert if settings.tls is not None else None
    role = _certificate_role(cert) if cert is not None else None
    if not engaged and role is not None and role != _CERT_NAME:
        return (
            f"release DENIED for fleet {fleet}: {cert} is a {role} certificate, and the router "
            "takes a release from an operator certificate only (--config with the operator's "
            "[security])"
        )
    what = "e-stop" if engaged else "release"
    seen = (
        "no live agent answered"
        if not result.alive
        else f"no live robot of {list(result.alive)} confirmed it within {confirm_s:g} s"
    )
    hint = (
        "robots may still be moving (a clock far behind the last releaser's? try again)"
        if engaged
        else "an engage still arriving, such as a flood, would hold them; try again"
    )
    return f"{what} NOT CONFIRMED for fleet {fleet}: {seen}: {hint}"


def _certificate_role(path: str) -> str | None:
    """The role (OU) a fleet certificate names, or None when it cannot be read (the session
    was opened with it, so that is rare; the message then omits the role)."""
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        with open(path, "rb") as f:
            cert = x509.load_pem_x509_certificate(f.read())
    except (OSError, ValueError):
        return None
    units = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    return str(units[0].value) if units else None


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``estop`` to the CLI's subparsers."""
    p = sub.add_parser("estop", help="engage (or --release) the fleet's emergency stop")
    add_common_options(p)
    p.add_argument("--release", action="store_true", help="release instead of engage")
    p.add_argument("--reason", default="", help="free text carried in the message")
    p.add_argument(
        "--confirm-s",
        type=number(gt=0.0, le=60.0),
        default=1.0,
        metavar="S",
        help="how long every live robot has to confirm (s, default 1; a slow or loaded link "
        "may need more): the stop is sent at once either way",
    )
    p.set_defaults(func=_cmd_estop)
