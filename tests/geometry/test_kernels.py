"""Compiled kernels (`frontend.geometry.kernels`) against their numpy references."""

import math

import numpy as np
import pytest

from frontend.geometry import kernels
from frontend.geometry.planar_essential import SampsonData, normalise_rays, solve_2pt_closed, triangulate_depths
from frontend.geometry.prosac import CallableProblem, SacConfig, Sampler, run_sac, run_sac_2pt_compiled
from frontend.geometry.refine import refine_planar
from frontend.geometry.relpose import RelPoseConfig
from frontend.geometry.relpose_refine import refine_rounds, refine_rounds_reference
from frontend.geometry.synthetic import two_views
from visnav.se2 import wrap_angles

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
    assert np.max(np.abs(wrap_angles(got - ref))) < SAME_TOL


def test_sampson_residuals_and_depths_match(camera):
    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX, n_out=50)
    data = SampsonData(normalise_rays(ra), normalise_rays(rb))
    np.testing.assert_allclose(kernels.sampson_res(data.D, data.F, b + 0.01, d - 0.02),
                               data.residuals(b + 0.01, d - 0.02), rtol=0, atol=SAME_TOL)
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
    ref = refine_rounds_reference(b + math.pi + 0.02, d + 0.01, mask, ra, rb, data, thr, pure_rotation, cfg, 2)
    got = refine_rounds(b + math.pi + 0.02, d + 0.01, mask, ra, rb, data, thr, pure_rotation, cfg, 2)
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
    fast = estimate_relative_pose_both(ra, rb)
    assert fast[0].valid and fast[1].valid
    for r in fast:
        assert _err(r.bearing_rad, b) < math.radians(1.0) and _err(r.dtheta_rad, d) < math.radians(0.3)
    # different random draws, the same refined optimum on the same inliers
    assert abs(fast[0].num_inliers - fast[1].num_inliers) <= 3


def estimate_relative_pose_both(ra, rb):
    from frontend.geometry.relpose import estimate_relative_pose

    return (estimate_relative_pose(ra, rb, config=RelPoseConfig()),
            estimate_relative_pose(ra, rb, config=RelPoseConfig(compiled=False)))


def _tilted_scene(camera, seed=31, n=200, n_out=60, noise_px=NOISE_PX):
    """A general (non-planar) motion: the planar rays of view b rotated by a small tilt."""
    from frontend.camera import tilt_rotation

    ra, rb, truth = _scene(camera, n=n, noise_px=0.0, n_out=0, seed=seed)
    rng = np.random.default_rng(seed)
    rb = rb @ tilt_rotation(math.radians(1.5), math.radians(-1.0)).T
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    xa = xa + rng.normal(0, noise_px / 500.0, xa.shape)
    xb = xb + rng.normal(0, noise_px / 500.0, xb.shape)
    xa = np.concatenate([xa, rng.uniform(-0.6, 0.6, (n_out, 2))])
    xb = np.concatenate([xb, rng.uniform(-0.6, 0.6, (n_out, 2))])
    return xa, xb, truth


def test_general_refinement_matches_poselib(camera):
    """Same truncated Sampson cost as PoseLib's refine_relative_pose: the same minimum from the planar start."""
    from frontend.geometry.general import refine_general
    from frontend.geometry.planar_essential import planar_pose_to_Rt
    from frontend.geometry.relpose import refine_general_compiled

    xa, xb, (b, d) = _tilted_scene(camera)
    thr = 1.5 / 500.0
    R0, t0 = planar_pose_to_Rt(b, d)
    mask = np.abs(kernels.general_res(R0, t0, xa, xb, np.arange(len(xa)))) < 3 * thr
    ref = refine_general(R0, t0, xa, xb, mask, thr, focal_px=500.0, rounds=3)
    got = refine_general_compiled(R0, t0, xa, xb, mask, thr, rounds=3)
    assert got.valid and ref.valid
    assert np.array_equal(got.inlier_mask, ref.inlier_mask)
    assert _err(got.bearing_rad, ref.bearing_rad) < 1e-6 and _err(got.dtheta_rad, ref.dtheta_rad) < 1e-6
    # both stop on their own tolerances: equal far below the noise-limited precision (~1e-3)
    np.testing.assert_allclose(got.R, ref.R, atol=1e-6)
    np.testing.assert_allclose(got.t, ref.t, atol=1e-6)
    assert abs(got.noise / ref.noise - 1.0) < 1e-6
    from frontend.geometry.general import general_sampson
    np.testing.assert_allclose(kernels.general_res(got.R, got.t, xa, xb, np.arange(len(xa))),
                               general_sampson(got.R, got.t, xa, xb), rtol=0, atol=SAME_TOL)


