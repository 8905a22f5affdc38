"""Zenoh adapter shared by the processes: session config, typed publish and subscribe.

Layering: ``schemas`` <- ``bus`` <- {``sim_robot``, ``agent``, ``master``}. ``control`` never
imports this package. Decoding failures are dropped, counted and logged once per source.
"""

from fleet.bus.router import open_router, router_settings
from fleet.bus.session import (
    CONNECT_WAIT_S,
    BusError,
    DelayLine,
    DropCounter,
    TypedPublisher,
    connected,
    free_port,
    free_port_block,
    open_session,
    query_typed,
    reply_after,
    shared_delay_line,
    subscribe_estop,
    subscribe_typed,
    unreachable_message,
    zenoh_config,
)

__all__ = [
    "CONNECT_WAIT_S",
    "BusError",
    "DelayLine",
    "DropCounter",
    "TypedPublisher",
    "connected",
    "free_port",
    "free_port_block",
    "open_router",
    "open_session",
    "query_typed",
    "reply_after",
    "router_settings",
    "shared_delay_line",
    "subscribe_estop",
    "subscribe_typed",
    "unreachable_message",
    "zenoh_config",
]
