"""What a restarted planner takes up from the run's log: its mission state, not a new mission.

Read from the messages the earlier planner(s) published and the driver's answers to them (all in the log,
every segment): the planners are the publishers of `status/planner` with node "planner" (a key only the
planner may publish under the access-control list); their `cmd` ids (the new planner numbers on after the
highest, so the estimator and the driver never see an id twice), the pose index reached (the driver's last
`odometry` answering one of those commands), the images taken, the distance travelled, and their
`meas/mission` measurements: the reference anchor, the targets declared (target id -> the pose X(k) of the
coincidence), whether the return to the reference was stated, and the last edge statement number; for the
full mission, its checkpoints (`status/planner` phase `mission-checkpoint`, `service.mission.checkpoint`)
and the driver's first image at every pose (the checkpoint's keyframes are looked up there):
`full_mission()` is what `run_mission` goes on from.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from factors.measurements import REFERENCE, NodeKind, PoseCoincidence
from service.mission.checkpoint import CHECKPOINT_PHASE, FullMissionResume, last_checkpoint, node_key_of
from service.mission.errors import MissionError
from service.nodes.estimator import EDGES_PHASE


@dataclass
class PlannerResume:
    """The mission state of the earlier planner(s) (defaults: nothing done)."""

    planners: tuple[str, ...] = ()
    last_command_id: int = 0
    pose_index: int = 0
    anchored: bool = False
    targets_declared: dict[int, int] = field(default_factory=dict)
    returned_to_reference: bool = False
    edges_seq: int = -1
    images_taken: int = 0
    travel_m: float = 0.0
    checkpoints: list[dict] = field(default_factory=list, repr=False)
    """the full mission's logged checkpoint infos, in log order"""
    images_at: dict[int, object] = field(default_factory=dict, repr=False)
    """pose index -> the first `CameraImage` the driver took there for these planners (keyframe images)"""

    def full_mission(self, log_path: str = "the log") -> FullMissionResume:
        """The full mission to go on with; `MissionError` when no checkpoint was logged (the planner stopped
        before the room was mapped: nothing to take up, the mission must be run again)."""
        cp = last_checkpoint(self.checkpoints)
        if cp is None:
            raise MissionError(f"{log_path} holds no full-mission checkpoint (the planner stopped before the room "
                               "was mapped, or ran another mission): start the mission again without --resume")
        images = {}
        for key in cp.keyframe_keys:
            k = node_key_of(key)
            msg = self.images_at.get(0 if k.kind is NodeKind.REFERENCE else k.index)
            if msg is not None and k.kind in (NodeKind.ROBOT, NodeKind.REFERENCE):
                images[key] = msg.to_array()
        return FullMissionResume(cp, tuple(sorted(self.targets_declared)), self.images_taken, self.travel_m, images)

    def summary(self) -> str:
        return (f"X({self.pose_index}), targets declared {sorted(self.targets_declared) or 'none'}, "
                f"{'back at the reference' if self.returned_to_reference else 'not back at the reference'}, "
                f"{self.edges_seq + 1} edge statements, last command {self.last_command_id}")


def planner_state_from_log(path: str) -> PlannerResume:
    """The mission state logged in the run `path` (its first segment; every segment is read). Read once per
    process for unchanged segments (`visnav node planner` checks the log before the node starts)."""
    from service.log_segments import log_segments

    stamp = tuple((str(p), p.stat().st_size, p.stat().st_mtime_ns) for p in log_segments(path))
    return _planner_state(path, stamp)


@functools.lru_cache(maxsize=1)
def _planner_state(path: str, stamp: tuple) -> PlannerResume:
    from service.log_segments import read_run

    logged = read_run(path)
    planners = {lm.msg.publisher for lm in logged if lm.suffix == "status/planner" and lm.msg.node == "planner"}
    drivers = {lm.msg.publisher for lm in logged if lm.suffix == "truth/pose"}
    st = PlannerResume(planners=tuple(sorted(planners)))
    cmd_ids: set[int] = set()
    for lm in logged:
        m = lm.msg
        if lm.suffix == "cmd" and m.publisher in planners:
            cmd_ids.add(m.command_id)
            st.last_command_id = max(st.last_command_id, m.command_id)
    counted: set[int] = set()
    for lm in logged:
        m = lm.msg
        if lm.suffix == "odometry" and m.publisher in drivers and m.command_id in cmd_ids:
            st.pose_index = max(st.pose_index, m.from_index + 1)
            if m.command_id not in counted:  # a command answered twice (sent again) moved once
                counted.add(m.command_id)
                st.travel_m += abs(m.dist_m)
        elif lm.suffix == "camera/capture" and m.publisher in drivers and m.command_id in cmd_ids:
            st.images_taken += 1
            st.images_at.setdefault(m.pose_index, m)
        elif lm.suffix == "meas/mission" and m.publisher in planners and isinstance(m.measurement, PoseCoincidence):
            a, b = m.measurement.from_key, m.measurement.to_key
            if b == REFERENCE and a.kind is NodeKind.ROBOT:
                if a.index == 0:
                    st.anchored = True
                else:
                    st.returned_to_reference = True
            elif b.kind is NodeKind.TARGET and a.kind is NodeKind.ROBOT:
                st.targets_declared.setdefault(b.index, a.index)
        elif lm.suffix == "status/planner" and m.publisher in planners and m.phase == EDGES_PHASE:
            st.edges_seq = max(st.edges_seq, int(m.info.get("edges_seq", -1)))
        elif lm.suffix == "status/planner" and m.publisher in planners and m.phase == CHECKPOINT_PHASE:
            st.checkpoints.append(m.info)
    return st
