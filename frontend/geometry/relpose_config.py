"""Options of the relative-pose pipeline (`RelPoseConfig`); the defaults are the product's."""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace

from visnav.errors import InputError

from .prosac import Sampler

MIN_MATCHES = 3


class Solver(enum.Enum):
    """Minimal solver inside the sampling loop."""

    TWO_POINT = "2pt"
    THREE_POINT = "3pt"


@dataclass(frozen=True)
class RelPoseConfig:
    """Options of `relpose.estimate_relative_pose`.

    Sampling and refinement:
    threshold_px / focal_px: inlier threshold on the Sampson error, in pixels of a camera of focal
        `focal_px` (rays are normalised by it).
    candidate_factor: after sampling, only matches with Sampson error < factor * threshold of the
        sampled model are refined (speed; the plane and mismatch tests use all matches).
    refine_rounds: refinement / inlier re-selection rounds after sampling.
    min_noise_px: floor of the noise estimate used in the covariance.
    min_parallax_px: median parallax of the de-rotated inliers below which the motion counts as a
        pure rotation (bearing unobservable).
    rotation_only_threshold_px, rotation_only_rounds: a pure-rotation answer re-selects its matches on
        the rotation-only residual (pixels of image b) for up to this many rounds.
    max_sigma_bearing_rad: a planar bearing with a larger standard deviation is reported unobservable.
    final_threshold_px, final_threshold_sigmas: the reported estimate is refined again on the inliers
        of this tighter threshold (None: off), never below `final_threshold_sigmas` times the robust
        noise nor above `threshold_px` (docs/decisions/0019-final-threshold.md).
    match_weights, match_weight_min, match_weight_max: with a per-match `noise_scale` the final refit
        is weighted least squares, w_i = median(scale) / scale_i clipped to [min, max]
        (docs/decisions/0020-match-weights.md).

    Single-plane ambiguity (`relpose_plane`, docs/decisions/0017-plane-ambiguity.md):
    plane_test_factor, plane_sign_test_z, plane_sign_test_c, plane_cost_test, plane_merge_deg;
    plane_slide_inlier_ratio: a homography solution whose refinement slides back to the current one
        still counts as an alternative when it explains this share of the current inliers as it is
        (docs/decisions/0047-plane-slide-doubt.md).

    Planar model vs general (`relpose_model`, docs/decisions/0015-mismatch-rule.md):
    mismatch_check, mismatch_sigma_ratio, mismatch_inlier_ratio: the per-pair mismatch test.
    general_max_iterations, general_success_prob: the narrow seeded 5-point LO-RANSAC;
        general_min_iterations: the unseeded one when the planar model finds nothing.
    general_wide, general_wide_*: the wide search of a clear mismatch
        (docs/decisions/0016-wide-general-search.md); general_wide_final_*: its Cauchy bundle.
    general_final_refit, general_match_weights: the general estimate's final refinement, weighted
        by the match weights when given (docs/decisions/0020-match-weights.md).
    planar_motion: False when the camera's calibration measured the floor tilting under the robot:
        every planar answer but an ambiguous one is replaced by the general estimate
        (docs/decisions/0018-camera-planar-motion.md).

    Model doubt in the reported covariance (`relpose_doubt`, docs/decisions/0032-relpose-model-doubt.md):
    doubt_model: add delta delta^T, delta = answer - the 5-DOF refinement from the planar answer;
    doubt_plane_cost_p: error rate of the single-plane cost test, p (1 - p) times the outer product of
        the two solutions' difference is added per cost decision (0: off);
    doubt_plane_undecided_p: the same for a plane the test left undecided and the 5-point estimate
        picked, with this error rate (0: off);
    doubt_plane_slide_p: the same for a homography solution that slid back (`plane_slide_inlier_ratio`),
        with this rate of the current answer being the wrong one (0: off, the default; 0.15 is the
        measured rate, but with it on a mission's room scan lost the door its search needed, decision 0047);
    doubt_rotation_parallax: add (median parallax / f)^2 to dtheta's variance of a pure-rotation answer.

    compiled: run the numba kernels (`kernels.py`); False runs their numpy/PoseLib references (same
        decisions; PROSAC draws from another random stream).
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
    rotation_only_threshold_px: float = 3.0
    rotation_only_rounds: int = 3
    mismatch_check: bool = True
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
    general_wide_final_inlier_px: float = 1.0
    general_wide_final_scale_px: float = 0.5
    general_wide_final_rounds: int = 3
    candidate_factor: float = 4.0
    general_min_iterations: int = 100
    plane_sign_test_z: float = 2.0
    plane_sign_test_c: float = 1.0
    plane_cost_test: float = 40.0
    plane_merge_deg: float = 1.0
    plane_test_factor: float = 3.0
    plane_slide_inlier_ratio: float = 0.9
    compiled: bool = True
    match_weights: bool = True
    match_weight_min: float = 0.25
    match_weight_max: float = 4.0
    final_threshold_px: float | None = 0.9
    final_threshold_sigmas: float = 3.0
    general_final_refit: bool = True
    general_match_weights: bool = True
    planar_motion: bool = True
    doubt_model: bool = True
    doubt_plane_cost_p: float = 0.15
    doubt_plane_undecided_p: float = 0.34
    doubt_plane_slide_p: float = 0.0
    doubt_rotation_parallax: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.solver, str):
            object.__setattr__(self, "solver", Solver(self.solver))
        if isinstance(self.sampler, str):
            object.__setattr__(self, "sampler", Sampler(self.sampler))
        if not (self.threshold_px > 0 and self.focal_px > 0):
            raise InputError(f"threshold_px and focal_px must be > 0, got {self.threshold_px}, {self.focal_px}")
        if not (0.0 < self.confidence < 1.0):
            raise InputError(f"confidence must be in (0, 1), got {self.confidence}")
        if self.max_iterations < 1:
            raise InputError(f"max_iterations must be >= 1, got {self.max_iterations}")

    def for_camera(self, camera) -> RelPoseConfig:
        """This config with the camera's `planar_motion` (a camera whose calibration measured a tilting
        floor turns the planar model off; a planar camera leaves the config as it is)."""
        return self if getattr(camera, "planar_motion", True) else replace(self, planar_motion=False)
