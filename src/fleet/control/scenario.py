"""What control reads of a scenario, as a typed protocol.

:class:`fleet.schemas.config.Scenario` satisfies :class:`ScenarioView` (and its robots
:class:`RobotView`); control reads scenarios through these protocols only, so that any object
with these fields, read-only, will do (a test's own, a benchmark's layout). Units: m.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

__all__ = ["DiscView", "ModelView", "RobotView", "ScenarioView"]


class RobotView(Protocol):
    """One robot of a scenario: id, model name, rear sonar ring, start and formation offset δ_i."""

    @property
    def id(self) -> int: ...

    @property
    def model(self) -> str: ...

    @property
    def rear_sonar(self) -> bool: ...

    @property
    def start_m(self) -> Sequence[float]: ...

    @property
    def offset_m(self) -> Sequence[float]: ...


class DiscView(Protocol):
    """One range sensor of a model, as a sonar-like disc: place (m) and heading (deg)."""

    @property
    def x_m(self) -> float: ...

    @property
    def y_m(self) -> float: ...

    @property
    def heading_deg(self) -> float: ...


class ModelView(Protocol):
    """A robot model a scenario defines (not a Pioneer): limits, footprint, range discs."""

    @property
    def name(self) -> str: ...

    @property
    def max_v_m_s(self) -> float: ...

    @property
    def max_omega_rad_s(self) -> float: ...

    @property
    def max_accel_m_s2(self) -> float: ...

    @property
    def max_decel_m_s2(self) -> float: ...

    @property
    def max_alpha_rad_s2(self) -> float: ...

    @property
    def length_m(self) -> float: ...

    @property
    def width_m(self) -> float: ...

    @property
    def wheelbase_m(self) -> float | None: ...

    @property
    def scanner_x_m(self) -> float: ...

    @property
    def scanner_y_m(self) -> float: ...

    @property
    def scanner_yaw_deg(self) -> float: ...

    @property
    def discs(self) -> Sequence[DiscView]: ...

    @property
    def sonar_min_m(self) -> float: ...

    @property
    def sonar_max_m(self) -> float: ...

    @property
    def sonar_beam_deg(self) -> float: ...


class ScenarioView(Protocol):
    """A scenario: its robots in order, graph kind (``adjacency`` read with "explicit" only),
    consensus style, hand length L of eq. (3) and goal tolerance (m)."""

    @property
    def robots(self) -> Sequence[RobotView]: ...

    @property
    def graph(self) -> str: ...

    @property
    def adjacency(self) -> Sequence[Sequence[float]] | None: ...

    @property
    def consensus(self) -> str: ...

    @property
    def hand_length_m(self) -> float: ...

    @property
    def goal_tolerance_m(self) -> float: ...

    @property
    def models(self) -> Sequence[ModelView]: ...
