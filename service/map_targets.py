"""New targets for a stored map: added to the map by `visnav add-target`, searched for and connected by the service.

`add_target` stores the image in the map (written atomically); a target with an image but no node in the
graph is *unplaced*. `visnav serve --map` places the unplaced targets before it serves `goto`
(`place_new_targets`): it relocalises on the map (rotate and match against its targets and keyframes),
searches with the stored room map (the mission's search stage, no new room scans: the map is the map),
homes onto each new target it finds and connects it to its `NEIGHBOURS` nearest placed targets by driving
there and back (the mission's edge drive). The other edges are not driven again: the graph keeps them as
stored, adds the new nodes and edges (from the session's estimate), and the service writes the map back.
Why two neighbours: `docs/decisions/0027-new-target-neighbours.md`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import REFERENCE, NodeKey, target
from service.map_store import MapError, StoredMap, load_map, save_map

log = logging.getLogger(__name__)

NEIGHBOURS = 2
"""a new target is connected to this many placed targets, nearest first (fewer when the graph has fewer)."""


@dataclass(frozen=True)
class Placement:
    """What `place_new_targets` did: targets placed and missed, edges driven, the graph with the new ones."""

    placed: tuple[int, ...]
    not_found: tuple[int, ...]
    connected: tuple[tuple[int, int], ...]
    failed: tuple[tuple[int, int], ...]
    graph: TargetGraph
    images: int
    travel_m: float
    reason: str


def unplaced_targets(stored: StoredMap) -> list[int]:
    """Targets with an image in the map but no node in its graph (added by `add_target`)."""
    placed = {n.target_id for n in stored.graph.nodes}
    return sorted(t for t in stored.target_images if t not in placed)


def add_target(path: str | Path, target_id: int, image_file: str | Path) -> StoredMap:
    """Store `image_file` as target `target_id` of the map at `path` (atomically); returns the map as read back.
    Refuses an id the map has, an image that does not decode, an image of another size than the camera's."""
    from service.messages.images import decode_image
    from service.messages.validate import MessageError

    stored = load_map(path)
    if target_id < 0:
        raise MapError(f"target id must be >= 0, got {target_id}")
    if target_id in stored.target_images:
        raise MapError(f"map {stored.path}: target {target_id} is already in the map")
    f = Path(image_file)
    if not f.is_file():
        raise MapError(f"image {f}: no such file")
    try:
        image = decode_image(f.read_bytes())
    except MessageError:
        raise MapError(f"image {f} does not decode as an image") from None
    cam = stored.camera
    if image.shape != (cam.height_px, cam.width_px):
        raise MapError(f"image {f} is {image.shape[1]}x{image.shape[0]} px; the map's camera takes "
                       f"{cam.width_px}x{cam.height_px}")
    save_map(stored.path, dataclasses.replace(stored, target_images={**stored.target_images, target_id: image}))
    return load_map(stored.path)


def room_copy(room):
    """The search marks unreachable cells in its room map: it gets a copy, the stored map stays as it is."""
    if room is None:
        return None
    arrays = {f.name: getattr(room, f.name).copy() for f in dataclasses.fields(room)
              if isinstance(getattr(room, f.name), np.ndarray)}
    return dataclasses.replace(room, **arrays, futile_bumps_m=list(room.futile_bumps_m),
                               closed_passages=[ij.copy() for ij in room.closed_passages])


def _nearest(ctx, ids: list[int], tid: int, k: int) -> list[int]:
    e = ctx.estimate(target(tid))
    if e is None:
        return []
    p = np.asarray(e[0], float)

    def dist(i: int) -> float:
        q = ctx.estimate(target(i))
        return math.inf if q is None else math.hypot(q[0][0] - p[0], q[0][1] - p[1])
    return sorted(ids, key=dist)[:k]


