"""The map on disk: what a mission learnt, kept so a later service can navigate without exploring.

A map is a directory (`<run dir>/map/` after `visnav run`):

    manifest.json      format_version, where the map came from, and every other file listed
    graph.json         the target graph (`factors.graph.TargetGraph` JSON: nodes with covariances, edges)
    room.npz           the room map (`RoomMap`: occupancy grids, origin, resolution, walls, points)
    camera.json        the camera as the mission used it (intrinsics, distortion, levelled tilt)
    tilt.json          the tilt calibration (`service.calibration_store` format), when the camera was levelled
    targets/<id>.png   the target images the mission was given
    keyframes/<key>.png  the reference image and the relocaliser's keyframes, with their poses in the manifest
                       (`r<n>`, n >= 1: a fresh view a later session added, `service.map_refresh`)

The manifest's `updates` (optional, oldest first) says what each later session changed: when, its log,
the edges it re-measured or found failed, the keyframes it added or took again (`MapUpdate`).

Images, not features, are stored, so a newer front end recomputes the features. Poses are in the
reference frame of the mission (DESIGN: metres, radians). `save_map` writes into a temporary sibling
directory and renames it into place, so a reader never sees half a map and a crash while saving leaves
the previous map whole. `load_map` checks the format version and every file and raises `MapError`
saying what is wrong (the CLI prints it as one line, exit code 2).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from factors.graph import GraphError, TargetGraph
from factors.measurements import MeasurementError, NodeKey
from frontend.calibration import TiltCalibration
from frontend.camera import PinholeCamera
from service.mission.roommap import RoomMap, RoomMapError
from visnav.errors import VisnavError

MAP_FORMAT_VERSION = 1
"""The layout this visnav writes and reads; a map of another version is refused (no silent reinterpretation)."""
MANIFEST = "manifest.json"
GRAPH_FILE = "graph.json"
ROOM_FILE = "room.npz"
CAMERA_FILE = "camera.json"
TILT_FILE = "tilt.json"

_ROOM_ARRAYS = ("walls", "obstacle_points", "free", "occupied", "points")
_ROOM_OPTIONAL = ("unknown", "evidence", "rejected_points")
_CAMERA_FIELDS = ("width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "height_m", "forward_offset_m",
                  "dist_coeffs", "pitch_rad", "roll_rad", "planar_motion")


class MapError(VisnavError, ValueError):
    """A stored map that cannot be used: missing file, unsupported version, corrupt JSON or image."""


@dataclass(frozen=True)
class StoredKeyframe:
    """An image with the pose (reference frame) and (3, 3) covariance its node had at the end of the mission.

    `key` is the node the mission held it at (`r0` the reference image, `x<k>` a room-scan or stop image)."""

    key: NodeKey
    pose_xyt: tuple[float, float, float]
    covariance: tuple[tuple[float, ...], ...]
    image: np.ndarray = field(repr=False, compare=False)

    @property
    def file_name(self) -> str:
        return f"keyframes/{self.key}.png"


@dataclass(frozen=True)
class MapSource:
    """Where the map was made: the simulator world and seed, the camera profile, the robot id, when."""

    world: str = ""
    seed: int = 0
    camera_profile: str = ""
    robot_id: str = ""
    created_utc: str = ""


@dataclass(frozen=True)
class MapUpdate:
    """What one later session changed in the map (`service.map_refresh`): when, the log holding its
    measurements, the edges re-measured ("a-b") and found failed, the keyframes added and taken again."""

    utc: str = ""
    log: str = ""
    edges_remeasured: tuple[str, ...] = ()
    edges_failed: tuple[str, ...] = ()
    keyframes_added: tuple[str, ...] = ()
    keyframes_replaced: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"utc": self.utc, "log": self.log, "edges_remeasured": list(self.edges_remeasured),
                "edges_failed": list(self.edges_failed), "keyframes_added": list(self.keyframes_added),
                "keyframes_replaced": list(self.keyframes_replaced)}


@dataclass(frozen=True, eq=False)
class StoredMap:
    """Everything `visnav serve --map` needs to navigate without exploring (no `==`: it holds images and
    grids; compare the parts)."""

    graph: TargetGraph
    target_images: dict[int, np.ndarray] = field(repr=False)
    keyframes: tuple[StoredKeyframe, ...]
    room: RoomMap | None = field(repr=False)
    camera: PinholeCamera
    tilt: TiltCalibration | None = None
    source: MapSource = MapSource()
    path: Path | None = field(default=None, compare=False)
    format_version: int = MAP_FORMAT_VERSION
    updates: tuple[MapUpdate, ...] = ()
    """what later sessions changed, oldest first."""


# ------------------------------------------------------------------ building
def map_from_mission(result: Any, target_images: dict[int, np.ndarray], camera: PinholeCamera,
                     estimate: Callable[[NodeKey], Any], tilt: TiltCalibration | None = None,
                     source: MapSource | None = None) -> StoredMap:
    """The map of a finished mission (`MissionResult`): its graph, room, reference image and keyframes.

    `estimate(key)` gives a node's (pose, covariance) or None (the context's `estimate`); a keyframe whose
    node the estimator does not hold, or that was kept without its image, is left out."""
    if getattr(result, "graph", None) is None:
        raise MapError("the mission has no target graph to store")
    kfs: list[StoredKeyframe] = []
    seen: set[NodeKey] = set()
    seen_images: set[int] = set()  # the reference image is also its room-scan keyframe's (X0 = R): once
    cands = [(getattr(result, "reference_key", None), getattr(result, "reference_image", None))]
    cands += [(kf.key, kf.image) for kf in getattr(result, "keyframes", ())]
    for key, image in cands:
        if key is None or image is None or key in seen or id(image) in seen_images:
            continue
        e = estimate(key)
        if e is None:
            continue
        seen.add(key)
        seen_images.add(id(image))
        kfs.append(StoredKeyframe(key, tuple(float(v) for v in np.asarray(e[0], float)),
                                  _cov(e[1]), np.ascontiguousarray(image, dtype=np.uint8)))
    return StoredMap(graph=result.graph, target_images={int(k): np.asarray(v, np.uint8) for k, v in
                                                        target_images.items()},
                     keyframes=tuple(kfs), room=result.room, camera=camera,
                     tilt=tilt if tilt is not None and tilt.valid else None,
                     source=source or MapSource(created_utc=utc_now()))


# ------------------------------------------------------------------ saving
def save_map(path: str | Path, stored: StoredMap) -> Path:
    """Write `stored` as the map directory `path` (replacing one there, atomically); returns the path."""
    from service.calibration_store import save_tilt_calibration
    from service.messages.images import encode_image

    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "targets").mkdir(parents=True)
    (tmp / "keyframes").mkdir()
    try:
        _write_json(tmp / GRAPH_FILE, stored.graph.to_dict())
        _write_json(tmp / CAMERA_FILE, _camera_dict(stored.camera))
        targets = []
        for tid in sorted(stored.target_images):
            name = f"targets/{int(tid)}.png"
            (tmp / name).write_bytes(encode_image(stored.target_images[tid]))
            targets.append({"id": int(tid), "image": name})
        keyframes = []
        for kf in stored.keyframes:
            (tmp / kf.file_name).write_bytes(encode_image(kf.image))
            keyframes.append({"key": str(kf.key), "image": kf.file_name, "pose": list(kf.pose_xyt),
                              "covariance": [list(r) for r in kf.covariance]})
        if stored.room is not None:
            _save_room(tmp / ROOM_FILE, stored.room)
        if stored.tilt is not None:
            save_tilt_calibration(tmp / TILT_FILE, stored.tilt, source="stored map")
        src = stored.source
        manifest = {"format_version": MAP_FORMAT_VERSION, "kind": "visnav map",
                    "source": {"world": src.world, "seed": int(src.seed), "camera_profile": src.camera_profile,
                               "robot_id": src.robot_id, "created_utc": src.created_utc or utc_now()},
                    "graph": GRAPH_FILE, "camera": CAMERA_FILE,
                    "room": ROOM_FILE if stored.room is not None else None,
                    "tilt": TILT_FILE if stored.tilt is not None else None,
                    "targets": targets, "keyframes": keyframes}
        if stored.updates:
            manifest["updates"] = [u.to_dict() for u in stored.updates]
        _write_json(tmp / MANIFEST, manifest)  # last: a directory with a manifest is complete
        _swap_into_place(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dest


def _swap_into_place(tmp: Path, dest: Path) -> None:
    if not dest.exists():
        os.replace(tmp, dest)
        return
    old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
    os.replace(dest, old)
    os.replace(tmp, dest)
    shutil.rmtree(old, ignore_errors=True)


def _write_json(p: Path, doc: Any) -> None:
    p.write_text(json.dumps(doc, indent=1) + "\n")


def _save_room(p: Path, room: RoomMap) -> None:
    arrays = {n: np.asarray(getattr(room, n)) for n in _ROOM_ARRAYS}
    arrays.update({n: np.asarray(getattr(room, n)) for n in _ROOM_OPTIONAL if getattr(room, n) is not None})
    arrays["origin_resolution_m"] = np.array([room.origin_x_m, room.origin_y_m, room.resolution_m], float)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    p.write_bytes(buf.getvalue())


def _camera_dict(cam: PinholeCamera) -> dict:
    d = {n: getattr(cam, n) for n in _CAMERA_FIELDS}
    d["dist_coeffs"] = [float(v) for v in cam.dist_coeffs]
    return d


# ------------------------------------------------------------------ loading
def load_map(path: str | Path) -> StoredMap:
    """Read and check the map directory `path`; raises `MapError` naming the first thing that is wrong."""
    root = Path(path)
    if not root.is_dir():
        left = sorted(root.parent.glob(f".{root.name}.old-*")) if root.parent.is_dir() else []
        if left:  # killed between the two renames of `_swap_into_place`
            raise MapError(f"map {root}: no such map directory (an interrupted save left {left[0].name} next to "
                           "it: rename it back)")
        raise MapError(f"map {root}: no such map directory")
    man = _read_json(root, MANIFEST)
    if not isinstance(man, dict):
        raise MapError(f"map {root}: {MANIFEST} is not a JSON object")
    version = man.get("format_version")
    if version is None:
        raise MapError(f"map {root}: {MANIFEST} has no format_version")
    if version != MAP_FORMAT_VERSION:
        raise MapError(f"map {root}: map format {version} is not supported (this visnav reads {MAP_FORMAT_VERSION})")
    graph_doc = _read_json(root, _listed(root, man, "graph"))
    try:
        graph = TargetGraph.from_dict(graph_doc)
    except GraphError as e:
        raise MapError(f"map {root}: {man['graph']}: {e}") from None
    camera = _load_camera(root, _listed(root, man, "camera"))
    room = _load_room(root, man["room"]) if man.get("room") else None
    tilt = None
    if man.get("tilt"):
        from service.calibration_store import CalibrationFileError, load_tilt_calibration

        _check_file(root, man["tilt"])
        try:
            tilt = load_tilt_calibration(root / man["tilt"])
        except CalibrationFileError as e:
            raise MapError(f"map {root}: {e}") from None
    targets: dict[int, np.ndarray] = {}
    for rec in _records(root, man, "targets"):
        try:
            tid = int(rec["id"])
        except (KeyError, TypeError, ValueError):
            raise MapError(f"map {root}: {MANIFEST}: bad target record {rec!r}") from None
        targets[tid] = _load_image(root, rec.get("image"))
    missing = sorted(n.target_id for n in graph.nodes if n.target_id not in targets)
    if missing:
        raise MapError(f"map {root}: graph target(s) {', '.join(map(str, missing))} have no image in {MANIFEST}")
    keyframes = tuple(_load_keyframe(root, rec) for rec in _records(root, man, "keyframes"))
    src = man.get("source") or {}
    source = MapSource(world=str(src.get("world", "")), seed=int(src.get("seed", 0) or 0),
                       camera_profile=str(src.get("camera_profile", "")), robot_id=str(src.get("robot_id", "")),
                       created_utc=str(src.get("created_utc", "")))
    updates = tuple(_load_update(root, rec) for rec in _records(root, man, "updates"))
    return StoredMap(graph=graph, target_images=targets, keyframes=keyframes, room=room, camera=camera, tilt=tilt,
                     source=source, path=root, format_version=int(version), updates=updates)


def _read_json(root: Path, name: str) -> Any:
    p = root / name
    if not p.is_file():
        raise MapError(f"map {root}: missing file {name}")
    try:
        return json.loads(p.read_text())
    except UnicodeDecodeError:
        raise MapError(f"map {root}: {name} is not a text JSON file") from None
    except json.JSONDecodeError as e:
        raise MapError(f"map {root}: {name} is not valid JSON ({e})") from None


def _listed(root: Path, man: dict, entry: str) -> str:
    name = man.get(entry)
    if not isinstance(name, str) or not name:
        raise MapError(f"map {root}: {MANIFEST} names no {entry} file")
    return name


def _records(root: Path, man: dict, entry: str) -> list:
    recs = man.get(entry, [])
    if not isinstance(recs, list) or not all(isinstance(r, dict) for r in recs):
        raise MapError(f"map {root}: {MANIFEST}: {entry} must be a list of records")
    return recs


def _check_file(root: Path, name: Any) -> Path:
    if not isinstance(name, str) or not name or Path(name).is_absolute() or ".." in Path(name).parts:
        raise MapError(f"map {root}: {MANIFEST}: bad file name {name!r}")
    p = root / name
    if not p.is_file():
        raise MapError(f"map {root}: missing file {name}")
    return p


def _load_image(root: Path, name: Any) -> np.ndarray:
    from service.messages.images import decode_image
    from service.messages.validate import MessageError

    p = _check_file(root, name)
    try:
        return decode_image(p.read_bytes())
    except MessageError:
        raise MapError(f"map {root}: {name} does not decode as an image") from None


def _load_keyframe(root: Path, rec: dict) -> StoredKeyframe:
    try:
        key = NodeKey.parse(rec["key"])
        pose = tuple(float(v) for v in rec["pose"])
        cov = np.asarray(rec["covariance"], float)
    except (KeyError, TypeError, ValueError, MeasurementError):
        raise MapError(f"map {root}: {MANIFEST}: bad keyframe record {_short(rec)}") from None
    if len(pose) != 3 or cov.shape != (3, 3) or not (np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))):
        raise MapError(f"map {root}: {MANIFEST}: keyframe {key}: pose must be 3 and covariance 3x3 finite numbers")
    return StoredKeyframe(key, pose, _cov(cov), _load_image(root, rec.get("image")))


def _load_update(root: Path, rec: dict) -> MapUpdate:
    lists = ("edges_remeasured", "edges_failed", "keyframes_added", "keyframes_replaced")
    if not all(isinstance(rec.get(n, []), list) for n in lists):
        raise MapError(f"map {root}: {MANIFEST}: bad update record {_short(rec)}")
    return MapUpdate(str(rec.get("utc", "")), str(rec.get("log", "")),
                     *(tuple(str(v) for v in rec.get(n, [])) for n in lists))


def _load_camera(root: Path, name: str) -> PinholeCamera:
    from frontend.camera import CameraModelError

    d = _read_json(root, name)
    if not isinstance(d, dict):
        raise MapError(f"map {root}: {name} is not a JSON object")
    missing = [n for n in _CAMERA_FIELDS if n not in d]
    if missing:
        raise MapError(f"map {root}: {name} lacks {', '.join(missing)}")
    try:
        return PinholeCamera(width_px=int(d["width_px"]), height_px=int(d["height_px"]), fx_px=float(d["fx_px"]),
                             fy_px=float(d["fy_px"]), cx_px=float(d["cx_px"]), cy_px=float(d["cy_px"]),
                             height_m=float(d["height_m"]), forward_offset_m=float(d["forward_offset_m"]),
                             dist_coeffs=tuple(float(v) for v in d["dist_coeffs"]), pitch_rad=float(d["pitch_rad"]),
                             roll_rad=float(d["roll_rad"]), planar_motion=bool(d["planar_motion"]))
    except (TypeError, ValueError, CameraModelError) as e:
        raise MapError(f"map {root}: {name}: {e}") from None


def _load_room(root: Path, name: Any) -> RoomMap:
    p = _check_file(root, name)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise MapError(f"map {root}: {name} is not a readable room map ({e})") from None
    need = [*_ROOM_ARRAYS, "origin_resolution_m"]
    missing = [n for n in need if n not in arrays]
    if missing:
        raise MapError(f"map {root}: {name} lacks {', '.join(missing)}")
    ox, oy, res = (float(v) for v in arrays["origin_resolution_m"])
    try:
        return RoomMap(**{n: arrays[n] for n in _ROOM_ARRAYS}, origin_x_m=ox, origin_y_m=oy, resolution_m=res,
                       **{n: arrays[n] for n in _ROOM_OPTIONAL if n in arrays})
    except RoomMapError as e:
        raise MapError(f"map {root}: {name}: {e}") from None


def _cov(c: Any) -> tuple[tuple[float, ...], ...]:
    c = np.asarray(c, float)
    return tuple(tuple(float(v) for v in row) for row in 0.5 * (c + c.T))


def _short(rec: Any) -> str:
    t = json.dumps(rec, default=str)
    return t if len(t) <= 80 else t[:77] + "..."


def utc_now() -> str:
    """Now in UTC, as the map's records stamp it (ISO 8601, to the second)."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


__all__ = ["MAP_FORMAT_VERSION", "MapError", "MapSource", "MapUpdate", "StoredKeyframe", "StoredMap", "load_map",
           "map_from_mission", "save_map", "utc_now"]
