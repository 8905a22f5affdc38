"""Small JSON records in a state directory, and the odometry calibration record.

A record is a frozen pydantic model with ``fleet`` and ``robot_id`` fields and class variables
``schema_name`` / ``schema_version``; on disk it is one JSON object carrying ``schema`` and
``version`` beside the fields. :func:`write_record` writes atomically (temporary file beside it,
flushed and fsynced, renamed over the old file, the directory fsynced: a crash leaves the old
or the new file, never a torn one); :func:`read_record` validates and names the file, field
and reason of anything wrong. :class:`SlotWriter` rewrites one record many times a second in
place, without a new file each time (two alternating fixed-size slots, each with a write counter
and a CRC: a crash or power loss tears at most the slot being written, and the reader takes the
newest intact one); :func:`read_record` reads both layouts. The agent's pose and e-stop latch files
(``fleet.agent.statefile``) and the calibration record below are such records, so both the
agent and ``fleet calibrate`` (an operator tool, which imports no agent code) use them.

The default directory is ``$FLEET_STATE_DIR``, else ``$XDG_STATE_HOME/fleet``, else
``~/.local/state/fleet``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import zlib
from pathlib import Path
from typing import ClassVar, Literal, Protocol, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from fleet.schemas.errors import SchemaError

__all__ = [
    "CalibrationRecord",
    "SlotWriter",
    "calibration_path",
    "default_state_dir",
    "read_record",
    "robot_file",
    "write_record",
]

_SAFE = re.compile(r"[^A-Za-z0-9_.-]")
# One slot of a slot file: "<counter, 16 hex> <crc32 of counter and JSON, 8 hex> <JSON>",
# padded with spaces and ended by a newline (so ``cat`` shows two records). 4096 bytes: a page
# and a 4Kn sector each, so a write torn by a power loss tears one slot, never both.
_SLOT_BYTES = 4096
_SLOT_HEAD = 26


class _Record(Protocol):
    schema_name: ClassVar[str]
    schema_version: ClassVar[int]
    fleet: str
    robot_id: int

    def model_dump(self, *, mode: str) -> dict[str, object]: ...


R = TypeVar("R", bound=BaseModel)


def default_state_dir() -> Path:
    """``$FLEET_STATE_DIR``, else ``$XDG_STATE_HOME/fleet``, else ``~/.local/state/fleet``."""
    explicit = os.environ.get("FLEET_STATE_DIR")
    if explicit:
        return Path(explicit)
    xdg = os.environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "fleet"


def robot_file(state_dir: Path, fleet: str, robot_id: int, suffix: str = "") -> Path:
    """``<state_dir>/<fleet>-robot<id><suffix>.json``, the fleet name made safe for a path."""
    return Path(state_dir) / f"{_SAFE.sub('_', fleet)}-robot{robot_id}{suffix}.json"


def write_record(path: Path, record: _Record, what: str, *, sync: bool = True) -> None:
    """Write ``record`` to ``path`` atomically; ``what`` names the file in errors.

    ``sync`` False skips both fsyncs: the rename is still atomic for every process (a crashed
    writer leaves the old or the new file), but after a power loss the file may be the older
    one or empty (unreadable, so unused), never a torn record.

    Raises:
        SchemaError: the directory cannot be made or the file cannot be written.
    """
    _replace(path, _json(record), what, sync=sync)


def _json(record: _Record) -> bytes:
    body: dict[str, object] = {"schema": record.schema_name, "version": record.schema_version}
    body.update(record.model_dump(mode="json"))
    return json.dumps(body, separators=(",", ":")).encode("utf-8")


def _replace(path: Path, data: bytes, what: str, *, sync: bool) -> None:
    """``data`` to ``path`` through a temporary file renamed over it (see :func:`write_record`).

    Raises:
        SchemaError: the directory cannot be made or the file cannot be written.
    """
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            os.write(fd, data)
            if sync:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        if not sync:
            return
        dir_fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise SchemaError(f"cannot write {what} {path}: {exc}") from None


def _slot(data: bytes, counter: int, path: Path, what: str) -> bytes:
    """One slot holding the record's JSON ``data``, written as the ``counter``-th.

    Raises:
        SchemaError: the record does not fit a slot.
    """
    head = b"%016x" % counter
    line = head + b" %08x " % zlib.crc32(data, zlib.crc32(head)) + data
    if len(line) >= _SLOT_BYTES:
        raise SchemaError(
            f"cannot write {what} {path}: a record of {len(data)} bytes does not fit its "
            f"{_SLOT_BYTES}-byte slot"
        )
    return line.ljust(_SLOT_BYTES - 1) + b"\n"


class SlotWriter:
    """Rewrites one record file in place, many times a second: each write is one ``pwrite`` of
    a slot, alternating between the file's two, and :meth:`sync` makes the writes durable.

    The first write lays the file out anew (both slots, through a renamed temporary file and
    fsynced, as :func:`write_record`), so whatever was there before is gone. Then a crashed
    writer leaves the newest slot it finished (a write that did not finish tears only its own
    slot, whose CRC then fails), and a power loss the newest one synced. A failed write or
    fsync closes the file, so the next write lays it out anew (a failed fsync may have lost
    writes the kernel will not report again). One writer at a time.

    Args:
        path: the file.
        what: names the file in errors.
    """

    def __init__(self, path: Path, what: str) -> None:
        self.path = path
        self._what = what
        self._fd: int | None = None
        self._counter = 0

    def write(self, record: _Record) -> bool:
        """Write ``record`` into the older slot; True when this write laid the file out anew
        (and so is durable already).

        Raises:
            SchemaError: the record does not fit, or the file cannot be written.
        """
        data = _json(record)
        if self._fd is None:
            fresh = _slot(data, 0, self.path, self._what) + _slot(data, 1, self.path, self._what)
            _replace(self.path, fresh, self._what, sync=True)
            try:
                self._fd = os.open(self.path, os.O_WRONLY)
            except OSError as exc:
                raise SchemaError(f"cannot write {self._what} {self.path}: {exc}") from None
            self._counter = 1
            return True
        counter = self._counter + 1
        line = _slot(data, counter, self.path, self._what)
        try:
            os.pwrite(self._fd, line, (counter % 2) * _SLOT_BYTES)
        except OSError as exc:
            self.close()
            raise SchemaError(f"cannot write {self._what} {self.path}: {exc}") from None
        self._counter = counter
        return False

    def sync_handle(self) -> int | None:
        """A duplicate of the file's descriptor for :meth:`sync_fd` on another thread (the
        caller closes it), None before the first write."""
        return None if self._fd is None else os.dup(self._fd)

    def sync_fd(self, fd: int) -> None:
        """Make the writes made through ``fd`` (from :meth:`sync_handle`) durable and close it.

        Raises:
            SchemaError: the fsync failed.
        """
        try:
            os.fdatasync(fd)
        except OSError as exc:
            raise SchemaError(f"cannot sync {self._what} {self.path}: {exc}") from None
        finally:
            with contextlib.suppress(OSError):
                os.close(fd)

    def sync(self) -> None:
        """Make the writes so far durable (fsync); nothing before the first write.

        Raises:
            SchemaError: the fsync failed.
        """
        if self._fd is None:
            return
        try:
            os.fdatasync(self._fd)
        except OSError as exc:
            self.close()
            raise SchemaError(f"cannot sync {self._what} {self.path}: {exc}") from None

    def close(self) -> None:
        """Close the file (the next write lays it out anew)."""
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None


def _newest_slot(raw: bytes, path: Path, what: str) -> str:
    """The JSON of the newest intact slot of a slot file's bytes ``raw``.

    Raises:
        SchemaError: no slot is intact; the message says why of each.
    """
    best: tuple[int, bytes] | None = None
    why = []
    for k in (0, 1):
        line = raw[k * _SLOT_BYTES : (k + 1) * _SLOT_BYTES].rstrip()
        head, data = line[:_SLOT_HEAD], line[_SLOT_HEAD:]
        try:
            counter, crc = int(head[:16], 16), int(head[17:25], 16)
        except ValueError:
            why.append(f"slot {k}: no counter and CRC")
            continue
        if zlib.crc32(data, zlib.crc32(head[:16])) != crc:
            why.append(f"slot {k}: CRC mismatch (a torn write)")
            continue
        if best is None or counter > best[0]:
            best = (counter, data)
    if best is None:
        raise SchemaError(f"{what} {path}: no intact slot ({'; '.join(why)})")
    try:
        return best[1].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SchemaError(f"{what} {path} is not UTF-8: {exc}") from None


def _is_slot_file(raw: bytes) -> bool:
    """Two slots' size, and either slot's head (the other may be torn)."""
    if len(raw) != 2 * _SLOT_BYTES:
        return False
    return any(
        raw[k + 16 : k + 17] == b" " and raw[k + 25 : k + 26] == b" " for k in (0, _SLOT_BYTES)
    )


def read_record(path: Path, model: type[R], fleet: str, robot_id: int, what: str) -> R | None:
    """The ``model`` record in ``path``, None when there is no file.

    Raises:
        SchemaError: the file cannot be read, is not a valid record of ``model``, or belongs
            to another fleet or robot; the message names the file, the field and the reason.
    """
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise SchemaError(f"cannot read {what} {path}: {exc}") from None
    if _is_slot_file(raw):
        text = _newest_slot(raw, path, what)
    else:
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SchemaError(f"{what} {path} is not UTF-8: {exc}") from None
    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise SchemaError(f"{what} {path} is not JSON: {exc}") from None
    schema_name = getattr(model, "schema_name", "")
    schema_version = getattr(model, "schema_version", 0)
    if not isinstance(obj, dict) or obj.pop("schema", None) != schema_name:
        raise SchemaError(f"{what} {path} is not a {schema_name} record")
    if obj.pop("version", None) != schema_version:
        raise SchemaError(f"{what} {path}: version is not {schema_version}")
    try:
        record = model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "<root>"
        raise SchemaError(f"{what} {path}: field {where}: {first.get('msg')}") from None
    owner = (getattr(record, "fleet", None), getattr(record, "robot_id", None))
    if owner != (fleet, robot_id):
        raise SchemaError(
            f"{what} {path} is robot {owner[1]} of fleet {owner[0]!r}, "
            f"not robot {robot_id} of {fleet!r}"
        )
    return record


class CalibrationRecord(BaseModel):
    """A robot's odometry calibration (``fleet calibrate``), which its agent applies at start.

    ``left`` / ``right``: true distance per metre odometry counts for each wheel; ``wheelbase``:
    true wheelbase per nominal metre; ``wheelbase_m`` the nominal wheelbase (m) the factors were
    estimated with. ``method``: "umbmark" (operator-measured end positions) or "localization"
    (every stop measured by the localization stream); ``side_m`` and ``runs`` the squares
    driven (runs per direction); ``wall_ns`` when (``time.time_ns()``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
    schema_name: ClassVar[str] = "fleet.OdometryCalibration"
    schema_version: ClassVar[int] = 1

    fleet: str
    robot_id: int = Field(ge=1, le=10_000)
    left: float = Field(gt=0.5, lt=1.5)
    right: float = Field(gt=0.5, lt=1.5)
    wheelbase: float = Field(gt=0.5, lt=1.5)
    wheelbase_m: float = Field(gt=0.0, le=2.0)
    model: str = ""
    method: Literal["umbmark", "localization"]
    side_m: float = Field(gt=0.0, le=20.0)
    runs: int = Field(ge=1, le=100)
    wall_ns: int = Field(ge=0)


def calibration_path(state_dir: Path, fleet: str, robot_id: int) -> Path:
    """The calibration record of ``robot_id`` of ``fleet`` in ``state_dir``."""
    return robot_file(state_dir, fleet, robot_id, "-odometry")
