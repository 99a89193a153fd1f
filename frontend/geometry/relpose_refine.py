"""Refinement steps shared by the stages of the relative-pose pipeline.

Planar: rounds of cheirality, Levenberg-Marquardt on the Sampson error over (bearing, dtheta) and
inlier re-selection (`refine_rounds`); 5-DOF: the truncated-loss and weighted Cauchy bundles from a
planar start (`refine_general_compiled`, `refine_general_weighted_compiled`, `refine_general_cached`).
Each compiled step (`kernels`) has its numpy / PoseLib reference here or in `general` and `refine`;
`RelPoseConfig.compiled=False` runs the references (tests/geometry/test_kernels.py compares them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from visnav.se2 import angle_diff, wrap_angle

from . import kernels
from .general import GeneralFit, fit_from_refinement, refine_general
from .planar_essential import SampsonData, parallax_px, planar_pose_to_Rt, triangulate_depths
from .refine import RefineResult, refine_planar
from .relpose_config import RelPoseConfig


@dataclass(frozen=True)
class Fit:
    """A planar refinement and the inlier mask it was fitted on."""

    result: RefineResult
    mask: np.ndarray

    @property
    def converged(self) -> bool:
        return self.result.converged

    @property
    def residuals(self) -> np.ndarray:
        return self.result.residuals


def median(a: np.ndarray) -> float:
    """np.median of a 1-D array without its generic overhead (partition)."""
    n = a.shape[0]
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return 0.5 * float(p[k - 1] + p[k])


def eig2(S: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues of a symmetric 2x2 matrix (closed form; NaN in -> NaN out)."""
    a, b, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 1])
    m, r = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    return np.array([m - r, m + r])


def cov_terms(cov: np.ndarray) -> tuple[float, float, float]:
    """(sigma_bearing, sigma_dtheta, correlation) of a (2, 2) covariance."""
    sb = math.sqrt(max(float(cov[0, 0]), 0.0))
    sd = math.sqrt(max(float(cov[1, 1]), 0.0))
    corr = float(cov[0, 1] / (sb * sd)) if sb > 0 and sd > 0 else 0.0
    return sb, sd, max(-1.0, min(1.0, corr))


def robust_sigma(r: np.ndarray) -> float:
    """Noise sigma from residuals by the median absolute value (1.4826 MAD; outliers near the threshold
    barely move it)."""
    return 1.4826 * median(np.abs(r)) if r.shape[0] else 0.0


def angle_close(a: float, b: float, tol_rad: float = math.radians(0.5)) -> bool:
    return abs(angle_diff(a, b)) < tol_rad


def tcost(r: np.ndarray, thr: float) -> float:
    """Truncated Sampson cost sum(min(r^2, thr^2))."""
    return float(np.minimum(r * r, thr * thr).sum())


def pure_rotation_reason(parallax_px_median: float) -> str:
    return f"pure rotation: bearing unobservable (median parallax {parallax_px_median:.2f} px)"


def degenerate_bearing_reason(sigma_bearing_rad: float, config: RelPoseConfig) -> str:
    return (f"bearing unobservable: degenerate point configuration (sigma_bearing "
            f"{math.degrees(sigma_bearing_rad):.1f} deg > {math.degrees(config.max_sigma_bearing_rad):.1f} deg)")


def parallax_median(d: float, ra, rb, mask, f: float, config: RelPoseConfig) -> float:
    """Median parallax (px) of the masked rays after removing the rotation d."""
    if config.compiled:
        return float(kernels.parallax_median_px(float(d), ra, rb, mask, float(f)))
    return median(parallax_px(d, ra[mask], rb[mask], f))


def refine_rounds(b: float, d: float, mask: np.ndarray, ra, rb, data: SampsonData, thr: float, pure_rotation: bool,
                  config: RelPoseConfig, m: int,
                  rounds: int | None = None) -> tuple[float, float, np.ndarray, Fit | None]:
    """Alternate cheirality (bearing sign), LM refinement and inlier re-selection (Sampson + positive depths).

    Compiled (`kernels.refine_rounds`) unless config.compiled is off; `refine_rounds_reference` is the numpy original.
    """
    if not config.compiled:
        return refine_rounds_reference(b, d, mask, ra, rb, data, thr, pure_rotation, config, m, rounds)
    n_rounds = config.refine_rounds if rounds is None else rounds
    b, d, mask, fit_mask, G, eb, ed, it, conv, have = kernels.refine_rounds(
        data.D, data.F, ra, rb, mask, float(b), float(d), float(thr), bool(pure_rotation), int(n_rounds),
        int(max(config.min_inliers, m)), 15, 1e-6, 1e-5)
    if not have:
        return b, d, mask, None
    fi = np.nonzero(fit_mask)[0]
    res = kernels.sampson_res(data.D[fi], data.F[fi], eb, ed)
    ref = RefineResult(float(b), float(d), res, G[1:, 1:].copy(), int(it), bool(conv))
    return float(b), float(d), mask, Fit(ref, fit_mask)


