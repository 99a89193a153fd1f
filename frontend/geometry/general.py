"""General (5-point) relative pose as the fallback when the planar model does not hold.

PoseLib's `estimate_relative_pose` (5-point minimal solver in LO-RANSAC plus
bundle refinement) on the same rays, reduced to the planar quantities the
product consumes: dtheta = angle of the rotation about the vertical closest
to R, bearing = direction of the other centre projected on the floor plane
(`planar_essential.Rt_to_planar`). Its covariance comes from our own
Gauss-Newton on the Sampson errors of the general E over the 5 degrees of
freedom (rotation 3, translation direction 2), propagated through the
reduction by a numerical Jacobian.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from visnav.se2 import angle_diff

from .planar_essential import Rt_to_planar

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GeneralFit:
    """A general relative pose X_b = R X_a + t (ideal frames, |t| = 1) with its planar reduction."""

    valid: bool
    reason: str
    R: np.ndarray
    t: np.ndarray
    inlier_mask: np.ndarray
    num_inliers: int
    bearing_rad: float
    dtheta_rad: float
    cov: np.ndarray          # (2, 2) of (bearing, dtheta)
    noise: float             # normalised-coordinate noise sigma from the residuals
    residuals: np.ndarray    # (N,) Sampson errors of all correspondences, normalised units
    converged: bool = False  # refine_general: the last round re-selected the same inliers


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _expm_so3(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    K = _skew(w)
    if th < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * (K @ K)


def general_sampson(R: np.ndarray, t: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Signed Sampson errors (N,) of E = [t]x R on (N, 2) normalised correspondences."""
    E = _skew(t) @ R
    Ea = xa @ E[:, :2].T + E[:, 2]      # E (xa, 1)
    Eb = xb @ E[:2, :2] + E[2, :2]      # first two entries of E^T (xb, 1)
    num = xb[:, 0] * Ea[:, 0] + xb[:, 1] * Ea[:, 1] + Ea[:, 2]
    den = Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Eb[:, 0] ** 2 + Eb[:, 1] ** 2
    return num / np.sqrt(np.maximum(den, 1e-300))


def _tangent_basis(t: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(t, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(t, u)], axis=1)  # (3, 2)


