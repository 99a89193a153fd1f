"""Planar relative pose between two images: the pipeline (seed slides 11-15; issue 3, issue 7 front end).

rays (level ideal frame) -> PROSAC over a minimal (2-point) or linear (3-point)
planar essential-matrix solver -> cheirality -> Levenberg-Marquardt on the
Sampson error over (bearing, dtheta) with re-selected inliers -> covariance ->
degeneracy checks (too few inliers, pure rotation) -> planar-model mismatch
check with a general 5-point fallback (`general.py`).

Output (`RelativePoseResult`) in body frame a (DESIGN.md): `bearing_rad` is the
direction from optical centre a to optical centre b, CCW from forward;
`dtheta_rad` = heading_b - heading_a. Scale is unobservable.

Mismatch rule (issue 7; numbers measured by `bench/relpose.py --mismatch-curve` and on rendered
views of the ideal and the realistic camera): after a planar fit, a 5-DOF fit is refined from it on
the same matches (`general.refine_general`: PoseLib bundle adjustment, truncated Sampson loss,
inliers re-selected over all matches; no sampling, so it is cheap). Two statistics compare them:
the noise ratio sigma_planar / sigma_general of their inliers (ideal camera: median 1.01, p90 1.15;
realistic camera after tilt calibration, 0.3 deg floor jitter: p10 1.12, median 2.6) and the drop
of the truncated Sampson cost over all matches in noise variances, llr = (C_planar - C_general) /
sigma^2 (ideal: median 43, p90 168; realistic: p10 106, median 1900). When the ratio exceeds
`mismatch_sigma_ratio`, or the general fit has `mismatch_inlier_ratio` times the planar inliers
(gross tilt: the planar inliers are a small consistent subset; ideal camera p90 1.06, synthetic
planar pair with 50 % outliers 1.18), (or llr exceeds `mismatch_llr_threshold`, off by default: with many outliers
the 3 extra degrees of freedom capture outliers near the threshold, measured llr = 339 on an exactly
planar synthetic pair with 50 % outliers), the planar model does not hold: a PoseLib 5-point
LO-RANSAC seeded with the planar estimate gives the general estimate, reduced to (bearing, dtheta)
with its covariance, and the result says model="general". A clear mismatch gets the wide search
(2000 iterations at 1.0 px on at most 500 matches, then a Cauchy-loss bundle on all of them:
`RelPoseConfig.general_wide_*`), a marginal one (general/planar inliers <= 1.03 and noise ratio
<= 1.2, the ideal camera's false positives) and an "ambiguous" single-plane result the narrow
one (100 iterations at 1.5 px, truncated refit). An "ambiguous" planar result goes through the
same test (its single-plane test is not trustworthy when the model does not hold).
Measured (session 4): the wide search everywhere (session 3, b962c36) broke the default room
mission (a target 1.12 m off, 4/6 graph edges); on the relpose calls recorded in that run and
in a good one, with truth (808 calls), it made more wrong answers than the narrow search where it
ran from an ambiguous single-wall start or a marginal mismatch (e.g. a triplet step 0.3 m apart:
direction 3.6 -> 23 deg, rotation 0.7 -> 5.3 deg), while the gated wide search gave 55 wrong
answers of 382 scorable calls vs 56 for the narrow one and the default mission ran 4/4 targets,
0.009 m, 6/6 edges (`RelPoseConfig` docstring: the threshold of the wide search). When the planar
model finds (almost) no inliers, the 5-point RANSAC runs from scratch.

Camera-level rule (issue 7, session 9): the per-pair test misses a planar-looking wrong basin now and
then (on the realistic camera 31 of 600 evaluations kept the planar model, median direction error
1.8 deg). When the camera's tilt calibration measured the floor tilting under the robot
(`frontend.calibration.floor_tilt`, `RelPoseConfig.planar_motion` False), the planar model cannot
hold to the pixel noise anywhere, and every planar answer is replaced by the general estimate (an
ambiguous single-plane one excepted: it stays ambiguous unless the per-pair test finds a mismatch).

Speed (issue 3 asks for <= 0.25 x OpenCV USAC_MAGSAC and <= 0.1 x PoseLib): the Sampson terms of
all matches are precomputed once (`planar_essential.SampsonData`), the 2-point solver is
closed-form, and the hot loops are compiled with numba (`kernels.py`: the PROSAC loop with solver
and scoring, the refinement rounds with cheirality and re-selection, the 5-DOF truncated-Sampson
refinement that replaces PoseLib's `refine_relative_pose` in the plane and mismatch tests, the
plane homography, the parallax median); `RelPoseConfig.compiled=False` runs the numpy/PoseLib
references (tests/geometry/test_kernels.py compares them). The 5-DOF refinement of the plane test
is continued (not repeated) by the mismatch test. Measured on the 120 cached rendered evaluations
(best of 3, ms per call, medians): whole call 3.1 (numpy) -> 1.0 (compiled); PROSAC 0.9 -> 0.15,
refinement rounds 0.9 -> 0.1, plane test 1.4 -> 0.3, mismatch test 0.35 -> 0.15. First use in a
fresh checkout compiles for about 20-40 s (numba's cache in __pycache__ then loads in about 1 s).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np

from .general import (GeneralFit, estimate_general, fit_from_refinement, general_covariance, general_sampson,
                      refine_general, refine_general_cauchy, refine_general_weighted)
from .planar_essential import (SampsonData, fit_planar_homography, homography_planar_poses, normalise_rays,
                               parallax_px, planar_pose_to_Rt, rotation_parallax_px, solve_2pt_closed, solve_3pt_linear, transfer_errors,
                               triangulate_depths, wrap_angle)
from .prosac import CallableProblem, SacConfig, Sampler, run_sac, run_sac_2pt_compiled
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
    refine_rounds: refinement / inlier re-selection rounds after sampling.
    candidate_factor: after sampling, only matches with Sampson error < factor * threshold of the
        sampled model are refined (speed; the plane and mismatch tests use all matches).
    sac_threshold_factor: sampling threshold relative to `threshold_px`.
    mismatch_check, mismatch_sigma_ratio, mismatch_llr_threshold: see the module docstring.
    general_max_iterations, general_success_prob: the seeded 5-point LO-RANSAC of the general path
        (the narrow search: at `threshold_px` on all matches); general_min_iterations: the unseeded one
        when the planar model finds nothing.
    general_wide, general_wide_*: the wide general search (session 3, b962c36), used instead of the
        narrow one when on: a seeded 5-point LO-RANSAC at `general_wide_threshold_px` on a fixed random
        subset of at most `general_wide_subset` matches (`general_wide_iterations`, PoseLib's
        `dyn_num_trials_mult` = `general_wide_trials_mult`), then a Cauchy-loss bundle on all matches
        (`general.refine_general_cauchy`, `general_wide_final_*`). Only for a clear mismatch: a
        marginal one (general/planar inliers <= `general_wide_inlier_ratio` and noise ratio <=
        `general_wide_sigma_ratio`: the ideal camera's false positives) gets the narrow search, or
        `general_marginal_iterations` of the wide one if > 0; an ambiguous single-plane result
        (two planar solutions) gets the wide search only if `general_wide_ambiguous`.
        Measured (session 4; 360 cached realistic-camera evaluations of bench-like pairs, median dir /
        rot deg, ms; PoseLib 0.200 / 0.104): narrow search only 0.211 / 0.139, 4.3 ms; wide everywhere
        (b962c36) 0.187 / 0.120; gated as here at 1.0 px 0.195 / 0.121, 5.2 ms (wide also from ambiguous
        starts 0.191 / 0.120); at 1.25 px 0.197 / 0.108, 4.7 ms; at 1.5 px 0.203 / 0.121. On the relpose
        calls of a realistic-camera mission (small world, tilt calibrated; 117 calls with >= 20 true
        inliers, truth from the log): wrong answers (dir > 10 or rot > 2 deg) narrow 10, gated wide at
        1.0 px 13 (single-wall views where its search found a wrong solution with as many inliers),
        1.25 px 11, 1.5 px 11. But on the full `bench/relpose.py --camera realistic` (200 pairs) 1.0 px
        gave 0.238 / 0.133 and 1.25 px 0.250 / 0.142 (PoseLib 0.222 / 0.139), and two default room
        missions at 1.25 px recorded the targets 0.031 / 0.042 m off (median; 6/6 edges) against
        0.009 m in five at 1.0 px: 1.0 px is kept. Running both searches and keeping the lower
        truncated cost: the same medians, 10 wrong, but 0.30 x PoseLib's time.
        general_sigma_bearing_check: a general result whose bearing sigma exceeds
        `max_sigma_bearing_rad` reports no bearing (as the planar path does).
    plane_test_factor, plane_sign_test_z, plane_sign_test_c: when the inliers fit a vertical plane's
        homography (median transfer error < factor * threshold), the homography's other planar
        decomposition is refined too; a refined alternative within `plane_merge_deg` of the current
        solution (bearing and dtheta) is the same answer; otherwise one solution wins when the
        correspondences only it explains outnumber the other's by z * sqrt(sum) + c (a sign test;
        measured on 319 one-right single-plane decisions of the bench's ideal-camera views: z = 2, c = 1
        decides 28 % with none wrong, z = 1.5, c = 1 36 % with 1 wrong, z = 3, c = 2 21 %), or the
        5-DOF refinements started from both converge to one solution, or the truncated Sampson cost of
        one 5-DOF refinement is lower by `plane_cost_test` noise variances (see `_plane_choice_general`),
        else the result is "ambiguous" with both solutions in diagnostics["alternatives"].
    plane_cost_needs_counts: the cost test also needs the off-plane counts to lean its way (off).
    final_threshold_px: the sampling, the plane test and the mismatch test work at `threshold_px`
        (their statistics are measured with it); the reported estimate is then refined again on the
        inliers of this tighter threshold (None: off), the general one too if `general_final_refit`;
        never below `final_threshold_sigmas` times the noise (1.4826 MAD of the wide fit's residuals),
        nor above `threshold_px` (synthetic Gaussian 0.5 px noise: no tightening, so the estimate stays
        efficient: a fixed 1.0 px gave 1.33 x the CRLB instead of 1.17).
        Measured (medians, dir/rot deg; fixed 1.0 px): bench ideal-camera stream (600 evaluations)
        0.386/0.189 -> 0.377/0.167 (0.8 px: 0.340/0.158); 120 cached realistic-camera evaluations
        0.440/0.349 -> 0.327/0.243 (0.8 px: 0.422/0.265, 1.2 px: 0.338/0.286); with the 3-sigma
        (MAD) floor, PROSAC seeds 0/1/2: ideal 1.0 px 0.350/0.166, 0.384/0.206, 0.381/0.183; 0.9 px
        0.325/0.169, 0.358/0.185, 0.354/0.181 (realistic 0.341/0.217 -> 0.327/0.186); synthetic
        1.10 x CRLB (the floor: no tightening).
    general_match_weights: with match weights, the general estimate's final refinement is the Cauchy
        bundle on the weighted residuals w_i r_i (the planar path's weights; inliers |w_i r_i| < 1.0 px,
        re-selected 3 times), after the wide and the narrow search alike, and its covariance is the
        weighted one. Measured on the 564 general answers of 600 cached realistic-camera evaluations
        (`bench/relpose.py --camera realistic`'s pose stream; medians dir / rot deg): unweighted
        0.221 / 0.119, weighted 0.209 / 0.121 (PoseLib 0.219 / 0.134); narrow-search answers alone
        1.40 -> 0.63 deg direction. Ideal camera, 92 general answers: 0.654 / 0.587 -> 0.543 / 0.722.
    planar_motion: False when the planar model is known not to hold for the camera (its calibration
        measured the floor tilting under the robot: `PinholeCamera.planar_motion`, set by
        `frontend.calibration.TiltCalibration.apply`): every planar answer is then treated as a clear
        mismatch and replaced by the general estimate (wide search), except an ambiguous single-plane
        answer, which keeps the per-pair test (the 5-point estimate would pick one of its two solutions).
        Measured on the 600 cached realistic evaluations: per-pair test 0.237 / 0.141 (31 answers stay
        planar, median direction error 1.8 deg), general for all 0.212 / 0.122, for all but the 5
        ambiguous 0.213 / 0.123 (PoseLib 0.222 / 0.139). 40 paired homing replays from each of two
        realistic two_rooms missions' poses: per-pair test 28 and 26 arrivals, general 29 and 26, no false
        goal in either.
    compiled: run the numba kernels (`kernels.py`); False runs their numpy/PoseLib references
        (same decisions; PROSAC draws from another random stream).
    match_weights, match_weight_min, match_weight_max: with a per-match `noise_scale` (the caller's
        localisation noise, e.g. `features.Matches.noise_scale` from the keypoint sizes), the planar
        estimate's final refit is weighted least squares: residual i weighted by w_i = median(scale) /
        scale_i clipped to [min, max] (no match counts more than 16 x or less than a sixteenth of the
        median one; SIFT's sizes give w in about [0.2, 1.5]); the gate of the final inliers is then
        0.9 px / w_i. Sampling and the plane and mismatch
        tests stay unweighted (their statistics were measured so). Measured on 124 rendered ideal-camera
        pairs (0 % outliers, planar answers, keypoint-size model of `features.MATCH_NOISE_FLOOR_PX`):
        direction median 0.199 -> 0.163 deg, rotation 0.087 -> 0.063 deg (`bench/relpose.py`: figures
        with and without, `ours_unweighted`).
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
    mismatch_llr_threshold: float = math.inf  # off: 5-DOF models capture outliers near the threshold
    mismatch_sigma_ratio: float = 1.1
    mismatch_inlier_ratio: float = 1.3
    general_max_iterations: int = 100
    general_success_prob: float = 0.99
    general_wide: bool = True
    general_wide_iterations: int = 2000
    general_wide_trials_mult: float = 1.5
    general_wide_threshold_px: float = 1.0
    general_wide_subset: int = 500
    general_wide_inlier_ratio: float = 1.03
    general_wide_sigma_ratio: float = 1.2
    general_wide_ambiguous: bool = False
    general_marginal_iterations: int = 0
    general_wide_final_inlier_px: float = 1.0
    general_wide_final_scale_px: float = 0.5
    general_wide_final_rounds: int = 3
    general_sigma_bearing_check: bool = False
    candidate_factor: float = 4.0
    sac_threshold_factor: float = 1.0
    general_min_iterations: int = 100
    plane_sign_test_z: float = 2.0
    plane_sign_test_c: float = 1.0
    plane_cost_test: float = 40.0
    plane_merge_deg: float = 1.0
    plane_cost_needs_counts: bool = False
    plane_test_factor: float = 3.0
    compiled: bool = True
    match_weights: bool = True
    match_weight_min: float = 0.25
    match_weight_max: float = 4.0
    final_threshold_px: float | None = 0.9
    final_threshold_sigmas: float = 3.0
    general_final_refit: bool = True
    general_match_weights: bool = True
    planar_motion: bool = True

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

    def for_camera(self, camera) -> "RelPoseConfig":
        """This config with the camera's `planar_motion` (a camera whose calibration measured a tilting
        floor turns the planar model off; a planar camera leaves the config as it is)."""
        return self if getattr(camera, "planar_motion", True) else replace(self, planar_motion=False)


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
    mismatch_llr: the cost-drop statistic (see module docstring); NaN when not computed;
        diagnostics["mismatch_sigma_ratio"] is the deciding noise ratio.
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
    mismatch_llr: float = math.nan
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


def _eig2(S: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues of a symmetric 2x2 matrix (closed form; NaN in -> NaN out)."""
    a, b, d = float(S[0, 0]), float(S[0, 1]), float(S[1, 1])
    m, r = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    return np.array([m - r, m + r])


