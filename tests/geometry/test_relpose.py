"""The planar relative-pose pipeline: ground truth, noise, outliers, degenerate inputs, errors."""

import math

import numpy as np
import pytest

from frontend.camera import PinholeCamera
from frontend.geometry.relpose import RelPoseConfig, estimate_relative_pose, relative_pose_from_pixels
from frontend.geometry.synthetic import two_views

EXACT_RAD = 1e-9
NOISE_PX = 0.5
NOISY_BEARING_TOL_DEG = 1.0
NOISY_DTHETA_TOL_DEG = 0.3
SIGMA_CONSISTENCY = 4.0   # |error| <= this many reported sigmas

PAIRS = [
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (0.8, 0.5, 0.4)),
    ((1.0, 2.0, 1.2), (1.3, 1.1, 0.5)),
    ((0.0, 0.0, 0.3), (-0.5, -0.2, 0.9)),
]


def _err(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


@pytest.mark.parametrize("solver", ["2pt", "3pt"])
@pytest.mark.parametrize("sampler", ["prosac", "ransac"])
@pytest.mark.parametrize("wTa,wTb", PAIRS)
def test_exact_data_known_answer(solver, sampler, wTa, wTb, camera):
    rng = np.random.default_rng(10)
    ra, rb, _, _, (bearing, dtheta) = two_views(rng, camera, wTa, wTb, n=120)
    res = estimate_relative_pose(ra, rb, config=RelPoseConfig(solver=solver, sampler=sampler))
    assert res.valid and res.bearing_valid and res.reason == "" and res.model == "planar"
    assert _err(res.bearing_rad, bearing) < EXACT_RAD
    assert _err(res.dtheta_rad, dtheta) < EXACT_RAD
    assert res.num_inliers == len(ra)


@pytest.mark.parametrize("solver", ["2pt", "3pt"])
def test_noise_and_outliers(solver, camera):
    rng = np.random.default_rng(11)
    wTa, wTb = PAIRS[1]
    ra, rb, pa, pb, (bearing, dtheta) = two_views(rng, camera, wTa, wTb, n=250, noise_px=NOISE_PX)
    n_out = 250
    oa = rng.uniform([0, 0], [639, 479], (n_out, 2))
    ob = rng.uniform([0, 0], [639, 479], (n_out, 2))
    px_a, px_b = np.concatenate([pa, oa]), np.concatenate([pb, ob])
    order = rng.permutation(len(px_a))  # no useful quality order
    res = relative_pose_from_pixels(camera, px_a[order], px_b[order], config=RelPoseConfig(solver=solver))
    assert res.valid and res.bearing_valid and res.model == "planar"
    eb, ed = _err(res.bearing_rad, bearing), _err(res.dtheta_rad, dtheta)
    assert math.degrees(eb) < NOISY_BEARING_TOL_DEG and math.degrees(ed) < NOISY_DTHETA_TOL_DEG
    assert eb < SIGMA_CONSISTENCY * res.sigma_bearing_rad and ed < SIGMA_CONSISTENCY * res.sigma_dtheta_rad
    true_in = np.nonzero(order < len(pa))[0]
    found = set(res.inliers.tolist())
    assert len(found & set(true_in.tolist())) >= 0.95 * len(true_in)
    assert len(found - set(true_in.tolist())) <= 0.05 * len(true_in)
    assert 0.3 < res.noise_px < 0.8


def test_order_argument_maps_inliers_to_input_indices(camera):
    rng = np.random.default_rng(12)
    ra, rb, *_ = two_views(rng, camera, *PAIRS[2], n=80)
    perm = rng.permutation(len(ra))
    res = estimate_relative_pose(ra, rb, order=perm)
    assert res.valid
    np.testing.assert_array_equal(res.inliers, np.arange(len(ra)))


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_matches(n):
    rays = np.tile([[0.0, 0.1, 1.0]], (n, 1))
    res = estimate_relative_pose(rays, rays)
    assert not res.valid
    assert res.reason == f"too few matches ({n} < 3)"


def test_nan_coordinates_raise_clear_error(camera):
    rays = np.array([[0.0, 0.1, 1.0], [0.1, 0.2, 1.0], [np.nan, 0.0, 1.0]])
    with pytest.raises(ValueError, match="rays_a has 1 non-finite"):
        estimate_relative_pose(rays, np.nan_to_num(rays))
    with pytest.raises(ValueError, match="non-finite"):
        relative_pose_from_pixels(camera, np.array([[1.0, 2.0], [np.nan, 3.0], [4, 5]]), np.ones((3, 2)))


def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match="same shape"):
        estimate_relative_pose(np.tile([0, 0.1, 1.0], (5, 1)), np.tile([0, 0.1, 1.0], (4, 1)))


