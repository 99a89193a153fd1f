"""`visnav report LOG`: the run report (`service.mission.report.write_report`) rebuilt from a run log.

Everything comes from the logged messages: targets and edges from the last `map/target_graph`,
images from `camera/capture`, travel from `odometry`, the estimated trajectory from the robot's
`estimate/pose` messages (the online estimate of each node when it was made, not re-smoothed), the
room map and coverage from `map/room_grid` (`foxglove.Grid`) and `map/room_walls`, the truth from
`truth/pose` and the simulator world named in the log's config metadata, expressed in the reference
frame (the truth at the pose tied to the reference). A truncated log gives the report of the
complete chunks (`LogReport.truncated`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from factors.measurements import NodeKind, PoseCoincidence
from service.live.scene import grid_arrays, walls_from_scene
from service.log_segments import read_run_contents
from service.mcap_log import LogContents
from service.messages import (
    CameraImage,
    MeasurementMsg,
    MessageError,
    NodeStatus,
    Odometry,
    PoseEstimate,
    TargetGraphMsg,
    TargetRegistration,
    TruthPose,
    decode,
    spec_for_key,
)
from visnav.errors import VisnavError

log = logging.getLogger(__name__)


class LogReportError(VisnavError, ValueError):
    """The log holds nothing a report can be built from."""


@dataclass
class LogResult:
    """The fields of `service.mission.mission.MissionResult` that `write_report` reads, from a log."""

    reason: str
    targets_total: int
    targets_found: tuple[int, ...]
    images_taken: int
    travel_m: float
    search_images: int
    search_travel_m: float
    room: Any = None
    graph: Any = None
    target_estimates: dict = field(default_factory=dict)
    coverage_xy_fraction: np.ndarray | None = None
    coverage_fraction: float = 0.0
    trajectory_est: np.ndarray | None = None
    stops: tuple = ()
    reference_image: np.ndarray | None = None
    reference_key: Any = None
    wall_s: float = 0.0
    graph_travel_m: float = 0.0
    """travel from the planner's first `graph` status to its edge statement after the graph building."""
    edge_policy: str = ""


@dataclass(frozen=True)
class LogReport:
    report_path: Path
    metrics: dict
    n_messages: int
    truncated: bool


def _json(payload: bytes) -> dict:
    return json.loads(payload)


def result_from_log(contents: LogContents) -> tuple[LogResult, dict]:
    """(the result, facts for the truth: 'config', 'truth' rows (pose_index, x, y, theta), 'ref_index')."""
    from factors.graph import TargetGraph
    from service.nodes.estimator import EDGES_PHASE

    images, travel, total, done, search = 0, 0.0, 0, None, None
    graph_from: float | None = None
    graph_to: float | None = None
    policy = ""
    registered: set[int] = set()
    graph = None
    robot_est: dict[int, np.ndarray] = {}
    truth: dict[int, tuple[float, float, float]] = {}
    ref_index = None
    grid = walls = None
    for r in contents.records:
        spec = spec_for_key(r.topic)
        if spec is None:  # visnav's own Foxglove messages (not bus messages): keep the newest of each
            if r.topic.endswith("/map/room_grid"):
                grid = _json(r.payload)
            elif r.topic.endswith("/map/room_walls"):
                walls = _json(r.payload)
            continue
        try:
            m = decode(r.payload, spec.message)
        except MessageError as e:
            log.warning("skipping logged message on %s: %s", r.topic, e)
            continue
        topic = r.topic
        if isinstance(m, CameraImage) and topic.endswith("/camera/capture"):
            images += 1
        elif isinstance(m, Odometry) and not m.kidnapped:
            travel += abs(m.dist_m)
        elif isinstance(m, TargetRegistration):
            registered.add(m.target_id)
        elif isinstance(m, TargetGraphMsg):
            graph = m.graph
        elif isinstance(m, PoseEstimate) and m.key.kind is NodeKind.ROBOT:
            robot_est[m.key.index] = m.pose
        elif isinstance(m, TruthPose):
            truth.setdefault(m.pose_index, (m.x_m, m.y_m, m.theta_rad))
        elif isinstance(m, MeasurementMsg) and ref_index is None and topic.endswith("/meas/mission"):
            mm = m.measurement
            if isinstance(mm, PoseCoincidence) and mm.to_key.kind is NodeKind.REFERENCE:
                ref_index = mm.from_key.index
        elif isinstance(m, NodeStatus) and m.node == "planner":
            if m.phase == "start" and "targets_total" in m.info:
                total = int(m.info["targets_total"])
            elif m.phase == "done":
                done = m.info
            elif m.phase == "target-found" and m.info.get("targets_found") == m.info.get("targets_total"):
                search = (images, travel)  # the last target detected: where the search ended
            elif m.phase == "graph" and graph_from is None:
                graph_from, policy = travel, str(m.info.get("policy", ""))
            elif m.phase == EDGES_PHASE and graph_from is not None and graph_to is None:
                graph_to = travel  # the mission states its edges once the graph drives are done
    if not contents.records:
        raise LogReportError("the log holds no complete message")
    g = TargetGraph.from_dict(graph) if graph is not None else None
    found = tuple(sorted(n.target_id for n in g.nodes)) if g is not None else ()
    est = {n.target_id: (np.array([n.x_m, n.y_m, n.theta_rad]), np.asarray(n.covariance, float))
           for n in (g.nodes if g is not None else ())}
    total = total or len(registered) or len(found)
    room, cov_xy, cov_frac = _room(grid, walls)
    if done is not None:
        reason = "all targets found" if len(found) >= total else f"{total - len(found)} of {total} targets not found"
    else:
        reason = "mission did not finish in this log"
    traj = np.array([robot_est[k] for k in sorted(robot_est)]) if robot_est else None
    wall_s = (contents.records[-1].log_time_ns - contents.records[0].log_time_ns) / 1e9
    graph_travel = 0.0 if graph_from is None else (graph_to if graph_to is not None else travel) - graph_from
    res = LogResult(reason=reason, targets_total=int(total), targets_found=found, images_taken=images,
                    travel_m=travel, search_images=(search or (images, travel))[0],
                    search_travel_m=(search or (images, travel))[1], room=room, graph=g,
                    target_estimates=est, coverage_xy_fraction=cov_xy, coverage_fraction=cov_frac,
                    trajectory_est=traj, wall_s=wall_s, edge_policy=policy,
                    graph_travel_m=graph_travel)
    config = None
    meta = contents.metadata.get("visnav", {})
    if "config" in meta:
        config = json.loads(meta["config"])
    return res, {"config": config, "truth": truth, "ref_index": ref_index}


