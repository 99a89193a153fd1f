"""Model selection: does the planar model hold for this pair, or does the general (5-point) estimate answer?

After a planar fit, a 5-DOF fit is refined from it on the same matches. When its noise is clearly
lower (`mismatch_sigma_ratio`) or it explains clearly more matches (`mismatch_inlier_ratio`), or the
camera is known not to move in a plane (`planar_motion` False), a PoseLib 5-point LO-RANSAC seeded
with the planar estimate answers, reduced to (bearing, dtheta): the wide search for a clear mismatch,
the narrow one for a marginal one or an ambiguous single-plane start. When the planar model finds
(almost) no inliers, the 5-point RANSAC runs from scratch.
Records: docs/decisions/0015-mismatch-rule.md, 0016-wide-general-search.md,
0018-camera-planar-motion.md, 0020-match-weights.md.
"""

from __future__ import annotations

import logging
import math
from dataclasses import replace

import numpy as np

from . import kernels
from .general import (
    GeneralFit,
    estimate_general,
    fit_from_refinement,
    general_covariance,
    general_sampson,
    refine_general,
    refine_general_cauchy,
    refine_general_weighted,
)
from .planar_essential import planar_pose_to_Rt, rotation_parallax_px
from .relpose_config import RelPoseConfig
from .relpose_refine import (
    cov_terms,
    median,
    pure_rotation_reason,
    refine_general_cached,
    refine_general_compiled,
    refine_general_weighted_compiled,
    robust_sigma,
    tcost,
)
from .relpose_result import MotionModel, RelativePoseEstimate

log = logging.getLogger("frontend.geometry.relpose")


def mismatch_check(planar: RelativePoseEstimate, ra, rb, xa, xb, data, order, thr, f, config: RelPoseConfig, gcache,
                   w: np.ndarray | None = None) -> RelativePoseEstimate:
    """Compare the planar fit with a 5-DOF fit on the same matches; use the general one if clearly better.

    Works on all correspondences (a tilted camera's inliers may lie outside the planar candidates).
    An ambiguous planar result is re-examined too: if the planar model does not hold, its
    single-plane test is not trustworthy and the 5-point estimate decides.
    """
    cand = planar.diagnostics["_candidates"]
    diag = dict(planar.diagnostics)
    alts = [(a.bearing_rad, a.dtheta_rad) for a in planar.alternatives] if not planar.valid else None
    wide = diag.pop("_wide", None)  # (b, d, mask, sigma) at the wide threshold when the estimate is a tighter refit
    starts = list(alts) if alts else [(planar.bearing_rad, planar.dtheta_rad) if wide is None else wide[:2]]
    best = None
    for b0, d0 in starts:
        r_p = data.residuals(b0, d0)
        m0 = np.abs(r_p) < thr
        if not alts:
            m0 = np.zeros(xa.shape[0], dtype=bool)
            m0[cand[planar.diagnostics["planar_mask"] if wide is None else wide[2]]] = True
        R0, t0 = planar_pose_to_Rt(b0, d0)
        gen = refine_general_cached(b0, d0, m0, xa, xb, thr, f, config, gcache, 3)
        if not gen.valid:
            continue
        llr = (tcost(r_p, thr) - tcost(gen.residuals, thr)) / (gen.noise * gen.noise)
        ratio = gen.num_inliers / max(int(m0.sum()), 1)
        if best is None or tcost(gen.residuals, thr) < best[3]:
            best = (gen, llr, ratio, tcost(gen.residuals, thr), (R0, t0))
    if best is None:
        diag["general_reason"] = "5-DOF refinement failed"
        return replace(planar, diagnostics=diag)
    gen, llr, ratio, c_g, planar_Rt = best
    sigma_p = planar.noise_px / f if wide is None else wide[3]
    sigma_ratio = sigma_p / gen.noise if math.isfinite(sigma_p) else math.inf
    diag.update(general_inliers=gen.num_inliers, general_inlier_ratio=ratio, mismatch_llr=llr,
                mismatch_sigma_ratio=sigma_ratio, local_general=(gen.bearing_rad, gen.dtheta_rad))
    # a camera without planar motion takes the general estimate, except for an ambiguous single-plane
    # answer: it keeps the per-pair test (the general estimate would pick one of the two solutions).
    # The cost drop llr is reported, not tested (5-DOF models capture outliers near the threshold);
    # a NaN one counts as a mismatch.
    forced = not config.planar_motion and not alts
    if (not forced and not math.isnan(llr) and sigma_ratio <= config.mismatch_sigma_ratio
            and ratio <= config.mismatch_inlier_ratio):
        return replace(planar, mismatch_llr=llr, diagnostics=diag)
    # the planar inlier set may be poor (a tilted camera's planar residuals exceed the threshold):
    # a 5-point LO-RANSAC seeded with the planar estimate: the wide search for a clear mismatch, the
    # narrow one for a marginal mismatch and an ambiguous start
    marginal = (not forced and ratio <= config.general_wide_inlier_ratio
                and sigma_ratio <= config.general_wide_sigma_ratio)
    wide = config.general_wide and not alts
    if wide and marginal:
        diag["general_marginal"] = True
        wide = False
    diag["general_wide"] = wide
    if wide:
        seeded = wide_search(xa, xb, f, config.general_wide_iterations, planar_Rt, config)
    else:
        seeded = estimate_general(xa, xb, thr, focal_px=f, seed=config.seed, min_iterations=0,
                                  max_iterations=config.general_max_iterations,
                                  success_prob=config.general_success_prob, initial=planar_Rt,
                                  min_sigma=config.min_noise_px / f, with_covariance=False)
    if seeded.valid:
        gen = seeded
        diag["general_resampled"] = True
    log.debug("planar model mismatch (llr %.1f, general/planar inliers %.2f): using the 5-DOF estimate", llr, ratio)
    return _general_result(gen, ra, rb, xa, xb, order, llr, planar, diag, config, f, wide=wide, w=w)


