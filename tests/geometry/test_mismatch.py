"""Planar-model mismatch detection (issue 7): a non-planar pair picks the general model, a planar pair keeps planar."""

import math

import numpy as np

from frontend.camera import PinholeCamera
from frontend.geometry.general import estimate_general
from frontend.geometry.planar_essential import normalise_rays
from frontend.geometry.relpose import RelPoseConfig, estimate_planar_relative_pose
from frontend.geometry.synthetic import two_views

NOISE_PX = 0.3
GENERAL_BEARING_TOL_DEG = 1.0
GENERAL_DTHETA_TOL_DEG = 0.3
PAIR = ((0.0, 0.0, 0.2), (1.2, 0.6, 0.6))


def _err_deg(a, b):
    return abs(math.degrees(math.remainder(a - b, 2 * math.pi)))


def _with_outliers(rng, ra, rb, n_out):
    cam = PinholeCamera()
    px = rng.uniform([0, 0], [639, 479], (2, n_out, 2))
    oa, ob = cam.pixels_to_ideal_rays(px[0]), cam.pixels_to_ideal_rays(px[1])
    return np.concatenate([ra, oa]), np.concatenate([rb, ob])


def test_planar_pair_keeps_planar_model():
    rng = np.random.default_rng(30)
    cam = PinholeCamera()
    ra, rb, _, _, (bearing, dtheta) = two_views(rng, cam, *PAIR, n=300, noise_px=NOISE_PX)
    ra, rb = _with_outliers(rng, ra, rb, 100)
    res = estimate_planar_relative_pose(ra, rb)
    assert res.valid and res.model == "planar"
    assert res.diagnostics["mismatch_sigma_ratio"] < RelPoseConfig().mismatch_sigma_ratio
    assert _err_deg(res.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG


def test_non_planar_pair_picks_general_model_and_says_so():
    """The camera is pitched 3 deg but the rays are levelled as if it were not: the planar model is wrong."""
    rng = np.random.default_rng(31)
    true_cam = PinholeCamera(pitch_rad=math.radians(3.0), roll_rad=math.radians(1.0))
    assumed = true_cam.with_tilt(0.0, 0.0)
    ra, rb, pa, pb, (bearing, dtheta) = two_views(rng, true_cam, *PAIR, n=300, noise_px=NOISE_PX)
    ra, rb = assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb)
    ra, rb = _with_outliers(rng, ra, rb, 100)
    res = estimate_planar_relative_pose(ra, rb)
    assert res.valid and res.bearing_valid
    assert res.model == "general"
    assert res.diagnostics["mismatch_sigma_ratio"] > RelPoseConfig().mismatch_sigma_ratio
    planar_only = estimate_planar_relative_pose(ra, rb, config=RelPoseConfig(mismatch_check=False))
    # the general estimate is the better one (in the tilted camera frame the motion is still nearly planar)
    assert _err_deg(res.dtheta_rad, dtheta) < GENERAL_DTHETA_TOL_DEG
    assert _err_deg(res.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG
    assert _err_deg(res.bearing_rad, bearing) < _err_deg(planar_only.bearing_rad, bearing)
    np.linalg.cholesky(res.covariance)


def test_general_estimate_reduces_to_planar_quantities():
    rng = np.random.default_rng(32)
    cam = PinholeCamera()
    ra, rb, _, _, (bearing, dtheta) = two_views(rng, cam, *PAIR, n=200)
    g = estimate_general(normalise_rays(ra), normalise_rays(rb), 1.0 / 500.0, focal_px=500.0)
    assert g.valid and g.num_inliers == len(ra)
    assert _err_deg(g.bearing_rad, bearing) < 1e-4 and _err_deg(g.dtheta_rad, dtheta) < 1e-4


def test_turn_in_place_on_a_tilted_camera_reports_no_bearing():
    """The general path has the planar path's observability checks: a turn about the camera centre seen
    through an unlevelled camera (planar model wrong) gives the rotation, and no bearing."""
    rng = np.random.default_rng(33)
    true_cam = PinholeCamera(pitch_rad=math.radians(3.0), roll_rad=math.radians(1.0))
    assumed = true_cam.with_tilt(0.0, 0.0)
    c = true_cam.forward_offset_m
    tha, thb = 0.2, 0.6
    # body poses whose camera centres coincide: only the heading changes
    pose_a = (0.0, 0.0, tha)
    pose_b = (c * (math.cos(tha) - math.cos(thb)), c * (math.sin(tha) - math.sin(thb)), thb)
    ra, rb, pa, pb, (_, dtheta) = two_views(rng, true_cam, pose_a, pose_b, n=300, noise_px=NOISE_PX)
    ra, rb = assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb)
    res = estimate_planar_relative_pose(ra, rb)
    assert res.valid and not res.bearing_valid, res.reason
    assert res.model == "general", res.reason
    assert res.reason.startswith("pure rotation"), res.reason
    assert _err_deg(res.dtheta_rad, dtheta) < GENERAL_DTHETA_TOL_DEG
