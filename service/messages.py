"""Typed bus messages: one schema source for the Zenoh wire and the MCAP log.

What crosses the bus (DESIGN.md "Data flow"): camera images, odometry, motion
commands, front-end measurements (seed slides 11-18, 33-34: relative pose,
range, pose coincidence, target match Yes/Maybe/No from the single image cover
of slides 20-22), pose estimates with covariance, target registrations (the
mission's input, slide 9), the target graph (slide 39) and node status.

Encoding choice: **JSON, described by a JSON Schema generated from the
dataclass**, the same bytes on the wire and in the log (the recorder writes the
payload it received, untouched). Why JSON rather than protobuf/CDR: Foxglove
opens `jsonschema` channels without generated code or an extra dependency, and
its well-known types are recognised by schema *name*; so images are logged as
`foxglove.CompressedImage` (bytes base64-encoded in `data`), poses as
`foxglove.PoseInFrame`, the target graph as `foxglove.SceneUpdate`. Those
payloads carry the Foxglove fields (derived, ignored on decode) beside the
visnav fields. base64 costs ~33 % on images; at 640x480 JPEG that is ~0.2 ms,
small against the 5 ms latency budget.

Every payload names its own versioned schema (`"schema": "visnav.Odometry.v1"`),
so a message on the wrong topic is rejected. `decode` validates: size limit,
JSON, schema name, field types, finite numbers, positive sigmas,
positive-definite covariances (via `factors.measurements`), the robot id. The
per-publisher sequence check lives in `SequenceTracker` (the bus applies it).

Frames and units: world/reference frame "ref" in metres and radians (DESIGN.md);
`stamp_ns` is integer unix nanoseconds, the same as the MCAP `log_time`.
"""

from __future__ import annotations

import base64
import dataclasses
import enum
import json
import math
import re
import time
import typing
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from factors import measurements as fm
from factors.measurements import Measurement, MeasurementError, NodeKey

MAX_PAYLOAD_BYTES = 16 * 1024 * 1024
"""Largest payload `decode` accepts (a 640x480 PNG is ~0.3 MB; 16 MB leaves room for 4K images)."""

MAX_IMAGE_SIDE_PX = 8192
REFERENCE_FRAME = "ref"
"""Foxglove frame id of the reference frame (the reference pose R0 is its origin, seed slide 30)."""


class MessageError(ValueError):
    """A payload was refused; `reason` is a short machine-readable category for counters."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class ImageFormat(enum.Enum):
    JPEG = "jpeg"
    PNG = "png"


class CommandKind(enum.Enum):
    """What the driver is asked to do; `MOVE` is the thesis' rotate-then-travel step (slide 32)."""

    ROTATE = "rotate"
    TRAVEL = "travel"
    MOVE = "move"
    CAPTURE = "capture"
    STOP = "stop"
    RELOCATE = "relocate"
    """Simulator only (evaluation: navigation from an unknown pose): put the robot at (x_m, y_m, theta_rad)."""


class MatchVerdict(enum.Enum):
    """The three scores of the single image cover (seed slide 21)."""

    YES = "yes"
    MAYBE = "maybe"
    NO = "no"


class NodeState(enum.Enum):
    STARTING = "starting"
    RUNNING = "running"
    IDLE = "idle"
    STOPPING = "stopping"
    ERROR = "error"


Cov3 = tuple[tuple[float, ...], ...]


# -------------------------------------------------------------- validation helpers
def _finite(name: str, v: float) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise MessageError("non_finite", f"{name} must be a finite number, got {v!r}")


def _positive(name: str, v: float) -> None:
    _finite(name, v)
    if v <= 0.0:
        raise MessageError("bad_sigma", f"{name} must be > 0, got {v!r}")


def _cov(name: str, cov: Any, dim: int) -> Cov3:
    try:
        c = fm.check_covariance(name, np.asarray(cov, dtype=float), dim)
    except (MeasurementError, ValueError, TypeError) as e:
        raise MessageError("bad_covariance", str(e)) from None
    return tuple(tuple(float(v) for v in row) for row in c)


