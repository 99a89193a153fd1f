"""The full mission's checkpoint: what a restarted planner needs to go on with the mission, not a new one.

The planner publishes a `MissionCheckpoint` (on its `status/planner` topic, phase `mission-checkpoint`, so the
log has it and the access-control list already says only the planner writes it) when the room is mapped,
after every target found, after every frontier scan, when the search ends, after every graph edge and when
the mission is done. It carries the room map, the scans (the next frontier scan merges them), the stops made
(the coverage is replayed from them), the found targets, the targets a room stop recognised and the search
has not homed onto yet, the detections, the edges done, the keys of the stop-relocalisation keyframes (their
images are the driver's logged captures at those poses) and the reference image (only in the first
checkpoint after it was picked: it is large and does not change). What is not in it: the homing reports,
the planner's random state and the fallback passes of the search; a resumed mission starts those afresh.
Why a checkpoint and not the room-map Grid messages:
docs/decisions/0031-full-mission-checkpoint.md.
"""

from __future__ import annotations

import base64
import logging
import math
import zlib
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from factors.measurements import NodeKey
from service.mission.coverage import StopPlan
from service.mission.results import Detection
from service.mission.roommap import RoomMap
from visnav.errors import VisnavError

log = logging.getLogger(__name__)

CHECKPOINT_PHASE = "mission-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(VisnavError, ValueError):
    """A logged mission checkpoint is malformed or of another version."""


class MissionStage(StrEnum):
    """Where the mission stood when the checkpoint was written."""

    SEARCH = "search"
    """the room is mapped; the search for the targets not yet found is under way"""
    GRAPH = "graph"
    """the search is over; graph building (the edges not yet done) is under way"""
    DONE = "done"
    """stage 1 and stage 2 are done: only navigation requests are left"""


def encode_array(a: np.ndarray | None) -> dict | None:
    """An array as JSON: dtype, shape and its bytes, zlib-compressed, base64 (exact round trip)."""
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    return {"dtype": a.dtype.str, "shape": list(a.shape),
            "b64": base64.b64encode(zlib.compress(a.tobytes(), 6)).decode("ascii")}


def decode_array(d: dict | None) -> np.ndarray | None:
    if d is None:
        return None
    try:
        raw = zlib.decompress(base64.b64decode(d["b64"]))
        return np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()
    except (KeyError, TypeError, ValueError, zlib.error) as e:
        raise CheckpointError(f"mission checkpoint: bad array ({type(e).__name__}: {e})") from None


def encode_room(room: RoomMap) -> dict:
    return {"walls": encode_array(room.walls), "obstacle_points": encode_array(room.obstacle_points),
            "free": encode_array(room.free), "occupied": encode_array(room.occupied),
            "origin_x_m": float(room.origin_x_m), "origin_y_m": float(room.origin_y_m),
            "resolution_m": float(room.resolution_m), "points": encode_array(room.points),
            "unknown": encode_array(room.unknown), "evidence": encode_array(room.evidence),
            "rejected_points": encode_array(room.rejected_points),
            "futile_bumps_m": [[float(x), float(y)] for x, y in room.futile_bumps_m],
            "closed_passages": [encode_array(ij) for ij in room.closed_passages]}


def decode_room(d: dict) -> RoomMap:
    try:
        return RoomMap(walls=decode_array(d["walls"]), obstacle_points=decode_array(d["obstacle_points"]),
                       free=decode_array(d["free"]), occupied=decode_array(d["occupied"]),
                       origin_x_m=float(d["origin_x_m"]), origin_y_m=float(d["origin_y_m"]),
                       resolution_m=float(d["resolution_m"]), points=decode_array(d["points"]),
                       unknown=decode_array(d.get("unknown")), evidence=decode_array(d.get("evidence")),
                       rejected_points=decode_array(d.get("rejected_points")),
                       futile_bumps_m=[(float(x), float(y)) for x, y in d.get("futile_bumps_m", [])],
                       closed_passages=[decode_array(a) for a in d.get("closed_passages", [])])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"mission checkpoint: bad room map ({type(e).__name__}: {e})") from None


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None  # NaN (unobservable) as null: the wire refuses NaN


def _detection_dict(d: Detection) -> dict:
    return {"target_id": int(d.target_id), "stop_index": int(d.stop_index), "heading_rad": float(d.heading_rad),
            "score": float(d.score), "level": int(d.level), "images_so_far": int(d.images_so_far),
            "travel_so_far_m": float(d.travel_so_far_m), "pose_est": [_num(v) for v in d.pose_est],
            "bearing_rad": _num(d.bearing_rad), "dtheta_rad": _num(d.dtheta_rad)}


