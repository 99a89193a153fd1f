"""Every payload named after a Foxglove well-known type validates against Foxglove's published schema.

Foxglove's schemas list no required fields, so the test also requires every property they define
(recursively): a payload missing e.g. `lifetime` would still open but draw wrongly.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import jsonschema
import pytest
from service_samples import HDR, sample_messages

from service import messages as m

SCHEMA_DIR = Path(__file__).parent / "foxglove_schemas"


def _foxglove_schema(name: str, every_property_required: bool) -> dict:
    schema = json.loads((SCHEMA_DIR / f"{name.removeprefix('foxglove.')}.json").read_text())
    assert schema["title"] == name
    if every_property_required:
        schema = copy.deepcopy(schema)
        stack = [schema]
        while stack:
            node = stack.pop()
            if isinstance(node, dict):
                if node.get("type") == "object" and "properties" in node:
                    node["required"] = list(node["properties"])
                stack.extend(node.values())
            elif isinstance(node, list):
                stack.extend(node)
    return schema


def _emitted() -> list[m.Message]:
    out = [x for x in sample_messages() if x.FOXGLOVE]
    out.append(m.TargetGraphMsg(**HDR, graph={}))  # an empty graph: no targets, no edges
    out.append(m.TargetGraphMsg(**HDR, graph={}, target_poses=((1, 0.0, 0.0, 0.0),), edges=((1, 5),)))
    return out


def test_every_foxglove_type_emitted_has_a_vendored_schema():
    names = {cls.FOXGLOVE for cls in m.MESSAGE_TYPES if cls.FOXGLOVE}
    assert names == {x.FOXGLOVE for x in _emitted()}
    for name in names:
        assert (SCHEMA_DIR / f"{name.removeprefix('foxglove.')}.json").is_file(), name


@pytest.mark.parametrize("strict", [False, True], ids=["published", "every-property"])
@pytest.mark.parametrize("msg", _emitted(), ids=lambda x: f"{type(x).__name__}-{x.FOXGLOVE}")
def test_payload_conforms_to_foxglove_schema(msg, strict):
    payload = json.loads(m.encode(msg))
    validator = jsonschema.Draft202012Validator(_foxglove_schema(msg.FOXGLOVE, strict))
    errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(payload)]
    assert not errors, errors


def test_a_nonconforming_payload_is_caught():
    payload = json.loads(m.encode(next(x for x in sample_messages() if isinstance(x, m.PoseEstimate))))
    payload["pose"]["orientation"]["w"] = "one"
    del payload["timestamp"]["nsec"]
    validator = jsonschema.Draft202012Validator(_foxglove_schema("foxglove.PoseInFrame", True))
    assert {tuple(e.absolute_path) for e in validator.iter_errors(payload)} == {("pose", "orientation", "w"),
                                                                                ("timestamp",)}


@pytest.mark.parametrize("msg", sample_messages(), ids=lambda x: type(x).__name__)
def test_payload_conforms_to_its_own_channel_schema(msg):
    errors = [e.message for e in jsonschema.Draft202012Validator(m.json_schema(type(msg))).iter_errors(
        json.loads(m.encode(msg)))]
    assert not errors, errors