def _nonneg_int(name: str, v: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < 0:
        raise MessageError("bad_field", f"{name} must be a non-negative integer, got {v!r}")


_ID_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")


def _ident(name: str, v: str) -> None:
    if not isinstance(v, str) or not _ID_RE.match(v):
        raise MessageError("bad_field", f"{name} must match {_ID_RE.pattern}, got {v!r}")


# ------------------------------------------------------------ measurement <-> dict
MEASUREMENT_TYPES: dict[str, type] = {
    "odometry": fm.OdometryStep,
    "relpose": fm.RelativePose,
    "range": fm.Range,
    "coincidence": fm.PoseCoincidence,
    "prior": fm.PosePrior,
}
_MEASUREMENT_KIND = {cls: kind for kind, cls in MEASUREMENT_TYPES.items()}


def measurement_kind(m: Measurement) -> str:
    """The topic suffix / wire tag of a `factors.measurements` instance ('relpose', 'range', ...)."""
    try:
        return _MEASUREMENT_KIND[type(m)]
    except KeyError:
        raise MessageError("bad_field", f"not a measurement: {type(m).__name__}") from None


def measurement_to_dict(m: Measurement) -> dict[str, Any]:
    out: dict[str, Any] = {"type": measurement_kind(m)}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if isinstance(v, NodeKey):
            v = str(v)
        elif isinstance(v, tuple):
            v = [list(row) for row in v]
        elif isinstance(v, (np.floating, np.integer)):
            v = v.item()
        out[f.name] = v
    return out


def measurement_from_dict(d: Any) -> Measurement:
    if not isinstance(d, dict):
        raise MessageError("bad_field", f"measurement must be an object, got {type(d).__name__}")
    kind = d.get("type")
    cls = MEASUREMENT_TYPES.get(kind)  # type: ignore[arg-type]
    if cls is None:
        raise MessageError("bad_field", f"unknown measurement type {kind!r}; known {sorted(MEASUREMENT_TYPES)}")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            if f.default is not dataclasses.MISSING:
                continue
            raise MessageError("bad_field", f"{kind} measurement lacks {f.name!r}")
        v = d[f.name]
        t = hints[f.name]
        try:
            if t is NodeKey:
                v = NodeKey.parse(v) if isinstance(v, str) else _raise_type(f.name, v, "key string")
            elif t is bool:
                if not isinstance(v, bool):
                    _raise_type(f.name, v, "boolean")
            elif t is float:
                _finite(f"{kind}.{f.name}", v)
                v = float(v)
            elif f.name == "covariance":
                v = _cov(f"{kind}.covariance", v, 3)
        except MeasurementError as e:
            raise MessageError("bad_field", str(e)) from None
        kwargs[f.name] = v
    try:
        return cls(**kwargs)
    except MeasurementError as e:
        msg = str(e)
        reason = "bad_sigma" if "sigma" in msg else "bad_covariance" if "covariance" in msg or "definite" in msg \
            else "non_finite" if "finite" in msg else "bad_field"
        raise MessageError(reason, msg) from None


def _raise_type(name: str, v: Any, expected: str) -> Any:
    raise MessageError("bad_field", f"{name} must be a {expected}, got {type(v).__name__}")


# ------------------------------------------------------------------- the messages
@dataclass(frozen=True, kw_only=True)
class Message:
    """Fields every message carries. `publisher` names one running instance of a node (e.g.
    'driver-3fa2c1'); `seq` counts its messages per topic from 0; `stamp_ns` is unix ns."""

    SCHEMA: ClassVar[str] = ""
    FOXGLOVE: ClassVar[str | None] = None

    robot_id: str
    publisher: str
    seq: int
    stamp_ns: int

    def __post_init__(self) -> None:
        _ident("robot_id", self.robot_id)
        _ident("publisher", self.publisher)
        _nonneg_int("seq", self.seq)
        _nonneg_int("stamp_ns", self.stamp_ns)
        self._validate()

    def _validate(self) -> None:  # per-message checks
        pass

    def foxglove_fields(self) -> dict[str, Any]:
        """Derived fields that make the payload a Foxglove well-known type (ignored on decode)."""
        return {}


def _fox_time(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000}


def _fox_pose(x: float, y: float, theta: float) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2), "w": math.cos(theta / 2)}}


