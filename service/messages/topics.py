"""The key layout below `visnav/<robot_id>/`: which message type each topic carries, and the queryables."""

from __future__ import annotations

from dataclasses import dataclass

from service.messages.types import (
    CameraImage,
    CameraInfo,
    Command,
    GotoResult,
    MeasurementMsg,
    Message,
    NodeStatus,
    Odometry,
    PoseEstimate,
    TargetGraphMsg,
    TargetRegistration,
    TruthPose,
)

KEY_ROOT = "visnav"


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
    return f"{KEY_ROOT}/{robot_id}/{suffix}"


def spec_for_key(key: str) -> TopicSpec | None:
    """The topic spec a concrete key `visnav/<robot>/<suffix>` belongs to, or None."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != KEY_ROOT:
        return None
    rest = parts[2:]
    for spec in TOPICS:
        sp = spec.suffix.split("/")
        if len(sp) == len(rest) and all(a == "*" or a == b for a, b in zip(sp, rest, strict=True)):
            return spec
    return None
