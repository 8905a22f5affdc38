"""Zenoh message models (pydantic v2) and their msgpack codec.

Every payload is a msgpack map carrying ``schema`` (e.g. ``"fleet.Pose"``) and ``version`` beside
its fields. Units are SI: m, rad, s, m/s, rad/s; times are integer nanoseconds of the sender's
monotonic clock (``stamp_ns``) unless a field says otherwise.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgpack
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from fleet.schemas.errors import SchemaError
from fleet.schemas.wire import pack_map

__all__ = [
    "MESSAGE_TYPES",
    "ConsensusState",
    "EStop",
    "Goal",
    "Localization",
    "MasterStandDown",
    "Message",
    "Pose",
    "PoseCommand",
    "RobotPhase",
    "RobotStatus",
    "RobotTruth",
    "SimTruth",
    "SonarScan",
    "State",
    "VelocityCommand",
    "decode",
    "decode_any",
    "encode",
]

_I64 = 2**63 - 1


class Message(BaseModel):
    """Base of every wire message: frozen, no unknown fields, finite floats only."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, strict=False)

    schema_name: ClassVar[str] = "fleet.Message"
    schema_version: ClassVar[int] = 1
    # Older versions this one still reads (their fields a subset, the rest defaulted): a
    # fleet upgraded one laptop at a time keeps working in one direction.
    schema_reads: ClassVar[frozenset[int]] = frozenset()


RobotId = Field(ge=1, le=10_000, description="robot id, a positive integer")
# The most other robots one command may say its step avoided (a fleet far larger than any run).
_MAX_SIGHTINGS = 256


class Pose(Message):
    """Odometry pose of one robot, stamped when its SIP arrived at the agent."""

    schema_name: ClassVar[str] = "fleet.Pose"
    robot_id: int = RobotId
    seq: int = Field(ge=0, le=_I64)
    stamp_ns: int = Field(ge=0, le=_I64)
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float


class SonarScan(Message):
    """Latest range of every sonar disc and its age (s) at ``stamp_ns``."""

    schema_name: ClassVar[str] = "fleet.SonarScan"
    robot_id: int = RobotId
    seq: int = Field(ge=0, le=_I64)
    stamp_ns: int = Field(ge=0, le=_I64)
    model: str = Field(pattern=r"^[a-z][a-z0-9_\-]{0,31}$")  # a built-in or a scenario's own
    ranges_m: tuple[Annotated[float, Field(ge=0.0)], ...] = Field(max_length=32)
    # A disc never read has age 1e9 s (msgpack and pydantic forbid inf here).
    ages_s: tuple[Annotated[float, Field(ge=0.0)], ...] = Field(max_length=32)

    @model_validator(mode="after")
    def _one_per_disc(self) -> SonarScan:
        if len(self.ranges_m) != len(self.ages_s):
            raise ValueError(f"{len(self.ranges_m)} ranges but {len(self.ages_s)} ages")
        return self


class CommandSource(StrEnum):
    """Who computed a velocity command."""

    MASTER = "master"
    AGENT = "agent"
    TELEOP = "teleop"


class VelocityCommand(Message):
    """A velocity command and the sample (``answers_seq``, ``answers_stamp_ns``) it answers.

    Teleop commands answer no sample; they carry their sender (``sender``, e.g.
    ``"drive@host:pid"``), the sender's wall-clock time of sending (``sent_ns``,
    ``time.time_ns()``, ns since the epoch) and how long they stay valid after it
    (``valid_s``, s): the agent drops one that arrives expired.

    A master's command says which other robots its step avoided (``sightings``): each as
    (robot id, the ``seq`` of its pose used, that pose's age in ns on the master's clock at the
    step, whether it held its goal then) and the sample its previous step for this robot
    answered (``previous_seq``, -1: none), so that ``fleet replay --check`` recomputes the step
    on what the master held rather than on a recorder's arrival order and times, and knows a
    step it lacks. None and -1: not reported (agents, teleop). Version 2: these two fields (a
    version-1 reader refuses them by the version, not as unknown fields; this one reads a
    version-1 command, without them).
    """

    schema_name: ClassVar[str] = "fleet.VelocityCommand"
    schema_version: ClassVar[int] = 2
    schema_reads: ClassVar[frozenset[int]] = frozenset({1})
    robot_id: int = RobotId
    v_m_s: float
    omega_rad_s: float
    answers_seq: int = Field(ge=0, le=_I64)
    answers_stamp_ns: int = Field(ge=0, le=_I64)
    source: Literal["master", "agent", "teleop"]
    sender: str = Field(default="", max_length=100)
    sent_ns: int = Field(default=0, ge=0, le=_I64)
    valid_s: float = Field(default=0.0, ge=0.0, le=10.0)
    sightings: (
        tuple[
            tuple[
                Annotated[int, Field(ge=1, le=10_000)],
                Annotated[int, Field(ge=0, le=_I64)],
                Annotated[int, Field(ge=0, le=_I64)],
                bool,
            ],
            ...,
        ]
        | None
    ) = Field(default=None, max_length=_MAX_SIGHTINGS)
    previous_seq: int = Field(default=-1, ge=-1, le=_I64)

    @model_validator(mode="after")
    def _sightings(self) -> VelocityCommand:
        # previous_seq may exceed answers_seq: a restarted agent numbers its samples from 0.
        if self.sightings:
            ids = [s[0] for s in self.sightings]
            if len(set(ids)) != len(ids) or self.robot_id in ids:
                raise ValueError(f"sightings name a robot twice or the command's own robot: {ids}")
        return self


