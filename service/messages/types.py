"""The bus message types: frozen dataclasses, validated on construction.

Every message carries the header fields of `Message` and names its own versioned schema
(`SCHEMA`, e.g. "visnav.Odometry.v1"); `FOXGLOVE` names the Foxglove well-known type its payload
also is, whose derived fields `foxglove_fields` returns. Frames and units: the reference frame
"ref" in metres and radians; `stamp_ns` is integer unix nanoseconds (the MCAP `log_time`).
"""

from __future__ import annotations

import dataclasses
import time
import typing
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from factors import measurements as fm
from factors.measurements import Measurement, NodeKey
from service.messages import foxglove as fox
from service.messages.enums import CommandKind, ImageFormat, NodeState
from service.messages.images import check_image, decode_image
from service.messages.measurement_wire import measurement_kind
from service.messages.validate import (
    Cov3,
    MessageError,
    check_bool,
    check_finite,
    check_ident,
    check_nonneg_int,
    check_numbers,
    check_positive,
    checked_covariance,
)


def now_ns() -> int:
    return time.time_ns()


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
        check_ident("robot_id", self.robot_id)
        check_ident("publisher", self.publisher)
        check_nonneg_int("seq", self.seq)
        check_nonneg_int("stamp_ns", self.stamp_ns)
        self._validate()

    def _validate(self) -> None:  # per-message checks
        pass

    def foxglove_fields(self) -> dict[str, Any]:
        """Derived fields that make the payload a Foxglove well-known type (ignored on decode)."""
        return {}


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
        check_ident("camera_id", self.camera_id)
        check_nonneg_int("pose_index", self.pose_index)
        check_nonneg_int("command_id", self.command_id)
        check_image("CameraImage", self.format, self.width_px, self.height_px, self.data)

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.compressed_image(self.stamp_ns, self.camera_id)

    def to_array(self) -> np.ndarray:
        img = decode_image(self.data)
        if img.shape != (self.height_px, self.width_px):
            raise MessageError("bad_image", f"decoded {img.shape}, header says {(self.height_px, self.width_px)}")
        return img


