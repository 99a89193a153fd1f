"""MCAP writer for runs: every bus message into `logs/<run>/run.mcap`, Foxglove-readable.

DESIGN.md: every message that crosses the bus is also written to the run's log,
with `log_time` = the message's `stamp_ns`. Each topic becomes one channel
whose schema (`jsonschema` encoding) comes from `service.messages.json_schema`
(named `foxglove.CompressedImage` / `foxglove.PoseInFrame` /
`foxglove.SceneUpdate` where Foxglove has a type, `visnav.*.vN` otherwise), and
the payload is written byte-for-byte as it crossed the wire.

Crash safety (GOTCHAS: a writer killed before `finish()` loses its open
chunk): the open chunk is closed and flushed to the file at least every
`flush_period_s` (on the next write, and by a timer thread when traffic stops),
so a killed recorder loses at most that much; `service.mcap_log` reads such a
file back.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from service.messages import Message, json_schema, log_schema_name, spec_for_key

log = logging.getLogger(__name__)

PROFILE = ""
LIBRARY = "visnav-recorder"


class McapRecorder:
    """Thread-safe MCAP writer. `write(key, payload, stamp_ns, seq)`; `close()` finishes the file."""

    def __init__(self, path: str | Path, flush_period_s: float = 0.5, chunk_size_bytes: int = 1 << 20,
                 metadata: dict[str, str] | None = None):
        if flush_period_s <= 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=CompressionType.NONE)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        if metadata:
            self._writer.add_metadata("visnav", {str(k): str(v) for k, v in metadata.items()})
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.logged: dict[str, int] = {}
        self.flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self._dirty = False
        self._closed = False
        self._stop = threading.Event()
        self._timer = threading.Thread(target=self._flush_loop, name="mcap-flush", daemon=True)
        self._timer.start()

    def _channel(self, key: str, cls: type[Message] | None) -> int:
        if key in self._channels:
            return self._channels[key]
        if cls is not None:
            schema_name = log_schema_name(cls)
            schema_key = cls.SCHEMA
            schema_data = json.dumps(json_schema(cls)).encode()
        else:
            schema_name = schema_key = "visnav.Raw.v1"
            schema_data = json.dumps({"type": "object"}).encode()
        if schema_key not in self._schemas:
            self._schemas[schema_key] = self._writer.register_schema(schema_name, "jsonschema", schema_data)
        meta = {"visnav_schema": schema_key}
        self._channels[key] = self._writer.register_channel(key, "json", self._schemas[schema_key], meta)
        return self._channels[key]

    def write(self, key: str, payload: bytes, stamp_ns: int, seq: int = 0,
              cls: type[Message] | None = None) -> None:
        if cls is None:
            spec = spec_for_key(key)
            cls = spec.message if spec is not None else None
        with self._lock:
            if self._closed:
                return
            ch = self._channel(key, cls)
            self._writer.add_message(ch, log_time=int(stamp_ns), data=payload, publish_time=int(stamp_ns),
                                     sequence=int(seq) & 0xFFFFFFFF)
            self.logged[key] = self.logged.get(key, 0) + 1
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_period_s:
                self._flush_locked()

    def write_message(self, key: str, msg: Message, payload: bytes) -> None:
        self.write(key, payload, msg.stamp_ns, msg.seq, type(msg))

    def write_json(self, key: str, schema_name: str, schema_data: bytes, payload: bytes, stamp_ns: int) -> None:
        """A message that is not a bus message (the room map as `foxglove.Grid`, walls as
        `foxglove.SceneUpdate`): its own channel under the given JSON schema."""
        with self._lock:
            if self._closed:
                return
            if key not in self._channels:
                if schema_name not in self._schemas:
                    self._schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema", schema_data)
                self._channels[key] = self._writer.register_channel(key, "json", self._schemas[schema_name],
                                                                    {"visnav_schema": schema_name})
            seq = self.logged.get(key, 0)
            self._writer.add_message(self._channels[key], log_time=int(stamp_ns), data=payload,
                                     publish_time=int(stamp_ns), sequence=seq & 0xFFFFFFFF)
            self.logged[key] = seq + 1
            self._dirty = True

    def _flush_locked(self) -> None:
        self._writer.flush()
        try:
            os.fsync(self._file.fileno())
        except OSError:
            pass
        self._last_flush = time.monotonic()
        self._dirty = False

    def flush(self) -> None:
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_period_s / 2):
            with self._lock:
                if (not self._closed and self._dirty
                        and time.monotonic() - self._last_flush >= self.flush_period_s):
                    self._flush_locked()

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.finish()  # does not close the stream (GOTCHAS)
            self._file.flush()
            self._file.close()
        log.info("log %s closed: %d messages on %d topics", self.path, sum(self.logged.values()), len(self.logged))

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