def _median(a: np.ndarray) -> float:
    """np.median of a 1-D array without its generic overhead (partition)."""
    n = a.shape[0]
    if n == 0:
        return math.nan
    k = n // 2
    if n % 2:
        return float(np.partition(a, k)[k])
    p = np.partition(a, (k - 1, k))
    return 0.5 * float(p[k - 1] + p[k])


def _cov_terms(cov: np.ndarray) -> tuple[float, float, float]:
    sb = math.sqrt(max(float(cov[0, 0]), 0.0))
    sd = math.sqrt(max(float(cov[1, 1]), 0.0))
    corr = float(cov[0, 1] / (sb * sd)) if sb > 0 and sd > 0 else 0.0
    return sb, sd, max(-1.0, min(1.0, corr))


def estimate_planar_relative_pose(rays_a: np.ndarray, rays_b: np.ndarray, *, order: np.ndarray | None = None,
                                  noise_scale: np.ndarray | None = None,
                                  config: RelPoseConfig = RelPoseConfig()) -> RelativePoseResult:
    """Planar relative pose from (N, 3) unit bearing vectors of matched features in the level ideal frames.

    Args:
        rays_a, rays_b: (N, 3) rays of image a and b (OpenCV axes: z forward, x right, y down),
            from `PinholeCamera.pixels_to_ideal_rays`; row k of both is one correspondence.
        order: optional (N,) permutation, best match first (PROSAC); default: input order is best-first.
        noise_scale: optional (N,) relative localisation noise per correspondence (any unit, > 0;
            `features.Matches.noise_scale`): weights of the final refit (`RelPoseConfig.match_weights`).
        config: `RelPoseConfig`.
    Raises:
        ValueError: shapes differ, NaN/inf coordinates, rays behind the camera, a noise scale that is
            not (N,) finite and > 0.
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
    w = _match_weights(noise_scale, n_all, config)
    if w is not None:
        w = w[order]
    f = float(config.focal_px)
    thr = config.threshold_px / f
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    m = 2 if config.solver is Solver.TWO_POINT else 3
    min_k = max(config.min_inliers, m)

    if _use_kernels(config):
        from . import kernels

        D, F = kernels.sampson_rows(xa, xb)
        data = SampsonData(None, None, D=D, F=F)
    else:
        data = SampsonData(xa, xb)
    gcache: dict = {}  # 5-DOF refinements by start (planar pose, inlier mask): shared by the plane and mismatch tests
    planar = _planar_fit(ra, rb, xa, xb, data, order, thr, f, m, min_k, config, gcache, w)
    if not config.mismatch_check:
        return planar
    if not planar.valid and planar.num_inliers < min_k and not planar.reason.startswith("too few matches"):
        # the planar model explains (almost) nothing: maybe the camera is far from level
        return _general_from_scratch(planar, xa, xb, order, thr, f, min_k, config)
    if (planar.valid and planar.bearing_valid) or planar.diagnostics.get("alternatives"):
        return _mismatch_check(planar, ra, rb, xa, xb, data, order, thr, f, config, gcache, w)
    return planar


def _match_weights(noise_scale, n: int, config: RelPoseConfig) -> np.ndarray | None:
    """(N,) weights median(scale) / scale clipped to the config's range, or None (unweighted)."""
    if noise_scale is None:
        return None
    s = np.asarray(noise_scale, dtype=float)
    if s.shape != (n,):
        raise ValueError(f"noise_scale must be ({n},), one per correspondence, got shape {s.shape}")
    if not np.all(np.isfinite(s)) or np.any(s <= 0):
        raise ValueError("noise_scale must be finite and > 0 for every correspondence")
    if not config.match_weights or n == 0:
        return None
    return np.clip(_median(s) / s, config.match_weight_min, config.match_weight_max)


