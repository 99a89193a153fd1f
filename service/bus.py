"""The Zenoh bus: the one place that builds the Zenoh config, typed publishers, validating subscribers.

DESIGN.md "When it outgrows one machine": nodes are Zenoh participants; the
same code runs in one process (one embedded peer, loopback only) or as separate
processes and machines joined through `zenohd` routers with TLS and ACL (a Zenoh
config file passed through). No home-made transport.

- `build_zenoh_config(settings)`: default peer mode, multicast scouting off,
  listening only where told (no endpoint at all by default: no port opens);
  `listen`/`connect` endpoints; or a Zenoh JSON5 file (routers, TLS, access
  control) with listen/connect applied on top.
- `Bus`: one Zenoh session per process; `Bus.node(name)` gives a `NodeBus`, the
  identity of one node instance (publisher name `<name>-<6 hex>`), its counters,
  its liveliness token `visnav/<robot>/alive/<name>`, and ONE worker thread.
  `NodeBus.claim()` makes a node unique per robot id (`service.node_claim`).
  Zenoh callbacks only enqueue raw bytes (GOTCHAS: callbacks run on a Zenoh
  thread and the GIL makes heavy work there slow everyone); the worker decodes,
  validates, checks sequence numbers and calls the handlers, so a node's
  handlers never run concurrently.
- Reliability: every topic but `camera/image` is RELIABLE with
  CongestionControl.BLOCK (nothing valid is lost); images use DROP on the
  publisher and a bounded queue in the subscriber that drops the oldest, every
  drop counted in `Counters.dropped`.
- Bad payloads are refused with a logged reason and counted per reason; the
  node keeps running.
- Query replies and selector parameters: `service.bus_query` (re-exported here).
"""

from __future__ import annotations

import collections
import json
import logging
import re
import struct
import threading
import time
import uuid
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from service.bus_query import KEEP_QUERY
from service.bus_query import finish_query as finish_query
from service.bus_query import query_params as query_params
from service.bus_query import reply_error as reply_error
from service.bus_query import reply_json as reply_json
from service.config import BusSettings
from service.messages import (
    ALIVE_PREFIX,
    Message,
    MessageError,
    SequenceTracker,
    TopicSpec,
    decode,
    encode,
    now_ns,
    spec_for_key,
    topic_key,
)
from visnav.errors import VisnavError

log = logging.getLogger(__name__)

MAX_PENDING_IMAGES = 4
"""A subscriber keeps at most this many undelivered images; older ones are dropped (and counted)."""


class BusError(VisnavError, RuntimeError):
    """The bus could not be opened or a request got no answer."""


class DuplicateNodeError(BusError):
    """Another instance of a node that must be unique per robot id (driver, estimator, planner) is on the bus."""


def zenoh_reason(e: BaseException) -> str:
    """Zenoh's error text on one line, without the Rust source locations it appends."""
    text = re.sub(r"\s+at\s+\S+\.rs:\d+\.?", "", str(e))
    return " ".join(text.split())


def build_zenoh_config(settings: BusSettings) -> zenoh.Config:
    """The Zenoh session config for `settings` (see `service.config.BusSettings`)."""
    if settings.zenoh_config:
        try:
            cfg = zenoh.Config.from_file(settings.zenoh_config)
        except zenoh.ZError as e:  # the parser's message
            raise BusError(f"cannot read Zenoh config {settings.zenoh_config}: {zenoh_reason(e)}") from None
    else:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps("peer"))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        # No listen endpoint unless asked: the embedded default opens no port (an empty list, not an
        # absent key: Zenoh's own default listens on tcp/[::]:0).
        cfg.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.zenoh_config and settings.listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    return cfg


@dataclass
class Counters:
    """What a node saw on the bus. `rejected`: reason -> count (see `MessageError.reason`)."""

    received: int = 0
    accepted: int = 0
    duplicates: int = 0
    gaps: int = 0
    missing: int = 0
    dropped: int = 0
    handler_errors: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    published: dict[str, int] = field(default_factory=dict)

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        return {"received": self.received, "accepted": self.accepted, "duplicates": self.duplicates,
                "gaps": self.gaps, "missing": self.missing, "dropped": self.dropped,
                "handler_errors": self.handler_errors, "rejected": dict(self.rejected),
                "rejected_total": self.rejected_total}


_OPEN: weakref.WeakSet[Bus] = weakref.WeakSet()


def close_open_buses() -> int:
    """Close every Bus of this process still open (the CLI's last step: a session left open by a failed
    start-up hangs the interpreter's exit). Returns how many were open."""
    buses = list(_OPEN)
    for b in buses:
        b.close()
    return len(buses)


