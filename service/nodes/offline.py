"""Offline tools on run logs: batch re-optimisation and replay (DESIGN.md "Data flow", last sentence).

`reoptimize_log(path)`: the measurements the estimator applied, in its order
(`estimator/applied`), rebuilt into one factor graph and solved by batch
Levenberg-Marquardt (`factors.batch.BatchSolution`); the refined target graph
(slide 39) next to the online one (the last `map/target_graph` in the log, or
the iSAM2 replay of the same measurements when the log was cut before one).
Works on truncated logs (the complete chunks are kept) and on damaged ones: a
chunk whose CRC does not match its data is skipped and named in `bad_chunks`.
`reoptimize_logs([mission, session, ...])` does the same over a mission's log
and the logs of later sessions on its stored map, as one graph
(`session_measurements`).

`replay_log(path, bus)`: republishes every logged payload on its key at the
logged pace (scaled by `speed`), so nodes can be run against a recorded run.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from factors.measurements import REFERENCE, NodeKey, NodeKind, PosePrior
from service.log_segments import read_run_checked, read_run_contents
from service.mcap_log import LogContents, LogRecord
from visnav.errors import VisnavError

log = logging.getLogger(__name__)


class LogError(VisnavError, ValueError):
    """A run log that cannot be used (no applied measurements)."""


@dataclass(frozen=True)
class ReoptimizeResult:
    online: Any
    """TargetGraph as the service published it last (None if the log has none)."""
    isam2: Any
    """TargetGraph of an iSAM2 replay of the logged measurements (what the service had at the cut)."""
    batch: Any
    """TargetGraph after batch LM over the same measurements."""
    n_measurements: int
    truncated: bool
    connected: tuple[tuple[int, int], ...]
    failed: tuple[tuple[int, int], ...]
    bad_chunks: tuple[str, ...] = ()
    """One line per skipped chunk (its number, byte offset, why)."""

    def max_target_shift_sigma(self, reference: Any = None) -> float:
        """Largest |batch - reference| target coordinate in units of the reference's marginal sigma."""
        ref = reference or self.online or self.isam2
        worst = 0.0
        for n in self.batch.nodes:
            try:
                r = ref.node(n.target_id)
            except KeyError:  # a target the reference graph does not have yet
                continue
            sig = np.sqrt(np.clip(np.diag(np.asarray(r.covariance, float)), 1e-18, None))
            d = np.array([n.x_m - r.x_m, n.y_m - r.y_m, math.remainder(n.theta_rad - r.theta_rad, 2 * math.pi)])
            worst = max(worst, float(np.max(np.abs(d) / sig)))
        return worst


def applied_measurements(contents) -> list:
    rows = [(m.stamp_ns, m.seq, m.measurement) for _, m in contents.messages("/estimator/applied")]
    rows.sort(key=lambda t: (t[0], t[1]))
    return [m for _, _, m in rows]


def _last_graph(contents):
    from factors.graph import TargetGraph

    last = None
    for _, g in contents.messages("/map/target_graph"):
        last = g
    return TargetGraph.from_dict(last.graph) if last is not None else None


def read_log_checked(path: str | Path) -> tuple[LogContents, list[str]]:
    """Every message of the chunks whose CRC matches, in file order, and one line per skipped chunk.
    A cut file keeps what precedes the cut (`truncated=True`)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"log {p} does not exist")
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    recs: list[LogRecord] = []
    bad: list[str] = []
    truncated, reason, n_chunk = False, "", 0

    def take(record: Any) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is not None:
                sc = schemas.get(ch.schema_id)
                recs.append(LogRecord(ch.topic, record.log_time, sc.name if sc else "", bytes(record.data)))

    with open(p, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if not isinstance(record, Chunk):
                    take(record)
                    continue
                n_chunk += 1
                try:
                    inner = list(breakup_chunk(record, validate_crc=True))
                except (McapError, ValueError, EOFError, struct.error) as e:  # bad CRC, bad compression, cut record
                    bad.append(f"chunk {n_chunk} (messages {record.message_start_time}..{record.message_end_time} "
                               f"ns): {type(e).__name__}: {e}")
                    continue
                for r in inner:
                    take(r)
        except (McapError, ValueError, EOFError, OSError, struct.error) as e:  # the cut of a truncated file
            truncated, reason = True, f"{type(e).__name__}: {e}"
    for line in bad:
        log.warning("log %s: skipped %s", p, line)
    return LogContents(recs, truncated=truncated, reason=reason), bad


SESSION_KEY_STRIDE = 1_000_000
"""The k-th later session's robot poses and keyframes (k >= 1) become index + k * stride in the joint graph:
every session numbers its own from X(0) and r1."""


def _is_map_prior(m) -> bool:
    """A prior a session on a stored map starts with: a target at its stored pose, or the reference anchor."""
    return isinstance(m, PosePrior) and (m.key.kind is NodeKind.TARGET or m.key == REFERENCE)


def session_measurements(ms: list, session: int) -> list:
    """A later session's applied measurements for the joint graph with the logs before it.

    The stored map's target priors and the reference anchor are dropped: they summarise the earlier logs,
    which are in the joint graph themselves (kept, they would count that information twice). The robot
    poses and keyframe nodes are renamed apart (`SESSION_KEY_STRIDE`); targets and r0 are shared. The
    keyframes keep their stored priors: they hold the nodes the session relocalised on.
    """
    def key(k: NodeKey) -> NodeKey:
        if k.kind is NodeKind.ROBOT or (k.kind is NodeKind.REFERENCE and k.index >= 1):
            return NodeKey(k.kind, k.index + session * SESSION_KEY_STRIDE)
        return k

    out = []
    for m in ms:
        if _is_map_prior(m):
            continue
        out.append(replace(m, **{f.name: key(getattr(m, f.name)) for f in fields(m)
                                 if isinstance(getattr(m, f.name), NodeKey)}))
    return out


def _graph_pairs(graph) -> tuple[set, set]:
    """(connected, failed) target pairs of a logged graph, each (low id, high id)."""
    from service.mission.edge_selection import pair

    if graph is None:
        return set(), set()
    return ({pair(e.from_id, e.to_id) for e in graph.edges if e.ok},
            {pair(e.from_id, e.to_id) for e in graph.edges if not e.ok})


def reoptimize_log(path: str | Path) -> ReoptimizeResult:
    """One run's log (all its segments) re-solved in batch."""
    return reoptimize_logs([path])