def _check_image(name: str, fmt: ImageFormat, width_px: int, height_px: int, data: bytes) -> None:
    if not isinstance(fmt, ImageFormat):
        raise MessageError("bad_field", f"{name}.format must be an ImageFormat, got {fmt!r}")
    for n, v in (("width_px", width_px), ("height_px", height_px)):
        _nonneg_int(f"{name}.{n}", v)
        if not 0 < v <= MAX_IMAGE_SIDE_PX:
            raise MessageError("bad_field", f"{name}.{n} must be in 1..{MAX_IMAGE_SIDE_PX}, got {v}")
    if not isinstance(data, bytes) or not data:
        raise MessageError("bad_field", f"{name}.data must be non-empty bytes")
    magic = {ImageFormat.JPEG: b"\xff\xd8", ImageFormat.PNG: b"\x89PNG"}[fmt]
    if not data.startswith(magic):
        raise MessageError("bad_image", f"{name}.data does not start like a {fmt.value} file")


def encode_image(gray: np.ndarray, fmt: ImageFormat = ImageFormat.PNG, jpeg_quality: int = 90) -> bytes:
    """(H, W) uint8 grayscale (or (H, W, 3) BGR) -> JPEG/PNG bytes."""
    import cv2

    # PNG: Huffman-only deflate. On noisy 640x480 camera images it is smaller than zlib level 1 (149 vs 173 kB)
    # and ~1.5x faster to encode and decode (20 + 10 ms vs 33 + 15 ms measured here): captures are on the
    # mission's critical path.
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt is ImageFormat.JPEG else \
        [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    ok, buf = cv2.imencode("." + ("jpg" if fmt is ImageFormat.JPEG else "png"), np.ascontiguousarray(gray), params)
    if not ok:
        raise MessageError("bad_image", f"OpenCV could not encode a {gray.shape} image as {fmt.value}")
    return buf.tobytes()


def decode_image(data: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W) uint8 grayscale; raises MessageError('bad_image') if undecodable."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MessageError("bad_image", f"{len(data)} bytes are not a decodable image")
    return img


@dataclass(frozen=True, kw_only=True)
class CameraImage(Message):
    """One camera frame. `pose_index` k = number of motions executed so far (the image is taken at
    graph node X(k)); `command_id` is the capture command it answers (0: streamed, unsolicited)."""

    SCHEMA: ClassVar[str] = "visnav.CameraImage.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.CompressedImage"

    camera_id: str
    pose_index: int
    command_id: int
    format: ImageFormat
    width_px: int
    height_px: int
    data: bytes

    def _validate(self) -> None:
        _ident("camera_id", self.camera_id)
        _nonneg_int("pose_index", self.pose_index)
        _nonneg_int("command_id", self.command_id)
        _check_image("CameraImage", self.format, self.width_px, self.height_px, self.data)

    def foxglove_fields(self) -> dict[str, Any]:
        return {"timestamp": _fox_time(self.stamp_ns), "frame_id": self.camera_id}

    def to_array(self) -> np.ndarray:
        img = decode_image(self.data)
        if img.shape != (self.height_px, self.width_px):
            raise MessageError("bad_image", f"decoded {img.shape}, header says {(self.height_px, self.width_px)}")
        return img


@dataclass(frozen=True, kw_only=True)
class CameraInfo(Message):
    """The camera model as calibrated (a `frontend.camera.PinholeCamera`), published by the driver so the
    planner and front end never need the simulator's truth. Logged as `foxglove.CameraCalibration`.

    planar_motion: False when the tilt calibration measured the floor tilting under the robot (the
    front end then takes the general estimate for every relative pose; `PinholeCamera.planar_motion`)."""

    SCHEMA: ClassVar[str] = "visnav.CameraInfo.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.CameraCalibration"

    camera_id: str
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    height_m: float
    forward_offset_m: float
    dist_coeffs: tuple[float, ...]
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    planar_motion: bool = True

    def _validate(self) -> None:
        _ident("camera_id", self.camera_id)
        if not isinstance(self.planar_motion, bool):
            raise MessageError("bad_field", f"planar_motion must be a bool, got {self.planar_motion!r}")
        for n in ("width_px", "height_px"):
            _nonneg_int(n, getattr(self, n))
        for n in ("fx_px", "fy_px"):
            _positive(n, getattr(self, n))
        for n in ("cx_px", "cy_px", "height_m", "forward_offset_m", "pitch_rad", "roll_rad"):
            _finite(n, getattr(self, n))
        object.__setattr__(self, "dist_coeffs", tuple(self.dist_coeffs))
        if len(self.dist_coeffs) != 5:
            raise MessageError("bad_field", f"dist_coeffs must have 5 entries, got {len(self.dist_coeffs)}")
        for v in self.dist_coeffs:
            _finite("dist_coeffs", v)

    @classmethod
    def camera_fields(cls, camera: Any) -> dict[str, Any]:
        return {n: getattr(camera, n) for n in ("width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px",
                                                 "height_m", "forward_offset_m", "pitch_rad", "roll_rad")} | {
            "dist_coeffs": tuple(float(v) for v in camera.dist_coeffs),
            "planar_motion": bool(getattr(camera, "planar_motion", True))}

    def to_camera(self) -> Any:
        from frontend.camera import PinholeCamera

        return PinholeCamera(width_px=self.width_px, height_px=self.height_px, fx_px=self.fx_px, fy_px=self.fy_px,
                             cx_px=self.cx_px, cy_px=self.cy_px, height_m=self.height_m,
                             forward_offset_m=self.forward_offset_m, dist_coeffs=tuple(self.dist_coeffs),
                             pitch_rad=self.pitch_rad, roll_rad=self.roll_rad, planar_motion=self.planar_motion)

    def foxglove_fields(self) -> dict[str, Any]:
        fx, fy, cx, cy = self.fx_px, self.fy_px, self.cx_px, self.cy_px
        return {"timestamp": _fox_time(self.stamp_ns), "frame_id": self.camera_id, "width": self.width_px,
                "height": self.height_px, "distortion_model": "plumb_bob", "D": list(self.dist_coeffs),
                "K": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                "P": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}


@dataclass(frozen=True, kw_only=True)
class TargetRegistration(Message):
    """A target image and its id: the mission's input (seed slide 9)."""

    SCHEMA: ClassVar[str] = "visnav.TargetRegistration.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.CompressedImage"

    target_id: int
    format: ImageFormat
    width_px: int
    height_px: int
    data: bytes

    def _validate(self) -> None:
        _nonneg_int("target_id", self.target_id)
        _check_image("TargetRegistration", self.format, self.width_px, self.height_px, self.data)

    def foxglove_fields(self) -> dict[str, Any]:
        return {"timestamp": _fox_time(self.stamp_ns), "frame_id": f"target{self.target_id}"}

    def to_array(self) -> np.ndarray:
        return decode_image(self.data)


@dataclass(frozen=True, kw_only=True)
class Odometry(Message):
    """The driver's odometry reading for one motion (slide 32): X(from_index) -> X(from_index+1)."""

    SCHEMA: ClassVar[str] = "visnav.Odometry.v1"

    command_id: int
    from_index: int
    beta_rad: float
    dist_m: float
    sigma_beta_rad: float
    sigma_dist_m: float
    blocked: bool = False
    kidnapped: bool = False
    """True: the robot was relocated (X(from_index+1) is NOT connected to X(from_index); no factor)."""

    def _validate(self) -> None:
        _nonneg_int("command_id", self.command_id)
        _nonneg_int("from_index", self.from_index)
        if not isinstance(self.kidnapped, bool):
            raise MessageError("bad_field", "kidnapped must be a boolean")
        _finite("beta_rad", self.beta_rad)
        _finite("dist_m", self.dist_m)
        _positive("sigma_beta_rad", self.sigma_beta_rad)
        _positive("sigma_dist_m", self.sigma_dist_m)
        if not isinstance(self.blocked, bool):
            raise MessageError("bad_field", f"blocked must be a boolean, got {self.blocked!r}")

    def to_measurement(self) -> fm.OdometryStep:
        return fm.OdometryStep(fm.robot(self.from_index), fm.robot(self.from_index + 1), self.beta_rad,
                               self.dist_m, self.sigma_beta_rad, self.sigma_dist_m)


@dataclass(frozen=True, kw_only=True)
class Command(Message):
    """A command to the driver. The driver answers a CAPTURE with a CameraImage and a
    ROTATE/TRAVEL/MOVE with an Odometry carrying the same `command_id` (> 0).
    `meas_seq`: the seq of the last measurement this publisher sent before the command (-1: none),
    a barrier that lets the estimator order odometry after them deterministically."""

    SCHEMA: ClassVar[str] = "visnav.Command.v1"

    command_id: int
    kind: CommandKind
    beta_rad: float = 0.0
    dist_m: float = 0.0
    meas_seq: int = -1
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0

    def _validate(self) -> None:
        _nonneg_int("command_id", self.command_id)
        for n in ("x_m", "y_m", "theta_rad"):
            _finite(n, getattr(self, n))
        if self.command_id == 0:
            raise MessageError("bad_field", "command_id must be > 0 (0 marks unsolicited replies)")
        if not isinstance(self.kind, CommandKind):
            raise MessageError("bad_field", f"kind must be a CommandKind, got {self.kind!r}")
        _finite("beta_rad", self.beta_rad)
        _finite("dist_m", self.dist_m)
        if isinstance(self.meas_seq, bool) or not isinstance(self.meas_seq, int) or self.meas_seq < -1:
            raise MessageError("bad_field", f"meas_seq must be an integer >= -1, got {self.meas_seq!r}")


@dataclass(frozen=True, kw_only=True)
class MeasurementMsg(Message):
    """A front-end measurement for the estimator (a `factors.measurements` instance, validated there).
    `pose_index`: the publisher's robot pose index X(k) when it was made."""

    SCHEMA: ClassVar[str] = "visnav.Measurement.v1"

    pose_index: int
    measurement: Measurement

    def _validate(self) -> None:
        _nonneg_int("pose_index", self.pose_index)
        measurement_kind(self.measurement)

    @property
    def kind(self) -> str:
        return measurement_kind(self.measurement)


@dataclass(frozen=True, kw_only=True)
class TargetMatch(Message):
    """Target recognition on one image (slides 21, 27): the image at X(pose_index) vs target `target_id`."""

    SCHEMA: ClassVar[str] = "visnav.TargetMatch.v1"

    pose_index: int
    image_seq: int
    target_id: int
    verdict: MatchVerdict
    n_inliers: int
    score: float

    def _validate(self) -> None:
        _nonneg_int("pose_index", self.pose_index)
        _nonneg_int("image_seq", self.image_seq)
        _nonneg_int("target_id", self.target_id)
        _nonneg_int("n_inliers", self.n_inliers)
        if not isinstance(self.verdict, MatchVerdict):
            raise MessageError("bad_field", f"verdict must be a MatchVerdict, got {self.verdict!r}")
        _finite("score", self.score)


@dataclass(frozen=True, kw_only=True)
class PoseEstimate(Message):
    """The estimator's marginal of one node: pose in the reference frame and its (3, 3) covariance over
    (x, y, theta). `source_stamp_ns`: stamp of the newest measurement included (latency bookkeeping)."""

    SCHEMA: ClassVar[str] = "visnav.PoseEstimate.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.PoseInFrame"

    key: NodeKey
    x_m: float
    y_m: float
    theta_rad: float
    covariance: Cov3
    source_stamp_ns: int = 0

    def _validate(self) -> None:
        if not isinstance(self.key, NodeKey):
            raise MessageError("bad_field", f"key must be a NodeKey, got {self.key!r}")
        for n in ("x_m", "y_m", "theta_rad"):
            _finite(n, getattr(self, n))
        object.__setattr__(self, "covariance", _cov("PoseEstimate.covariance", self.covariance, 3))
        _nonneg_int("source_stamp_ns", self.source_stamp_ns)

    def foxglove_fields(self) -> dict[str, Any]:
        return {"timestamp": _fox_time(self.stamp_ns), "frame_id": REFERENCE_FRAME,
                "pose": _fox_pose(self.x_m, self.y_m, self.theta_rad)}

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x_m, self.y_m, self.theta_rad])


