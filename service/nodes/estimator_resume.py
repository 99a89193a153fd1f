"""An estimator restarted with `--resume LOG`: the state before the crash, from the run's log.

The graph: the `estimator/applied` records of the estimator that wrote the last checkpoint (the first
`applied` of them, in its order: the graph is the graph before the crash). The bookkeeping from that
checkpoint (`EstimatorNode.checkpoint`, on `status/estimator`): processed measurement seqs, the next
odometry index, the edge statement number; the used command ids (every checkpoint's) and the planners and
drivers the checkpoints name. Then the logged inputs go through the live handlers with their checks
(commands and edge statements only from those planners or the one claimed now, odometry only from those
drivers or the one claimed now; without any checkpoint, the live rule): the issued commands are rebuilt
from the logged `cmd`, and the odometry and measurements that came after the last checkpoint are applied
as if they came now. The queries the others retry are answered once that is in.
"""

from __future__ import annotations

import logging

from service.log_segments import log_segments, read_run
from service.messages import NodeState, NodeStatus
from service.nodes.estimator import CHECKPOINT_PHASE, EDGES_PHASE, MOTION_COMMANDS

log = logging.getLogger(__name__)


def resume_from_log(est, path: str) -> int:
    """Bring `est` (an `EstimatorNode`, not yet subscribed) to the logged state; returns how many
    measurements its graph holds."""
    logged = read_run(path)
    ckpts = [lm.msg for lm in logged if lm.suffix == f"status/{est.node.name}" and lm.msg.phase == CHECKPOINT_PHASE]
    if ckpts:
        last = ckpts[-1]
        info = last.info
        mine = sorted((lm.msg for lm in logged if lm.suffix == "estimator/applied"
                       and lm.msg.publisher == last.publisher), key=lambda m: m.seq)
        for msg in mine[: int(info.get("applied", 0))]:
            est._apply(msg.measurement, msg.stamp_ns, publish=True)
        est.processed_seq = {str(k): int(v) for k, v in dict(info.get("processed_seq", {})).items()}
        est.next_odo_index = max(est.next_odo_index, int(info.get("next_odo_index", 0)))
        est.edges_seq = max(est.edges_seq, int(info.get("edges_seq", -1)))
        for c in ckpts:
            est.used_commands.update(int(i) for i in c.info.get("used", []))
            est._command_sources.update({str(p): True for p in c.info.get("planners", [])})
            est._odometry_sources.update({str(p): True for p in c.info.get("drivers", [])})
    # With checkpoints, a logged command or odometry counts only from a planner or driver they name or
    # one claimed on the bus now (without, the live rule: the claimed one, anyone if none claimed).
    planners = {p for p, ok in est._command_sources.items() if ok}
    drivers = {p for p, ok in est._odometry_sources.items() if ok}
    if ckpts:
        planners |= est.node.bus.claimants("planner", timeout_s=0.5)
        drivers |= est.node.bus.claimants("driver", timeout_s=0.5)
    n_tail = 0
    for lm in logged:  # the live checks, with the bookkeeping above as the filter of what is already in
        m = lm.msg
        if lm.suffix == "cmd":
            if ckpts and m.publisher not in planners:
                est._refuse("unknown_commander", f"logged command {m.command_id} from {m.publisher}: not a "
                             f"planner of robot {est.node.bus.robot_id}")
            elif m.kind in MOTION_COMMANDS and m.command_id not in est.commands:
                est._on_command(lm.key, m, pump=False)
        elif lm.suffix == "status/planner":
            if m.phase == EDGES_PHASE and (not ckpts or m.publisher in planners):
                est._take_edges(m)
        elif lm.suffix == "odometry":
            if ckpts and m.publisher not in drivers:
                est._refuse("unknown_driver", f"logged odometry X({m.from_index}) from {m.publisher}: not a "
                             f"driver of robot {est.node.bus.robot_id}")
            elif m.from_index >= est.next_odo_index and m.command_id not in est.used_commands:
                est._on_odometry(lm.key, m, pump=False)
                n_tail += 1
        elif lm.suffix.startswith("meas/"):
            if m.seq > est.processed_seq.get(m.publisher, -1):
                est._on_measurement(lm.key, m, pump=False)
                n_tail += 1
    log.info("resumed %d measurements from %s (%d segment(s)), %d issued commands, %d used; %d logged inputs "
             "after the last checkpoint; next odometry index %d", len(est.applied), path, len(log_segments(path)),
             len(est.commands), len(est.used_commands), n_tail, est.next_odo_index)
    est._pump()
    est.checkpoint(force=True)
    return len(est.applied)


def publish_checkpoint(est, force: bool = False) -> None:
    """`est`'s bookkeeping on `status/<name>` (phase `CHECKPOINT_PHASE`) if it changed (or `force`):
    measurements applied, processed seqs, next odometry index, edge statement number, the command ids used
    since the last checkpoint, the planners and drivers accepted."""
    if not (force or est._dirty):
        return
    est._dirty = False
    used, est._used_since = est._used_since, []
    est._status_pub.send(NodeStatus, node=est.node.name, state=NodeState.RUNNING, phase=CHECKPOINT_PHASE,
                         info={"applied": len(est.applied), "next_odo_index": est.next_odo_index,
                               "processed_seq": dict(est.processed_seq), "edges_seq": est.edges_seq, "used": used,
                               "planners": sorted(p for p, ok in est._command_sources.items() if ok),
                               "drivers": sorted(p for p, ok in est._odometry_sources.items() if ok)},
                         counters=est.node.counters.as_dict())