def test_plane_homography_matches_the_reference(camera):
    from frontend.geometry.relpose_plane import plane_homography_reference

    rng = np.random.default_rng(32)
    # points on one vertical plane (z = 4 m in view a) plus off-plane points, planar motion
    from frontend.geometry.planar_essential import planar_pose_to_Rt
    P = np.stack([rng.uniform(-2, 2, 150), rng.uniform(-1, 1, 150), np.full(150, 4.0)], axis=1)
    P = np.concatenate([P, np.stack([rng.uniform(-2, 2, 40), rng.uniform(-1, 1, 40), rng.uniform(2, 8, 40)], axis=1)])
    R, t = planar_pose_to_Rt(0.4, 0.2)
    Pb = P @ R.T + 0.5 * t
    xa = P[:, :2] / P[:, 2:] + rng.normal(0, 0.3 / 500, (190, 2))
    xb = Pb[:, :2] / Pb[:, 2:] + rng.normal(0, 0.3 / 500, (190, 2))
    mask = np.ones(190, dtype=bool)
    mask[::7] = False
    keep = 4.5 / 500.0
    H_ref, e_ref = plane_homography_reference(xa[mask], xb[mask], keep)
    H, e = kernels.plane_fit(xa, xb, np.nonzero(mask)[0], keep, 2)
    np.testing.assert_allclose(H, H_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(e, e_ref, rtol=1e-8, atol=1e-12)


def test_parallax_median_matches(camera):
    from frontend.geometry.planar_essential import parallax_px

    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX, n_out=30)
    mask = np.zeros(len(ra), dtype=bool)
    mask[::2] = True
    ref = float(np.median(parallax_px(d, ra[mask], rb[mask], 500.0)))
    assert abs(kernels.parallax_median_px(d, ra, rb, mask, 500.0) - ref) < 1e-9


def test_refinement_reaches_the_sampson_minimum(camera):
    """The exact Jacobian: the refined pose is a stationary point of the Sampson cost (numerical gradient)."""
    from frontend.geometry.planar_essential import sampson_and_jacobian

    ra, rb, (b, d) = _scene(camera, noise_px=NOISE_PX)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    data = SampsonData(xa, xb)
    X = data.residuals_jacobian(b + 0.01, d - 0.02)
    r_ref, J_ref = sampson_and_jacobian(b + 0.01, d - 0.02, xa, xb)
    np.testing.assert_allclose(X[:, 0], r_ref, rtol=0, atol=SAME_TOL)
    np.testing.assert_allclose(X[:, 1:], J_ref, rtol=1e-9, atol=1e-12)
    ref = refine_planar(b + 0.05, d - 0.03, None, None, data=data)

    def cost(p):
        r = data.residuals(*p)
        return float(r @ r)

    h = 1e-6
    p0 = np.array([ref.bearing_rad, ref.dtheta_rad])
    grad = [(cost(p0 + h * e) - cost(p0 - h * e)) / (2 * h) for e in np.eye(2)]
    curv = np.diag(2.0 * ref.JtJ)
    # the step a Newton iteration would still take is far below the noise-limited precision
    assert np.all(np.abs(np.array(grad) / curv) < 1e-7)