@dataclass(frozen=True, kw_only=True)
class TruthPose(Message):
    """Simulator truth of the robot pose X(pose_index), world frame: evaluation only, never used by nodes."""

    SCHEMA: ClassVar[str] = "visnav.TruthPose.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.PoseInFrame"

    pose_index: int
    x_m: float
    y_m: float
    theta_rad: float

    def _validate(self) -> None:
        _nonneg_int("pose_index", self.pose_index)
        for n in ("x_m", "y_m", "theta_rad"):
            _finite(n, getattr(self, n))

    def foxglove_fields(self) -> dict[str, Any]:
        return {"timestamp": _fox_time(self.stamp_ns), "frame_id": "world",
                "pose": _fox_pose(self.x_m, self.y_m, self.theta_rad)}


@dataclass(frozen=True, kw_only=True)
class TargetGraphMsg(Message):
    """The target graph (slide 39). `graph`: the JSON of `factors.graph.TargetGraph` (opaque here);
    `target_poses`: rows (target_id, x_m, y_m, theta_rad) and `edges`: rows (from_id, to_id), used to
    draw it as a `foxglove.SceneUpdate`."""

    SCHEMA: ClassVar[str] = "visnav.TargetGraph.v1"
    FOXGLOVE: ClassVar[str | None] = "foxglove.SceneUpdate"

    graph: dict
    target_poses: tuple[tuple[float, ...], ...] = ()
    edges: tuple[tuple[float, ...], ...] = ()

    def _validate(self) -> None:
        if not isinstance(self.graph, dict):
            raise MessageError("bad_field", "graph must be a JSON object")
        _check_numbers("graph", self.graph)
        for name, width in (("target_poses", 4), ("edges", 2)):
            rows = getattr(self, name)
            if not all(isinstance(r, (tuple, list)) and len(r) == width for r in rows):
                raise MessageError("bad_field", f"{name} rows must have {width} numbers")
            for r in rows:
                for v in r:
                    _finite(name, v)
            object.__setattr__(self, name, tuple(tuple(float(v) for v in r) for r in rows))

    def foxglove_fields(self) -> dict[str, Any]:
        poses = {int(r[0]): r for r in self.target_poses}
        stamp = _fox_time(self.stamp_ns)
        arrows = [{"pose": _fox_pose(x, y, th), "shaft_length": 0.25, "shaft_diameter": 0.03,
                   "head_length": 0.08, "head_diameter": 0.08, "color": {"r": 0.1, "g": 0.6, "b": 1.0, "a": 1.0}}
                  for _, x, y, th in self.target_poses]
        texts = [{"pose": _fox_pose(x, y + 0.1, 0.0), "billboard": True, "font_size": 14.0, "scale_invariant": True,
                  "color": {"r": 1, "g": 1, "b": 1, "a": 1}, "text": f"T{int(i)}"} for i, x, y, _ in self.target_poses]
        points = []
        for a, b in self.edges:
            if int(a) in poses and int(b) in poses:
                pa, pb = poses[int(a)], poses[int(b)]
                points += [{"x": pa[1], "y": pa[2], "z": 0.0}, {"x": pb[1], "y": pb[2], "z": 0.0}]
        lines = [{"type": 2, "pose": _fox_pose(0, 0, 0), "thickness": 0.02, "scale_invariant": False,
                  "points": points, "color": {"r": 1.0, "g": 0.8, "b": 0.1, "a": 1.0}, "colors": [], "indices": []}]
        entity = {"timestamp": stamp, "frame_id": REFERENCE_FRAME, "id": "target_graph",
                  "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                  "arrows": arrows, "cubes": [], "spheres": [], "cylinders": [], "lines": lines,
                  "triangles": [], "texts": texts, "models": []}
        return {"deletions": [], "entities": [entity]}