class Bus:
    """One Zenoh session for this process. Close it (or use `with`): an open session can hang exit."""

    def __init__(self, robot_id: str, settings: BusSettings | None = None):
        self.robot_id = robot_id
        self.settings = settings or BusSettings()
        zcfg = build_zenoh_config(self.settings)  # raises its own BusError naming the file
        try:
            self.session = zenoh.open(zcfg)
        except zenoh.ZError as e:
            hint = ""
            if "Unable to connect" in str(e):
                hint = ("; the router is not up there or refused this process's credentials (certificate, "
                        "user/password of the role)")
            where = f"config {self.settings.zenoh_config}, " if self.settings.zenoh_config else ""
            raise BusError(f"cannot open the Zenoh session ({where}listen {list(self.settings.listen)}, connect "
                           f"{list(self.settings.connect)}): {zenoh_reason(e)}{hint}") from None
        self._nodes: list[NodeBus] = []
        _OPEN.add(self)
        log.debug("bus open: robot %s, listen %s, connect %s", robot_id, self.settings.listen, self.settings.connect)

    def key(self, suffix: str) -> str:
        return topic_key(self.robot_id, suffix)

    def node(self, name: str) -> NodeBus:
        n = NodeBus(self, name)
        self._nodes.append(n)
        return n

    def sent_reliable(self, exclude: NodeBus | None = None) -> dict[tuple[str, str], int]:
        """(key, publisher id) -> last seq sent on a reliable topic, over this process's nodes but `exclude`."""
        sent: dict[tuple[str, str], int] = {}
        for n in list(self._nodes):
            if n is not exclude:
                sent.update(n.sent_reliable())
        return sent

    # ---------------------------------------------------------------- queries
    def query(self, suffix: str, params: dict[str, Any] | None = None, payload: bytes | None = None,
              timeout_s: float = 5.0) -> list[bytes]:
        """`get` on `visnav/<robot>/<suffix>?k=v;...`; the replies' payloads ([] when nobody answered in time;
        error replies raise BusError)."""
        selector = self.key(suffix)
        if params:
            selector += "?" + ";".join(f"{k}={v}" for k, v in params.items())
        out: list[bytes] = []
        errors: list[str] = []
        # No consolidation: several replies on one key (setup: camera + targets) must all arrive.
        kwargs: dict[str, Any] = {"timeout": timeout_s, "consolidation": zenoh.ConsolidationMode.NONE}
        if payload is not None:
            kwargs["payload"] = payload
        for reply in self.session.get(selector, **kwargs):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
            else:
                text = reply.err.payload.to_bytes().decode(errors="replace")
                if text != "Timeout":  # Zenoh's own end-of-wait marker: no answer, not an error
                    errors.append(text)
        if errors and not out:
            raise BusError(f"query {selector} failed: {'; '.join(errors)}")
        return out

    def alive(self) -> set[str]:
        """Names of the nodes whose liveliness token is visible now."""
        prefix = self.key(ALIVE_PREFIX) + "/"
        names = set()
        for reply in self.session.liveliness().get(prefix + "**", timeout=1.0):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix):].split("/", 1)[0])
        return names

    def instances(self, name: str, timeout_s: float = 1.0) -> set[str]:
        """Instance ids (`<start_ns>-<publisher id>`) of the claimed nodes called `name` visible now."""
        prefix = self.key(f"{ALIVE_PREFIX}/{name}") + "/"
        out = set()
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout_s):
            if reply.ok is not None:
                out.add(str(reply.ok.key_expr)[len(prefix):])
        return out

    def claimants(self, name: str, timeout_s: float = 1.0) -> set[str]:
        """Publisher ids of the claimed nodes called `name` visible now (`instances` without the start stamp):
        who may speak for that role on this robot id."""
        return {i.split("-", 1)[-1] for i in self.instances(name, timeout_s)}

    def wait_alive(self, names: set[str] | list[str], timeout_s: float = 10.0) -> bool:
        want = set(names)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if want <= self.alive():
                return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        for n in list(self._nodes):
            n.close()
        self._nodes.clear()
        _OPEN.discard(self)
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


Handler = Callable[[str, Message], None]

