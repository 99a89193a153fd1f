"""Nonlinear refinement of the planar pose over its two unknowns (seed slide 15).

The thesis refines the linear solution "with two unknowns: t_x/t_z and theta";
here the unknowns are (bearing_rad, dtheta_rad) (the direction angle is
bearing up to a sign/offset) and the cost is the Sampson error of the planar
essential matrix, summed over the inliers, minimised by Levenberg-Marquardt
with the analytic Jacobian (`planar_essential.sampson_and_jacobian`).

The covariance is the Gauss-Newton one, sigma^2 (J^T J)^-1, where sigma is the
noise of the (normalised) image coordinates estimated from the residuals
(sum r^2 / (n - 2)); the Sampson error of an exact model has the variance of
the pixel noise, so this is also the Cramer-Rao bound at the estimate (`crlb.py`).
For a pure rotation the bearing is unobservable: `refine_rotation_only` fits
dtheta alone to the de-rotated rays.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from visnav.se2 import wrap_angle

from .planar_essential import SampsonData, rot_y

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefineResult:
    """Refined (bearing_rad, dtheta_rad); residuals (N,) normalised units; JtJ (2, 2) at the optimum."""

    bearing_rad: float
    dtheta_rad: float
    residuals: np.ndarray
    JtJ: np.ndarray
    iterations: int
    converged: bool


def refine_planar(bearing_rad: float, dtheta_rad: float, xa: np.ndarray | None, xb: np.ndarray | None, *,
                  max_iterations: int = 15, step_tol_rad: float = 1e-6, small_step_rad: float = 1e-5,
                  data: SampsonData | None = None, exact_jacobian: bool = True) -> RefineResult:
    """Damped Gauss-Newton (Levenberg-Marquardt) on the Sampson errors of (N, 2) normalised correspondences.

    A step that does not lower the cost is retried with more damping (at most
    6 times) unless it is below `small_step_rad` (then the current estimate is
    kept: retries cost evaluations and move it by less than that); iteration
    stops when the step is below `step_tol_rad` (that last step is applied unevaluated). The Jacobian
    is the exact one of the Sampson residuals (`SampsonData.residuals_jacobian`), so the fixed point is
    the minimum of the Sampson cost; exact_jacobian=False holds the Sampson weight fixed
    (`residuals_jacobian_gn`, iteratively reweighted algebraic error: a different fixed point, measured
    1.31 x the CRLB against 1.11 x). `data`: the precomputed `SampsonData` of (xa, xb) (then xa, xb
    are not used).
    """
    if data is None:
        data = SampsonData(xa, xb)
    jac = data.residuals_jacobian if exact_jacobian else data.residuals_jacobian_gn
    b, d = float(bearing_rad), float(dtheta_rad)
    X = jac(b, d)
    G = X.T @ X  # [[cost, g^T], [g, J^T J]]
    cost = float(G[0, 0])
    lam = 1e-8
    it = 0
    converged = False
    for it in range(1, max_iterations + 1):  # noqa: B007  (it: the iteration count returned)
        g0, g1 = float(G[1, 0]), float(G[2, 0])
        H00, H01, H11 = float(G[1, 1]), float(G[1, 2]), float(G[2, 2])
        accepted = False
        for _ in range(6):
            h00, h11 = H00 * (1 + lam), H11 * (1 + lam)
            det = h00 * h11 - H01 * H01
            if not det > 0:
                lam = max(lam * 100.0, 1e-6)
                continue
            db = -(h11 * g0 - H01 * g1) / det
            dd = -(h00 * g1 - H01 * g0) / det
            step = max(abs(db), abs(dd))
            if step < step_tol_rad:
                # quadratic convergence: apply the last (tiny) step without another evaluation
                b, d = b + db, d + dd
                converged = True
                break
            X2 = jac(b + db, d + dd)
            G2 = X2.T @ X2
            c2 = float(G2[0, 0])
            if c2 <= cost * (1.0 + 1e-12):
                b, d, X, G, cost = b + db, d + dd, X2, G2, c2
                lam = max(lam * 0.1, 1e-12)
                accepted = True
                break
            if step < small_step_rad:
                # a tiny step that does not lower the cost: at the minimum to well below the noise
                # (more damping would only shrink it further); stop without retrying
                break
            lam = max(lam * 100.0, 1e-6)
        if converged or not accepted:
            converged = True
            break
    return RefineResult(float(wrap_angle(b)), float(wrap_angle(d)), X[:, 0].copy(), G[1:, 1:].copy(), it, converged)


def refine_rotation_only(dtheta_rad: float, rays_a: np.ndarray, rays_b: np.ndarray, *,
                         max_iterations: int = 10) -> tuple[float, np.ndarray, float]:
    """Fit dtheta of a pure rotation: x_b ~ Ry(dtheta) x_a. Returns (dtheta, residuals (2N,), information J^T J).

    Residuals are differences of normalised image coordinates of image b.
    """
    d = float(dtheta_rad)
    info = 0.0
    r = np.zeros(2 * rays_a.shape[0])
    for _ in range(max_iterations):
        R = rot_y(d)
        p = rays_a @ R.T
        dR = np.array([[-math.sin(d), 0.0, math.cos(d)], [0.0, 0.0, 0.0], [-math.cos(d), 0.0, -math.sin(d)]])
        dp = rays_a @ dR.T
        z = p[:, 2]
        proj = p[:, :2] / z[:, None]
        dproj = (dp[:, :2] * z[:, None] - p[:, :2] * dp[:, 2:3]) / (z * z)[:, None]
        obs = rays_b[:, :2] / rays_b[:, 2:3]
        r = (proj - obs).ravel()
        J = dproj.ravel()
        info = float(J @ J)
        if info <= 0.0:
            break
        step = -float(J @ r) / info
        d += step
        if abs(step) < 1e-14:
            break
    return float(wrap_angle(d)), r, info


def rotation_only_errors(dtheta_rad: float, rays_a: np.ndarray, rays_b: np.ndarray) -> np.ndarray:
    """(N,) distance in normalised coordinates of image b between x_b and Ry(dtheta) x_a (inf behind the camera)."""
    p = rays_a @ rot_y(float(dtheta_rad)).T
    out = np.full(rays_a.shape[0], np.inf)
    ok = p[:, 2] > 1e-9
    out[ok] = np.hypot(*(p[ok, :2] / p[ok, 2:3] - rays_b[ok, :2] / rays_b[ok, 2:3]).T)
    return out


def covariance_from_fit(JtJ: np.ndarray, residuals: np.ndarray, num_params: int, min_sigma: float
                        ) -> tuple[np.ndarray, float]:
    """(cov (P, P), sigma) with sigma^2 = max(sum r^2 / (n - P), min_sigma^2) and cov = sigma^2 (J^T J)^-1."""
    n = residuals.shape[0]
    dof = max(n - num_params, 1)
    sigma = max(math.sqrt(float(residuals @ residuals) / dof), float(min_sigma))
    if JtJ.shape == (2, 2):
        a, b, d = float(JtJ[0, 0]), float(JtJ[0, 1]), float(JtJ[1, 1])
        det = a * d - b * b
        if det > 1e-12 * max(a * d, 1e-300):  # well-conditioned: closed-form inverse (pinv = inverse)
            s2 = sigma * sigma / det
            return np.array([[d * s2, -b * s2], [-b * s2, a * s2]]), sigma
    cov = sigma * sigma * np.linalg.pinv(JtJ)
    return cov, sigma
