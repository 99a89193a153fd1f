"""The planar fit: PROSAC over the 2-point (or 3-point) planar essential solver, refinement, the
single-plane test, the final refit on a tighter threshold, covariance and degeneracy checks.

Output in body frame a (`relpose_result`). The sampling, the plane test and the mismatch test work
at `threshold_px` (their statistics are measured with it); the reported estimate is then refined on
the inliers of `final_threshold_px` (docs/decisions/0019-final-threshold.md), weighted by the match
weights when given (docs/decisions/0020-match-weights.md).
"""

from __future__ import annotations

import math

import numpy as np

from . import kernels
from .planar_essential import solve_2pt_closed, solve_3pt_linear
from .prosac import CallableProblem, SacConfig, run_sac, run_sac_2pt_compiled
from .refine import covariance_from_fit, refine_rotation_only, rotation_only_errors
from .relpose_config import RelPoseConfig, Solver
from .relpose_plane import resolve_plane_ambiguity
from .relpose_refine import (
    cov_terms,
    degenerate_bearing_reason,
    eig2,
    parallax_median,
    pure_rotation_reason,
    refine_rounds,
    robust_sigma,
)
from .relpose_result import MotionModel, PlanarAlternative, RelativePoseEstimate, invalid


def planar_fit(ra, rb, xa, xb, data, order, thr, f, m, min_k, config: RelPoseConfig, gcache,
               w=None) -> RelativePoseEstimate:
    """The planar estimate of rays (ra, rb) in PROSAC order; `order` maps rows back to the input."""
    sac_cfg = SacConfig(threshold=thr, sampler=config.sampler, max_iterations=config.max_iterations,
                        confidence=config.confidence, seed=config.seed)
    if config.solver is Solver.TWO_POINT and config.compiled:
        sac = run_sac_2pt_compiled(xa, xb, data.D, data.F, sac_cfg)
    else:
        solver = solve_2pt_closed if config.solver is Solver.TWO_POINT else solve_3pt_linear
        problem = CallableProblem(m, ra.shape[0], lambda s: solver(xa, xb, s), data.sq)
        sac = run_sac(problem, sac_cfg)
    if sac.model is None:
        return invalid(f"no planar model: {sac.reason}", sac_iterations=sac.iterations)
    b, d = float(sac.model[0]), float(sac.model[1])
    mask = sac.inlier_mask
    if int(mask.sum()) < min_k:
        return invalid(f"too few inliers ({int(mask.sum())} < {min_k})", sac_iterations=sac.iterations)
    # everything after sampling works on the candidates near the model (the far outliers cannot
    # become inliers of a refined or alternative model, and cost every later step their share)
    full = (ra, rb, xa, xb, order)
    if config.compiled:
        r_sac = kernels.sampson_res(data.D, data.F, b, d)
        cand = np.nonzero(np.abs(r_sac) < config.candidate_factor * thr)[0]
    else:
        cand = np.nonzero(data.sq(sac.model[None, :])[0] < (config.candidate_factor * thr) ** 2)[0]
    ra, rb, xa, xb, order, mask = ra[cand], rb[cand], xa[cand], xb[cand], order[cand], mask[cand]
    data_c = data.subset(cand)

    # pure rotation / identical images: parallax after removing the rotation
    pure_rotation = parallax_median(d, ra, rb, mask, f, config) < config.min_parallax_px
    b, d, mask, fit = refine_rounds(b, d, mask, ra, rb, data_c, thr, pure_rotation, config, m)
    ambiguous_alt = None
    plane_events: list = []
    if not pure_rotation and mask.sum() >= min_k:
        # the alternative of a plane may explain points outside the candidates: use all data here
        mask_full = np.zeros(full[0].shape[0], dtype=bool)
        mask_full[cand[mask]] = True
        b2, d2, mask2, fit2, ambiguous_alt = resolve_plane_ambiguity(b, d, mask_full, fit, *full[:4], data, thr, f,
                                                                     m, config, gcache, plane_events)
        if fit2 is not fit:  # switched to the alternative: new candidates around it
            b, d, fit = b2, d2, fit2
            cand = np.nonzero(np.abs(data.residuals(b, d)) < config.candidate_factor * thr)[0]
            ra, rb, xa, xb, order = (a[cand] for a in full)
            mask = mask2[cand]
            data_c = None
    k = int(mask.sum())
    if k < min_k or fit is None:
        return invalid(f"too few inliers after refinement ({k} < {min_k})", sac_iterations=sac.iterations)
    ref = fit.result
    b, d = ref.bearing_rad, ref.dtheta_rad
    cov, sigma = covariance_from_fit(ref.JtJ, ref.residuals, 2, config.min_noise_px / f)
    inliers = np.sort(order[mask])
    ev = eig2(ref.JtJ)
    if not np.all(np.isfinite(ev)) or ev[-1] <= 0:
        return invalid("degenerate configuration: correspondences carry no information on the planar motion",
                       sac_iterations=sac.iterations)
    sb, sd, corr = cov_terms(cov)
    par_med = parallax_median(d, ra, rb, mask, f, config)
    pure_rotation = par_med < config.min_parallax_px
    diag = {"parallax_px_median": par_med, "sac_hypotheses": sac.num_hypotheses, "prosac_subset": sac.subset_size,
            "planar_mask": mask, "_candidates": cand, "plane_events": plane_events}
    if ambiguous_alt is not None and not pure_rotation:
        return _ambiguous(b, d, sb, sd, corr, k, ambiguous_alt, inliers, sigma, f, config, sac, diag)

    if config.final_threshold_px is not None and not pure_rotation:
        # the tests above and the mismatch test use the wide threshold (their statistics are measured
        # with it); the reported estimate comes from the inliers of a tighter one
        diag["_wide"] = (b, d, mask, sigma)
        thr_f = min(max(config.final_threshold_px / f, config.final_threshold_sigmas * robust_sigma(fit.residuals)),
                    thr)
        data_f = data_c if data_c is not None else data.subset(cand)
        if w is not None:
            data_f = data_f.weighted(w[cand])  # weighted least squares; the gate thr_f / w_i per match
        m_f = np.abs(data_f.residuals(b, d)) < thr_f
        if m_f.sum() >= min_k:
            b_f, d_f, mask_f, fit_f = refine_rounds(b, d, m_f, ra, rb, data_f, thr_f, False, config, m)
            if fit_f is not None and mask_f.sum() >= min_k:
                cov_f, sigma_f = covariance_from_fit(fit_f.result.JtJ, fit_f.residuals, 2, config.min_noise_px / f)
                ev_f = eig2(fit_f.result.JtJ)
                if np.all(np.isfinite(ev_f)) and ev_f[-1] > 0:
                    b, d, mask, sigma, ev = b_f, d_f, mask_f, sigma_f, ev_f
                    sb, sd, corr = cov_terms(cov_f)
                    k = int(mask.sum())
                    inliers = np.sort(order[mask])
    if pure_rotation or sb > config.max_sigma_bearing_rad or ev[0] <= 1e-12 * ev[-1]:
        # bearing unobservable: fit dtheta alone to the de-rotated rays
        d_rot, r_rot, info, mask = _rotation_only(d, ra, rb, mask, f, min_k, config)
        if info <= 0:
            return invalid("degenerate configuration: no information on the rotation", sac_iterations=sac.iterations)
        k, inliers = int(mask.sum()), np.sort(order[mask])
        dof = max(r_rot.shape[0] - 1, 1)
        s_rot = max(math.sqrt(float(r_rot @ r_rot) / dof), config.min_noise_px / f)
        sd_rot = s_rot / math.sqrt(info)
        why = pure_rotation_reason(par_med) if pure_rotation else degenerate_bearing_reason(sb, config)
        return RelativePoseEstimate(valid=True, reason=why, bearing_rad=0.0, dtheta_rad=d_rot,
                                    sigma_bearing_rad=math.pi, sigma_dtheta_rad=sd_rot, correlation=0.0,
                                    bearing_valid=False, inliers=inliers, num_inliers=k, model=MotionModel.PLANAR,
                                    noise_px=s_rot * f, sac_iterations=sac.iterations, diagnostics=diag)
    return RelativePoseEstimate(valid=True, reason="", bearing_rad=b, dtheta_rad=d, sigma_bearing_rad=sb,
                                sigma_dtheta_rad=sd, correlation=corr, bearing_valid=True, inliers=inliers,
                                num_inliers=k, model=MotionModel.PLANAR, noise_px=sigma * f,
                                sac_iterations=sac.iterations, diagnostics=diag)


