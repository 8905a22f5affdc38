"""The agent's pose file: the robot's world pose, kept on disk so that a restart resumes from it.

One small JSON file per fleet and robot (``<state-dir>/<fleet>-robot<id>.json``), validated by
:class:`PoseRecord` when read. Written atomically: the bytes go to a temporary file beside it,
which is flushed and fsynced, renamed over the old file, and the directory fsynced; a crash at
any point leaves either the old or the new file, never a torn one.

The default directory is ``$FLEET_STATE_DIR``, else ``$XDG_STATE_HOME/fleet``, else
``~/.local/state/fleet``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from pathlib import Path
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fleet.agent.errors import AgentError

__all__ = ["PoseRecord", "default_state_dir", "read_pose", "state_path", "write_pose"]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]")


class PoseRecord(BaseModel):
    """The robot's last world pose (m, m, rad) as its agent knew it.

    ``wall_ns`` is the writer's wall clock (``time.time_ns()``, ns since the epoch) and
    ``seq`` the sample it came from.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    schema_name: ClassVar[str] = "fleet.AgentPose"
    schema_version: ClassVar[int] = 1

    fleet: str
    robot_id: int = Field(ge=1, le=10_000)
    x_m: float
    y_m: float
    theta_rad: float
    wall_ns: int = Field(ge=0)
    seq: int = Field(ge=0)


def default_state_dir() -> Path:
    """``$FLEET_STATE_DIR``, else ``$XDG_STATE_HOME/fleet``, else ``~/.local/state/fleet``."""
    explicit = os.environ.get("FLEET_STATE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "fleet"


def state_path(state_dir: Path, fleet: str, robot_id: int) -> Path:
    """The pose file of ``robot_id`` of ``fleet`` in ``state_dir``."""
    return Path(state_dir) / f"{_SAFE.sub('_', fleet)}-robot{robot_id}.json"


def write_pose(path: Path, record: PoseRecord) -> None:
    """Write ``record`` to ``path`` atomically (temporary file, fsync, rename, fsync dir).

    Raises:
        AgentError: the directory cannot be made or the file cannot be written.
    """
    body = {"schema": record.schema_name, "version": record.schema_version}
    body.update(record.model_dump(mode="json"))
    data = json.dumps(body, separators=(",", ":")).encode("utf-8")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise AgentError(f"cannot write pose file {path}: {exc}") from None


def read_pose(path: Path, fleet: str, robot_id: int) -> PoseRecord | None:
    """The record in ``path``, None when there is no file.

    Raises:
        AgentError: the file cannot be read, is not a valid pose record, or belongs to
            another fleet or robot.
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise AgentError(f"cannot read pose file {path}: {exc}") from None
    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise AgentError(f"pose file {path} is not JSON: {exc}") from None
    if not isinstance(obj, dict) or obj.pop("schema", None) != PoseRecord.schema_name:
        raise AgentError(f"pose file {path} is not a {PoseRecord.schema_name} record")
    if obj.pop("version", None) != PoseRecord.schema_version:
        raise AgentError(f"pose file {path}: version is not {PoseRecord.schema_version}")
    try:
        record = PoseRecord.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise AgentError(f"pose file {path}: field {where}: {first.get('msg')}") from None
    if record.fleet != fleet or record.robot_id != robot_id:
        raise AgentError(
            f"pose file {path} is robot {record.robot_id} of fleet {record.fleet!r}, "
            f"not robot {robot_id} of {fleet!r}"
        )
    return record
