"""A run's log as segments: `run.mcap`, then `run.1.mcap`, `run.2.mcap`, ... one per recorder start.

A restarted recorder never overwrites what an earlier one wrote: `next_segment(path)` is `path` if it
does not exist yet, else the first free `<stem>.<n><suffix>` (n = 1, 2, ...). A node resuming from a
log (`--resume LOG`, `LOG` the first segment) reads every segment in order (`read_run`); a segment cut
by a kill -9 gives its complete chunks (`service.mcap_log.read_log`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from service.mcap_log import read_log
from service.messages import Message, MessageError, decode, spec_for_key

log = logging.getLogger(__name__)


def segment_path(first: str | Path, n: int) -> Path:
    """Segment n of the run whose first segment is `first` (0: `first` itself)."""
    p = Path(first)
    return p if n == 0 else p.with_name(f"{p.stem}.{n}{p.suffix}")


def log_segments(first: str | Path) -> list[Path]:
    """The existing segments of the run, in order (stops at the first missing number)."""
    out, n = [], 0
    while segment_path(first, n).is_file():
        out.append(segment_path(first, n))
        n += 1
    return out


def next_segment(first: str | Path) -> Path:
    """Where a (re)starting recorder writes: the first segment number not on disk."""
    n = 0
    while segment_path(first, n).exists():
        n += 1
    return segment_path(first, n)


@dataclass(frozen=True)
class LoggedMessage:
    """One decoded logged message: its key suffix below `visnav/<robot>/`, the full key, the log time."""

    suffix: str
    key: str
    log_time_ns: int
    msg: Message


def read_run(first: str | Path) -> list[LoggedMessage]:
    """Every valid visnav message of every segment, segment by segment, each in file order (the recorder
    writes in arrival order). Raises FileNotFoundError if `first` does not exist."""
    segs = log_segments(first)
    if not segs:
        raise FileNotFoundError(f"log {first} does not exist")
    out: list[LoggedMessage] = []
    for seg in segs:
        contents = read_log(seg)
        for r in contents.records:
            spec = spec_for_key(r.topic.lstrip("/"))
            if spec is None:
                continue
            try:
                msg = decode(r.payload, spec.message)
            except MessageError as e:
                log.warning("skipping logged message on %s: %s", r.topic, e)
                continue
            key = r.topic.lstrip("/")
            out.append(LoggedMessage(key.split("/", 2)[2], key, r.log_time_ns, msg))
        log.info("read %d records from %s%s", len(contents.records), seg, " (truncated)" if contents.truncated else "")
    return out
