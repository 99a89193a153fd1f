"""The reported covariance covers what the chosen model cannot see (`relpose_doubt`), and a pure rotation's
dtheta is not pulled by matches far off the rotation."""

import math
from dataclasses import replace

import numpy as np

from frontend.camera import PinholeCamera, tilt_rotation
from frontend.geometry.planar_essential import rot_y
from frontend.geometry.refine import refine_rotation_only, rotation_only_errors
from frontend.geometry.relpose import RelPoseConfig, estimate_relative_pose
from frontend.geometry.relpose_doubt import doubt_covariance
from frontend.geometry.relpose_planar import _rotation_only
from frontend.geometry.relpose_plane import _slid_alternative
from frontend.geometry.relpose_result import MotionModel, RelativePoseEstimate
from frontend.geometry.synthetic import random_pose_pair, two_views

TILT_ERR_DEG = 0.5  # the rays levelled with a tilt this far off: the planar model does not hold
OVERCONFIDENT_SIGMAS = 5.0
NOISE_PX = 0.1


def _err_deg(a, b):
    return abs(math.degrees(math.remainder(a - b, 2 * math.pi)))


def _z(r, truth):
    z = _err_deg(r.dtheta_rad, truth[1]) / math.degrees(r.sigma_dtheta_rad)
    if r.bearing_valid:
        z = max(z, _err_deg(r.bearing_rad, truth[0]) / math.degrees(r.sigma_bearing_rad))
    return z


def _tilted_pairs(n):
    cam = PinholeCamera()
    rng = np.random.default_rng(3)
    out = []
    while len(out) < n:
        wTa, wTb = random_pose_pair(rng, (0.5, 3.0), math.radians(40))
        ra, rb, _, _, truth = two_views(rng, cam, wTa, wTb, n=300, noise_px=NOISE_PX)
        if ra.shape[0] < 60:
            continue
        phi = rng.uniform(0, 2 * math.pi)
        Rerr = tilt_rotation(math.radians(TILT_ERR_DEG) * math.cos(phi), math.radians(TILT_ERR_DEG) * math.sin(phi))
        ra2, rb2 = ra @ Rerr.T, rb @ Rerr.T
        out.append((ra2, rb2, truth))
    return out, cam.fx_px


def test_planar_answer_that_does_not_fit_is_not_overconfident():
    """A wrong tilt, and the mismatch test made to let the planar answer through (what it does now and then
    on real views): every answer's error is within 5 of its own sigmas with the doubts; without them
    the biased planar answers claim far more than they have."""
    pairs, f = _tilted_pairs(12)
    z_on, z_off = [], []
    kw = dict(focal_px=f, mismatch_sigma_ratio=math.inf, mismatch_inlier_ratio=math.inf)
    for ra, rb, truth in pairs:
        r = estimate_relative_pose(ra, rb, config=RelPoseConfig(**kw))
        r0 = estimate_relative_pose(ra, rb, config=RelPoseConfig(**kw, doubt_model=False, doubt_plane_cost_p=0.0,
                                                                  doubt_rotation_parallax=False))
        assert r.model == "planar"
        if r.valid:
            z_on.append(_z(r, truth))
        if r0.valid:
            z_off.append(_z(r0, truth))
    assert len(z_on) >= 10
    assert max(z_on) <= OVERCONFIDENT_SIGMAS, sorted(z_on)
    assert max(z_off) > OVERCONFIDENT_SIGMAS, sorted(z_off)  # the case the doubts are for


def _estimate(b, d, sb, sd, diag, bearing_valid=True):
    return RelativePoseEstimate(valid=True, reason="", bearing_rad=b, dtheta_rad=d, sigma_bearing_rad=sb,
                                sigma_dtheta_rad=sd, correlation=0.0, bearing_valid=bearing_valid,
                                inliers=np.arange(10), num_inliers=10, model=MotionModel.PLANAR, diagnostics=diag)


