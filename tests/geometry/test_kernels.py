"""Compiled kernels (`frontend.geometry.kernels`) against their numpy references."""

import math

import numpy as np
import pytest

from frontend.geometry import kernels
from frontend.geometry.planar_essential import (SampsonData, normalise_rays, solve_2pt_closed, triangulate_depths,
                                                wrap_angle)
from frontend.geometry.prosac import CallableProblem, SacConfig, Sampler, run_sac, run_sac_2pt_compiled
from frontend.geometry.refine import refine_planar
from frontend.geometry.relpose import RelPoseConfig, _refine_rounds, _refine_rounds_reference
from frontend.geometry.synthetic import two_views

SAME_TOL = 1e-10        # kernel vs reference on the same arithmetic (different summation order only)
EXACT_RAD = 1e-9
POSE_PAIR = ((0.0, 0.0, 0.0), (0.8, 0.5, 0.4))
NOISE_PX = 0.5


def _scene(camera, n=200, noise_px=0.0, n_out=0, seed=30):
    rng = np.random.default_rng(seed)
    ra, rb, _, _, truth = two_views(rng, camera, *POSE_PAIR, n=n, noise_px=noise_px)
    if n_out:
        out_a = camera.pixels_to_ideal_rays(rng.uniform([0, 0], [639, 479], (n_out, 2)))
        out_b = camera.pixels_to_ideal_rays(rng.uniform([0, 0], [639, 479], (n_out, 2)))
        ra, rb = np.concatenate([ra, out_a]), np.concatenate([rb, out_b])
    return ra, rb, truth


def test_two_point_solutions_match_the_numpy_solver(camera):
    ra, rb, _ = _scene(camera, noise_px=NOISE_PX)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    samples = np.random.default_rng(1).integers(0, len(xa), (300, 2))
    samples = samples[samples[:, 0] != samples[:, 1]]
    ref, owner = solve_2pt_closed(xa, xb, samples)
    out = np.empty((2, 2))
    got = []
    for s0, s1 in samples:
        k = kernels.solve_2pt_one(xa, xb, s0, s1, out)
        got.extend(out[:k].copy())
    got = np.array(got)
    assert got.shape == ref.shape
    assert np.max(np.abs(wrap_angle(got - ref))) < SAME_TOL


def test_sampson_residuals_and_depths_match(camera):
    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX, n_out=50)
    data = SampsonData(normalise_rays(ra), normalise_rays(rb))
    np.testing.assert_allclose(kernels.sampson_res(data.D, data.F, b + 0.01, d - 0.02), data.residuals(b + 0.01, d - 0.02),
                               rtol=0, atol=SAME_TOL)
    idx = np.arange(0, len(ra), 3)
    la, lb = kernels.depths(b, d, ra, rb, idx)
    ra_ref, rb_ref = triangulate_depths(b, d, ra[idx], rb[idx])
    np.testing.assert_allclose(la, ra_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lb, rb_ref, rtol=1e-12, atol=1e-12)


def test_lm_matches_refine_planar(camera):
    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX)
    data = SampsonData(normalise_rays(ra), normalise_rays(rb))
    ref = refine_planar(b + 0.05, d - 0.03, None, None, data=data)
    idx = np.arange(len(ra))
    b2, d2, G, eb, ed, it, conv = kernels.refine_lm(data.D, data.F, idx, b + 0.05, d - 0.03, 15, 1e-6, 1e-5)
    assert abs(b2 - ref.bearing_rad) < SAME_TOL and abs(d2 - ref.dtheta_rad) < SAME_TOL
    assert it == ref.iterations and conv == ref.converged
    np.testing.assert_allclose(G[1:, 1:], ref.JtJ, rtol=1e-9)
    np.testing.assert_allclose(kernels.sampson_res(data.D, data.F, eb, ed), ref.residuals, rtol=0, atol=SAME_TOL)


