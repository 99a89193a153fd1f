"""Later sessions on a stored map: find the edges that no longer hold, drive them again, write the map back.

Stale edges (`stale_edges`, `docs/decisions/0035-stale-edge-sigmas.md`), from one goto's outcome alone:
- a goto whose homing onto a target of its path failed marks the path's edge into that target;
- a goto that reached its goal with a final estimate more than `STALE_SIGMAS` from the goal's stored pose
  (Mahalanobis, the stored covariance plus the homing's own spread `HOMING_SIGMA_M`, `HOMING_SIGMA_DEG`: a
  third of the report's success tolerances) marks the path's last edge.

Re-measuring (`remeasure_edge`) drives the edge (a, b) forth and back as the mission's graph building does
(`ArrivalsMixin.go_to_target`: a, b, a), then onto b again so the robot stands where the goto left it. The
stored pose of b is what no longer holds, and the estimator holds it by a prior it cannot drop, so the
homings onto b's image go to a fresh node (`r<n>`, a key no stored keyframe is held at). The new pose of b
is a's stored pose composed with this run's relative estimate a -> fresh node (the edge measured
again; covariances composed to first order): the session's absolute estimates are not used, the stale
prior pulled them (the goto that found the edge stale ended on it). A fresh image taken at b becomes a
new keyframe (the changed view, for later relocalisations), placed the same way.

Stale keyframes (`stale_keyframe`): a goto whose relocalisation homed onto a stored keyframe, and whose
first target's homing then put the robot more than `STALE_SIGMAS` from where the keyframe's pose and the
drive had it (`HomingEvent.jump_sigmas`), marks that keyframe: a changed view (a moved box in it) the
homing converged on wrongly. At the end of a successful goto the robot drives to the keyframe's stored
pose, takes its view again and goes back onto the goal (`retake_keyframe`); the new view replaces the old
one under its key, placed from the goal's stored pose and this run's relative estimate, as above.

`MapRefresher` runs after each goto of `visnav serve --map` (and of the sessions bench): detects, re-measures,
writes the refreshed map atomically (`refreshed_map`, `save_map`; an entry in the manifest's `updates`
names this run's log), answers the new graph and, for the rest of the run, homes onto b at its fresh node.
An edge is re-measured, a keyframe taken again, at most once per run. Every measurement goes to this run's
own log.
"""

from __future__ import annotations

import enum
import logging
import math
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import REFERENCE, NodeKey, NodeKind, target
from service.map_store import MapUpdate, StoredKeyframe, StoredMap, save_map, utc_now
from service.mission.drive import DriveOutcome
from service.mission.report import target_nees
from visnav import se2

log = logging.getLogger(__name__)

STALE_SIGMAS = 3.0
"""a goto's final estimate further than this (Mahalanobis) from the goal's stored pose: the last edge is stale."""
HOMING_SIGMA_M = 0.10 / 3
"""the homing's own spread: a third of the report's position tolerance `NAV_POS_TOL_M` (0.10 m)."""
HOMING_SIGMA_DEG = 3.0 / 3
"""... and of its heading tolerance `NAV_YAW_TOL_DEG` (3 deg)."""
_HOMING_FAILED_RE = re.compile(r"^homing onto target (\d+) failed")


@dataclass(frozen=True)
class StaleEdge:
    """An edge of the stored graph a goto found no longer holding (into `to_id`), and why."""

    from_id: int
    to_id: int
    why: str

    @property
    def pair(self) -> tuple[int, int]:
        return min(self.from_id, self.to_id), max(self.from_id, self.to_id)


def stale_edges(graph: TargetGraph, path: tuple[int, ...], success: bool, reason: str,
                final_xyt: tuple[float, float, float] | None) -> list[StaleEdge]:
    """The stored edges one goto's outcome marks stale (see the module docstring); [] when none."""
    m = _HOMING_FAILED_RE.match(reason or "")
    if not success:
        if m and int(m.group(1)) in path:
            i = path.index(int(m.group(1)))
            if i > 0:
                return [StaleEdge(path[i - 1], path[i], "homing failed")]
        return []
    if len(path) < 2 or final_xyt is None:
        return []
    sigmas = goal_sigmas(graph.node(path[-1]), final_xyt)
    if sigmas > STALE_SIGMAS:
        return [StaleEdge(path[-2], path[-1], f"ends {sigmas:.1f} sigma off the stored target")]
    return []