def _perturb(R: np.ndarray, t: np.ndarray, B: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    R2 = _expm_so3(p[:3]) @ R
    t2 = t + B @ p[3:]
    return R2, t2 / np.linalg.norm(t2)


def _sampson_jacobian(R: np.ndarray, t: np.ndarray, B: np.ndarray, xa: np.ndarray, xb: np.ndarray,
                      eps: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """(residuals (N,), forward-difference Jacobian (N, 5)) of the general Sampson errors at (R, t)."""
    r0 = general_sampson(R, t, xa, xb)
    J = np.empty((r0.shape[0], 5))
    for k in range(5):
        p = np.zeros(5)
        p[k] = eps
        J[:, k] = (general_sampson(*_perturb(R, t, B, p), xa, xb) - r0) / eps
    return r0, J


def general_covariance(R: np.ndarray, t: np.ndarray, xa: np.ndarray, xb: np.ndarray, min_sigma: float,
                       weights: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """(2, 2) covariance of the (bearing, dtheta) reduction of (R, t) from inliers xa, xb; and sigma.

    weights: optional (N,) row weights of a weighted fit (residual i scaled by w_i, as in
    `refine_general_weighted`): sigma of the weighted residuals times (J^T W^2 J)^+.
    """
    B = _tangent_basis(t)
    eps = 1e-7
    r0, J = _sampson_jacobian(R, t, B, xa, xb, eps)
    if weights is not None:
        r0, J = r0 * weights, J * weights[:, None]
    dof = max(r0.shape[0] - 5, 1)
    sigma = max(math.sqrt(float(r0 @ r0) / dof), float(min_sigma))
    cov5 = sigma * sigma * np.linalg.pinv(J.T @ J)
    b0, d0 = Rt_to_planar(R, t)
    G = np.empty((2, 5))
    for k in range(5):
        p = np.zeros(5)
        p[k] = eps
        b1, d1 = Rt_to_planar(*_perturb(R, t, B, p))
        G[0, k] = angle_diff(b1, b0) / eps
        G[1, k] = angle_diff(d1, d0) / eps
    return G @ cov5 @ G.T, sigma


def estimate_general(xa: np.ndarray, xb: np.ndarray, threshold: float, *, focal_px: float, seed: int = 0,
                     min_iterations: int = 100, max_iterations: int = 2000, success_prob: float = 0.9999,
                     initial: tuple[np.ndarray, np.ndarray] | None = None, min_sigma: float = 1e-5,
                     with_covariance: bool = True, trials_mult: float = 3.0) -> GeneralFit:
    """PoseLib 5-point LO-RANSAC on (N, 2) normalised ideal-frame coordinates; threshold in normalised units.

    The points are handed to PoseLib as pixels of a pinhole camera with focal
    `focal_px` and principal point 0, so its pixel threshold matches ours.
    `initial` = (R, t) seeds the LO-RANSAC with a model (ours: the planar/5-DOF
    refined estimate): it then only has to beat it, and a few iterations do
    (measured on the realistic camera: 100 iterations, success 0.99 -> 1.8 ms,
    more accurate than 1000 unseeded iterations). `trials_mult` is PoseLib's
    `dyn_num_trials_mult` (the adaptive iteration count times this; PoseLib's default 3).
    """
    import poselib  # runtime dependency of the fallback only

    n = xa.shape[0]
    empty = np.zeros(n, dtype=bool)
    nan2 = np.full((2, 2), np.nan)
    if n < 5:
        return GeneralFit(False, f"too few matches for the 5-point model ({n} < 5)", np.eye(3), np.zeros(3), empty,
                          0, math.nan, math.nan, nan2, math.nan, np.full(n, np.inf))
    cam = _poselib_camera(focal_px)
    ransac = {"max_epipolar_error": threshold * focal_px, "min_iterations": int(min_iterations),
              "max_iterations": int(max_iterations), "seed": int(seed), "success_prob": float(success_prob),
              "dyn_num_trials_mult": float(trials_mult)}
    init = None
    if initial is not None:
        init = poselib.CameraPose()
        init.R = np.asarray(initial[0], dtype=float)
        init.t = np.asarray(initial[1], dtype=float)
    pose, info = poselib.estimate_relative_pose(xa * focal_px, xb * focal_px, cam, cam, ransac, {}, init)
    R = np.asarray(pose.R, dtype=float)
    t = np.asarray(pose.t, dtype=float)
    tn = float(np.linalg.norm(t))
    if not np.all(np.isfinite(R)) or tn < 1e-12:
        return GeneralFit(False, "5-point estimate failed", np.eye(3), np.zeros(3), empty, 0, math.nan, math.nan,
                          nan2, math.nan, np.full(n, np.inf))
    t = t / tn
    r = general_sampson(R, t, xa, xb)
    mask = np.abs(r) < threshold
    k = int(mask.sum())
    if k < 6:
        return GeneralFit(False, f"too few 5-point inliers ({k} < 6)", R, t, mask, k, math.nan, math.nan, nan2,
                          math.nan, r)
    b, d = Rt_to_planar(R, t)
    if with_covariance:
        cov, sigma = general_covariance(R, t, xa[mask], xb[mask], min_sigma)
    else:
        rin = r[mask]
        cov, sigma = nan2, max(math.sqrt(float(rin @ rin) / max(k - 5, 1)), float(min_sigma))
    return GeneralFit(True, "", R, t, mask, k, b, d, cov, sigma, r)


def _poselib_camera(focal_px: float) -> dict:
    return {"model": "PINHOLE", "width": 2, "height": 2, "params": [focal_px, focal_px, 0.0, 0.0]}


def _unit(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    return t / max(float(np.linalg.norm(t)), 1e-300)


def _bundle_rounds(R0, t0, xa, xb, mask, select_thr: float, opts: dict, focal_px: float, rounds: int):
    """PoseLib's `refine_relative_pose` (loss in `opts`) on the current inliers, alternated with their
    re-selection (|general Sampson| < select_thr over all matches) until they repeat or `rounds` runs.
    Returns (R, t, inlier mask, residuals of all matches, converged)."""
    import poselib

    cam = _poselib_camera(focal_px)
    pose = poselib.CameraPose()
    pose.R = np.asarray(R0, dtype=float)
    pose.t = np.asarray(t0, dtype=float)
    m = mask.copy()
    r = None
    done = False
    for _ in range(max(1, rounds)):
        if m.sum() < 6:
            break
        pose, _ = poselib.refine_relative_pose(xa[m] * focal_px, xb[m] * focal_px, pose, cam, cam, opts)
        r = general_sampson(np.asarray(pose.R, dtype=float), _unit(pose.t), xa, xb)
        new = np.abs(r) < select_thr
        done = np.array_equal(new, m)
        m = new
        if done:
            break
    R, t = np.asarray(pose.R, dtype=float), _unit(pose.t)
    if r is None:
        r = general_sampson(R, t, xa, xb)
    return R, t, m, r, done


def refine_general(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray, mask: np.ndarray,
                   threshold: float, *, focal_px: float, rounds: int = 2, min_sigma: float = 1e-5,
                   with_covariance: bool = False) -> GeneralFit:
    """5-DOF refinement of (R, t) started at a planar estimate (PoseLib bundle, truncated Sampson loss).

    Alternates PoseLib's `refine_relative_pose` on the current inliers with
    re-selection of the inliers (|general Sampson| < threshold) over all
    correspondences. No sampling: it is the cheap "general fit on the same
    matches" that the mismatch test compares with the planar fit.
    """
    opts = {"loss_type": "TRUNCATED", "loss_scale": threshold * focal_px, "max_iterations": 30}
    R, t, m, r, done = _bundle_rounds(R0, t0, xa, xb, mask, threshold, opts, focal_px, rounds)
    fit = fit_from_refinement(R, t, m, r, min_sigma, converged=done)
    if fit.valid and with_covariance:
        fit = replace(fit, cov=general_covariance(R, t, xa[m], xb[m], min_sigma)[0])
    return fit


def refine_general_cauchy(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray, inlier_thr: float,
                          threshold: float, *, focal_px: float, scale: float, rounds: int = 3,
                          min_sigma: float = 1e-5) -> GeneralFit:
    """A final 5-DOF estimate: PoseLib's bundle with a Cauchy loss (its own final refinement in
    `estimate_relative_pose`: loss scale half the inlier threshold), on the matches with |Sampson| <
    `inlier_thr`, re-selected and refined `rounds` times; the returned fit's inliers are those below
    `threshold` (all in normalised units). A soft loss weights the matches near the threshold down
    instead of keeping or dropping them: on the realistic camera it gave the same median rotation
    error as PoseLib where both are right (960 rendered evaluations) where the truncated loss was
    about 25 % worse.
    """
    m0 = np.abs(general_sampson(np.asarray(R0, dtype=float), _unit(t0), xa, xb)) < inlier_thr
    opts = {"loss_type": "CAUCHY", "loss_scale": scale * focal_px}
    R, t, _, r, done = _bundle_rounds(R0, t0, xa, xb, m0, inlier_thr, opts, focal_px, rounds)
    return fit_from_refinement(R, t, np.abs(r) < threshold, r, min_sigma, converged=done)


def refine_general_weighted(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray, weights: np.ndarray,
                            inlier_thr: float, threshold: float, *, scale: float, rounds: int = 3,
                            min_sigma: float = 1e-5, max_iterations: int = 30) -> GeneralFit:
    """`refine_general_cauchy` with per-match weights (numpy reference of the compiled
    `kernels.refine_general_rounds` with weights and a Cauchy loss).

    Minimises sum scale^2 log(1 + (w_i r_i / scale)^2) over 5 DOF (Levenberg-Marquardt on the IRLS
    normal equations, forward-difference Jacobian) on the matches with |w_i r_i| < `inlier_thr`,
    re-selected `rounds` times; the returned fit's inliers have |r_i| < `threshold` and its
    residuals are unweighted. w_i = 1 is the unweighted Cauchy bundle.
    """
    w = np.asarray(weights, dtype=float)
    R, t = np.asarray(R0, dtype=float), _unit(t0)
    s2 = scale * scale

    def cost(R_, t_, m_):
        z2 = (w[m_] * general_sampson(R_, t_, xa[m_], xb[m_])) ** 2
        return float(np.sum(s2 * np.log1p(z2 / s2)))

    m = np.abs(w * general_sampson(R, t, xa, xb)) < inlier_thr
    done = False
    lam = 1e-4
    for _ in range(max(1, rounds)):
        if m.sum() < 6:
            break
        for _it in range(max_iterations):
            B = _tangent_basis(t)
            r, J = _sampson_jacobian(R, t, B, xa[m], xb[m])
            z, Jz = r * w[m], J * w[m][:, None]
            om = 1.0 / (1.0 + z * z / s2)  # IRLS weights of the Cauchy loss
            H, g = Jz.T @ (om[:, None] * Jz), Jz.T @ (om * z)
            c0 = cost(R, t, m)
            accepted = stop = False
            for _k in range(10):
                dp = np.linalg.solve(H + np.diag(lam * np.diag(H) + 1e-18), -g)
                R2, t2 = _perturb(R, t, B, dp)
                c2 = cost(R2, t2, m)
                if c2 < c0:
                    stop = float(np.max(np.abs(dp))) < 1e-9 or c0 - c2 < 1e-7 * c0
                    R, t, lam, accepted = R2, t2, max(lam * 0.1, 1e-10), True
                    break
                if float(np.max(np.abs(dp))) < 1e-9:
                    stop = True
                    break
                lam = min(lam * 10.0, 1e10)
            if not accepted or stop:
                break
        new = np.abs(w * general_sampson(R, t, xa, xb)) < inlier_thr
        done = bool(np.array_equal(new, m))
        m = new
        if done:
            break
    r = general_sampson(R, t, xa, xb)
    return fit_from_refinement(R, t, np.abs(r) < threshold, r, min_sigma, converged=done)


def fit_from_refinement(R: np.ndarray, t: np.ndarray, mask: np.ndarray, residuals: np.ndarray, min_sigma: float,
                        *, converged: bool) -> GeneralFit:
    """The `GeneralFit` of a refined (R, t) with its inlier mask and Sampson residuals (no covariance):
    invalid below 6 inliers; sigma from the inlier residuals with 5 degrees of freedom removed."""
    k = int(mask.sum())
    b, d = Rt_to_planar(R, t)
    nan2 = np.full((2, 2), np.nan)
    if k < 6:
        return GeneralFit(False, f"too few general inliers ({k} < 6)", R, t, mask, k, b, d, nan2, math.nan, residuals)
    rin = residuals[mask]
    sigma = max(math.sqrt(float(rin @ rin) / max(k - 5, 1)), float(min_sigma))
    return GeneralFit(True, "", R, t, mask, k, b, d, nan2, sigma, residuals, converged=converged)