class Goal(Message):
    """A robot's consensus goal (m), whether it has been reached, and whether its controller
    found it unreachable (no route: the robot stands).

    With ``[security]`` its setter signs it (``fleet.security.provenance``): ``signer_b64`` is
    the setter's certificate and ``signature_b64`` its ECDSA signature (base64 DER); both are
    empty on an unsecured fleet.
    """

    schema_name: ClassVar[str] = "fleet.Goal"
    robot_id: int = RobotId
    x_m: float
    y_m: float
    tolerance_m: float = Field(gt=0.0)
    reached: bool = False
    source: Literal["master", "agent"] = "master"
    unreachable: bool = False
    signer_b64: str = Field(default="", max_length=4096)
    signature_b64: str = Field(default="", max_length=256)


class RobotPhase(StrEnum):
    """What an agent is doing."""

    CONNECTING = "connecting"
    IDLE = "idle"
    CONSENSUS = "consensus"
    WAITING_NEIGHBOURS = "waiting_neighbours"
    DRIVING = "driving"
    REACHED = "reached"
    ESTOPPED = "estopped"
    LINK_DOWN = "link_down"
    # Commanded to stand (a master that stood down, no commander, a command timeout).
    HOLDING = "holding"
    # The controller gave up on the goal (blocked for good).
    UNREACHABLE = "unreachable"
    # The agent is shutting down: the robot was stopped and its link closes.
    STOPPED = "stopped"
    # The agent does not know where the robot is (a stale or disagreeing pose file on a real
    # robot): it does not drive until an operator confirms or sets the pose (``fleet pose``).
    POSE_UNVERIFIED = "pose_unverified"


