"""Operator tools on the fleet's Zenoh key space: ``fleet echo``, ``drive``, ``status``, ``estop``.

- :mod:`~fleet.tools.ops`: the tools themselves, each on an open Zenoh session (testable
  in-process);
- :mod:`~fleet.tools.commands`: their command line.

They are no part of a robot's agent: an operator runs them from any machine on the fleet's
Zenoh. Layering: imports ``fleet.schemas`` and ``fleet.bus`` only.
"""

from fleet.tools.errors import ToolError
from fleet.tools.ops import (
    DriveResult,
    EstopResult,
    RobotRow,
    collect_status,
    drive,
    echo,
    echo_line,
    estop_confirmed,
    format_status,
    send_estop,
)

__all__ = [
    "DriveResult",
    "EstopResult",
    "RobotRow",
    "ToolError",
    "collect_status",
    "drive",
    "echo",
    "echo_line",
    "estop_confirmed",
    "format_status",
    "send_estop",
]