def _planar_fit(ra, rb, xa, xb, data, order, thr, f, m, min_k, config, gcache, w=None) -> RelativePoseResult:
    sac_cfg = SacConfig(threshold=thr * config.sac_threshold_factor, sampler=config.sampler,
                        max_iterations=config.max_iterations, confidence=config.confidence, seed=config.seed)
    if config.solver is Solver.TWO_POINT and _use_kernels(config):
        sac = run_sac_2pt_compiled(xa, xb, data.D, data.F, sac_cfg)
    else:
        solver = solve_2pt_closed if config.solver is Solver.TWO_POINT else solve_3pt_linear
        problem = CallableProblem(m, ra.shape[0], lambda s: solver(xa, xb, s), data.sq)
        sac = run_sac(problem, sac_cfg)
    if sac.model is None:
        return _invalid(f"no planar model: {sac.reason}", sac_iterations=sac.iterations)
    b, d = float(sac.model[0]), float(sac.model[1])
    mask = sac.inlier_mask
    if int(mask.sum()) < min_k:
        return _invalid(f"too few inliers ({int(mask.sum())} < {min_k})", sac_iterations=sac.iterations)
    # everything after sampling works on the candidates near the model (the far outliers cannot
    # become inliers of a refined or alternative model, and cost every later step their share)
    full = (ra, rb, xa, xb, order)
    if _use_kernels(config):
        from . import kernels

        r_sac = kernels.sampson_res(data.D, data.F, b, d)
        cand = np.nonzero(np.abs(r_sac) < config.candidate_factor * thr)[0]
    else:
        cand = np.nonzero(data.sq(sac.model[None, :])[0] < (config.candidate_factor * thr) ** 2)[0]
    ra, rb, xa, xb, order, mask = ra[cand], rb[cand], xa[cand], xb[cand], order[cand], mask[cand]
    data_c = data.subset(cand)

    # pure rotation / identical images: parallax after removing the rotation
    pure_rotation = _parallax_median(d, ra, rb, mask, f, config) < config.min_parallax_px
    b, d, mask, fit = _refine_rounds(b, d, mask, ra, rb, data_c, thr, pure_rotation, config, m)
    ambiguous_alt = None
    plane_events: list = []
    if not pure_rotation and mask.sum() >= min_k:
        # the alternative of a plane may explain points outside the candidates: use all data here
        mask_full = np.zeros(full[0].shape[0], dtype=bool)
        mask_full[cand[mask]] = True
        b2, d2, mask2, fit2, ambiguous_alt = _resolve_plane_ambiguity(b, d, mask_full, fit, *full[:4], data, thr, f,
                                                                      m, config, gcache, plane_events)
        if fit2 is not fit:  # switched to the alternative: new candidates around it
            b, d, fit = b2, d2, fit2
            cand = np.nonzero(np.abs(data.residuals(b, d)) < config.candidate_factor * thr)[0]
            ra, rb, xa, xb, order = (a[cand] for a in full)
            mask = mask2[cand]
            data_c = None
    k = int(mask.sum())
    if k < min_k or fit is None:
        return _invalid(f"too few inliers after refinement ({k} < {min_k})", sac_iterations=sac.iterations)
    ref = fit.result
    b, d = ref.bearing_rad, ref.dtheta_rad
    cov, sigma = covariance_from_fit(ref.JtJ, ref.residuals, 2, config.min_noise_px / f)
    inliers = np.sort(order[mask])
    ev = _eig2(ref.JtJ)
    if not np.all(np.isfinite(ev)) or ev[-1] <= 0:
        return _invalid("degenerate configuration: correspondences carry no information on the planar motion",
                        sac_iterations=sac.iterations)
    sb, sd, corr = _cov_terms(cov)
    par_med = _parallax_median(d, ra, rb, mask, f, config)
    pure_rotation = par_med < config.min_parallax_px
    diag = {"parallax_px_median": par_med, "sac_hypotheses": sac.num_hypotheses, "prosac_subset": sac.subset_size,
            "planar_mask": mask, "_candidates": cand, "plane_events": plane_events}
    if ambiguous_alt is not None and not pure_rotation:
        b2, d2, k2 = ambiguous_alt
        diag["alternatives"] = ((b, d), (b2, d2))
        diag["_candidates"] = cand
        return RelativePoseResult(
            False, (f"ambiguous: the inliers lie on one plane and two planar motions fit "
                    f"(bearing {math.degrees(b):.1f} / {math.degrees(b2):.1f} deg, dtheta {math.degrees(d):.1f} / "
                    f"{math.degrees(d2):.1f} deg; {k} / {k2} inliers)"),
            b, d, sb, sd, corr, False, inliers, k, "planar", noise_px=sigma * f,
            sac_iterations=sac.iterations, diagnostics=diag)

    if config.final_threshold_px is not None and not pure_rotation:
        # the tests above and the mismatch test use the wide threshold (their statistics are measured
        # with it); the reported estimate comes from the inliers of a tighter one
        diag["_wide"] = (b, d, mask, sigma)
        thr_f = min(max(config.final_threshold_px / f, config.final_threshold_sigmas * _robust_sigma(fit.residuals)), thr)
        data_f = data_c if data_c is not None else data.subset(cand)
        if w is not None:
            data_f = data_f.weighted(w[cand])  # weighted least squares; the gate thr_f / w_i per match
        m_f = np.abs(data_f.residuals(b, d)) < thr_f
        if m_f.sum() >= min_k:
            b_f, d_f, mask_f, fit_f = _refine_rounds(b, d, m_f, ra, rb, data_f, thr_f, False, config, m)
            if fit_f is not None and mask_f.sum() >= min_k:
                cov_f, sigma_f = covariance_from_fit(fit_f.result.JtJ, fit_f.residuals, 2, config.min_noise_px / f)
                ev_f = _eig2(fit_f.result.JtJ)
                if np.all(np.isfinite(ev_f)) and ev_f[-1] > 0:
                    b, d, mask, sigma, ev = b_f, d_f, mask_f, sigma_f, ev_f
                    sb, sd, corr = _cov_terms(cov_f)
                    k = int(mask.sum())
                    inliers = np.sort(order[mask])
    if pure_rotation or sb > config.max_sigma_bearing_rad or ev[0] <= 1e-12 * ev[-1]:
        # bearing unobservable: fit dtheta alone to the de-rotated rays
        d_rot, r_rot, info = refine_rotation_only(d, ra[mask], rb[mask])
        if info <= 0:
            return _invalid("degenerate configuration: no information on the rotation", sac_iterations=sac.iterations)
        dof = max(r_rot.shape[0] - 1, 1)
        s_rot = max(math.sqrt(float(r_rot @ r_rot) / dof), config.min_noise_px / f)
        sd_rot = s_rot / math.sqrt(info)
        why = _pure_rotation_reason(par_med) if pure_rotation else _degenerate_bearing_reason(sb, config)
        return RelativePoseResult(True, why, 0.0, d_rot, math.pi, sd_rot, 0.0, False, inliers, k, "planar",
                                  noise_px=s_rot * f, sac_iterations=sac.iterations, diagnostics=diag)
    return RelativePoseResult(True, "", b, d, sb, sd, corr, True, inliers, k, "planar", noise_px=sigma * f,
                              sac_iterations=sac.iterations, diagnostics=diag)


