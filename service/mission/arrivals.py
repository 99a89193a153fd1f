"""Arrivals: homing onto a known pose's image and the coincidence it adds (seed slides 17, 30, 33-34, 36)."""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from factors.measurements import NodeKey, NodeKind, target
from factors.policy import coincidence_measurement
from frontend.features import Features, extract
from frontend.homing import home
from frontend.target_match import MatchLevel, TargetMatcher
from service.mission.reloc import StopRelocaliser, heading_sigma_rad, position_sigma_m
from service.mission.report import target_nees
from service.mission.results import HomingEvent, HomingKind
from visnav import se2
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


def overlap_floor(cfg, kind: HomingKind) -> float:
    """The share of the goal image's view a homing of `kind` must show in place (`HomingResult.goal_overlap`).
    Homings started from a recognition, not from an estimate (a find, a recovery, a navigation's relocalisation
    from an unknown pose), need the whole view (`MissionConfig.min_find_overlap`): a look-alike would put a wrong
    coincidence in. Arrivals at an estimate (the return to the reference, whose
    coincidence resets the pose, slide 30; a graph edge's target; a navigation's) need their own, lower floor
    (`MissionConfig.min_arrival_overlap`): they also run in later sessions, where a changed room hides part of
    a stored view. Without it, on `three_rooms` a return ended in another room facing a stone wall of the same
    kind, and on `corridor` a graph edge's homing ended 6 m from its target facing prints of the same kind;
    each coincidence moved the estimate by metres at a millimetre sigma
    (`docs/decisions/0046-retries-and-the-references-whole-view.md`,
    `docs/decisions/0052-every-arrival-shows-its-view.md`)."""
    if kind in (HomingKind.TARGET, HomingKind.RECOVER, HomingKind.RELOCALISE):
        return cfg.min_find_overlap
    return cfg.min_arrival_overlap


def arrival_jump_sigmas(robot_est, node_est, residual, residual_cov) -> float | None:
    """Mahalanobis distance between the robot pose a successful homing implies (the node's estimate composed
    with the inverse of the homing's residual, the node's pose in the robot's final body frame) and the robot's
    estimate before the homing's coincidence; covariances of both estimates and the residual's (in the world
    frame) added, their correlation ignored. None without both estimates or a positive definite sum."""
    if robot_est is None or node_est is None:
        return None
    implied = se2.compose(np.asarray(node_est[0], float), se2.inverse(np.asarray(residual, float)))
    c, s = math.cos(implied[2]), math.sin(implied[2])
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    cov = np.asarray(robot_est[1], float) + np.asarray(node_est[1], float) + rot @ np.asarray(residual_cov) @ rot.T
    nees = target_nees(implied, cov, np.asarray(robot_est[0], float))
    return math.sqrt(nees) if math.isfinite(nees) else None


def known_matcher(known: dict[int, tuple[NodeKey, Features]], camera, thresholds=None,
                  relpose_config=None) -> TargetMatcher:
    """The `TargetMatcher` of `ArrivalsMixin.scan_and_home` over known poses' images (id -> (node, features))."""
    return TargetMatcher({i: f for i, (_, f) in known.items()}, camera, thresholds, relpose_config)