@dataclass(frozen=True, kw_only=True)
class NodeStatus(Message):
    """A node's heartbeat: state, mission phase, free-form numbers (`info`) and rejection counters."""

    SCHEMA: ClassVar[str] = "visnav.NodeStatus.v1"

    node: str
    state: NodeState
    phase: str = ""
    info: dict = dataclasses.field(default_factory=dict)
    counters: dict = dataclasses.field(default_factory=dict)

    def _validate(self) -> None:
        _ident("node", self.node)
        if not isinstance(self.state, NodeState):
            raise MessageError("bad_field", f"state must be a NodeState, got {self.state!r}")
        if not isinstance(self.phase, str) or len(self.phase) > 200:
            raise MessageError("bad_field", "phase must be a string of at most 200 characters")
        for name in ("info", "counters"):
            d = getattr(self, name)
            if not isinstance(d, dict):
                raise MessageError("bad_field", f"{name} must be an object")
            _check_numbers(name, d)


@dataclass(frozen=True, kw_only=True)
class GotoResult(Message):
    """Answer to a navigation request (slide 36): success, the target path followed, the final estimate."""

    SCHEMA: ClassVar[str] = "visnav.GotoResult.v1"

    target_id: int
    success: bool
    path: tuple[int, ...] = ()
    x_m: float = 0.0
    y_m: float = 0.0
    theta_rad: float = 0.0
    reason: str = ""

    def _validate(self) -> None:
        _nonneg_int("target_id", self.target_id)
        if not isinstance(self.success, bool):
            raise MessageError("bad_field", "success must be a boolean")
        for n in ("x_m", "y_m", "theta_rad"):
            _finite(n, getattr(self, n))
        object.__setattr__(self, "path", tuple(self.path))
        for p in self.path:
            _nonneg_int("path[]", p)


