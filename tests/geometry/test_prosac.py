"""PROSAC / RANSAC are generic: a 2-D line-fitting problem, termination, quality order, degenerate data."""

import numpy as np
import pytest

from frontend.geometry.prosac import CallableProblem, SacConfig, Sampler, run_sac

LINE_TOL = 1e-9


def _line_problem(pts):
    def solve(samples):
        p, q = pts[samples[:, 0]], pts[samples[:, 1]]
        d = q - p
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        norm = np.linalg.norm(n, axis=1)
        ok = norm > 1e-12
        n = n[ok] / norm[ok, None]
        c = -(n * p[ok]).sum(axis=1)
        return np.concatenate([n, c[:, None]], axis=1), np.nonzero(ok)[0]

    def residuals_sq(models, idx=None):
        x = pts if idx is None else pts[idx]
        r = x @ models[:, :2].T + models[:, 2]
        return (r * r).T

    return CallableProblem(2, len(pts), solve, residuals_sq)


def _data(rng, n_in=100, n_out=300, noise=0.0):
    t = rng.uniform(-1, 1, n_in)
    inl = (np.stack([t, 0.5 * t + 0.2], axis=1) + rng.normal(0, noise, (n_in, 2)) if noise
           else np.stack([t, 0.5 * t + 0.2], axis=1))
    out = rng.uniform(-1, 1, (n_out, 2))
    return inl, out


@pytest.mark.parametrize("sampler", [Sampler.PROSAC, Sampler.RANSAC])
def test_finds_the_line_among_75_percent_outliers(sampler):
    rng = np.random.default_rng(50)
    inl, out = _data(rng)
    pts = np.concatenate([inl, out])
    perm = rng.permutation(len(pts))
    res = run_sac(_line_problem(pts[perm]), SacConfig(threshold=1e-6, sampler=sampler, max_iterations=5000))
    n = res.model[:2]
    assert abs(n @ [1.0, 0.5]) < LINE_TOL * 10 or abs(abs(n[1]) - 2 / np.sqrt(5)) < 1e-6
    truth = perm < len(inl)
    assert res.num_inliers >= len(inl) and np.all(res.inlier_mask[truth])
    assert res.iterations < 5000  # adaptive termination, not the cap


def test_prosac_uses_the_quality_order():
    """With correct matches first, the paper's PROSAC stops after a handful of samples (n* small);
    with our full-set guard it still needs fewer than RANSAC (guard confidence 0.95 < 0.999)."""
    rng = np.random.default_rng(51)
    inl, out = _data(rng, n_in=60, n_out=540)
    pts = np.concatenate([inl, out])  # best-first: the inliers lead
    paper = run_sac(_line_problem(pts), SacConfig(threshold=1e-6, sampler=Sampler.PROSAC, max_iterations=20000,
                                                  full_set_confidence=0.0))
    pro = run_sac(_line_problem(pts), SacConfig(threshold=1e-6, sampler=Sampler.PROSAC, max_iterations=20000))
    ran = run_sac(_line_problem(pts), SacConfig(threshold=1e-6, sampler=Sampler.RANSAC, max_iterations=20000))
    assert paper.num_inliers == pro.num_inliers == ran.num_inliers == 60
    assert paper.iterations <= 16 and paper.subset_size <= 60
    assert paper.iterations < pro.iterations < ran.iterations


def test_too_few_data_and_degenerate_samples():
    res = run_sac(_line_problem(np.zeros((1, 2))), SacConfig(threshold=1e-3))
    assert res.model is None and "too few data" in res.reason
    res = run_sac(_line_problem(np.zeros((10, 2))), SacConfig(threshold=1e-3, max_iterations=50))
    assert res.model is None and "no valid hypothesis" in res.reason
