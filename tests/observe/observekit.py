"""Shared helpers of the observe tests: reading MCAP back, a tiny protobuf reader."""

from __future__ import annotations

import json
from pathlib import Path

from mcap.reader import make_reader

from fleet.observe.tap import Liveliness
from fleet.schemas.messages import MESSAGE_TYPES, Message


def read_mcap(path: Path):
    """(summary, [(schema, channel, message)], metadata {name: dict}, attachments {name: bytes})."""
    with path.open("rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        items = list(reader.iter_messages())
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    return summary, items, metadata, attachments


def model_for(schema_name: str) -> type[Message]:
    """The pydantic model of a recorded JSON schema name."""
    return Liveliness if schema_name == Liveliness.schema_name else MESSAGE_TYPES[schema_name]


def validate_json(schema_data: bytes, data: bytes, schema_name: str) -> None:
    """Validate one JSON message against its recorded JSON Schema (jsonschema if installed) and
    against its pydantic model."""
    body = json.loads(data)
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    if jsonschema is not None:
        jsonschema.validate(body, json.loads(schema_data))
    model_for(schema_name).model_validate(body)


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    for _ in range(10):
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7
    raise ValueError("bad varint")


def pb_fields(buf: bytes) -> list[tuple[int, object]]:
    """(field number, value) of a protobuf message: ints for varints, bytes for length-delimited."""
    out: list[tuple[int, object]] = []
    i = 0
    for _ in range(len(buf) + 1):
        if i >= len(buf):
            break
        tag, i = _varint(buf, i)
        num, wire = tag >> 3, tag & 7
        if wire == 0:
            v, i = _varint(buf, i)
            out.append((num, v))
        elif wire == 2:
            n, i = _varint(buf, i)
            out.append((num, buf[i : i + n]))
            i += n
        elif wire == 1:
            out.append((num, buf[i : i + 8]))
            i += 8
        elif wire == 5:
            out.append((num, buf[i : i + 4]))
            i += 4
        else:
            raise ValueError(f"wire type {wire}")
    return out


def scene_entities(data: bytes) -> dict[str, dict[int, int]]:
    """A foxglove.SceneUpdate's entities: id -> {primitive field number: count}.

    foxglove.SceneUpdate: entities = 2. foxglove.SceneEntity: frame_id = 2, id = 3, arrows = 7,
    cubes = 8, spheres = 9, cylinders = 10, lines = 11, texts = 13.
    """
    out: dict[str, dict[int, int]] = {}
    for num, value in pb_fields(data):
        if num != 2 or not isinstance(value, bytes):
            continue
        fields = pb_fields(value)
        ident = next(v.decode() for n, v in fields if n == 3 and isinstance(v, bytes))
        counts: dict[int, int] = {}
        for n, _v in fields:
            if n >= 7:
                counts[n] = counts.get(n, 0) + 1
        out[ident] = counts
    return out
