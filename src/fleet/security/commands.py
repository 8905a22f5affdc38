"""Argument parsing for ``fleet router``, ``fleet keys init|issue`` and ``fleet acl``; the work is
in :mod:`fleet.bus.router`, :mod:`fleet.security.keys` and :mod:`fleet.security.acl`.

``fleet router`` lives here rather than in ``fleet.bus`` because, with a ``[security]`` section,
it needs the access-control list generated from the fleet config, and ``bus`` imports only
``schemas`` and zenoh.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from fleet.bus.router import router_settings, run_router
from fleet.schemas.config import load_fleet_config
from fleet.schemas.security import tls_endpoint
from fleet.security.acl import access_control, acl_json5
from fleet.security.keys import ROLES, init_ca, issue

__all__ = ["add_parsers"]


def _cmd_router(args: argparse.Namespace) -> int:
    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s"
        )
    config = load_fleet_config(args.config) if args.config is not None else None
    listen = tuple(args.listen)
    tls, acl = None, None
    if config is not None and config.security is not None:
        tls = config.security.files("router", Path(config.source_dir))
        listen = tuple(tls_endpoint(e) for e in listen)
        acl = None if args.no_acl else access_control(config)
    return run_router(router_settings(listen, tls), acl)


def _cmd_keys_init(args: argparse.Namespace) -> int:
    path = init_ca(args.dir, fleet=args.fleet)
    print(f"fleet CA written: {path} and {path.with_suffix('.key')} (keep the key private)")
    return 0


def _cmd_keys_issue(args: argparse.Namespace) -> int:
    done = issue(args.dir, args.role, args.name, hosts=tuple(args.host))
    print(f"issued {args.role} certificate CN={done.common_name}: {done.cert}, {done.key}")
    return 0


def _cmd_acl(args: argparse.Namespace) -> int:
    sys.stdout.write(acl_json5(load_fleet_config(args.config)))
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``router``, ``keys`` and ``acl`` to the CLI's subparsers."""
    p = sub.add_parser("router", help="run the fleet's Zenoh router (every process connects to it)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FLEET.toml",
        help="fleet config: with a [security] section the router listens on TLS "
        "only, requires fleet certificates (mTLS) and applies the generated "
        "access control",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; default tcp/0.0.0.0:7447, "
        "tls/0.0.0.0:7447 with [security])",
    )
    p.add_argument(
        "--no-acl",
        action="store_true",
        help="with [security]: TLS and certificates only, no access control",
    )
    p.set_defaults(func=_cmd_router)

    p = sub.add_parser("keys", help="the fleet's certificate authority: init, issue")
    ks = p.add_subparsers(dest="keys_command", required=True)
    q = ks.add_parser("init", help="create the fleet CA (DIR/ca.crt, DIR/ca.key)")
    q.add_argument("dir", type=Path, metavar="DIR")
    q.add_argument("--fleet", default="fleet", help="fleet name put in the CA's name")
    q.set_defaults(func=_cmd_keys_init)
    q = ks.add_parser("issue", help="issue DIR/NAME.crt and DIR/NAME.key, signed by the CA")
    q.add_argument("dir", type=Path, metavar="DIR")
    q.add_argument("role", choices=ROLES, metavar="ROLE", help=f"one of {', '.join(ROLES)}")
    q.add_argument(
        "name",
        metavar="NAME",
        help="the certificate's common name: router, master, robot-<id>, operator, "
        "sim (the names [security] expects by default), or another operator's",
    )
    q.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="HOST",
        help="router: a host name or IP address clients connect to (repeatable; "
        "localhost and 127.0.0.1 are always added)",
    )
    q.set_defaults(func=_cmd_keys_issue)

    p = sub.add_parser("acl", help="print the router's access control (JSON5) for a fleet config")
    p.add_argument("--config", type=Path, required=True, metavar="FLEET.toml")
    p.set_defaults(func=_cmd_acl)