def refine_rounds_reference(b: float, d: float, mask: np.ndarray, ra, rb, data: SampsonData, thr: float,
                            pure_rotation: bool, config: RelPoseConfig, m: int, rounds: int | None = None
                            ) -> tuple[float, float, np.ndarray, Fit | None]:
    """numpy reference of `refine_rounds` (what `kernels.refine_rounds` computes)."""
    fit = None
    depths = None
    for _ in range(max(1, config.refine_rounds if rounds is None else rounds)):
        if not pure_rotation:
            la, lb = depths if depths is not None else triangulate_depths(b, d, ra, rb)
            la, lb = la[mask], lb[mask]
            if np.count_nonzero((la < 0) & (lb < 0)) > np.count_nonzero((la > 0) & (lb > 0)):
                b = float(wrap_angle(b + math.pi))
        ref = refine_planar(b, d, None, None, data=data.subset(mask))
        fit = Fit(ref, mask)
        b, d = ref.bearing_rad, ref.dtheta_rad
        new_mask = np.abs(data.residuals(b, d)) < thr
        if not pure_rotation:
            # depths of the Sampson inliers only (the others are out anyway); NaN elsewhere
            sel = np.nonzero(new_mask)[0]
            la, lb = triangulate_depths(b, d, ra[sel], rb[sel])
            new_mask[sel] = (la > 0) & (lb > 0)
            depths = (np.full(new_mask.shape[0], np.nan), np.full(new_mask.shape[0], np.nan))
            depths[0][sel], depths[1][sel] = la, lb
        if new_mask.sum() < max(config.min_inliers, m):
            break
        done = np.array_equal(new_mask, mask)
        mask = new_mask
        if done:
            break
    return b, d, mask, fit


def refine_general_compiled(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray, mask: np.ndarray,
                            threshold: float, *, rounds: int = 2, min_sigma: float = 1e-5,
                            max_iterations: int = 30) -> GeneralFit:
    """`general.refine_general` (PoseLib's truncated-loss bundle) with the compiled 5-DOF LM (`kernels.lm_general`).

    Same cost, same rounds of re-selection, same outputs (no covariance); the optimiser's path differs
    (Marquardt damping, numerical Jacobian), the minimum is the same (tests/geometry/test_kernels.py).
    """
    R, t, m, r, done = kernels.refine_general_rounds(np.ascontiguousarray(R0, dtype=float),
                                                     np.ascontiguousarray(t0, dtype=float), xa, xb, mask,
                                                     float(threshold), int(rounds), int(max_iterations),
                                                     np.ones(xa.shape[0]), 0.0, float(threshold))
    return fit_from_refinement(R, t, m, r, min_sigma, converged=bool(done))


def refine_general_weighted_compiled(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray,
                                     weights: np.ndarray, inlier_thr: float, threshold: float, *, scale: float,
                                     rounds: int = 3, min_sigma: float = 1e-5, max_iterations: int = 30) -> GeneralFit:
    """`general.refine_general_weighted` (weighted Cauchy bundle) with the compiled LM (`kernels.lm_general`)."""
    R0 = np.ascontiguousarray(R0, dtype=float)
    t0 = np.ascontiguousarray(t0, dtype=float) / float(np.linalg.norm(t0))
    w = np.ascontiguousarray(weights, dtype=float)
    m0 = np.abs(w * kernels.general_res(R0, t0, xa, xb, np.arange(xa.shape[0]))) < inlier_thr
    R, t, _m, r, done = kernels.refine_general_rounds(R0, t0, xa, xb, m0, math.inf, int(rounds), int(max_iterations),
                                                      w, float(scale * scale), float(inlier_thr))
    return fit_from_refinement(R, t, np.abs(r) < threshold, r, min_sigma, converged=bool(done))


def refine_general_cached(b, d, m, xa, xb, thr, f, config: RelPoseConfig, gcache: dict, rounds: int) -> GeneralFit:
    """`refine_general` from the planar pose (b, d) and inliers m, computed once per start.

    The plane test uses 2 rounds, the mismatch test 3 from the same start: the third continues the
    cached 2-round fit (same iterations, not repeated).
    """
    key = (b, d, m.tobytes())
    hit = gcache.get(key)
    if hit is not None:
        gen, done_rounds = hit
        if done_rounds >= rounds or gen.converged or not gen.valid:
            return gen
        R, t, m, rounds_left = gen.R, gen.t, gen.inlier_mask, rounds - done_rounds
    else:
        (R, t), rounds_left = planar_pose_to_Rt(b, d), rounds
    if config.compiled:
        gen = refine_general_compiled(R, t, xa, xb, m, thr, rounds=rounds_left, min_sigma=config.min_noise_px / f)
    else:
        gen = refine_general(R, t, xa, xb, m, thr, focal_px=f, rounds=rounds_left, min_sigma=config.min_noise_px / f)
    gcache[key] = (gen, rounds)
    return gen
