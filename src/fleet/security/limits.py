"""The router's rate limits, generated from the fleet config: Zenoh 1.x ``downsampling``.

Engaging the e-stop is every fleet certificate's right, so a stolen robot certificate can
flood ``P/estop`` (``P`` = ``fleet/<fleet>``) at whatever rate its host manages (18k/s from one
Python process here). Every agent and the master then decode each message, and the flood
starved their other traffic. The router's *ingress* downsampling passes at most
:data:`ESTOP_ENGAGE_HZ` engages per second from each session (it keeps its state per face:
checked by experiment with zenoh 1.10 and by ``tests/security/test_limits.py``), so one
session's flood neither reaches the fleet at full rate nor delays another session's engage.

Only engages are limited: releases (``P/estop/release``) are the operators' alone by the ACL,
and a release dropped at the router would leave the fleet stopped with no word why.
"""

from __future__ import annotations

from typing import Any

from fleet.schemas import keys
from fleet.schemas.config import FleetConfig

__all__ = ["ESTOP_ENGAGE_HZ", "downsampling"]

# Engages per second a session may put through the router: above `fleet estop`'s repeats,
# 50 ms apart (a repeat is for an agent still joining), and far below a flood.
ESTOP_ENGAGE_HZ = 25.0


def downsampling(config: FleetConfig) -> list[dict[str, Any]]:
    """The ``downsampling`` section (JSON-able) for ``config``'s fleet."""
    return [
        {
            "id": "estop_engage",
            "flows": ["ingress"],
            "messages": ["put"],
            "rules": [{"key_expr": keys.estop(config.fleet), "freq": ESTOP_ENGAGE_HZ}],
        }
    ]
