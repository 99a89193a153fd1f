"""Planar-model mismatch detection: a non-planar pair picks the general model, a planar pair keeps planar."""

import math

import numpy as np

from frontend.camera import PinholeCamera
from frontend.geometry.general import estimate_general
from frontend.geometry.planar_essential import normalise_rays
from frontend.geometry.relpose import RelPoseConfig, estimate_relative_pose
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
    res = estimate_relative_pose(ra, rb)
    assert res.valid and res.model == "planar"
    assert res.diagnostics["mismatch_sigma_ratio"] < RelPoseConfig().mismatch_sigma_ratio
    assert _err_deg(res.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG


def test_camera_without_planar_motion_takes_the_general_model():
    """A camera whose calibration measured a tilting floor (`planar_motion` False): even a planar pair gets the
    general estimate, through `relpose_between` as in the mission; the same pair keeps planar otherwise."""
    from frontend.features import Features, Matches
    from frontend.target_match import relpose_between

    rng = np.random.default_rng(32)
    cam = PinholeCamera()
    ra, rb, pa, pb, (bearing, dtheta) = two_views(rng, cam, *PAIR, n=300, noise_px=NOISE_PX)
    n = pa.shape[0]

    def feats(px):
        return Features(px, np.zeros((n, 128), np.float32), np.ones(n), np.full(n, 3.0), (480, 640))

    fa, fb = feats(pa), feats(pb)
    m = Matches(np.arange(n), np.arange(n), np.zeros(n), np.zeros(n))
    _, planar = relpose_between(cam, fa, fb, matches=m)
    _, general = relpose_between(cam.with_planar_motion(False), fa, fb, matches=m)
    assert planar.valid and planar.model == "planar"
    assert general.valid and general.bearing_valid and general.model == "general"
    assert _err_deg(general.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG
    assert _err_deg(general.dtheta_rad, dtheta) < GENERAL_DTHETA_TOL_DEG


def test_non_planar_pair_picks_general_model_and_says_so():
    """The camera is pitched 3 deg but the rays are levelled as if it were not: the planar model is wrong."""
    rng = np.random.default_rng(31)
    true_cam, assumed = _tilted_cameras()
    ra, rb, pa, pb, (bearing, dtheta) = two_views(rng, true_cam, *PAIR, n=300, noise_px=NOISE_PX)
    ra, rb = assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb)
    ra, rb = _with_outliers(rng, ra, rb, 100)
    res = estimate_relative_pose(ra, rb)
    assert res.valid and res.bearing_valid
    assert res.model == "general"
    assert res.diagnostics["mismatch_sigma_ratio"] > RelPoseConfig().mismatch_sigma_ratio
    planar_only = estimate_relative_pose(ra, rb, config=RelPoseConfig(mismatch_check=False))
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


def _tilted_cameras():
    """(the true camera: 3 deg pitch, 1 deg roll; the same camera assumed level)."""
    true_cam = PinholeCamera(pitch_rad=math.radians(3.0), roll_rad=math.radians(1.0))
    return true_cam, true_cam.with_tilt(0.0, 0.0)


def test_turn_in_place_on_a_tilted_camera_reports_no_bearing():
    """The general path has the planar path's observability checks: a turn about the camera centre seen
    through an unlevelled camera (planar model wrong) gives the rotation, and no bearing."""
    rng = np.random.default_rng(33)
    true_cam, assumed = _tilted_cameras()
    c = true_cam.forward_offset_m
    tha, thb = 0.2, 0.6
    # body poses whose camera centres coincide: only the heading changes
    pose_a = (0.0, 0.0, tha)
    pose_b = (c * (math.cos(tha) - math.cos(thb)), c * (math.sin(tha) - math.sin(thb)), thb)
    ra, rb, pa, pb, (_, dtheta) = two_views(rng, true_cam, pose_a, pose_b, n=300, noise_px=NOISE_PX)
    ra, rb = assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb)
    res = estimate_relative_pose(ra, rb)
    assert res.valid and not res.bearing_valid, res.reason
    assert res.model == "general", res.reason
    assert res.reason.startswith("pure rotation"), res.reason
    assert _err_deg(res.dtheta_rad, dtheta) < GENERAL_DTHETA_TOL_DEG


def _tilted_pair(seed: int):
    """The 3 deg pitch / 1 deg roll camera whose rays are levelled as if it were not (planar model wrong)."""
    rng = np.random.default_rng(seed)
    true_cam, assumed = _tilted_cameras()
    _, _, pa, pb, truth = two_views(rng, true_cam, *PAIR, n=300, noise_px=NOISE_PX)
    ra, rb = _with_outliers(rng, assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb), 100)
    return ra, rb, truth


def test_clear_mismatch_gets_the_wide_general_search():
    """A clear mismatch (noise ratio far above the marginal band) runs the wide 5-point search; off, the narrow one."""
    ra, rb, (bearing, dtheta) = _tilted_pair(34)
    for wide in (True, False):
        res = estimate_relative_pose(ra, rb, config=RelPoseConfig(general_wide=wide))
        assert res.valid and res.bearing_valid and res.model == "general"
        assert res.diagnostics["mismatch_sigma_ratio"] > RelPoseConfig().general_wide_sigma_ratio
        assert res.diagnostics["general_wide"] is wide
        assert _err_deg(res.dtheta_rad, dtheta) < GENERAL_DTHETA_TOL_DEG
        assert _err_deg(res.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG


def test_marginal_mismatch_keeps_the_narrow_search():
    """With the marginal band widened to every mismatch, the same pair takes the narrow search and says so."""
    ra, rb, (bearing, dtheta) = _tilted_pair(34)
    cfg = RelPoseConfig(general_wide=True, general_wide_sigma_ratio=math.inf, general_wide_inlier_ratio=math.inf)
    res = estimate_relative_pose(ra, rb, config=cfg)
    assert res.valid and res.model == "general"
    assert res.diagnostics["general_marginal"] and not res.diagnostics["general_wide"]
    assert _err_deg(res.bearing_rad, bearing) < GENERAL_BEARING_TOL_DEG


def test_ambiguous_single_plane_start_keeps_the_narrow_search():
    """A single wall seen through an unlevelled camera: the planar result is ambiguous and the mismatch test
    re-examines it; the narrow search runs from it (measured on mission views, the wide search lands on wrong
    solutions of single-wall views: docs/decisions/0016-wide-general-search.md)."""
    from frontend.geometry.synthetic import single_wall_pixels
    rng = np.random.default_rng(1)
    true_cam, assumed = _tilted_cameras()
    wTa, wTb = (4.0, 3.0, -math.pi / 2), (4.4, 2.2, -math.pi / 2 + 0.3)
    pa, pb = single_wall_pixels(rng, true_cam, wTa, wTb, NOISE_PX)
    res = estimate_relative_pose(assumed.pixels_to_ideal_rays(pa), assumed.pixels_to_ideal_rays(pb),
                                        config=RelPoseConfig(general_wide=True))
    assert res.model == "general" and res.diagnostics.get("alternatives")
    assert res.diagnostics["general_wide"] is False
