"""Odometry model (seed slide 32): Jacobians vs finite differences, covariance vs Monte Carlo."""

import math

import gtsam
import numpy as np
import pytest

from factors import odometry

FD_STEP = 1e-6
JACOBIAN_ATOL = 1e-6
MC_SAMPLES = 40000
MC_SIGMAS = 5.0  # allowed deviation of a sample covariance entry, in its standard errors
MC_MODEL_RTOL = 0.02  # second-order (linearisation) effects allowed on top


def assert_cov_close(sample: np.ndarray, model: np.ndarray, n: int) -> None:
    """Entry-wise: |S_ij - C_ij| <= k * sqrt((C_ii C_jj + C_ij^2) / n) + rtol |C_ij| (standard error of S_ij)."""
    d = np.sqrt(np.diag(model))
    se = np.sqrt((np.outer(d, d) ** 2 + model**2) / n)
    bound = MC_SIGMAS * se + MC_MODEL_RTOL * np.abs(model)
    assert np.all(np.abs(sample - model) <= bound), f"sample\n{sample}\nmodel\n{model}\nbound\n{bound}"


def test_relative_pose_is_rotate_then_travel():
    p = odometry.relative_pose(0.5, 2.0)
    np.testing.assert_allclose([p.x(), p.y(), p.theta()], [2 * math.cos(0.5), 2 * math.sin(0.5), 0.5])
    world = odometry.propagate(np.array([1.0, 2.0, 0.3]), 0.5, 2.0)
    expected = gtsam.Pose2(1.0, 2.0, 0.3).compose(p)
    np.testing.assert_allclose(world, [expected.x(), expected.y(), expected.theta()], atol=1e-12)


@pytest.mark.parametrize("theta,beta,d", [(0.3, 0.5, 1.2), (-2.0, -1.0, 0.4), (3.0, 0.0, 0.0)])
def test_G_and_V_match_finite_differences(theta, beta, d):
    P = np.array([0.4, -0.2, theta])
    G, V = odometry.jacobians_G_V(theta, beta, d)
    f = lambda p, dd, bb: odometry.propagate(p, bb, dd)  # noqa: E731
    G_fd = np.zeros((3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = FD_STEP
        G_fd[:, i] = (f(P + e, d, beta) - f(P - e, d, beta)) / (2 * FD_STEP)
    V_fd = np.column_stack([
        (f(P, d + FD_STEP, beta) - f(P, d - FD_STEP, beta)) / (2 * FD_STEP),
        (f(P, d, beta + FD_STEP) - f(P, d, beta - FD_STEP)) / (2 * FD_STEP),
    ])
    np.testing.assert_allclose(G, G_fd, atol=JACOBIAN_ATOL)
    np.testing.assert_allclose(V, V_fd, atol=JACOBIAN_ATOL)
    Vrel = odometry.relative_jacobian_V(beta, d)
    g = lambda dd, bb: np.array(odometry.propagate(np.zeros(3), bb, dd))  # noqa: E731
    Vrel_fd = np.column_stack([(g(d + FD_STEP, beta) - g(d - FD_STEP, beta)) / (2 * FD_STEP),
                               (g(d, beta + FD_STEP) - g(d, beta - FD_STEP)) / (2 * FD_STEP)])
    np.testing.assert_allclose(Vrel, Vrel_fd, atol=JACOBIAN_ATOL)


@pytest.mark.parametrize("beta,d,sb,sd", [(0.6, 1.0, 0.02, 0.03), (-1.5, 0.5, 0.04, 0.01)])
def test_covariance_matches_monte_carlo(beta, d, sb, sd):
    rng = np.random.default_rng(3)
    model = odometry.OdometryModel(floor_sigma_m=1e-6, floor_sigma_rad=1e-7)
    b = beta + rng.normal(0, sb, MC_SAMPLES)
    dd = d + rng.normal(0, sd, MC_SAMPLES)
    coords = np.column_stack([dd * np.cos(b), dd * np.sin(b), b])
    assert_cov_close(np.cov(coords.T), odometry.relative_covariance(beta, d, sb, sd, model), MC_SAMPLES)
    m = odometry.relative_pose(beta, d)
    xi = np.array([gtsam.Pose2.Logmap(m.between(gtsam.Pose2(*c))) for c in coords])
    assert_cov_close(np.cov(xi.T), odometry.tangent_covariance(beta, d, sb, sd, model), MC_SAMPLES)


def test_floor_keeps_pure_rotation_positive_definite():
    cov = odometry.tangent_covariance(0.7, 0.0, 0.02, 0.001)
    assert np.linalg.eigvalsh(cov).min() >= odometry.DEFAULT_FLOOR_SIGMA_RAD**2 * 0.99