class RobotStatus(Message):
    """Agent status, published at about 2 Hz.

    Fields: model, mode, phase, link_up, motors_enabled, estopped, last_command_age_s (s since the
    last accepted command, -1 when none yet), latency_p50_ms and latency_p99_ms (sense-to-command,
    docs/design.md, "Timing and latency"), cycle_p50_ms, commands_accepted, commands_rejected,
    dropped_invalid (payloads that failed to decode), dropped_packets (bad ARCOS packets),
    neighbour_age_ms (decentralized: age of the oldest neighbour state used),
    waiting_for (neighbour ids being waited for), note.

    Robot fidelity: max_v_m_s and max_omega_rad_s are the limits commands are clamped to (the
    model's, lowered to the robot's CONFIG; 0 before the link is up); sonar_discs the discs
    published; stalled / front_bumpers / rear_bumpers the newest SIP's contact bits and
    contacts the contact events so far; sip_bursts / sips_superseded the SIP bursts after a
    gap and the older SIPs in them not used; loop_stalls the agent's own stalls beyond the
    command timeout; pose_source where the world pose was anchored ("state_file",
    "initial_pose", "scenario_start_assumed", "simulator"); allow_teleop whether teleop is
    accepted, and teleop_accepted / teleop_rejected the teleop commands judged;
    controller who commands the robot ("master", "local": its own controller,
    in decentralized mode or after a master failover, "none"),
    master_alive whether the master's token is seen, handovers the master-to-local and
    local-to-master handovers so far.

    Belief against the world: has_goal / goal_x_m / goal_y_m the robot's goal as the agent holds
    it, distance_to_goal_m the published pose's distance to it (-1 without a goal), reached
    whether the robot is within the goal's tolerance; pose_verified False while the phase is
    ``pose_unverified``; pose_jumps the times a simulator's pose disagreed with the belief
    beyond the jump threshold (the robot was moved) and the agent re-anchored; localization
    which pose is published ("odometry", "fused" with an external stream, "stale": the stream
    stopped, odometry only); limits_source where max_v_m_s / max_omega_rad_s come from
    ("model", "config", "measured": lowered after the robot fell short of its commands) and
    limit_shortfalls how many times they were lowered.
    """

    schema_name: ClassVar[str] = "fleet.RobotStatus"
    robot_id: int = RobotId
    stamp_ns: int = Field(ge=0, le=_I64)
    model: str
    mode: Literal["centralized", "sequential", "decentralized"]
    phase: RobotPhase
    link_up: bool
    motors_enabled: bool
    estopped: bool
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    last_command_age_s: float = -1.0
    latency_p50_ms: float = 0.0
    latency_p99_ms: float = 0.0
    latency_max_ms: float = 0.0
    cycle_p50_ms: float = 0.0
    cycle_p99_ms: float = 0.0
    commands_accepted: int = Field(default=0, ge=0)
    commands_rejected: int = Field(default=0, ge=0)
    dropped_invalid: int = Field(default=0, ge=0)
    dropped_packets: int = Field(default=0, ge=0)
    published: int = Field(default=0, ge=0)
    neighbour_age_ms: float = 0.0
    waiting_for: tuple[int, ...] = ()
    note: str = ""
    max_v_m_s: float = Field(default=0.0, ge=0.0)
    max_omega_rad_s: float = Field(default=0.0, ge=0.0)
    sonar_discs: int = Field(default=0, ge=0)
    stalled: bool = False
    front_bumpers: int = Field(default=0, ge=0, le=0x7F)
    rear_bumpers: int = Field(default=0, ge=0, le=0x7F)
    contacts: int = Field(default=0, ge=0)
    sip_bursts: int = Field(default=0, ge=0)
    sips_superseded: int = Field(default=0, ge=0)
    loop_stalls: int = Field(default=0, ge=0)
    pose_source: str = ""
    allow_teleop: bool = False
    controller: Literal["master", "local", "none"] = "none"
    master_alive: bool = False
    handovers: int = Field(default=0, ge=0)
    teleop_accepted: int = Field(default=0, ge=0)
    teleop_rejected: int = Field(default=0, ge=0)
    has_goal: bool = False
    goal_x_m: float = 0.0
    goal_y_m: float = 0.0
    distance_to_goal_m: float = Field(default=-1.0, ge=-1.0)
    reached: bool = False
    pose_verified: bool = True
    pose_jumps: int = Field(default=0, ge=0)
    localization: Literal["odometry", "fused", "stale"] = "odometry"
    limits_source: str = ""
    limit_shortfalls: int = Field(default=0, ge=0)


