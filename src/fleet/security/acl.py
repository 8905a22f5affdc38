"""The router's access-control list, generated from the fleet config (``fleet acl`` prints it).

Zenoh 1.x ``access_control`` (``enabled``, ``default_permission``, ``rules``, ``subjects``,
``policies``): every subject is a set of certificate common names (CN, ``fleet keys issue``),
every rule allows some message kinds in one direction (``ingress``: from that subject into the
router; ``egress``: from the router to it) on a list of key expressions, and anything no rule
allows is denied. The ACL binds only the node that holds it, so every fleet process must be a
client of the router (``[security]`` forces it) with multicast scouting off.

Capabilities, and the message kinds each needs at the router:

- *publish* K: ``put`` in;
- *subscribe* K: ``declare_subscriber`` in; ``put`` out;
- *serve* K (a queryable): ``declare_queryable`` and ``reply`` in; ``query`` out;
- *ask* K (``get``): ``query`` in; ``reply`` out;
- *asked* K: ``query`` out (a query on K, a wildcard, reaches a queryable it serves on a key
  within K: every robot's goal query reaches robot k's, which answers for robot k only);
- and for everyone, ``declare_subscriber`` and ``declare_queryable`` out on ``P/**``: a client
  publishes (or queries) only toward the subscribers (queryables) it has heard of, and those are
  declared with wildcards (``P/robot/*/pose``) that no single-robot key includes. This tells a
  process which keys others listen to, nothing more.
- *token* K (liveliness): ``liveliness_token`` in;
- *watch* K (liveliness): ``declare_liveliness_subscriber`` and ``liveliness_query`` in;
  ``liveliness_token`` and ``reply`` out.

Who may do what (``P`` = ``fleet/<fleet>``):

- robot k's agent (``robot-<k>``): publish its own ``pose``, ``sonar``, ``status`` and its
  consensus state ``P/consensus/k`` (and its own ``goal`` when the fleet is decentralized or
  has master failover, where the agent computes goals), serve its own ``state``, its own robot's
  goal (``P/robot/k/goal``: a goal query's answers for robot k come from robot k's agent alone,
  and every goal is signed by its setter, ``fleet.security.provenance``) and the e-stop latch
  (``P/estop/latch``),
  hold its token ``P/alive/robot/k``; subscribe to its own ``cmd_vel``, ``teleop``, ``status`` and
  ``pose_command``,
  the e-stop keys, its graph neighbours' consensus states, every robot's ``pose`` and ``goal``,
  the master's stand-down notice;
  ask for goals and the e-stop latch; watch ``P/alive/**``;
- the master: publish every robot's ``cmd_vel`` and ``goal`` and its stand-down notice; hold
  ``P/alive/master``; serve the
  e-stop latch; subscribe
  to and ask for anything under ``P``; watch ``P/alive/**``;
- operators: publish ``teleop`` and ``pose_command`` (``fleet pose``) for any robot and
  *release* the e-stop
  (``P/estop/release``); hold ``P/alive/recorder``; subscribe to and ask for anything under
  ``P``; watch ``P/alive/**``;
- the simulator: publish ``P/sim/truth``;
- everyone above: publish ``P/estop`` (engaging the e-stop; an agent ignores a release there).

Nothing else is allowed: no robot publishes another robot's keys, no one but the master publishes
``cmd_vel``, and a session without a fleet certificate never gets past TLS.
"""

from __future__ import annotations

import json
from collections import defaultdict
from typing import Any

import numpy as np

from fleet.control.graph import adjacency
from fleet.schemas import keys
from fleet.schemas.config import FleetConfig, Scenario
from fleet.security.errors import SecurityError
from fleet.security.provenance import robots_set_goals

__all__ = ["access_control", "acl_json5", "robot_cn"]