def _detection_of(d: dict) -> Detection:
    from frontend.target_match import MatchLevel

    nan = lambda v: math.nan if v is None else float(v)  # noqa: E731
    return Detection(target_id=int(d["target_id"]), stop_index=int(d["stop_index"]),
                     heading_rad=float(d["heading_rad"]),
                     score=float(d["score"]), level=MatchLevel(int(d["level"])), images_so_far=int(d["images_so_far"]),
                     travel_so_far_m=float(d["travel_so_far_m"]), pose_est=tuple(nan(v) for v in d["pose_est"]),
                     bearing_rad=nan(d["bearing_rad"]), dtheta_rad=nan(d["dtheta_rad"]))


def _pairs(v) -> tuple[tuple[int, int], ...]:
    return tuple(sorted((int(a), int(b)) for a, b in v))


@dataclass
class MissionCheckpoint:
    """The full mission's state at a stage boundary, a find, a scan or an edge (see the module docstring)."""

    stage: MissionStage
    found: tuple[int, ...]
    room: RoomMap
    ref_key: str
    scans: list[tuple[tuple[float, float], np.ndarray]] = field(default_factory=list)
    scan_origins: list[tuple[float, float]] = field(default_factory=list)
    scans_done: int = 0
    stops: tuple[StopPlan, ...] = ()
    connected: tuple[tuple[int, int], ...] = ()
    failed: tuple[tuple[int, int], ...] = ()
    room_images: int = 0
    search_images: int = 0
    search_travel_m: float = 0.0
    keyframe_keys: tuple[str, ...] = ()
    """the stop relocalisation's keyframes (`StopRelocaliser.keyframes`), in order"""
    pending_hits: tuple[tuple[int, float], ...] = ()
    """(target id, heading) a room stop recognised and the search had not homed onto yet"""
    detections: tuple[Detection, ...] = ()
    ref_image: np.ndarray | None = None
    """only in the first checkpoint after the reference image was picked (`None` in the later ones)"""
    version: int = CHECKPOINT_VERSION

    def to_info(self) -> dict:
        return {"version": self.version, "stage": self.stage.value, "found": [int(t) for t in self.found],
                "room": encode_room(self.room), "ref_key": self.ref_key,
                "scans": [{"origin": [float(o[0]), float(o[1])], "points": encode_array(np.asarray(p))}
                          for o, p in self.scans],
                "scan_origins": [[float(x), float(y)] for x, y in self.scan_origins],
                "scans_done": int(self.scans_done),
                "stops": [{"x_m": float(s.x_m), "y_m": float(s.y_m), "headings_rad": [float(h) for h in s.headings_rad],
                           "dists_m": [float(d) for d in s.dists_m]} for s in self.stops],
                "connected": [list(p) for p in self.connected], "failed": [list(p) for p in self.failed],
                "room_images": int(self.room_images), "search_images": int(self.search_images),
                "search_travel_m": float(self.search_travel_m), "keyframe_keys": list(self.keyframe_keys),
                "pending_hits": [[int(t), float(h)] for t, h in self.pending_hits],
                "detections": [_detection_dict(d) for d in self.detections],
                "ref_image": encode_array(self.ref_image)}

    @classmethod
    def from_info(cls, info: dict) -> MissionCheckpoint:
        if info.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"mission checkpoint version {info.get('version')!r}: this planner reads "
                                  f"version {CHECKPOINT_VERSION}")
        try:
            return cls(stage=MissionStage(info["stage"]), found=tuple(int(t) for t in info["found"]),
                       room=decode_room(info["room"]), ref_key=str(info["ref_key"]),
                       scans=[((float(s["origin"][0]), float(s["origin"][1])), decode_array(s["points"]))
                              for s in info["scans"]],
                       scan_origins=[(float(x), float(y)) for x, y in info["scan_origins"]],
                       scans_done=int(info["scans_done"]),
                       stops=tuple(StopPlan(float(s["x_m"]), float(s["y_m"]), tuple(map(float, s["headings_rad"])),
                                            tuple(map(float, s["dists_m"]))) for s in info["stops"]),
                       connected=_pairs(info["connected"]), failed=_pairs(info["failed"]),
                       room_images=int(info["room_images"]), search_images=int(info["search_images"]),
                       search_travel_m=float(info["search_travel_m"]),
                       keyframe_keys=tuple(str(k) for k in info["keyframe_keys"]),
                       pending_hits=tuple((int(t), float(h)) for t, h in info["pending_hits"]),
                       detections=tuple(_detection_of(d) for d in info["detections"]),
                       ref_image=decode_array(info.get("ref_image")))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, CheckpointError):
                raise
            raise CheckpointError(f"mission checkpoint: {type(e).__name__}: {e}") from None