class TypedPublisher:
    """Publishes one topic for one node instance, filling robot_id, publisher, seq and stamp_ns."""

    def __init__(self, node: NodeBus, suffix: str, reliable: bool):
        self.node = node
        self.key = node.bus.key(suffix)
        self.reliable = reliable
        cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        self._pub = node.bus.session.declare_publisher(
            self.key, congestion_control=cc,
            reliability=zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT)
        self._seq = 0
        self.last_sent_seq = -1  # the last seq handed to Zenoh (a send on a closed node takes a seq, sends nothing)
        self._lock = threading.Lock()

    def send(self, cls: type[Message], **fields: Any) -> Message:
        with self._lock:
            msg = cls(robot_id=self.node.bus.robot_id, publisher=self.node.publisher_id, seq=self._seq,
                      stamp_ns=fields.pop("stamp_ns", None) or now_ns(), **fields)
            self._seq += 1
            if self.node._closed:
                log.debug("%s: not sent on %s, the node is closed", self.node.name, self.key)
                return msg
            # The attachment repeats stamp_ns so a receiver can measure latency without parsing JSON.
            self._pub.put(encode(msg), attachment=struct.pack("<q", msg.stamp_ns))
            self.last_sent_seq = msg.seq
        self.node._count_published(self.key)
        return msg

    @property
    def last_seq(self) -> int:
        return self._seq - 1

    def put_raw(self, payload: bytes) -> None:
        """Send bytes as they are (fuzz tests, replay)."""
        with self._lock:
            self._pub.put(payload)

    def undeclare(self) -> None:
        # under the send lock: zenoh refuses ("Already borrowed") an undeclare while another thread puts
        with self._lock:
            self._pub.undeclare()