def _resolve_plane_ambiguity(b, d, mask, fit, ra, rb, xa, xb, data, thr, f, m, config, gcache, events=None):
    """If the inliers fit one vertical plane, refine the homography's other planar decomposition and decide.

    events: a list that receives one record per refined alternative (the statistics the decision
    used; `bench/relpose.py --plane-curve` turns them into decision curves against the truth).
    """
    ambiguous_alt = None
    if events is None:
        events = []
    keep_thr = config.plane_test_factor * config.threshold_px / f
    if _use_kernels(config):
        from . import kernels

        H, herr = kernels.plane_fit(xa, xb, np.nonzero(mask)[0], keep_thr, 2)
    else:
        H, herr = _plane_homography_reference(xa[mask], xb[mask], keep_thr)
    if not _median(herr) < keep_thr:
        return b, d, mask, fit, None
    for ab, ad in homography_planar_poses(H):
        if log.isEnabledFor(logging.DEBUG):
            log.debug("plane: homography pose (%.2f, %.2f) deg, current (%.2f, %.2f)", math.degrees(ab),
                      math.degrees(ad), math.degrees(b), math.degrees(d))
        if _angle_close(ad, d) and (_angle_close(ab, b) or _angle_close(ab + math.pi, b)):
            continue
        m_alt = mask | (np.abs(data.residuals(ab, ad)) < thr)
        b2, d2, mask2, fit2 = _refine_rounds(ab, ad, m_alt, ra, rb, data, thr, False, config, m, rounds=2)
        merge = math.radians(config.plane_merge_deg)
        if fit2 is None or (_angle_close(b2, b, merge) and _angle_close(d2, d, merge)):
            continue  # converged back to (or within the noise of) the current solution: one answer
        # sign test on the correspondences only one of the two explains (the off-plane points)
        only1, only2 = int(np.count_nonzero(mask & ~mask2)), int(np.count_nonzero(mask2 & ~mask))
        margin = config.plane_sign_test_z * math.sqrt(only1 + only2) + config.plane_sign_test_c
        ev = {"pose1": (b, d), "pose2": (b2, d2), "only1": only1, "only2": only2, "llr": math.nan}
        events.append(ev)
        if only2 - only1 >= margin:
            ev["decision"] = "sign: 2"
            b, d, mask, fit = b2, d2, mask2, fit2
            continue
        if only1 - only2 >= margin:
            ev["decision"] = "sign: 1"
            continue
        # then the 5-DOF refinements of both: small non-planar errors (mount, floor, renderer) bias the
        # planar costs, the general ones absorb them (measured: decides 9 of 9 rendered room views)
        choice, lean, ev["llr"] = _plane_choice_general(b, d, mask, b2, d2, mask2, xa, xb, thr, f, config, gcache,
                                                        only2 - only1)
        ev["decision"] = f"cost: {choice}"
        if log.isEnabledFor(logging.DEBUG):
            log.debug("plane alternative (%.1f, %.1f) deg vs (%.1f, %.1f): only-inliers %d vs %d, general choice %s",
                      math.degrees(b2), math.degrees(d2), math.degrees(b), math.degrees(d), only2, only1, choice)
        if choice == 2:
            b, d, mask, fit = b2, d2, mask2, fit2
        elif choice == 0:
            # undecided: the solution the 5-DOF costs lean to goes first (measured: right in 77 % of the
            # bench's one-right single-plane cases, see `_plane_choice_general`)
            if lean == 2:
                ambiguous_alt = (b, d, int(mask.sum()))
                b, d, mask, fit = b2, d2, mask2, fit2
            else:
                ambiguous_alt = (b2, d2, int(mask2.sum()))
    return b, d, mask, fit, ambiguous_alt


