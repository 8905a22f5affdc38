"""Scenario and fleet config files (TOML), validated by pydantic; scenario files written back
from the models (:func:`dump_scenario`, with tomli-w: tomllib only reads).

A bad file raises :class:`SchemaError` whose text names the file, the field and the reason, e.g.
``case9.toml: robots.1.offset_m: offset must have 2 values, got 3``.

Graph connectivity is checked here with a small reachability test so that a file is rejected as a
whole at load time; the Laplacian algebra itself lives in ``fleet.control.graph``.
"""

from __future__ import annotations

import math
import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import tomli_w
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from fleet.schemas.constants import DEFAULT_ROUTER_ENDPOINT
from fleet.schemas.errors import SchemaError
from fleet.schemas.security import SecurityConfig, TlsFiles, tls_endpoint

__all__ = [
    "BUILTIN_SCENARIOS",
    "DEFAULT_ROUTER_ENDPOINT",
    "NOISE_PRESETS",
    "REALISTIC_NOISE",
    "Box",
    "Circle",
    "FailoverConfig",
    "FleetConfig",
    "FleetRobot",
    "LocalizationConfig",
    "NoiseConfig",
    "Obstacles",
    "PoseConfig",
    "RobotSpec",
    "SafetyConfig",
    "Scenario",
    "Wall",
    "ZenohSettings",
    "builtin_scenario_names",
    "dump_fleet_config",
    "dump_scenario",
    "load_fleet_config",
    "load_scenario",
    "noise_preset",
    "parse_scenario",
]

KNOWN_MODELS = ("p3dx", "p3at")
BUILTIN_SCENARIOS = ("fig2", "fig4", "case1", "case2", "case3", "crossing4")


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


def _pair(name: str) -> BeforeValidator:
    """A list of other than 2 values is refused in words that name ``name`` (pydantic's own
    check would say "at most 2 items"); the rest is pydantic's to check."""

    def check(value: object) -> object:
        if isinstance(value, (list, tuple)) and len(value) != 2:
            raise ValueError(f"{name} must have 2 values, got {len(value)}")
        return value

    return BeforeValidator(check)


Vec = tuple[float, float]  # (x, y)


MODEL_NAME = r"^[a-z][a-z0-9_\-]{0,31}$"


class DiscSpec(_Strict):
    """One sonar disc of a robot model: its place in the robot frame (m, x forward, y left) and
    its heading (deg, counter-clockwise from forward)."""

    x_m: float
    y_m: float
    heading_deg: float = Field(ge=-180.0, le=180.0)


class ModelSpec(_Strict):
    """A robot model that is not a Pioneer (``[[models]]`` of a scenario): a differential-drive
    robot's limits, rectangular footprint (centred on the wheel axis) and range sensors, each
    reduced to a sonar-like disc (a Range topic, or a laser scan's beams toward its heading).
    """

    name: str = Field(pattern=MODEL_NAME)
    max_v_m_s: float = Field(gt=0.0, le=5.0)
    max_omega_rad_s: float = Field(gt=0.0, le=20.0)
    max_accel_m_s2: float = Field(gt=0.0, le=10.0)
    max_decel_m_s2: float = Field(gt=0.0, le=10.0)
    max_alpha_rad_s2: float = Field(gt=0.0, le=50.0)
    length_m: float = Field(gt=0.0, le=5.0)
    width_m: float = Field(gt=0.0, le=5.0)
    # The wheel separation (m) its odometry assumes; unset: the footprint's width.
    wheelbase_m: float | None = Field(default=None, gt=0.0, le=5.0)
    # Where a laser scan's frame sits in the robot frame (m, deg): the ros2: link reads a
    # sensor_msgs/LaserScan's beams from there.
    scanner_x_m: float = Field(default=0.0, ge=-5.0, le=5.0)
    scanner_y_m: float = Field(default=0.0, ge=-5.0, le=5.0)
    scanner_yaw_deg: float = Field(default=0.0, ge=-180.0, le=180.0)  # a lidar mounted turned
    discs: tuple[DiscSpec, ...] = Field(min_length=1, max_length=32)
    sonar_min_m: float = Field(default=0.1, ge=0.0)
    sonar_max_m: float = Field(default=5.0, gt=0.0, le=50.0)
    sonar_beam_deg: float = Field(default=30.0, gt=0.0, le=180.0)

    @field_validator("name")
    @classmethod
    def _not_builtin(cls, value: str) -> str:
        if value.removesuffix("-sh") in KNOWN_MODELS:
            raise ValueError(f"{value!r} is a built-in model; name yours otherwise")
        return value

    @model_validator(mode="after")
    def _range_order(self) -> ModelSpec:
        if self.sonar_min_m >= self.sonar_max_m:
            raise _FieldError(
                "sonar_min_m", f"sonar_min_m {self.sonar_min_m} must be below sonar_max_m"
            )
        return self