def _check_numbers(name: str, obj: Any, depth: int = 0) -> None:
    """Refuse NaN/inf anywhere in a nested JSON value (json.loads accepts 'NaN')."""
    if depth > 20:
        raise MessageError("bad_field", f"{name} is nested too deeply")
    if isinstance(obj, float) and not math.isfinite(obj):
        raise MessageError("non_finite", f"{name} contains a non-finite number")
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_numbers(f"{name}.{k}", v, depth + 1)
    elif isinstance(obj, list):
        for v in obj:
            _check_numbers(name, v, depth + 1)


MESSAGE_TYPES: tuple[type[Message], ...] = (CameraImage, CameraInfo, TargetRegistration, Odometry, Command, MeasurementMsg,
                                            TargetMatch, PoseEstimate, TruthPose, TargetGraphMsg, NodeStatus,
                                            GotoResult)
_BY_SCHEMA = {cls.SCHEMA: cls for cls in MESSAGE_TYPES}


# ------------------------------------------------------------------ encode/decode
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


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _field_from_json(cls: type, name: str, t: Any, v: Any) -> Any:
    if t is bytes:
        if not isinstance(v, str):
            _raise_type(name, v, "base64 string")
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
            _raise_type(name, v, "node key string")
        try:
            return NodeKey.parse(v)
        except MeasurementError as e:
            raise MessageError("bad_field", str(e)) from None
    if t is Measurement or name == "measurement":
        return measurement_from_dict(v)
    if t is float:
        _finite(name, v)
        return float(v)
    if t is int:
        if isinstance(v, bool) or not isinstance(v, int):
            _raise_type(name, v, "integer")
        return v
    if t is bool:
        if not isinstance(v, bool):
            _raise_type(name, v, "boolean")
        return v
    if t is str:
        if not isinstance(v, str):
            _raise_type(name, v, "string")
        return v
    if t is dict:
        if not isinstance(v, dict):
            _raise_type(name, v, "object")
        return v
    origin = typing.get_origin(t)
    if origin is tuple:
        if not isinstance(v, list):
            _raise_type(name, v, "array")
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
        cls = _BY_SCHEMA.get(schema)  # type: ignore[arg-type]
        if cls is None:
            raise MessageError("wrong_schema", f"unknown schema {schema!r}")
    elif schema != cls.SCHEMA:
        raise MessageError("wrong_schema", f"expected {cls.SCHEMA}, got {schema!r}")
    hints = _hints(cls)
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