def node_key_of(text: str) -> NodeKey:
    """`r0` / `x12` / `t3` back to its key (the checkpoint stores keys as their text)."""
    from factors.measurements import MeasurementError

    try:
        return NodeKey.parse(text)
    except MeasurementError as e:
        raise CheckpointError(f"mission checkpoint: {e}") from None


def last_checkpoint(infos: list[dict]) -> MissionCheckpoint | None:
    """The last of the logged checkpoints' infos (in log order), with the reference image of the last one
    that carried it. None when there is none."""
    if not infos:
        return None
    cp = MissionCheckpoint.from_info(infos[-1])
    if cp.ref_image is None:
        for info in reversed(infos[:-1]):
            img = decode_array(info.get("ref_image"))
            if img is not None:
                cp.ref_image = img
                break
    if cp.ref_image is None:
        raise CheckpointError("mission checkpoints without the reference image (the first one is missing)")
    return cp


@dataclass
class FullMissionResume:
    """What `run_mission` goes on from: the last checkpoint, the targets the earlier planner(s) declared
    (a declaration whose checkpoint the crash cut off counts too) and the images and metres so far."""

    checkpoint: MissionCheckpoint
    declared: tuple[int, ...] = ()
    images_taken: int = 0
    travel_m: float = 0.0
    keyframe_images: dict[str, np.ndarray] = field(default_factory=dict)
    """key -> the logged image taken there, for the checkpoint's keyframe keys (a key without one is skipped)"""

    def found(self) -> list[int]:
        out = list(self.checkpoint.found)
        out += [t for t in sorted(self.declared) if t not in out]
        return out


AT_REFERENCE_M = 0.1
"""A resumed mission whose robot stands this close to the reference (estimates), its pose not lost, goes on
from there; farther, it returns to the reference first (a homing onto the reference standing on it adds
nothing; the search's room-stop headings are the scan position's)."""


class CheckpointMixin:
    """Writing and restoring checkpoints for `MissionState` (needs `ctx`, `room`, `scans`, `stops`, ...)."""

    _ref_image_logged = False
    _room_images = 0
    _search_counts = (0, 0.0)

    def checkpoint(self, stage: MissionStage, found, connected=(), failed=()) -> None:
        """Publish the mission's state (`ctx.mission_checkpoint`, when the context has one)."""
        publish = getattr(self.ctx, "mission_checkpoint", None)
        if publish is None or self.room is None:
            return
        cp = MissionCheckpoint(stage=stage, found=tuple(int(t) for t in found), room=self.room,
                               ref_key=str(self.ref_key), scans=list(self.scans),
                               scan_origins=list(self.scan_origins), scans_done=self.scans_done,
                               stops=tuple(self.stops), connected=_pairs(connected), failed=_pairs(failed),
                               room_images=self._room_images, search_images=self._search_counts[0],
                               search_travel_m=self._search_counts[1],
                               keyframe_keys=tuple(str(kf.key) for kf in self.reloc.keyframes),
                               pending_hits=tuple(self.pending_hits), detections=tuple(self.detections),
                               ref_image=None if self._ref_image_logged else self.ref_image)
        publish(cp.to_info())
        self._ref_image_logged = True

    def standing_at_reference(self) -> bool:
        """The robot's estimated position within `AT_REFERENCE_M` of the reference's, its pose not lost."""
        here, ref = self.ctx.estimate(self.ctx.pose_key), self.ctx.estimate(self.ref_key)
        if here is None or ref is None or self.lost():
            return False
        return math.hypot(here[0][0] - ref[0][0], here[0][1] - ref[0][1]) < AT_REFERENCE_M

    def restore(self, res: FullMissionResume) -> None:
        """Take up a checkpointed mission: map, scans, stops, reference, counters (see the module docstring)."""
        from frontend.features import extract

        cp = res.checkpoint
        self.room = cp.room
        self.scans = list(cp.scans)
        self.scan_origins = list(cp.scan_origins)
        self.scans_done = cp.scans_done
        self.stops = list(cp.stops)
        self.pending_hits = list(cp.pending_hits)
        self.detections = list(cp.detections)
        self.ref_key = node_key_of(cp.ref_key)
        self.ref_image = cp.ref_image
        self.ref_features = extract(cp.ref_image)
        self._ref_image_logged = True
        self._room_images = cp.room_images
        self._search_counts = (cp.search_images, cp.search_travel_m)
        self.drv.images = res.images_taken
        self.drv.travel_m = res.travel_m
        for key in cp.keyframe_keys:
            img = res.keyframe_images.get(key)
            if img is not None:
                self.reloc.add_keyframe(node_key_of(key), extract(img))
        log.info("restored %d of %d relocalisation keyframes from the logged images", len(self.reloc.keyframes),
                 len(cp.keyframe_keys))
        self.ctx.map_changed(self.room, None)