class RobotSpec(_Strict):
    """One robot: id, model, start pose, formation offset δ_i (eq. 2), rear sonar ring."""

    id: int = Field(ge=1, le=10_000)
    model: str
    start_m: Annotated[Vec, _pair("start_m")]
    heading_deg: float = 0.0
    offset_m: Annotated[Vec, _pair("offset")] = (0.0, 0.0)
    # The robot carries the rear sonar ring (discs 8-15): a P3-DX always has it, a P3-AT may.
    rear_sonar: bool = False

    @field_validator("model")
    @classmethod
    def _model_name(cls, value: str) -> str:
        # Which names exist is the scenario's to say (the built-ins and its [[models]]).
        if not re.match(MODEL_NAME, value.lower()):
            raise ValueError(f"bad model name {value!r}")
        return value.lower()

    @property
    def heading_rad(self) -> float:
        """Start heading (rad)."""
        return math.radians(self.heading_deg)


class Box(_Strict):
    """A rectangular box: centre (m), size (m, full lengths along its own x and y), yaw (deg)."""

    center_m: Annotated[Vec, _pair("center_m")]
    size_m: Annotated[Vec, _pair("size_m")]
    yaw_deg: float = 0.0

    @field_validator("size_m")
    @classmethod
    def _positive(cls, value: Vec) -> Vec:
        if min(value) <= 0.0:
            raise ValueError(f"box size must be positive, got {list(value)}")
        return value


class Circle(_Strict):
    """A round obstacle: centre (m) and radius (m)."""

    center_m: Annotated[Vec, _pair("center_m")]
    radius_m: float = Field(gt=0.0)


class Wall(_Strict):
    """A wall segment from ``start_m`` to ``end_m`` (m), ``thickness_m`` thick."""

    start_m: Annotated[Vec, _pair("start_m")]
    end_m: Annotated[Vec, _pair("end_m")]
    thickness_m: float = Field(default=0.05, gt=0.0)


class Obstacles(_Strict):
    """Every static obstacle in the world."""

    boxes: tuple[Box, ...] = ()
    circles: tuple[Circle, ...] = ()
    walls: tuple[Wall, ...] = ()