class Localization(Message):
    """An external pose measurement of one robot, as a motion-capture or ceiling-camera bridge
    publishes it on ``robot/<id>/localization`` (and ``fleet sim --localization``).

    ``stamp_ns`` is the wall-clock time (``time.time_ns()``, hosts kept in sync by NTP/chrony)
    the pose was measured at, not when it was sent: the agent compensates the latency with its
    odometry history. ``covariance`` is the 3x3 covariance of (x m, y m, theta rad), row-major.
    """

    schema_name: ClassVar[str] = "fleet.Localization"
    robot_id: int = RobotId
    stamp_ns: int = Field(ge=0, le=_I64)
    x_m: float
    y_m: float
    theta_rad: float
    covariance: tuple[float, ...] = Field(min_length=9, max_length=9)
    source: str = Field(default="", max_length=100)

    @field_validator("covariance")
    @classmethod
    def _covariance(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if any(value[i * 4] <= 0.0 for i in range(3)):
            raise ValueError("covariance diagonal must be > 0")
        return value


class PoseCommand(Message):
    """An operator's word on where a robot is (``fleet pose confirm|set``), to its agent on
    ``robot/<id>/pose_command``: ``confirm`` accepts the pose the agent holds, ``set`` replaces
    it with (x_m, y_m, theta_rad). Either ends ``pose_unverified``."""

    schema_name: ClassVar[str] = "fleet.PoseCommand"
    robot_id: int = RobotId
    stamp_ns: int = Field(ge=0, le=_I64)
    action: Literal["confirm", "set"]
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    sender: str = Field(default="", max_length=100)


class ConsensusState(Message):
    """One agent's information state in decentralized consensus (eq. 2), in the offset frame.

    ``x_m``/``y_m`` is the agent's state ξ_i = x_i - δ_i at round ``iteration`` (goal style)
    or its current hand position minus δ_i (online style, ``iteration`` = sample seq);
    ``prev_x_m``/``prev_y_m`` is its state one round earlier, so that a neighbour that missed
    a message can still step; ``converged`` says the agent has run all its rounds.
    """

    schema_name: ClassVar[str] = "fleet.ConsensusState"
    robot_id: int = RobotId
    iteration: int = Field(ge=0, le=_I64)
    stamp_ns: int = Field(ge=0, le=_I64)
    x_m: float
    y_m: float
    prev_x_m: float | None = None
    prev_y_m: float | None = None
    converged: bool = False
    style: Literal["goal", "online"] = "goal"


class State(Message):
    """Reply of a robot's ``state`` queryable: its newest pose and sonar, the limits its
    commands are clamped to (m/s, rad/s; None when unknown) and its contact bits."""

    schema_name: ClassVar[str] = "fleet.State"
    pose: Pose
    sonar: SonarScan | None = None
    max_v_m_s: float | None = Field(default=None, ge=0.0)
    max_omega_rad_s: float | None = Field(default=None, ge=0.0)
    stalled: bool = False
    front_bumpers: int = Field(default=0, ge=0, le=0x7F)
    rear_bumpers: int = Field(default=0, ge=0, le=0x7F)


class EStop(Message):
    """Fleet emergency stop: ``engaged`` True stops every robot until a False arrives.

    ``stamp_ns`` is the sender's wall clock (``time.time_ns()``): a release clears the engages
    stamped before it (``fleet.control.estop_latch``).
    """

    schema_name: ClassVar[str] = "fleet.EStop"
    engaged: bool
    stamp_ns: int = Field(ge=0, le=_I64)
    reason: str = ""


class MasterStandDown(Message):
    """The master stops on purpose (Ctrl-C, ``systemctl stop``): its token will go, and the
    agents hold still until a master returns rather than driving on their own (a crash or a
    partition sends no notice: then they fail over)."""

    schema_name: ClassVar[str] = "fleet.MasterStandDown"
    stamp_ns: int = Field(ge=0, le=_I64)
    reason: str = ""


class RobotTruth(Message):
    """Ground-truth state of one simulated robot."""

    schema_name: ClassVar[str] = "fleet.RobotTruth"
    robot_id: int = RobotId
    model: str
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    odom_x_m: float
    odom_y_m: float
    odom_theta_rad: float
    in_contact: bool = False


class SimTruth(Message):
    """Simulator ground truth at simulated time ``sim_time_ns``, with contact counts."""

    schema_name: ClassVar[str] = "fleet.SimTruth"
    sim_time_ns: int = Field(ge=0, le=_I64)
    robots: tuple[RobotTruth, ...]
    contacts_robot_robot: int = Field(ge=0)
    contacts_robot_obstacle: int = Field(ge=0)
    contact_pairs: tuple[tuple[str, str], ...] = ()


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.schema_name: cls
    for cls in (
        Pose,
        SonarScan,
        VelocityCommand,
        Goal,
        RobotStatus,
        ConsensusState,
        State,
        EStop,
        MasterStandDown,
        RobotTruth,
        SimTruth,
        Localization,
        PoseCommand,
    )
}

M = TypeVar("M", bound=Message)


def encode(msg: Message) -> bytes:
    """A message as a msgpack map with its ``schema`` and ``version``."""
    body: dict[str, Any] = {"schema": msg.schema_name, "version": msg.schema_version}
    body.update(msg.model_dump(mode="json"))
    return pack_map(body)


def _unpack(data: bytes | bytearray | memoryview) -> dict[str, Any]:
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, max_bin_len=1 << 16)
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        raise SchemaError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise SchemaError(f"not a msgpack map but {type(obj).__name__}")
    return obj


def _validate(obj: dict[str, Any], cls: type[M]) -> M:
    version = obj.pop("version", None)
    obj.pop("schema", None)
    if version != cls.schema_version and version not in cls.schema_reads:
        raise SchemaError(f"{cls.schema_name}: version {version!r}, expected {cls.schema_version}")
    try:
        return cls.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise SchemaError(f"{cls.schema_name}: field {where}: {first.get('msg')}") from None


def decode(data: bytes | bytearray | memoryview, cls: type[M]) -> M:
    """Decode ``data`` as a ``cls`` message.

    Raises:
        SchemaError: the bytes are not msgpack, not a map, another schema, or invalid fields.
    """
    obj = _unpack(data)
    schema = obj.get("schema")
    if schema != cls.schema_name:
        raise SchemaError(f"schema {schema!r}, expected {cls.schema_name!r}")
    return _validate(obj, cls)


def decode_any(data: bytes | bytearray | memoryview) -> Message:
    """Decode a message of any known schema (for tools such as ``fleet echo``).

    Raises:
        SchemaError: as :func:`decode`, or an unknown schema name.
    """
    obj = _unpack(data)
    schema = obj.get("schema")
    cls = MESSAGE_TYPES.get(schema) if isinstance(schema, str) else None
    if cls is None:
        raise SchemaError(f"unknown schema {schema!r}")
    return _validate(obj, cls)
