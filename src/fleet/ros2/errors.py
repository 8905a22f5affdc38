"""The error classes of the ROS 2 bridge package."""

from fleet.errors import FleetError

__all__ = ["Ros2Error", "Ros2ExtraMissingError"]


class Ros2Error(FleetError):
    """``fleet ros2`` was given a bad option or cannot run; the text says which and why."""


class Ros2ExtraMissingError(Ros2Error):
    """rclpy or a ROS 2 message package is not installed (the ``ros2`` extra)."""

    def __init__(self) -> None:
        super().__init__("needs the ros2 extra (pip install 'fleet[ros2]')")