# --------------------------------------------------------------------- JSON Schema
_FOX_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_FOX_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_FOX_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_FOX_EXTRA: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": {"timestamp": _FOX_TIME, "frame_id": {"type": "string"}},
    "foxglove.PoseInFrame": {"timestamp": _FOX_TIME, "frame_id": {"type": "string"},
                             "pose": {"type": "object", "properties": {"position": _FOX_VEC,
                                                                       "orientation": _FOX_QUAT}}},
    "foxglove.CameraCalibration": {"timestamp": _FOX_TIME, "frame_id": {"type": "string"},
                                   "width": {"type": "integer"}, "height": {"type": "integer"},
                                   "distortion_model": {"type": "string"},
                                   **{k: {"type": "array", "items": {"type": "number"}} for k in "DKRP"}},
    "foxglove.SceneUpdate": {"deletions": {"type": "array", "items": {"type": "object"}},
                             "entities": {"type": "array", "items": {"type": "object"}}},
}


def _json_type(name: str, t: Any) -> dict[str, Any]:
    if t is bytes:
        return {"type": "string", "contentEncoding": "base64"}
    if isinstance(t, type) and issubclass(t, enum.Enum):
        return {"type": "string", "enum": [e.value for e in t]}
    if t is NodeKey:
        return {"type": "string", "pattern": "^[xrt][0-9]+$"}
    if t is float:
        return {"type": "number"}
    if t is int:
        return {"type": "integer"}
    if t is bool:
        return {"type": "boolean"}
    if t is str:
        return {"type": "string"}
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
    hints = _hints(cls)
    props: dict[str, Any] = {"schema": {"type": "string", "const": cls.SCHEMA}}
    required = ["schema"]
    for f in dataclasses.fields(cls):
        props[f.name] = _json_type(f.name, hints[f.name])
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    if cls.FOXGLOVE:
        props.update(_FOX_EXTRA[cls.FOXGLOVE])
        if cls.FOXGLOVE == "foxglove.CompressedImage":
            props["format"] = {"type": "string", "enum": [e.value for e in ImageFormat]}
    return {"$id": cls.SCHEMA, "title": cls.FOXGLOVE or cls.SCHEMA, "description": (cls.__doc__ or "").strip(),
            "type": "object", "properties": props, "required": required}


