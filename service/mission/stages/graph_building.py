"""Mission stage: graph building (seed slides 35, 39): the planned pairs of found targets (every pair, or the
sparse 2-connected graph of `service.mission.edge_selection`) driven forth and back."""

from __future__ import annotations

import logging
import math
from collections import Counter

import numpy as np

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import target
from service.mission.edge_selection import (
    Distances,
    EdgePolicy,
    next_drive,
    pair,
    plan_edges,
    replacement_edges,
    resolve_policy,
)
from service.mission.results import HomingKind
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


class GraphBuildingStage:
    """Graph building of `MissionState`."""

    def unmapped_targets(self, found: list[int]) -> list[int]:
        """Found targets standing in the map's unknown space (seen through a doorway, homed onto, never scanned)."""
        room = self.room
        if room is None or room.unknown is None:
            return []
        r = max(1, int(round(self.cfg.unmapped_target_radius_m / room.resolution_m)))
        out = []
        for tid in found:
            e = self.ctx.estimate(target(tid))
            if e is None:
                continue
            i, j = room.cell_of(float(e[0][0]), float(e[0][1]))
            if not room.inside(i, j):  # beyond every scan
                out.append(tid)
                continue
            win = room.unknown[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1]
            if win.size and bool(win.any()):
                out.append(tid)
        return out

    def map_found_targets(self, found: list[int]) -> None:
        """Scan a frontier (12 stereo pairs, slides 23-25) while a found target stands in unknown space.

        Graph building and navigation plan their drives in the map; a target found from a doorway stop
        (`search_unknown`) lies in a room no scan has mapped. The frontier is the search's (`explore`:
        most unknown space nearby); why: `docs/decisions/0014-map-found-targets.md`.
        """
        scanned = False
        while self.scans_done < self.cfg.max_scans:
            out = self.unmapped_targets(found)
            if not out:
                break
            log.info("targets %s stand in unmapped space: scanning a frontier", out)
            if not self.explore():
                break
            scanned = True
        if scanned:
            self.return_to_reference()  # the pose is known there (slide 30) before the graph drives start

    def build_graph(self, found: list[int], connected_before=(), failed_before=()):
        """Slide 35: drive the planned pairs forth and back (`edge_selection`: every pair, or the sparse
        2-connected graph); failure -> back to the reference, edge N/A. A sparse plan replaces a failed
        edge by others that keep the graph 2-connected where possible; the edges that failed are driven once
        more at the end (`_drive_failed_again`). The pairs in `connected_before` /
        `failed_before` (a resumed mission's edges done) are not driven again; a checkpoint follows every
        edge. Returns (connected, failed) pairs; a pair never planned is in neither (absent from the
        graph, not failed)."""
        from service.mission.checkpoint import MissionStage

        ids = sorted(found)
        est = {i: self.ctx.estimate(target(i)) for i in ids}
        known = [i for i in ids if est[i] is not None]
        sparse = resolve_policy(self.cfg.edges, len(known)) is EdgePolicy.SPARSE
        # all pairs drive in id order: the map's geodesics (a Dijkstra per target) only serve the sparse choice
        dist = target_distances({i: est[i][0] for i in known}, self.room if sparse else None)
        plan = plan_edges(dist, EdgePolicy.SPARSE if sparse else EdgePolicy.ALL, self.cfg.edge_neighbours)
        self.edge_policy = plan.policy  # the mission result reports it
        # a target without an estimate cannot be driven to: its pairs fail at once (as all pairs always did)
        failed = {pair(i, j) for i in ids for j in ids if i < j and (est[i] is None or est[j] is None)} \
            if not sparse else set()
        failed |= {pair(*e) for e in failed_before}
        connected = {pair(*e) for e in connected_before}
        pending = [e for e in plan.drives if pair(*e) not in connected | failed]
        homing_failures: Counter = Counter()
        given_up: set[int] = set()
        log.info("graph building: %s edges, %d drives planned (%.1f m estimated) over %d targets",
                 plan.policy.value, len(pending), plan.travel_m, len(known))
        at: int | None = None  # the graph drives start at the reference
        if pending and self.lost():
            # the search ended far from where the pose is known (three_rooms: a 0.37 m sigma after the last
            # stop, and the first edge's homings all failed): back to the reference first (slide 30)
            log.info("graph building starts lost: back to the reference first")
            self.return_to_reference()
        while pending:
            a, b = next_drive([pair(*e) for e in pending], dist, at) if sparse else pending[0]
            pending = [e for e in pending if pair(*e) != pair(a, b)]
            done = len(connected) + len(failed)
            self.ctx.progress("graph", edge=f"{a}-{b}", edges_done=done, edges_total=done + len(pending) + 1,
                              policy=plan.policy.value)
            missed = self._drive_edge(a, b)
            if missed is None:
                connected.add(pair(a, b))
                at = a
                self.checkpoint(MissionStage.GRAPH, found, connected, failed)
                continue
            failed.add(pair(a, b))
            self.return_to_reference()
            self.checkpoint(MissionStage.GRAPH, found, connected, failed)
            at = None
            if not sparse:
                continue
            homing_failures[missed] += 1
            if homing_failures[missed] >= MAX_TARGET_FAILURES:
                given_up.add(missed)
            # the planned pairs all stay; new ones keep the rest 2-connected, never a failed or given-up one
            nodes = [t for t in known if t not in given_up]
            kept = (connected | {pair(*e) for e in pending}) - failed
            extra = replacement_edges(dist, kept, failed, nodes)
            if extra:
                log.info("edge %d-%d failed (homing onto %d): adding %s", a, b, missed, sorted(extra))
                pending += sorted(extra)
        self._drive_failed_again(est, connected, failed, {pair(*e) for e in failed_before}, found, plan.policy)
        self.ctx.progress("graph", edges_done=len(connected) + len(failed), edges_total=len(connected) + len(failed),
                          policy=plan.policy.value)  # the last edge is done too
        self.return_to_reference()
        return connected, failed

    def _drive_edge(self, a: int, b: int) -> int | None:
        """Drive a -> b -> a, homing onto each; the target whose arrival failed, or None."""
        return next((t for t in (a, b, a) if not self.go_to_target(t)), None)

    def _drive_failed_again(self, est, connected: set, failed: set, failed_before: set, found, policy) -> None:
        """Each edge that failed in this run (both targets estimated) is driven once more after the planned
        ones (`MissionConfig.edge_retries` rounds), from where the last drive ended (a target homed onto or
        the reference), not from where its first drive went wrong. A target whose homing fails on such a
        second drive is not driven to again in that round (a target placed wrong fails every edge). A resumed
        mission's failed edges (`failed_before`) are not driven again."""
        from service.mission.checkpoint import MissionStage

        for round_ in range(self.cfg.edge_retries):
            again = sorted(p for p in failed - failed_before if est[p[0]] is not None and est[p[1]] is not None)
            if not again:
                return
            log.info("graph building: %d failed edges driven again (round %d): %s", len(again), round_ + 1,
                     ", ".join(f"{a}-{b}" for a, b in again))
            missed_again: set[int] = set()
            for a, b in again:
                if missed_again & {a, b}:  # its homing failed on a second drive already: its estimate is off
                    log.info("edge %d-%d not driven again: target %d failed on its second drive", a, b,
                             min(missed_again & {a, b}))
                    continue
                self.ctx.progress("graph", edge=f"{a}-{b}", edges_done=len(connected),
                                  edges_total=len(connected) + len(failed), policy=policy.value, retry=round_ + 1)
                missed = self._drive_edge(a, b)
                if missed is None:
                    failed.discard(pair(a, b))
                    connected.add(pair(a, b))
                    log.info("edge %d-%d ok when driven again", a, b)
                else:
                    missed_again.add(missed)
                    self.return_to_reference()
                self.checkpoint(MissionStage.GRAPH, found, connected, failed)


