"""Robot models: speed and acceleration limits, footprints and sonar geometry.

Limits are the paper's (section II-A): P3-DX 1.2 m/s and 300 deg/s, P3-AT 0.7 m/s and 140 deg/s.
Footprints and sonar disc poses are ARIA's params files (docs/arcos.md,
"Sonar geometry"). The P3-AT carries the 8 front discs only, as in the paper;
:data:`P3AT_REAR` is the same robot with the optional rear ring (discs 8-15),
which ``get_model("p3at", rear_ring=True)`` returns. All lengths in m, angles in rad,
robot frame x forward, y left.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from fleet.control.errors import ControlError
from fleet.control.scenario import ModelView
from fleet.schemas import arcos
from fleet.schemas.errors import SchemaError

__all__ = [
    "MODELS",
    "P3AT",
    "P3AT_REAR",
    "P3DX",
    "RobotLimits",
    "RobotModel",
    "arcos_factors",
    "get_model",
    "model_from",
    "with_discs",
]


@dataclass(frozen=True)
class RobotLimits:
    """The speed limits a robot accepts (m/s, rad/s): its model's, or lower ones it reports.

    Every command a controller sends is clamped to these (a non-finite value becomes a stop).
    """

    max_v_m_s: float
    max_omega_rad_s: float

    def clamp(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """``(v, ω)`` within the limits; non-finite values become 0 (stop)."""
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            return 0.0, 0.0
        v = min(max(v_m_s, -self.max_v_m_s), self.max_v_m_s)
        w = min(max(omega_rad_s, -self.max_omega_rad_s), self.max_omega_rad_s)
        return v, w

    def tighter(self, other: RobotLimits) -> RobotLimits:
        """The smaller of both limits, each."""
        return RobotLimits(
            min(self.max_v_m_s, other.max_v_m_s), min(self.max_omega_rad_s, other.max_omega_rad_s)
        )


@dataclass(frozen=True)
class RobotModel:
    """A differential-drive robot's limits, body and sonar ring.

    Attributes:
        name: ARCOS subclass name ("p3dx", "p3at").
        max_v_m_s: top linear speed (m/s).
        max_omega_rad_s: top angular speed (rad/s).
        max_accel_m_s2: linear acceleration limit (m/s^2).
        max_decel_m_s2: linear deceleration limit (m/s^2).
        max_alpha_rad_s2: angular acceleration limit (rad/s^2).
        length_m, width_m: rectangular footprint, centred on the wheel axis centre (m).
        sonar_xy_m: (K, 2) disc positions in the robot frame (m).
        sonar_heading_rad: (K,) disc headings, counter-clockwise from forward (rad).
        sonar_min_m, sonar_max_m: sonar range limits (m).
        sonar_beam_rad: full beam width (rad).
        wheelbase_m: the wheel separation a defined model's odometry assumes (m); None for a
            Pioneer, whose ARIA params file gives it (:func:`arcos_factors`).
        scanner_xy_m, scanner_yaw_rad: where a laser scan's frame sits in the robot frame (m)
            and how it is turned (rad); a built-in model's scanner is at its centre, forward.
    """

    name: str
    max_v_m_s: float
    max_omega_rad_s: float
    max_accel_m_s2: float
    max_decel_m_s2: float
    max_alpha_rad_s2: float
    length_m: float
    width_m: float
    sonar_xy_m: np.ndarray = field(repr=False)
    sonar_heading_rad: np.ndarray = field(repr=False)
    sonar_min_m: float = 0.1
    sonar_max_m: float = 5.0
    sonar_beam_rad: float = math.radians(30.0)
    wheelbase_m: float | None = None
    scanner_xy_m: tuple[float, float] = (0.0, 0.0)
    scanner_yaw_rad: float = 0.0

    @property
    def n_sonars(self) -> int:
        """Number of sonar discs."""
        return int(self.sonar_heading_rad.shape[0])

    @property
    def radius_m(self) -> float:
        """Radius of the circle that encloses the footprint (m)."""
        return 0.5 * math.hypot(self.length_m, self.width_m)

    @property
    def limits(self) -> RobotLimits:
        """The model's speed limits (paper section II-A)."""
        return RobotLimits(self.max_v_m_s, self.max_omega_rad_s)

    def clamp(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """Clamp a command to the model's speed limits; non-finite values become 0 (stop)."""
        return self.limits.clamp(v_m_s, omega_rad_s)


def _ring(rows: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
    table = np.asarray(rows, dtype=float)
    xy = table[:, :2] / 1000.0
    heading = np.radians(table[:, 2])
    xy.setflags(write=False)
    heading.setflags(write=False)
    return xy, heading


# Sonar disc tables (x mm, y mm, heading deg), four discs per row as in ARIA's params files, so
# they can be checked against them line by line: hence the fmt: skip.
_P3DX_SONAR = [
    (69, 136, 90), (114, 119, 50), (148, 78, 30), (166, 27, 10),
    (166, -27, -10), (148, -78, -30), (114, -119, -50), (69, -136, -90),
    (-157, -136, -90), (-203, -119, -130), (-237, -78, -150), (-255, -27, -170),
    (-255, 27, 170), (-237, 78, 150), (-203, 119, 130), (-157, 136, 90),
]  # fmt: skip
_P3AT_SONAR = [
    (147, 136, 90), (193, 119, 50), (227, 79, 30), (245, 27, 10),
    (245, -27, -10), (227, -79, -30), (193, -119, -50), (147, -136, -90),
]  # fmt: skip
# The P3-AT's optional rear ring (ARIA params/p3at.p, discs 8-15).
_P3AT_REAR_SONAR = [
    (-144, -136, -90), (-189, -119, -130), (-223, -79, -150), (-241, -27, -170),
    (-241, 27, 170), (-223, 79, 150), (-189, 119, 130), (-144, 136, 90),
]  # fmt: skip

_dx_xy, _dx_th = _ring(_P3DX_SONAR)
_at_xy, _at_th = _ring(_P3AT_SONAR)
_at16_xy, _at16_th = _ring(_P3AT_SONAR + _P3AT_REAR_SONAR)

P3DX = RobotModel(
    name="p3dx",
    max_v_m_s=1.2,
    max_omega_rad_s=math.radians(300.0),
    max_accel_m_s2=0.5,
    max_decel_m_s2=0.8,
    max_alpha_rad_s2=math.radians(300.0),
    length_m=0.511,
    width_m=0.425,
    sonar_xy_m=_dx_xy,
    sonar_heading_rad=_dx_th,
)

P3AT = RobotModel(
    name="p3at",
    max_v_m_s=0.7,
    max_omega_rad_s=math.radians(140.0),
    max_accel_m_s2=0.5,
    max_decel_m_s2=0.8,
    max_alpha_rad_s2=math.radians(200.0),
    length_m=0.626,
    width_m=0.505,
    sonar_xy_m=_at_xy,
    sonar_heading_rad=_at_th,
)

P3AT_REAR = dataclasses.replace(P3AT, sonar_xy_m=_at16_xy, sonar_heading_rad=_at16_th)
"""A P3-AT with its optional rear sonar ring: 16 discs, 0-7 front and 8-15 rear."""

MODELS: dict[str, RobotModel] = {"p3dx": P3DX, "p3at": P3AT}
_WITH_REAR: dict[str, RobotModel] = {"p3dx": P3DX, "p3at": P3AT_REAR}


def model_from(spec: ModelView) -> RobotModel:
    """The :class:`RobotModel` of a model a scenario defines (``[[models]]``): its limits,
    footprint and range sensors as discs."""
    xy = np.array([[d.x_m, d.y_m] for d in spec.discs], dtype=float)
    heading = np.radians(np.array([d.heading_deg for d in spec.discs], dtype=float))
    xy.setflags(write=False)
    heading.setflags(write=False)
    return RobotModel(
        name=spec.name,
        max_v_m_s=spec.max_v_m_s,
        max_omega_rad_s=spec.max_omega_rad_s,
        max_accel_m_s2=spec.max_accel_m_s2,
        max_decel_m_s2=spec.max_decel_m_s2,
        max_alpha_rad_s2=spec.max_alpha_rad_s2,
        length_m=spec.length_m,
        width_m=spec.width_m,
        sonar_xy_m=xy,
        sonar_heading_rad=heading,
        sonar_min_m=spec.sonar_min_m,
        sonar_max_m=spec.sonar_max_m,
        sonar_beam_rad=math.radians(spec.sonar_beam_deg),
        wheelbase_m=spec.wheelbase_m or spec.width_m,
        scanner_xy_m=(spec.scanner_x_m, spec.scanner_y_m),
        scanner_yaw_rad=math.radians(spec.scanner_yaw_deg),
    )


def arcos_factors(model: RobotModel, subclass: str | None = None) -> arcos.ConversionFactors:
    """The ARCOS conversion factors of ``model``'s robot: ARIA's params for a Pioneer, by its
    ``subclass`` when given (a "-sh" variant has its own distance unit, on the same model),
    else its name; the generic ones (mm, 4096 per turn, its wheelbase) for a model a scenario
    defines.

    Raises:
        ControlError: a Pioneer subclass ARCOS does not know.
    """
    try:
        if model.wheelbase_m is not None:
            return arcos.generic_factors(model.wheelbase_m)
        return arcos.factors_for(subclass or model.name)
    except SchemaError as exc:
        raise ControlError(str(exc)) from None


def get_model(
    name: str, *, rear_ring: bool = False, defined: tuple[ModelView, ...] = ()
) -> RobotModel:
    """The model for an ARCOS subclass name ("-sh" variants share their base model), or for
    one of the models a scenario ``defined`` (``Scenario.models``: robots that are not
    Pioneers).

    Args:
        name: "p3dx", "p3at" (any case, optional "-sh"), or a defined model's name.
        rear_ring: the robot carries the rear sonar ring: the P3-AT then has 16 discs
            (:data:`P3AT_REAR`); the P3-DX always has its 16. A defined model has the
            discs it defines.
        defined: the scenario's own models.

    Raises:
        ControlError: the name is not a known model.
    """
    base = name.lower().removesuffix("-sh")
    builtin = (_WITH_REAR if rear_ring else MODELS).get(base)
    if builtin is not None:
        return builtin
    for spec in defined:
        if spec.name == name.lower():
            return model_from(spec)
    known = [*sorted(MODELS), *(s.name for s in defined)]
    raise ControlError(f"unknown robot model {name!r}; known: {known}")


def with_discs(model: RobotModel, n_discs: int) -> RobotModel | None:
    """``model``'s robot with ``n_discs`` sonar discs, as the robot reports them (its CONFIG,
    its scans): ``model`` itself, or the same robot with its optional rear ring (a P3-AT's 16,
    :data:`P3AT_REAR`); None when neither has that many."""
    base = model.name.lower().removesuffix("-sh")
    for candidate in (model, MODELS.get(base), _WITH_REAR.get(base)):
        if candidate is not None and candidate.n_sonars == n_discs:
            return candidate
    return None
