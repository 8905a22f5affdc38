"""The ``[security]`` section of a fleet config: mutual TLS and the router's access control.

With the section present, every fleet process is a Zenoh *client* of the router over TLS only
(``tls/`` endpoints), presenting its own certificate; the router (``fleet router``) listens on TLS
only, requires a certificate signed by the fleet CA (mTLS) and applies an access-control list
generated from the fleet config (``fleet.security.acl``) in which each process is known by its
certificate's common name (CN).

Paths are relative to the config file. ``{name}`` in ``cert`` and ``key`` is replaced by the
process's certificate name: ``router``, ``master``, ``robot-<id>`` for robot k's agent, ``sim``
and ``operator`` for the tools (status, echo, drive, estop, record, view). The environment
variable ``FLEET_CERT_NAME`` overrides that name (e.g. ``FLEET_CERT_NAME=alice fleet estop``);
a ``cert`` without ``{name}`` is used by every process that reads the file (one file per laptop).

A certificate name fits one role only (:func:`role_of_name`, :func:`name_fault`): the rule that
``fleet keys issue`` applies, that the name lists here follow, and by which the router's gateway
checks a client's role (its OU) against its name (CN).

This module imports nothing from ``fleet.schemas.config`` (which imports it).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

from fleet.schemas.errors import SchemaError

__all__ = [
    "CERT_NAME_ENV",
    "CERT_ROLES",
    "SecurityConfig",
    "TlsFiles",
    "name_fault",
    "role_of_name",
    "tls_endpoint",
]

CERT_NAME_ENV = "FLEET_CERT_NAME"
CERT_ROLES = ("router", "master", "robot", "operator", "sim")
_CN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,62}$")
_ROBOT_CN = re.compile(r"^robot-[1-9][0-9]{0,4}$")
# Names of the roles that are not people's: NAME or NAME-<suffix>. Operators may take any other
# name, but none that starts like these (in any case) or robot-: a name is read as its role.
_SUFFIXED = ("master", "router", "sim")
_RESERVED = re.compile(r"^(robot-|master|router|sim)", re.IGNORECASE)
_RULES = {
    "robot": "robot-<id> (id 1-99999, e.g. robot-1)",
    "master": "master or master-<suffix>",
    "router": "router or router-<suffix>",
    "sim": "sim or sim-<suffix>",
    "operator": "any name not reserved for the other roles (robot-*, master*, router*, sim*, ca)",
}


def role_of_name(name: str) -> str | None:
    """The one role whose certificates may carry the common name ``name`` (None: no role may).

    ``robot-<id>`` is a robot's; ``master``/``router``/``sim``, alone or with ``-<suffix>``, are
    those roles'; any other valid name is an operator's unless it is reserved (starts with
    ``robot-``, ``master``, ``router`` or ``sim`` in any case, or is ``ca``).
    """
    if not _CN.match(name) or name == "ca":
        return None
    if _ROBOT_CN.match(name):
        return "robot"
    for role in _SUFFIXED:
        if name == role or (name.startswith(f"{role}-") and len(name) > len(role) + 1):
            return role
    return None if _RESERVED.match(name) else "operator"


def name_fault(role: str, name: str) -> str | None:
    """Why ``name`` cannot be the common name of a ``role`` certificate, in one line; None if it
    can. The one rule for ``fleet keys issue`` and the ``[security]`` name lists."""
    if role not in _RULES:
        return f"unknown role {role!r}; roles: {', '.join(CERT_ROLES)}"
    if not _CN.match(name) or name == "ca":
        return f"bad certificate name {name!r}: 1-63 letters, digits, '_', '.', '-', not 'ca'"
    if role_of_name(name) != role:
        return f"a certificate of role {role} is named {_RULES[role]}, not {name!r}"
    return None


class _Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class TlsFiles(_Strict):
    """PEM files (absolute paths) of one process: the fleet CA, its certificate and its key.

    ``verify_name``: a client checks that the router's certificate names the host it connects
    to (``fleet keys issue DIR router NAME --hosts ADDRESS,...``).
    """

    ca: str
    cert: str
    key: str
    verify_name: bool = True


class SecurityConfig(_Strict):
    """``[security]``: where the certificates are, and who is who in the access-control list.

    Attributes:
        ca: the fleet CA certificate (``fleet keys init``).
        cert: this process's certificate; ``{name}`` becomes its certificate name.
        key: its private key; ``{name}`` likewise.
        verify_name: clients check the router certificate's host names.
        master: CNs allowed to act as the master (publish every robot's cmd_vel and goal).
        operators: CNs of operators: teleop, e-stop release, and reading everything.
        sims: CNs allowed to publish the simulator's ground truth.
        crl: the fleet's certificate revocation list (``fleet keys revoke``), which the router
            enforces; absent, it warns that revocation is off and loads the file once it appears.

    Every name in ``master``, ``operators`` and ``sims`` fits its role (:func:`name_fault`).
    """

    ca: str = "certs/ca.crt"
    cert: str = "certs/{name}.crt"
    key: str = "certs/{name}.key"
    verify_name: bool = True
    master: tuple[str, ...] = ("master",)
    operators: tuple[str, ...] = ("operator",)
    sims: tuple[str, ...] = ("sim",)
    crl: str = "certs/ca.crl"

    @field_validator("master", "operators", "sims")
    @classmethod
    def _names(cls, value: tuple[str, ...], info: ValidationInfo) -> tuple[str, ...]:
        role = {"master": "master", "operators": "operator", "sims": "sim"}[str(info.field_name)]
        for cn in value:
            fault = name_fault(role, cn)
            if fault is not None:
                raise ValueError(fault)
        return value

    def crl_path(self, base_dir: Path) -> Path:
        """The CRL file, resolved against ``base_dir`` (the config file's folder); it may be
        absent."""
        return _resolved(self.crl, base_dir)

    def files(self, name: str, base_dir: Path) -> TlsFiles:
        """The TLS files of the process whose certificate name is ``name`` (or
        ``$FLEET_CERT_NAME``), resolved against ``base_dir`` (the config file's folder).

        Raises:
            SchemaError: a file does not exist.
        """
        name = os.environ.get(CERT_NAME_ENV) or name
        out = {}
        for field, template in (("ca", self.ca), ("cert", self.cert), ("key", self.key)):
            path = _resolved(template.replace("{name}", name), base_dir)
            if not path.is_file():
                hint = (
                    "fleet keys init DIR" if field == "ca" else f"fleet keys issue DIR ROLE {name}"
                )
                raise SchemaError(
                    f"[security] {field}: {path} does not exist (make it with `{hint}`)"
                )
            out[field] = str(path.resolve())
        return TlsFiles(verify_name=self.verify_name, **out)


def _resolved(path_text: str, base_dir: Path) -> Path:
    """``path_text`` (``~`` expanded) as is if absolute, else under ``base_dir``."""
    path = Path(path_text).expanduser()
    return path if path.is_absolute() else Path(base_dir) / path


def tls_endpoint(endpoint: str) -> str:
    """``tcp/HOST:PORT`` as ``tls/HOST:PORT``; a ``tls/`` endpoint as is.

    Raises:
        SchemaError: any other protocol (plain links are refused once [security] is on).
    """
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise SchemaError(f"with [security], Zenoh endpoints are tls/HOST:PORT, not {endpoint!r}")
    return f"tls/{rest}"
