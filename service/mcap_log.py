"""Reading run logs back, including logs cut mid-chunk by a crash.

The mcap seeking reader raises on a truncated file and yields nothing; the
stream reader yields every complete chunk, then raises at the cut. So
`read_log` tries the indexed reader first (fast, finished files) and falls back
to a linear stream scan that keeps every message of the complete chunks and
reports `truncated=True`. Payloads are decoded with `service.messages.decode`
(invalid ones are counted, not fatal), which is how `visnav replay` and
`visnav reoptimize` see a log.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from service.messages import Message, MessageError, decode, spec_for_key

log = logging.getLogger(__name__)

READ_ERRORS = (McapError, struct.error, ValueError, EOFError)
"""What the mcap readers raise on a cut or damaged file (EndOfFile, RecordLengthLimitExceeded and
InvalidMagic are McapErrors; a cut inside a record header gives struct.error, inside a string
UnicodeDecodeError, a ValueError)."""


@dataclass(frozen=True)
class LogRecord:
    """One logged message: topic (the Zenoh key), log time (unix ns), schema name, raw payload."""

    topic: str
    log_time_ns: int
    schema_name: str
    payload: bytes


@dataclass
class LogContents:
    records: list[LogRecord]
    truncated: bool = False
    reason: str = ""
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def messages(self, topic_suffix: str | None = None) -> Iterator[tuple[str, Message]]:
        """Decoded bus messages (invalid payloads skipped and logged), optionally those whose key ends with
        `topic_suffix`. Records on keys no bus message has (the room map's Foxglove JSON channels) are
        not bus messages: skipped, as `read_run` does."""
        for r in self.records:
            if topic_suffix is not None and not r.topic.endswith(topic_suffix):
                continue
            spec = spec_for_key(r.topic)
            if spec is None:
                continue
            try:
                yield r.topic, decode(r.payload, spec.message)
            except MessageError as e:
                log.warning("skipping logged message on %s: %s", r.topic, e)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in self.records:
            out[r.topic] = out.get(r.topic, 0) + 1
        return out


def _read_indexed(path: Path) -> LogContents:
    with open(path, "rb") as f:
        reader = make_reader(f)
        recs = [LogRecord(ch.topic, m.log_time, sc.name if sc else "", bytes(m.data))
                for sc, ch, m in reader.iter_messages(log_time_order=False)]
        meta = {}
        try:
            for md in reader.iter_metadata():
                meta[md.name] = dict(md.metadata)
        except READ_ERRORS as e:
            log.warning("metadata of %s unreadable (%s: %s); messages kept", path, type(e).__name__, e)
    return LogContents(recs, truncated=False, metadata=meta)


def _read_stream(path: Path) -> LogContents:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    recs: list[LogRecord] = []
    truncated, reason = False, ""
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=1 << 30).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, McapMessage):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    sc = schemas.get(ch.schema_id)
                    recs.append(LogRecord(ch.topic, record.log_time, sc.name if sc else "", bytes(record.data)))
        except READ_ERRORS as e:  # the stream reader raises at the cut
            truncated, reason = True, f"{type(e).__name__}: {e}"
    return LogContents(recs, truncated=truncated, reason=reason)


def read_log(path: str | Path) -> LogContents:
    """Every readable message of `path`, in file order. A truncated file gives the complete chunks
    with `truncated=True` and the reader's error in `reason`."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"log {p} does not exist")
    try:
        return _read_indexed(p)
    except READ_ERRORS as e:
        log.info("indexed read of %s failed (%s: %s); scanning complete chunks", p, type(e).__name__, e)
    contents = _read_stream(p)
    if contents.truncated:
        log.warning("log %s is truncated: kept %d messages (%s)", p, len(contents.records), contents.reason)
    return contents
