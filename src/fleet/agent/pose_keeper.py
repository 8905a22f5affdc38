"""The robot's world pose as one agent keeps it: :class:`PoseKeeper`.

It holds the pose anchor (:mod:`fleet.agent.pose_anchor`: where the robot is at each connection,
and whether the agent may drive on it), the belief (:mod:`fleet.agent.odometry`: the link's
odometry mapped into the world frame, calibrated, fused with external fixes) and the pose file
(:class:`~fleet.agent.statefile.PoseWriter`), and keeps the safety gate's "pose verified" with
the anchor's. Operators' commands (Zenoh threads), connections and re-anchoring (the link
thread) change the anchor and the gate together, under one lock. No clock reads and no I/O
but the pose file: times are given; the agent talks to the robot and logs.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from fleet.agent.odometry import PoseBelief, WorldFrame, pose_belief
from fleet.agent.options import AgentOptions
from fleet.agent.pose_anchor import Anchor, PoseAnchor
from fleet.agent.statefile import PoseWriter, load_pose, state_path
from fleet.control.models import RobotModel
from fleet.schemas.geometry import Pose2D
from fleet.schemas.messages import PoseCommand

__all__ = ["PoseKeeper", "keep_pose"]


class PoseKeeper:
    """The anchor, the belief and the pose file of one robot (module docstring).

    Args:
        anchor: decides where the robot is at each connection.
        belief: maps the link's odometry into the world frame.
        writer: the pose file's writer, None without a pose file.
        set_verified: tells the safety gate whether the robot may drive on its pose; until the
            first connection anchors it, it may not.
    """

    def __init__(
        self,
        anchor: PoseAnchor,
        belief: PoseBelief,
        writer: PoseWriter | None,
        set_verified: Callable[[bool], None],
    ) -> None:
        self.anchor = anchor
        self.belief = belief
        self._writer = writer
        self._set_verified = set_verified
        self._lock = threading.Lock()
        self._last_command: tuple[str, int, str] | None = None
        set_verified(False)

    @property
    def writes_file(self) -> bool:
        """The pose file is read and written."""
        return self._writer is not None

    def unanchor(self) -> None:
        """A new connection: nothing drives the robot before it is anchored."""
        with self._lock:
            self._set_verified(False)

    def anchor_connection(
        self, sim_pose: Pose2D | None, now_ns: int, wall_ns: int, model: RobotModel
    ) -> Anchor:
        """Anchor the connection's odometry (0 at every connection) as the anchor decides;
        ``sim_pose``: the simulator's answer, None without one; ``model``: the robot's."""
        with self._lock:
            anchor = self.anchor.on_connect(sim_pose, now_ns, wall_ns, model)
            self.belief.new_connection(anchor.pose)
            self._set_verified(self.anchor.verified)
        return anchor

    def apply_operator_set(self, odom: Pose2D) -> bool:
        """Re-anchor at the pose an operator set (``fleet pose set``), if one is due, with the
        sample's odometry ``odom``. True when one was applied."""
        with self._lock:
            target = self.anchor.take_reanchor()
            if target is None:
                return False
            self.belief.reanchor(target, odom)
            self._set_verified(self.anchor.verified)
        return True

    def compare_sim(self, truth: Pose2D | None, odom: Pose2D, *, comparable: bool) -> bool:
        """Compare a simulator's true pose with the belief when the two are ``comparable``
        (the robot stands still, no burst), and re-anchor there on a jump: the robot was
        moved. True when it was."""
        belief = self.belief.last_world
        known = comparable and self.belief.frame.origin is not None
        if (
            not known
            or truth is None
            or belief is None
            or self.anchor.on_sim_pose(truth, belief) is None
        ):
            return False
        with self._lock:
            self.belief.reanchor(truth, odom)
            self._set_verified(self.anchor.verified)
        return True

    def operator_command(self, cmd: PoseCommand) -> bool:
        """An operator's word on the pose: confirm keeps the belief, set re-anchors at the
        next sample (:meth:`apply_operator_set`); either lets the robot drive. ``fleet pose``
        repeats one command until the status shows it: it is applied once, or a late copy
        would pull a robot that drives since then back to where it was set. True when
        applied now."""
        once = (cmd.sender, cmd.stamp_ns, cmd.action)
        with self._lock:
            if once == self._last_command:
                return False
            self._last_command = once
            if cmd.action == "confirm":
                self.anchor.confirm(cmd.sender)
                self._set_verified(self.anchor.verified)
            else:
                self.anchor.request_set((cmd.x_m, cmd.y_m, cmd.theta_rad))
        return True

    def save(
        self,
        twist: tuple[float, float],
        seq: int,
        now_ns: int,
        wall_ns: int,
        *,
        force: bool,
        clean_exit: bool = False,
        timed_only: bool = False,
        last: bool = False,
    ) -> None:
        """Write the pose file (:meth:`PoseWriter.save`), only while the pose is verified: an
        unverified pose written with a fresh stamp would pass for a crash restart's.
        ``twist``: the robot's last measured (v m/s, omega rad/s). ``last``: the final write;
        the file is closed even when this one is not made (an unverified pose)."""
        pose = self.belief.last_world
        if self._writer is None:
            return
        if pose is None or not self.anchor.verified:
            if last:
                self._writer.close()
            return
        self._writer.save(
            pose,
            twist,
            seq,
            now_ns,
            wall_ns,
            force=force,
            clean_exit=clean_exit,
            timed_only=timed_only,
            last=last,
        )

    def flush(self, now_ns: int) -> None:
        """Make the pose file's writes durable when they are due (:meth:`PoseWriter.flush`)."""
        if self._writer is not None:
            self._writer.flush(now_ns)


def keep_pose(o: AgentOptions, set_verified: Callable[[bool], None]) -> PoseKeeper:
    """The agent's pose keeper: the belief from its start pose, calibration and fusion; the pose
    file in its state directory unless it is off; the anchor that decides at each connection
    between the simulator, the pose file and the configured start.

    Raises:
        AgentError: the calibration file is invalid.
    """
    # Calibrated odometry, fused with external localization when [localization] applies.
    belief = pose_belief(
        WorldFrame(o.initial_pose), o.robot_id, o.fleet, o.state_dir, o.config.localization
    )
    record, note = None, ""
    writer: PoseWriter | None = None
    if o.state_dir is not None and o.pose_file:
        path = state_path(o.state_dir, o.fleet, o.robot_id)
        writer = PoseWriter(path, o.fleet, o.robot_id, o.state_write_s)
        record, note = load_pose(path, o.fleet, o.robot_id)
    asks_sim = o.pose_from_sim and o.link.startswith("tcp:")  # serial: a real robot
    anchor = PoseAnchor(
        o.config.pose,
        start=o.initial_pose,
        start_source=o.pose_source,
        record=record,
        file_note=note,
        asks_sim=asks_sim,
        assume_start=o.assume_start,
    )
    return PoseKeeper(anchor, belief, writer, set_verified)
