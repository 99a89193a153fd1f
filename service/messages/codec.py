"""Messages <-> payload bytes: compact UTF-8 JSON, the same bytes on the wire and in the log.

`encode` writes the schema name, every dataclass field (bytes base64, enums by value, node keys as
strings, measurements as tagged objects) and then the Foxglove fields. `decode` validates: size
limit, JSON, schema name, field types, finite numbers, then the message's own checks and the robot
id. Python's `json` is kept over msgspec: msgspec formats some floats differently (3e-05 ->
0.00003), so its bytes are not the log format (docs/decisions/0023-json-codec-not-msgspec.md).
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import json
import typing
from typing import Any

import numpy as np

from factors.measurements import Measurement, MeasurementError, NodeKey
from service.messages.measurement_wire import measurement_from_dict, measurement_to_dict
from service.messages.types import BY_SCHEMA, Message, field_types
from service.messages.validate import MessageError, check_finite, raise_type

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
"""Largest payload `decode` accepts (a 640x480 PNG is ~0.3 MB; 16 MB leaves room for 4K images)."""


def _field_to_json(v: Any) -> Any:
    if isinstance(v, bytes):
        return base64.b64encode(v).decode("ascii")
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, NodeKey):
        return str(v)
    if isinstance(v, tuple):
        return [_field_to_json(x) for x in v]
    if dataclasses.is_dataclass(v):
        return measurement_to_dict(v)  # type: ignore[arg-type]
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def to_json_dict(msg: Message) -> dict[str, Any]:
    out: dict[str, Any] = {"schema": msg.SCHEMA}
    for f in dataclasses.fields(msg):
        out[f.name] = _field_to_json(getattr(msg, f.name))
    out.update(msg.foxglove_fields())
    return out


def encode(msg: Message) -> bytes:
    """The payload of `msg` on the wire and in the log: compact UTF-8 JSON, NaN refused."""
    try:
        return json.dumps(to_json_dict(msg), separators=(",", ":"), allow_nan=False).encode()
    except ValueError as e:
        raise MessageError("non_finite", f"{type(msg).__name__}: {e}") from None


def _field_from_json(cls: type, name: str, t: Any, v: Any) -> Any:
    if t is bytes:
        if not isinstance(v, str):
            raise_type(name, v, "base64 string")
        try:
            return base64.b64decode(v, validate=True)
        except (ValueError, TypeError):
            raise MessageError("bad_field", f"{name} is not valid base64") from None
    if isinstance(t, type) and issubclass(t, enum.Enum):
        try:
            return t(v)
        except ValueError:
            raise MessageError("bad_field", f"{name}={v!r} is not one of {[e.value for e in t]}") from None
    if t is NodeKey:
        if not isinstance(v, str):
            raise_type(name, v, "node key string")
        try:
            return NodeKey.parse(v)
        except MeasurementError as e:
            raise MessageError("bad_field", str(e)) from None
    if t is Measurement or name == "measurement":
        return measurement_from_dict(v)
    if t is float:
        check_finite(name, v)
        return float(v)
    for simple, expected in ((int, "integer"), (bool, "boolean"), (str, "string"), (dict, "object")):
        if t is simple:
            if not isinstance(v, simple) or (simple is int and isinstance(v, bool)):
                raise_type(name, v, expected)
            return v
    if typing.get_origin(t) is tuple:
        if not isinstance(v, list):
            raise_type(name, v, "array")
        return tuple(tuple(x) if isinstance(x, list) else x for x in v)
    raise MessageError("bad_field", f"{cls.__name__}.{name}: unsupported field type {t}")


def decode(payload: bytes | bytearray | memoryview, cls: type[Message] | None = None,
           robot_id: str | None = None) -> Message:
    """Payload -> validated message. `cls`: the type the topic carries (None: any, by schema name);
    `robot_id`: the robot this node serves (None: any). Raises `MessageError` with a reason category."""
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError("too_large", f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        d = json.loads(bytes(payload))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise MessageError("not_json", str(e)[:200]) from None
    if not isinstance(d, dict):
        raise MessageError("not_json", f"payload is a JSON {type(d).__name__}, not an object")
    schema = d.get("schema")
    if cls is None:
        cls = BY_SCHEMA.get(schema)  # type: ignore[arg-type]
        if cls is None:
            raise MessageError("wrong_schema", f"unknown schema {schema!r}")
    elif schema != cls.SCHEMA:
        raise MessageError("wrong_schema", f"expected {cls.SCHEMA}, got {schema!r}")
    hints = field_types(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise MessageError("bad_field", f"{cls.SCHEMA} lacks field {f.name!r}")
        kwargs[f.name] = _field_from_json(cls, f.name, hints[f.name], d[f.name])
    try:
        msg = cls(**kwargs)
    except MessageError:
        raise
    except (TypeError, ValueError) as e:
        raise MessageError("bad_field", f"{cls.SCHEMA}: {e}") from None
    if robot_id is not None and msg.robot_id != robot_id:
        raise MessageError("unknown_robot", f"robot_id {msg.robot_id!r}, this node serves {robot_id!r}")
    return msg
