"""A run's log as segments: `run.mcap`, then `run.1.mcap`, `run.2.mcap`, ... one per recorder start.

A restarted recorder never overwrites what an earlier one wrote: `next_segment(path)` is `path` if it
does not exist yet, else the first free `<stem>.<n><suffix>` (n = 1, 2, ...). A node resuming from a
log (`--resume LOG`, `LOG` the first segment) reads every segment in order (`read_run`); a segment cut
by a kill -9 gives its complete chunks (`service.mcap_log.read_log`). The tools on a finished run
(`visnav report`, `replay`, `reoptimize`, the render) read every segment too (`read_run_contents`,
`read_run_checked`): one `LogContents`, the segments' records one after the other.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.mcap_log import LogContents, read_log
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


def _segments_or_raise(first: str | Path) -> list[Path]:
    segs = log_segments(first)
    if not segs:
        raise FileNotFoundError(f"log {first} does not exist")
    return segs


def _joined(parts: list[tuple[Path, LogContents]]) -> LogContents:
    """The segments' contents as one: records in segment order, truncated if any segment is (its reason
    names the segment), the first segment's metadata (the run's config)."""
    cut = [(p, c) for p, c in parts if c.truncated]
    return LogContents(records=[r for _, c in parts for r in c.records], truncated=bool(cut),
                       reason="; ".join(f"{p.name}: {c.reason}" for p, c in cut),
                       metadata=dict(parts[0][1].metadata) if parts else {})


def read_run_contents(first: str | Path) -> LogContents:
    """Every record of every segment of the run (`read_log` each). FileNotFoundError if `first` is missing."""
    parts = [(seg, read_log(seg)) for seg in _segments_or_raise(first)]
    if len(parts) > 1:
        log.info("log %s: %d segments, %d records", first, len(parts), sum(len(c.records) for _, c in parts))
    return _joined(parts)


def read_run_checked(first: str | Path,
                     read_checked: Callable[[Path], tuple[LogContents, list[str]]]) -> tuple[LogContents, list[str]]:
    """`read_checked` (chunks whose CRC matches, one line per skipped chunk) over every segment; each
    skipped chunk's line names its segment when the run has more than one."""
    segs = _segments_or_raise(first)
    parts, bad = [], []
    for seg in segs:
        contents, skipped = read_checked(seg)
        parts.append((seg, contents))
        bad += [f"{seg.name} {line}" if len(segs) > 1 else line for line in skipped]
    return _joined(parts), bad