def place_new_targets(ctx, stored: StoredMap, landmarks: dict[int, tuple[NodeKey, object]], config) -> Placement:
    """Search for the map's unplaced targets and connect each one found (see the module docstring).

    `ctx`: the planner's mission context (its estimator holding the map); `landmarks`: the map's keyframes
    as the estimator holds them (`service.map_service.map_landmarks`); `config`: the `MissionConfig`."""
    from frontend.target_match import TargetMatcher
    from service.mission.mission_state import MissionState
    from service.mission.navigation import relocalise
    from service.mission.sic import load_sic_or_default

    new_ids = unplaced_targets(stored)
    old_ids = [n.target_id for n in stored.graph.nodes]
    ref = next((kf for kf in stored.keyframes if kf.key == REFERENCE), None)
    if ref is None:
        raise MapError(f"map {stored.path}: no reference image (keyframe r0): new targets cannot be searched for")
    if stored.room is None:
        raise MapError(f"map {stored.path}: no room map: new targets cannot be searched for")
    m = MissionState(ctx, config)
    m.room = room_copy(stored.room)
    m.scans_done = config.max_scans  # no room scans: the stored room map is searched
    m.ref_key, m.ref_image = REFERENCE, ref.image
    m.ref_features = next((f for node, f in landmarks.values() if node == REFERENCE), None)
    for node, f in landmarks.values():
        if node != REFERENCE:
            m.reloc.add_keyframe(node, f)  # the stops relocalise on the stored keyframes too
    feats = dict(m.target_features)

    def result(placed, connected, failed, graph, reason):
        return Placement(tuple(placed), tuple(t for t in new_ids if t not in placed), tuple(sorted(connected)),
                         tuple(sorted(failed)), graph, m.drv.images, m.drv.travel_m, reason)

    ctx.progress("place-targets", targets=new_ids)
    start, _ = relocalise(m, {i: (target(i), feats[i]) for i in old_ids}, landmarks, m.rng)
    if start is None:
        return result((), set(), set(), stored.graph, "not relocalised on the map")
    m.target_features = {i: feats[i] for i in new_ids}
    m.matcher = TargetMatcher(m.target_features, ctx.camera, config.target_thresholds, config.relpose)
    found, _, _ = m.search(load_sic_or_default(config.sic_path))
    m.target_features = feats
    connected, failed = set(), set()
    for tid in found:
        for i in _nearest(ctx, old_ids, tid, NEIGHBOURS):
            pair = (min(i, tid), max(i, tid))
            ctx.progress("graph", edge=f"{pair[0]}-{pair[1]}")
            if m.go_to_target(tid) and m.go_to_target(i) and m.go_to_target(tid):
                connected.add(pair)
            else:
                failed.add(pair)
                m.return_to_reference()
    graph = extend_graph(ctx, stored.graph, found, connected, failed)
    placed = [t for t in found if any(n.target_id == t for n in graph.nodes)]
    return result(placed, connected, failed, graph,
                  "placed" if len(placed) == len(new_ids) else f"{len(new_ids) - len(placed)} not found")


def extend_graph(ctx, graph: TargetGraph, new_ids, connected, failed) -> TargetGraph:
    """`graph` with the new targets' nodes (the session's marginals) and their edges (the session's relative
    estimates); the stored nodes and edges are kept as they are."""
    nodes = list(graph.nodes)
    for tid in new_ids:
        e = ctx.estimate(target(tid))
        if e is not None:
            p, c = np.asarray(e[0], float), np.asarray(e[1], float)
            nodes.append(TargetNode(int(tid), float(p[0]), float(p[1]), float(p[2]),
                                    tuple(tuple(float(v) for v in r) for r in 0.5 * (c + c.T))))
    edges = list(graph.edges)
    for a, b in sorted(failed):
        edges.append(TargetEdge.failed(a, b))
    for a, b in sorted(connected):
        rel = ctx.relative(target(a), target(b))
        edges.append(TargetEdge.failed(a, b) if rel is None else TargetEdge.from_pose_cov(a, b, rel[0], rel[1]))
    return TargetGraph(nodes=tuple(nodes), edges=tuple(edges))


__all__ = ["NEIGHBOURS", "Placement", "add_target", "extend_graph", "place_new_targets", "room_copy",
           "unplaced_targets"]