def reoptimize_logs(paths: list[str | Path]) -> ReoptimizeResult:
    """One joint graph from a mission's log and the logs of later sessions on its map (`visnav serve
    --map`), in the order given: the first log as it is, each later one through `session_measurements`.
    `online` is the last log's graph (the map as the latest session left it). A later log that did not
    serve a stored map (no target priors) is refused: its reference would be another start pose."""
    from factors.batch import BatchSolution
    from factors.estimator import Estimator

    if not paths:
        raise LogError("no log given")
    ms: list = []
    online = None
    connected: set = set()
    failed: set = set()
    bad_chunks: list[str] = []
    truncated = False
    for i, path in enumerate(paths):
        contents, bad = read_run_checked(path, read_log_checked)
        bad_chunks += [f"{path}: {b}" for b in bad] if len(paths) > 1 else bad
        truncated = truncated or contents.truncated
        own = applied_measurements(contents)
        if not own:
            raise LogError(f"log {path} has no applied measurements (topic visnav/<robot>/estimator/applied)")
        if i > 0:
            if not any(isinstance(m, PosePrior) and m.key.kind is NodeKind.TARGET for m in own):
                raise LogError(f"log {path} is not a session on a stored map (no target priors): give the "
                               f"mission's log first, then the logs of `visnav serve --map`")
            own = session_measurements(own, i)
        ms += own
        g = _last_graph(contents)
        if g is not None:
            online = g
            c, f = _graph_pairs(g)
            connected |= c
            failed |= f
    failed -= connected  # an edge re-measured in a later session holds
    pairs: tuple[Any, Any] = (connected, failed) if online is not None else (None, set())
    est = Estimator()
    for m in ms:
        est.add(m)
    isam2 = est.target_graph(*pairs)
    sol, _ = BatchSolution.from_measurements(ms)
    batch = sol.target_graph(*pairs)
    return ReoptimizeResult(online, isam2, batch, len(ms), truncated, tuple(sorted(connected)),
                            tuple(sorted(failed)), bad_chunks=tuple(bad_chunks))


def side_by_side(left: str, right: str, titles: tuple[str, str]) -> str:
    a, b = left.splitlines(), right.splitlines()
    w = max((len(x) for x in a), default=0) + 4
    out = [f"{titles[0]:<{w}}{titles[1]}"]
    for i in range(max(len(a), len(b))):
        out.append(f"{(a[i] if i < len(a) else ''):<{w}}{b[i] if i < len(b) else ''}")
    return "\n".join(out)


def replay_log(path: str | Path, bus, speed: float = 1.0, topics_prefix: str | None = None) -> int:
    """Republish the log's payloads (raw, as logged) on their keys; returns how many were sent.
    `speed` > 0 scales the pace (2 = twice as fast); 0 sends as fast as possible."""
    contents = read_run_contents(path)
    pubs: dict[str, Any] = {}
    t_log0 = contents.records[0].log_time_ns if contents.records else 0
    t0 = time.perf_counter()
    n = 0
    for r in contents.records:
        if topics_prefix and not r.topic.startswith(topics_prefix):
            continue
        if speed > 0:
            due = (r.log_time_ns - t_log0) / 1e9 / speed
            wait = due - (time.perf_counter() - t0)
            if wait > 0:
                time.sleep(wait)
        if r.topic not in pubs:
            import zenoh

            pubs[r.topic] = bus.session.declare_publisher(r.topic, congestion_control=zenoh.CongestionControl.BLOCK)
        pubs[r.topic].put(r.payload)
        n += 1
    for p in pubs.values():
        p.undeclare()
    log.info("replayed %d messages from %s (truncated=%s)", n, path, contents.truncated)
    return n
