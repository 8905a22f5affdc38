"""``fleet ros2``: the fleet seen from ROS 2, under RosAria's topic names, and driven from it.

- :mod:`~fleet.ros2.convert`: fleet messages -> ROS 2 message fields as plain data (no rclpy,
  no zenoh: unit-tested alone);
- :mod:`~fleet.ros2.node`: the rclpy node that publishes them and forwards ``cmd_vel`` and
  ``/fleet/estop`` to the fleet's Zenoh keys (needs the ``ros2`` extra);
- :mod:`~fleet.ros2.cli`: the command line; it loads without rclpy, and a missing extra is
  one line (:class:`~fleet.ros2.errors.Ros2ExtraMissingError`);
- :mod:`~fleet.ros2.face` and :mod:`~fleet.ros2.link`: the ``ros2:`` robot link, a ROS 2
  robot behind an emulated Pioneer firmware (the face is pure; the link is its rclpy shell).

Layering: on top of ``fleet.schemas``, ``fleet.control`` (models, the hand point), ``fleet.bus``
and ``fleet.tools`` (teleop and e-stop puts, reused); nothing but the CLI imports the bridge,
and nothing but ``fleet.agent.transport`` (lazily, for a ``ros2:`` link) the link.
Nothing is imported here.
"""
