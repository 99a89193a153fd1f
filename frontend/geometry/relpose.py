"""Planar relative pose between two images: the pipeline (seed slides 11-15; issue 3, issue 7 front end).

rays (level ideal frame) -> PROSAC over a minimal (2-point) or linear (3-point)
planar essential-matrix solver -> cheirality -> Levenberg-Marquardt on the
Sampson error over (bearing, dtheta) with re-selected inliers -> covariance ->
degeneracy checks (too few inliers, pure rotation) -> planar-model mismatch
check with a general 5-point fallback (`general.py`).

Output (`RelativePoseResult`) in body frame a (DESIGN.md): `bearing_rad` is the
direction from optical centre a to optical centre b, CCW from forward;
`dtheta_rad` = heading_b - heading_a. Scale is unobservable.

Mismatch rule (issue 7; numbers measured by `bench/relpose.py --mismatch-curve`):
after the planar fit, the fraction of correspondences whose Sampson error lies
in the band [thr, `mismatch_band_factor` thr) relative to the inlier count is
small for a correct model (the noise tail plus a few outliers) and grows fast
when the camera is not level (residuals spread over the band). Only when it
exceeds `mismatch_band_trigger` does the general fit run; it is used when it
explains `mismatch_inlier_margin` times more inliers than the planar fit.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from .general import estimate_general
from .planar_essential import (fit_planar_homography, transfer_errors, homography_planar_poses, normalise_rays, parallax_px, sampson_residuals, solve_2pt_minimal,
                               solve_3pt_linear, triangulate_depths, wrap_angle)
from .prosac import CallableProblem, SacConfig, Sampler, run_sac
from .refine import RefineResult, covariance_from_fit, refine_planar, refine_rotation_only

log = logging.getLogger(__name__)

MIN_MATCHES = 3


class Solver(enum.Enum):
    TWO_POINT = "2pt"
    THREE_POINT = "3pt"


@dataclass(frozen=True)
class RelPoseConfig:
    """Options of `estimate_planar_relative_pose` (defaults are the product's).

    threshold_px / focal_px: inlier threshold on the Sampson error, in pixels of
        a camera of focal `focal_px` (rays are normalised by it).
    min_parallax_px: median parallax of the de-rotated inliers below which the
        motion counts as a pure rotation (bearing unobservable).
    max_sigma_bearing_rad: a bearing with a larger standard deviation is reported
        as unobservable too.
    min_noise_px: floor of the noise estimate used in the covariance.
    """

    solver: Solver = Solver.TWO_POINT
    sampler: Sampler = Sampler.PROSAC
    threshold_px: float = 1.5
    focal_px: float = 500.0
    max_iterations: int = 1000
    confidence: float = 0.999
    seed: int = 0
    min_inliers: int = 8
    refine_rounds: int = 2
    min_noise_px: float = 0.05
    min_parallax_px: float = 1.0
    max_sigma_bearing_rad: float = 0.35
    mismatch_check: bool = True
    mismatch_band_factor: float = 3.0
    mismatch_band_trigger: float = 0.10
    mismatch_inlier_margin: float = 1.10
    general_min_iterations: int = 100
    plane_ambiguity_ratio: float = 0.90
    plane_test_factor: float = 3.0

    def __post_init__(self) -> None:
        if isinstance(self.solver, str):
            object.__setattr__(self, "solver", Solver(self.solver))
        if isinstance(self.sampler, str):
            object.__setattr__(self, "sampler", Sampler(self.sampler))
        if not (self.threshold_px > 0 and self.focal_px > 0):
            raise ValueError(f"threshold_px and focal_px must be > 0, got {self.threshold_px}, {self.focal_px}")
        if not (0.0 < self.confidence < 1.0):
            raise ValueError(f"confidence must be in (0, 1), got {self.confidence}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")


@dataclass(frozen=True)
class RelativePoseResult:
    """Planar relative pose of image b seen from image a (body frame a), or why there is none.

    valid: a usable dtheta (and, if `bearing_valid`, bearing) was estimated.
    reason: "" when fully valid; otherwise what failed or what is partial
        (e.g. "pure rotation: bearing unobservable" with valid=True, bearing_valid=False).
    bearing_rad: direction from centre a to centre b, CCW from forward of a.
    dtheta_rad: heading_b - heading_a.
    sigma_*, correlation: from the Gauss-Newton covariance scaled by the estimated noise.
    inliers: indices into the input correspondences (input order, not `order`).
    model: "planar" or "general" (the 5-point fallback, issue 7).
    noise_px: pixel noise estimated from the inlier residuals.
    mismatch_band: the mismatch statistic (see module docstring).
    """

    valid: bool
    reason: str
    bearing_rad: float
    dtheta_rad: float
    sigma_bearing_rad: float
    sigma_dtheta_rad: float
    correlation: float
    bearing_valid: bool
    inliers: np.ndarray
    num_inliers: int
    model: str
    noise_px: float = math.nan
    mismatch_band: float = math.nan
    sac_iterations: int = 0
    diagnostics: dict = field(default_factory=dict, compare=False)

    @property
    def covariance(self) -> np.ndarray:
        """(2, 2) covariance of (bearing_rad, dtheta_rad)."""
        sb, sd, c = self.sigma_bearing_rad, self.sigma_dtheta_rad, self.correlation
        return np.array([[sb * sb, c * sb * sd], [c * sb * sd, sd * sd]])


def _invalid(reason: str, model: str = "planar", **kw) -> RelativePoseResult:
    log.debug("relative pose invalid: %s", reason)
    return RelativePoseResult(False, reason, math.nan, math.nan, math.nan, math.nan, 0.0, False,
                              np.zeros(0, dtype=np.int64), 0, model, **kw)


def _check_rays(name: str, rays: np.ndarray) -> np.ndarray:
    a = np.asarray(rays, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3) bearing vectors, got shape {a.shape}")
    if a.size and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(a), axis=1)))
        raise ValueError(f"{name} has {bad} non-finite (NaN/inf) rows; filter or fix the correspondences first")
    if a.size and np.any(a[:, 2] <= 1e-9):
        raise ValueError(f"{name} has rays with z <= 0 (behind the camera); expected ideal-frame rays looking forward")
    return a


def _cov_terms(cov: np.ndarray) -> tuple[float, float, float]:
    sb = math.sqrt(max(float(cov[0, 0]), 0.0))
    sd = math.sqrt(max(float(cov[1, 1]), 0.0))
    corr = float(cov[0, 1] / (sb * sd)) if sb > 0 and sd > 0 else 0.0
    return sb, sd, max(-1.0, min(1.0, corr))


def estimate_planar_relative_pose(rays_a: np.ndarray, rays_b: np.ndarray, *, order: np.ndarray | None = None,
                                  config: RelPoseConfig = RelPoseConfig()) -> RelativePoseResult:
    """Planar relative pose from (N, 3) unit bearing vectors of matched features in the level ideal frames.

    Args:
        rays_a, rays_b: (N, 3) rays of image a and b (OpenCV axes: z forward, x right, y down),
            from `PinholeCamera.pixels_to_ideal_rays`; row k of both is one correspondence.
        order: optional (N,) permutation, best match first (PROSAC); default: input order is best-first.
        config: `RelPoseConfig`.
    Raises:
        ValueError: shapes differ, NaN/inf coordinates, rays behind the camera.
    """
    ra = _check_rays("rays_a", rays_a)
    rb = _check_rays("rays_b", rays_b)
    if ra.shape != rb.shape:
        raise ValueError(f"rays_a and rays_b must have the same shape, got {ra.shape} and {rb.shape}")
    n_all = ra.shape[0]
    if n_all < MIN_MATCHES:
        return _invalid(f"too few matches ({n_all} < {MIN_MATCHES})")
    if order is not None:
        order = np.asarray(order, dtype=np.int64)
        if order.shape != (n_all,) or not np.array_equal(np.sort(order), np.arange(n_all)):
            raise ValueError(f"order must be a permutation of range({n_all})")
        ra, rb = ra[order], rb[order]
    else:
        order = np.arange(n_all)
    f = float(config.focal_px)
    thr = config.threshold_px / f
    xa, xb = normalise_rays(ra), normalise_rays(rb)

    solver = solve_2pt_minimal if config.solver is Solver.TWO_POINT else solve_3pt_linear
    m = 2 if config.solver is Solver.TWO_POINT else 3
    problem = CallableProblem(m, n_all, lambda s: solver(xa, xb, s), lambda mod: sampson_residuals(mod, xa, xb))
    sac = run_sac(problem, SacConfig(threshold=thr, sampler=config.sampler, max_iterations=config.max_iterations,
                                     confidence=config.confidence, seed=config.seed))
    if sac.model is None:
        return _invalid(f"no planar model: {sac.reason}", sac_iterations=sac.iterations)
    b, d = float(sac.model[0]), float(sac.model[1])
    mask = sac.inlier_mask
    if int(mask.sum()) < max(config.min_inliers, m):
        return _invalid(f"too few inliers ({int(mask.sum())} < {config.min_inliers})", sac_iterations=sac.iterations)

    # pure rotation / identical images: parallax after removing the rotation
    par = parallax_px(d, ra[mask], rb[mask], f)
    pure_rotation = float(np.median(par)) < config.min_parallax_px

    b, d, mask, ref = _refine_rounds(b, d, mask, ra, rb, xa, xb, thr, pure_rotation, config, m)
    ambiguous_alt = None
    if not pure_rotation and mask.sum() >= max(config.min_inliers, m):
        H, herr = fit_planar_homography(xa[mask], xb[mask])
        for _ in range(2):  # the linear fit is not robust: refit on the points it transfers well
            keep = herr * f < config.plane_test_factor * config.threshold_px
            if keep.sum() < 8:
                break
            H, _ = fit_planar_homography(xa[mask][keep], xb[mask][keep])
            herr = transfer_errors(H, xa[mask], xb[mask])
        if float(np.median(herr)) * f < config.plane_test_factor * config.threshold_px:
            # all inliers on one (vertical) plane: the homography's two planar decompositions both fit E
            for ab, ad in homography_planar_poses(H):
                if _angle_close(ab, b) and _angle_close(ad, d) or _angle_close(ab + math.pi, b) and _angle_close(ad, d):
                    continue
                m_alt = mask | (np.abs(sampson_residuals(np.array([[ab, ad]]), xa, xb)[0]) < thr)
                b2, d2, mask2, ref2 = _refine_rounds(ab, ad, m_alt, ra, rb, xa, xb, thr, False, config, m, rounds=3)
                if _angle_close(b2, b, math.radians(0.2)) and _angle_close(d2, d, math.radians(0.2)):
                    continue  # converged back to the current solution
                k1, k2 = int(mask.sum()), int(mask2.sum())
                log.debug("plane alternative (%.1f, %.1f) deg: %d vs %d inliers of (%.1f, %.1f)", math.degrees(b2),
                          math.degrees(d2), k2, k1, math.degrees(b), math.degrees(d))
                if k2 > k1 * config.plane_ambiguity_ratio ** -1:
                    b, d, mask, ref = b2, d2, mask2, ref2
                elif k2 >= k1 * config.plane_ambiguity_ratio:
                    ambiguous_alt = (b2, d2, k2)
    k = int(mask.sum())
    if k < max(config.min_inliers, m):
        return _invalid(f"too few inliers after refinement ({k} < {config.min_inliers})",
                        sac_iterations=sac.iterations)
    r_all = sampson_residuals(np.array([[b, d]]), xa, xb)[0]
    r_in = r_all[mask]
    if ref is None or not ref.converged or ref.residuals.shape[0] != k or not np.array_equal(ref.mask, mask):
        ref = _Fit(refine_planar(b, d, xa[mask], xb[mask], max_iterations=5), mask)
    ref = ref.result
    b, d = ref.bearing_rad, ref.dtheta_rad
    cov, sigma = covariance_from_fit(ref.JtJ, ref.residuals, 2, config.min_noise_px / f)
    band = np.count_nonzero((np.abs(r_all) >= thr) & (np.abs(r_all) < config.mismatch_band_factor * thr)) / k
    inliers = np.sort(order[mask])

    # degeneracy: the 2x2 information must be well conditioned at least in dtheta
    ev = np.linalg.eigvalsh(ref.JtJ)
    if not np.all(np.isfinite(ev)) or ev[-1] <= 0:
        return _invalid("degenerate configuration: correspondences carry no information on the planar motion",
                        sac_iterations=sac.iterations)
    sb, sd, corr = _cov_terms(cov)
    par_med = float(np.median(parallax_px(d, ra[mask], rb[mask], f)))
    pure_rotation = par_med < config.min_parallax_px
    diag = {"parallax_px_median": par_med, "sac_hypotheses": sac.num_hypotheses, "prosac_subset": sac.subset_size}
    if ambiguous_alt is not None and not pure_rotation:
        b2, d2, k2 = ambiguous_alt
        diag["alternatives"] = ((b, d), (b2, d2))
        return RelativePoseResult(
            False, (f"ambiguous: the inliers lie on one plane and two planar motions fit "
                    f"(bearing {math.degrees(b):.1f} / {math.degrees(b2):.1f} deg, dtheta {math.degrees(d):.1f} / "
                    f"{math.degrees(d2):.1f} deg; {k} / {k2} inliers)"),
            b, d, sb, sd, corr, False, inliers, k, "planar", noise_px=sigma * f, mismatch_band=band,
            sac_iterations=sac.iterations, diagnostics=diag)

    if pure_rotation or sb > config.max_sigma_bearing_rad or ev[0] <= 1e-12 * ev[-1]:
        # bearing unobservable: fit dtheta alone to the de-rotated rays
        d_rot, r_rot, info = refine_rotation_only(d, ra[mask], rb[mask])
        if info <= 0:
            return _invalid("degenerate configuration: no information on the rotation", sac_iterations=sac.iterations)
        dof = max(r_rot.shape[0] - 1, 1)
        s_rot = max(math.sqrt(float(r_rot @ r_rot) / dof), config.min_noise_px / f)
        sd_rot = s_rot / math.sqrt(info)
        if pure_rotation:
            why = f"pure rotation: bearing unobservable (median parallax {par_med:.2f} px)"
        else:
            why = (f"bearing unobservable: degenerate point configuration (sigma_bearing "
                   f"{math.degrees(sb):.1f} deg > {math.degrees(config.max_sigma_bearing_rad):.1f} deg)")
        return RelativePoseResult(True, why, 0.0, d_rot, math.pi, sd_rot, 0.0, False, inliers, k, "planar",
                                  noise_px=s_rot * f, mismatch_band=band, sac_iterations=sac.iterations,
                                  diagnostics=diag)

    result = RelativePoseResult(True, "", b, d, sb, sd, corr, True, inliers, k, "planar", noise_px=sigma * f,
                                mismatch_band=band, sac_iterations=sac.iterations, diagnostics=diag)
    if config.mismatch_check and band > config.mismatch_band_trigger:
        result = _maybe_general(result, xa, xb, order, thr, f, config)
    return result


@dataclass(frozen=True)
class _Fit:
    result: "RefineResult"
    mask: np.ndarray

    @property
    def converged(self) -> bool:
        return self.result.converged

    @property
    def residuals(self) -> np.ndarray:
        return self.result.residuals


def _angle_close(a: float, b: float, tol_rad: float = math.radians(0.5)) -> bool:
    return abs(math.remainder(a - b, 2 * math.pi)) < tol_rad


def _refine_rounds(b: float, d: float, mask: np.ndarray, ra, rb, xa, xb, thr: float, pure_rotation: bool,
                   config: RelPoseConfig, m: int, rounds: int | None = None) -> tuple[float, float, np.ndarray, "_Fit | None"]:
    """Alternate cheirality (bearing sign), LM refinement and inlier re-selection (Sampson + positive depths)."""
    fit = None
    depths = None
    for _ in range(max(1, config.refine_rounds if rounds is None else rounds)):
        if not pure_rotation:
            la, lb = depths if depths is not None else triangulate_depths(b, d, ra, rb)
            la, lb = la[mask], lb[mask]
            if np.count_nonzero((la < 0) & (lb < 0)) > np.count_nonzero((la > 0) & (lb > 0)):
                b = float(wrap_angle(b + math.pi))
        ref = refine_planar(b, d, xa[mask], xb[mask])
        fit = _Fit(ref, mask)
        b, d = ref.bearing_rad, ref.dtheta_rad
        r_all = sampson_residuals(np.array([[b, d]]), xa, xb)[0]
        new_mask = np.abs(r_all) < thr
        if not pure_rotation:
            depths = triangulate_depths(b, d, ra, rb)
            new_mask &= (depths[0] > 0) & (depths[1] > 0)
        if new_mask.sum() < max(config.min_inliers, m):
            break
        done = np.array_equal(new_mask, mask)
        mask = new_mask
        if done:
            break
    return b, d, mask, fit


def _maybe_general(planar: RelativePoseResult, xa: np.ndarray, xb: np.ndarray, order: np.ndarray, thr: float,
                   f: float, config: RelPoseConfig) -> RelativePoseResult:
    """Run the 5-point fit on the same matches; use it if it explains clearly more inliers."""
    gen = estimate_general(xa, xb, thr, focal_px=f, seed=config.seed, min_iterations=config.general_min_iterations,
                           min_sigma=config.min_noise_px / f)
    diag = dict(planar.diagnostics)
    diag["general_inliers"] = gen.num_inliers
    diag["general_reason"] = gen.reason
    ratio = gen.num_inliers / max(planar.num_inliers, 1)
    diag["general_inlier_ratio"] = ratio
    if not gen.valid or ratio < config.mismatch_inlier_margin:
        log.debug("planar model kept (band %.3f, general/planar inliers %.3f)", planar.mismatch_band, ratio)
        return RelativePoseResult(**{**planar.__dict__, "diagnostics": diag})
    sb, sd, corr = _cov_terms(gen.cov)
    log.info("planar model mismatch (band %.3f, general explains %.2fx inliers): using the 5-point estimate",
             planar.mismatch_band, ratio)
    return RelativePoseResult(True, "", gen.bearing_rad, gen.dtheta_rad, sb, sd, corr, True,
                              np.sort(order[gen.inlier_mask]), gen.num_inliers, "general", noise_px=gen.noise * f,
                              mismatch_band=planar.mismatch_band, sac_iterations=planar.sac_iterations,
                              diagnostics=diag)


def relative_pose_from_pixels(camera, px_a: np.ndarray, px_b: np.ndarray, *, order: np.ndarray | None = None,
                              config: RelPoseConfig | None = None, camera_b=None) -> RelativePoseResult:
    """Convenience: (N, 2) measured pixels of image a and b (as delivered, distorted) -> relative pose.

    Undistorts and levels with `camera.pixels_to_ideal_rays` (its calibrated tilt),
    and takes the focal length for the pixel threshold from the camera.
    `camera_b` defaults to `camera`.
    """
    pa = np.asarray(px_a, dtype=float).reshape(-1, 2)
    pb = np.asarray(px_b, dtype=float).reshape(-1, 2)
    for name, p in (("px_a", pa), ("px_b", pb)):
        if p.size and not np.all(np.isfinite(p)):
            raise ValueError(f"{name} has non-finite (NaN/inf) pixel coordinates")
    cam_b = camera if camera_b is None else camera_b
    f = 0.5 * (camera.fx_px + camera.fy_px)
    cfg = RelPoseConfig(focal_px=f) if config is None else config.__class__(**{**config.__dict__, "focal_px": f})
    return estimate_planar_relative_pose(camera.pixels_to_ideal_rays(pa), cam_b.pixels_to_ideal_rays(pb),
                                         order=order, config=cfg)
