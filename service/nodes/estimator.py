"""Estimator node: bus measurements -> `factors.estimator.Estimator` (iSAM2) -> estimates and the graph.

Inputs: the driver's `odometry` (converted into `OdometryStep(X(k), X(k+1))`, seed slide 32) and measurements
on `meas/*` (relative pose, range, pose coincidence, prior; slides 11-18, 33-34). Outputs: `estimate/pose` after
each accepted measurement, every applied measurement in order on `estimator/applied` and a checkpoint of the
bookkeeping after every change on `status/estimator` (the node's own log: `--resume LOG` re-applies that
sequence and restores that bookkeeping, `service.nodes.estimator_resume`, so the state after a restart is the
state before it), and the target graph on `map/target_graph` (slide 39) when the mission states its edges.

Deterministic order. Odometry comes from the driver, measurements from the planner: two publishers, so arrival
order could differ between a one-process and a multi-process run, and iSAM2's result depends on the order. Each
`Command` carries `meas_seq`, the seq of the last measurement its publisher sent before it; odometry for that
command is applied only after those measurements (and in `from_index` order); a measurement made at X(k)
(`MeasurementMsg.pose_index`) waits until the odometry reaching X(k) is in. With these two barriers a run applies
the same sequence whatever the transport. If a barrier is never met (a lost planner), the odometry goes in after
`BARRIER_TIMEOUT_S` with a warning.

Odometry is accepted only from the driver that claimed the robot id (if one did; `"unknown_driver"` otherwise)
and only for a command id the estimator saw issued on `cmd` by the planner that claimed the robot id (a motion
or relocation, each id once; other publishers' commands are `"unknown_commander"`); anything else is refused
after `BARRIER_TIMEOUT_S` and counted in `Counters.rejected["unknown_command"]` (or `"reused_command"`), so a
stray publisher cannot move the robot's estimate.

The mission's edge sets (which target pairs were connected, which failed) are
stated by the planner on its own status topic (`status/planner`, phase
`EDGES_PHASE`, info `{"connected": "1-2,1-3", "failed": "2-3", "edges_seq": n}`),
a publication an access-control list can restrict to the planner; no query
changes them.

Queryables (answered on the node's worker, in order with the messages; reads only, never a change):
- `visnav/<robot>/graph[?from=A;to=B]`: `{"graph": TargetGraph JSON, "table": slide-39 text, "edge": .., "path": ..}`.
- `visnav/<robot>/estimate?key=x12` or `?relative=t1,t2`: `{"found", "pose", "covariance"}`.
Both accept `publisher=P;seq=S` (wait until P's measurement S is applied), `edges_seq=N` (wait until
the planner's edge statement N is in) and `pose=K` (wait until the odometry reaching X(K) is in) so a query
made right after a publish sees it. The planner sends all three: with every input it has caused applied
before the answer, the answer does not depend on when the estimator's thread ran (repeatable runs). A parameter
that does not parse gets an error reply naming it.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from factors.measurements import MeasurementError, NodeKey, NodeKind, OdometryStep, PosePrior
from service.bus import KEEP_QUERY, NodeBus, finish_query, query_params, reply_error, reply_json
from service.messages import (
    ESTIMATE_QUERYABLE,
    GRAPH_QUERYABLE,
    Command,
    CommandKind,
    MeasurementMsg,
    NodeState,
    NodeStatus,
    Odometry,
    PoseEstimate,
)
from service.nodes.estimator_graph import GraphAnswers
from service.nodes.estimator_params import (
    ESTIMATE_PARAMS,
    QueryError,
    format_pairs,
    parse_pairs,
)
from service.nodes.estimator_params import check_params as _check_params
from service.nodes.estimator_params import int_param as _int_param

log = logging.getLogger(__name__)

BARRIER_TIMEOUT_S = 3.0
MOTION_COMMANDS = frozenset({CommandKind.MOVE, CommandKind.ROTATE, CommandKind.TRAVEL, CommandKind.RELOCATE})
"""The commands the driver answers with odometry."""
EDGES_PHASE = "edges"
"""`NodeStatus.phase` of the planner's edge-set statement."""
MEASUREMENT_SOURCES = ("mission",)
"""The `meas/<source>` keys the estimator applies (the planner's mission); others are refused and counted."""
CHECKPOINT_PHASE = "checkpoint"
"""`NodeStatus.phase` of the estimator's own bookkeeping (what `--resume` restores)."""
HEARTBEAT_S = 2.0
RECHECK_S = 2.0
QUERY_WAIT_S = 10.0


