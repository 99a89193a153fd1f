"""The thesis' mission, end to end (seed slides 9, 19-36), written once against `MissionContext`.

Stage 1 (slide 9): locate all the target poses. The start pose X0 coincides with the reference node R,
held at the origin: the reference frame is the world frame of every estimate, map and graph (slide 30).
A room scan (`stages/scanning.py`, slides 23-25) maps the start; the search (`stages/search.py`, slides
26-29) places stops of 12 images (`stages/excursion.py`), homes onto every recognised target and back
onto the reference (slides 30, 33-34, `arrivals.py`); stop relocalisation (`reloc.py`) and drives measured
by vision (`visual_odometry.py`) bound the drift between returns.
Stage 2 (slide 35, `stages/graph_building.py`): the planned pairs of found targets driven forth and back
(every pair, or above 6 targets a sparse 2-connected graph: `edge_selection.py`); the result carries the
`TargetGraph` (slide 39).
Application (slide 36): `navigate_to` (`navigation.py`) from an unknown pose.
The mission publishes checkpoints (`checkpoint.py`) at its stage boundaries and after every find, scan and
edge; `run_mission(..., resume=...)` goes on from the last one (a restarted planner) instead of starting anew.
"""

from __future__ import annotations

import time

import numpy as np

from factors.measurements import robot, target
from service.mission.arrivals import known_matcher
from service.mission.checkpoint import FullMissionResume, MissionStage
from service.mission.config import DrivePhase, MissionConfig, Planner
from service.mission.coverage import ConfigGrid, CoverageState, StencilCache, apply_stop, coverage_on_map
from service.mission.drive import CountedContext, CountingDriver
from service.mission.errors import MissionError
from service.mission.mission_state import MissionState
from service.mission.navigation import navigate_to
from service.mission.reloc import Keyframe, RelocConfig, RelocReport, StopRelocaliser, heading_consensus
from service.mission.results import Detection, HomingEvent, HomingKind, MissionResult, NavResult
from service.mission.roommap import path_length_m
from service.mission.sic import load_sic_or_default
from service.mission.stages.graph_building import graph_from_estimates, not_all_returned

_Mission = MissionState
"""the mission's state under its former private name (benches and tests drive its stages directly)."""


def _coverage_of_stops(m: MissionState, sic):
    """The coverage of the stops made so far on the current map (a resumed mission past its search)."""
    state = CoverageState.empty(ConfigGrid.from_room(m.room, m.cfg.search_unknown))
    cache = StencilCache(sic, m.room.resolution_m, max_radius_m=m.cfg.sic_reach_m)
    for st in m.stops:
        apply_stop(state, cache, st)
    return state


def run_mission(ctx, config: MissionConfig | None = None, resume: FullMissionResume | None = None) -> MissionResult:
    """The whole of stage 1 and stage 2 on `ctx` (see the module docstring). `resume`: an earlier planner's
    mission goes on from its last checkpoint: the search for the targets not yet found on the restored map
    (after a return to the reference, the pose is known there, unless the robot stands at it), or the graph
    edges not yet done."""
    cfg = config or MissionConfig()
    t0 = time.perf_counter()
    m = MissionState(ctx, cfg)
    total = len(m.target_features)
    if total == 0:
        raise MissionError("the mission needs at least one target image")
    sic = load_sic_or_default(cfg.sic_path)
    stage = MissionStage.SEARCH
    if resume is None:
        ctx.progress("start", targets_total=total)
        m.anchor()
        ctx.progress("room-estimation")
        m.estimate_room()
        m._room_images = m.drv.images
        m.checkpoint(MissionStage.SEARCH, [])
        found_before: list[int] = []
    else:
        cp = resume.checkpoint
        stage, found_before = cp.stage, resume.found()
        ctx.progress("start", targets_total=total, resumed=stage.value, targets_found=len(found_before))
        m.restore(resume)
        if stage is not MissionStage.DONE:  # done: only goto is left, it relocalises by itself
            m.measure_drives(DrivePhase.SEARCH if stage is MissionStage.SEARCH else DrivePhase.GRAPH)
            if not m.standing_at_reference():
                m.return_to_reference()
    room_images = m._room_images
    if stage is MissionStage.SEARCH:
        found, state, (search_images, search_travel) = m.search(sic, found_before)
        if len(found) < total:
            search_images, search_travel = m.drv.images, m.drv.travel_m
        m._search_counts = (search_images, search_travel)
        m.checkpoint(MissionStage.GRAPH, found)
    else:
        found, state = found_before, _coverage_of_stops(m, sic)
        search_images, search_travel = m._search_counts
    connected, failed, graph = set(), set(), None
    graph_travel, edge_policy = 0.0, ""
    if resume is not None and stage is not MissionStage.SEARCH:
        connected, failed = set(resume.checkpoint.connected), set(resume.checkpoint.failed)
    if cfg.home_on_targets and len(found) >= 1:
        if stage is not MissionStage.DONE:
            m.measure_drives(DrivePhase.GRAPH)
            m.map_found_targets(found)
            if cfg.build_graph and len(found) >= 2:
                travel0 = m.drv.travel_m
                connected, failed = m.build_graph(found, connected, failed)
                graph_travel = m.drv.travel_m - travel0
                edge_policy = m.edge_policy.value
            elif not_all_returned(m):
                m.return_to_reference()
        # without graph building the graph still carries the target nodes (navigation then drives on them)
        graph = graph_from_estimates(ctx, sorted(found), connected, failed)
    m.checkpoint(MissionStage.DONE, found, connected, failed)
    tgt_est = {}
    for tid in found:
        e = ctx.estimate(target(tid))
        if e is not None:
            tgt_est[tid] = (np.asarray(e[0], float), np.asarray(e[1], float))
    last = ctx.pose_key.index
    ks = np.unique(np.linspace(0, last, min(last + 1, cfg.report_trajectory_nodes)).astype(int))
    traj = []
    for k in ks:
        e = ctx.estimate(robot(int(k)))
        if e is not None:
            traj.append(np.asarray(e[0], float))
    cov_xy = coverage_on_map(state.grid, state.yes, m.room)  # the map may have grown since the search
    ok = len(found) == total
    ctx.progress("done", targets_found=len(found), targets_total=total, images_taken=m.drv.images)
    return MissionResult(
        ok=ok, reason="all targets found" if ok else f"{total - len(found)} of {total} targets not found",
        targets_total=total, targets_found=tuple(found), images_taken=m.drv.images, travel_m=m.drv.travel_m,
        search_images=search_images, search_travel_m=search_travel, room=m.room, reference_key=m.ref_key,
        reference_image=m.ref_image, stops=tuple(m.stops), detections=tuple(m.detections),
        homings=tuple(m.homings), coverage_xy_fraction=cov_xy, coverage_fraction=state.covered_fraction(),
        graph=graph, connected_pairs=tuple(sorted(connected)), failed_pairs=tuple(sorted(failed)),
        graph_travel_m=graph_travel, edge_policy=edge_policy,
        target_estimates=tgt_est, room_images=room_images, trajectory_est=np.asarray(traj) if traj else None,
        wall_s=time.perf_counter() - t0, keyframes=tuple(m.reloc.keyframes))


__all__ = ["CountedContext", "CountingDriver", "Detection", "DrivePhase", "HomingEvent", "HomingKind", "Keyframe",
           "MissionConfig", "MissionError", "MissionResult", "MissionState", "NavResult", "Planner", "RelocConfig",
           "RelocReport", "StopRelocaliser", "graph_from_estimates", "heading_consensus", "known_matcher",
           "navigate_to", "not_all_returned", "path_length_m", "run_mission"]