def test_doubt_terms():
    cfg = RelPoseConfig()
    # model: the 5-DOF refinement 0.02 rad / 0.01 rad away
    D = doubt_covariance(_estimate(0.5, 0.1, 0.001, 0.001, {"local_general": (0.52, 0.09)}), 500.0, cfg)
    np.testing.assert_allclose(D, np.outer([-0.02, 0.01], [-0.02, 0.01]), atol=1e-12)
    # plane: a cost decision between solutions 0.4 / 0.2 rad apart adds p (1 - p) delta delta^T
    ev = {"pose1": (0.5, 0.1), "pose2": (0.9, 0.3), "decision": "cost: 1"}
    D = doubt_covariance(_estimate(0.5, 0.1, 0.001, 0.001, {"plane_events": [ev]}), 500.0, cfg)
    p = cfg.doubt_plane_cost_p
    np.testing.assert_allclose(D, p * (1 - p) * np.outer([0.4, 0.2], [0.4, 0.2]), atol=1e-12)
    # an undecided plane: doubted only when the 5-point estimate picked one of the two (a general answer)
    ev0 = dict(ev, decision="cost: 0")
    assert not np.any(doubt_covariance(_estimate(0.5, 0.1, 0.001, 0.001, {"plane_events": [ev0]}), 500.0, cfg))
    gen = replace(_estimate(0.5, 0.1, 0.001, 0.001, {"plane_events": [ev0]}), model=MotionModel.GENERAL)
    pu = cfg.doubt_plane_undecided_p
    np.testing.assert_allclose(doubt_covariance(gen, 500.0, cfg), pu * (1 - pu) * np.outer([0.4, 0.2], [0.4, 0.2]),
                               atol=1e-12)
    # a sign-test decision is not doubted (no wrong decision on its curve)
    ev_sign = dict(ev, decision="sign: 1")
    assert not np.any(doubt_covariance(_estimate(0.5, 0.1, 0.001, 0.001, {"plane_events": [ev_sign]}), 500.0, cfg))
    # a homography solution the refinement slid back from: p_slide (1 - p_slide) delta delta^T
    # (off by default: no term)
    ev_slide = dict(ev, decision="slide")
    slid = _estimate(0.5, 0.1, 0.001, 0.001, {"plane_events": [ev_slide]})
    assert cfg.doubt_plane_slide_p == 0.0 and not np.any(doubt_covariance(slid, 500.0, cfg))
    ps = 0.15
    np.testing.assert_allclose(doubt_covariance(slid, 500.0, replace(cfg, doubt_plane_slide_p=ps)),
                               ps * (1 - ps) * np.outer([0.4, 0.2], [0.4, 0.2]), atol=1e-12)
    # rotation only: (parallax / f)^2 on dtheta
    D = doubt_covariance(_estimate(0.0, 0.1, math.pi, 0.001, {"parallax_px_median": 0.5}, False), 500.0, cfg)
    np.testing.assert_allclose(D, [[0.0, 0.0], [0.0, (0.5 / 500.0) ** 2]], atol=1e-15)


def test_rotation_only_reselects_far_matches():
    """A pure rotation with a few matches far off it (Sampson inliers when there is no baseline): the
    re-selected fit keeps the rotation, the plain least-squares fit is pulled away."""
    cam = PinholeCamera()
    rng = np.random.default_rng(0)
    d_true = math.radians(25.0)
    px = rng.uniform([20, 20], [620, 460], (300, 2))
    ra = cam.pixels_to_ideal_rays(px)
    rb = ra @ rot_y(d_true).T
    rb[:5, 0] += 0.3 * rb[:5, 2]  # five matches 150 px off, along the image rows
    mask = np.ones(ra.shape[0], bool)
    cfg = RelPoseConfig(focal_px=cam.fx_px)
    d_plain = refine_rotation_only(d_true, ra, rb)[0]
    d_rot, _, info, kept = _rotation_only(d_true, ra, rb, mask, cam.fx_px, 8, cfg)
    assert _err_deg(d_plain, d_true) > 0.1
    assert _err_deg(d_rot, d_true) < 1e-6 and info > 0
    assert not kept[:5].any() and kept[5:].all()
    assert np.all(rotation_only_errors(d_true, ra[5:], rb[5:]) < 1e-9)


def test_slid_homography_solution_is_kept_as_an_alternative_only_when_it_explains_the_inliers():
    """The event of a homography solution the refinement slid back from: its bearing takes the sign nearer the
    current answer; none within the merge distance or below the inlier share."""
    cfg = RelPoseConfig()
    merge = math.radians(cfg.plane_merge_deg)
    mask = np.ones(100, bool)
    explained = np.arange(100) < 95  # 95 % of the current inliers explained as it is
    ev = _slid_alternative(0.5, 0.1, 0.6 - math.pi, 0.15, mask, explained, merge, cfg)
    assert ev is not None and ev["decision"] == "slide"
    np.testing.assert_allclose(ev["pose2"], (0.6, 0.15), atol=1e-12)  # the sign flipped to the nearer one
    assert (ev["only1"], ev["only2"]) == (5, 0)
    assert _slid_alternative(0.5, 0.1, 0.5 + 0.5 * merge, 0.1, mask, explained, merge, cfg) is None
    few = np.arange(100) < 85
    assert _slid_alternative(0.5, 0.1, 0.6, 0.15, mask, few, merge, cfg) is None