@pytest.mark.parametrize("pure_rotation", [False, True])
def test_refine_rounds_match_the_reference(pure_rotation, camera):
    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX, n_out=100)
    data = SampsonData(normalise_rays(ra), normalise_rays(rb))
    thr = 1.5 / 500.0
    mask = np.abs(data.residuals(b + math.pi + 0.02, d + 0.01)) < 3 * thr  # start on the flipped bearing
    cfg = RelPoseConfig()
    ref = _refine_rounds_reference(b + math.pi + 0.02, d + 0.01, mask, ra, rb, data, thr, pure_rotation, cfg, 2)
    got = _refine_rounds(b + math.pi + 0.02, d + 0.01, mask, ra, rb, data, thr, pure_rotation, cfg, 2)
    assert abs(got[0] - ref[0]) < SAME_TOL and abs(got[1] - ref[1]) < SAME_TOL
    assert np.array_equal(got[2], ref[2]) and np.array_equal(got[3].mask, ref[3].mask)
    np.testing.assert_allclose(got[3].residuals, ref[3].residuals, rtol=0, atol=SAME_TOL)
    np.testing.assert_allclose(got[3].result.JtJ, ref[3].result.JtJ, rtol=1e-9)
    if not pure_rotation:
        assert _err(got[0], b) < math.radians(1.0)  # cheirality flipped the bearing back


def _err(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


@pytest.mark.parametrize("sampler", [Sampler.PROSAC, Sampler.RANSAC])
def test_compiled_sac_finds_the_exact_model_like_the_reference(sampler, camera):
    ra, rb, (b, d) = _scene(camera, n=150, n_out=150)
    perm = np.random.default_rng(3).permutation(len(ra))
    ra, rb = ra[perm], rb[perm]
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    data = SampsonData(xa, xb)
    cfg = SacConfig(threshold=1.0 / 500.0, sampler=sampler, seed=4)
    got = run_sac_2pt_compiled(xa, xb, data.D, data.F, cfg)
    ref = run_sac(CallableProblem(2, len(xa), lambda s: solve_2pt_closed(xa, xb, s), data.sq), cfg)
    assert got.num_inliers == ref.num_inliers >= 150
    assert np.array_equal(got.inlier_mask, ref.inlier_mask)
    # exact data: the model is the truth up to the bearing's pi (cheirality comes later)
    assert _err(got.model[1], d) < EXACT_RAD
    assert min(_err(got.model[0], b), _err(got.model[0], b + math.pi)) < EXACT_RAD
    assert got.iterations < cfg.max_iterations
    # similar effort: the same batch ends are where termination is tested
    assert got.iterations <= 2 * ref.iterations + 64


def test_compiled_sac_degenerate_inputs():
    cfg = SacConfig(threshold=1e-3, max_iterations=50)
    one = np.zeros((1, 2))
    assert run_sac_2pt_compiled(one, one, np.zeros((1, 4)), np.zeros((1, 5)), cfg).model is None
    flat = np.zeros((10, 2))  # y = 0 everywhere: no constraint, no hypothesis
    data = SampsonData(flat, flat)
    res = run_sac_2pt_compiled(flat, flat, data.D, data.F, cfg)
    assert res.model is None and "no valid hypothesis" in res.reason


def test_pipeline_compiled_and_reference_agree_on_noisy_data(camera):
    ra, rb, (b, d) = _scene(camera, n=250, noise_px=NOISE_PX, n_out=100)
    fast = estimate_planar_relative_pose_both(ra, rb)
    assert fast[0].valid and fast[1].valid
    for r in fast:
        assert _err(r.bearing_rad, b) < math.radians(1.0) and _err(r.dtheta_rad, d) < math.radians(0.3)
    # different random draws, the same refined optimum on the same inliers
    assert abs(fast[0].num_inliers - fast[1].num_inliers) <= 3


def estimate_planar_relative_pose_both(ra, rb):
    from frontend.geometry.relpose import estimate_planar_relative_pose

    return (estimate_planar_relative_pose(ra, rb, config=RelPoseConfig()),
            estimate_planar_relative_pose(ra, rb, config=RelPoseConfig(compiled=False)))
