"""Argument parsing for ``fleet router``, ``fleet keys init|issue|revoke`` and ``fleet acl``; the
work is in :mod:`fleet.bus.router`, :mod:`fleet.security.gateway`, :mod:`fleet.security.authority`
and :mod:`fleet.security.acl`.

``fleet router`` lives here rather than in ``fleet.bus`` because, with a ``[security]`` section, it
needs the access-control list generated from the fleet config and runs the TLS gateway that enforces
the CRL and the roles (:class:`fleet.security.gateway.Gateway`, the router's front), and ``bus``
imports only ``schemas`` and zenoh. It takes the common options of every subcommand that touches
Zenoh (:func:`fleet.bus.options.add_common_options`), with a router's meaning: ``--zenoh-listen`` is
where it listens (default ``tcp/0.0.0.0:7447``), ``--zenoh-connect`` the other routers it connects
to (a mesh; the config's ``[zenoh] connect`` is where the fleet's clients find this router, so the
router never connects there), ``--zenoh-mode`` may only say ``router``, and ``--fleet`` names the
fleet whose keys the generated access control covers.

``fleet keys`` and ``fleet acl`` take ``--log-level`` but none of the Zenoh options: they open
no Zenoh session. ``keys`` writes certificate files into a folder, ``acl`` prints the access
control a router would apply; a Zenoh flag there would do nothing, and a flag that is accepted
and ignored misleads. ``acl`` takes ``--config`` (what it prints comes from it) and ``--fleet``
(the generated key prefixes ``fleet/NAME``, as ``fleet router --fleet`` applies them).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from fleet.argtypes import comma_list
from fleet.bus.options import LOG_LEVELS, add_common_options, common_setup, configure_logging
from fleet.bus.router import DEFAULT_LISTEN, DEFAULT_TLS_LISTEN, router_settings, run_router
from fleet.schemas.config import FleetConfig, load_fleet_config
from fleet.schemas.security import tls_endpoint
from fleet.security.acl import access_control, acl_json5
from fleet.security.authority import ROLES, init_ca, issue, revoke
from fleet.security.errors import SecurityError
from fleet.security.gateway import Gateway
from fleet.security.limits import downsampling

__all__ = ["add_parsers"]

# The router's certificate name under [security].
_CERT_NAME = "router"
# What FleetConfig.fleet accepts: --fleet goes into key expressions (fleet/NAME/...) unchecked
# by the config's validation, so it is held to the same rule here.
_FLEET_NAME = re.compile(r"[A-Za-z0-9_\-]+")


def _with_fleet(config: FleetConfig, fleet: str) -> FleetConfig:
    """``config`` with its fleet name replaced by ``fleet`` (``--fleet``).

    Raises:
        SecurityError: ``fleet`` is not a valid fleet name.
    """
    if fleet == config.fleet:
        return config
    if not _FLEET_NAME.fullmatch(fleet):
        raise SecurityError(f"--fleet {fleet!r}: a fleet name is letters, digits, '_' and '-'")
    return config.model_copy(update={"fleet": fleet})


def _cmd_router(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    if args.zenoh_mode not in (None, "router"):
        raise SecurityError(
            f"--zenoh-mode {args.zenoh_mode}: a router runs in Zenoh mode router only "
            "(leave --zenoh-mode out)"
        )
    s = common_setup(args, _CERT_NAME)
    tls = s.zenoh.tls
    # Only the flags: the config's [zenoh] lists say how the fleet's clients reach this router.
    listen, connect = tuple(args.zenoh_listen), tuple(args.zenoh_connect)
    if tls is not None:
        listen = tuple(tls_endpoint(e) for e in listen)
        connect = tuple(tls_endpoint(e) for e in connect)
    acl = limits = None
    if s.config is not None and s.config.security is not None and not args.no_acl:
        if connect:
            # The generated ACL names fleet processes only: another router's traffic (CN
            # "router") would match no subject and be denied, a mesh that silently drops all.
            raise SecurityError(
                "--zenoh-connect with [security] needs --no-acl: the generated access "
                "control grants other routers nothing"
            )
        acl = access_control(_with_fleet(s.config, s.fleet))
        limits = downsampling(_with_fleet(s.config, s.fleet))  # e-stop engages per session
    # s.zenoh.multicast_scouting: --multicast, else the config's ([security] makes it off).
    settings = router_settings(listen, tls, connect=connect, multicast=s.zenoh.multicast_scouting)
    if tls is None or s.config is None or s.config.security is None:
        return run_router(settings, acl, downsampling=limits)
    crl = s.config.security.crl_path(Path(s.config.source_dir))
    return run_router(settings, acl, downsampling=limits, front=Gateway(settings.listen, tls, crl))


def _cmd_keys_init(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    path = init_ca(args.dir, fleet=args.fleet)
    print(
        f"fleet CA written: {path}, {path.with_suffix('.key')} (keep the key private) and an "
        f"empty revocation list {path.with_suffix('.crl')}"
    )
    return 0


def _cmd_keys_issue(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    done = issue(args.dir, args.role, args.name, hosts=tuple(args.hosts))
    print(f"issued {args.role} certificate CN={done.common_name}: {done.cert}, {done.key}")
    return 0


def _cmd_keys_revoke(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    done = revoke(args.dir, args.name)
    moved = ", ".join(p.name for p in done.moved)
    print(
        f"revoked {done.name} (serial {done.serial:x}): {done.crl} (CRL number "
        f"{done.crl_number}) lists {done.listed} revoked; moved aside: {moved}; a running "
        f"router drops its sessions within about a second"
    )
    return 0


def _cmd_acl(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    config = load_fleet_config(args.config)
    if args.fleet:
        config = _with_fleet(config, args.fleet)
    sys.stdout.write(acl_json5(config))
    return 0


def _add_log_level(p: argparse.ArgumentParser) -> None:
    """``--log-level`` alone, as :func:`add_common_options` defines it, for the commands that
    open no Zenoh session."""
    p.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        default="info",
        help="the lowest level of log line written to stderr (default info)",
    )


_ROUTER_HELP = {
    "--config": "fleet config: the fleet name and, with a [security] section, TLS only, fleet "
    "certificates (mTLS), the generated access control and a gateway enforcing the CRL "
    "([security] crl) and roles; its [zenoh] connect and listen lists are for the fleet's "
    "clients and not used here",
    "--fleet": "fleet name, whose keys fleet/NAME/... the generated access control covers "
    "(default: the config's)",
    "--zenoh-mode": "a router runs in mode router only: any other value is refused",
    "--zenoh-connect": "other routers to connect to, forming a mesh, e.g. tcp/10.0.0.2:7447 "
    "(default none; retried until they are up; with [security] only with --no-acl)",
    "--zenoh-listen": f"endpoints to listen on (default {DEFAULT_LISTEN}, {DEFAULT_TLS_LISTEN} "
    "with [security], where tcp/ ones are used as tls/)",
    "--multicast": "multicast scouting, so that peers and clients on the LAN find this router "
    "(default: the config's, else off; with [security] off unless on is given)",
}


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``router``, ``keys`` and ``acl`` to the CLI's subparsers."""
    p = sub.add_parser("router", help="run the fleet's Zenoh router (every process connects to it)")
    add_common_options(p, help_for=_ROUTER_HELP)
    p.add_argument(
        "--no-acl",
        action="store_true",
        help="with [security]: TLS and certificates only, no access control",
    )
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("keys", help="the fleet's certificate authority: init, issue, revoke")
    ks = p.add_subparsers(dest="keys_command", required=True)
    # Nested parsers are the CLI's subcommand class, with no abbreviations: the old --host
    # must not pass as an abbreviation of --hosts.
    q = ks.add_parser("init", help="create the fleet CA (DIR/ca.crt, DIR/ca.key, DIR/ca.crl)")
    q.add_argument("dir", type=Path, metavar="DIR", help="folder for the CA (made if missing)")
    q.add_argument(
        "--fleet", default="fleet", metavar="NAME", help="fleet name put in the CA's name"
    )
    _add_log_level(q)
    q.set_defaults(func=_cmd_keys_init)
    q = ks.add_parser("issue", help="issue DIR/NAME.crt and DIR/NAME.key, signed by the CA")
    q.add_argument("dir", type=Path, metavar="DIR", help="the CA's folder (fleet keys init)")
    q.add_argument("role", choices=ROLES, metavar="ROLE", help=f"one of {', '.join(ROLES)}")
    q.add_argument(
        "name",
        metavar="NAME",
        help="the certificate's common name, which must fit the role: robot-<id> for a "
        "robot; master, router, sim or NAME-<suffix> for those; an operator's any other name",
    )
    q.add_argument(
        "--hosts",
        type=comma_list(),
        default=(),
        metavar="HOST,...",
        help="router only: host names or IP addresses clients connect to, put in its "
        "certificate (e.g. 10.0.0.5,robot1.lab; localhost and 127.0.0.1 are always added)",
    )
    _add_log_level(q)
    q.set_defaults(func=_cmd_keys_issue)
    q = ks.add_parser(
        "revoke",
        help="revoke DIR/NAME.crt: its serial goes into DIR/ca.crl, which the router enforces; "
        "the files are moved aside so NAME can be issued again",
    )
    q.add_argument("dir", type=Path, metavar="DIR", help="the CA's folder (fleet keys init)")
    q.add_argument("name", metavar="NAME", help="the certificate's common name, e.g. robot-2")
    _add_log_level(q)
    q.set_defaults(func=_cmd_keys_revoke)

    p = sub.add_parser("acl", help="print the router's access control (JSON5) for a fleet config")
    p.add_argument(
        "--config",
        type=Path,
        required=True,
        metavar="FLEET.toml",
        help="fleet config with a [security] section",
    )
    p.add_argument(
        "--fleet",
        default=None,
        metavar="NAME",
        help="fleet name for the key prefixes fleet/NAME/... (default: the config's)",
    )
    _add_log_level(p)
    p.set_defaults(func=_cmd_acl)