def log_schema_name(cls: type[Message]) -> str:
    """MCAP schema name: the Foxglove well-known type when there is one, else the versioned visnav name."""
    return cls.FOXGLOVE or cls.SCHEMA


def now_ns() -> int:
    return time.time_ns()


# --------------------------------------------------------------------- topics
@dataclass(frozen=True)
class TopicSpec:
    """One topic below `visnav/<robot_id>/`: its key suffix ('*' matches one chunk), message type, and
    whether it is reliable with blocking congestion control (False: may drop under load, drops counted)."""

    suffix: str
    message: type[Message]
    reliable: bool = True


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("camera/image", CameraImage, reliable=False),
    TopicSpec("camera/capture", CameraImage),
    TopicSpec("camera/info", CameraInfo),
    TopicSpec("camera/levelled", CameraInfo),
    TopicSpec("targets/image", TargetRegistration),
    TopicSpec("odometry", Odometry),
    TopicSpec("cmd", Command),
    TopicSpec("meas/*", MeasurementMsg),
    TopicSpec("estimator/applied", MeasurementMsg),
    TopicSpec("frontend/match", TargetMatch),
    TopicSpec("estimate/pose", PoseEstimate),
    TopicSpec("truth/pose", TruthPose),
    TopicSpec("map/target_graph", TargetGraphMsg),
    TopicSpec("status/*", NodeStatus),
    TopicSpec("goto/result", GotoResult),
)
SETUP_QUERYABLE = "driver/setup"
GRAPH_QUERYABLE = "graph"
ESTIMATE_QUERYABLE = "estimate"
GOTO_QUERYABLE = "goto"
ALIVE_PREFIX = "alive"


def topic_key(robot_id: str, suffix: str) -> str:
    return f"visnav/{robot_id}/{suffix}"


def spec_for_key(key: str) -> TopicSpec | None:
    """The topic spec a concrete key `visnav/<robot>/<suffix>` belongs to, or None."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "visnav":
        return None
    rest = parts[2:]
    for spec in TOPICS:
        sp = spec.suffix.split("/")
        if len(sp) == len(rest) and all(a == "*" or a == b for a, b in zip(sp, rest)):
            return spec
    return None


class SequenceTracker:
    """Per-(key, publisher) forward-moving sequence numbers: duplicates and stale messages dropped, gaps
    counted. A restarted node uses a new publisher name, so its seq restarting at 0 is not stale."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], int] = {}
        self.duplicates = 0
        self.gaps = 0
        self.missing = 0

    def accept(self, key: str, publisher: str, seq: int) -> bool:
        k = (key, publisher)
        last = self._last.get(k)
        if last is not None and seq <= last:
            self.duplicates += 1
            return False
        if last is not None and seq > last + 1:
            self.gaps += 1
            self.missing += seq - last - 1
        self._last[k] = seq
        return True
