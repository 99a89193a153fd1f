"""Weighted final refit (per-match noise scales): known answer, heteroscedastic noise, bad scales."""

import math

import numpy as np
import pytest

from frontend.features import MATCH_NOISE_FLOOR_PX, match_noise_scale
from frontend.geometry.planar_essential import SampsonData, normalise_rays
from frontend.geometry.relpose import RelPoseConfig, estimate_relative_pose
from frontend.geometry.synthetic import true_planar_pose, volume_points

EXACT_RAD = 1e-9
TRIALS = 40
# per-match noise from 0.1 to 1.0 px (a 10:1 range like SIFT's smallest vs large keypoints)
SIGMA_MIN_PX, SIGMA_MAX_PX = 0.1, 1.0
# weighted least squares must beat the unweighted fit on the RMS errors by at least this factor
# (measured: 0.58-0.70 of the unweighted RMS on seeds 3 and 4)
MIN_GAIN = 0.85
WA, WB = (0.0, 0.0, 0.1), (0.9, 0.4, 0.5)


def _heteroscedastic_pair(rng, camera, n=200):
    pts = volume_points(rng, WA, n * 4)
    pa, va = camera.project_world(pts, WA)
    pb, vb = camera.project_world(pts, WB)
    keep = np.nonzero(va & vb)[0][:n]
    sigma = rng.uniform(SIGMA_MIN_PX, SIGMA_MAX_PX, keep.size)
    pa = pa[keep] + rng.normal(0, 1, (keep.size, 2)) * sigma[:, None] / math.sqrt(2)
    pb = pb[keep] + rng.normal(0, 1, (keep.size, 2)) * sigma[:, None] / math.sqrt(2)
    return camera.pixels_to_ideal_rays(pa), camera.pixels_to_ideal_rays(pb), sigma