class ArrivalsMixin:
    """Homing of `MissionState` (needs `ctx`, `cfg`, `drv`, `homings`, `ref_key`, `ref_features`,
    `target_features`, `reloc` and the `DriveMixin`)."""

    def home_onto(self, kind: HomingKind, tid: int | None, features: Features, node: NodeKey) -> bool:
        before = self.drv.images
        try:
            res = home(self.drv, self.ctx.camera, features, self.cfg.homing)
        # the front end's and the drive's errors (VisnavError, ValueError), GTSAM's RuntimeError: a failed
        # homing is an unsuccessful homing, never a crashed mission
        except (VisnavError, ValueError, RuntimeError) as e:
            log.warning("homing onto %s raised %s: %s", node, type(e).__name__, e)
            self.homings.append(HomingEvent(kind=kind, target_id=tid, success=False,
                                            reason=f"{type(e).__name__}: {e}", images=self.drv.images - before,
                                            residual=(math.nan,) * 3))
            return False
        floor = overlap_floor(self.cfg, kind)
        if res.success and not res.goal_overlap >= floor:
            # a look-alike: only part of the goal's view is here (the same texture elsewhere); no coincidence
            # goes in
            res = replace(res, success=False, reason=(
                f"look-alike: {res.goal_overlap:.0%} of the image's features above the horizon in place"
                f" (< {floor:.0%})"))
        jump = None
        if res.success:  # before the coincidence: where the estimate has the robot without it
            jump = arrival_jump_sigmas(self.ctx.estimate(self.ctx.pose_key), self.ctx.estimate(node),
                                       res.residual, res.residual_cov)
        self.homings.append(HomingEvent(kind=kind, target_id=tid, success=bool(res.success),
                                        reason=str(res.reason), images=self.drv.images - before,
                                        residual=tuple(float(v) for v in res.residual), jump_sigmas=jump))
        if not res.success:
            log.info("homing onto %s failed: %s", node, res.reason)
            return False
        if jump is not None:
            log.info("homed onto %s: %.2f sigma from the estimate, %.0f%% of its view in place", node, jump,
                     100 * res.goal_overlap)
        else:  # a first find, or a robot pose the estimator has not connected yet (a navigation's start)
            log.info("homed onto %s: no estimate to compare, %.0f%% of its view in place", node,
                     100 * res.goal_overlap)
        self.ctx.add(coincidence_measurement(self.ctx.pose_key, node, res.residual, res.residual_cov))
        return True

    def lost(self) -> bool:
        """The pose estimate is too uncertain to place the next stop (slide 30: the covariance decides)."""
        e = self.ctx.estimate(self.ctx.pose_key)
        if e is None:
            return True
        return (position_sigma_m(e[1]) > self.cfg.lost_sigma_m
                or heading_sigma_rad(e[1]) > math.radians(self.cfg.lost_sigma_deg))

    def scan_and_home(self, known: dict[int, tuple[NodeKey, Features]], matcher: TargetMatcher,
                      kind: HomingKind, reloc: StopRelocaliser | None = None) -> int | None:
        """Slide 36's relocalisation: a full turn of 12 images; home onto the best-recognised known pose.

        `known`: id -> (node, image features) of poses the estimator holds (targets, the reference);
        `matcher`: a `TargetMatcher` over the same ids and features (`known_matcher`; built once per
        navigation, its search trees are not rebuilt for every scan).
        Homing works best onto an image seen nearly straight ahead, so the Yes views are ranked by
        |bearing|, then score; only the best is tried (homing moves the robot, the other views are
        stale then). With `reloc`, the turn's images are also matched with its keyframes, as at a stop
        (`StopRelocaliser.relocalise`), before the homing. Returns the id homed onto, or None.
        """
        seen = []
        shots, images = [], []
        for k in range(12):
            img = self.drv.capture()
            f = extract(img)
            shots.append((self.ctx.pose_key, f))
            images.append(img)
            for r in matcher.match(f):
                if r.level is MatchLevel.YES:
                    rp = r.relpose
                    b = float(getattr(rp, "bearing_rad", 0.0)) if rp is not None else 0.0
                    bv = bool(getattr(rp, "bearing_valid", False)) if rp is not None else False
                    seen.append((abs(b) if bv and math.isfinite(b) else 0.5, -r.score, k, r.target_id))
            self.drv.move(math.radians(30.0), 0.0)
        # the robot faces heading 12 * 30 deg = its start heading again
        if reloc is not None:
            reloc.relocalise(shots, images)
        if not seen:
            return None
        _, _, k, cand = min(seen)
        self.drv.move(wrap_angle(math.radians(30.0 * k)), 0.0)
        node, feats = known[cand]
        tid = node.index if node.kind is NodeKind.TARGET else None
        return cand if self.home_onto(kind, tid, feats, node) else None

    def return_to_reference(self) -> bool:
        """Approach the reference and home onto its image (slide 30); when that fails, relocalise on any
        known pose (`scan_and_home`: the reference or a found target) and try once more from there."""
        self.ctx.progress("return-to-reference")
        for attempt in range(2):
            est = self.ctx.estimate(self.ref_key)
            ref = np.asarray(est[0], float) if est else np.zeros(3)
            for _ in range(self.cfg.homing_retries):
                self.approach(ref)
                if self.home_onto(HomingKind.REFERENCE, None, self.ref_features, self.ref_key):
                    return True
            if attempt == 0 and self.cfg.recover_by_recognition:
                known = {-1: (self.ref_key, self.ref_features)}
                known.update({t: (target(t), f) for t, f in self.target_features.items()
                              if self.ctx.estimate(target(t)) is not None})
                self.ctx.progress("recover")
                reloc = self.reloc if self.cfg.relocalise else None
                got = self.scan_and_home(known, known_matcher(known, self.ctx.camera, self.cfg.target_thresholds,
                                                                   self.cfg.relpose), HomingKind.RECOVER, reloc)
                log.info("reference not reached: relocalised on %s", "nothing" if got is None else
                         ("the reference" if got == -1 else f"target {got}"))
                if got == -1:
                    return True
                if got is None:
                    # no known pose in view; the turn's keyframe links (the stops' images) may still have
                    # fixed the estimate enough for a second approach (three_rooms: a robot lost after the
                    # search found nothing it knew and failed every edge)
                    rep = reloc.reports[-1] if reloc is not None else None  # the turn's (`relocalise` always reports)
                    if rep is None or rep.keyframe_links == 0:
                        return False
                    log.info("reference not reached: %d keyframe links, approaching it again", rep.keyframe_links)
        return False

    def go_to_target(self, tid: int, node: NodeKey | None = None) -> bool:
        """Approach target `tid` and home onto its image (the graph building's measurement of an arrival).

        `node`: the node the homing's coincidence goes to (default `T(tid)`); another node measures the
        target afresh (`service.map_refresh`: a stored target whose pose no longer holds). It is approached
        at its own estimate once the estimator holds it, at `T(tid)`'s before."""
        node = target(tid) if node is None else node
        est = self.ctx.estimate(node) if node != target(tid) else None
        est = est if est is not None else self.ctx.estimate(target(tid))
        if est is None:
            return False
        return self.arrive(HomingKind.GRAPH, tid, node, np.asarray(est[0], float), self.target_features[tid])

    def arrive(self, kind: HomingKind, tid: int, node: NodeKey, pose: np.ndarray, features: Features) -> bool:
        """Approach an estimated target pose and home onto the target's image (`features`): `homing_retries`
        tries (the graph building's and the navigation's arrivals)."""
        for _ in range(self.cfg.homing_retries):
            self.approach(pose)
            if self.home_onto(kind, tid, features, node):
                return True
        return False
