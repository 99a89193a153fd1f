"""Mission stage: room scans (seed slides 23-25): the first at the start, later ones at exploration frontiers.

Each scan's images become keyframes, the first picks the reference image, and the scan's 12 first images
are tried on the targets as a stop at the scan position (`room_stop`).
"""

from __future__ import annotations

import logging
import math
import time
from enum import Enum

import numpy as np

from factors.measurements import REFERENCE, PoseCoincidence, PosePrior
from frontend.target_match import MatchLevel
from service.mission.coverage import StopPlan
from service.mission.drive import CountedContext, DriveOutcome, pose_estimate
from service.mission.reloc import position_sigma_m
from service.mission.results import Detection
from service.mission.room_config import RoomEstimationError
from service.mission.room_scan import estimate_room
from service.mission.roommap import RoomMap, dilate
from service.mission.trail import driven_trail_m

log = logging.getLogger(__name__)

MAX_FRONTIER_TRIES = 6
"""frontiers tried (unreachable ones and scans that gave no map) per `explore`."""

SCAN_REACH_M = 1.0
"""A scan within this distance of a frontier is its scan: no frontier is chosen again within it of a scan or
of a frontier not reached, and a drive to a frontier that ends short (blocked) farther than this from it is
no scan there (the scan would map where the robot stands, not the frontier, and leave the frontier to be
chosen again)."""


class FrontierOutcome(Enum):
    """What one try of `explore` did: grew the map, could not reach its frontier, or found none."""

    MAPPED = "mapped"
    UNREACHABLE = "unreachable"
    NONE = "none"