def test_general_covariance_matches_the_reference(camera):
    from frontend.geometry.general import general_covariance, refine_general
    from frontend.geometry.planar_essential import planar_pose_to_Rt

    xa, xb, (b, d) = _tilted_scene(camera)
    thr = 1.5 / 500.0
    R0, t0 = planar_pose_to_Rt(b, d)
    mask = np.abs(kernels.general_res(R0, t0, xa, xb, np.arange(len(xa)))) < 3 * thr
    g = refine_general(R0, t0, xa, xb, mask, thr, focal_px=500.0, rounds=3)
    idx = np.nonzero(g.inlier_mask)[0]
    ref, s_ref = general_covariance(g.R, g.t, xa[idx], xb[idx], 1e-5)
    got, s_got = kernels.general_covariance(g.R, g.t, xa, xb, idx, 1e-5, np.ones(len(xa)))
    assert abs(s_got / s_ref - 1.0) < 1e-9
    np.testing.assert_allclose(got, ref, rtol=1e-3)  # analytic vs the reference's numerical 5-DOF Jacobian
    w = np.random.default_rng(5).uniform(0.25, 4.0, len(xa))
    ref_w, s_ref_w = general_covariance(g.R, g.t, xa[idx], xb[idx], 1e-5, w[idx])
    got_w, s_got_w = kernels.general_covariance(g.R, g.t, xa, xb, idx, 1e-5, w)
    assert abs(s_got_w / s_ref_w - 1.0) < 1e-9
    np.testing.assert_allclose(got_w, ref_w, rtol=1e-3)
    assert not np.allclose(got_w, got, rtol=0.05)  # the weights change it


def test_weighted_cauchy_refinement_matches_the_reference(camera):
    """The compiled weighted Cauchy bundle and its numpy reference reach the same minimum; with all
    weights 1 it is PoseLib's Cauchy bundle (`general.refine_general_cauchy`)."""
    from frontend.geometry.general import refine_general_cauchy, refine_general_weighted
    from frontend.geometry.planar_essential import planar_pose_to_Rt
    from frontend.geometry.relpose import refine_general_weighted_compiled

    xa, xb, (b, d) = _tilted_scene(camera)
    f = 500.0
    R0, t0 = planar_pose_to_Rt(b, d)
    kw = dict(scale=0.5 / f, rounds=3)
    args = (1.5 / f, 1.5 / f)
    ones = np.ones(len(xa))
    pl = refine_general_cauchy(R0, t0, xa, xb, *args, focal_px=f, **kw)
    got1 = refine_general_weighted_compiled(R0, t0, xa, xb, ones, *args, **kw)
    assert pl.valid and got1.valid
    assert _err(got1.bearing_rad, pl.bearing_rad) < 1e-6 and _err(got1.dtheta_rad, pl.dtheta_rad) < 1e-6
    w = np.random.default_rng(6).uniform(0.25, 4.0, len(xa))
    ref = refine_general_weighted(R0, t0, xa, xb, w, *args, **kw)
    got = refine_general_weighted_compiled(R0, t0, xa, xb, w, *args, **kw)
    assert ref.valid and got.valid
    assert np.array_equal(got.inlier_mask, ref.inlier_mask)
    np.testing.assert_allclose(got.R, ref.R, atol=1e-6)
    np.testing.assert_allclose(got.t, ref.t, atol=1e-6)
    assert _err(got.bearing_rad, got1.bearing_rad) > 1e-5  # the weights move the estimate


def test_sampson_rows_match(camera):
    ra, rb, _ = _scene(camera, noise_px=NOISE_PX)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    ref = SampsonData(xa, xb)
    D, F = kernels.sampson_rows(xa, xb)
    np.testing.assert_array_equal(D, ref.D)
    np.testing.assert_array_equal(F, ref.F)


def test_first_kernel_compilation_is_announced_once(caplog, monkeypatch):
    """A compilation (a cache miss) of a geometry kernel logs one INFO line; later compilations stay quiet."""
    import logging

    from frontend.geometry import _jit

    def probe_a(x):
        return x + 1.0

    def probe_b(x):
        return x * 2.0

    for fn in (probe_a, probe_b):
        fn.__module__ = "frontend.geometry.probe"
    monkeypatch.setattr(_jit, "_announced", False)
    with caplog.at_level(logging.INFO, logger="frontend.geometry.kernels"):
        assert _jit.njit(probe_a)(1.0) == 2.0
        assert _jit.njit(probe_b)(1.0) == 2.0
    lines = [r.getMessage() for r in caplog.records if r.name == "frontend.geometry.kernels"]
    assert lines == [_jit.COMPILING_MESSAGE] == ["compiling the geometry kernels (first use, cached afterwards)"]
