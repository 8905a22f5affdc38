"""Mutual TLS and access control for the fleet's Zenoh traffic.

- :mod:`fleet.security.authority`: the fleet CA, one certificate per process and the CRL
  (``fleet keys init DIR``, ``fleet keys issue DIR ROLE NAME``, ``fleet keys revoke DIR NAME``),
  made with ``cryptography``;
- :mod:`fleet.security.gateway`: the TLS gateway of ``fleet router`` with ``[security]``, which
  enforces the CRL and the roles in front of the Zenoh router;
- :mod:`fleet.security.acl`: the router's ``access_control`` section, generated from the fleet
  config (``fleet acl --config FLEET.toml``);
- :mod:`fleet.security.cli`: those commands and ``fleet router``.

The TLS settings themselves travel in :class:`~fleet.schemas.config.ZenohSettings` (``tls``,
filled from ``[security]`` by :meth:`~fleet.schemas.config.FleetConfig.zenoh_for`), so every
process that opens a session from its settings (:func:`fleet.bus.open_session`) speaks TLS.

Layering: this package may import ``schemas``, ``control`` (the graph) and ``bus``; none of those
imports it.
"""

from fleet.security.acl import access_control, acl_json5, robot_cn
from fleet.security.authority import (
    ROLES,
    common_name_of,
    init_ca,
    issue,
    issue_fleet,
    verify_issued,
)
from fleet.security.errors import SecurityError

__all__ = [
    "ROLES",
    "SecurityError",
    "access_control",
    "acl_json5",
    "common_name_of",
    "init_ca",
    "issue",
    "issue_fleet",
    "robot_cn",
    "verify_issued",
]