class RoomScanStage:
    """Scans of `MissionState`."""

    def anchor(self) -> None:
        if self.ctx.estimate(REFERENCE) is None:
            self.ctx.add(PosePrior(REFERENCE, x_m=0.0, y_m=0.0, theta_rad=0.0, covariance=np.diag([1e-6, 1e-6, 1e-8])))
        self.ctx.add(PoseCoincidence(self.ctx.pose_key, REFERENCE, dx_m=0.0, dy_m=0.0, dtheta_rad=0.0,
                                     covariance=np.diag([1e-8, 1e-8, 1e-10])))

    def estimate_room(self):
        est = estimate_room(CountedContext(self.ctx, self.drv), self.cfg.room, relpose_config=self.cfg.relpose)
        return self.adopt_room(est)

    def adopt_room(self, est):
        """Take a room estimate made on this context: map, scan, keyframes and the reference image."""
        self.room = est.room
        self.pending_room_pairs.append((est.origin_xy, est.pairs))
        self.scans.append((est.origin_xy, est.points_w))
        self.scan_origins.append(est.origin_xy)
        # reference image: the pair-0 image (X0 = R) unless another start-position image is much richer
        best = max(est.pairs, key=lambda p: p.num_features_a)
        first = est.pairs[0]
        pick = first if first.num_features_a >= 0.7 * best.num_features_a else best
        self.ref_key = REFERENCE if pick is first else pick.key_a
        self.ref_features = pick.features_a
        self.ref_image = pick.image_a
        for pr in est.pairs:
            self.reloc.add_keyframe(pr.key_a, pr.features_a, pr.image_a)
        self.ctx.map_changed(self.room, None)
        log.info("room: %d walls, %d obstacle points, %d free cells; reference %s (%d features)",
                 est.room.walls.shape[0], est.room.obstacle_points.shape[0], int(est.room.free.sum()),
                 self.ref_key, pick.num_features_a)
        return est

    def explore(self, here_if_off_map: bool = False) -> bool:
        """Scan again (12 stereo pairs) to grow the map; True when the map grew.

        Where: with `here_if_off_map` (right after a homing onto a target), here when the robot stands
        off the map's free space (homed into a room no scan has mapped: the map has no path back); else
        the best frontier, a free cell next to unknown
        space (outside every scan's star bound, e.g. through a doorway), the one with most unknown cells
        within `frontier_radius_m`. A frontier the robot cannot reach costs no scan: the next one is tried.
        A scan that cannot be mapped (too little evidence around it, e.g. in a corner) is no map update:
        the next frontier is tried while scans remain. False when no frontier is left.
        A frontier scan is made only where the pose is known: a lost robot returns to the reference before
        a frontier drive, and a drive that ends lost costs no scan (the next frontier is tried; decision 0050).
        """
        for _ in range(MAX_FRONTIER_TRIES):
            if self.scans_done >= self.cfg.max_scans:
                return False
            if not here_if_off_map and self.lost():
                log.info("lost before a frontier drive: back to the reference first")
                self.return_to_reference()
            try:
                outcome = self._explore_once(here_if_off_map)
                here_if_off_map = False  # once: a scan that gave no map is not repeated on the same spot
            except RoomEstimationError as e:
                log.info("frontier scan gave no map (%s): trying the next frontier", e)
                continue
            if outcome is not FrontierOutcome.UNREACHABLE:
                return outcome is FrontierOutcome.MAPPED
        return False

    def off_map(self) -> bool:
        """The robot stands more than `off_map_m` from the free cell its paths would start from
        (`RoomMap.join_cell`: none across wall evidence), or has none, and its pose is known (not `lost`): a
        lost robot's estimate can lie anywhere, and a scan placed there would put its walls where no wall
        is. A robot homed into a room behind a wall the map has stands near free space only across it, and
        no path starts across wall evidence (decision 0048)."""
        room = self.room
        if room is None or self.lost():
            return False
        p = pose_estimate(self.ctx)
        if room.is_free(p[0], p[1]):
            return False
        cell = room.join_cell(p[0], p[1])
        if cell is None:
            return True
        fx, fy = room.centre_of(*cell)
        return math.hypot(fx - p[0], fy - p[1]) > self.cfg.off_map_m

    def _frontier_goal(self, room: RoomMap, from_reference: bool = False) -> tuple[tuple[float, float], int] | None:
        """(centre, unknown cells nearby) of the best frontier the robot reaches on the map (`from_reference`:
        that it would reach from the reference), None when none is left."""
        r = max(1, int(round(self.cfg.frontier_radius_m / room.resolution_m)))
        unk = room.unknown.astype(np.int32)
        # unknown cells within r of every cell (box sum via cumulative sums)
        c = np.pad(np.cumsum(np.cumsum(unk, 0), 1), ((1, 0), (1, 0)))
        nx, ny = unk.shape
        i0 = np.clip(np.arange(nx) - r, 0, nx)
        i1 = np.clip(np.arange(nx) + r + 1, 0, nx)
        j0 = np.clip(np.arange(ny) - r, 0, ny)
        j1 = np.clip(np.arange(ny) + r + 1, 0, ny)
        box = c[i1][:, j1] - c[i0][:, j1] - c[i1][:, j0] + c[i0][:, j0]
        p = self._reference_xy() if from_reference else pose_estimate(self.ctx)
        reach = room.geodesic_from(p[0], p[1], robot=True)
        # a frontier touches unknown space directly (a free cell near a wall touches the wall's evidence first)
        frontier = room.free & dilate(room.unknown,
                                      int(math.ceil(self.cfg.room.robot_radius_m / room.resolution_m)) + 2)
        score = np.where(frontier & np.isfinite(reach), box, 0).astype(float)
        ii, jj = np.ogrid[:nx, :ny]
        for ox, oy in list(self.scan_origins) + list(self.frontiers_unreachable):  # not there again
            oi, oj = room.cell_of(ox, oy)
            score[(ii - oi) ** 2 + (jj - oj) ** 2 < (SCAN_REACH_M / room.resolution_m) ** 2] = 0
        if score.max() < self.cfg.frontier_min_unknown_cells:
            return None
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        return room.centre_of(int(i), int(j)), int(score[i, j])

    def frontier_left(self) -> bool:
        """A frontier scan could grow the map: a frontier is left (`explore`), from here or from the reference."""
        room = self.room
        return (room is not None and room.unknown is not None and self.scans_done < self.cfg.max_scans
                and (self._frontier_goal(room) is not None or self._frontier_goal(room, from_reference=True)
                     is not None))

    def _reference_xy(self) -> tuple[float, float]:
        """Where the reference stands on the map (the frame's origin until the estimator has it)."""
        e = self.ctx.estimate(self.ref_key)
        return (float(e[0][0]), float(e[0][1])) if e is not None else (0.0, 0.0)

    def _explore_once(self, here_if_off_map: bool = False) -> FrontierOutcome:
        room = self.room
        if room is None or room.unknown is None:
            return FrontierOutcome.NONE
        p = pose_estimate(self.ctx)
        if here_if_off_map and self.off_map() and not any(math.hypot(p[0] - ox, p[1] - oy) < SCAN_REACH_M
                                                          for ox, oy in self.scan_origins):
            log.info("the robot stands off the map's free space at (%.2f, %.2f): scanning here", p[0], p[1])
            self.ctx.progress("explore", x_m=round(float(p[0]), 2), y_m=round(float(p[1]), 2),
                              scan=self.scans_done + 2)
        else:
            best = self._frontier_goal(room)
            if best is None and self._frontier_goal(room, from_reference=True) is not None:
                # a drive can end where the map reaches nothing (corridor: a frontier drive through a door
                # ended on a free cell of its own, and the search gave up with 10 targets missing)
                log.info("no frontier reached from (%.2f, %.2f), one from the reference: back there first", *p[:2])
                self.return_to_reference()
                best = self._frontier_goal(room)
            if best is None:
                log.info("no exploration frontier left")
                return FrontierOutcome.NONE
            goal, cells = best
            log.info("exploring frontier at (%.2f, %.2f): %d unknown cells nearby", *goal, cells)
            self.ctx.progress("explore", x_m=round(goal[0], 2), y_m=round(goal[1], 2), scan=self.scans_done + 2)
            outcome = self.drive_to(goal)
            here = pose_estimate(self.ctx)
            short_m = math.hypot(here[0] - goal[0], here[1] - goal[1])
            if outcome is DriveOutcome.NO_PATH or (outcome is not DriveOutcome.REACHED
                                                   and short_m > SCAN_REACH_M):
                log.info("frontier at (%.2f, %.2f) not reached (%s, %.2f m short): trying the next one",
                         *goal, outcome.value, short_m)
                self.frontiers_unreachable.append(goal)
                return FrontierOutcome.UNREACHABLE
            if self.lost():
                # the scan's points would be placed with that pose: walls where no wall is (decision 0050)
                e = self.ctx.estimate(self.ctx.pose_key)
                log.info("frontier at (%.2f, %.2f) reached lost (position sigma %.2f m): no scan there",
                         *goal, position_sigma_m(e[1]) if e is not None else math.inf)
                self.frontiers_unreachable.append(goal)
                return FrontierOutcome.UNREACHABLE
        self.scans_done += 1
        p = pose_estimate(self.ctx)
        self.scan_origins.append((float(p[0]), float(p[1])))  # never this frontier again, mapped or not
        t0 = time.perf_counter()
        trail = driven_trail_m(self.ctx, self.ctx.pose_key.index, self.cfg.trail_max_sigma_m)
        trail_s = time.perf_counter() - t0
        est = estimate_room(CountedContext(self.ctx, self.drv), self.cfg.room, previous_scans=self.scans,
                            relpose_config=self.cfg.relpose, trail_m=trail)
        self.scan_origins[-1] = est.origin_xy
        self.pending_room_pairs.append((est.origin_xy, est.pairs))
        self.scans.append((est.origin_xy, est.points_w))
        # the rebuilt map takes free space back only where its points stand (`RoomMap.keeping_free`)
        if self.room is None:
            self.room = est.room
        else:
            self.room = est.room.keeping_free(self.room, self.cfg.room.robot_radius_m)
            log.info("rebuilt room map: %d free cells, %d of them kept from the map before; driven trail: %d "
                     "segments (%.1f s)", int(self.room.free.sum()), int((self.room.free & ~est.room.free).sum()),
                     trail.shape[0], trail_s)
        self.ctx.map_changed(self.room, None)
        for pr in est.pairs:
            self.reloc.add_keyframe(pr.key_a, pr.features_a, pr.image_a)
        return FrontierOutcome.MAPPED

    def room_stop(self, origin_xy, pairs, not_found: set[int], room: RoomMap):
        """The scan's 12 first images (slide 24) tried on every missing target, as a stop at the scan position.

        No image is taken: they were taken (and counted) by room estimation.
        Returns the stop (for the coverage) and [(target id, heading of the
        image that saw it)], one per target (its best-scoring view): the targets recognised Yes, then those
        seen Maybe only that have homings from Maybe views left (`MissionConfig.maybe_leads_per_target`).
        """
        best: dict[int, tuple[float, float]] = {}
        leads: dict[int, tuple[int, Detection]] = {}
        stop_index = len(self.stops)
        for pr in pairs:
            # the pair's first image: at the scan position, heading as estimated at the end of the scan
            pose = np.array([origin_xy[0], origin_xy[1], pr.heading_rad])
            for tid in sorted(not_found):
                m = self.matcher.score_one(pr.features_a, tid)
                if m.level is MatchLevel.MAYBE and self.cfg.home_on_targets and self.leads_left(tid):
                    if tid not in leads or m.num_inliers > leads[tid][0]:
                        leads[tid] = (m.num_inliers, self.detection(m, stop_index, pose[2], pose))
                if m.level is not MatchLevel.YES:
                    continue
                if tid not in best or m.score > best[tid][0]:
                    best[tid] = (float(m.score), float(pose[2]))
                    # home_via_ray uses the latest detection of a target: keep the best view last
                    self.detections = [d for d in self.detections if not (d.target_id == tid
                                                                          and d.stop_index == stop_index)]
                    self.detections.append(self.detection(m, stop_index, pose[2], pose))
        maybe = sorted(set(leads) - set(best))
        self.detections.extend(leads[t][1] for t in maybe)  # followed as pending hits: counted as used now
        heads = tuple(float(pr.heading_rad) for pr in pairs)
        plan = StopPlan(x_m=float(origin_xy[0]), y_m=float(origin_xy[1]), headings_rad=heads,
                        dists_m=tuple(room.ray_distance(origin_xy[0], origin_xy[1], h) for h in heads))
        self.stops.append(plan)
        log.info("room-estimation images at (%.2f, %.2f) recognise targets %s%s", origin_xy[0], origin_xy[1],
                 sorted(best), f", Maybe only {maybe}" if maybe else "")
        return plan, [(tid, best[tid][1]) for tid in sorted(best)] + [(t, leads[t][1].heading_rad) for t in maybe]
