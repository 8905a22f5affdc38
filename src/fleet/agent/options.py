"""What one agent is told: :class:`AgentOptions`, built from the fleet config and the command
line (:class:`AgentOverrides`) by :func:`options_from_config`; :mod:`fleet.agent.process` runs
the agent on them."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from fleet.agent.errors import AgentError
from fleet.agent.local import ControllerFactory
from fleet.agent.pose_anchor import configured_start
from fleet.agent.safety import Mode
from fleet.agent.transport import LinkSpec, parse_link
from fleet.control.errors import ControlError
from fleet.control.models import RobotModel, get_model
from fleet.schemas.config import FleetConfig, ModelSpec, SafetyConfig, ZenohSettings
from fleet.schemas.errors import SchemaError
from fleet.schemas.geometry import Pose2D

__all__ = ["AgentOptions", "AgentOverrides", "options_from_config"]


@dataclass(frozen=True)
class AgentOptions:
    """Everything one agent needs; built from the fleet config and the command line.

    Attributes:
        robot_id: the robot this agent drives.
        link: the robot link spec, ``tcp:HOST:PORT``, ``serial:DEVICE[@BAUD]`` or
            ``ros2:/NAMESPACE``.
        models: the robot models the scenario defines (``[[models]]``), for a robot that
            announces one of them.
        link_model: a ``ros2:`` robot's model (the scenario's for this robot); None otherwise.
        fleet: fleet name (Zenoh key prefix).
        mode: centralized, sequential or decentralized.
        zenoh: how to join Zenoh.
        safety: command timeout (s) and teleop permission.
        config: the whole fleet config, for a local controller.
        latency_out: where to write the JSON latency summary at exit, or None.
        output_rate_hz: velocity output loop rate (Hz).
        status_rate_hz: status publishing rate (Hz).
        connect_timeout_s: limit of one connect attempt (s).
        backoff_s: (first, longest) wait between failed connect attempts (s), doubling.
        initial_pose: the robot's world pose (x m, y m, theta rad) at the first connection,
            where its odometry reads 0; published poses are ``origin (+) odometry`` with this
            origin, and after a reconnect with the last published pose as origin
            (:mod:`fleet.agent.odometry`). (0, 0, 0): the odometry frame is the world frame.
        latency_window: newest latency/cycle values kept for percentiles.
        controller_factory: builds the agent's own controller, or None: in decentralized mode at
            start; in centralized/sequential mode when the master's liveliness token vanishes
            and ``config.failover.enabled`` (master failover), closed again when a master is
            back. Not when the master stood down first (``MasterStandDown``: it was stopped
            on purpose): then the robot holds still until a master is back.
        link_delay_ns: link-delay emulation: delay (ns) of everything this agent publishes or
            replies on Zenoh (see the module docstring); 0 for none.
        state_dir: where the state files go (:mod:`fleet.agent.statefile`): the e-stop latch,
            and the pose file unless ``pose_file`` is off; None for none. On a link without
            SIM_STAT a pose file there younger than ``config.pose.resume_max_age_s`` (a crash
            restart) overrides ``initial_pose``; an older one leaves the pose unverified
            (:mod:`fleet.agent.pose_anchor`).
        pose_file: read and write the pose file in ``state_dir`` (the e-stop latch is kept
            there either way).
        pose_source: where ``initial_pose`` came from: "initial_pose" (given, or the
            config's) or "scenario_start_assumed" (the scenario's start pose).
        state_write_s: longest interval between pose-file writes (s); the file is also
            written whenever the pose moved 1 cm or 0.01 rad, at most every 0.1 s (fsync'd
            at most state_write_s apart: :class:`~fleet.agent.statefile.PoseWriter`).
        pose_from_sim: at every connection, ask a ``tcp:`` link (a simulator: MobileSim,
            AMRISim, ``fleet sim``) for the robot's true pose with SIM_STAT, anchor there and
            check it every ``config.pose.sim_check_s``; a link that does not answer is a real
            robot. A ``serial:`` link is never asked.
        assume_start: on a link without SIM_STAT, trust the configured start (``initial_pose``)
            over any pose file: the operator placed the robot there (``--assume-start``).
    """

    robot_id: int
    link: str
    fleet: str
    mode: Mode
    zenoh: ZenohSettings
    safety: SafetyConfig
    config: FleetConfig
    latency_out: Path | None = None
    output_rate_hz: float = 10.0
    status_rate_hz: float = 2.0
    connect_timeout_s: float = 5.0
    backoff_s: tuple[float, float] = (0.25, 2.0)
    latency_window: int = 10_000
    initial_pose: Pose2D = (0.0, 0.0, 0.0)
    controller_factory: ControllerFactory | None = field(default=None, compare=False)
    link_delay_ns: int = 0
    state_dir: Path | None = None
    pose_file: bool = True
    pose_source: str = "initial_pose"
    state_write_s: float = 1.0
    pose_from_sim: bool = True
    assume_start: bool = False
    models: tuple[ModelSpec, ...] = ()
    link_model: RobotModel | None = field(default=None, compare=False)


@dataclass(frozen=True)
class AgentOverrides:
    """What the command line says over the fleet config; None (or the default): the config's.

    Attributes:
        link: the robot link spec, else the robot's in the config.
        fleet: the fleet name, else the config's.
        mode: the control mode, else the config's.
        allow_teleop: accept teleop even when the config's ``[safety]`` does not.
        zenoh: the Zenoh settings, else the config's.
        latency_out, controller_factory, link_delay_ns, state_dir, pose_file, assume_start:
            as in :class:`AgentOptions`.
        initial_pose: the robot's world pose at the first connection, else the config's.
        pose_from_sim: ask the simulator for the true pose, else the robot's entry, else whether
            the link is ``tcp:``.
    """

    link: str | None = None
    fleet: str | None = None
    mode: Mode | None = None
    allow_teleop: bool = False
    zenoh: ZenohSettings | None = None
    latency_out: Path | None = None
    controller_factory: ControllerFactory | None = field(default=None, compare=False)
    initial_pose: Pose2D | None = None
    link_delay_ns: int = 0
    state_dir: Path | None = None
    pose_file: bool = True
    pose_from_sim: bool | None = None
    assume_start: bool = False


def options_from_config(
    config: FleetConfig, robot_id: int, overrides: AgentOverrides | None = None
) -> AgentOptions:
    """Agent options for ``robot_id`` from ``config``; ``overrides`` (the command line) win.

    The initial pose (m, m, rad) is the override if given, else the robot's
    ``initial_pose`` in the config, else its start pose in the config's scenario; a robot the
    scenario does not name starts at (0, 0, 0) (odometry frame = world frame), with a warning.

    Raises:
        AgentError: ``robot_id`` is not in the config and no ``link`` is given, the link spec
            is malformed, or the scenario (needed for the initial pose) cannot be loaded.
    """
    o = overrides if overrides is not None else AgentOverrides()
    link = o.link
    if link is None:
        try:
            link = config.link_for(robot_id)
        except KeyError:
            ids = [r.id for r in config.robots]
            raise AgentError(
                f"robot {robot_id} is not in fleet {config.fleet!r} (robots {ids}); "
                "add it to the config or give --link"
            ) from None
    spec = parse_link(link)  # fail now, naming the spec, rather than on every reconnect
    models, link_model = _models(config, robot_id, spec)
    safety = config.safety
    if o.allow_teleop and not safety.allow_teleop:
        safety = safety.model_copy(update={"allow_teleop": True})
    initial_pose, pose_source = o.initial_pose, "initial_pose"
    if initial_pose is None:
        initial_pose, pose_source = configured_start(config, robot_id)
    return AgentOptions(
        robot_id=robot_id,
        link=link,
        fleet=o.fleet or config.fleet,
        mode=o.mode or config.mode,
        zenoh=o.zenoh or config.zenoh,
        safety=safety,
        config=config,
        latency_out=o.latency_out,
        controller_factory=o.controller_factory,
        initial_pose=initial_pose,
        link_delay_ns=o.link_delay_ns,
        state_dir=o.state_dir,
        pose_file=o.pose_file,
        pose_source=pose_source,
        pose_from_sim=(
            config.pose_from_sim_for(robot_id, link) if o.pose_from_sim is None else o.pose_from_sim
        ),
        assume_start=o.assume_start,
        models=models,
        link_model=link_model,
    )


def _models(
    config: FleetConfig, robot_id: int, spec: LinkSpec
) -> tuple[tuple[ModelSpec, ...], RobotModel | None]:
    """The scenario's defined models and, for a ``ros2:`` link, the robot's model.

    An ARCOS robot announces its model itself, so a scenario that cannot be loaded only
    leaves the built-in models; a ROS 2 robot's model must come from the scenario.

    Raises:
        AgentError: a ``ros2:`` link whose robot's model the scenario does not give.
    """
    try:
        scenario = config.load_scenario()
    except SchemaError as exc:
        if spec.kind == "ros2":
            raise AgentError(
                f"robot {robot_id}: link {spec} takes the robot's model from the scenario, "
                f"which cannot be loaded: {exc}"
            ) from None
        return (), None
    if spec.kind != "ros2":
        return scenario.models, None
    entry = next((r for r in scenario.robots if r.id == robot_id), None)
    if entry is None:
        raise AgentError(
            f"robot {robot_id}: link {spec} takes the robot's model from the scenario, and "
            f"scenario {config.scenario!r} has no robot {robot_id}"
        )
    try:
        model = get_model(entry.model, rear_ring=entry.rear_sonar, defined=scenario.models)
    except ControlError as exc:
        raise AgentError(f"robot {robot_id}: {exc}") from None
    return scenario.models, model