_PUBLISH = (("put", "ingress"),)
_SUBSCRIBE = (("declare_subscriber", "ingress"), ("put", "egress"))
_SERVE = (("declare_queryable", "ingress"), ("reply", "ingress"), ("query", "egress"))
_ASK = (("query", "ingress"), ("reply", "egress"))
# Queries on these keys reach its queryables (which serve narrower keys): a query for every
# robot's goal is declared with a wildcard that no one robot's key includes.
_ASKED = (("query", "egress"),)
_DISCOVER = (("declare_subscriber", "egress"), ("declare_queryable", "egress"))
_TOKEN = (("liveliness_token", "ingress"),)
_WATCH = (
    ("declare_liveliness_subscriber", "ingress"),
    ("liveliness_query", "ingress"),
    ("liveliness_token", "egress"),
    ("reply", "egress"),
)


def robot_cn(robot_id: int) -> str:
    """The certificate name of robot ``robot_id``'s agent: ``robot-<id>``."""
    return f"robot-{int(robot_id)}"


_Capability = tuple[tuple[str, str], ...]


class _Grants:
    """(message, flow) -> key expressions, for one subject."""

    def __init__(self, *rows: tuple[_Capability, tuple[str, ...]]) -> None:
        self.by_kind: dict[tuple[str, str], list[str]] = defaultdict(list)
        for capability, key_exprs in rows:
            self.add(capability, *key_exprs)

    def add(self, capability: _Capability, *key_exprs: str) -> None:
        for kind in capability:
            for k in key_exprs:
                if k not in self.by_kind[kind]:
                    self.by_kind[kind].append(k)


def _neighbours(scenario: Scenario, robot_id: int) -> list[int]:
    """Robots linked to ``robot_id`` in the scenario's graph, either way (whose consensus states
    its agent reads: in-neighbours, and listeners whose round it waits for)."""
    ids = list(scenario.ids)
    if robot_id not in ids:
        return []
    adj = adjacency(scenario.graph, len(ids), scenario.adjacency)
    i = ids.index(robot_id)
    linked = np.flatnonzero((adj[i] > 0) | (adj[:, i] > 0))
    return sorted({ids[j] for j in linked} - {robot_id})


def _robot_grants(config: FleetConfig, scenario: Scenario, robot_id: int) -> _Grants:
    """What robot ``robot_id``'s agent may do (the module docstring lists it)."""
    f, rid = config.fleet, robot_id
    # The agent computes goals itself when the fleet is decentralized or has master failover.
    own_goal = (keys.goal(f, rid),) if robots_set_goals(config) else ()
    published = (keys.pose(f, rid), keys.sonar(f, rid), keys.status(f, rid), keys.consensus(f, rid))
    return _Grants(
        (_PUBLISH, (*published, keys.estop(f), *own_goal)),
        # Its own robot's goal only: a goal query's answers on robot/<k>/goal are robot k's.
        (_SERVE, (keys.state(f, rid), keys.goal(f, rid), keys.estop_latch(f))),
        (_ASKED, (keys.all_robots(f, "goal"),)),
        (_TOKEN, (keys.alive_robot(f, rid),)),
        (
            _SUBSCRIBE,
            (
                keys.cmd_vel(f, rid),
                keys.teleop(f, rid),
                keys.pose_command(f, rid),
                keys.status(f, rid),
                keys.estop(f),
                keys.estop_release(f),
                keys.all_robots(f, "pose"),
                keys.all_robots(f, "goal"),
                keys.master_stand_down(f),
                *(keys.consensus(f, j) for j in _neighbours(scenario, rid)),
            ),
        ),
        (_ASK, (keys.all_robots(f, "goal"), keys.estop_latch(f))),
        (_WATCH, (f"{keys.fleet_prefix(f)}/alive/**",)),
    )


def _observe_all(f: str) -> tuple[tuple[_Capability, tuple[str, ...]], ...]:
    """Subscribe to and ask for anything under fleet ``f``, and watch ``alive/**`` (the
    master and operators)."""
    p = keys.fleet_prefix(f)
    return ((_SUBSCRIBE, (f"{p}/**",)), (_ASK, (f"{p}/**",)), (_WATCH, (f"{p}/alive/**",)))


