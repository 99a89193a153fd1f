"""The live Foxglove WebSocket server (`--foxglove HOST:PORT`): the run's topics as they happen.

Every bus message is forwarded byte-for-byte on a channel named like its MCAP log channel (the Zenoh
key) under the same schema (`service.messages.json_schema`, schema name `foxglove.*` where Foxglove has
a type), so Foxglove shows a live run and its log alike. The room map (`foxglove.Grid`) and walls come
from the runner (`publish_json`). Derived live-only channels: `live/robot` (newest robot estimate
with its 2-sigma ellipse, `foxglove.SceneUpdate`), `live/pose_sigma` (its sigmas, for a Plot),
`live/plan` (a progress event's `waypoints` [[x_m, y_m], ...] when the mission reports its planned
path, else the line from the robot to the mission's current goal) and `live/frames` (the
`foxglove.FrameTransform` world -> ref from the simulator truth at the pose tied to the reference, so
truth and estimates share a frame; evaluation only, like the truth topic).

Channels of the fixed topics are advertised before the server accepts a client (a client subscribes
before the first message); state topics (`LATCHED`) are re-sent when a client subscribes.

Cost on the image path: the live node subscribes without validation (the bytes are forwarded, not
decoded) and a channel nobody subscribed to is skipped (`bench/live.py` measures it).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

import foxglove
import foxglove.websocket

from factors.measurements import NodeKind, PoseCoincidence
from service.live.scene import (
    GRID_SCHEMA,
    SCENE_SCHEMA,
    SIGMA_SCHEMA,
    TRANSFORM_SCHEMA,
    path_scene,
    reference_transform,
    robot_scene,
    schema_bytes,
    sigma_message,
)
from service.messages import (
    MeasurementMsg,
    MessageError,
    NodeStatus,
    PoseEstimate,
    TruthPose,
    decode,
    json_schema,
    log_schema_name,
    spec_for_key,
)
from visnav.errors import VisnavError

log = logging.getLogger(__name__)

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
DERIVED_TOPICS = {"live/robot": SCENE_SCHEMA, "live/pose_sigma": SIGMA_SCHEMA, "live/plan": SCENE_SCHEMA,
                  "live/frames": TRANSFORM_SCHEMA}
_DERIVE_FROM = ("estimate/pose", "status/planner", "truth/pose", "meas/mission")
LATCHED = ("map/target_graph", "map/room_grid", "map/room_walls", "camera/info", "camera/levelled", "live/frames",
           "live/robot", "live/pose_sigma", "estimate/pose")
"""State topics: a client that subscribes late gets the newest message again (the graph and the map change
rarely, and the robot may stand still for long: without this a client joining mid-run would see none until
the next change; a replay's last estimate can come before a client's subscription)."""
_GOAL_EVENTS = ("explore", "target-approach")


class LiveAddressError(VisnavError, ValueError):
    """A `--foxglove` address is not HOST:PORT (or PORT) with a port in 0..65535."""


def parse_address(text: str | None) -> tuple[str, int]:
    """'HOST:PORT', ':PORT', 'PORT' or None/'' (defaults, loopback 127.0.0.1:8765) -> (host, port)."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port)
    except ValueError:
        raise LiveAddressError(f"--foxglove {text!r}: the port must be a number (HOST:PORT)") from None
    if not 0 <= p <= 65535:
        raise LiveAddressError(f"--foxglove {text!r}: port {p} is outside 0..65535")
    return host, p


def _schema_for(topic: str, schema_name: str = "") -> tuple[str, bytes]:
    spec = spec_for_key(topic)
    if spec is not None:
        return log_schema_name(spec.message), json.dumps(json_schema(spec.message)).encode()
    if schema_name in (GRID_SCHEMA, SCENE_SCHEMA, SIGMA_SCHEMA, TRANSFORM_SCHEMA):
        return schema_name, schema_bytes(schema_name)
    return schema_name or "visnav.Raw.v1", b""


