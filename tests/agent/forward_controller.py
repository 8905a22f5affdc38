"""A LocalController for tests: drive forward until 0.3 m from the first pose, then stop."""

from __future__ import annotations

from fleet.agent.local import ControllerContext, ControllerReport
from fleet.schemas.messages import Pose, RobotPhase, SonarScan

DISTANCE_M = 0.3


class ForwardController:
    """Forward at 0.3 m/s for DISTANCE_M, then (0, 0) and phase REACHED."""

    def __init__(self, ctx: ControllerContext) -> None:
        self.ctx = ctx
        self.start_x: float | None = None
        self.phase = RobotPhase.DRIVING
        self.closed = False
        self.after_calls = 0

    def on_sample(self, pose: Pose, sonar: SonarScan) -> tuple[float, float] | None:
        if self.start_x is None:
            self.start_x = pose.x_m
        if pose.x_m - self.start_x >= DISTANCE_M:
            self.phase = RobotPhase.REACHED
            return 0.0, 0.0
        return 0.3, 0.0

    def after_sample(self) -> None:
        self.after_calls += 1

    def report(self) -> ControllerReport:
        return ControllerReport(
            phase=self.phase,
            neighbour_age_ms=1.5,
            waiting_for=(2,),
            note=f"robot {self.ctx.robot_id} of {self.ctx.fleet}, after_sample {self.after_calls}",
        )

    def close(self) -> None:
        self.closed = True


class PlainForwardController:
    """The same without ``after_sample``: a plugin written before that hook existed."""

    def __init__(self, ctx: ControllerContext) -> None:
        self._inner = ForwardController(ctx)

    def on_sample(self, pose: Pose, sonar: SonarScan) -> tuple[float, float] | None:
        return self._inner.on_sample(pose, sonar)

    def report(self) -> ControllerReport:
        return self._inner.report()

    def close(self) -> None:
        self._inner.close()


def make(ctx: ControllerContext) -> ForwardController:
    return ForwardController(ctx)


def make_plain(ctx: ControllerContext) -> PlainForwardController:
    return PlainForwardController(ctx)