def _rotation_only(d, ra, rb, mask, f, min_k, config: RelPoseConfig):
    """dtheta of a pure rotation fitted to the masked rays, the matches re-selected on the rotation-only
    residual (`rotation_only_threshold_px`, pixels of image b) before every fit, the first time at the
    planar estimate's dtheta: with no baseline the epipolar constraint is nearly void, so the Sampson
    inliers include matches far off a pure rotation (one near the image edge can pull the least-squares
    fit degrees away). Returns (dtheta, residuals, information, mask)."""
    mask = mask.copy()
    thr = config.rotation_only_threshold_px / f
    d_rot = d
    for _ in range(config.rotation_only_rounds):
        idx = np.nonzero(mask)[0]
        keep = rotation_only_errors(d_rot, ra[idx], rb[idx]) < thr
        if keep.sum() < min_k:
            break
        mask[idx[~keep]] = False
        d_new = refine_rotation_only(d_rot, ra[mask], rb[mask])[0]
        done = keep.all() and abs(d_new - d_rot) < 1e-9
        d_rot = d_new
        if done:
            break
    d_rot, r_rot, info = refine_rotation_only(d_rot, ra[mask], rb[mask])
    return d_rot, r_rot, info, mask


def _ambiguous(b, d, sb, sd, corr, k, alt, inliers, sigma, f, config: RelPoseConfig, sac, diag
               ) -> RelativePoseEstimate:
    """The invalid "ambiguous" answer: both planar solutions with their own covariance."""
    b2, d2, mask2, fit2 = alt
    k2 = int(mask2.sum())
    cov2, _ = covariance_from_fit(fit2.result.JtJ, fit2.residuals, 2, config.min_noise_px / f)
    sb2, sd2, corr2 = cov_terms(cov2)
    alternatives = (PlanarAlternative(bearing_rad=b, dtheta_rad=d, sigma_bearing_rad=sb, sigma_dtheta_rad=sd,
                                      correlation=corr, num_inliers=k),
                    PlanarAlternative(bearing_rad=b2, dtheta_rad=d2, sigma_bearing_rad=sb2, sigma_dtheta_rad=sd2,
                                      correlation=corr2, num_inliers=k2))
    diag["alternatives"] = ((b, d), (b2, d2))  # the former untyped form, for older readers
    reason = (f"ambiguous: the inliers lie on one plane and two planar motions fit "
              f"(bearing {math.degrees(b):.1f} / {math.degrees(b2):.1f} deg, dtheta {math.degrees(d):.1f} / "
              f"{math.degrees(d2):.1f} deg; {k} / {k2} inliers)")
    return RelativePoseEstimate(valid=False, reason=reason, bearing_rad=math.nan, dtheta_rad=math.nan,
                                sigma_bearing_rad=math.nan, sigma_dtheta_rad=math.nan, correlation=0.0,
                                bearing_valid=False, inliers=inliers, num_inliers=k, model=MotionModel.PLANAR,
                                noise_px=sigma * f, sac_iterations=sac.iterations, alternatives=alternatives,
                                diagnostics=diag)

