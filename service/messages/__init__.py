"""Typed bus messages: one schema source for the Zenoh wire and the MCAP log.

What crosses the bus: camera images, odometry, motion commands, front-end measurements
(odometry steps, relative pose, range, pose coincidence, priors), pose estimates with
covariance, target registrations (the mission's input), the target graph and node status.

Encoding: JSON described by a JSON Schema generated from the dataclass, the same bytes on the
wire and in the log (the recorder writes the payload it received, untouched). Foxglove opens
`jsonschema` channels without generated code and recognises its well-known types by schema name,
so images are logged as `foxglove.CompressedImage`, poses as `foxglove.PoseInFrame`, the target
graph as `foxglove.SceneUpdate` (docs/decisions/0024-json-wire-format.md).

Modules: `types` (the message dataclasses), `enums`, `validate` (field checks, `MessageError`),
`images` (JPEG/PNG payloads), `measurement_wire` (measurements inside messages), `foxglove`
(well-known-type fields), `codec` (encode/decode), `schema` (JSON Schema), `topics` (key layout),
`sequence` (per-publisher sequence check). Everything public is re-exported here.
"""

from service.messages.codec import MAX_PAYLOAD_BYTES, decode, encode, to_json_dict
from service.messages.enums import CommandKind, ImageFormat, NodeState
from service.messages.foxglove import REFERENCE_FRAME, WORLD_FRAME
from service.messages.images import MAX_IMAGE_SIDE_PX, decode_image, encode_image
from service.messages.measurement_wire import (
                                               MEASUREMENT_TYPES,
                                               measurement_from_dict,
                                               measurement_kind,
                                               measurement_to_dict,
)
from service.messages.schema import json_schema, log_schema_name
from service.messages.sequence import SequenceTracker
from service.messages.topics import (
                                               ALIVE_PREFIX,
                                               ESTIMATE_QUERYABLE,
                                               GOTO_QUERYABLE,
                                               GRAPH_QUERYABLE,
                                               KEY_ROOT,
                                               SETUP_QUERYABLE,
                                               TOPICS,
                                               TopicSpec,
                                               spec_for_key,
                                               topic_key,
)
from service.messages.types import (
                                               MESSAGE_TYPES,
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
                                               now_ns,
)
from service.messages.validate import Cov3, MessageError

__all__ = [
    "ALIVE_PREFIX", "CameraImage", "CameraInfo", "Command", "CommandKind", "Cov3", "ESTIMATE_QUERYABLE",
    "GOTO_QUERYABLE", "GRAPH_QUERYABLE", "GotoResult", "ImageFormat", "KEY_ROOT", "MAX_IMAGE_SIDE_PX",
    "MAX_PAYLOAD_BYTES", "MEASUREMENT_TYPES", "MESSAGE_TYPES", "MeasurementMsg", "Message",
    "MessageError", "NodeState", "NodeStatus", "Odometry", "PoseEstimate", "REFERENCE_FRAME", "SETUP_QUERYABLE",
    "SequenceTracker", "TOPICS", "TargetGraphMsg", "TargetRegistration", "TopicSpec", "TruthPose",
    "WORLD_FRAME", "decode", "decode_image", "encode", "encode_image", "json_schema", "log_schema_name",
    "measurement_from_dict", "measurement_kind", "measurement_to_dict", "now_ns", "spec_for_key", "to_json_dict",
    "topic_key",
]