class NoiseConfig(_Strict):
    """Sensor and odometry noise of the simulated world (all default to a perfect world).

    ``odom_v_std_frac`` and ``odom_omega_std_frac`` are white, multiplicative noise on each
    step's encoder readings. The ``odom_*_error`` fields are systematic errors (docs/odometry.md),
    drawn once per robot from the world's seed and the robot id and then fixed: each wheel's
    scale error (the encoders report ``1 + e`` times the wheel's true travel), the wheelbase's
    (the true effective wheelbase is ``1 + e`` times the one the odometry assumes), both normal
    with mean 0, and on a skid-steered robot (P3-AT) the rotation slip (the robot turns
    ``1 - s`` times what its encoders say), normal with its mean and std, clipped to [0, 0.5].
    :data:`REALISTIC_NOISE` (``fleet sim --noise realistic``) sets them from published
    characterizations of Pioneer odometry.
    """

    sonar_range_std_m: float = Field(default=0.0, ge=0.0)
    sonar_dropout_prob: float = Field(default=0.0, ge=0.0, le=1.0)
    # Incidence angle (deg, from the surface normal) beyond which a sonar echo is lost.
    specular_max_incidence_deg: float = Field(default=90.0, gt=0.0, le=90.0)
    odom_v_std_frac: float = Field(default=0.0, ge=0.0)
    odom_omega_std_frac: float = Field(default=0.0, ge=0.0)
    odom_wheel_scale_error_std_frac: float = Field(default=0.0, ge=0.0, le=0.1)
    odom_wheelbase_error_std_frac: float = Field(default=0.0, ge=0.0, le=0.1)
    odom_skid_slip_mean_frac: float = Field(default=0.0, ge=0.0, le=0.5)
    odom_skid_slip_std_frac: float = Field(default=0.0, ge=0.0, le=0.2)


# Values and their sources: docs/odometry.md ("The realistic preset").
REALISTIC_NOISE = NoiseConfig(
    sonar_range_std_m=0.02,
    sonar_dropout_prob=0.02,
    odom_v_std_frac=0.01,
    odom_omega_std_frac=0.01,
    odom_wheel_scale_error_std_frac=0.002,
    odom_wheelbase_error_std_frac=0.01,
    odom_skid_slip_mean_frac=0.05,
    odom_skid_slip_std_frac=0.03,
)
NOISE_PRESETS: dict[str, NoiseConfig] = {"none": NoiseConfig(), "realistic": REALISTIC_NOISE}


def noise_preset(name: str) -> NoiseConfig:
    """The named noise preset: "none" (a perfect world) or "realistic" (:data:`REALISTIC_NOISE`).

    Raises:
        SchemaError: no preset has that name.
    """
    try:
        return NOISE_PRESETS[name]
    except KeyError:
        raise SchemaError(
            f"unknown noise preset {name!r}; known: {', '.join(NOISE_PRESETS)}"
        ) from None


GraphKind = Literal["cycle", "complete", "line", "explicit"]


class Scenario(_Strict):
    """A whole experiment: robots, graph, consensus style, obstacles, noise and limits."""

    name: str
    description: str = ""
    robots: tuple[RobotSpec, ...] = Field(min_length=1)
    graph: GraphKind = "cycle"
    adjacency: tuple[tuple[float, ...], ...] | None = None
    consensus: Literal["goal", "online"] = "goal"
    hand_length_m: float = Field(default=0.1, gt=0.0)
    goal_tolerance_m: float = Field(default=0.1, gt=0.0)
    time_limit_s: float = Field(default=120.0, gt=0.0)
    obstacles: Obstacles = Obstacles()
    noise: NoiseConfig = NoiseConfig()
    models: tuple[ModelSpec, ...] = ()

    @model_validator(mode="after")
    def _known_models(self) -> Scenario:
        names = [m.name for m in self.models]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise _FieldError("models", f"models defined twice: {dupes}")
        known = (*KNOWN_MODELS, *names)
        for k, r in enumerate(self.robots):
            if r.model.removesuffix("-sh") not in known:
                raise _FieldError(
                    f"robots.{k}.model",
                    f"unknown model {r.model!r}; known: {', '.join(known)}",
                )
        return self

    @field_validator("robots")
    @classmethod
    def _unique_ids(cls, robots: tuple[RobotSpec, ...]) -> tuple[RobotSpec, ...]:
        ids = [r.id for r in robots]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"duplicate robot ids {dupes}")
        return robots

    @model_validator(mode="after")
    def _check_graph(self) -> Scenario:
        n = len(self.robots)
        if self.graph != "explicit":
            if self.adjacency is not None:
                raise _FieldError(
                    "adjacency",
                    f"adjacency is only read with graph = 'explicit', not {self.graph!r}",
                )
            return self
        if self.adjacency is None:
            raise _FieldError("adjacency", "graph 'explicit' needs an adjacency matrix")
        if len(self.adjacency) != n or any(len(row) != n for row in self.adjacency):
            raise _FieldError("adjacency", f"adjacency must be {n}x{n} for {n} robots")
        if any(a < 0 or not math.isfinite(a) for row in self.adjacency for a in row):
            raise _FieldError("adjacency", "adjacency entries must be finite and >= 0")
        if n > 1 and not _strongly_connected(self.adjacency):
            raise _FieldError(
                "adjacency", "graph is not strongly connected: consensus would not be reached"
            )
        return self

    @property
    def ids(self) -> tuple[int, ...]:
        """Robot ids in file order."""
        return tuple(r.id for r in self.robots)

    def robot(self, robot_id: int) -> RobotSpec:
        """The spec of robot ``robot_id``; KeyError if absent."""
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise KeyError(robot_id)


