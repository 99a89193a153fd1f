"""Target recognition: does this image show a target's view? (seed slides 21, 26-28).

The thesis scores every (image, target image) pair and answers in three
levels (slide 21): No (very low probability of a match), Maybe (some), Yes
(very high). Here the score is the number of correspondences that survive
geometric verification with the planar relative pose (slides 13-15): a
random texture coincidence rarely produces many matches consistent with one
planar motion, a true overlap does.

Two stages keep one image against 20 targets well under 150 ms:
1. coarse: ratio-test matches between the `coarse_features` strongest
   features of the image and of each target (no re-extraction:
   `Features.strongest` is a view);
2. fine: only targets with at least `min_coarse_matches` coarse matches are
   matched with all features and verified geometrically.

`estimate_relpose` is the single seam to the two-view geometry: it uses
`frontend.geometry.relpose.estimate_planar_relative_pose` (the GEOM stage)
and falls back to OpenCV's 5-point essential matrix only if that package is
absent (or `use_geometry=False`, for comparisons), so homing and the triplet
code do not care which one runs.

Thresholds: YES/MAYBE come from measured ROC curves on simulated views with
the true overlap known (see the constants below and `bench/target_roc.py`).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import cv2
import numpy as np

from frontend.camera import PinholeCamera
from frontend.features import Features, Matches, match

log = logging.getLogger(__name__)

# Produced by `python bench/target_roc.py --json /tmp/roc.json` (see the bench's
# docstring for the definition of a "true" overlap). YES: FPR ~0 with margin
# above the highest inlier count seen on a non-overlapping view; MAYBE: the
# knee of the ROC curve (high TPR, FPR a few percent).
YES_MIN_INLIERS = 40
MAYBE_MIN_INLIERS = 15
COARSE_FEATURES = 400
MIN_COARSE_MATCHES = 6
MIN_VERIFY_MATCHES = 8


class TargetMatchError(ValueError):
    """Bad input to target matching."""


class MatchLevel(enum.Enum):
    """Slide 21's three-level answer."""

    NO = 0
    MAYBE = 1
    YES = 2


@dataclass(frozen=True)
class TargetThresholds:
    """Score thresholds (verified inliers) and the coarse-stage gate."""

    yes_min_inliers: int = YES_MIN_INLIERS
    maybe_min_inliers: int = MAYBE_MIN_INLIERS
    coarse_features: int = COARSE_FEATURES
    min_coarse_matches: int = MIN_COARSE_MATCHES
    ratio: float = 0.8

    def __post_init__(self) -> None:
        if not (0 < self.maybe_min_inliers <= self.yes_min_inliers):
            raise TargetMatchError(
                f"need 0 < maybe ({self.maybe_min_inliers}) <= yes ({self.yes_min_inliers})")
        if self.coarse_features <= 0 or self.min_coarse_matches < 0:
            raise TargetMatchError("coarse_features must be > 0 and min_coarse_matches >= 0")

    def level(self, score: float) -> MatchLevel:
        if score >= self.yes_min_inliers:
            return MatchLevel.YES
        if score >= self.maybe_min_inliers:
            return MatchLevel.MAYBE
        return MatchLevel.NO


# --------------------------------------------------------------------------- two-view seam
@dataclass(frozen=True)
class LocalRelativePose:
    """Stand-in for `frontend.geometry.RelativePoseResult` (same field names), OpenCV 5-point based."""

    valid: bool
    reason: str
    bearing_rad: float = math.nan
    dtheta_rad: float = math.nan
    sigma_bearing_rad: float = math.inf
    sigma_dtheta_rad: float = math.inf
    correlation: float = 0.0
    bearing_valid: bool = False
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    num_inliers: int = 0
    model: str = "opencv5pt"


def _geometry():
    """(estimate_planar_relative_pose, RelPoseConfig) of the GEOM stage, or None if absent."""
    try:
        from frontend.geometry.relpose import RelPoseConfig, estimate_planar_relative_pose
    except ImportError:
        return None
    return estimate_planar_relative_pose, RelPoseConfig


def _opencv_relpose(rays_a: np.ndarray, rays_b: np.ndarray, threshold_rad: float) -> LocalRelativePose:
    n = rays_a.shape[0]
    if n < 5:
        return LocalRelativePose(False, f"too few matches ({n} < 5)")
    xa = rays_a[:, :2] / rays_a[:, 2:3]
    xb = rays_b[:, :2] / rays_b[:, 2:3]
    try:
        E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold_rad)
        if E is None or E.shape != (3, 3):  # None or several stacked solutions (opencv#24482)
            if E is None or E.shape[0] < 3:
                return LocalRelativePose(False, "essential matrix estimation failed")
            E = E[:3]
        _, R, t, mask2 = cv2.recoverPose(E, xa, xb, np.eye(3), mask=mask.copy())
    except cv2.error as exc:
        return LocalRelativePose(False, f"essential matrix estimation failed: {exc.msg if hasattr(exc, 'msg') else exc}")
    inl = np.nonzero(mask2.ravel() > 0)[0]
    if inl.size < 5:
        return LocalRelativePose(False, f"too few inliers ({inl.size})")
    # x_b = R x_a + t: camera b's centre in a's frame is -R^T t; body x = cam z, body y = -cam x.
    c = (-R.T @ t).ravel()
    bearing = math.atan2(-c[0], c[2])
    dtheta = math.atan2(R[0, 2], R[2, 2])
    sig = 1.0 / math.sqrt(inl.size) * 0.02
    return LocalRelativePose(True, "ok", bearing, dtheta, sig * 5, sig, 0.0, True, inl.astype(np.int64), int(inl.size))


