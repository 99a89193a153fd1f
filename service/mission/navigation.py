"""Navigation from an unknown pose on the target graph (seed slide 36)."""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from factors.measurements import NodeKey, target
from frontend.features import Features
from service.mission.arrivals import ArrivalsMixin, known_matcher
from service.mission.config import DrivePhase, MissionConfig
from service.mission.context import target_features
from service.mission.drive import CountingDriver, DriveMixin
from service.mission.results import HomingKind, NavResult
from service.mission.roommap import RoomMap

log = logging.getLogger(__name__)


class NavigationState(ArrivalsMixin, DriveMixin):
    """What a navigation drives and homes with: the drive state over the room map, and its homings (no
    search, no stops, no graph building: `MissionState` has those)."""

    def __init__(self, ctx, drv, room: RoomMap | None, config: MissionConfig):
        self.init_drive_state(ctx, config, drv, room)
        self.homings: list = []


def navigate_to(ctx, graph, target_id: int, room: RoomMap | None = None, homing_config: Any = None,
                max_random_moves: int = 8, seed: int = 0,
                landmarks: Mapping[int, tuple[NodeKey, Features]] | None = None,
                target_nodes: Mapping[int, NodeKey] | None = None) -> NavResult:
    """Slide 36: rotate until a graph target is recognised (else a random move and retry), home onto it,
    then follow the lowest-cost path, homing onto each target on the way. An arrival that fails on the path
    relocalises again and replans (`MissionConfig.nav_relocalise_retries`).

    `landmarks`: more known poses to relocalise on (id < 0 -> (node the estimator holds, image features);
    a stored map's keyframes, `service.map_service`). Homed onto one of them, the robot enters the graph at
    the target nearest its estimate (approached and homed onto like the others). `target_nodes`: targets
    the estimator holds at another node than T(i) (measured afresh on a stored map, `service.map_refresh`):
    they are approached at and homed onto that node."""
    drv = CountingDriver(ctx)
    rng = np.random.default_rng(seed)
    ids = [n.target_id for n in graph.nodes]
    if target_id not in ids:
        return NavResult(success=False, reason=f"target {target_id} is not in the graph", goal_id=target_id,
                         start_id=None, path=(), final_pose=None, final_cov=None, images=0, travel_m=0.0,
                         random_moves=0)
    all_feats = target_features(ctx)
    feats = {i: all_feats[i] for i in ids if i in all_feats}
    m = NavigationState(ctx, drv, room, MissionConfig(homing=homing_config))
    m.measure_drives(DrivePhase.NAV)
    node_of = {i: (target_nodes or {}).get(i, target(i)) for i in ids}
    known = {i: (node_of[i], f) for i, f in feats.items()}
    start, moves = relocalise(m, known, landmarks, rng, max_random_moves)
    landmark, jump, failed, recoveries, failed_legs = None, None, None, 0, []
    while True:
        if start is None:
            reason = "no graph target recognised" if recoveries == 0 else \
                f"no graph target recognised after homing onto target {failed} failed"
            return _nav_result(ctx, drv, False, reason, target_id, None, (), moves, recoveries, landmark, jump,
                               failed_legs)
        first = 1  # homed onto the path's first target already
        landmark = jump = None
        if start not in feats:  # a landmark: the robot's pose is known, the nearest target is the way in
            log.info("relocalised on landmark %s (%s)", start, (landmarks or {})[start][0])
            landmark, start, first = start, _nearest_target(ctx, graph, list(feats), node_of), 0
        ids_path = _path_ids(graph, start, target_id)
        ctx.progress("nav-path", path=list(ids_path))
        failed = None
        for nxt in ids_path[first:]:
            est = ctx.estimate(node_of[nxt])
            if est is not None:
                t = np.asarray(est[0], float)
            else:
                n = graph.node(nxt)
                t = np.array([n.x_m, n.y_m, n.theta_rad])
            arrived = m.arrive(HomingKind.NAV, nxt, node_of[nxt], t, feats[nxt])
            if landmark is not None and nxt == ids_path[first] and arrived and m.homings:
                jump = m.homings[-1].jump_sigmas  # the keyframe's pose against the first target's
            if not arrived:
                failed = nxt
                i = ids_path.index(nxt)
                if i > 0:
                    failed_legs.append((ids_path[i - 1], nxt))
                break
        if failed is None:
            return _nav_result(ctx, drv, True, "reached", target_id, start, ids_path, moves, recoveries, landmark,
                               jump, failed_legs)
        if recoveries >= m.cfg.nav_relocalise_retries:
            return _nav_result(ctx, drv, False, f"homing onto target {failed} failed", target_id, start, ids_path,
                               moves, recoveries, landmark, jump, failed_legs)
        recoveries += 1
        log.info("homing onto target %d failed: relocalising again (%d of %d)", failed, recoveries,
                 m.cfg.nav_relocalise_retries)
        start, more = relocalise(m, known, landmarks, rng, max_random_moves)
        moves += more