def make_estimator():
    """The back end (one seam: tests may pass another factory)."""
    from factors.estimator import Estimator

    return Estimator()


def _cov_list(c: np.ndarray) -> list[list[float]]:
    c = np.asarray(c, dtype=float)
    return [[float(v) for v in row] for row in 0.5 * (c + c.T)]


class EstimatorNode(GraphAnswers):
    def __init__(self, node: NodeBus, estimator_factory: Callable[[], Any] = make_estimator,
                 resume_log: str | None = None, publish_estimates: bool = True,
                 measurement_sources: tuple[str, ...] = MEASUREMENT_SOURCES, held_map: Any = None):
        self.node = node
        self.measurement_keys = {node.bus.key(f"meas/{src}") for src in measurement_sources}
        self._factory = estimator_factory
        self.est = estimator_factory()
        self.rebuilds = 0
        self.publish_estimates = publish_estimates
        self.applied: list[Any] = []
        self.results: list[Any] = []
        self.processed_seq: dict[str, int] = {}
        self.commands: dict[int, Command] = {}
        self.used_commands: set[int] = set()
        self._odometry_sources: dict[str, bool] = {}
        self._command_sources: dict[str, bool] = {}
        self._recheck_at: dict[tuple[str, str], float] = {}
        """(role, publisher) -> when its answer is looked up again (`_source_ok`)."""
        self._used_since: list[int] = []
        self._dirty = False
        self.edges_seq = -1
        self.pending_odo: dict[int, tuple[Odometry, float]] = {}
        self.pending_meas: collections.deque = collections.deque()
        self.next_odo_index = 0
        self.connected: set[tuple[int, int]] | None = None
        self.failed: set[tuple[int, int]] = set()
        self.last_source_stamp_ns = 0
        self.stored_graph = None
        """set by `hold_map` / `hold_graph`: the `graph` queryable answers this stored graph as it is."""
        self._pending_queries: list[tuple[Any, Callable[[], bool], float, Callable[[Any, bool], None]]] = []
        self._applied_pub = node.publisher("estimator/applied")
        self._estimate_pub = node.publisher("estimate/pose")
        self._graph_pub = node.publisher("map/target_graph")
        self._status_pub = node.publisher(f"status/{node.name}")
        node.claim()
        if resume_log:
            self.resume(resume_log)
        if held_map is not None:  # (graph, priors): in place before the first query can be answered
            self.hold_map(*held_map)
        node.subscribe("odometry", self._on_odometry, Odometry)
        node.subscribe("meas/*", self._on_measurement, MeasurementMsg)
        node.subscribe("cmd", self._on_command, Command)
        node.subscribe("status/planner", self._on_planner_status, NodeStatus)
        node.queryable(GRAPH_QUERYABLE, self._on_graph_query)
        node.queryable(ESTIMATE_QUERYABLE, self._on_estimate_query)
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick_loop, name="estimator-tick", daemon=True)
        self._ticker.start()
        self.status(NodeState.RUNNING)
        node.heartbeat(HEARTBEAT_S, lambda: self.status(NodeState.RUNNING))

    # ---------------------------------------------------------------- state
    def status(self, state: NodeState, phase: str = "") -> None:
        self._status_pub.send(NodeStatus, node=self.node.name, state=state, phase=phase,
                              info={"applied": len(self.applied), "next_odo_index": self.next_odo_index,
                                    "targets": len(self.est.targets()) if self.est.has(NodeKey.parse("r0")) else 0},
                              counters=self.node.counters.as_dict())

    def resume(self, path: str) -> int:
        """Rebuild the whole state from a run's log (`service.nodes.estimator_resume`); returns how many
        measurements the graph holds."""
        from service.nodes.estimator_resume import resume_from_log

        return resume_from_log(self, path)

    def checkpoint(self, force: bool = False) -> None:
        """The bookkeeping a restart needs, after every change (`estimator_resume.publish_checkpoint`)."""
        from service.nodes.estimator_resume import publish_checkpoint

        publish_checkpoint(self, force)

    def _on_command(self, key: str, cmd: Command, pump: bool = True) -> None:
        if cmd.kind not in MOTION_COMMANDS:
            return
        if not self._planner_ok(cmd.publisher):
            self._refuse("unknown_commander", f"command {cmd.command_id} from {cmd.publisher}: not the planner of "
                         f"robot {self.node.bus.robot_id}")
            return
        prev = self.commands.get(cmd.command_id)
        if prev is not None and prev.publisher == cmd.publisher and prev.kind == cmd.kind:
            log.debug("command %d sent again by %s", cmd.command_id, cmd.publisher)  # unanswered: sent again
            return
        if prev is not None:
            self._refuse("reused_command", f"command {cmd.command_id} from {cmd.publisher}: the id was issued "
                         "before")
            return
        self.commands[cmd.command_id] = cmd
        self._dirty = True
        if pump:
            self._pump()

    def _on_planner_status(self, key: str, st: NodeStatus) -> None:
        if st.phase != EDGES_PHASE:
            return
        if self._take_edges(st):
            self.publish_graph()
            self._pump()

    def _take_edges(self, st: NodeStatus) -> bool:
        """The planner's edge statement into the edge sets; False (counted) if it does not parse."""
        try:
            connected, failed = parse_pairs(st.info.get("connected")), parse_pairs(st.info.get("failed"))
            seq = int(st.info.get("edges_seq", -1))
        except (QueryError, TypeError, ValueError) as e:
            self._refuse("bad_edges", f"edge statement from {st.publisher}: {e}")
            return False
        if connected is not None:
            self.connected = connected
        if failed is not None:
            self.failed = failed
        self.edges_seq = max(self.edges_seq, seq)
        self._dirty = True
        return True

    def _refuse(self, reason: str, text: str) -> None:
        c = self.node.counters
        c.rejected[reason] = c.rejected.get(reason, 0) + 1
        log.warning("estimator refused %s", text)

    def _driver_ok(self, publisher: str) -> bool:
        """Odometry comes from the driver that claimed the robot id (`_source_ok`)."""
        return self._source_ok("driver", publisher, self._odometry_sources)

    def _planner_ok(self, publisher: str) -> bool:
        """Commands come from the planner that claimed the robot id (`_source_ok`)."""
        return self._source_ok("planner", publisher, self._command_sources)

    def _source_ok(self, role: str, publisher: str, answers: dict[str, bool]) -> bool:
        """`publisher` is an instance that claimed `role` for the robot id, or none has claimed it (a replayed
        log into an estimator with no driver on the bus has only the logged publisher ids). Only an
        acceptance against a claim is final: a refusal, or an acceptance while nobody had claimed, is looked
        up again after `RECHECK_S`. A claim may reach this node after the first message, and a message sent
        before the claim was visible must not open the role to its publisher for good."""
        ok = answers.get(publisher)
        now = time.monotonic()
        due = self._recheck_at.get((role, publisher))
        if ok is None or (due is not None and now >= due):
            claimed = self.node.bus.claimants(role, timeout_s=0.5)
            ok = not claimed or publisher in claimed
            answers[publisher] = ok
            if ok and claimed:
                self._recheck_at.pop((role, publisher), None)
            else:
                self._recheck_at[(role, publisher)] = now + RECHECK_S
        return ok

    def _on_odometry(self, key: str, odo: Odometry, pump: bool = True) -> None:
        if not self._driver_ok(odo.publisher):
            self._refuse("unknown_driver", f"odometry X({odo.from_index}) from {odo.publisher}: not the driver "
                         f"of robot {self.node.bus.robot_id}")
            return
        if odo.command_id in self.used_commands:
            self._refuse("reused_command", f"odometry for command {odo.command_id} from {odo.publisher}: "
                         "that command's odometry is already in")
            return
        if odo.from_index < self.next_odo_index:
            log.warning("odometry from X(%d) arrived after X(%d) was applied: ignored", odo.from_index,
                        self.next_odo_index)
            return
        prev = self.pending_odo.get(odo.from_index)
        if prev is not None and prev[0].command_id in self.commands and odo.command_id not in self.commands:
            self._refuse("unknown_command", f"odometry X({odo.from_index}) from {odo.publisher}: command "
                         f"{odo.command_id} was never issued on cmd")
            return
        self.pending_odo[odo.from_index] = (odo, time.monotonic())
        if pump:
            self._pump()

    def _on_measurement(self, key: str, msg: MeasurementMsg, pump: bool = True) -> None:
        if key not in self.measurement_keys:
            self._refuse("unknown_source", f"{type(msg.measurement).__name__} on {key} from {msg.publisher}: not a "
                         f"measurement source ({', '.join(sorted(self.measurement_keys))})")
            return
        self.pending_meas.append((msg, time.monotonic()))
        if pump:
            self._pump()

    def _apply(self, m: Any, source_stamp_ns: int, publish: bool = True) -> None:
        try:
            res = self.est.add(m)
        except RuntimeError as e:  # the back end could not recover by itself (iSAM2 is not exception-safe)
            log.error("back end failed on %s (%s): rebuilding from the %d measurements kept and trying again",
                      type(m).__name__, e, len(self.applied))
            self._rebuild_backend()
            try:
                res = self.est.add(m)
            except RuntimeError as e2:
                self._refuse("estimator_failed", f"{type(m).__name__}: the back end failed twice ({e2}); rebuilt "
                             "without it")
                self._rebuild_backend()
                return
        self.applied.append(m)
        self.results.append(res)
        self.last_source_stamp_ns = max(self.last_source_stamp_ns, int(source_stamp_ns))
        if isinstance(m, OdometryStep):
            self.next_odo_index = max(self.next_odo_index, m.to_key.index)
        if publish:
            k = m.key if isinstance(m, PosePrior) else m.to_key
            self._applied_pub.send(MeasurementMsg, pose_index=k.index if k.kind is NodeKind.ROBOT else 0,
                                   measurement=m)
        status = getattr(res.status, "value", str(res.status))
        if status == "rejected":
            log.warning("estimator rejected %s: %s", type(m).__name__, res.reason)
        if self.publish_estimates and res.ok:
            key = m.key if isinstance(m, PosePrior) else m.to_key
            self.publish_estimate(key, source_stamp_ns)

    def _rebuild_backend(self) -> None:
        """A fresh back end fed the kept measurements in their order (the same graph as before the failure)."""
        self.est = self._factory()
        self.rebuilds += 1
        for kept in self.applied:
            self.est.add(kept)

    def publish_estimate(self, key: NodeKey, source_stamp_ns: int = 0) -> PoseEstimate | None:
        try:
            if not self.est.has(key):
                return None
            pose, cov = self.est.pose(key)
        except (KeyError, RuntimeError) as e:
            log.debug("no estimate for %s: %s", key, e)
            return None
        return self._estimate_pub.send(PoseEstimate, key=key, x_m=float(pose[0]), y_m=float(pose[1]),
                                       theta_rad=float(pose[2]), covariance=_cov_list(cov),
                                       source_stamp_ns=int(source_stamp_ns))

    def _pump(self) -> None:
        now = time.monotonic()
        progress = True
        while progress:
            progress = self._pump_measurements(now)
            progress = self._pump_odometry(now) or progress
        self.checkpoint()
        self._answer_pending(now)

    def _pump_measurements(self, now: float) -> bool:
        """Apply waiting measurements in arrival order; one made at X(k) waits for the odometry of X(k)."""
        done = False
        while self.pending_meas:
            msg, t_arr = self.pending_meas[0]
            if msg.pose_index > self.next_odo_index:
                if now - t_arr <= BARRIER_TIMEOUT_S:
                    break
                log.warning("measurement at X(%d) applied before the odometry of X(%d) arrived", msg.pose_index,
                            msg.pose_index)
            self.pending_meas.popleft()
            self._apply(msg.measurement, msg.stamp_ns)
            self.processed_seq[msg.publisher] = msg.seq
            self._dirty = done = True
        return done

    def _pump_odometry(self, now: float) -> bool:
        done = False
        while True:
            if self.next_odo_index not in self.pending_odo:
                if self.pending_odo:
                    first = min(self.pending_odo)
                    if now - self.pending_odo[first][1] > BARRIER_TIMEOUT_S:
                        log.warning("odometry X(%d)..X(%d) never arrived; continuing from X(%d)",
                                    self.next_odo_index, first - 1, first)
                        self.next_odo_index = first
                        self._dirty = True
                        continue
                break
            odo, t_arr = self.pending_odo[self.next_odo_index]
            cmd = self.commands.get(odo.command_id)
            if cmd is None or odo.command_id in self.used_commands:
                if now - t_arr <= BARRIER_TIMEOUT_S:
                    break
                del self.pending_odo[self.next_odo_index]
                self._refuse("unknown_command", f"odometry X({odo.from_index}) from {odo.publisher}: command "
                             f"{odo.command_id} was never issued on cmd")
                done = True
                continue
            ready = self.processed_seq.get(cmd.publisher, -1) >= cmd.meas_seq
            if not ready and now - t_arr <= BARRIER_TIMEOUT_S:
                break
            if not ready:
                log.warning("odometry for command %d applied without its barrier", odo.command_id)
            del self.pending_odo[self.next_odo_index]
            self.used_commands.add(odo.command_id)
            self._used_since.append(odo.command_id)
            self._dirty = True
            if odo.kidnapped:
                log.info("robot relocated after X(%d): X(%d) starts unconnected", odo.from_index, odo.from_index + 1)
            else:
                self._apply(odo.to_measurement(), odo.stamp_ns)
            self.next_odo_index = odo.from_index + 1
            done = True
        return done

    def _tick_loop(self) -> None:
        while not self._stop.wait(0.2):
            if self.pending_odo or self.pending_meas or self._pending_queries:
                self.node.call_soon(self._pump)

    # --------------------------------------------------------------- queries
    def _answer_pending(self, now: float) -> None:
        still = []
        for q, cond, deadline, answer in self._pending_queries:
            ok = cond()
            if ok or now > deadline:
                try:
                    answer(q, ok)
                except Exception as e:  # boundary: every query gets a reply, even when answering it fails
                    log.exception("answering a query failed")
                    reply_error(q, str(e))
                finally:
                    finish_query(q)
            else:
                still.append((q, cond, deadline, answer))
        self._pending_queries = still

    def _barrier(self, params: dict[str, str], keys: list[NodeKey]) -> Callable[[], bool]:
        pub, seq = params.get("publisher"), _int_param(params, "seq", -1)
        edges_seq = _int_param(params, "edges_seq", -1)
        robot_max = max([k.index for k in keys if k.kind is NodeKind.ROBOT] + [_int_param(params, "pose", -1)])

        def cond() -> bool:
            if pub and self.processed_seq.get(pub, -1) < seq:
                return False
            if self.edges_seq < edges_seq:
                return False
            return robot_max <= self.next_odo_index
        return cond

    def _defer(self, query, cond, answer) -> object:
        self._pending_queries.append((query, cond, time.monotonic() + QUERY_WAIT_S, answer))
        self._answer_pending(time.monotonic())
        return KEEP_QUERY

    def _on_estimate_query(self, query) -> None:
        params = query_params(query)
        try:
            _check_params(params, ESTIMATE_PARAMS, "estimate")
            if "relative" in params:
                parts = params["relative"].split(",")
                if len(parts) != 2:
                    raise QueryError(f"relative={params['relative']!r}: want two keys A,B (e.g. t1,t2)")
                keys = [NodeKey.parse(x) for x in parts]
            else:
                keys = [NodeKey.parse(params.get("key", ""))]
            barrier = self._barrier(params, keys)
        except (QueryError, MeasurementError, ValueError) as e:
            reply_error(query, f"bad estimate query {params}: {e}")
            return

        def answer(q, ok: bool) -> None:
            out: dict[str, Any] = {"found": False, "barrier_met": ok}
            if all(self.est.has(k) for k in keys):
                try:
                    if len(keys) == 2:
                        r = self.est.relative(keys[0], keys[1])
                        pose, cov = r.pose_xyt, r.covariance
                    else:
                        pose, cov = self.est.pose(keys[0])
                    out.update(found=True, pose=[float(v) for v in pose], covariance=_cov_list(cov))
                except (KeyError, RuntimeError) as e:
                    out["reason"] = str(e)
            reply_json(q, out)

        return self._defer(query, barrier, answer)

    def close(self) -> None:
        self._stop.set()


__all__ = ["EDGES_PHASE", "EstimatorNode", "QueryError", "make_estimator", "parse_pairs", "format_pairs"]