_CAMERA_SCALARS = ("width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "height_m", "forward_offset_m",
                   "pitch_rad", "roll_rad")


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
        check_ident("camera_id", self.camera_id)
        if not isinstance(self.planar_motion, bool):
            raise MessageError("bad_field", f"planar_motion must be a bool, got {self.planar_motion!r}")
        for n in ("width_px", "height_px"):
            check_nonneg_int(n, getattr(self, n))
        for n in ("fx_px", "fy_px"):
            check_positive(n, getattr(self, n))
        for n in ("cx_px", "cy_px", "height_m", "forward_offset_m", "pitch_rad", "roll_rad"):
            check_finite(n, getattr(self, n))
        object.__setattr__(self, "dist_coeffs", tuple(self.dist_coeffs))
        if len(self.dist_coeffs) != 5:
            raise MessageError("bad_field", f"dist_coeffs must have 5 entries, got {len(self.dist_coeffs)}")
        for v in self.dist_coeffs:
            check_finite("dist_coeffs", v)

    @classmethod
    def camera_fields(cls, camera: Any) -> dict[str, Any]:
        """The fields describing `camera` (a `PinholeCamera`), to build a CameraInfo with."""
        return {n: getattr(camera, n) for n in _CAMERA_SCALARS} | {
            "dist_coeffs": tuple(float(v) for v in camera.dist_coeffs),
            "planar_motion": bool(getattr(camera, "planar_motion", True))}

    def to_camera(self) -> Any:
        from frontend.camera import PinholeCamera

        return PinholeCamera(width_px=self.width_px, height_px=self.height_px, fx_px=self.fx_px, fy_px=self.fy_px,
                             cx_px=self.cx_px, cy_px=self.cy_px, height_m=self.height_m,
                             forward_offset_m=self.forward_offset_m, dist_coeffs=tuple(self.dist_coeffs),
                             pitch_rad=self.pitch_rad, roll_rad=self.roll_rad, planar_motion=self.planar_motion)

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.camera_calibration(self.stamp_ns, self.camera_id, self.width_px, self.height_px, self.fx_px,
                                      self.fy_px, self.cx_px, self.cy_px, self.dist_coeffs)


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
        check_nonneg_int("target_id", self.target_id)
        check_image("TargetRegistration", self.format, self.width_px, self.height_px, self.data)

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.compressed_image(self.stamp_ns, f"target{self.target_id}")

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
        check_nonneg_int("command_id", self.command_id)
        check_nonneg_int("from_index", self.from_index)
        check_bool("kidnapped", self.kidnapped)
        check_finite("beta_rad", self.beta_rad)
        check_finite("dist_m", self.dist_m)
        check_positive("sigma_beta_rad", self.sigma_beta_rad)
        check_positive("sigma_dist_m", self.sigma_dist_m)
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
        check_nonneg_int("command_id", self.command_id)
        for n in ("x_m", "y_m", "theta_rad"):
            check_finite(n, getattr(self, n))
        if self.command_id == 0:
            raise MessageError("bad_field", "command_id must be > 0 (0 marks unsolicited replies)")
        if not isinstance(self.kind, CommandKind):
            raise MessageError("bad_field", f"kind must be a CommandKind, got {self.kind!r}")
        check_finite("beta_rad", self.beta_rad)
        check_finite("dist_m", self.dist_m)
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
        check_nonneg_int("pose_index", self.pose_index)
        measurement_kind(self.measurement)

    @property
    def kind(self) -> str:
        return measurement_kind(self.measurement)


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
            check_finite(n, getattr(self, n))
        object.__setattr__(self, "covariance", checked_covariance("PoseEstimate.covariance", self.covariance, 3))
        check_nonneg_int("source_stamp_ns", self.source_stamp_ns)

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.pose_in_frame(self.stamp_ns, fox.REFERENCE_FRAME, self.x_m, self.y_m, self.theta_rad)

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
        check_nonneg_int("pose_index", self.pose_index)
        for n in ("x_m", "y_m", "theta_rad"):
            check_finite(n, getattr(self, n))

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.pose_in_frame(self.stamp_ns, fox.WORLD_FRAME, self.x_m, self.y_m, self.theta_rad)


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
        check_numbers("graph", self.graph)
        for name, width in (("target_poses", 4), ("edges", 2)):
            rows = getattr(self, name)
            if not all(isinstance(r, (tuple, list)) and len(r) == width for r in rows):
                raise MessageError("bad_field", f"{name} rows must have {width} numbers")
            for r in rows:
                for v in r:
                    check_finite(name, v)
            object.__setattr__(self, name, tuple(tuple(float(v) for v in r) for r in rows))

    def foxglove_fields(self) -> dict[str, Any]:
        return fox.target_graph_scene(self.stamp_ns, self.target_poses, self.edges)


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
        check_ident("node", self.node)
        if not isinstance(self.state, NodeState):
            raise MessageError("bad_field", f"state must be a NodeState, got {self.state!r}")
        if not isinstance(self.phase, str) or len(self.phase) > 200:
            raise MessageError("bad_field", "phase must be a string of at most 200 characters")
        for name in ("info", "counters"):
            d = getattr(self, name)
            if not isinstance(d, dict):
                raise MessageError("bad_field", f"{name} must be an object")
            check_numbers(name, d)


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
        check_nonneg_int("target_id", self.target_id)
        check_bool("success", self.success)
        for n in ("x_m", "y_m", "theta_rad"):
            check_finite(n, getattr(self, n))
        object.__setattr__(self, "path", tuple(self.path))
        for p in self.path:
            check_nonneg_int("path[]", p)


MESSAGE_TYPES: tuple[type[Message], ...] = (CameraImage, CameraInfo, TargetRegistration, Odometry, Command,
                                            MeasurementMsg, PoseEstimate, TruthPose, TargetGraphMsg,
                                            NodeStatus, GotoResult)
BY_SCHEMA: dict[str, type[Message]] = {cls.SCHEMA: cls for cls in MESSAGE_TYPES}

_HINTS: dict[type, dict[str, Any]] = {}


def field_types(cls: type) -> dict[str, Any]:
    """`typing.get_type_hints(cls)`, cached (the codec and the schema look fields' types up per message)."""
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]
