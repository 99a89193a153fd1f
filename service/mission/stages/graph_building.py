"""Mission stage: graph building (seed slides 35, 39): every pair of found targets driven forth and back."""

from __future__ import annotations

import logging
import math

import numpy as np

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import target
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
        """Slide 35: every pair forth and back; failure -> back to the reference, edge N/A. The pairs in
        `connected_before` / `failed_before` (a resumed mission's edges done) are not driven again; a
        checkpoint follows every edge."""
        from service.mission.checkpoint import MissionStage

        ids = sorted(found)
        connected, failed = set(connected_before), set(failed_before)
        for a, i in enumerate(ids):
            for j in ids[a + 1:]:
                if (i, j) in connected or (i, j) in failed:
                    continue
                self.ctx.progress("graph", edge=f"{i}-{j}", edges_done=len(connected) + len(failed))
                ok = self.go_to_target(i) and self.go_to_target(j) and self.go_to_target(i)
                if ok:
                    connected.add((i, j))
                else:
                    failed.add((i, j))
                    self.return_to_reference()
                self.checkpoint(MissionStage.GRAPH, found, connected, failed)
        self.ctx.progress("graph", edges_done=len(connected) + len(failed))  # the last edge is done too
        self.return_to_reference()
        return connected, failed


def not_all_returned(m) -> bool:
    """True when the last homing was not onto the reference (the robot is away from it)."""
    return bool(m.homings) and m.homings[-1].kind is not HomingKind.REFERENCE


def graph_from_estimates(ctx, ids, connected, failed):
    """TargetGraph from the context: the back end's joint estimate when offered, else marginals."""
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
    for a, i in enumerate(ids):
        for j in ids[a + 1:]:
            if (i, j) in failed or est[i] is None or est[j] is None:
                edges.append(TargetEdge.failed(i, j))
            elif (i, j) in connected:
                pi, ci = est[i]
                pj, cj = est[j]
                c, s = math.cos(pi[2]), math.sin(pi[2])
                R = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
                d = R @ (np.asarray(pj) - np.asarray(pi))
                d[2] = wrap_angle(d[2])
                edges.append(TargetEdge.from_pose_cov(i, j, d, R @ (np.asarray(ci) + np.asarray(cj)) @ R.T))
    return TargetGraph(nodes=tuple(nodes), edges=tuple(edges))