class LiveServer:
    """A Foxglove WebSocket server on its own SDK context (only what visnav publishes here goes out)."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, robot_id: str = "r1",
                 channels: dict[str, str] | None = None):
        """The channels exist before the server accepts a client: `channels` (topic -> schema name: a
        replay's log) and the derived ones, else the bus's fixed topics. A channel made while a client is
        connected is advertised to it a moment before the SDK takes subscriptions to it, and a client
        that subscribed at once was refused ("attempted to subscribe to unknown channel")."""
        self.robot_id = robot_id
        self._ctx = foxglove.Context()
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._channels: dict[str, foxglove.Channel] = {}
        self._lock = threading.Lock()
        if channels is None:
            self._fixed_channels()
        else:
            self.advertise(channels)
        try:
            self._server = foxglove.start_server(name="visnav", host=host, port=port, context=self._ctx,
                                                 server_listener=_Listener(self))
        except RuntimeError as e:
            raise LiveAddressError(f"cannot start the Foxglove server on {host}:{port}: {e}") from None
        self.host, self.port = host, int(self._server.port)
        self._newest_robot = -1
        self._robot_xy: tuple[float, float] | None = None
        self._truth: dict[int, tuple[float, float, float]] = {}
        self._ref_index: int | None = None
        self.published = 0
        log.info("Foxglove live server on %s", self.url)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def key(self, suffix: str) -> str:
        return f"visnav/{self.robot_id}/{suffix}"

    # ------------------------------------------------------------ channels
    def channel(self, topic: str, schema_name: str = "") -> foxglove.Channel:
        ch = self._channels.get(topic)
        if ch is None:
            with self._lock:
                ch = self._channels.get(topic)
                if ch is None:
                    name, data = _schema_for(topic, schema_name)
                    ch = foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                                          message_encoding="json", context=self._ctx)
                    self._channels[topic] = ch
        return ch

    def advertise(self, topics: dict[str, str]) -> None:
        """Create channels and the derived ones (a replay's server: every topic of the log)."""
        for topic, schema_name in topics.items():
            self.channel(topic, schema_name)
        for suffix, schema_name in DERIVED_TOPICS.items():
            self.channel(self.key(suffix), schema_name)

    @property
    def topics(self) -> list[str]:
        return sorted(self._channels)

    # ------------------------------------------------------------ publishing
    def publish(self, topic: str, payload: bytes, log_time_ns: int, schema_name: str = "") -> None:
        """Forward one logged/bus payload as it is; derive the live-only channels from it."""
        ch = self.channel(topic, schema_name)
        suffix = topic.split("/", 2)[-1]
        if suffix in LATCHED:
            self._latest[topic] = (payload, int(log_time_ns))
        if ch.has_sinks():
            ch.log(payload, log_time=int(log_time_ns))
            self.published += 1
        if suffix in _DERIVE_FROM:
            self._derive(topic, payload)

    def publish_json(self, suffix: str, schema_name: str, msg: dict[str, Any], log_time_ns: int) -> None:
        topic = self.key(suffix)
        ch = self.channel(topic, schema_name)
        payload = json.dumps(msg, separators=(",", ":")).encode()
        if suffix in LATCHED:
            self._latest[topic] = (payload, int(log_time_ns))
        if ch.has_sinks():
            ch.log(payload, log_time=int(log_time_ns))
            self.published += 1

    def resend(self, topic: str) -> None:
        """A client subscribed to `topic`: send its newest state message again."""
        last = self._latest.get(topic)
        ch = self._channels.get(topic)
        if last is not None and ch is not None:
            ch.log(last[0], log_time=last[1])

    def _derive(self, topic: str, payload: bytes) -> None:
        try:
            msg = decode(payload)
        except MessageError:
            return
        if isinstance(msg, PoseEstimate) and msg.key.kind is NodeKind.ROBOT and msg.key.index >= self._newest_robot:
            self._newest_robot = msg.key.index
            self._robot_xy = (msg.x_m, msg.y_m)
            self.publish_json("live/robot", SCENE_SCHEMA,
                              robot_scene(msg.x_m, msg.y_m, msg.theta_rad, msg.covariance, msg.stamp_ns), msg.stamp_ns)
            self.publish_json("live/pose_sigma", SIGMA_SCHEMA, sigma_message(str(msg.key), msg.covariance,
                                                                              msg.stamp_ns), msg.stamp_ns)
        elif isinstance(msg, TruthPose):
            self._truth.setdefault(msg.pose_index, (msg.x_m, msg.y_m, msg.theta_rad))
            self._publish_reference(msg.stamp_ns)
        elif isinstance(msg, MeasurementMsg) and self._ref_index is None:
            m = msg.measurement
            if isinstance(m, PoseCoincidence) and m.to_key.kind is NodeKind.REFERENCE:
                self._ref_index = m.from_key.index
                self._publish_reference(msg.stamp_ns)
        elif isinstance(msg, NodeStatus) and _waypoints(msg.info.get("waypoints")):
            self.publish_json("live/plan", SCENE_SCHEMA, path_scene(msg.info["waypoints"], msg.stamp_ns), msg.stamp_ns)
        elif isinstance(msg, NodeStatus) and msg.phase in _GOAL_EVENTS and self._robot_xy is not None:
            goal = (msg.info.get("x_m"), msg.info.get("y_m"))
            if all(isinstance(v, (int, float)) for v in goal):
                self.publish_json("live/plan", SCENE_SCHEMA, path_scene([self._robot_xy, goal], msg.stamp_ns),
                                  msg.stamp_ns)

    def _publish_reference(self, stamp_ns: int) -> None:
        ref = self._truth.get(self._ref_index) if self._ref_index is not None else None
        if ref is not None:
            self.publish_json("live/frames", TRANSFORM_SCHEMA, reference_transform(ref, stamp_ns), stamp_ns)

    # ------------------------------------------------------------ bus
    def attach(self, node: Any) -> None:
        """Forward everything on `visnav/<robot>/**` seen by `node` (a `service.bus.NodeBus`), unvalidated:
        the bytes go out as they came (the nodes that act on them validate)."""
        import time

        self._fixed_channels()

        def on_raw(key: str, payload: bytes) -> None:
            self.publish(key, payload, time.time_ns())

        node.subscribe("**", on_raw, validate=False)

    def _fixed_channels(self) -> None:
        """Channels of the bus's fixed topics, the derived ones and the runner's map, before their first
        message (a client can subscribe before anything is sent)."""
        from service.messages import TOPICS

        for spec in TOPICS:
            if "*" not in spec.suffix:
                self.channel(self.key(spec.suffix))
        for suffix, schema_name in {**DERIVED_TOPICS, "map/room_grid": GRID_SCHEMA,
                                    "map/room_walls": SCENE_SCHEMA}.items():
            self.channel(self.key(suffix), schema_name)

    def close(self) -> None:
        self._server.stop()
        self._ctx = None
        log.info("Foxglove live server on %s stopped (%d messages sent)", self.url, self.published)


def _waypoints(v: Any) -> bool:
    """A progress event's `waypoints`: [[x_m, y_m], ...] of a planned path (the mission's `plan` event)."""
    return isinstance(v, list) and len(v) >= 2 and all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) for c in p) for p in v)


class _Listener(foxglove.websocket.ServerListener):
    """foxglove `ServerListener`: re-send state topics to a client that subscribes to them."""

    def __init__(self, live: LiveServer):
        self.live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic.split("/", 2)[-1] in LATCHED:
            threading.Thread(target=self.live.resend, args=(channel.topic,), daemon=True).start()