def estimate_relpose(rays_a: np.ndarray, rays_b: np.ndarray, config: Any = None, focal_px: float = 500.0,
                     use_geometry: bool = True):
    """Planar relative pose a -> b from (N, 3) ideal-frame rays ordered best-first.

    Returns a `frontend.geometry.RelativePoseResult` when the GEOM stage is
    installed, else a `LocalRelativePose` with the same fields. Body-frame
    convention (DESIGN.md): bearing = direction from centre a to centre b, CCW
    from a's forward; dtheta = heading_b - heading_a. `inliers` index the input rows.
    """
    ra = np.asarray(rays_a, dtype=float)
    rb = np.asarray(rays_b, dtype=float)
    if ra.shape != rb.shape or ra.ndim != 2 or ra.shape[1] != 3:
        raise TargetMatchError(f"rays must be matching (N, 3) arrays, got {ra.shape} and {rb.shape}")
    if not (np.all(np.isfinite(ra)) and np.all(np.isfinite(rb))):
        raise TargetMatchError("rays contain NaN or infinite values")
    geo = _geometry() if use_geometry else None
    if geo is not None:
        fn, cfg_cls = geo
        if config is None:
            config = cfg_cls(focal_px=float(focal_px))
        return fn(ra, rb, order=np.arange(ra.shape[0]), config=config)
    return _opencv_relpose(ra, rb, 1.5 / float(focal_px))


def relpose_between(camera: PinholeCamera, fa: Features, fb: Features, matches: Matches | None = None,
                    ratio: float = 0.8, config: Any = None, use_geometry: bool = True):
    """Match (unless `matches` given) and estimate the planar relative pose a -> b.

    Returns (matches, result); `result.inliers` index `matches`.
    """
    m = match(fa, fb, ratio=ratio) if matches is None else matches
    if len(m) == 0:
        return m, LocalRelativePose(False, "no matches")
    pa, pb = m.points(fa, fb)
    return m, estimate_relpose(camera.pixels_to_ideal_rays(pa), camera.pixels_to_ideal_rays(pb), config=config,
                               focal_px=camera.fx_px, use_geometry=use_geometry)


# --------------------------------------------------------------------------- target matcher
@dataclass(frozen=True)
class TargetMatch:
    """One (image, target) answer.

    Attributes:
        target_id: the target's id.
        score: geometrically verified inliers (0 when the coarse stage rejected it).
        level: YES / MAYBE / NO from the thresholds.
        num_inliers: same as score (kept for readability at call sites).
        num_matches: ratio-test matches that went into verification (coarse count if not verified).
        relpose: relative pose image -> target when verified, else None.
        matches: the fine-stage matches (image -> target) when verified, else None.
    """

    target_id: int
    score: float
    level: MatchLevel
    num_inliers: int
    num_matches: int
    relpose: Any = None
    matches: Matches | None = None


class TargetMatcher:
    """Scores one image's features against a fixed set of target images' features.

    Args:
        targets: target_id -> Features of the target image (extracted once by the caller).
        camera: the calibrated camera (the same for image and targets).
        thresholds: score thresholds and coarse gate.
        relpose_config: passed to the two-view estimator.
    """

    def __init__(self, targets: Mapping[int, Features], camera: PinholeCamera,
                 thresholds: TargetThresholds | None = None, relpose_config: Any = None) -> None:
        self.thresholds = thresholds or TargetThresholds()
        self.camera = camera
        self.relpose_config = relpose_config
        self._targets = {int(k): v for k, v in targets.items()}
        for k, v in self._targets.items():
            if not isinstance(v, Features):
                raise TargetMatchError(f"target {k}: expected Features, got {type(v).__name__}")
        self._coarse = {k: v.strongest(self.thresholds.coarse_features) for k, v in self._targets.items()}

    @property
    def target_ids(self) -> list[int]:
        return sorted(self._targets)

    def score_one(self, features: Features, target_id: int) -> TargetMatch:
        """Coarse gate, then fine matching and verification against one target."""
        th = self.thresholds
        tf = self._targets[target_id]
        coarse = match(features.strongest(th.coarse_features), self._coarse[target_id], ratio=th.ratio)
        if len(coarse) < th.min_coarse_matches:
            return TargetMatch(target_id, 0.0, MatchLevel.NO, 0, len(coarse))
        fine = match(features, tf, ratio=th.ratio)
        if len(fine) < MIN_VERIFY_MATCHES:
            return TargetMatch(target_id, 0.0, MatchLevel.NO, 0, len(fine))
        _, rel = relpose_between(self.camera, features, tf, matches=fine, config=self.relpose_config)
        n_in = int(rel.num_inliers) if rel.valid or rel.num_inliers else 0
        # A rotation-only (zero baseline) result is still a genuine view match.
        score = float(n_in)
        return TargetMatch(target_id, score, th.level(score), n_in, len(fine), rel if n_in else None, fine)

    def match(self, features: Features) -> list[TargetMatch]:
        """All targets scored, best first (descending score, then target id)."""
        if not isinstance(features, Features):
            raise TargetMatchError(f"expected Features, got {type(features).__name__}")
        out = [self.score_one(features, tid) for tid in self.target_ids]
        out.sort(key=lambda m: (-m.score, m.target_id))
        return out