def test_identical_images_give_zero_rotation_and_no_bearing(camera):
    rng = np.random.default_rng(13)
    ra, _, pa, _, _ = two_views(rng, camera, *PAIRS[0], n=100)
    pa_noisy_b = pa + rng.normal(0, 0.2, pa.shape)
    res = relative_pose_from_pixels(camera, pa, pa_noisy_b)
    assert res.valid and not res.bearing_valid
    assert res.reason.startswith("pure rotation: bearing unobservable")
    assert abs(math.degrees(res.dtheta_rad)) < 0.05


def test_pure_rotation_keeps_dtheta(camera):
    rng = np.random.default_rng(14)
    wTa, wTb = (0.0, 0.0, 0.2), (0.0, 0.0, 0.2 + math.radians(20))
    ra, rb, _, _, (_, dtheta) = two_views(rng, camera, wTa, wTb, n=150, noise_px=0.3)
    res = estimate_relative_pose(ra, rb)
    assert res.valid and not res.bearing_valid
    assert "pure rotation" in res.reason
    assert abs(math.degrees(res.dtheta_rad - dtheta)) < 0.05
    # the fit's own sigma plus the parallax the rotation-only model leaves (here the pixel noise's, 0.5 px)
    assert 0 < res.diagnostics["fit_sigma_dtheta_rad"] < res.sigma_dtheta_rad < math.radians(0.1)


def test_points_on_the_horizon_line_are_degenerate():
    """All points at camera height (image row of the horizon): the planar constraint carries no information."""
    x = np.linspace(-0.5, 0.5, 30)
    ra = np.stack([x, np.zeros_like(x), np.ones_like(x)], axis=1)
    rb = np.stack([x + 0.05, np.zeros_like(x), np.ones_like(x)], axis=1)
    res = estimate_relative_pose(ra / np.linalg.norm(ra, axis=1, keepdims=True),
                                        rb / np.linalg.norm(rb, axis=1, keepdims=True))
    assert not res.valid or not res.bearing_valid
    assert res.reason


def test_points_on_one_image_line_are_not_a_garbage_pose(camera):
    """Points in one plane through camera a's centre (a line in image a): invalid, partial, or correct."""
    rng = np.random.default_rng(15)
    wTa, wTb = PAIRS[1]
    # points on the plane through centre a containing the rays of image row v = 100
    u = np.linspace(50, 600, 60)
    xn = camera.ideal().pixels_to_ideal_rays(np.stack([u, np.full_like(u, 100.0)], axis=1))
    depth = rng.uniform(2.0, 5.0, len(u))
    pts_i = xn * depth[:, None]
    # ideal camera -> world for pose wTa: body = (z, -x, h - y)
    c, s = math.cos(wTa[2]), math.sin(wTa[2])
    bx, by, bz = pts_i[:, 2], -pts_i[:, 0], camera.height_m - pts_i[:, 1]
    pts_w = np.stack([wTa[0] + c * bx - s * by, wTa[1] + s * bx + c * by, bz], axis=1)
    pa, _ = camera.project_world(pts_w, wTa)
    pb, vb = camera.project_world(pts_w, wTb)
    res = relative_pose_from_pixels(camera, pa[vb], pb[vb])
    from frontend.geometry.synthetic import true_planar_pose
    bearing, dtheta = true_planar_pose(camera, wTa, wTb)
    if res.valid and res.bearing_valid:
        assert _err(res.bearing_rad, bearing) < 1e-6 and _err(res.dtheta_rad, dtheta) < 1e-6
    else:
        assert res.reason


