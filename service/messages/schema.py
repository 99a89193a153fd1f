"""The JSON Schema of each message type: the MCAP channel schema (encoding `jsonschema`)."""

from __future__ import annotations

import dataclasses
import enum
import typing
from typing import Any

from factors.measurements import NodeKey
from service.messages.enums import ImageFormat
from service.messages.foxglove import FOXGLOVE_SCHEMA_PROPERTIES
from service.messages.types import Message, field_types


def _json_type(name: str, t: Any) -> dict[str, Any]:
    if t is bytes:
        return {"type": "string", "contentEncoding": "base64"}
    if isinstance(t, type) and issubclass(t, enum.Enum):
        return {"type": "string", "enum": [e.value for e in t]}
    if t is NodeKey:
        return {"type": "string", "pattern": "^[xrt][0-9]+$"}
    simple = {float: "number", int: "integer", bool: "boolean", str: "string"}
    if t in simple:
        return {"type": simple[t]}
    if t is dict or name == "measurement":
        return {"type": "object"}
    if typing.get_origin(t) is tuple:
        args = typing.get_args(t)
        inner = args[0] if args else Any
        if typing.get_origin(inner) is tuple:
            return {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}
        return {"type": "array", "items": _json_type(name, inner)}
    return {}


def json_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of `cls` (the MCAP channel schema; Foxglove fields included for its types)."""
    hints = field_types(cls)
    props: dict[str, Any] = {"schema": {"type": "string", "const": cls.SCHEMA}}
    required = ["schema"]
    for f in dataclasses.fields(cls):
        props[f.name] = _json_type(f.name, hints[f.name])
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    if cls.FOXGLOVE:
        props.update(FOXGLOVE_SCHEMA_PROPERTIES[cls.FOXGLOVE])
        if cls.FOXGLOVE == "foxglove.CompressedImage":
            props["format"] = {"type": "string", "enum": [e.value for e in ImageFormat]}
    return {"$id": cls.SCHEMA, "title": cls.FOXGLOVE or cls.SCHEMA, "description": (cls.__doc__ or "").strip(),
            "type": "object", "properties": props, "required": required}


def log_schema_name(cls: type[Message]) -> str:
    """MCAP schema name: the Foxglove well-known type when there is one, else the versioned visnav name."""
    return cls.FOXGLOVE or cls.SCHEMA
