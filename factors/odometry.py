"""The thesis' motion model (seed slide 32): rotate beta, then travel d.

Start pose P = (x, y, theta). The robot turns by beta to the heading
alpha = theta + beta and travels d along it:

    x' = x + d cos(alpha),  y' = y + d sin(alpha),  theta' = alpha.

In the start body frame this is the relative pose (d cos beta, d sin beta, beta).
The step's noise is M = diag(sigma_d^2, sigma_beta^2) over (d, beta); it maps
to pose space through V = d f / d(d, beta) and the previous pose uncertainty
through G = d f / d P, so the EKF propagates Sigma' = G Sigma G^T + V M V^T.

V M V^T has rank 2 (a planar robot cannot slip sideways in this model), so a
tiny floor keeps the 3x3 covariance positive definite for GTSAM.

Covariances are given in two frames, because GTSAM and the EKF differ:
- `relative_covariance`: over the coordinates (dx, dy, dtheta) of the relative
  pose in the start frame (what the slide writes);
- `tangent_covariance`: over GTSAM's local coordinates at the measured
  relative pose m (actual = m * Expmap(xi)), which is what a
  `BetweenFactorPose2` noise model means. To first order
  xi = blockdiag(R(beta)^T, 1) (dx, dy, dtheta).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.measurements import check_finite, check_sigma
from visnav.se2 import wrap_angle

DEFAULT_FLOOR_SIGMA_M = 1e-3
DEFAULT_FLOOR_SIGMA_RAD = 1e-4


@dataclass(frozen=True)
class OdometryModel:
    """Covariance floor added to V M V^T (standard deviations, metres and radians)."""

    floor_sigma_m: float = DEFAULT_FLOOR_SIGMA_M
    floor_sigma_rad: float = DEFAULT_FLOOR_SIGMA_RAD

    def __post_init__(self) -> None:
        check_sigma("OdometryModel.floor_sigma_m", self.floor_sigma_m)
        check_sigma("OdometryModel.floor_sigma_rad", self.floor_sigma_rad)

    @property
    def floor(self) -> np.ndarray:
        return np.diag([self.floor_sigma_m**2, self.floor_sigma_m**2, self.floor_sigma_rad**2])


def relative_pose(beta_rad: float, dist_m: float) -> gtsam.Pose2:
    """bTb' of one step, in the start body frame: (d cos beta, d sin beta, beta)."""
    return gtsam.Pose2(dist_m * math.cos(beta_rad), dist_m * math.sin(beta_rad), beta_rad)


def step_covariance_M(sigma_beta_rad: float, sigma_dist_m: float) -> np.ndarray:
    """(2, 2) M = diag(sigma_d^2, sigma_beta^2), ordered (d, beta) as on slide 32."""
    return np.diag([sigma_dist_m**2, sigma_beta_rad**2])


def relative_jacobian_V(beta_rad: float, dist_m: float) -> np.ndarray:
    """(3, 2) d(dx, dy, dtheta)/d(d, beta) of the relative pose in the start frame."""
    c, s = math.cos(beta_rad), math.sin(beta_rad)
    return np.array([[c, -dist_m * s], [s, dist_m * c], [0.0, 1.0]])


def relative_covariance(
    beta_rad: float, dist_m: float, sigma_beta_rad: float, sigma_dist_m: float, model: OdometryModel = OdometryModel()
) -> np.ndarray:
    """(3, 3) covariance of (dx, dy, dtheta) in the start frame: V M V^T + floor (slide 32)."""
    V = relative_jacobian_V(beta_rad, dist_m)
    return V @ step_covariance_M(sigma_beta_rad, sigma_dist_m) @ V.T + model.floor


def tangent_covariance(
    beta_rad: float, dist_m: float, sigma_beta_rad: float, sigma_dist_m: float, model: OdometryModel = OdometryModel()
) -> np.ndarray:
    """(3, 3) covariance in GTSAM's local coordinates at the measured step (BetweenFactorPose2 noise).

    A V = [[1, 0], [0, d], [0, 1]] with A = blockdiag(R(beta)^T, 1), so the
    forward error is sigma_d and the lateral error d * sigma_beta, fully
    correlated with the heading error.
    """
    AV = np.array([[1.0, 0.0], [0.0, dist_m], [0.0, 1.0]])
    return AV @ step_covariance_M(sigma_beta_rad, sigma_dist_m) @ AV.T + model.floor


def propagate(pose_xyt: np.ndarray, beta_rad: float, dist_m: float) -> np.ndarray:
    """(3,) pose after the step, world frame: f(P, d, beta) of slide 32."""
    x, y, th = (float(v) for v in pose_xyt)
    alpha = th + beta_rad
    return np.array([x + dist_m * math.cos(alpha), y + dist_m * math.sin(alpha), wrap_angle(alpha)])


def jacobians_G_V(theta_rad: float, beta_rad: float, dist_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(G (3, 3) = df/dP, V (3, 2) = df/d(d, beta)) of the world-frame step from heading `theta_rad`."""
    alpha = theta_rad + beta_rad
    c, s = math.cos(alpha), math.sin(alpha)
    G = np.array([[1.0, 0.0, -dist_m * s], [0.0, 1.0, dist_m * c], [0.0, 0.0, 1.0]])
    V = np.array([[c, -dist_m * s], [s, dist_m * c], [0.0, 1.0]])
    return G, V


def check_step(beta_rad: float, dist_m: float, sigma_beta_rad: float, sigma_dist_m: float) -> None:
    """Raise MeasurementError for a step GTSAM must not see."""
    check_finite("odometry beta_rad", beta_rad)
    check_finite("odometry dist_m", dist_m)
    check_sigma("odometry sigma_beta_rad", sigma_beta_rad)
    check_sigma("odometry sigma_dist_m", sigma_dist_m)