def _room(grid: dict | None, walls: dict | None):
    if grid is None:
        return None, None, 0.0
    from service.mission.roommap import RoomMap

    g = grid_arrays(grid)
    w = walls_from_scene(walls) if walls is not None else np.zeros((0, 4))
    room = RoomMap(walls=w, obstacle_points=np.zeros((0, 2)), free=g.free, occupied=g.occupied,
                   origin_x_m=g.origin_x_m, origin_y_m=g.origin_y_m, resolution_m=g.resolution_m,
                   points=np.zeros((0, 3)))
    frac = float(np.nanmean(g.coverage)) if np.isfinite(g.coverage).any() else 0.0
    return room, g.coverage, frac


def _truth(facts: dict):
    """Simulator truth in the reference frame, when the log names a world and saw the reference pose."""
    from service.mission.report import truth_from_world
    from service.sim.world import load_world, shipped_world_path

    cfg, truth, k = facts["config"], facts["truth"], facts["ref_index"]
    if cfg is None or not truth:
        return None
    ref = truth.get(k if k is not None else min(truth))
    if ref is None:
        return None
    name = cfg.get("sim", {}).get("world", "")
    try:
        path = Path(name) if (name.endswith(".toml") or Path(name).exists()) else shipped_world_path(name)
        world = load_world(path)
    except (OSError, ValueError) as e:  # unknown name, missing file, malformed file (WorldError)
        log.warning("no truth in the report: the log's world %r does not load here (%s)", name, e)
        return None
    traj = np.array([truth[i] for i in sorted(truth)])
    return truth_from_world(world, ref, traj)


def report_from_log(log_path: str | Path, out_dir: str | Path | None = None) -> LogReport:
    """Write report.md, the plots and result.json for `log_path` into `out_dir` (default: the log's folder)."""
    from service.mission.report import write_report

    contents = read_run_contents(log_path)
    result, facts = result_from_log(contents)
    out = Path(out_dir) if out_dir else Path(log_path).parent
    extra = {"mode": "rebuilt from the log", "log": str(log_path)}
    if contents.truncated:
        extra["log_truncated_after_messages"] = len(contents.records)
    met = write_report(out, result, truth=_truth(facts), extra=extra, command=f"visnav report {log_path}")
    return LogReport(report_path=out / "report.md", metrics=met, n_messages=len(contents.records),
                     truncated=contents.truncated)
