"""Relative pose between two images of the planar robot (seed slides 11-15): the pipeline's entry points.

rays (level ideal frame) -> PROSAC over a minimal (2-point) or linear (3-point) planar essential
solver -> cheirality -> Levenberg-Marquardt on the Sampson error over (bearing, dtheta) with
re-selected inliers -> single-plane test -> covariance -> degeneracy checks (too few inliers, pure
rotation) -> planar-model mismatch check with a general 5-point estimate -> the model doubts added
to the covariance (`relpose_doubt`).

Modules, one stage each: `relpose_config` (options), `relpose_result` (the typed answer),
`relpose_planar` (the planar fit), `relpose_plane` (the single-plane ambiguity), `relpose_model`
(planar vs general), `relpose_refine` (shared refinement steps), `kernels` (compiled hot loops).
Speed: docs/decisions/0021-compiled-kernels.md.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from visnav.errors import InputError

from . import kernels
from .planar_essential import SampsonData, normalise_rays
from .relpose_config import MIN_MATCHES, RelPoseConfig, Solver
from .relpose_doubt import with_model_doubt
from .relpose_model import general_from_scratch, mismatch_check
from .relpose_planar import planar_fit
from .relpose_refine import median, refine_general_compiled, refine_general_weighted_compiled
from .relpose_result import MotionModel, PlanarAlternative, RelativePoseEstimate, RelativePoseResult, invalid

__all__ = ["MIN_MATCHES", "MotionModel", "PlanarAlternative", "RelPoseConfig", "RelativePoseEstimate",
           "RelativePoseResult", "Solver", "estimate_planar_relative_pose", "estimate_relative_pose",
           "refine_general_compiled", "refine_general_weighted_compiled", "relative_pose_from_pixels"]


def _check_rays(name: str, rays: np.ndarray) -> np.ndarray:
    a = np.asarray(rays, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must be (N, 3) bearing vectors, got shape {a.shape}")
    if a.size and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(a), axis=1)))
        raise InputError(f"{name} has {bad} non-finite (NaN/inf) rows; filter or fix the correspondences first")
    if a.size and np.any(a[:, 2] <= 1e-9):
        raise InputError(f"{name} has rays with z <= 0 (behind the camera); expected ideal-frame rays looking forward")
    return a


def estimate_relative_pose(rays_a: np.ndarray, rays_b: np.ndarray, *, order: np.ndarray | None = None,
                           noise_scale: np.ndarray | None = None,
                           config: RelPoseConfig = RelPoseConfig()) -> RelativePoseEstimate:
    """Relative pose (planar, or general when the planar model does not hold) from (N, 3) unit bearing
    vectors of matched features in the level ideal frames.

    Args:
        rays_a, rays_b: (N, 3) rays of image a and b (OpenCV axes: z forward, x right, y down),
            from `PinholeCamera.pixels_to_ideal_rays`; row k of both is one correspondence.
        order: optional (N,) permutation, best match first (PROSAC); default: input order is best-first.
        noise_scale: optional (N,) relative localisation noise per correspondence (any unit, > 0;
            `features.Matches.noise_scale`): weights of the final refit (`RelPoseConfig.match_weights`).
        config: `RelPoseConfig`.
    Raises:
        InputError (a ValueError): shapes differ, NaN/inf coordinates, rays behind the camera, a noise
            scale that is not (N,) finite and > 0.
    """
    ra = _check_rays("rays_a", rays_a)
    rb = _check_rays("rays_b", rays_b)
    if ra.shape != rb.shape:
        raise InputError(f"rays_a and rays_b must have the same shape, got {ra.shape} and {rb.shape}")
    n_all = ra.shape[0]
    if n_all < MIN_MATCHES:
        return invalid(f"too few matches ({n_all} < {MIN_MATCHES})")
    if order is not None:
        order = np.asarray(order, dtype=np.int64)
        if order.shape != (n_all,) or not np.array_equal(np.sort(order), np.arange(n_all)):
            raise InputError(f"order must be a permutation of range({n_all})")
        ra, rb = ra[order], rb[order]
    else:
        order = np.arange(n_all)
    w = _match_weights(noise_scale, n_all, config)
    if w is not None:
        w = w[order]
    f = float(config.focal_px)
    thr = config.threshold_px / f
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    m = 2 if config.solver is Solver.TWO_POINT else 3
    min_k = max(config.min_inliers, m)

    if config.compiled:
        D, F = kernels.sampson_rows(xa, xb)
        data = SampsonData(None, None, D=D, F=F)
    else:
        data = SampsonData(xa, xb)
    gcache: dict = {}  # 5-DOF refinements by start (planar pose, inlier mask): shared by the plane and mismatch tests
    planar = planar_fit(ra, rb, xa, xb, data, order, thr, f, m, min_k, config, gcache, w)
    if not config.mismatch_check:
        return with_model_doubt(planar, f, config)
    if not planar.valid and planar.num_inliers < min_k and not planar.reason.startswith("too few matches"):
        # the planar model explains (almost) nothing: maybe the camera is far from level
        return with_model_doubt(general_from_scratch(planar, xa, xb, order, thr, f, min_k, config), f, config)
    if (planar.valid and planar.bearing_valid) or planar.alternatives:
        return with_model_doubt(mismatch_check(planar, ra, rb, xa, xb, data, order, thr, f, config, gcache, w),
                                f, config)
    return with_model_doubt(planar, f, config)


estimate_planar_relative_pose = estimate_relative_pose  # the former name


def _match_weights(noise_scale, n: int, config: RelPoseConfig) -> np.ndarray | None:
    """(N,) weights median(scale) / scale clipped to the config's range, or None (unweighted)."""
    if noise_scale is None:
        return None
    s = np.asarray(noise_scale, dtype=float)
    if s.shape != (n,):
        raise InputError(f"noise_scale must be ({n},), one per correspondence, got shape {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise InputError("noise_scale must be finite and > 0 for every correspondence")
    if not config.match_weights or n == 0:
        return None
    return np.clip(median(s) / s, config.match_weight_min, config.match_weight_max)


def relative_pose_from_pixels(camera, px_a: np.ndarray, px_b: np.ndarray, *, order: np.ndarray | None = None,
                              noise_scale: np.ndarray | None = None, config: RelPoseConfig | None = None,
                              camera_b=None) -> RelativePoseEstimate:
    """(N, 2) measured pixels of image a and b (as delivered, distorted) -> relative pose.

    Undistorts and levels with `camera.pixels_to_ideal_rays` (its calibrated tilt), and takes the
    focal length for the pixel threshold and `planar_motion` from the camera. `camera_b` defaults
    to `camera`.
    """
    pa = np.asarray(px_a, dtype=float).reshape(-1, 2)
    pb = np.asarray(px_b, dtype=float).reshape(-1, 2)
    for name, p in (("px_a", pa), ("px_b", pb)):
        if p.size and not np.all(np.isfinite(p)):
            raise InputError(f"{name} has non-finite (NaN/inf) pixel coordinates")
    cam_b = camera if camera_b is None else camera_b
    f = 0.5 * (camera.fx_px + camera.fy_px)
    cfg = replace(RelPoseConfig() if config is None else config, focal_px=f).for_camera(camera)
    return estimate_relative_pose(camera.pixels_to_ideal_rays(pa), cam_b.pixels_to_ideal_rays(pb),
                                  order=order, noise_scale=noise_scale, config=cfg)
