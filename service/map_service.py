"""A stored map in the service: written at the end of `visnav run`, served by `visnav serve --map`.

Storing: `store_mission_map` puts the mission's map (`service.map_store`) in `<run dir>/map/`.

Serving: the estimator holds the map's nodes by priors (`map_priors`): each target T(i) at its stored pose
and covariance, each keyframe at its stored pose under a key of its own, `r<k>` with k >= 1 (r0 is the
reference, anchored at the origin as in every session; the session's robot poses X(k) start again at
X(0), so the mission's X keys cannot be reused). The `graph` queryable answers the stored graph as it
is, so the path of least uncertainty is the mission's. Serving writes into the map only after placing
new targets (`visnav add-target`, `service.map_targets`) and after re-measuring an edge a goto found no
longer holding (`service.map_refresh`): the grown or refreshed map is written atomically.
`goto` from an unknown pose is the thesis' rotate-and-match (`navigate_to`): a full turn of 12 images
matched against the targets and the keyframes (`map_landmarks`), homing onto the best, then the path.
Every measurement of the session goes to its own log in the serve run directory.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

from factors.measurements import REFERENCE, NodeKey, NodeKind, PosePrior, target
from service.config import ServiceConfig
from service.map_store import MapSource, StoredMap, map_from_mission, save_map

log = logging.getLogger(__name__)

MAP_DIR = "map"
"""The map's directory inside a run directory."""


def store_mission_map(run_dir: Path, nodes: Any, result: Any, config: ServiceConfig) -> Path | None:
    """Write the map of a finished full mission to `run_dir/map`; None (logged) when there is nothing to
    store (no target found). A disk error is logged and the run goes on: the log still has everything."""
    if getattr(result, "graph", None) is None or not result.graph.nodes:
        log.info("no target graph: no map stored")
        return None
    planner = nodes.planner
    ctx = planner.ctx
    world = str(config.sim.world)
    if world.endswith(".toml") and Path(world).is_file():  # a world file: found again from any directory
        world = str(Path(world).resolve())
    src = MapSource(world=world, seed=int(config.sim.seed), camera_profile=str(config.sim.camera),
                    robot_id=config.robot_id)
    try:
        stored = map_from_mission(result, ctx.target_images, ctx.camera, ctx.estimate,
                                  tilt=planner.tilt_calibration, source=src)
        path = save_map(Path(run_dir) / MAP_DIR, stored)
    except OSError as e:
        log.error("the map could not be stored in %s: %s", Path(run_dir) / MAP_DIR, e)
        return None
    log.info("map stored in %s: %d targets, %d keyframes", path, len(stored.graph.nodes), len(stored.keyframes))
    return path


def keyframe_key(stored_key: NodeKey, index: int) -> NodeKey:
    """The node a stored keyframe is held at while serving: the reference image stays R, the others r<index+1>."""
    return REFERENCE if stored_key == REFERENCE else NodeKey(NodeKind.REFERENCE, index + 1)


def map_priors(stored: StoredMap) -> list[PosePrior]:
    """Priors that hold the map's targets and keyframes at their stored poses and covariances (R is anchored
    by the estimator itself)."""
    out = [PosePrior(target(n.target_id), n.x_m, n.y_m, n.theta_rad, n.covariance) for n in stored.graph.nodes]
    for i, kf in enumerate(stored.keyframes):
        key = keyframe_key(kf.key, i)
        if key != REFERENCE:
            out.append(PosePrior(key, *kf.pose_xyt, kf.covariance))
    return out


def map_landmarks(stored: StoredMap) -> dict[int, tuple[NodeKey, Any]]:
    """The keyframes as `navigate_to` landmarks: id -(i + 1) -> (the node they are held at, image features)."""
    from frontend.features import extract

    return {-(i + 1): (keyframe_key(kf.key, i), extract(kf.image)) for i, kf in enumerate(stored.keyframes)}


def serve_map(config: ServiceConfig, stored: StoredMap, run_dir: Path, live: Any = None, layers: Any = None,
              stop: Any = None) -> int:
    """`visnav serve --map`: recorder, estimator (holding the map), simulator driver and planner in this
    process; places new targets if the map has any, then answers `graph` and `goto` until SIGINT/SIGTERM
    (or `stop` is set) and returns 0; after each goto, the edges it found stale are re-measured and the map
    written back (`service.map_refresh`). A signal while starting or placing raises
    `service.signals.MissionInterrupted` (the nodes closed, the log finished, the map as it was)."""
    from service.bus import Bus
    from service.nodes.runner import (
        NODE_NAMES,
        Nodes,
        _mission_config,
        publish_room_map,
        serve_until_signal,
        start_nodes,
    )

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    nodes = Nodes(Bus(config.robot_id, config.bus))

    def setup(interrupts) -> None:  # a signal while starting or placing: MissionInterrupted
        from service.map_refresh import MapRefresher
        from service.map_targets import unplaced_targets

        mission_config = _mission_config(config, layers)  # (a second): before "serving map" says it is ready
        start_nodes(nodes.bus, config, NODE_NAMES, run_dir / "run.mcap", layers=layers, into=nodes,
                    stored_map=stored)
        interrupts.check()  # a signal that came while the nodes were starting
        if live is not None:
            live.attach(nodes.bus.node("live"))
        if stored.room is not None:
            publish_room_map(nodes, stored.room, None, live)
        print(f"serving map {stored.path} ({len(stored.graph.nodes)} targets, {len(stored.keyframes)} "
              f"keyframes) on robot {config.robot_id}; log: {run_dir / 'run.mcap'}", file=sys.stderr, flush=True)
        served = place_and_store(nodes, stored, mission_config) if unplaced_targets(stored) else stored
        refresher = MapRefresher(nodes, served, mission_config, run_dir / "run.mcap")
        nodes.planner.after_goto = refresher.after_goto  # stale edges re-measured, the map written back

    return serve_until_signal(nodes, setup, stop)


def place_and_store(nodes: Any, stored: StoredMap, mission_config: Any) -> StoredMap:
    """Place the map's unplaced targets (`service.map_targets`), answer the grown graph and write the map
    back (atomically: `save_map`); returns the map as served now."""
    import dataclasses

    from service.map_targets import unplaced_targets

    todo = unplaced_targets(stored)
    print(f"searching for new target(s) {', '.join(map(str, todo))} on the stored room map", file=sys.stderr,
          flush=True)
    res = nodes.planner.place_targets(stored, mission_config)
    print(f"placed {list(res.placed)}, not found {list(res.not_found)}; edges driven {list(res.connected)}, "
          f"failed {list(res.failed)} ({res.images} images, {res.travel_m:.1f} m: {res.reason})", file=sys.stderr,
          flush=True)
    if not res.placed:
        return stored
    grown = dataclasses.replace(stored, graph=res.graph)
    if stored.path is not None:  # on disk first: what the service answers is what a restart serves
        save_map(stored.path, grown)
        print(f"map {stored.path} written: {len(res.graph.nodes)} targets", file=sys.stderr, flush=True)
    est = nodes.estimator
    est.node.call_soon(lambda: est.hold_graph(res.graph))  # on the estimator's worker, in order with queries
    return grown


__all__ = ["MAP_DIR", "keyframe_key", "map_landmarks", "map_priors", "place_and_store", "serve_map",
           "store_mission_map"]
