"""Foxglove messages visnav builds itself (not bus messages): the room map as a `foxglove.Grid`, walls,
the robot, planned paths as `foxglove.SceneUpdate`, and the pose sigmas for a Plot panel.

All are plain JSON dicts in Foxglove's JSON encoding (bytes base64 in `data`), written to the MCAP
log and published on the live server under the schemas shipped in `service/live/schemas/` (copied
unchanged from Foxglove's published JSON schemas, MIT licence). Frames: `ref` is the reference frame
of the estimates (`service.messages.REFERENCE_FRAME`), metres.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np

from service.messages import REFERENCE_FRAME
from visnav.errors import VisnavError

GRID_SCHEMA = "foxglove.Grid"
SCENE_SCHEMA = "foxglove.SceneUpdate"
SIGMA_SCHEMA = "visnav.PoseSigma.v1"
TRANSFORM_SCHEMA = "foxglove.FrameTransform"

UINT8, FLOAT32 = 1, 7
"""foxglove.NumericType values used by the grid fields."""
GRID_FIELDS = (("occupancy", UINT8), ("free", UINT8), ("coverage", FLOAT32))
"""Per cell: occupancy 1 = wall/obstacle evidence, free 1 = the robot's centre can be there, coverage =
fraction of headings covered Yes (0 where unknown or not free)."""
_CELL_DTYPE = np.dtype([("occupancy", "u1"), ("free", "u1"), ("coverage", "<f4")])
CELL_STRIDE = _CELL_DTYPE.itemsize

SIGMA_JSON_SCHEMA = {
    "title": SIGMA_SCHEMA, "type": "object",
    "description": "1-sigma of the newest robot pose estimate (square roots of the covariance diagonal).",
    "properties": {"timestamp": {"type": "object", "properties": {"sec": {"type": "integer"},
                                                                    "nsec": {"type": "integer"}}},
                   "key": {"type": "string"}, "sigma_x_m": {"type": "number"}, "sigma_y_m": {"type": "number"},
                   "sigma_theta_deg": {"type": "number"}},
}


class GridError(VisnavError, ValueError):
    """A foxglove.Grid message is malformed (cell count, strides or fields do not agree)."""


@cache
def foxglove_schema(name: str) -> dict[str, Any]:
    """The shipped JSON schema of a Foxglove type, e.g. 'foxglove.Grid'."""
    short = name.removeprefix("foxglove.")
    return json.loads(resources.files("service.live").joinpath(f"schemas/{short}.json").read_text())


def schema_bytes(name: str) -> bytes:
    """Schema data for an MCAP channel / live channel of `name`."""
    if name == SIGMA_SCHEMA:
        return json.dumps(SIGMA_JSON_SCHEMA).encode()
    return json.dumps(foxglove_schema(name)).encode()


def fox_time(stamp_ns: int) -> dict[str, int]:
    return {"sec": int(stamp_ns) // 1_000_000_000, "nsec": int(stamp_ns) % 1_000_000_000}


def fox_pose(x: float, y: float, theta: float, z: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": float(x), "y": float(y), "z": float(z)},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


# ------------------------------------------------------------------ grid
def grid_message(room: Any, coverage_xy: np.ndarray | None, stamp_ns: int,
                 frame_id: str = REFERENCE_FRAME) -> dict[str, Any]:
    """The room map (`service.mission.roommap.RoomMap`: `free`, `occupied` (nx, ny) along x, y) and the
    coverage (same shape, NaN off the free space) as one `foxglove.Grid`, row-major over y."""
    free = np.asarray(room.free, bool)
    nx, ny = free.shape
    cells = np.zeros((ny, nx), _CELL_DTYPE)  # rows are y, columns x (Foxglove: y-major)
    cells["occupancy"] = np.asarray(room.occupied, bool).T
    cells["free"] = free.T
    if coverage_xy is not None:
        cov = np.asarray(coverage_xy, float)
        if cov.shape != free.shape:
            raise GridError(f"coverage {cov.shape} and room map {free.shape} differ")
        cells["coverage"] = np.nan_to_num(cov.T, nan=0.0)
    return {
        "timestamp": fox_time(stamp_ns), "frame_id": frame_id,
        "pose": fox_pose(room.origin_x_m, room.origin_y_m, 0.0),
        "column_count": int(nx),
        "cell_size": {"x": float(room.resolution_m), "y": float(room.resolution_m)},
        "row_stride": int(nx * CELL_STRIDE), "cell_stride": int(CELL_STRIDE),
        "fields": [{"name": n, "offset": int(_CELL_DTYPE.fields[n][1]), "type": t} for n, t in GRID_FIELDS],
        "data": base64.b64encode(cells.tobytes()).decode("ascii"),
    }


@dataclass(frozen=True)
class GridArrays:
    """A decoded visnav grid: (nx, ny) arrays along x, y like `RoomMap`."""

    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    occupied: np.ndarray
    free: np.ndarray
    coverage: np.ndarray

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        nx, ny = self.free.shape
        return (self.origin_x_m, self.origin_y_m, self.origin_x_m + nx * self.resolution_m,
                self.origin_y_m + ny * self.resolution_m)


def check_grid(msg: dict[str, Any]) -> int:
    """Check a grid's geometry: row_stride = column_count * cell_stride, fields inside a cell, data a
    whole number of rows. Returns the row count; raises GridError."""
    cols, cs, rs = msg["column_count"], msg["cell_stride"], msg["row_stride"]
    if cols <= 0 or cs <= 0 or rs != cols * cs:
        raise GridError(f"row_stride {rs} != column_count {cols} x cell_stride {cs}")
    sizes = {UINT8: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, FLOAT32: 4, 8: 8}
    for f in msg["fields"]:
        if f["type"] not in sizes or f["offset"] + sizes[f["type"]] > cs:
            raise GridError(f"field {f['name']!r} (offset {f['offset']}, type {f['type']}) is outside a "
                            f"{cs}-byte cell")
    n = len(base64.b64decode(msg["data"]))
    if n % rs:
        raise GridError(f"{n} data bytes are not whole rows of {rs}")
    return n // rs


def grid_arrays(msg: dict[str, Any]) -> GridArrays:
    """Decode a grid written by `grid_message` (the report rebuilds the map from the log with it)."""
    rows = check_grid(msg)
    names = [f["name"] for f in msg["fields"]]
    if names != [n for n, _ in GRID_FIELDS]:
        raise GridError(f"grid fields {names}, expected {[n for n, _ in GRID_FIELDS]}")
    cells = np.frombuffer(base64.b64decode(msg["data"]), _CELL_DTYPE).reshape(rows, msg["column_count"])
    cov = cells["coverage"].T.astype(float)
    free = cells["free"].T.astype(bool)
    return GridArrays(origin_x_m=float(msg["pose"]["position"]["x"]), origin_y_m=float(msg["pose"]["position"]["y"]),
                      resolution_m=float(msg["cell_size"]["x"]), occupied=cells["occupancy"].T.astype(bool),
                      free=free, coverage=np.where(free, cov, np.nan))


# ------------------------------------------------------------------ scenes
def _entity(entity_id: str, stamp_ns: int, frame_id: str = REFERENCE_FRAME, **prims: list) -> dict[str, Any]:
    e = {"timestamp": fox_time(stamp_ns), "frame_id": frame_id, "id": entity_id,
         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
         "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [], "triangles": [], "texts": [],
         "models": []}
    e.update(prims)
    return e


def _line(points_xy, line_type: int, color: dict, thickness_m: float = 0.02) -> dict[str, Any]:
    return {"type": line_type, "pose": fox_pose(0, 0, 0), "thickness": thickness_m, "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in points_xy],
            "color": color, "colors": [], "indices": []}


LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2


def walls_scene(walls: np.ndarray, stamp_ns: int) -> dict[str, Any]:
    """Estimated walls (W, 4) segments as one LINE_LIST entity `walls`."""
    pts = [p for s in np.asarray(walls, float).reshape(-1, 4) for p in ((s[0], s[1]), (s[2], s[3]))]
    return {"deletions": [], "entities": [_entity("walls", stamp_ns, lines=[
        _line(pts, LINE_LIST, _color(0.2, 0.5, 1.0), 0.04)])]}


def walls_from_scene(msg: dict[str, Any]) -> np.ndarray:
    """The (W, 4) wall segments of a `walls_scene` message."""
    for e in msg["entities"]:
        if e["id"] == "walls":
            p = [(q["x"], q["y"]) for ln in e["lines"] for q in ln["points"]]
            return np.asarray(p, float).reshape(-1, 4)
    return np.zeros((0, 4))


def covariance_ellipse(xy, cov2: np.ndarray, n_sigma: float = 2.0, n_points: int = 36) -> np.ndarray:
    """(n_points, 2) points of the n-sigma ellipse of a 2x2 position covariance around xy."""
    w, v = np.linalg.eigh(0.5 * (np.asarray(cov2, float) + np.asarray(cov2, float).T))
    r = np.sqrt(np.maximum(w, 0.0)) * n_sigma
    t = np.linspace(0.0, 2 * math.pi, n_points, endpoint=False)
    return (v @ np.stack([r[0] * np.cos(t), r[1] * np.sin(t)])).T + np.asarray(xy, float)[:2]


def robot_scene(x_m: float, y_m: float, theta_rad: float, covariance: Any, stamp_ns: int) -> dict[str, Any]:
    """The newest robot estimate: an arrow and its 2-sigma position ellipse (entity `robot`)."""
    ell = covariance_ellipse((x_m, y_m), np.asarray(covariance, float)[:2, :2])
    arrow = {"pose": fox_pose(x_m, y_m, theta_rad), "shaft_length": 0.25, "shaft_diameter": 0.05,
             "head_length": 0.1, "head_diameter": 0.12, "color": _color(1.0, 0.3, 0.2)}
    return {"deletions": [], "entities": [_entity("robot", stamp_ns, arrows=[arrow],
                                                  lines=[_line(ell, LINE_LOOP, _color(1.0, 0.3, 0.2, 0.8))])]}


def path_scene(points_xy: list, stamp_ns: int, entity_id: str = "plan") -> dict[str, Any]:
    """A planned path (waypoints in the reference frame) as a LINE_STRIP entity."""
    return {"deletions": [], "entities": [_entity(entity_id, stamp_ns, lines=[
        _line(points_xy, LINE_STRIP, _color(0.9, 0.9, 0.2), 0.03)])]}


def reference_transform(ref_wTb: tuple[float, float, float], stamp_ns: int) -> dict[str, Any]:
    """`world` -> `ref`: where the reference pose is in the simulator's world (truth is logged in `world`,
    estimates in `ref`); Foxglove then draws both in one frame."""
    x, y, th = ref_wTb
    pose = fox_pose(x, y, th)
    return {"timestamp": fox_time(stamp_ns), "parent_frame_id": "world", "child_frame_id": REFERENCE_FRAME,
            "translation": pose["position"], "rotation": pose["orientation"]}


def sigma_message(key: str, covariance: Any, stamp_ns: int) -> dict[str, Any]:
    c = np.asarray(covariance, float)
    return {"timestamp": fox_time(stamp_ns), "key": str(key), "sigma_x_m": math.sqrt(max(c[0, 0], 0.0)),
            "sigma_y_m": math.sqrt(max(c[1, 1], 0.0)), "sigma_theta_deg": math.degrees(math.sqrt(max(c[2, 2], 0.0)))}
