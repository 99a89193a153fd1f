"""Factors built from measurements: Jacobians vs numerical derivatives, bearing/heading information split."""

import math

import gtsam
import numpy as np
import pytest

from factors.factor_builder import FactorConfig, RobustKind, build_factors, split_bearing_heading_information
from factors.keys import from_gtsam, to_gtsam
from factors.measurements import (
    REFERENCE,
    NodeKey,
    OdometryStep,
    PoseCoincidence,
    PosePrior,
    Range,
    RelativePose,
    robot,
    target,
)

FD_STEP = 1e-6
JACOBIAN_ATOL = 1e-5
INFO_RTOL = 1e-6

A, B = robot(3), target(1)
VALUES = {A: gtsam.Pose2(0.3, -0.4, 0.7), B: gtsam.Pose2(2.1, 0.9, -0.4)}
GAUSS = FactorConfig(robust=RobustKind.NONE)


def _values() -> gtsam.Values:
    v = gtsam.Values()
    for k, p in VALUES.items():
        v.insert(to_gtsam(k), p)
    return v


def _central_difference(fn, values: gtsam.Values, key: int) -> np.ndarray:
    """d fn(values) / d tangent of `key`, central differences through Pose2.retract."""
    cols = []
    for i in range(3):
        d = np.zeros(3)
        d[i] = FD_STEP
        vp, vm = gtsam.Values(values), gtsam.Values(values)
        vp.update(key, values.atPose2(key).retract(d))
        vm.update(key, values.atPose2(key).retract(-d))
        cols.append((np.asarray(fn(vp)) - np.asarray(fn(vm))) / (2 * FD_STEP))
    return np.column_stack(cols)


def _numerical_jacobian(factor, values: gtsam.Values, key: int) -> np.ndarray:
    """d whitened error / d tangent of `key`."""
    return _central_difference(factor.whitenedError, values, key)


MEASUREMENTS = [
    OdometryStep(A, B, 0.4, 1.1, 0.03, 0.05),
    RelativePose(A, B, 0.55, -1.0, 0.02, 0.01, correlation=0.3),
    RelativePose(A, B, 0.55, -1.0, 0.02, 0.01, correlation=-0.6),
    RelativePose(A, B, 0.55, -1.0, 0.02, 0.01, bearing_valid=False),
    Range(A, B, 2.2, 0.1),
    PoseCoincidence(A, B, 0.05, -0.02, 0.01, np.diag([4e-4, 4e-4, 1e-4])),
    PosePrior(REFERENCE, 0.1, 0.2, 0.3, np.diag([1e-2, 2e-2, 3e-3])),
]


@pytest.mark.parametrize("m", MEASUREMENTS, ids=lambda m: type(m).__name__)
def test_jacobians_match_numerical_derivatives(m):
    values = _values()
    values.insert(to_gtsam(REFERENCE), gtsam.Pose2(0.0, 0.1, 0.2))
    for factor in build_factors(m, GAUSS):
        lin = factor.linearize(values)
        A_all, _ = lin.jacobian()
        col = 0
        for key in factor.keys():
            num = _numerical_jacobian(factor, values, key)
            np.testing.assert_allclose(A_all[:, col:col + 3], num, atol=JACOBIAN_ATOL,
                                       err_msg=f"{type(m).__name__} factor on {from_gtsam(key)}")
            col += 3


def _bearing_heading(values: gtsam.Values) -> np.ndarray:
    pa, pb = values.atPose2(to_gtsam(A)), values.atPose2(to_gtsam(B))
    rel = pa.between(pb)
    return np.array([math.atan2(rel.y(), rel.x()), rel.theta()])


@pytest.mark.parametrize("rho", [0.0, 0.3, 0.45])
def test_bearing_heading_factors_carry_the_joint_information(rho):
    """Sum of J^T J of the three factors == H^T C^-1 H, H = d(bearing, dtheta)/d(tangents): correlation kept."""
    m = RelativePose(A, B, 0.5, -1.0, 0.02, 0.01, correlation=rho)
    values = _values()
    keys = [to_gtsam(A), to_gtsam(B)]
    info = np.zeros((6, 6))
    for f in build_factors(m, GAUSS):
        lin = f.linearize(values)
        Aj, _ = lin.jacobian()
        full = np.zeros((Aj.shape[0], 6))
        for j, k in enumerate(f.keys()):
            full[:, 3 * keys.index(k):3 * keys.index(k) + 3] = Aj[:, 3 * j:3 * j + 3]
        info += full.T @ full
    H = np.hstack([_central_difference(_bearing_heading, values, k) for k in keys])
    expected = H.T @ np.linalg.inv(m.covariance) @ H
    np.testing.assert_allclose(info, expected, rtol=INFO_RTOL, atol=1e-3)


@pytest.mark.parametrize("rho", [-0.9, -0.3, 0.8, 0.97])
def test_uncorrelatable_split_is_conservative(rho):
    sb, st = 0.02, 0.01
    C = np.array([[sb * sb, rho * sb * st], [rho * sb * st, st * st]])
    w1, w2, w3 = split_bearing_heading_information(C)
    approx = np.array([[w1 + w2, -w2], [-w2, w2 + w3]])
    assert np.linalg.eigvalsh(np.linalg.inv(C) - approx).min() > -1e-6 * np.linalg.norm(approx)
    assert np.linalg.det(approx) > 0  # still informative on both components


def test_vision_factors_are_robust_odometry_is_not():
    rp = build_factors(RelativePose(A, B, 0.5, -1.0, 0.02, 0.01), FactorConfig())
    assert all(isinstance(f.noiseModel(), gtsam.noiseModel.Robust) for f in rp)
    odo = build_factors(OdometryStep(A, B, 0.4, 1.1, 0.03, 0.05), FactorConfig())
    assert not isinstance(odo[0].noiseModel(), gtsam.noiseModel.Robust)


def test_keys_round_trip():
    for k in (robot(0), robot(98765), REFERENCE, target(7)):
        assert from_gtsam(to_gtsam(k)) == k
    assert isinstance(from_gtsam(to_gtsam(target(2))), NodeKey)
