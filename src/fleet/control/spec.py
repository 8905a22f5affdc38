"""What every robot's controller knows of its fleet (:class:`FleetSpec`), and the sonar gate.

The master (centralized and sequential), a decentralized agent and the in-process runner all
build one :class:`~fleet.control.driver.RobotDriver` per robot from the same
:class:`FleetSpec`; they differ only in how poses, neighbour states and commands travel.

Consensus styles (docs/design.md, "Consensus styles"):
- ``goal`` (III-B): goals are computed first (closed form or distributed rounds, eq. 2) and set
  on the driver; the navigator drives there with fuzzy avoidance.
- ``online`` (III-C): hand-position consensus in the loop
  (:class:`~fleet.control.online.OnlineTracker`, eq. 2, 3, 5, 6).
Units: m, rad, s.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fleet.control.consensus import closed_form_goals
from fleet.control.errors import ControlError
from fleet.control.graph import adjacency, in_neighbours
from fleet.control.models import RobotModel, get_model
from fleet.control.scenario import ScenarioView

__all__ = [
    "STALE_SONAR_S",
    "FleetSpec",
    "fleet_spec",
    "sonar_fresh",
]


def _xy(v: np.ndarray) -> tuple[float, float]:
    """A 2-vector (m) as a pair of floats."""
    return float(v[0]), float(v[1])


# A disc not read for this long (three 8-disc sweeps) is not trusted: the robot is held still.
STALE_SONAR_S = 1.0


@dataclass(frozen=True)
class FleetSpec:
    """What every controller needs to know of the fleet, from the scenario.

    Attributes:
        ids: robot ids in scenario order (robot number = position + 1).
        models: model of each robot.
        offsets_m: (N, 2) formation offsets δ_i.
        adjacency: (N, N) graph, a_ij > 0 when i listens to j.
        style: "goal" or "online".
        hand_length_m: L of eq. (3).
        tolerance_m: goal tolerance.
        online_gain: k of the online consensus, dξ/dt = -k L ξ (1/s).
    """

    ids: tuple[int, ...]
    models: tuple[RobotModel, ...]
    offsets_m: np.ndarray
    adjacency: np.ndarray
    style: str
    hand_length_m: float
    tolerance_m: float
    online_gain: float = 0.2

    def index(self, robot_id: int) -> int:
        """0-based position of ``robot_id``.

        Raises:
            ControlError: unknown id.
        """
        try:
            return self.ids.index(robot_id)
        except ValueError:
            raise ControlError(f"robot {robot_id} is not in this fleet {list(self.ids)}") from None

    def neighbours(self, robot_id: int) -> dict[int, float]:
        """Robot id -> a_ij of the robots ``robot_id`` listens to."""
        return {
            self.ids[j]: w for j, w in in_neighbours(self.adjacency, self.index(robot_id)).items()
        }

    def goals_from_held(
        self, held_m: Mapping[int, tuple[float, float]], agree_m: float = 0.01
    ) -> tuple[dict[int, tuple[float, float]], int] | None:
        """Every robot's goal from the goals ``held_m`` of some of them (robot id -> goal, m),
        with the number of held goals that agree; None when no strict majority of them agree.

        Goal style, eq. (2): every goal is the common centre plus the robot's offset,
        ``g_i = c + δ_i``, so each held goal gives the centre ``c = g_j - δ_j``. The centre
        that more than half of the held goals give (within ``agree_m``) is the fleet's; each
        of those goals is kept as held, and every other robot (none held, or held one the
        majority outvotes) gets ``c + δ_k``.
        """
        centres = {
            rid: np.asarray(xy, dtype=float) - self.offsets_m[self.index(rid)]
            for rid, xy in held_m.items()
            if rid in self.ids
        }
        best, agreeing = None, ()
        for c in centres.values():
            near = tuple(r for r, other in centres.items() if np.hypot(*(other - c)) <= agree_m)
            if len(near) > len(agreeing):
                best, agreeing = c, near
        if best is None or 2 * len(agreeing) <= len(centres):
            return None
        goals = {
            rid: held_m[rid] if rid in agreeing else _xy(best + self.offsets_m[k])
            for k, rid in enumerate(self.ids)
        }
        return goals, len(agreeing)

    def goals_from(self, positions_m: Sequence[Sequence[float]]) -> np.ndarray:
        """Closed-form goals (N, 2) of eq. (2) from the robots' positions, in scenario order."""
        return closed_form_goals(
            self.adjacency, np.asarray(positions_m, dtype=float), self.offsets_m
        )


def fleet_spec(
    scenario: ScenarioView, style: str | None = None, graph: str | None = None
) -> FleetSpec:
    """The :class:`FleetSpec` of a :class:`~fleet.schemas.config.Scenario`.

    ``style`` and ``graph`` override the scenario's consensus style and graph kind.
    """
    robots = scenario.robots
    kind = graph or scenario.graph
    matrix = scenario.adjacency if kind == "explicit" else None
    return FleetSpec(
        ids=tuple(r.id for r in robots),
        models=tuple(
            get_model(r.model, rear_ring=r.rear_sonar, defined=tuple(scenario.models))
            for r in robots
        ),
        offsets_m=np.array([r.offset_m for r in robots], dtype=float),
        adjacency=adjacency(kind, len(robots), matrix),
        style=style or scenario.consensus,
        hand_length_m=scenario.hand_length_m,
        tolerance_m=scenario.goal_tolerance_m,
    )


def sonar_fresh(ages_s: Sequence[float], n_discs: int, max_age_s: float = STALE_SONAR_S) -> bool:
    """Every one of the ``n_discs`` discs has been read within ``max_age_s`` (s).

    Right after a (re)connect the ring reports discs never read as free at maximum range, and a
    disc that stopped firing keeps its last range: moving on either would be moving blind.
    """
    return len(ages_s) >= n_discs and all(a <= max_age_s for a in ages_s[:n_discs])