def _master_grants(f: str) -> _Grants:
    """What the master may do in fleet ``f``."""
    published = (keys.all_robots(f, "cmd_vel"), keys.all_robots(f, "goal"))
    return _Grants(
        (_PUBLISH, (*published, keys.estop(f), keys.master_stand_down(f))),
        (_TOKEN, (keys.alive_master(f),)),
        (_SERVE, (keys.estop_latch(f),)),
        *_observe_all(f),
    )


def _operator_grants(f: str) -> _Grants:
    """What an operator (``fleet drive``, ``pose``, ``record``, ...) may do in fleet ``f``."""
    published = (keys.all_robots(f, "teleop"), keys.all_robots(f, "pose_command"))
    return _Grants(
        (_PUBLISH, (*published, keys.estop(f), keys.estop_release(f))),
        (_TOKEN, (f"{keys.fleet_prefix(f)}/alive/recorder",)),
        *_observe_all(f),
    )


def _sim_grants(f: str) -> _Grants:
    """What the simulator may do: publish the ground truth, engage the e-stop."""
    return _Grants((_PUBLISH, (keys.sim_truth(f), keys.estop(f))))


def _check_unique(subjects: dict[str, tuple[list[str], _Grants]]) -> None:
    """Raise :class:`SecurityError` when one certificate name stands in two subjects."""
    seen: dict[str, str] = {}
    for sid, (cns, _) in subjects.items():
        for cn in cns:
            if cn in seen:
                raise SecurityError(f"certificate name {cn!r} is both {seen[cn]} and {sid}")
            seen[cn] = sid


def access_control(config: FleetConfig, scenario: Scenario | None = None) -> dict[str, Any]:
    """The ``access_control`` section (a JSON-able dict) for ``config``'s fleet.

    Args:
        config: the fleet config; its ``[security]`` names the master, operator and simulator
            certificates; robot ``k``'s is ``robot-<k>``.
        scenario: the scenario (for the graph); default ``config.load_scenario()``.

    Raises:
        SecurityError: the config has no ``[security]`` section, or a certificate name stands in
            two subjects.
    """
    sec = config.security
    if sec is None:
        raise SecurityError("the fleet config has no [security] section: no access control")
    sc = scenario if scenario is not None else config.load_scenario()
    f = config.fleet
    subjects: dict[str, tuple[list[str], _Grants]] = {
        robot_cn(r.id): ([robot_cn(r.id)], _robot_grants(config, sc, r.id)) for r in config.robots
    }
    subjects["master"] = (list(sec.master), _master_grants(f))
    subjects["operators"] = (list(sec.operators), _operator_grants(f))
    subjects["sims"] = (list(sec.sims), _sim_grants(f))
    for _cns, grants in subjects.values():
        grants.add(_DISCOVER, f"{keys.fleet_prefix(f)}/**")
    _check_unique(subjects)

    rules: list[dict[str, Any]] = []
    subj: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for sid, (cns, grants) in subjects.items():
        ids: list[str] = []
        for (message, flow), key_exprs in grants.by_kind.items():
            rule_id = f"{sid} {message} {flow}"
            rules.append(
                {
                    "id": rule_id,
                    "messages": [message],
                    "flows": [flow],
                    "permission": "allow",
                    "key_exprs": list(key_exprs),
                }
            )
            ids.append(rule_id)
        subj.append({"id": sid, "cert_common_names": list(cns)})
        policies.append({"id": sid, "rules": ids, "subjects": [sid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subj,
        "policies": policies,
    }


def acl_json5(config: FleetConfig, scenario: Scenario | None = None) -> str:
    """:func:`access_control` as the JSON5 a Zenoh config file takes (``access_control: {...}``),
    one rule, subject and policy per line."""
    acl = access_control(config, scenario)
    lines = [
        "{",
        "  access_control: {",
        f"    enabled: {json.dumps(acl['enabled'])},",
        f"    default_permission: {json.dumps(acl['default_permission'])},",
    ]
    for section in ("rules", "subjects", "policies"):
        lines.append(f"    {section}: [")
        lines += [f"      {json.dumps(item)}," for item in acl[section]]
        lines.append("    ],")
    lines += ["  },", "}"]
    return "\n".join(lines) + "\n"
