"""Stereo geometry of the room scan (seed slides 23-24): triangulation of a sideways image pair.

A pair whose images give no rotation is not triangulated with zero rotation (the turns of the sideways
step leave a few degrees, which moves the whole pair's depths) but with the rotation that best agrees
with the other pairs, or dropped (`rescue_rotation`).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from frontend.features import Features, match
from frontend.geometry.relpose import PlanarAlternative, RelativePoseEstimate
from frontend.target_match import estimate_relpose, relpose_between
from service.mission.room_config import FLOOR_MARGIN_M, OBSTACLE_TOP_M, RoomEstimationConfig
from service.mission.roommap import dilate
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


def triangulate_midpoint(rays_a: np.ndarray, rays_b: np.ndarray, R_ab: np.ndarray, t_ab: np.ndarray):
    """Midpoint triangulation of ideal-frame rays.

    Args:
        rays_a, rays_b: (N, 3) unit rays in the ideal camera frames of a and b.
        R_ab: (3, 3) rotation taking b-frame vectors into the a frame.
        t_ab: (3,) centre of b in the a frame.
    Returns:
        ((N, 3) points in the a frame, (N,) parallax angle rad, (N,) depth along ray a).
    """
    da = rays_a
    db = rays_b @ R_ab.T
    w0 = -t_ab[None, :]
    a = np.sum(da * da, 1)
    b = np.sum(da * db, 1)
    c = np.sum(db * db, 1)
    d = np.sum(da * w0, 1)
    e = np.sum(db * w0, 1)
    den = a * c - b * b
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    s = (b * e - c * d) / den
    u = (a * e - b * d) / den
    pa = s[:, None] * da
    pb = t_ab[None, :] + u[:, None] * db
    par = np.arccos(np.clip(np.sum(da * db, 1) / np.sqrt(a * c), -1, 1))
    return 0.5 * (pa + pb), par, s


def ideal_to_body(points_i: np.ndarray, height_m: float, forward_offset_m: float) -> np.ndarray:
    """Inverse of `PinholeCamera.body_to_ideal`: (N, 3) ideal-camera points -> body (x fwd, y left, z up)."""
    p = np.asarray(points_i, float).reshape(-1, 3)
    return np.stack([p[:, 2] + forward_offset_m, -p[:, 0], height_m - p[:, 1]], axis=1)


def body_to_world(points_b: np.ndarray, pose: np.ndarray) -> np.ndarray:
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    out = points_b.copy()
    out[:, 0] = x + c * points_b[:, 0] - s * points_b[:, 1]
    out[:, 1] = y + s * points_b[:, 0] + c * points_b[:, 1]
    return out


def triangulate_pair(camera, fa: Features, fb: Features, baseline_m: float, config: RoomEstimationConfig,
                     side_sign: float = 1.0):
    """Points (M, 3) in a's BODY frame from a sideways pair (b is `baseline_m` to the left of a).

    The rotation between the two images comes from the images (planar
    relative pose) when it can be estimated, else is taken as zero; the
    baseline direction is the odometry's (left), its length the measured one.
    Matches are kept when they lie on the pair's epipolar plane.
    Returns (points, epipolar matches kept, relative pose or None).
    """
    pts_b, n_keep, rel, _ = triangulate_pair_full(camera, fa, fb, baseline_m, config, side_sign)
    return pts_b, n_keep, rel


STEREO_MAX_DTHETA_RAD = math.radians(10)
"""an image rotation between a pair's images beyond this is taken as wrong, unless the odometry's turns
between them were that uncertain (`stereo_max_dtheta_rad`)."""
STEREO_DTHETA_GATE_SIGMAS = 3.5
"""the gate in sigmas of those turns: 10 deg is 3.5 of the 2.8 deg of a +90/-90 step on the shipped
odometry, so a step to the left keeps the 10 deg gate there."""


def stereo_max_dtheta_rad(turns_sigma_rad: float) -> float:
    """Largest image rotation a pair accepts, given the combined sigma of the odometry's turns between its
    images: 10 deg, or 3.5 of those sigmas when the turns were longer (a step to the right turns 360 deg)."""
    return max(STEREO_MAX_DTHETA_RAD, STEREO_DTHETA_GATE_SIGMAS * float(turns_sigma_rad))


def triangulate_pair_full(camera, fa: Features, fb: Features, baseline_m: float, config: RoomEstimationConfig,
                           side_sign: float = 1.0, relpose_config=None,
                           max_dtheta_rad: float = STEREO_MAX_DTHETA_RAD):
    """`triangulate_pair` plus the matched rays and whether the image rotation was usable (for a rescue)."""
    m = match(fa, fb, ratio=0.8)
    if len(m) < 8:
        return np.zeros((0, 3)), 0, None, None
    pa, pb = m.points(fa, fb)
    ra = camera.pixels_to_ideal_rays(pa)
    rb = camera.pixels_to_ideal_rays(pb)
    dtheta = 0.0
    bearing = side_sign * math.pi / 2
    rel = None
    usable = False
    try:
        rel = estimate_relpose(ra, rb, config=relpose_config)
        # "ambiguous" (one wall plane, two near-identical planar motions) still fixes the rotation
        sol = usable_relpose(rel)
        if sol is not None and abs(sol.dtheta_rad) < max_dtheta_rad:
            usable = True
            dtheta = float(sol.dtheta_rad)
            if abs(abs(sol.bearing_rad) - math.pi / 2) < math.radians(25):
                bearing = float(sol.bearing_rad)
    except (VisnavError, ValueError) as e:  # the front end's errors: odometry's rotation stands in
        log.debug("stereo relpose failed: %s", e)
    pts_b, n_keep = triangulate_rays(ra, rb, dtheta, bearing, baseline_m, camera, config)
    rays = {"ra": ra, "rb": rb, "bearing": bearing, "baseline_m": baseline_m, "rotation_known": usable}
    return pts_b, n_keep, rel, rays


def triangulate_rays(ra: np.ndarray, rb: np.ndarray, dtheta_rad: float, bearing_rad: float, baseline_m: float,
                     camera, config: RoomEstimationConfig):
    """Matched ideal rays of a pair -> ((M, 3) points in a's body frame, epipolar matches kept).

    b's heading is a's plus `dtheta_rad` (CCW), b lies at `bearing_rad` (a's body frame) `baseline_m` away.
    """
    # ideal frame: x right (= -body y), y down, z forward. b's heading = a's + dtheta (CCW about up = -y).
    c, s = math.cos(dtheta_rad), math.sin(dtheta_rad)
    R_ab = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    # body direction of b from a: (cos bearing, sin bearing) -> ideal (x = -by, z = bx)
    t_ab = baseline_m * np.array([-math.sin(bearing_rad), 0.0, math.cos(bearing_rad)])
    # epipolar plane check: ray_a . (t x R ray_b) ~ 0
    rb_a = rb @ R_ab.T
    epi = np.abs(np.sum(ra * np.cross(t_ab / baseline_m, rb_a), 1))
    keep = epi < config.epipolar_tol
    X, par, depth = triangulate_midpoint(ra[keep], rb[keep], R_ab, t_ab)
    ok = (par > config.min_parallax_rad) & (depth > 0.2) & (depth < config.max_range_m)
    return ideal_to_body(X[ok], camera.height_m, camera.forward_offset_m), int(np.count_nonzero(keep))


def rescue_rotation(rays: dict, pose_a: np.ndarray, reference_pts_w: np.ndarray, camera,
                    config: RoomEstimationConfig):
    """The rotation of a pair the images could not give, from agreement with the other pairs' points.

    With the rotation unknown it was taken as zero, but the +90/-90 turns of
    the sideways step leave a few degrees (odometry noise, slide 32); for a
    sideways baseline a yaw error shifts every disparity alike, so the whole
    pair lands too near or too far (phantom walls).
    The neighbouring pairs see half of the same scene: the rotation is the one
    (searched over +-`rescue_max_deg`) that puts most of this pair's points on
    cells the others' points occupy. Returns ((M, 3) body-frame points,
    dtheta rad) or None when no rotation agrees well enough (the pair is dropped).
    """
    ref = np.asarray(reference_pts_w, float).reshape(-1, 3)
    ref = ref[(ref[:, 2] > FLOOR_MARGIN_M) & (ref[:, 2] < OBSTACLE_TOP_M)]
    if ref.shape[0] < 50:
        return None
    res = config.resolution_m
    xmin, ymin = ref[:, 0].min() - 1.0, ref[:, 1].min() - 1.0
    nx = int((ref[:, 0].max() + 1.0 - xmin) / res) + 1
    ny = int((ref[:, 1].max() + 1.0 - ymin) / res) + 1
    counts = np.zeros((nx, ny), int)
    np.add.at(counts, (((ref[:, 0] - xmin) / res).astype(int), ((ref[:, 1] - ymin) / res).astype(int)), 1)
    occ = dilate(counts >= config.min_points_per_cell, 1)
    best = (-1, None, 0.0, 0)
    for dth in np.radians(np.arange(-config.rescue_max_deg, config.rescue_max_deg + 1e-9, config.rescue_step_deg)):
        pb, _ = triangulate_rays(rays["ra"], rays["rb"], float(dth), rays["bearing"], rays["baseline_m"], camera,
                                 config)
        if pb.shape[0] == 0:
            continue
        pw = body_to_world(pb, pose_a)
        band = (pw[:, 2] > FLOOR_MARGIN_M) & (pw[:, 2] < OBSTACLE_TOP_M)
        ii = ((pw[band, 0] - xmin) / res).astype(int)
        jj = ((pw[band, 1] - ymin) / res).astype(int)
        ok = (ii >= 0) & (jj >= 0) & (ii < nx) & (jj < ny)
        agree = int(np.count_nonzero(occ[ii[ok], jj[ok]]))
        if agree > best[0]:
            best = (agree, pb, float(dth), int(band.sum()))
    agree, pb, dth, n_band = best
    if pb is None or agree < config.rescue_min_points or agree < config.rescue_min_agree * n_band:
        return None
    return pb, dth


AMBIGUITY_AGREE_RAD = math.radians(0.3)


def alternatives_agree(rel, tol_rad: float = AMBIGUITY_AGREE_RAD) -> bool:
    """An "ambiguous" single-plane estimate whose two solutions agree (dtheta within tol, bearing within 3 tol):
    then either is the motion."""
    if rel.valid or len(rel.alternatives) != 2:
        return False
    a1, a2 = rel.alternatives
    return (abs(wrap_angle(a1.dtheta_rad - a2.dtheta_rad)) < tol_rad
            and abs(wrap_angle(a1.bearing_rad - a2.bearing_rad)) < 3 * tol_rad)


def usable_relpose(rel) -> RelativePoseEstimate | PlanarAlternative | None:
    """The motion an estimate gives: itself when valid, its first plane solution when "ambiguous" with both
    solutions agreeing (then either is the motion), else None."""
    if rel is None or rel.num_inliers < 20:
        return None
    sol = rel if rel.valid else (rel.alternatives[0] if alternatives_agree(rel) else None)
    if sol is None or not (math.isfinite(sol.dtheta_rad) and math.isfinite(sol.bearing_rad)):
        return None
    return sol


def rotation_only(camera, fa: Features, fb: Features, relpose_config=None):
    """Relative rotation between two images from the same position (consecutive headings), or None."""
    try:
        _, rel = relpose_between(camera, fa, fb, config=relpose_config)
    except (VisnavError, ValueError) as e:  # the front end's errors, numpy's LinAlgError: no rotation
        log.debug("rotation estimate failed: %s", e)
        return None
    return usable_relpose(rel)