def wide_search(xa, xb, f: float, max_it: int, planar_Rt, config: RelPoseConfig) -> GeneralFit:
    """The wide general search: a seeded 5-point LO-RANSAC at `general_wide_threshold_px` on a fixed random
    subset of at most `general_wide_subset` matches; its inliers re-selected over all matches."""
    n = xa.shape[0]
    sub = np.arange(n)
    if 0 < config.general_wide_subset < n:
        sub = np.sort(np.random.default_rng(config.seed).choice(n, config.general_wide_subset, replace=False))
    g_thr = config.general_wide_threshold_px / f
    seeded = estimate_general(xa[sub], xb[sub], g_thr, focal_px=f, seed=config.seed, min_iterations=0,
                              max_iterations=max_it, success_prob=config.general_success_prob,
                              initial=planar_Rt, min_sigma=config.min_noise_px / f, with_covariance=False,
                              trials_mult=config.general_wide_trials_mult)
    if seeded.valid and sub.shape[0] < n:
        r_all = general_sampson(seeded.R, seeded.t, xa, xb)
        seeded = fit_from_refinement(seeded.R, seeded.t, np.abs(r_all) < g_thr, r_all, config.min_noise_px / f,
                                     converged=True)
    return seeded


def general_from_scratch(planar: RelativePoseEstimate, xa, xb, order, thr, f, min_k,
                         config: RelPoseConfig) -> RelativePoseEstimate:
    """The unseeded 5-point estimate when the planar model explains (almost) nothing; `planar` if it does no better."""
    gen = estimate_general(xa, xb, thr, focal_px=f, seed=config.seed, min_iterations=config.general_min_iterations,
                           min_sigma=config.min_noise_px / f)
    if not gen.valid or gen.num_inliers < max(min_k, 2 * max(planar.num_inliers, 1)):
        return planar
    sb, sd, corr = cov_terms(gen.cov)
    return RelativePoseEstimate(valid=True, reason="", bearing_rad=gen.bearing_rad, dtheta_rad=gen.dtheta_rad,
                                sigma_bearing_rad=sb, sigma_dtheta_rad=sd, correlation=corr, bearing_valid=True,
                                inliers=np.sort(order[gen.inlier_mask]), num_inliers=gen.num_inliers,
                                model=MotionModel.GENERAL, noise_px=gen.noise * f,
                                sac_iterations=planar.sac_iterations, diagnostics={"planar_reason": planar.reason})


