"""Tests for fleet.agent.transport: link specs (the transports are exercised in test_link.py)."""

from __future__ import annotations

import pytest

from fleet.agent.errors import AgentError
from fleet.agent.transport import LinkSpec, parse_link


def test_parse_link() -> None:
    assert parse_link("tcp:127.0.0.1:8101") == LinkSpec("tcp", "127.0.0.1", 8101)
    assert parse_link("tcp:localhost:8102").name == "localhost:8102"
    assert parse_link("tcp:[::1]:8101") == LinkSpec("tcp", "::1", 8101)
    assert parse_link("serial:/dev/ttyUSB0") == LinkSpec("serial", "/dev/ttyUSB0", 0, 9600)
    assert parse_link("serial:/dev/ttyUSB0@38400") == LinkSpec("serial", "/dev/ttyUSB0", 0, 38400)
    assert parse_link("serial:COM3").name == "COM3"
    assert str(parse_link("serial:/dev/ttyS0@19200")) == "serial:/dev/ttyS0@19200"
    for bad in ("tcp:host", "tcp:host:0", "tcp:host:70000", "udp:x:1", "serial:", "", "tcp::80"):
        with pytest.raises(AgentError, match="bad link"):
            parse_link(bad)