class _FieldError(ValueError):
    """A whole-model check that belongs to one field: ``_describe`` reports it there."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}|{reason}")


def _strongly_connected(adj: tuple[tuple[float, ...], ...]) -> bool:
    """Every node reaches every other along edges i->j where a_ij > 0 (i listens to j)."""
    n = len(adj)

    def reach(forward: bool) -> set[int]:
        seen, todo = {0}, [0]
        while todo:
            i = todo.pop()
            for j in range(n):
                edge = adj[i][j] if forward else adj[j][i]
                if edge > 0 and j not in seen:
                    seen.add(j)
                    todo.append(j)
        return seen

    return len(reach(True)) == n and len(reach(False)) == n


class ZenohSettings(_Strict):
    """How a process joins Zenoh. Default: a client of the router at ``tcp/127.0.0.1:7447``
    (``fleet router``), multicast scouting off.

    Given no ``mode``, a process that only listens (``listen`` set, no ``connect``) is a peer
    (as in tests that pair two sessions), every other one a client; given no ``connect``, a
    client connects to :data:`DEFAULT_ROUTER_ENDPOINT` and a peer or router to nothing. ``tls``
    (filled from the config's ``[security]`` by :meth:`FleetConfig.zenoh_for`) makes every
    link mutual TLS with these files.
    """

    mode: Literal["peer", "client", "router"] = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = (DEFAULT_ROUTER_ENDPOINT,)
    multicast_scouting: bool = False
    tls: TlsFiles | None = None
    # The lease (ms) this process announces: a peer that hears nothing from it for this long
    # closes its session and its liveliness tokens vanish. None: Zenoh's default (10 s).
    lease_ms: int | None = Field(default=None, ge=100, le=60_000)

    @model_validator(mode="before")
    @classmethod
    def _defaults(cls, data: object) -> object:
        if not isinstance(data, dict):
            return data
        data = dict(data)
        if "mode" not in data:
            data["mode"] = "peer" if data.get("listen") and not data.get("connect") else "client"
        if "connect" not in data and data["mode"] != "client":
            data["connect"] = ()
        return data


class FailoverConfig(_Strict):
    """Master failover: when the master's liveliness token vanishes, each agent drives its robot
    with its own (decentralized) controller toward the agreed goals, until a master is back.

    ``master_lease_ms`` is the lease the master announces (ms): a frozen or cut-off master's
    token vanishes that long after its last keep-alive. Off: robots stop and wait (command
    timeout) for a master."""

    enabled: bool = True
    master_lease_ms: int = Field(default=1000, ge=100, le=60_000)


class SafetyConfig(_Strict):
    """Agent safety: command timeout (s) and which command sources are accepted."""

    command_timeout_s: float = Field(default=0.5, gt=0.0, le=10.0)
    allow_teleop: bool = False


class PoseConfig(_Strict):
    """How far the agent trusts where it thinks the robot is.

    ``resume_max_age_s``: on a link without SIM_STAT (a real robot) a pose file younger than this
    (s) is a crash restart and is resumed; an older one, or one that disagrees with a configured
    start, leaves the agent ``pose_unverified`` until ``fleet pose confirm|set``.
    ``sim_check_s``: on a simulator's link, how often (s) the agent compares its belief with
    SIM_STAT; ``jump_m`` / ``jump_deg``: the robot's motion since the last check by the
    simulator and by the belief differing by more than either, plus the drift allowed for the
    distance driven (:mod:`fleet.agent.pose_anchor`), is "the robot was moved":
    logged, counted, and the agent re-anchors."""

    resume_max_age_s: float = Field(default=60.0, gt=0.0, le=86_400.0)
    sim_check_s: float = Field(default=1.0, gt=0.0, le=60.0)
    jump_m: float = Field(default=0.3, gt=0.0, le=100.0)
    jump_deg: float = Field(default=15.0, gt=0.0, le=180.0)


class LocalizationConfig(_Strict):
    """External localization (``robot/<id>/localization``) fused with odometry by each agent.

    ``robots``: the robot ids that fuse (empty: every robot, when ``enabled``).
    ``max_latency_s``: a measurement older than this (s) when it arrives is dropped and counted.
    ``timeout_s``: without a measurement for this long (s) the status says "stale" and the
    agent publishes odometry alone (corrected by the last fix)."""

    enabled: bool = False
    robots: tuple[int, ...] = ()
    max_latency_s: float = Field(default=0.5, gt=0.0, le=10.0)
    timeout_s: float = Field(default=1.0, gt=0.0, le=60.0)

    def applies_to(self, robot_id: int) -> bool:
        """Whether robot ``robot_id``'s agent fuses the stream."""
        return self.enabled and (not self.robots or robot_id in self.robots)


class FleetRobot(_Strict):
    """One robot laptop: robot id, its link (ARCOS over ``tcp:HOST:PORT`` or ``serial:DEV``, or
    a ROS 2 robot's topics under ``ros2:NAMESPACE``, its model the scenario's) and,
    optionally, the robot's world pose ``[x_m, y_m, heading_deg]`` at the agent's first
    connection (where its odometry reads 0), overriding the scenario's start pose.

    ``pose_from_sim``: ask the link for the robot's true pose (SIM_STAT) at every connection
    and anchor there, over the pose file (a restarted simulator puts its robots back at their
    starts, where a pose file would still say the old goal), and check it about once a second.
    Unset: on for a ``tcp:`` link (MobileSim, AMRISim, ``fleet sim``; a link that does not
    answer is a real robot), off for a ``serial:`` one; ``false`` opts a tcp link out."""

    id: int = Field(ge=1, le=10_000)
    link: str
    initial_pose: tuple[float, float, float] | None = None
    pose_from_sim: bool | None = None

    @field_validator("initial_pose", mode="before")
    @classmethod
    def _pose(cls, value: object) -> object:
        # Before pydantic's own check, which would say "at most 3 items".
        if isinstance(value, (list, tuple)) and len(value) != 3:
            raise ValueError(
                f"initial_pose must be [x_m, y_m, heading_deg], got {len(value)} values"
            )
        return value

    @field_validator("link")
    @classmethod
    def _link(cls, value: str) -> str:
        kind = value.split(":", 1)[0]
        if kind not in ("tcp", "serial", "ros2") or ":" not in value:
            raise ValueError(
                f"link must be 'tcp:HOST:PORT', 'serial:DEVICE' or 'ros2:NAMESPACE', got {value!r}"
            )
        return value

    @model_validator(mode="after")
    def _sim_over_tcp(self) -> FleetRobot:
        # Simulators serve their robots on TCP; a serial cable leads to a real robot, which the
        # agent would ask in vain (and then fall back to the pose file after 1 s).
        if self.pose_from_sim and self.link.startswith("serial:"):
            raise ValueError(
                f"pose_from_sim = true needs a simulator's tcp:HOST:PORT link, not {self.link!r} "
                "(a real robot keeps its pose file)"
            )
        return self


class FleetConfig(_Strict):
    """A fleet: name, scenario, mode, consensus style, Zenoh, safety, failover, robot links."""

    fleet: str = Field(pattern=r"^[A-Za-z0-9_\-]+$")
    scenario: str
    mode: Literal["centralized", "sequential", "decentralized"] = "centralized"
    # Overrides the scenario's consensus style when set.
    consensus: Literal["goal", "online"] | None = None
    zenoh: ZenohSettings = ZenohSettings()
    safety: SafetyConfig = SafetyConfig()
    failover: FailoverConfig = FailoverConfig()
    pose: PoseConfig = PoseConfig()
    localization: LocalizationConfig = LocalizationConfig()
    # Mutual TLS and the router's access control (fleet.schemas.security); None: off.
    security: SecurityConfig | None = None
    robots: tuple[FleetRobot, ...] = Field(min_length=1)
    # Sequential mode: the most rounds per second (Hz) the master runs;
    # other modes answer every SIP.
    control_rate_hz: float = Field(default=10.0, gt=0.0, le=100.0)
    source_dir: Annotated[str, Field(exclude=True)] = "."

    @model_validator(mode="after")
    def _unique(self) -> FleetConfig:
        ids = [r.id for r in self.robots]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"duplicate robot ids {dupes}")
        return self

    def zenoh_for(self, cert_name: str) -> ZenohSettings:
        """The Zenoh settings of the process whose certificate name is ``cert_name``
        (``router``, ``master``, ``robot-<id>``, ``sim``, ``operator``).

        Without ``[security]``: :attr:`zenoh` as is. With it: TLS files from the section, every
        endpoint ``tls/`` (``tcp/`` ones converted), and a client unless it is the router.

        Raises:
            SchemaError: a certificate file is missing, ``[zenoh] mode = "peer"`` with
                ``[security]`` (a peer would bypass the router's access control), or an
                endpoint that is neither tcp/ nor tls/.
        """
        if self.security is None:
            return self.zenoh
        z = self.zenoh
        if z.mode == "peer":
            raise SchemaError(
                "[security] needs every fleet process to be a client of the "
                'router: remove [zenoh] mode = "peer"'
            )
        return z.model_copy(
            update={
                "tls": self.security.files(cert_name, Path(self.source_dir)),
                "connect": tuple(tls_endpoint(e) for e in z.connect),
                "listen": tuple(tls_endpoint(e) for e in z.listen),
                "multicast_scouting": False,
            }
        )

    def link_for(self, robot_id: int) -> str:
        """The link spec of ``robot_id``; KeyError if absent."""
        for r in self.robots:
            if r.id == robot_id:
                return r.link
        raise KeyError(robot_id)

    def pose_from_sim_for(self, robot_id: int, link: str | None = None) -> bool:
        """Whether ``robot_id``'s agent asks its link for SIM_STAT: the entry's
        ``pose_from_sim`` if set, else whether the link (``link``, else the entry's) is tcp."""
        entry = next((r for r in self.robots if r.id == robot_id), None)
        if entry is not None and entry.pose_from_sim is not None:
            return entry.pose_from_sim
        spec = link if link is not None else entry.link if entry is not None else ""
        return spec.startswith("tcp:")

    def load_scenario(self) -> Scenario:
        """The scenario this fleet runs: a built-in name or a path relative to the config file."""
        return load_scenario(self.scenario, base_dir=Path(self.source_dir))

    def initial_pose_for(
        self, robot_id: int, scenario: Scenario | None = None
    ) -> tuple[float, float, float]:
        """World pose (x m, y m, theta rad) of ``robot_id`` at its agent's first connection.

        The robot's ``initial_pose`` if its ``[[robots]]`` entry has one, else its start pose in
        ``scenario`` (default: :meth:`load_scenario`). KeyError if neither knows the robot.

        Raises:
            SchemaError: the scenario is needed and cannot be loaded.
        """
        for r in self.robots:
            if r.id == robot_id and r.initial_pose is not None:
                x, y, heading_deg = r.initial_pose
                return (x, y, math.radians(heading_deg))
        spec = (scenario if scenario is not None else self.load_scenario()).robot(robot_id)
        return (spec.start_m[0], spec.start_m[1], spec.heading_rad)