def refine_general_compiled(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray, mask: np.ndarray,
                            threshold: float, *, rounds: int = 2, min_sigma: float = 1e-5,
                            max_iterations: int = 30) -> GeneralFit:
    """`general.refine_general` (PoseLib's truncated-loss bundle) with the compiled 5-DOF LM (`kernels.lm_general`).

    Same cost, same rounds of re-selection, same outputs (no covariance); the optimiser's path differs
    (Marquardt damping, numerical Jacobian), the minimum is the same (tests/geometry/test_kernels.py).
    """
    from . import kernels

    R, t, m, r, done = kernels.refine_general_rounds(np.ascontiguousarray(R0, dtype=float),
                                                     np.ascontiguousarray(t0, dtype=float), xa, xb, mask,
                                                     float(threshold), int(rounds), int(max_iterations),
                                                     np.ones(xa.shape[0]), 0.0, float(threshold))
    return fit_from_refinement(R, t, m, r, min_sigma, converged=bool(done))


def refine_general_weighted_compiled(R0: np.ndarray, t0: np.ndarray, xa: np.ndarray, xb: np.ndarray,
                                     weights: np.ndarray, inlier_thr: float, threshold: float, *, scale: float,
                                     rounds: int = 3, min_sigma: float = 1e-5, max_iterations: int = 30) -> GeneralFit:
    """`general.refine_general_weighted` (weighted Cauchy bundle) with the compiled LM (`kernels.lm_general`)."""
    from . import kernels

    R0 = np.ascontiguousarray(R0, dtype=float)
    t0 = np.ascontiguousarray(t0, dtype=float) / float(np.linalg.norm(t0))
    w = np.ascontiguousarray(weights, dtype=float)
    m0 = np.abs(w * kernels.general_res(R0, t0, xa, xb, np.arange(xa.shape[0]))) < inlier_thr
    R, t, _m, r, done = kernels.refine_general_rounds(R0, t0, xa, xb, m0, math.inf, int(rounds), int(max_iterations),
                                                      w, float(scale * scale), float(inlier_thr))
    return fit_from_refinement(R, t, np.abs(r) < threshold, r, min_sigma, converged=bool(done))