def goal_sigmas(node: TargetNode, xyt: tuple[float, float, float]) -> float:
    """Mahalanobis distance of `xyt` from a stored target, its covariance plus the homing's own spread."""
    cov = node.covariance_matrix + np.diag([HOMING_SIGMA_M ** 2, HOMING_SIGMA_M ** 2,
                                            math.radians(HOMING_SIGMA_DEG) ** 2])
    return math.sqrt(target_nees(xyt, cov, (node.x_m, node.y_m, node.theta_rad)))


def stale_keyframe(nav: Any) -> int | None:
    """Index of the stored keyframe a goto's `NavResult` marks stale (module docstring), None when none."""
    if nav is None or nav.landmark_id is None or nav.landmark_jump_sigmas is None:
        return None
    return -int(nav.landmark_id) - 1 if nav.landmark_jump_sigmas > STALE_SIGMAS else None


def retake_keyframe(m: Any, kf: StoredKeyframe, goal_id: int, goal_node: NodeKey, goal_stored: TargetNode
                    ) -> tuple[StoredKeyframe | None, NodeKey | None]:
    """From the goal just reached, drive to `kf`'s stored pose, take its view again and home back onto the
    goal (`m`: a `MissionState` on the serving context). Returns the new keyframe (same key; placed from the
    goal's stored pose and the relative estimate goal -> view) and the node its image was taken at, or
    (None, None) when there is no path or no estimate."""
    ctx = m.ctx
    ctx.progress("retake-keyframe", key=str(kf.key))
    x, y, th = kf.pose_xyt
    if m.drive_to((x, y), th, tol_m=0.08) is DriveOutcome.NO_PATH:
        return None, None
    image = m.drv.capture()
    view_node = ctx.pose_key
    rel = ctx.relative(goal_node, view_node)
    if not m.go_to_target(goal_id, goal_node):
        log.info("homing back onto target %d after taking keyframe %s again failed", goal_id, kf.key)
    if rel is None:
        return None, None
    p, c = compose_xyt((goal_stored.x_m, goal_stored.y_m, goal_stored.theta_rad), goal_stored.covariance_matrix,
                       *rel)
    return StoredKeyframe(kf.key, tuple(float(v) for v in p), _cov(c), np.ascontiguousarray(image, np.uint8)), \
        view_node


class Outcome(enum.StrEnum):
    REMEASURED = "re-measured"
    """driven forth and back: the target's node, the edge and a new keyframe are this run's."""
    FAILED = "failed"
    """a homing onto the far target (or back onto the near one) failed: the edge is N/A, as in the mission."""
    NOT_STARTED = "not started"
    """the homing onto the near target failed: nothing measured, the map is left as it is."""
    SKIPPED = "skipped"
    """re-measured already in this run."""


@dataclass(frozen=True)
class Remeasurement:
    """One stale edge driven again: what came of it and, when re-measured, the map's new parts."""

    stale: StaleEdge
    outcome: Outcome
    reason: str
    node: TargetNode | None = None
    """the far target's node from this run's estimate (re-measured only)."""
    edge: TargetEdge | None = None
    """the edge from this run's relative estimate (re-measured), N/A (failed), None (left as stored)."""
    keyframe: StoredKeyframe | None = field(default=None, repr=False)
    """the fresh view of the far target (re-measured only)."""
    moved_m: float | None = None
    """how far the far target's stored position moved."""


def refreshed_map(stored: StoredMap, done: Sequence[Remeasurement], update: MapUpdate | None = None,
                  replaced: dict[int, StoredKeyframe] | None = None) -> StoredMap:
    """`stored` with the re-measurements' nodes, edges and keyframes in place (other nodes and edges as
    stored; a new edge where the graph had none), keyframe i replaced by `replaced[i]`, and `update`
    appended to its history."""
    nodes = {n.target_id: n for n in stored.graph.nodes}
    edges = list(stored.graph.edges)
    keyframes = list(stored.keyframes)
    for i, kf in (replaced or {}).items():
        keyframes[i] = kf
    for r in done:
        if r.node is not None:
            nodes[r.node.target_id] = r.node
        if r.keyframe is not None:
            keyframes.append(r.keyframe)
        if r.edge is not None:
            i = next((k for k, e in enumerate(edges) if {e.from_id, e.to_id} == {r.edge.from_id, r.edge.to_id}),
                     None)
            if i is None:
                edges.append(r.edge)
            else:
                edges[i] = r.edge
    graph = TargetGraph(nodes=tuple(nodes[n.target_id] for n in stored.graph.nodes), edges=tuple(edges))
    updates = stored.updates + ((update,) if update is not None else ())
    return replace(stored, graph=graph, keyframes=tuple(keyframes), updates=updates)


