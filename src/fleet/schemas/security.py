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

This module imports nothing from ``fleet.schemas.config`` (which imports it).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from pydantic import BaseModel, ConfigDict, field_validator

from fleet.schemas.errors import SchemaError

__all__ = ["CERT_NAME_ENV", "SecurityConfig", "TlsFiles", "tls_endpoint"]

CERT_NAME_ENV = "FLEET_CERT_NAME"
_CN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,62}$"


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
    """

    ca: str = "certs/ca.crt"
    cert: str = "certs/{name}.crt"
    key: str = "certs/{name}.key"
    verify_name: bool = True
    master: tuple[str, ...] = ("master",)
    operators: tuple[str, ...] = ("operator",)
    sims: tuple[str, ...] = ("sim",)

    @field_validator("master", "operators", "sims")
    @classmethod
    def _names(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        for cn in value:
            if not re.match(_CN, cn):
                raise ValueError(f"bad certificate name {cn!r}")
            if re.match(r"^robot-[0-9]+$", cn):
                raise ValueError(f"{cn!r} is a robot's certificate name")
        return value

    def files(self, name: str, base_dir: Path) -> TlsFiles:
        """The TLS files of the process whose certificate name is ``name`` (or
        ``$FLEET_CERT_NAME``), resolved against ``base_dir`` (the config file's folder).

        Raises:
            SchemaError: a file does not exist.
        """
        name = os.environ.get(CERT_NAME_ENV) or name
        out = {}
        for field, template in (("ca", self.ca), ("cert", self.cert), ("key", self.key)):
            path = Path(template.replace("{name}", name)).expanduser()
            if not path.is_absolute():
                path = Path(base_dir) / path
            if not path.is_file():
                hint = (
                    "fleet keys init DIR" if field == "ca" else f"fleet keys issue DIR ROLE {name}"
                )
                raise SchemaError(
                    f"[security] {field}: {path} does not exist (make it with `{hint}`)"
                )
            out[field] = str(path.resolve())
        return TlsFiles(verify_name=self.verify_name, **out)


def tls_endpoint(endpoint: str) -> str:
    """``tcp/HOST:PORT`` as ``tls/HOST:PORT``; a ``tls/`` endpoint as is.

    Raises:
        SchemaError: any other protocol (plain links are refused once [security] is on).
    """
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise SchemaError(f"with [security], Zenoh endpoints are tls/HOST:PORT, not {endpoint!r}")
    return f"tls/{rest}"
