"""Cramer-Rao lower bound on the planar relative pose (bearing, dtheta).

With isotropic Gaussian noise of standard deviation sigma on the image
coordinates of both views, and the 3-D points as nuisance parameters, the
Fisher information of the motion parameters from the epipolar constraints is
(Kanatani's KCR bound; Hartley & Zisserman sec. 5.2 for the first-order
geometric error)
    I = (1 / sigma^2) * sum_i  g_i g_i^T,
where g_i is the gradient of the Sampson error of correspondence i with
respect to (bearing, dtheta), evaluated at the true motion on the true
(noise-free) correspondences. The bound is cov >= I^-1.
"""

from __future__ import annotations

import math

import numpy as np

from visnav.se2 import wrap_angle

from .planar_essential import normalise_rays, sampson_and_jacobian


def planar_crlb(bearing_rad: float, dtheta_rad: float, rays_a: np.ndarray, rays_b: np.ndarray,
                sigma_px: float, focal_px: float) -> np.ndarray:
    """(2, 2) lower bound on the covariance of (bearing_rad, dtheta_rad).

    Args:
        bearing_rad, dtheta_rad: the true motion.
        rays_a, rays_b: (N, 3) ideal-frame rays of the inlier correspondences (ideally noise-free).
        sigma_px: pixel noise standard deviation per coordinate; focal_px converts it to normalised units.
    Raises:
        ValueError: fewer than 2 correspondences or non-positive noise.
    """
    if rays_a.shape[0] < 2:
        raise ValueError(f"the bound needs at least 2 correspondences, got {rays_a.shape[0]}")
    if not (sigma_px > 0 and focal_px > 0):
        raise ValueError(f"sigma_px and focal_px must be > 0, got {sigma_px}, {focal_px}")
    _, J = sampson_and_jacobian(bearing_rad, dtheta_rad, normalise_rays(rays_a), normalise_rays(rays_b))
    sigma = sigma_px / focal_px
    info = (J.T @ J) / (sigma * sigma)
    return np.linalg.pinv(info)


def normalised_error_sq(err: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance e^T C^-1 e of a (2,) error (wrapped angles) under covariance C."""
    e = np.array([wrap_angle(float(err[0])), wrap_angle(float(err[1]))])
    return float(e @ np.linalg.solve(cov, e))


MEDIAN_CHI2_2DOF = 2.0 * math.log(2.0)  # median of a chi-square with 2 degrees of freedom (1.386)


def efficiency_ratio(d2: np.ndarray) -> float:
    """Robust ratio of actual error to the bound from squared Mahalanobis distances (1.0 = efficient).

    If errors are k times the bound, d2 ~ k^2 chi2(2) and median(d2) = k^2 * 1.386.
    """
    d2 = np.asarray(d2, dtype=float)
    d2 = d2[np.isfinite(d2)]
    if d2.size == 0:
        return math.nan
    return math.sqrt(float(np.median(d2)) / MEDIAN_CHI2_2DOF)