def fresh_keyframe_key(stored: StoredMap) -> NodeKey:
    """The key of a keyframe added to `stored` now: `r<n>`, n one past its keyframes (the node the next
    session holds it at, `service.map_service.keyframe_key`)."""
    return NodeKey(NodeKind.REFERENCE, len(stored.keyframes) + 1)


def _cov(c: Any) -> tuple[tuple[float, ...], ...]:
    c = np.asarray(c, float)
    return tuple(tuple(float(v) for v in row) for row in 0.5 * (c + c.T))


def compose_xyt(a_xyt: Any, a_cov: Any, rel_xyt: Any, rel_cov: Any) -> tuple[np.ndarray, np.ndarray]:
    """Pose a ⊕ rel (world frame) and its covariance over (x, y, theta) to first order: `a_cov` over the
    world coordinates, `rel_cov` over (dx, dy, dtheta) in a's body frame (`factors.results`), independent."""
    a, r = np.asarray(a_xyt, float), np.asarray(rel_xyt, float)
    c, s = math.cos(a[2]), math.sin(a[2])
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = se2.compose(a, r)
    Ja = np.array([[1.0, 0.0, -s * r[0] - c * r[1]], [0.0, 1.0, c * r[0] - s * r[1]], [0.0, 0.0, 1.0]])
    cov = Ja @ np.asarray(a_cov, float) @ Ja.T + R @ np.asarray(rel_cov, float) @ R.T
    return out, 0.5 * (cov + cov.T)


def remeasure_edge(m: Any, stale: StaleEdge, fresh: NodeKey, near_node: NodeKey, keyframe_key: NodeKey,
                   near_stored: TargetNode, stored_node: TargetNode | None = None
                   ) -> tuple[Remeasurement, NodeKey | None]:
    """Drive `stale` again (see the module docstring) with `m`, a `MissionState` on the serving context.

    `fresh`: the node the far target's homings go to (not held by the estimator yet); `near_node`: the
    node the near target is held at, `near_stored` its stored node (the new poses are placed from it);
    `keyframe_key`: the stored key of the new keyframe; `stored_node`: the far target as stored (for
    `moved_m`). Returns the outcome and the robot node the keyframe image was taken at (None unless
    re-measured)."""
    ctx = m.ctx
    a, b = stale.from_id, stale.to_id
    ctx.progress("remeasure", edge=f"{a}-{b}")
    lo, hi = stale.pair
    if not m.go_to_target(a, near_node):
        return Remeasurement(stale, Outcome.NOT_STARTED, f"homing onto target {a} failed"), None
    if not m.go_to_target(b, fresh):
        return Remeasurement(stale, Outcome.FAILED, f"homing onto target {b} failed",
                             edge=TargetEdge.failed(lo, hi)), None
    image = m.drv.capture()  # the changed view, taken where the homing onto b ended
    view_node = ctx.pose_key
    if not m.go_to_target(a, near_node):
        return Remeasurement(stale, Outcome.FAILED, f"homing back onto target {a} failed",
                             edge=TargetEdge.failed(lo, hi)), None
    if not m.go_to_target(b, fresh):  # the robot stands on the goal again; the edge is measured either way
        log.info("homing onto target %d again failed: the robot stays at target %d", b, a)
    rel, rel_view = ctx.relative(near_node, fresh), ctx.relative(near_node, view_node)
    if rel is None or rel_view is None:
        return Remeasurement(stale, Outcome.FAILED, "the estimator holds no estimate of the fresh nodes",
                             edge=TargetEdge.failed(lo, hi)), None
    a_xyt, a_cov = (near_stored.x_m, near_stored.y_m, near_stored.theta_rad), near_stored.covariance_matrix
    p, c = compose_xyt(a_xyt, a_cov, *rel)
    node = TargetNode(int(b), float(p[0]), float(p[1]), float(p[2]), _cov(c))
    pv, cv = compose_xyt(a_xyt, a_cov, *rel_view)
    kf = StoredKeyframe(keyframe_key, tuple(float(v) for v in pv), _cov(cv), np.ascontiguousarray(image, np.uint8))
    edge = TargetEdge.from_pose_cov(lo, hi, *(rel if a == lo else ctx.relative(fresh, near_node)))
    old = stored_node
    moved = math.hypot(node.x_m - old.x_m, node.y_m - old.y_m) if old is not None else None
    return Remeasurement(stale, Outcome.REMEASURED, "driven forth and back", node=node,
                         edge=edge, keyframe=kf, moved_m=moved), view_node


