"""The room scan (seed slides 23-24): twelve stereo pairs around the start pose, driven on a `MissionContext`.

At 12 headings 30 degrees apart the robot takes an image, makes a measured sideways step of `baseline_m`
(rotate +90, travel, rotate -90: same heading; to the right when a wall stops the left step), takes a second
image, and steps back. Each pair is triangulated (`service.mission.stereo`) with the odometry's baseline
length as scale; consecutive heading images tie the headings together; the map is built from all the
points (`service.mission.room_mapping`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from factors.measurements import NodeKey
from factors.policy import MEASUREMENT_FLOORS, MeasurementSource, relative_pose_measurement
from frontend.features import Features, extract
from service.mission.room_config import RoomEstimationConfig
from service.mission.room_mapping import map_from_scans
from service.mission.roommap import RoomMap
from service.mission.stereo import (
    body_to_world,
    rescue_rotation,
    rotation_only,
    stereo_max_dtheta_rad,
    triangulate_pair_full,
    usable_relpose,
)
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StereoPair:
    """One pair: keys, images and the triangulated points (M, 3) in the reference frame."""

    key_a: NodeKey
    key_b: NodeKey
    heading_rad: float
    points_w: np.ndarray
    num_matches: int
    num_features_a: int
    image_a: np.ndarray = field(repr=False)
    features_a: Features = field(repr=False)


@dataclass(frozen=True)
class RoomEstimate:
    room: RoomMap
    pairs: tuple[StereoPair, ...]
    images_taken: int
    travel_m: float
    origin_xy: tuple[float, float] = (0.0, 0.0)
    points_w: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)


HEADING_LINK_SIGMA_FLOOR_RAD = MEASUREMENT_FLOORS[MeasurementSource.ROOM_SCAN_HEADING_LINK].dtheta_rad
"""dtheta sigma floor of the links between consecutive heading images (`factors.policy`; why 0.5 deg:
`docs/decisions/0012-heading-link-sigma-floor.md`)."""


def _add_relpose(ctx, a: NodeKey, b: NodeKey, rel, use_bearing: bool, source: MeasurementSource) -> None:
    try:
        ctx.add(relative_pose_measurement(a, b, rel, source, use_bearing))
    except (VisnavError, ValueError) as e:  # MeasurementError, MessageError, BusError: odometry stands
        log.debug("relative pose %s->%s not added: %s", a, b, e)


def estimate_room(ctx, config: RoomEstimationConfig | None = None, previous_scans=(),
                  relpose_config=None, trail_m: np.ndarray | None = None) -> RoomEstimate:
    """Drive the 12 stereo pairs (slide 24) and build the RoomMap in the reference frame.

    The context's estimates must already be anchored (reference prior added).
    Every image A is taken at the start position: consecutive A images (30
    degrees apart) give the rotation between headings and the last one closes
    the loop onto the first, so the heading stays consistent around the
    circle; points are placed with the final estimates of the A poses.
    `previous_scans` [(origin_xy, points)] are merged into the map (exploration), and so is the driven
    trail `trail_m` (`map_from_scans`).
    """
    cfg = config or RoomEstimationConfig()
    cam_h = getattr(ctx.camera, "height_m", None)
    if cam_h is not None and math.isfinite(float(cam_h)):
        cfg = replace(cfg, camera_height_m=float(cam_h))
    step = 2 * math.pi / cfg.n_headings
    pairs: list[StereoPair] = []
    body_pts = []
    pair_rays: list = []
    images = 0
    travel = 0.0
    start_est = ctx.estimate(ctx.pose_key)
    start_xy = (float(start_est[0][0]), float(start_est[0][1])) if start_est else (0.0, 0.0)
    prev = None
    first = None
    for k in range(cfg.n_headings):
        ctx.progress("room-estimation", pair=k + 1, of=cfg.n_headings)
        key_a = ctx.pose_key
        img_a = ctx.capture()
        images += 1
        fa = extract(img_a)
        if prev is not None:
            rel = rotation_only(ctx.camera, prev[1], fa, relpose_config)
            if rel is not None and abs(wrap_angle(rel.dtheta_rad - step)) < math.radians(15):
                # the two views are a few cm apart: the full planar motion, so the rotation is not biased
                # (the azimuth shift of a pure rotation is, by the cm of baseline: bench/heading_links.py);
                # its sigma floored at the measured spread, its bearing (a cm baseline) unused
                _add_relpose(ctx, prev[0], key_a, rel, use_bearing=False,
                             source=MeasurementSource.ROOM_SCAN_HEADING_LINK)
        if first is None:
            first = (key_a, fa)
        prev = (key_a, fa)
        side = _sideways_step(ctx, cfg)
        key_b = ctx.pose_key
        img_b = ctx.capture()
        images += 1
        travel += side.travel_m
        fb = extract(img_b)
        baseline = side.baseline_m if side.baseline_m > cfg.min_baseline_m else 0.0
        pts_b = np.zeros((0, 3))
        n_m = 0
        rays = None
        if baseline > 0:
            pts_b, n_m, rel, rays = triangulate_pair_full(
                ctx.camera, fa, fb, baseline, cfg, side.sign, relpose_config=relpose_config,
                max_dtheta_rad=stereo_max_dtheta_rad(side.turns_sigma_rad))
            sol = usable_relpose(rel)
            if sol is not None and abs(abs(sol.bearing_rad) - math.pi / 2) < math.radians(25):
                _add_relpose(ctx, key_a, key_b, sol, use_bearing=True, source=MeasurementSource.ROOM_SCAN_STEREO)
        body_pts.append(pts_b)
        pair_rays.append(rays)
        log.info("stereo pair %d: %.2f m to the %s, %d features, %d epipolar matches, %d points", k,
                 side.baseline_m, "left" if side.sign > 0 else "right", len(fa), n_m, pts_b.shape[0])
        # step back and turn to the next heading
        rep2 = ctx.move(-side.sign * math.pi / 2, side.baseline_m)
        travel += abs(rep2.dist_m)
        est_a = ctx.estimate(key_a)
        head_a = float(est_a[0][2]) if est_a else k * step
        est_now = ctx.estimate(ctx.pose_key)
        head_now = float(est_now[0][2]) if est_now else head_a - math.pi / 2
        ctx.move(wrap_angle(head_a + step - head_now), 0.0)
        pairs.append(StereoPair(key_a, key_b, head_a, pts_b, n_m, len(fa), img_a, fa))
    # close the circle: the last heading image against the first
    if prev is not None and first is not None and prev[0] != first[0]:
        rel = rotation_only(ctx.camera, prev[1], first[1], relpose_config)
        if rel is not None and abs(wrap_angle(rel.dtheta_rad - step)) < math.radians(25):
            _add_relpose(ctx, prev[0], first[0], rel, use_bearing=False,
                         source=MeasurementSource.ROOM_SCAN_HEADING_LINK)
    # and the pose the circle ends at against the first image: its heading is then known as well
    if first is not None:
        f_end = extract(ctx.capture())
        images += 1
        rel = rotation_only(ctx.camera, f_end, first[1], relpose_config)
        if rel is not None and abs(wrap_angle(rel.dtheta_rad)) < math.radians(45):
            _add_relpose(ctx, ctx.pose_key, first[0], rel, use_bearing=False,
                         source=MeasurementSource.ROOM_SCAN_HEADING_LINK)
    world_pts = []
    out_pairs = []
    poses_a = []
    for pr in pairs:
        est = ctx.estimate(pr.key_a)
        poses_a.append(np.asarray(est[0], float) if est else np.array([start_xy[0], start_xy[1], pr.heading_rad]))
    if cfg.rescue_rotation:
        body_pts = _rescue_pairs(body_pts, pair_rays, poses_a, ctx.camera, cfg)
    for pr, pb, pose_a in zip(pairs, body_pts, poses_a):
        pw = body_to_world(pb, pose_a) if pb.shape[0] else pb
        world_pts.append(pw)
        out_pairs.append(StereoPair(pr.key_a, pr.key_b, float(pose_a[2]), pw, pr.num_matches, pr.num_features_a,
                                    pr.image_a, pr.features_a))
    pts = np.concatenate(world_pts) if world_pts else np.zeros((0, 3))
    room = map_from_scans(list(previous_scans) + [(start_xy, pts)], cfg, trail_m=trail_m)
    return RoomEstimate(room, tuple(out_pairs), images, travel, start_xy, pts)


@dataclass(frozen=True)
class SidewaysStep:
    """Where a pair's second image was taken: `baseline_m` (odometry) to the `sign` side (+1 left, -1 right),
    after turns whose odometry sigmas combine to `turns_sigma_rad`."""

    baseline_m: float
    sign: float
    travel_m: float
    turns_sigma_rad: float


def _sideways_step(ctx, cfg: RoomEstimationConfig) -> SidewaysStep:
    """Step `baseline_m` to the left, or to the right when a wall stops the left step short
    (`min_left_step_fraction` of it).

    Ends at the pair's second position, facing the first image's heading. A robot that scans where a drive
    was blocked stands at the clearance from a wall, and the left steps towards that wall lose their pairs:
    those pairs look along the wall, where the map needs evidence most (decision 0049).
    """
    left = ctx.move(math.pi / 2, cfg.baseline_m)
    if left.dist_m >= cfg.min_left_step_fraction * cfg.baseline_m:
        back = ctx.move(-math.pi / 2, 0.0)
        return SidewaysStep(float(left.dist_m), 1.0, abs(float(left.dist_m)), _turns_sigma_rad(left, back))
    # turn round, back over the short left step, and on to the right
    right = ctx.move(math.pi, left.dist_m + cfg.baseline_m)
    back = ctx.move(math.pi / 2, 0.0)
    return SidewaysStep(max(float(right.dist_m) - float(left.dist_m), 0.0), -1.0,
                        abs(float(left.dist_m)) + abs(float(right.dist_m)), _turns_sigma_rad(left, right, back))


def _turns_sigma_rad(*reports) -> float:
    return math.sqrt(sum(float(r.sigma_beta_rad) ** 2 for r in reports))


def _rescue_pairs(body_pts: list, pair_rays: list, poses_a: list, camera, cfg: RoomEstimationConfig) -> list:
    """Pairs without an image rotation: rotation from agreement with the pairs that had one, else dropped."""
    known = [k for k, r in enumerate(pair_rays) if r is not None and r["rotation_known"] and body_pts[k].shape[0]]
    ref = [body_to_world(body_pts[k], poses_a[k]) for k in known]
    out = list(body_pts)
    if not ref:
        return out
    ref_w = np.concatenate(ref)
    for k, r in enumerate(pair_rays):
        if r is None or r["rotation_known"] or body_pts[k].shape[0] == 0:
            continue
        got = rescue_rotation(r, poses_a[k], ref_w, camera, cfg)
        if got is None:
            log.info("stereo pair %d: no image rotation and none agrees with the other pairs: dropped", k)
            out[k] = np.zeros((0, 3))
        else:
            out[k] = got[0]
            log.info("stereo pair %d: rotation %.2f deg from agreement with the other pairs (%d points)", k,
                     math.degrees(got[1]), got[0].shape[0])
    return out