def _path_ids(graph, start: int, target_id: int) -> tuple[int, ...]:
    """The graph's path of least uncertainty, or straight from `start` to the goal on the estimates."""
    path = graph.shortest_path(start, target_id)
    if path.ok:
        return tuple(path.target_ids)
    # no connected way in the graph: go straight on the estimates (both poses are known to the back end)
    log.info("graph has no path %s -> %s (%s): driving on the estimates", start, target_id, path.reason)
    return (start, target_id)


def _nav_result(ctx, drv, success: bool, reason: str, goal_id: int, start_id: int | None, path: tuple[int, ...],
                moves: int, recoveries: int, landmark: int | None, jump: float | None,
                failed_legs: list[tuple[int, int]]) -> NavResult:
    e = ctx.estimate(ctx.pose_key) if start_id is not None else None
    return NavResult(success=success, reason=reason, goal_id=goal_id, start_id=start_id, path=path,
                     final_pose=tuple(map(float, e[0])) if e else None, final_cov=e[1] if e else None,
                     images=drv.images, travel_m=drv.travel_m, random_moves=moves, landmark_id=landmark,
                     landmark_jump_sigmas=jump, relocalisations=recoveries, failed_legs=tuple(failed_legs))


def relocalise(m: ArrivalsMixin, known: dict[int, tuple[NodeKey, Features]],
               landmarks: Mapping[int, tuple[NodeKey, Features]] | None, rng, max_random_moves: int = 8,
               kind: HomingKind = HomingKind.RELOCALISE) -> tuple[int | None, int]:
    """Slide 36's relocalisation from an unknown pose: a 12-image turn matched against `known` and
    `landmarks` (ids < 0), homing onto the best; else a random move and again. Returns (id homed onto or
    None, random moves made)."""
    known = dict(known)
    for lid, (node, f) in (landmarks or {}).items():
        if lid >= 0:
            raise ValueError(f"landmark ids must be negative (targets are >= 0), got {lid}")
        known[lid] = (node, f)
    matcher = known_matcher(known, m.ctx.camera)
    moves = 0
    for attempt in range(max_random_moves + 1):
        m.ctx.progress("nav-scan", attempt=attempt)
        start = m.scan_and_home(known, matcher, kind)
        if start is not None:
            return start, moves
        moves += 1
        m.drv.move(float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0.3, 1.0)))
    return None, moves


def _nearest_target(ctx, graph, ids: list[int], node_of: Mapping[int, NodeKey]) -> int:
    """The target whose estimate is nearest the robot's (the graph's pose when the estimator has none)."""
    e = ctx.estimate(ctx.pose_key)
    here = np.asarray(e[0], float) if e is not None else np.zeros(3)

    def dist(i: int) -> float:
        est = ctx.estimate(node_of[i])
        p = np.asarray(est[0], float) if est is not None else np.array([graph.node(i).x_m, graph.node(i).y_m])
        return math.hypot(p[0] - here[0], p[1] - here[1])
    return min(ids, key=dist)