def _describe(label: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        loc = ".".join(str(p) for p in err.get("loc", ())) or "<file>"
        msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
        if isinstance(err.get("ctx", {}).get("error"), _FieldError):
            loc, msg = msg.split("|", 1)
        parts.append(f"{loc}: {msg}")
    return f"{label}: " + "; ".join(parts)


def _read_toml(text: str, label: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SchemaError(f"{label}: not valid TOML: {exc}") from None


def parse_scenario(text: str, label: str = "<scenario>") -> Scenario:
    """Parse scenario TOML text; ``label`` names the source in errors.

    Raises:
        SchemaError: the text is not TOML or not a valid scenario.
    """
    data = _read_toml(text, label)
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise SchemaError(_describe(label, exc)) from None


def dump_scenario(scenario: Scenario) -> str:
    """``scenario`` as TOML text that :func:`parse_scenario` reads back into an equal scenario.

    Fields left at their defaults are left out; floats are written exactly (shortest repr).
    """
    return tomli_w.dumps(scenario.model_dump(mode="json", exclude_defaults=True))


def dump_fleet_config(config: FleetConfig) -> str:
    """``config`` as TOML text that :func:`load_fleet_config` reads back into an equal config.

    Only the fields that were given are written, so the defaults stay the reader's.
    """
    return tomli_w.dumps(config.model_dump(mode="json", exclude_unset=True))


def builtin_scenario_names() -> tuple[str, ...]:
    """Names of the scenarios shipped in the package."""
    return BUILTIN_SCENARIOS


def load_scenario(name_or_path: str | Path, base_dir: Path | None = None) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file.

    Raises:
        SchemaError: the name is no built-in one and no file (the text lists the built-ins), or
            the file is unreadable, not TOML or invalid.
    """
    if str(name_or_path) in BUILTIN_SCENARIOS:
        ref = resources.files("fleet.schemas").joinpath(f"scenarios/{name_or_path}.toml")
        return parse_scenario(ref.read_text(encoding="utf-8"), f"{name_or_path}.toml (built-in)")
    path = Path(name_or_path)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    builtins = ", ".join(BUILTIN_SCENARIOS)
    if not path.exists():
        given = Path(name_or_path)
        if given.suffix or len(given.parts) > 1:
            raise SchemaError(f"{path}: no such scenario file (built-in scenarios: {builtins})")
        raise SchemaError(
            f"unknown scenario {str(name_or_path)!r}: the built-in ones are {builtins}; "
            "anything else is a scenario TOML file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SchemaError(f"{path}: cannot read scenario: {exc}") from None
    return parse_scenario(text, str(path))


def load_fleet_config(path: str | Path) -> FleetConfig:
    """A fleet config TOML file.

    Raises:
        SchemaError: the file is missing, unreadable, not TOML or invalid.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SchemaError(f"{path}: cannot read fleet config: {exc}") from None
    data = _read_toml(text, str(path))
    if isinstance(data, dict):
        data["source_dir"] = str(path.resolve().parent)
    try:
        return FleetConfig.model_validate(data)
    except ValidationError as exc:
        raise SchemaError(_describe(str(path), exc)) from None
