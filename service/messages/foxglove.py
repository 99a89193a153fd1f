"""The Foxglove well-known-type fields visnav payloads carry beside their own (ignored on decode).

Foxglove recognises a `jsonschema` channel by its schema *name*, so a payload named e.g.
`foxglove.PoseInFrame` needs that type's fields: these builders produce them, and
`FOXGLOVE_SCHEMA_PROPERTIES` describes them in the MCAP channel schema. Conformance with the
published schemas is tested (`tests/service/test_foxglove_conformance.py`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

REFERENCE_FRAME = "ref"
"""Foxglove frame id of the reference frame (the reference pose R0 is its origin, seed slide 30)."""

WORLD_FRAME = "world"
"""Foxglove frame id of the simulator's world frame (truth poses)."""


def fox_time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def fox_pose(x: float, y: float, theta: float) -> dict[str, Any]:
    """A planar pose as a `foxglove.Pose` (z = 0, rotation about z)."""
    return {"position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def compressed_image(stamp_ns: int, frame_id: str) -> dict[str, Any]:
    """`foxglove.CompressedImage` fields beyond `data` and `format`, which the visnav fields already are."""
    return {"timestamp": fox_time(stamp_ns), "frame_id": frame_id}


def pose_in_frame(stamp_ns: int, frame_id: str, x: float, y: float, theta: float) -> dict[str, Any]:
    return {"timestamp": fox_time(stamp_ns), "frame_id": frame_id, "pose": fox_pose(x, y, theta)}


def camera_calibration(stamp_ns: int, frame_id: str, width_px: int, height_px: int, fx: float, fy: float,
                       cx: float, cy: float, dist_coeffs: Sequence[float]) -> dict[str, Any]:
    """A pinhole camera with plumb-bob distortion as `foxglove.CameraCalibration` (row-major K, R, P)."""
    return {"timestamp": fox_time(stamp_ns), "frame_id": frame_id, "width": width_px,
            "height": height_px, "distortion_model": "plumb_bob", "D": list(dist_coeffs),
            "K": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
            "P": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}


def target_graph_scene(stamp_ns: int, target_poses: Sequence[Sequence[float]],
                       edges: Iterable[Sequence[float]]) -> dict[str, Any]:
    """The target graph as a `foxglove.SceneUpdate`: one entity with an arrow and a label per target
    (rows (target_id, x_m, y_m, theta_rad)) and a line per edge between two drawn targets."""
    poses = {int(r[0]): r for r in target_poses}
    stamp = fox_time(stamp_ns)
    arrows = [{"pose": fox_pose(x, y, th), "shaft_length": 0.25, "shaft_diameter": 0.03,
               "head_length": 0.08, "head_diameter": 0.08, "color": {"r": 0.1, "g": 0.6, "b": 1.0, "a": 1.0}}
              for _, x, y, th in target_poses]
    texts = [{"pose": fox_pose(x, y + 0.1, 0.0), "billboard": True, "font_size": 14.0, "scale_invariant": True,
              "color": {"r": 1, "g": 1, "b": 1, "a": 1}, "text": f"T{int(i)}"} for i, x, y, _ in target_poses]
    points = []
    for a, b in edges:
        if int(a) in poses and int(b) in poses:
            pa, pb = poses[int(a)], poses[int(b)]
            points += [{"x": pa[1], "y": pa[2], "z": 0.0}, {"x": pb[1], "y": pb[2], "z": 0.0}]
    lines = [{"type": 2, "pose": fox_pose(0, 0, 0), "thickness": 0.02, "scale_invariant": False,
              "points": points, "color": {"r": 1.0, "g": 0.8, "b": 0.1, "a": 1.0}, "colors": [], "indices": []}]
    entity = {"timestamp": stamp, "frame_id": REFERENCE_FRAME, "id": "target_graph",
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
              "arrows": arrows, "cubes": [], "spheres": [], "cylinders": [], "lines": lines,
              "triangles": [], "texts": texts, "models": []}
    return {"deletions": [], "entities": [entity]}


_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
FOXGLOVE_SCHEMA_PROPERTIES: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {"timestamp": _TIME, "frame_id": {"type": "string"}},
    "foxglove.PoseInFrame": {"timestamp": _TIME, "frame_id": {"type": "string"},
                             "pose": {"type": "object", "properties": {"position": _VEC, "orientation": _QUAT}}},
    "foxglove.CameraCalibration": {"timestamp": _TIME, "frame_id": {"type": "string"},
                                   "width": {"type": "integer"}, "height": {"type": "integer"},
                                   "distortion_model": {"type": "string"},
                                   **{k: {"type": "array", "items": {"type": "number"}} for k in "DKRP"}},
    "foxglove.SceneUpdate": {"deletions": {"type": "array", "items": {"type": "object"}},
                             "entities": {"type": "array", "items": {"type": "object"}}},
}
"""JSON Schema properties of the Foxglove fields, merged into the channel schema of the visnav types that carry them."""
