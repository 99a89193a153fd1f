"""Planar essential matrix: conventions against ground truth, known-answer solvers, Jacobian, homography ambiguity."""

import math

import numpy as np
import pytest

from frontend.camera import PinholeCamera
from frontend.geometry.planar_essential import (
    Rt_to_planar,
    SampsonData,
    fit_planar_homography,
    homography_planar_poses,
    normalise_rays,
    planar_E,
    planar_pose_to_Rt,
    sampson_and_jacobian,
    sampson_and_jacobian_gn,
    sampson_residuals,
    sampson_sq,
    solve_2pt_closed,
    solve_2pt_minimal,
    solve_3pt_linear,
    triangulate_depths,
)
from frontend.geometry.synthetic import true_planar_pose, two_views, wall_points

EXACT_RAD = 1e-9
JACOBIAN_ATOL = 1e-6

POSE_PAIRS = [
    ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)),          # straight ahead
    ((0.0, 0.0, 0.0), (0.8, 0.5, 0.4)),          # forward-left, turn left
    ((1.0, 2.0, 1.2), (1.3, 1.1, 0.5)),          # arbitrary heading, turn right
    ((0.0, 0.0, 0.3), (-0.5, -0.2, 0.9)),        # backwards
]


def _angle_err(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


@pytest.mark.parametrize("wTa,wTb", POSE_PAIRS)
def test_model_matches_world_geometry(wTa, wTb):
    """X_b = R X_a + t from the camera's own world_to_ideal agrees with planar_pose_to_Rt (conventions, not assumed)."""
    cam = PinholeCamera(forward_offset_m=0.1)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-5, -5, 0], [5, 5, 2], (50, 3))
    Xa, Xb = cam.world_to_ideal(pts, wTa), cam.world_to_ideal(pts, wTb)
    bearing, dtheta = true_planar_pose(cam, wTa, wTb)
    R, t = planar_pose_to_Rt(bearing, dtheta)
    base = np.linalg.norm(Xb - Xa @ R.T, axis=1).mean()  # |t| up to scale: fit the scale
    scale = float(np.linalg.lstsq(t[:, None], (Xb - Xa @ R.T).mean(axis=0), rcond=None)[0][0])
    np.testing.assert_allclose(Xb, Xa @ R.T + scale * t, atol=1e-9)
    assert scale > 0 and base > 0
    E = planar_E(bearing, dtheta)
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", Xb, E, Xa), 0.0, atol=1e-9)
    b2, d2 = Rt_to_planar(R, t)
    assert _angle_err(b2, bearing) < EXACT_RAD and _angle_err(d2, dtheta) < EXACT_RAD


@pytest.mark.parametrize("wTa,wTb", POSE_PAIRS)
@pytest.mark.parametrize("solver,m", [(solve_2pt_minimal, 2), (solve_2pt_closed, 2), (solve_3pt_linear, 3)])
def test_solvers_known_answer(wTa, wTb, solver, m, camera):
    rng = np.random.default_rng(2)
    ra, rb, _, _, (bearing, dtheta) = two_views(rng, camera, wTa, wTb, n=50)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    samples = np.stack([rng.choice(len(xa), m, replace=False) for _ in range(5)])
    models, owner = solver(xa, xb, samples)
    assert models.shape[0] >= 5
    for k in range(5):
        cand = models[owner == k]
        # bearing up to the pi ambiguity of E (cheirality decides later)
        errs = [max(min(_angle_err(b, bearing), _angle_err(b + math.pi, bearing)), _angle_err(d, dtheta))
                for b, d in cand]
        assert min(errs) < EXACT_RAD, (k, cand, bearing, dtheta)


def test_closed_2pt_solver_gives_the_svd_solvers_models(camera):
    """The closed-form 2-point solver returns the same candidate set as the SVD one on noisy samples."""
    rng = np.random.default_rng(5)
    ra, rb, *_ = two_views(rng, camera, *POSE_PAIRS[1], n=80, noise_px=1.0)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    samples = np.stack([rng.choice(len(xa), 2, replace=False) for _ in range(100)])
    m1, o1 = solve_2pt_minimal(xa, xb, samples)
    m2, o2 = solve_2pt_closed(xa, xb, samples)
    assert m1.shape[0] == m2.shape[0] and m1.shape[0] >= 150

    def canon(m):  # the (bearing + pi) twin is the same essential matrix
        return np.stack([np.mod(m[:, 0], math.pi), np.mod(m[:, 1], 2 * math.pi)], axis=1)

    c1, c2 = canon(m1), canon(m2)
    for i in range(m1.shape[0]):
        d = np.abs(c2[o2 == o1[i]] - c1[i])
        d = np.minimum(d, np.array([math.pi, 2 * math.pi]) - d)
        assert d.sum(axis=1).min() < EXACT_RAD