def _general_final(gen: GeneralFit, xa, xb, config: RelPoseConfig, f: float, wide: bool,
                   w: np.ndarray | None = None) -> tuple[GeneralFit, bool]:
    """The general estimate's final refinement and whether it is weighted: with match weights (and
    `general_match_weights`) the weighted Cauchy bundle after either search; otherwise the Cauchy
    bundle after the wide search, the truncated refit on the inliers of the tighter threshold after
    the narrow one (the planar path's `final_threshold_px`)."""
    if not config.general_final_refit:
        return gen, False
    if w is not None and config.general_match_weights:
        args = (gen.R, gen.t, xa, xb, w, config.general_wide_final_inlier_px / f, config.threshold_px / f)
        kw = dict(scale=config.general_wide_final_scale_px / f, rounds=config.general_wide_final_rounds,
                  min_sigma=config.min_noise_px / f)
        g_f = refine_general_weighted_compiled(*args, **kw) if config.compiled else refine_general_weighted(*args, **kw)
        return (g_f, True) if g_f.valid else (gen, False)
    if wide:
        g_f = refine_general_cauchy(gen.R, gen.t, xa, xb, config.general_wide_final_inlier_px / f,
                                    config.threshold_px / f, focal_px=f, scale=config.general_wide_final_scale_px / f,
                                    rounds=config.general_wide_final_rounds, min_sigma=config.min_noise_px / f)
        return (g_f if g_f.valid else gen), False
    if config.final_threshold_px is not None:
        # like the planar estimate: the reported pose from the inliers of the tighter threshold
        thr = config.threshold_px / f
        thr_f = min(max(config.final_threshold_px / f,
                        config.final_threshold_sigmas * robust_sigma(gen.residuals[gen.inlier_mask])), thr)
        m_f = np.abs(gen.residuals) < thr_f
        if m_f.sum() >= max(config.min_inliers, 6):
            if config.compiled:
                g_f = refine_general_compiled(gen.R, gen.t, xa, xb, m_f, thr_f, rounds=2,
                                              min_sigma=config.min_noise_px / f)
            else:
                g_f = refine_general(gen.R, gen.t, xa, xb, m_f, thr_f, focal_px=f, rounds=2,
                                     min_sigma=config.min_noise_px / f)
            if g_f.valid:
                gen = g_f
    return gen, False


def _general_result(gen: GeneralFit, ra, rb, xa, xb, order, llr: float, planar: RelativePoseEstimate, diag: dict,
                    config: RelPoseConfig, f: float, wide: bool = False, w: np.ndarray | None = None
                    ) -> RelativePoseEstimate:
    gen, weighted = _general_final(gen, xa, xb, config, f, wide, w)
    diag["general_pose"] = (gen.R, gen.t)  # the 5-DOF estimate (rotation, unit translation) the answer reduces
    diag["general_weighted"] = weighted
    m = gen.inlier_mask
    w_cov = w if weighted else None
    if config.compiled:
        cov, _ = kernels.general_covariance(np.ascontiguousarray(gen.R), np.ascontiguousarray(gen.t), xa, xb,
                                            np.nonzero(m)[0], config.min_noise_px / f,
                                            np.ones(xa.shape[0]) if w_cov is None else w_cov)
    else:
        cov, _ = general_covariance(gen.R, gen.t, xa[m], xb[m], config.min_noise_px / f,
                                    None if w_cov is None else w_cov[m])
    sb, sd, corr = cov_terms(cov)
    # the planar path's pure-rotation check on the general estimate: parallax left after removing its
    # rotation (a turn in place moves the camera only by its mount offset)
    par_med = median(rotation_parallax_px(gen.R, ra[m], rb[m], f))
    diag["parallax_px_median"] = par_med
    common = dict(valid=True, dtheta_rad=gen.dtheta_rad, sigma_dtheta_rad=sd, inliers=np.sort(order[m]),
                  num_inliers=gen.num_inliers, model=MotionModel.GENERAL, noise_px=gen.noise * f, mismatch_llr=llr,
                  sac_iterations=planar.sac_iterations, diagnostics=diag)
    if par_med < config.min_parallax_px:
        return RelativePoseEstimate(reason=pure_rotation_reason(par_med), bearing_rad=0.0, sigma_bearing_rad=math.pi,
                                    correlation=0.0, bearing_valid=False, **common)
    return RelativePoseEstimate(reason="", bearing_rad=gen.bearing_rad, sigma_bearing_rad=sb, correlation=corr,
                                bearing_valid=True, **common)
