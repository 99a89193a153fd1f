"""`arrival_jump_sigmas`: how far a homing's implied robot pose lies from the estimate, in sigmas."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.mission.arrivals import arrival_jump_sigmas
from visnav import se2


def test_a_homing_that_agrees_with_the_estimate_jumps_zero_and_an_offset_counts_in_sigmas():
    node = (np.array([2.0, 1.0, 0.5]), np.diag([1e-4, 1e-4, 1e-6]))
    residual = np.array([0.3, -0.1, 0.2])  # the node's pose in the robot's final body frame
    robot = se2.compose(node[0], se2.inverse(residual))
    cov_r = np.diag([2e-4, 2e-4, 1e-6])
    res_cov = np.diag([1e-4, 1e-4, 1e-6])
    assert arrival_jump_sigmas((robot, cov_r), node, residual, res_cov) == pytest.approx(0.0, abs=1e-9)
    # x variances of node, robot and residual (isotropic in x, y: turned into the world frame, the same)
    sigma_x = math.sqrt(1e-4 + 2e-4 + 1e-4)
    off = robot + np.array([3.0 * sigma_x, 0.0, 0.0])
    assert arrival_jump_sigmas((off, cov_r), node, residual, res_cov) == pytest.approx(3.0, rel=1e-6)
    off = robot + np.array([0.0, 0.0, 3.0 * math.sqrt(3e-6)])  # heading alone
    assert arrival_jump_sigmas((off, cov_r), node, residual, res_cov) == pytest.approx(3.0, rel=1e-6)


def test_without_an_estimate_or_with_a_nan_covariance_there_is_no_jump():
    node = (np.zeros(3), np.eye(3) * 1e-4)
    assert arrival_jump_sigmas(None, node, np.zeros(3), np.eye(3)) is None
    assert arrival_jump_sigmas(node, None, np.zeros(3), np.eye(3)) is None
    assert arrival_jump_sigmas(node, node, np.zeros(3), np.full((3, 3), np.nan)) is None
