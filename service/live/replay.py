"""`visnav replay LOG --foxglove`: a run log, paced as it was recorded, on the bus and the live server."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from service.log_segments import read_run_contents
from service.mcap_log import LogContents

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayStats:
    sent: int
    truncated: bool
    topics: tuple[str, ...]


@dataclass(frozen=True)
class ReplayLog:
    """A run log read for a replay: its records, its topics (topic -> schema name) and its robot (None when
    the log has several or none)."""

    contents: LogContents
    topics: dict[str, str]
    robot_id: str | None


def read_replay_log(path: str | Path) -> ReplayLog:
    """Every segment of the run log at `path` (FileNotFoundError if missing), with its topics and robot:
    the live server's channels are made from them before a client can connect."""
    contents = read_run_contents(path)
    topics: dict[str, str] = {}
    for r in contents.records:
        topics.setdefault(r.topic, r.schema_name)
    robots = {t.split("/")[1] for t in topics if t.startswith("visnav/") and t.count("/") >= 2}
    return ReplayLog(contents, topics, robots.pop() if len(robots) == 1 else None)


def replay_live(run: ReplayLog, bus: Any, live: Any, speed: float = 1.0) -> ReplayStats:
    """Republish every logged payload on its key (raw, like `service.nodes.offline.replay_log`) and on
    `live` (a `LiveServer` made with the log's channels). `speed` > 0 scales the pace, 0: at once."""
    import zenoh

    contents = run.contents
    pubs: dict[str, Any] = {}
    t_log0 = contents.records[0].log_time_ns if contents.records else 0
    t0 = time.perf_counter()
    for r in contents.records:
        if speed > 0:
            wait = (r.log_time_ns - t_log0) / 1e9 / speed - (time.perf_counter() - t0)
            if wait > 0:
                time.sleep(wait)
        live.publish(r.topic, r.payload, r.log_time_ns, r.schema_name)
        if bus is not None:
            if r.topic not in pubs:
                pubs[r.topic] = bus.session.declare_publisher(r.topic, congestion_control=zenoh.CongestionControl.BLOCK)
            pubs[r.topic].put(r.payload)
    for p in pubs.values():
        p.undeclare()
    return ReplayStats(sent=len(contents.records), truncated=contents.truncated, topics=tuple(sorted(run.topics)))
