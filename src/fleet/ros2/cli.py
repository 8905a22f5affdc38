"""``fleet ros2``: the command line of the ROS 2 bridge (:mod:`fleet.ros2.node`).

The parser loads without rclpy; the node module is imported when the command runs, and a
missing ``ros2`` extra is one line, exit 2 (:class:`~fleet.ros2.errors.Ros2ExtraMissingError`).

The bridge is a fleet client like the operator tools: the common options, and under
``[security]`` the ``operator`` certificate name, since releasing an e-stop from ROS 2 needs the
operator's rights (``FLEET_CERT_NAME=name fleet ros2 ...`` picks another certificate: the
router's access control then decides what it may do). ROS 2 itself is configured by its own
environment: ``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE``,
``FASTRTPS_DEFAULT_PROFILES_FILE``.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from fleet.argtypes import ROBOT_ID, comma_list, number
from fleet.bus.options import add_common_options, common_setup, configure_logging
from fleet.ros2.convert import namespace_for
from fleet.ros2.errors import Ros2Error, Ros2ExtraMissingError
from fleet.signals import stop_on_signals

if TYPE_CHECKING:
    from types import ModuleType

    from fleet.bus.options import CommonSetup

__all__ = ["add_parser"]

_CERT_NAME = "operator"
# The scenarios' default hand length L (m, fleet.schemas.config.Scenario), without a config.
_DEFAULT_HAND_LENGTH_M = 0.1


def _node_module() -> ModuleType:
    """:mod:`fleet.ros2.node`, which imports rclpy and the message packages.

    Raises:
        Ros2ExtraMissingError: one of them is not installed.
    """
    try:
        import fleet.ros2.node as node
    except ImportError as exc:
        raise Ros2ExtraMissingError() from exc
    return node


def _robot_ids(args: argparse.Namespace, s: CommonSetup) -> tuple[int, ...]:
    if args.robots:
        return tuple(dict.fromkeys(args.robots))
    if s.config is None:
        raise Ros2Error("which robots? give --robots 1,2,3 or a --config")
    return tuple(r.id for r in s.config.robots)


def _cmd_ros2(args: argparse.Namespace) -> int:
    with stop_on_signals() as stop:
        configure_logging(args.log_level)
        s = common_setup(args, _CERT_NAME)
        robot_ids = _robot_ids(args, s)
        for rid in robot_ids:
            namespace_for(args.namespace, rid)  # a bad template fails here, before ROS 2 starts
        node = _node_module()  # bad options are said first, with or without the extra
        scenario = s.config.load_scenario() if s.config is not None else None
        options = node.BridgeOptions(
            fleet=s.fleet,
            robot_ids=robot_ids,
            namespace=args.namespace,
            sonar_ranges=args.sonar_ranges,
            hand_length_m=scenario.hand_length_m if scenario else _DEFAULT_HAND_LENGTH_M,
            teleop_valid_s=args.teleop_valid_s,
            models=scenario.models if scenario else (),
        )
        node.serve(s.zenoh, options, stop)
    return stop.exit_code()


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Add ``ros2`` to the CLI's subparsers."""
    p = sub.add_parser(
        "ros2",
        help="bridge to ROS 2: RosAria topics per robot, cmd_vel teleop, /fleet/estop (needs "
        "the ros2 extra)",
    )
    add_common_options(p)
    p.add_argument(
        "--robots",
        type=comma_list(ROBOT_ID),
        default=(),
        metavar="ID,...",
        help="the robots to bridge (default: the config's)",
    )
    p.add_argument(
        "--namespace",
        default="/robot{id}",
        metavar="TEMPLATE",
        help="each robot's ROS 2 namespace, {id} its id (default /robot{id})",
    )
    p.add_argument(
        "--sonar-ranges",
        action="store_true",
        help="also one sensor_msgs/Range per disc, RosAria/sonar/disc<i>",
    )
    p.add_argument(
        "--teleop-valid-s",
        type=number(gt=0.0, le=2.0),
        default=0.5,
        metavar="S",
        help="how long a forwarded cmd_vel stays valid at the agent (s, default 0.5, as fleet "
        "drive's)",
    )
    p.set_defaults(func=_cmd_ros2)
