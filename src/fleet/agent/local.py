"""The decentralized-mode hook: an in-process controller that drives its own robot.

In ``--mode decentralized`` the agent builds one :class:`LocalController` from a
:data:`ControllerFactory` when it starts, then on every SIP calls
``on_sample(pose, sonar)`` in the link loop. A returned ``(v_m_s, omega_rad_s)`` becomes a
:class:`~fleet.schemas.messages.VelocityCommand` with source ``"agent"`` answering that sample,
and goes through the same :class:`~fleet.agent.safety.SafetyGate` as remote commands (clamp,
e-stop, timeout); its sense-to-command latency is then the local compute time. ``None`` means
"no new command for this sample": the previous one times out after ``command_timeout_s``.

The context carries the agent's Zenoh session so a controller can exchange consensus states with
its neighbours (``keys.consensus``) and publish its goal (``keys.goal``) itself; ``report()`` feeds
the phase, neighbour age and waited-for ids into the agent's status.

A factory is named on the command line as ``--controller MODULE:CALLABLE``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, cast

import zenoh

from fleet.agent.errors import AgentError
from fleet.schemas.config import FleetConfig
from fleet.schemas.messages import Pose, RobotPhase, SonarScan
from fleet.security.provenance import OPEN, GoalSeal

__all__ = [
    "ControllerContext",
    "ControllerFactory",
    "ControllerReport",
    "LocalController",
    "load_controller_factory",
]


@dataclass(frozen=True)
class ControllerContext:
    """What a local controller gets when it is built.

    Attributes:
        session: the agent's open Zenoh session (the agent closes it; the controller must not).
        fleet: fleet name, for ``fleet.schemas.keys``.
        robot_id: this robot's id.
        config: the whole fleet config (scenario, robots, control rate).
        link_delay_ns: the agent's link-delay emulation (ns): the controller's publishers must use
            it too (``TypedPublisher(..., delay_ns=ctx.link_delay_ns)``); 0 for none.
        goal: the robot's agreed goal (m) when the fleet already holds one (a master's goal
            before a failover, or the fleet's answer to a restarted agent); None to agree on
            one first.
        seal: signs the goals the controller publishes and checks those it hears
            (:mod:`fleet.security.provenance`; open without ``[security]``).
    """

    session: zenoh.Session
    fleet: str
    robot_id: int
    config: FleetConfig
    link_delay_ns: int = 0
    goal: tuple[float, float] | None = None
    seal: GoalSeal = OPEN


@dataclass(frozen=True)
class ControllerReport:
    """A controller's contribution to the agent's status.

    Attributes:
        phase: what it is doing (consensus, waiting_neighbours, driving, reached, idle).
        neighbour_age_ms: age (ms) of the oldest neighbour state it used.
        waiting_for: neighbour ids it is waiting for.
        note: free text for ``fleet status``.
    """

    phase: RobotPhase = RobotPhase.IDLE
    neighbour_age_ms: float = 0.0
    waiting_for: tuple[int, ...] = ()
    note: str = ""


class LocalController(Protocol):
    """The agent's own controller (decentralized mode)."""

    def on_sample(self, pose: Pose, sonar: SonarScan) -> tuple[float, float] | None:
        """A command (m/s, rad/s) answering this sample, or None for no new command.

        Called in the link loop for every SIP: keep it well under the 100 ms SIP period.
        What the step has to tell others (a consensus state, a goal) waits for
        :meth:`after_sample`.
        """
        ...

    def after_sample(self) -> None:
        """Publish what the last :meth:`on_sample` left to send; called right after the agent
        judged (and sent) its command, so that the command's latency does not wait for these
        puts. Optional: a controller without it is called as before this hook existed."""
        ...

    def report(self) -> ControllerReport:
        """The controller's current phase and neighbour information, for the status."""
        ...

    def close(self) -> None:
        """Undeclare whatever it declared on the session; called once at agent shutdown."""
        ...


ControllerFactory = Callable[[ControllerContext], LocalController]


def load_controller_factory(spec: str) -> ControllerFactory:
    """The factory named ``MODULE:CALLABLE`` (e.g. ``fleet.agent.consensus:make_controller``).

    Raises:
        AgentError: the spec is malformed, the module cannot be imported, or the name is missing
            or not callable.
    """
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise AgentError(f"controller {spec!r}: expected MODULE:CALLABLE")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise AgentError(f"controller {spec!r}: cannot import {module_name}: {exc}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise AgentError(f"controller {spec!r}: {module_name} has no callable {attr!r}")
    # The boundary with user code: a callable named on the command line is taken for a
    # factory; what it builds is checked where it is used (the agent's sample loop).
    return cast(ControllerFactory, factory)