MAX_TARGET_FAILURES = 2
"""a sparse plan adds no more replacement edges to a target whose homing failed in this many edge drives
(its planned edges are still driven): a target the robot cannot home onto would otherwise draw one
failed drive, and one return to the reference, per other target."""


def target_distances(xyt: dict[int, np.ndarray], room) -> Distances:
    """Estimated travel distances between targets and from the reference: geodesic over the room map's
    free cells where it reaches both, else the straight line (the map may not join every target)."""
    ids = sorted(xyt)
    xy = {i: np.asarray(xyt[i], float)[:2] for i in ids}
    d = Distances.euclidean(xy)
    if room is None or not ids:
        return d
    between, start = d.between_m.copy(), d.from_start_m.copy()

    def lookup(field: np.ndarray, p: np.ndarray) -> float:
        i, j = room.cell_of(float(p[0]), float(p[1]))
        if not room.inside(i, j) or not room.free[i, j]:
            i, j = room.cell_of(*room.nearest_free(float(p[0]), float(p[1])))
        return float(field[i, j]) if room.inside(i, j) else math.inf

    for a, i in enumerate(ids):
        field = room.geodesic_from(float(xy[i][0]), float(xy[i][1]))
        g0 = lookup(field, np.zeros(2))
        if math.isfinite(g0):
            start[a] = max(g0, start[a])
        for b, j in enumerate(ids):
            g = lookup(field, xy[j])
            if b != a and math.isfinite(g):
                between[a, b] = max(g, d.between_m[a, b])
    between = np.maximum(between, between.T)  # a geodesic found one way only holds the other way too
    return Distances(tuple(ids), between, start)


def not_all_returned(m) -> bool:
    """True when the last homing was not onto the reference (the robot is away from it)."""
    return bool(m.homings) and m.homings[-1].kind is not HomingKind.REFERENCE


def graph_from_estimates(ctx, ids, connected, failed):
    """TargetGraph from the context: the back end's joint estimate when offered, else marginals. Edges for
    the pairs in `connected` and `failed` only (N/A for a failed one)."""
    fn = getattr(ctx, "target_graph", None)
    if fn is not None:
        try:
            return fn(set(connected), set(failed))
        # BusError/GraphError (VisnavError), a bad reply (ValueError, KeyError), GTSAM (RuntimeError)
        except (VisnavError, RuntimeError, ValueError, KeyError) as e:
            log.warning("context target_graph failed (%s); composing marginals", e)
    nodes, edges = [], []
    est = {i: ctx.estimate(target(i)) for i in ids}
    for i in ids:
        if est[i] is not None:
            p, c = est[i]
            nodes.append(TargetNode(int(i), float(p[0]), float(p[1]), float(p[2]), tuple(map(tuple, np.asarray(c)))))
    # only the pairs driven: a pair never planned (sparse graph) is absent, not failed
    for i, j in sorted({pair(*e) for e in connected} | {pair(*e) for e in failed}):
        if (i, j) in failed or est.get(i) is None or est.get(j) is None:
            edges.append(TargetEdge.failed(i, j))
        else:
            pi, ci = est[i]
            pj, cj = est[j]
            c, s = math.cos(pi[2]), math.sin(pi[2])
            R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
            d = R @ (np.asarray(pj) - np.asarray(pi))
            d[2] = wrap_angle(d[2])
            edges.append(TargetEdge.from_pose_cov(i, j, d, R @ (np.asarray(ci) + np.asarray(cj)) @ R.T))
    return TargetGraph(nodes=tuple(nodes), edges=tuple(edges))