def _plane_homography_reference(xam: np.ndarray, xbm: np.ndarray, keep_thr: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertical-plane homography of the inliers and its transfer errors (numpy reference of `kernels.plane_fit`)."""
    H, herr = fit_planar_homography(xam, xbm)
    used = None  # the points the current H was fitted on (None: all)
    for _ in range(2):  # the linear fit is not robust: refit on the points it transfers well
        keep = herr < keep_thr
        if keep.sum() < 8:
            break
        if (used is None and keep.all()) or (used is not None and np.array_equal(keep, used)):
            break  # the refit would use the same points: the same H
        H, _ = fit_planar_homography(xam[keep], xbm[keep])
        herr = transfer_errors(H, xam, xbm)
        used = keep
    return H, herr


def _refine_general_cached(b, d, m, xa, xb, thr, f, config, gcache, rounds: int) -> GeneralFit:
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
    if _use_kernels(config):
        gen = refine_general_compiled(R, t, xa, xb, m, thr, rounds=rounds_left, min_sigma=config.min_noise_px / f)
    else:
        gen = refine_general(R, t, xa, xb, m, thr, focal_px=f, rounds=rounds_left, min_sigma=config.min_noise_px / f)
    gcache[key] = (gen, rounds)
    return gen


def _plane_choice_general(b1, d1, m1, b2, d2, m2, xa, xb, thr, f, config, gcache, only_diff: int = 0) -> tuple[int, int, float]:
    """(choice, lean): choice 1 or 2 is the planar solution the general refinements prefer, 0 undecided;
    lean (1 or 2) is the one with the lower 5-DOF cost even when undecided; llr the cost difference
    (C1 - C2) / sigma^2 (NaN when not computed).

    Measured on the ideal camera's rendered views (319 single-plane decisions with exactly one right
    answer, the `bench/relpose.py` pose stream): |llr| > 40 decides 77 % and is wrong in 15 % of those
    (> 100: 57 %, 10 % wrong; > 100 with off-plane counts only_diff leaning the same way: 45 %, 5.5 %
    wrong). The default decides at 40 (an undecided plane counts as a failure, a coin flip would be
    wrong in half); `plane_cost_needs_counts` asks for agreeing counts too (measured: 20 % of the
    bench's answers "ambiguous" at 100 instead of 11 %).
    """
    g1, g2 = (_refine_general_cached(b, d, m, xa, xb, thr, f, config, gcache, 2) for b, d, m in ((b1, d1, m1), (b2, d2, m2)))
    if not (g1.valid and g2.valid):
        return 0, 1, math.nan
    if _angle_close(g1.bearing_rad, g2.bearing_rad, math.radians(1.0)) and _angle_close(g1.dtheta_rad, g2.dtheta_rad,
                                                                                      math.radians(0.5)):
        # both converge to one general solution: the planar one nearer to it
        e1 = abs(math.remainder(g1.bearing_rad - b1, 2 * math.pi)) + abs(math.remainder(g1.dtheta_rad - d1, 2 * math.pi))
        e2 = abs(math.remainder(g1.bearing_rad - b2, 2 * math.pi)) + abs(math.remainder(g1.dtheta_rad - d2, 2 * math.pi))
        return (1, 1, math.nan) if e1 <= e2 else (2, 2, math.nan)
    c1 = float(np.minimum(g1.residuals ** 2, thr * thr).sum())
    c2 = float(np.minimum(g2.residuals ** 2, thr * thr).sum())
    llr = (c1 - c2) / (min(g1.noise, g2.noise) ** 2)
    agree = not config.plane_cost_needs_counts
    lean = 2 if llr > 0 else 1
    if llr > config.plane_cost_test and (agree or only_diff > 0):
        return 2, lean, llr
    if llr < -config.plane_cost_test and (agree or only_diff < 0):
        return 1, lean, llr
    return 0, lean, llr


def _tcost(r: np.ndarray, thr: float) -> float:
    return float(np.minimum(r * r, thr * thr).sum())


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
        g_f = refine_general_weighted_compiled(*args, **kw) if _use_kernels(config) else refine_general_weighted(*args, **kw)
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
                        config.final_threshold_sigmas * _robust_sigma(gen.residuals[gen.inlier_mask])), thr)
        m_f = np.abs(gen.residuals) < thr_f
        if m_f.sum() >= max(config.min_inliers, 6):
            if _use_kernels(config):
                g_f = refine_general_compiled(gen.R, gen.t, xa, xb, m_f, thr_f, rounds=2,
                                              min_sigma=config.min_noise_px / f)
            else:
                g_f = refine_general(gen.R, gen.t, xa, xb, m_f, thr_f, focal_px=f, rounds=2,
                                     min_sigma=config.min_noise_px / f)
            if g_f.valid:
                gen = g_f
    return gen, False


def _general_result(gen: GeneralFit, ra, rb, xa, xb, order, llr: float, planar: RelativePoseResult, diag: dict,
                    config: RelPoseConfig, f: float, wide: bool = False, w: np.ndarray | None = None
                    ) -> RelativePoseResult:
    gen, weighted = _general_final(gen, xa, xb, config, f, wide, w)
    diag["general_pose"] = (gen.R, gen.t)  # the 5-DOF estimate (rotation, unit translation) the answer reduces
    diag["general_weighted"] = weighted
    m = gen.inlier_mask
    w_cov = w if weighted else None
    if _use_kernels(config):
        from . import kernels

        cov, _ = kernels.general_covariance(np.ascontiguousarray(gen.R), np.ascontiguousarray(gen.t), xa, xb,
                                            np.nonzero(m)[0], config.min_noise_px / f,
                                            np.ones(xa.shape[0]) if w_cov is None else w_cov)
    else:
        cov, _ = general_covariance(gen.R, gen.t, xa[m], xb[m], config.min_noise_px / f,
                                    None if w_cov is None else w_cov[m])
    sb, sd, corr = _cov_terms(cov)
    # the planar path's pure-rotation check on the general estimate: parallax left after removing its
    # rotation (a turn in place moves the camera only by its mount offset)
    par_med = _median(rotation_parallax_px(gen.R, ra[m], rb[m], f))
    diag["parallax_px_median"] = par_med
    why = ""
    if par_med < config.min_parallax_px:
        why = _pure_rotation_reason(par_med)
    elif config.general_sigma_bearing_check and not sb <= config.max_sigma_bearing_rad:
        why = _degenerate_bearing_reason(sb, config)
    if why:
        return RelativePoseResult(True, why, 0.0, gen.dtheta_rad, math.pi, sd, 0.0, False, np.sort(order[m]),
                                  gen.num_inliers, "general", noise_px=gen.noise * f, mismatch_llr=llr,
                                  sac_iterations=planar.sac_iterations, diagnostics=diag)
    return RelativePoseResult(True, "", gen.bearing_rad, gen.dtheta_rad, sb, sd, corr, True,
                              np.sort(order[m]), gen.num_inliers, "general", noise_px=gen.noise * f,
                              mismatch_llr=llr, sac_iterations=planar.sac_iterations, diagnostics=diag)


def _mismatch_check(planar: RelativePoseResult, ra, rb, xa, xb, data, order, thr, f, config, gcache,
                    w: np.ndarray | None = None) -> RelativePoseResult:
    """Compare the planar fit with a 5-DOF fit on the same matches; use the general one if clearly better.

    Works on all correspondences (a tilted camera's inliers may lie outside the planar candidates).
    An "ambiguous" planar result is re-examined too: if the planar model does not hold, its
    single-plane test is not trustworthy and the 5-point estimate decides.
    """
    cand = planar.diagnostics["_candidates"]
    diag = dict(planar.diagnostics)
    alts = diag.get("alternatives") if not planar.valid else None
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
        gen = _refine_general_cached(b0, d0, m0, xa, xb, thr, f, config, gcache, 3)
        if not gen.valid:
            continue
        llr = (_tcost(r_p, thr) - _tcost(gen.residuals, thr)) / (gen.noise * gen.noise)
        ratio = gen.num_inliers / max(int(m0.sum()), 1)
        if best is None or _tcost(gen.residuals, thr) < best[3]:
            best = (gen, llr, ratio, _tcost(gen.residuals, thr), (R0, t0))
    if best is None:
        diag["general_reason"] = "5-DOF refinement failed"
        return replace(planar, diagnostics=diag)
    gen, llr, ratio, c_g, planar_Rt = best
    sigma_p = planar.noise_px / f if wide is None else wide[3]
    sigma_ratio = sigma_p / gen.noise if math.isfinite(sigma_p) else math.inf
    diag.update(general_inliers=gen.num_inliers, general_inlier_ratio=ratio, mismatch_llr=llr,
                mismatch_sigma_ratio=sigma_ratio)
    # a camera without planar motion takes the general estimate, except for an ambiguous single-plane
    # answer: it keeps the per-pair test (the general estimate would pick one of the two solutions)
    forced = not config.planar_motion and not alts
    if (not forced and llr <= config.mismatch_llr_threshold and sigma_ratio <= config.mismatch_sigma_ratio
            and ratio <= config.mismatch_inlier_ratio):
        return replace(planar, mismatch_llr=llr, diagnostics=diag)
    # the planar inlier set may be poor (a tilted camera's planar residuals exceed the threshold):
    # a 5-point LO-RANSAC seeded with the planar estimate (its own LO scoring decides, as measured best on the
    # realistic camera): the wide search for a clear mismatch, the narrow one otherwise (module docstring)
    marginal = (not forced and ratio <= config.general_wide_inlier_ratio
                and sigma_ratio <= config.general_wide_sigma_ratio)
    wide = config.general_wide and (config.general_wide_ambiguous or not alts)
    max_it = config.general_wide_iterations
    if wide and marginal:
        diag["general_marginal"] = True
        if config.general_marginal_iterations > 0:
            max_it = config.general_marginal_iterations
        else:
            wide = False
    diag["general_wide"] = wide
    if wide:
        seeded = _wide_search(xa, xb, f, max_it, planar_Rt, config)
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


def _wide_search(xa, xb, f: float, max_it: int, planar_Rt, config: RelPoseConfig) -> GeneralFit:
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


def _general_from_scratch(planar: RelativePoseResult, xa, xb, order, thr, f, min_k, config) -> RelativePoseResult:
    gen = estimate_general(xa, xb, thr, focal_px=f, seed=config.seed, min_iterations=config.general_min_iterations,
                           min_sigma=config.min_noise_px / f)
    if not gen.valid or gen.num_inliers < max(min_k, 2 * max(planar.num_inliers, 1)):
        return planar
    sb, sd, corr = _cov_terms(gen.cov)
    return RelativePoseResult(True, "", gen.bearing_rad, gen.dtheta_rad, sb, sd, corr, True,
                              np.sort(order[gen.inlier_mask]), gen.num_inliers, "general", noise_px=gen.noise * f,
                              sac_iterations=planar.sac_iterations,
                              diagnostics={"planar_reason": planar.reason})


def _noise_var(fit: "_Fit | None") -> float:
    if fit is None or fit.residuals.shape[0] < 3:
        return 1e-12
    r = fit.residuals
    return max(float(r @ r) / (r.shape[0] - 2), 1e-16)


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


def _refine_rounds(b: float, d: float, mask: np.ndarray, ra, rb, data: SampsonData, thr: float, pure_rotation: bool,
                   config: RelPoseConfig, m: int, rounds: int | None = None) -> tuple[float, float, np.ndarray, "_Fit | None"]:
    """Alternate cheirality (bearing sign), LM refinement and inlier re-selection (Sampson + positive depths).

    Compiled (`kernels.refine_rounds`) unless config.compiled is off; `_refine_rounds_reference` is the numpy original.
    """
    if not _use_kernels(config):
        return _refine_rounds_reference(b, d, mask, ra, rb, data, thr, pure_rotation, config, m, rounds)
    from . import kernels

    n_rounds = config.refine_rounds if rounds is None else rounds
    b, d, mask, fit_mask, G, eb, ed, it, conv, have = kernels.refine_rounds(
        data.D, data.F, ra, rb, mask, float(b), float(d), float(thr), bool(pure_rotation), int(n_rounds),
        int(max(config.min_inliers, m)), 15, 1e-6, 1e-5)
    if not have:
        return b, d, mask, None
    fi = np.nonzero(fit_mask)[0]
    res = kernels.sampson_res(data.D[fi], data.F[fi], eb, ed)
    ref = RefineResult(float(b), float(d), res, G[1:, 1:].copy(), int(it), bool(conv))
    return float(b), float(d), mask, _Fit(ref, fit_mask)


def _parallax_median(d: float, ra, rb, mask, f: float, config: RelPoseConfig) -> float:
    if _use_kernels(config):
        from . import kernels

        return float(kernels.parallax_median_px(float(d), ra, rb, mask, float(f)))
    return _median(parallax_px(d, ra[mask], rb[mask], f))


def _pure_rotation_reason(parallax_px_median: float) -> str:
    return f"pure rotation: bearing unobservable (median parallax {parallax_px_median:.2f} px)"


def _degenerate_bearing_reason(sigma_bearing_rad: float, config: RelPoseConfig) -> str:
    return (f"bearing unobservable: degenerate point configuration (sigma_bearing "
            f"{math.degrees(sigma_bearing_rad):.1f} deg > {math.degrees(config.max_sigma_bearing_rad):.1f} deg)")


def _robust_sigma(r: np.ndarray) -> float:
    """Noise sigma from residuals by the median absolute value (1.4826 MAD; outliers near the threshold barely move it)."""
    return 1.4826 * _median(np.abs(r)) if r.shape[0] else 0.0


def _use_kernels(config: RelPoseConfig) -> bool:
    return config.compiled and _KERNELS_OK


try:  # numba is a dependency; without it (or with compiled=False) the numpy references run
    from . import kernels as _kernels  # noqa: F401
    _KERNELS_OK = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _KERNELS_OK = False


def _refine_rounds_reference(b: float, d: float, mask: np.ndarray, ra, rb, data: SampsonData, thr: float,
                             pure_rotation: bool, config: RelPoseConfig, m: int, rounds: int | None = None
                             ) -> tuple[float, float, np.ndarray, "_Fit | None"]:
    """numpy reference of `_refine_rounds` (what `kernels.refine_rounds` computes)."""
    fit = None
    depths = None
    for _ in range(max(1, config.refine_rounds if rounds is None else rounds)):
        if not pure_rotation:
            la, lb = depths if depths is not None else triangulate_depths(b, d, ra, rb)
            la, lb = la[mask], lb[mask]
            if np.count_nonzero((la < 0) & (lb < 0)) > np.count_nonzero((la > 0) & (lb > 0)):
                b = float(wrap_angle(b + math.pi))
        ref = refine_planar(b, d, None, None, data=data.subset(mask))
        fit = _Fit(ref, mask)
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


def relative_pose_from_pixels(camera, px_a: np.ndarray, px_b: np.ndarray, *, order: np.ndarray | None = None,
                              config: RelPoseConfig | None = None, camera_b=None) -> RelativePoseResult:
    """Convenience: (N, 2) measured pixels of image a and b (as delivered, distorted) -> relative pose.

    Undistorts and levels with `camera.pixels_to_ideal_rays` (its calibrated tilt),
    and takes the focal length for the pixel threshold and `planar_motion` from the camera.
    `camera_b` defaults to `camera`.
    """
    pa = np.asarray(px_a, dtype=float).reshape(-1, 2)
    pb = np.asarray(px_b, dtype=float).reshape(-1, 2)
    for name, p in (("px_a", pa), ("px_b", pb)):
        if p.size and not np.all(np.isfinite(p)):
            raise ValueError(f"{name} has non-finite (NaN/inf) pixel coordinates")
    cam_b = camera if camera_b is None else camera_b
    f = 0.5 * (camera.fx_px + camera.fy_px)
    cfg = replace(RelPoseConfig() if config is None else config, focal_px=f).for_camera(camera)
    return estimate_planar_relative_pose(camera.pixels_to_ideal_rays(pa), cam_b.pixels_to_ideal_rays(pb),
                                         order=order, config=cfg)
