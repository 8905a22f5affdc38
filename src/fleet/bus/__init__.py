"""Zenoh adapter shared by the processes: session config, typed publish and subscribe.

Layering: ``schemas`` <- ``bus`` <- {``sim_robot``, ``agent``, ``master``}. ``control`` never
imports this package. Decoding failures are dropped, counted and logged once per source.
"""

from fleet.bus.session import (
    BusError,
    DelayLine,
    DropCounter,
    TypedPublisher,
    free_port,
    open_session,
    reply_after,
    shared_delay_line,
    subscribe_typed,
    zenoh_config,
)

__all__ = [
    "BusError",
    "DelayLine",
    "DropCounter",
    "TypedPublisher",
    "free_port",
    "open_session",
    "reply_after",
    "shared_delay_line",
    "subscribe_typed",
    "zenoh_config",
]