def test_sampson_data_equals_elementwise_formulas(camera):
    rng = np.random.default_rng(6)
    ra, rb, *_ = two_views(rng, camera, *POSE_PAIRS[2], n=60, noise_px=1.0)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    models = rng.uniform(-math.pi, math.pi, (7, 2))
    data = SampsonData(xa, xb)
    ref = sampson_sq(models, xa, xb)
    np.testing.assert_allclose(data.sq(models), ref, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(data.sq(models, np.arange(10, 20)), ref[:, 10:20], rtol=1e-9, atol=1e-18)
    b, d = models[0]
    np.testing.assert_allclose(data.residuals(b, d), sampson_residuals(models[:1], xa, xb)[0], atol=1e-14)
    X = data.residuals_jacobian_gn(b, d)
    r, J = sampson_and_jacobian_gn(b, d, xa, xb)
    np.testing.assert_allclose(X[:, 0], r, atol=1e-14)
    np.testing.assert_allclose(X[:, 1:], J, atol=1e-12)


def test_sampson_jacobian_matches_numerical(camera):
    rng = np.random.default_rng(3)
    ra, rb, *_ = two_views(rng, camera, *POSE_PAIRS[1], n=40, noise_px=1.0)
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    b, d = 0.5, 0.3
    r, J = sampson_and_jacobian(b, d, xa, xb)
    np.testing.assert_allclose(r, sampson_residuals(np.array([[b, d]]), xa, xb)[0], atol=1e-15)
    eps = 1e-6
    Jn = np.stack([
        (sampson_residuals(np.array([[b + eps, d]]), xa, xb)[0]
         - sampson_residuals(np.array([[b - eps, d]]), xa, xb)[0]) / (2 * eps),
        (sampson_residuals(np.array([[b, d + eps]]), xa, xb)[0]
         - sampson_residuals(np.array([[b, d - eps]]), xa, xb)[0]) / (2 * eps),
    ], axis=1)
    np.testing.assert_allclose(J, Jn, atol=JACOBIAN_ATOL)


def test_triangulated_depths_positive_for_truth_and_negative_for_flipped(camera):
    rng = np.random.default_rng(4)
    ra, rb, _, _, (bearing, dtheta) = two_views(rng, camera, *POSE_PAIRS[1], n=60)
    la, lb = triangulate_depths(bearing, dtheta, ra, rb)
    assert np.all(la > 0) and np.all(lb > 0)
    la, lb = triangulate_depths(bearing + math.pi, dtheta, ra, rb)
    assert np.all(la < 0) and np.all(lb < 0)


def test_single_wall_has_two_planar_solutions(camera):
    """A vertical plane under planar motion: the homography decomposes into the true pose and one other."""
    rng = np.random.default_rng(5)
    wTa, wTb = (4.0, 3.0, -math.pi / 2), (4.4, 2.2, -math.pi / 2 + 0.3)
    pts = wall_points(rng, 3000)
    pts = pts[pts[:, 1] == 0.0]  # the wall y = 0 only
    pa, va = camera.project_world(pts, wTa)
    pb, vb = camera.project_world(pts, wTb)
    ok = va & vb
    xa, xb = normalise_rays(camera.pixels_to_ideal_rays(pa[ok])), normalise_rays(camera.pixels_to_ideal_rays(pb[ok]))
    H, err = fit_planar_homography(xa, xb)
    assert err.max() < 1e-9
    bearing, dtheta = true_planar_pose(camera, wTa, wTb)
    poses = homography_planar_poses(H)
    assert len(poses) == 2
    assert any(min(_angle_err(b, bearing), _angle_err(b + math.pi, bearing)) < 1e-7 and _angle_err(d, dtheta) < 1e-7
               for b, d in poses)
    for b, d in poses:  # both explain every correspondence exactly
        assert np.abs(sampson_residuals(np.array([[b, d]]), xa, xb)).max() < 1e-9