class MapRefresher:
    """After each goto on a stored map: stale edges found, re-measured, the map written (module docstring).

    `nodes`: the runner's `Nodes` (planner and estimator in this process); `stored`: the map as served;
    `mission_config`: the run's `MissionConfig` (homing, approach); `log_path`: this run's log (named in
    the map's history)."""

    def __init__(self, nodes: Any, stored: StoredMap, mission_config: Any = None, log_path: Path | None = None):
        self.nodes = nodes
        self.stored = stored
        self.mission_config = mission_config
        self.log_path = log_path
        self.done: list[Remeasurement] = []
        self.keyframes_retaken: list[int] = []
        """indices of the stored keyframes taken again in this run."""
        self._fresh_index = len(stored.keyframes) + 1
        """fresh target nodes: r<n> from one past the keyframes held (r1..r<len>), counted over the run."""
        self._state = None

    @property
    def edges_remeasured(self) -> int:
        return sum(r.outcome is Outcome.REMEASURED for r in self.done)

    def _mission(self):
        from service.map_targets import room_copy
        from service.mission.config import DrivePhase, MissionConfig
        from service.mission.mission_state import MissionState

        if self._state is None:
            ctx = self.nodes.planner.ctx
            m = MissionState(ctx, self.mission_config or MissionConfig())
            m.room = room_copy(self.stored.room)
            ref = next((kf for kf in self.stored.keyframes if kf.key == REFERENCE), None)
            if ref is not None:
                from frontend.features import extract

                m.ref_key, m.ref_image, m.ref_features = REFERENCE, ref.image, extract(ref.image)
            m.measure_drives(DrivePhase.GRAPH)
            self._state = m
        return self._state

    def after_goto(self, res: Any, nav: Any = None) -> list[Remeasurement]:
        """Check one goto's result (`GotoResult`, and its `NavResult` for the keyframe it relocalised on),
        re-measure the edges it found stale, take a stale keyframe again, write the map. Returns the edges'
        re-measurements."""
        path = tuple(int(t) for t in res.path)
        final = (float(res.x_m), float(res.y_m), float(res.theta_rad)) if path else None
        found = stale_edges(self.stored.graph, path, bool(res.success), str(res.reason), final)
        for a, b in getattr(nav, "failed_legs", ()):  # arrivals that failed before a relocalisation
            if all(st.pair != (min(a, b), max(a, b)) for st in found):
                found.append(StaleEdge(a, b, "homing failed, then relocalised"))
        out = self._edges_after_goto(res, found) if found else []
        i = stale_keyframe(nav)
        if i is not None and i < len(self.stored.keyframes):
            self._keyframe_after_goto(res, nav, i)
        return out

    def _keyframe_after_goto(self, res: Any, nav: Any, i: int) -> None:
        kf = self.stored.keyframes[i]
        why = f"the first target's homing after it jumped {nav.landmark_jump_sigmas:.1f} sigma"
        log.info("keyframe %s no longer holds: %s", kf.key, why)
        _say(f"keyframe {kf.key} no longer holds ({why})")
        if i in self.keyframes_retaken:
            _say(f"keyframe {kf.key}: taken again already in this run")
            return
        if not res.success or not res.path:
            _say(f"keyframe {kf.key}: left as stored (the goto did not reach its goal)")
            return
        planner = self.nodes.planner
        goal = int(res.path[-1])
        goal_node = planner.target_nodes.get(goal, target(goal))
        with planner.nav_lock:
            try:
                new, view_node = retake_keyframe(self._mission(), kf, goal, goal_node, self.stored.graph.node(goal))
            except Exception:  # boundary: a drive that broke (bus, back end) leaves the keyframe as stored
                log.exception("taking keyframe %s again", kf.key)
                new = view_node = None
            if new is None:
                _say(f"keyframe {kf.key}: left as stored (no path to it or no estimate)")
                return
            self.keyframes_retaken.append(i)
            from frontend.features import extract

            planner.landmarks[-(i + 1)] = (view_node, extract(new.image))
            _say(f"keyframe {kf.key} taken again at ({new.pose_xyt[0]:.2f}, {new.pose_xyt[1]:.2f})")
            self._write([], {i: new})

    def _edges_after_goto(self, res: Any, found: list[StaleEdge]) -> list[Remeasurement]:
        planner = self.nodes.planner
        out: list[Remeasurement] = []
        with planner.nav_lock:
            for st in found:  # each written at once, so the keyframe keys stay apart
                log.info("edge %d-%d no longer holds: goto %d %s", st.from_id, st.to_id, res.target_id, st.why)
                _say(f"edge {st.from_id}-{st.to_id} no longer holds ({st.why})")
                if any(r.stale.pair == st.pair and r.outcome is not Outcome.SKIPPED for r in self.done):
                    r = Remeasurement(st, Outcome.SKIPPED, "re-measured already in this run")
                else:
                    r = self._remeasure(st)
                out.append(r)
                self.done.append(r)
                moved = f", target {st.to_id} moved {r.moved_m:.3f} m" if r.moved_m is not None else ""
                log.info("edge %d-%d %s: %s%s", st.from_id, st.to_id, r.outcome.value, r.reason, moved)
                _say(f"edge {st.from_id}-{st.to_id} {r.outcome.value}: {r.reason}{moved}"
                     + (f", keyframe {r.keyframe.key} added" if r.keyframe is not None else ""))
                if r.edge is not None:
                    self._write([r])
        return out

    def _remeasure(self, st: StaleEdge) -> Remeasurement:
        planner = self.nodes.planner
        m = self._mission()
        fresh = NodeKey(NodeKind.REFERENCE, self._fresh_index)
        self._fresh_index += 1
        near = planner.target_nodes.get(st.from_id, target(st.from_id))
        kf_key = fresh_keyframe_key(self.stored)  # the map is written after each re-measured edge
        g = self.stored.graph
        try:
            r, view_node = remeasure_edge(m, st, fresh, near, kf_key, g.node(st.from_id), g.node(st.to_id))
        except Exception as e:  # boundary: a drive that broke (bus, back end) leaves the edge as stored
            log.exception("re-measuring edge %d-%d", st.from_id, st.to_id)
            return Remeasurement(st, Outcome.NOT_STARTED, f"{type(e).__name__}: {e}"[:300])
        if r.outcome is Outcome.REMEASURED:
            from frontend.features import extract

            planner.target_nodes[st.to_id] = fresh
            planner.landmarks[-(len(self.stored.keyframes) + 1)] = (view_node, extract(r.keyframe.image))
        return r

    def _write(self, changed: list[Remeasurement], replaced: dict[int, StoredKeyframe] | None = None) -> None:
        replaced = replaced or {}
        update = MapUpdate(utc=utc_now(),
                           log=str(self.log_path) if self.log_path is not None else "",
                           edges_remeasured=tuple(f"{r.stale.pair[0]}-{r.stale.pair[1]}" for r in changed
                                                  if r.outcome is Outcome.REMEASURED),
                           edges_failed=tuple(f"{r.stale.pair[0]}-{r.stale.pair[1]}" for r in changed
                                              if r.outcome is Outcome.FAILED),
                           keyframes_added=tuple(str(r.keyframe.key) for r in changed if r.keyframe is not None),
                           keyframes_replaced=tuple(str(kf.key) for kf in replaced.values()))
        new = refreshed_map(self.stored, changed, update, replaced)
        if self.stored.path is not None:  # on disk first: what the service answers is what a restart serves
            try:
                save_map(self.stored.path, new)
            except OSError as e:
                log.error("the refreshed map could not be written to %s: %s; serving the map as it was",
                          self.stored.path, e)
                return
            _say(f"map {self.stored.path} written: edges re-measured {list(update.edges_remeasured)}, failed "
                 f"{list(update.edges_failed)}, keyframes added {list(update.keyframes_added)}, taken again "
                 f"{list(update.keyframes_replaced)}")
        self.stored = new
        est = self.nodes.estimator
        if est is not None:
            est.node.call_soon(lambda: est.hold_graph(new.graph))  # on the estimator's worker, in order


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


__all__ = ["HOMING_SIGMA_DEG", "HOMING_SIGMA_M", "STALE_SIGMAS", "MapRefresher", "Outcome", "Remeasurement",
           "StaleEdge", "compose_xyt", "fresh_keyframe_key", "goal_sigmas", "refreshed_map", "remeasure_edge",
           "retake_keyframe", "stale_edges", "stale_keyframe"]