def _err(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


def test_weighted_residuals_are_scaled_sampson_errors(camera):
    rng = np.random.default_rng(1)
    ra, rb, _ = _heteroscedastic_pair(rng, camera, 50)
    data = SampsonData(normalise_rays(ra), normalise_rays(rb))
    w = rng.uniform(0.2, 3.0, ra.shape[0])
    np.testing.assert_allclose(data.weighted(w).residuals(0.3, 0.2), w * data.residuals(0.3, 0.2), rtol=1e-12)


def test_exact_data_with_weights_is_exact(camera):
    rng = np.random.default_rng(2)
    pts = volume_points(rng, WA, 800)
    pa, va = camera.project_world(pts, WA)
    pb, vb = camera.project_world(pts, WB)
    keep = np.nonzero(va & vb)[0][:150]
    ra, rb = camera.pixels_to_ideal_rays(pa[keep]), camera.pixels_to_ideal_rays(pb[keep])
    b_true, d_true = true_planar_pose(camera, WA, WB)
    res = estimate_relative_pose(ra, rb, noise_scale=rng.uniform(1, 10, keep.size))
    assert res.valid and res.bearing_valid and res.model == "planar"
    assert _err(res.bearing_rad, b_true) < EXACT_RAD and _err(res.dtheta_rad, d_true) < EXACT_RAD


def test_weights_reduce_error_under_heteroscedastic_noise(camera):
    """The planar estimate with the true per-match noise as scales beats the unweighted one (RMS over trials)."""
    rng = np.random.default_rng(3)
    b_true, d_true = true_planar_pose(camera, WA, WB)
    e_w, e_u = [], []
    for _ in range(TRIALS):
        ra, rb, sigma = _heteroscedastic_pair(rng, camera)
        rw = estimate_relative_pose(ra, rb, noise_scale=sigma)
        ru = estimate_relative_pose(ra, rb)
        assert rw.valid and ru.valid and rw.bearing_valid and ru.bearing_valid
        e_w.append((_err(rw.bearing_rad, b_true), _err(rw.dtheta_rad, d_true)))
        e_u.append((_err(ru.bearing_rad, b_true), _err(ru.dtheta_rad, d_true)))
    rms_w, rms_u = np.sqrt(np.mean(np.square(e_w), axis=0)), np.sqrt(np.mean(np.square(e_u), axis=0))
    assert np.all(rms_w < MIN_GAIN * rms_u), (rms_w, rms_u)


def test_weights_off_in_config_gives_the_unweighted_answer(camera):
    rng = np.random.default_rng(4)
    ra, rb, sigma = _heteroscedastic_pair(rng, camera)
    off = estimate_relative_pose(ra, rb, noise_scale=sigma, config=RelPoseConfig(match_weights=False))
    none = estimate_relative_pose(ra, rb)
    assert off.bearing_rad == none.bearing_rad and off.dtheta_rad == none.dtheta_rad


@pytest.mark.parametrize("bad,msg", [
    (np.ones(7), "must be"),
    (np.array([1.0, np.nan] + [1.0] * 58), "finite and > 0"),
    (np.array([1.0, 0.0] + [1.0] * 58), "finite and > 0"),
])
def test_bad_noise_scale_is_a_clear_error(camera, bad, msg):
    rng = np.random.default_rng(5)
    ra, rb, _ = _heteroscedastic_pair(rng, camera, 60)
    assert ra.shape[0] == 60
    with pytest.raises(ValueError, match=msg):
        estimate_relative_pose(ra, rb, noise_scale=bad)


def test_match_noise_scale_follows_keypoint_size():
    s = match_noise_scale(np.array([0.0, 2.0, 8.0, 30.0]), np.array([0.0, 2.0, 8.0, 30.0]))
    assert s[0] == pytest.approx(MATCH_NOISE_FLOOR_PX)
    assert np.all(np.diff(s) > 0)
    assert s[3] / s[2] == pytest.approx(math.hypot(MATCH_NOISE_FLOOR_PX, 30 * math.sqrt(2))
                                        / math.hypot(MATCH_NOISE_FLOOR_PX, 8 * math.sqrt(2)))


@pytest.mark.slow
def test_weights_reduce_error_of_the_general_estimate(camera):
    """A non-planar pair (view b's rays tilted 0.5 deg pitch, 0.3 deg roll, as by floor jitter): the general
    answer refined with the true per-match noise as weights beats the unweighted general refit (RMS over
    trials; measured 0.64 / 0.54 of it on bearing / dtheta, seed 6), and says it is weighted."""
    from frontend.camera import tilt_rotation
    from frontend.geometry.planar_essential import Rt_to_planar, planar_pose_to_Rt

    rng = np.random.default_rng(6)
    T = tilt_rotation(math.radians(0.5), math.radians(-0.3))
    R, t = planar_pose_to_Rt(*true_planar_pose(camera, WA, WB))
    b_true, d_true = Rt_to_planar(T @ R, T @ t)
    off = RelPoseConfig(general_match_weights=False)
    e_w, e_u = [], []
    for _ in range(TRIALS // 2):
        ra, rb, sigma = _heteroscedastic_pair(rng, camera)
        rb = rb @ T.T
        rw = estimate_relative_pose(ra, rb, noise_scale=sigma)
        ru = estimate_relative_pose(ra, rb, noise_scale=sigma, config=off)
        assert rw.model == ru.model == "general" and rw.bearing_valid and ru.bearing_valid
        assert rw.diagnostics["general_weighted"] and not ru.diagnostics["general_weighted"]
        e_w.append((_err(rw.bearing_rad, b_true), _err(rw.dtheta_rad, d_true)))
        e_u.append((_err(ru.bearing_rad, b_true), _err(ru.dtheta_rad, d_true)))
    rms_w, rms_u = np.sqrt(np.mean(np.square(e_w), axis=0)), np.sqrt(np.mean(np.square(e_u), axis=0))
    assert np.all(rms_w < MIN_GAIN * rms_u), (rms_w, rms_u)