class NodeBus:
    """One node's view of the bus: publishers, validating subscriptions, queryables, one worker thread."""

    def __init__(self, bus: Bus, name: str):
        self.bus = bus
        self.name = name
        self.publisher_id = f"{name}-{uuid.uuid4().hex[:6]}"
        self.counters = Counters()
        self.latencies_ms: dict[str, list[float]] = {}
        self._seq = SequenceTracker()
        self._lock = threading.Condition()
        self._reliable: collections.deque = collections.deque()
        self._lossy: collections.deque = collections.deque()
        self._handles: list[Any] = []  # keep Zenoh subscribers/queryables alive (GOTCHAS)
        self._publishers: dict[str, TypedPublisher] = {}
        self._closed = False
        self._token = bus.session.liveliness().declare_token(bus.key(f"{ALIVE_PREFIX}/{name}"))
        self.instance_id = ""
        self.conflict = ""
        """Set (with a reason) when an older instance of this claimed node appeared after the claim."""
        self.on_conflict: Callable[[str], None] | None = None
        self._worker = threading.Thread(target=self._run, name=f"visnav-{name}", daemon=True)
        self._worker.start()

    # -------------------------------------------------------------- identity
    def claim(self, settle_s: float = 0.3) -> None:
        """Make this node the only `name` on the robot's bus, or raise `DuplicateNodeError` (see
        `service.node_claim`)."""
        from service.node_claim import claim_node

        claim_node(self, settle_s)

    # ------------------------------------------------------------- publishing
    def sent_reliable(self) -> dict[tuple[str, str], int]:
        """(key, publisher id) -> last seq sent, for this node's reliable publishers that sent anything."""
        return {(p.key, self.publisher_id): p.last_sent_seq for p in list(self._publishers.values())
                if p.reliable and p.last_sent_seq >= 0}

    def publisher(self, suffix: str, reliable: bool | None = None) -> TypedPublisher:
        if suffix not in self._publishers:
            if reliable is None:
                spec = spec_for_key(self.bus.key(suffix))
                reliable = True if spec is None else spec.reliable
            self._publishers[suffix] = TypedPublisher(self, suffix, reliable)
        return self._publishers[suffix]

    def _count_published(self, key: str) -> None:
        with self._lock:
            self.counters.published[key] = self.counters.published.get(key, 0) + 1

    # ------------------------------------------------------------ subscribing
    def subscribe(self, suffix: str, handler: Handler, cls: type[Message] | None = None,
                  validate: bool = True, with_payload: bool = False, track_latency: bool = False) -> None:
        """Call `handler(key, msg)` on this node's worker for every valid message on `visnav/<robot>/<suffix>`
        (wildcards allowed). `cls`: the expected type (None: from the topic table, per key).
        `with_payload`: the handler is `handler(key, msg, payload_bytes)` (the recorder writes the bytes).
        `validate=False`: the handler gets `(key, raw_bytes)` unchecked.
        `track_latency`: append receive-time minus publish stamp (ms, measured in the Zenoh callback) to
        `self.latencies_ms[key]`."""
        def on_sample(sample: zenoh.Sample) -> None:
            recv_ns = time.time_ns()
            key = str(sample.key_expr)
            if track_latency and sample.attachment is not None:
                att = sample.attachment.to_bytes()
                if len(att) == 8:
                    self.latencies_ms.setdefault(key, []).append((recv_ns - struct.unpack("<q", att)[0]) / 1e6)
            spec = spec_for_key(key)
            lossy = spec is not None and not spec.reliable
            item = (key, sample.payload.to_bytes(), handler, cls, (validate, with_payload), spec)
            with self._lock:
                if self._closed:
                    return
                if lossy:
                    if len(self._lossy) >= MAX_PENDING_IMAGES:
                        self._lossy.popleft()
                        self.counters.dropped += 1
                    self._lossy.append(item)
                else:
                    self._reliable.append(item)
                self._lock.notify()

        self._handles.append(self.bus.session.declare_subscriber(self.bus.key(suffix), on_sample))

    def queryable(self, suffix: str, handler: Callable[[zenoh.Query], Any]) -> None:
        """Queries on `visnav/<robot>/<suffix>` are answered on the worker, in order with the messages. The
        query is finished when the handler returns, unless it returns `KEEP_QUERY`."""
        def on_query(query: zenoh.Query) -> None:
            with self._lock:
                if self._closed:
                    return
                self._reliable.append(("__query__", query, handler, None, (False, False), None))
                self._lock.notify()

        self._handles.append(self.bus.session.declare_queryable(self.bus.key(suffix), on_query))

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run `fn` on this node's worker thread (after what is already queued)."""
        with self._lock:
            self._reliable.append(("__call__", fn, None, None, (False, False), None))
            self._lock.notify()

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._reliable and not self._lossy and not self._closed:
                    self._lock.wait()
                if self._closed:
                    return
                item = self._reliable.popleft() if self._reliable else self._lossy.popleft()
            self._process(*item)

    def _process(self, key: str, payload: Any, handler: Any, cls: Any, flags: Any, spec: Any) -> None:
        try:
            if key == "__call__":
                payload()
                return
            if key == "__query__":
                keep = False
                try:
                    keep = handler(payload) is KEEP_QUERY
                finally:
                    if not keep:
                        payload.drop()  # sends the final reply now, not when the object is collected
                return
            validate, with_payload = flags
            self.counters.received += 1
            if not validate:
                handler(key, payload)
                self.counters.accepted += 1
                return
            msg = self.decode_checked(key, payload, cls, spec)
            if msg is None:
                return
            if with_payload:
                handler(key, msg, payload)
            else:
                handler(key, msg)
        except Exception:  # boundary: a handler's bug must not stop the node's worker; counted and logged
            self.counters.handler_errors += 1
            log.exception("%s: handler failed on %s", self.name, key)

    def decode_checked(self, key: str, payload: bytes, cls: type[Message] | None = None,
                       spec: TopicSpec | None = None) -> Message | None:
        """Validate one payload as this node would: None (logged and counted) when refused or a duplicate."""
        if cls is None:
            if spec is None:
                spec = spec_for_key(key)
            cls = spec.message if spec is not None else None
        try:
            if cls is None:
                raise MessageError("unknown_topic", f"no message type for key {key}")
            msg = decode(payload, cls, self.bus.robot_id)
        except MessageError as e:
            self.counters.rejected[e.reason] = self.counters.rejected.get(e.reason, 0) + 1
            log.warning("%s: rejected message on %s: %s", self.name, key, e)
            return None
        if not self._seq.accept(key, msg.publisher, msg.seq):
            self.counters.duplicates = self._seq.duplicates
            log.info("%s: dropped duplicate/stale seq %d from %s on %s", self.name, msg.seq, msg.publisher, key)
            return None
        self.counters.gaps, self.counters.missing = self._seq.gaps, self._seq.missing
        self.counters.accepted += 1
        return msg

    def heartbeat(self, period_s: float, send: Callable[[], None]) -> None:
        """Call `send` (a NodeStatus publish) on the worker every `period_s` until the node closes, so the
        bus and the log see each node's state and rejection counters while it runs."""
        def loop() -> None:
            while not self._closed:
                time.sleep(period_s)
                if not self._closed:
                    self.call_soon(send)

        threading.Thread(target=loop, name=f"heartbeat-{self.name}", daemon=True).start()

    def idle(self) -> bool:
        with self._lock:
            return not self._reliable and not self._lossy

    def drain(self, timeout_s: float = 5.0) -> bool:
        """Wait until the queues are empty and the worker is not mid-item (best effort)."""
        done = threading.Event()
        self.call_soon(done.set)
        return done.wait(timeout_s)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._lock.notify_all()
        for h in self._handles:
            try:
                h.undeclare()
            except zenoh.ZError as e:  # already gone with its session
                log.debug("%s: undeclare: %s", self.name, e)
        self._handles.clear()
        for p in self._publishers.values():
            try:
                p.undeclare()
            except zenoh.ZError as e:
                log.debug("%s: undeclare: %s", self.name, e)
        try:
            self._token.undeclare()
        except zenoh.ZError as e:
            log.debug("%s: undeclare: %s", self.name, e)
        if threading.current_thread() is not self._worker:
            self._worker.join(timeout=2.0)
