"""Observability: MCAP recording, a live Foxglove view and replay of the fleet's Zenoh traffic.

- ``fleet record`` (:mod:`fleet.observe.record`): every message of ``fleet/<fleet>/**`` and every
  liveliness change into an MCAP file, JSON with a JSON Schema per channel from the pydantic
  models, plus ``foxglove.SceneUpdate`` scene messages (:mod:`fleet.observe.scene`).
- ``fleet view`` (:mod:`fleet.observe.view`): the same channels, live, on a Foxglove WebSocket
  server.
- ``fleet replay`` (:mod:`fleet.observe.replay`): a recording's pose, sonar and status back on
  Zenoh at the recorded pace (or K x), or ``--check``: every recorded command recomputed by an
  in-process controller, or ``--render``: the recorded scene drawn top-down into a PNG
  (:mod:`fleet.observe.render`, matplotlib, headless).

Topics are the Zenoh keys without their ``fleet/<fleet>`` prefix (:mod:`fleet.observe.tap`). Times
are integer ns: log time = receive time (Unix epoch), publish time = the message's ``stamp_ns``.
"""

from fleet.observe.errors import ObserveError

__all__ = ["ObserveError"]