def test_covariance_is_positive_definite_and_scales_with_noise(camera):
    rng = np.random.default_rng(16)
    sig = []
    for noise in (0.25, 1.0):
        ra, rb, *_ = two_views(np.random.default_rng(16), camera, *PAIRS[1], n=200, noise_px=noise)
        res = estimate_relative_pose(ra, rb, config=RelPoseConfig(threshold_px=4.0))
        assert res.valid
        np.linalg.cholesky(res.covariance)
        sig.append(res.sigma_dtheta_rad)
    assert 2.5 < sig[1] / sig[0] < 6.0
    del rng


def test_single_wall_is_reported_ambiguous_with_both_solutions():
    """Only one vertical plane is seen: two planar motions explain every match; say so and give both."""
    from frontend.geometry.synthetic import single_wall_pixels, true_planar_pose
    cam = PinholeCamera()
    rng = np.random.default_rng(17)
    wTa, wTb = (4.0, 3.0, -math.pi / 2), (4.4, 2.2, -math.pi / 2 + 0.3)
    pa, pb = single_wall_pixels(rng, cam, wTa, wTb, 0.3)
    res = relative_pose_from_pixels(cam, pa, pb)
    assert not res.valid and res.reason.startswith("ambiguous")
    assert res.num_inliers > 0.9 * len(pa)
    bearing, dtheta = true_planar_pose(cam, wTa, wTb)
    assert res.ambiguous and len(res.alternatives) == 2
    # an invalid answer carries no usable numbers; each alternative carries its own
    assert math.isnan(res.bearing_rad) and math.isnan(res.dtheta_rad) and math.isnan(res.sigma_bearing_rad)
    for alt in res.alternatives:
        assert 0.0 < alt.sigma_bearing_rad < 0.1 and 0.0 < alt.sigma_dtheta_rad < 0.1 and alt.num_inliers > 0
    assert min(math.degrees(_err(a.bearing_rad, bearing)) + math.degrees(_err(a.dtheta_rad, dtheta))
               for a in res.alternatives) < 1.0
    assert res.diagnostics["alternatives"] == tuple((a.bearing_rad, a.dtheta_rad) for a in res.alternatives)


def test_single_wall_stays_ambiguous_on_a_camera_without_planar_motion():
    """A camera whose floor tilts takes the general estimate for every pair, but not for a single wall:
    the 5-point estimate would pick one of the two solutions (`RelPoseConfig.planar_motion`)."""
    from frontend.geometry.synthetic import single_wall_pixels
    cam = PinholeCamera()
    rng = np.random.default_rng(17)
    wTa, wTb = (4.0, 3.0, -math.pi / 2), (4.4, 2.2, -math.pi / 2 + 0.3)
    pa, pb = single_wall_pixels(rng, cam, wTa, wTb, 0.3)
    res = relative_pose_from_pixels(cam.with_planar_motion(False), pa, pb)
    assert not res.valid and res.reason.startswith("ambiguous")
    assert len(res.alternatives) == 2


def test_former_names_stay_importable():
    """The former names are aliases of the new ones (consumers outside the front end still use them)."""
    from frontend.geometry import relpose

    assert relpose.estimate_planar_relative_pose is relpose.estimate_relative_pose
    assert relpose.RelativePoseResult is relpose.RelativePoseEstimate
    res = relpose.estimate_relative_pose(np.tile([0.0, 0.0, 1.0], (2, 1)), np.tile([0.0, 0.0, 1.0], (2, 1)))
    assert res.model is relpose.MotionModel.PLANAR and res.model == "planar"
    assert not res.valid and res.reason == "too few matches (2 < 3)" and math.isnan(res.dtheta_rad)
