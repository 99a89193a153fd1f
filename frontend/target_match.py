"""Target recognition: does this image show a target's view? (seed slides 21, 26-28).

The thesis scores every (image, target image) pair and answers in three
levels (slide 21): No (very low probability of a match), Maybe (some), Yes
(very high). Here the score is the number of correspondences that survive
geometric verification with the planar relative pose (slides 13-15): a
random texture coincidence rarely produces many matches consistent with one
planar motion, a true overlap does.

Two stages keep one image against 20 targets near 150 ms (see `TargetMatcher`):
1. coarse: one k-NN query of the image's strongest features against the
   stacked strongest descriptors of all targets, votes per target (no
   re-extraction: `Features.strongest` is a view);
2. fine: only the few most voted targets are matched with more features and
   verified geometrically.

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

# Produced by `python bench/target_roc.py --json OUT` (3 shipped worlds, 360 views,
# 1560 pairs: 196 truly overlapping, 1208 not, ideal camera; definitions in the
# bench's docstring): the largest score of a non-overlapping pair was 17 (p99 12),
# so YES = 1.5 x 17 -> 26 (FPR 0, TPR 0.66); MAYBE = the smallest score with FPR
# <= 1 %: 13 (FPR 0.4 %, TPR 0.78). An earlier run of the same code gave 23 / 13
# (sensor noise differs run to run): the margin covers it.
YES_MIN_INLIERS = 26
MAYBE_MIN_INLIERS = 13
COARSE_FEATURES = 300
FINE_FEATURES = 600
MAX_VERIFY = 3
FLANN_TREES = 4
FLANN_CHECKS = 32
COARSE_KNN = 6
MIN_COARSE_MATCHES = 5
MIN_VERIFY_MATCHES = 8
HORIZON_MARGIN = 0.02  # ray y (down) below -0.02: at least ~1 degree above the horizon


class TargetMatchError(ValueError):
    """Bad input to target matching."""


class MatchLevel(enum.Enum):
    """Slide 21's three-level answer."""

    NO = 0
    MAYBE = 1
    YES = 2


@dataclass(frozen=True)
class TargetThresholds:
    """Score thresholds (verified inliers) and the sizes of the two stages."""

    yes_min_inliers: int = YES_MIN_INLIERS
    maybe_min_inliers: int = MAYBE_MIN_INLIERS
    coarse_features: int = COARSE_FEATURES
    min_coarse_matches: int = MIN_COARSE_MATCHES
    fine_features: int = FINE_FEATURES
    max_verify: int = MAX_VERIFY
    ratio: float = 0.8

    def __post_init__(self) -> None:
        if not (0 < self.maybe_min_inliers <= self.yes_min_inliers):
            raise TargetMatchError(
                f"need 0 < maybe ({self.maybe_min_inliers}) <= yes ({self.yes_min_inliers})")
        if self.coarse_features <= 0 or self.fine_features <= 0 or self.min_coarse_matches < 0 or self.max_verify < 1:
            raise TargetMatchError("need coarse_features > 0, fine_features > 0, min_coarse_matches >= 0, "
                                   "max_verify >= 1")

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
    R = t = mask2 = None
    why = "essential matrix estimation failed"
    # OpenCV's 5-point solver can assert on near-degenerate samples (solvePoly) or
    # return None (opencv#24482): retry with another robust method before giving up.
    for method in (cv2.RANSAC, cv2.LMEDS):
        try:
            E, mask = cv2.findEssentialMat(xa, xb, np.eye(3), method=method, prob=0.999, threshold=threshold_rad)
            if E is None or E.shape[0] < 3 or E.shape[1] != 3:
                continue
            _, R, t, mask2 = cv2.recoverPose(E[:3], xa, xb, np.eye(3), mask=mask.copy())
            break
        except cv2.error as exc:
            why = f"essential matrix estimation failed ({str(exc).strip().splitlines()[-1][:80]})"
    if R is None:
        return LocalRelativePose(False, why)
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
                     use_geometry: bool = True, noise_scale: np.ndarray | None = None):
    """Planar relative pose a -> b from (N, 3) ideal-frame rays ordered best-first.

    Returns a `frontend.geometry.RelativePoseResult` when the GEOM stage is
    installed, else a `LocalRelativePose` with the same fields. Body-frame
    convention (DESIGN.md): bearing = direction from centre a to centre b, CCW
    from a's forward; dtheta = heading_b - heading_a. `inliers` index the input rows.
    noise_scale: optional (N,) relative localisation noise of the rows (`Matches.noise_scale`).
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
        return fn(ra, rb, order=np.arange(ra.shape[0]), noise_scale=noise_scale, config=config)
    return _opencv_relpose(ra, rb, 1.5 / float(focal_px))


def relpose_between(camera: PinholeCamera, fa: Features, fb: Features, matches: Matches | None = None,
                    ratio: float = 0.8, config: Any = None, use_geometry: bool = True):
    """Match (unless `matches` given) and estimate the planar relative pose a -> b.

    A camera with `planar_motion` False (its calibration measured an uneven floor) runs the
    estimate with `RelPoseConfig.planar_motion` False. Returns (matches, result); `result.inliers`
    index `matches`.
    """
    m = match(fa, fb, ratio=ratio) if matches is None else matches
    if len(m) == 0:
        return m, LocalRelativePose(False, "no matches")
    geo = _geometry() if use_geometry else None
    if geo is not None:  # the camera's planar_motion (`RelPoseConfig.for_camera`)
        config = (geo[1](focal_px=float(camera.fx_px)) if config is None else config).for_camera(camera)
    pa, pb = m.points(fa, fb)
    return m, estimate_relpose(camera.pixels_to_ideal_rays(pa), camera.pixels_to_ideal_rays(pb), config=config,
                               focal_px=camera.fx_px, use_geometry=use_geometry, noise_scale=m.noise_scale(fa, fb))


# --------------------------------------------------------------------------- target matcher
@dataclass(frozen=True)
class TargetMatch:
    """One (image, target) answer.

    Attributes:
        target_id: the target's id.
        score: geometrically verified inliers above the horizon in both images (0 when not
            verified); floor matches do not count (see `TargetMatcher._above_horizon`).
        level: YES / MAYBE / NO from the thresholds.
        num_inliers: all verified inliers (floor included).
        num_matches: fine ratio-test matches that went into verification, or coarse votes
            when not verified.
        verified: the pair went through fine matching and geometric verification (False: the
            coarse stage ranked it out - below `min_coarse_matches` votes or not among the
            `max_verify` best).
        relpose: relative pose image -> target when verified, else None.
        matches: the fine-stage matches (image -> target) when verified, else None.
    """

    target_id: int
    score: float
    level: MatchLevel
    num_inliers: int
    num_matches: int
    verified: bool = False
    relpose: Any = None
    matches: Matches | None = None


class TargetMatcher:
    """Scores one image's features against a fixed set of target images' features.

    Coarse stage: the image's `coarse_features` strongest descriptors are matched
    once against the stacked coarse descriptors of all targets (one approximate
    k-NN query of a kd-tree forest built at construction);
    a feature votes for the target of its nearest neighbour when it passes the
    ratio test against the nearest neighbour *of the same target* (so two
    targets showing the same wall do not cancel each other's votes). Fine
    stage: the `max_verify` targets with the most votes (and at least
    `min_coarse_matches`) are matched with `fine_features` features and
    verified with the planar relative pose.

    Args:
        targets: target_id -> Features of the target image (extracted once by the caller).
        camera: the calibrated camera (the same for image and targets).
        thresholds: score thresholds and stage sizes.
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
        th = self.thresholds
        ids = sorted(self._targets)
        coarse = [self._targets[k].strongest(th.coarse_features) for k in ids]
        self._ids = np.array(ids, dtype=np.int64)
        self._stack = (np.concatenate([c.descriptors for c in coarse]) if coarse
                       else np.zeros((0, 128), np.float32))
        self._owner = np.concatenate([np.full(len(c), i, np.int64) for i, c in enumerate(coarse)]) if coarse \
            else np.zeros(0, np.int64)
        self._fine = {k: v.strongest(th.fine_features) for k, v in self._targets.items()}
        # Coarse votes need speed, not exactness: a randomised kd-tree forest over the
        # stacked descriptors, built once (5x faster than brute force at 300 x 6000).
        self._flann = None
        if self._stack.shape[0] >= 2:
            self._flann = cv2.FlannBasedMatcher(dict(algorithm=1, trees=FLANN_TREES), dict(checks=FLANN_CHECKS))
            self._flann.add([self._stack])
            self._flann.train()

    @property
    def target_ids(self) -> list[int]:
        return [int(k) for k in self._ids]

    def coarse_votes(self, features: Features) -> dict[int, int]:
        """target_id -> ratio-test votes of the image's strongest features (stacked k-NN)."""
        th = self.thresholds
        votes = np.zeros(len(self._ids), np.int64)
        q = features.strongest(th.coarse_features)
        if len(q) == 0 or self._flann is None:
            return {int(k): 0 for k in self._ids}
        k = int(min(COARSE_KNN, self._stack.shape[0]))
        res = self._flann.knnMatch(q.descriptors, k=k)
        for r in res:
            if not r:
                continue
            own = self._owner[r[0].trainIdx]
            d2 = None
            for m in r[1:]:
                if self._owner[m.trainIdx] == own:
                    d2 = m.distance
                    break
            if d2 is None:
                # the same-target second neighbour is further than the k-th overall one
                d2 = r[-1].distance if len(r) == k else math.inf
            if d2 > 0 and r[0].distance < th.ratio * d2:
                votes[own] += 1
        return {int(t): int(v) for t, v in zip(self._ids, votes)}

    def verify(self, features: Features, target_id: int) -> TargetMatch:
        """Fine matching and geometric verification against one target."""
        th = self.thresholds
        tf = self._fine[target_id]
        fine = match(features.strongest(th.fine_features), tf, ratio=th.ratio)
        if len(fine) < MIN_VERIFY_MATCHES:
            return TargetMatch(target_id, 0.0, MatchLevel.NO, 0, len(fine), True)
        _, rel = relpose_between(self.camera, features.strongest(th.fine_features), tf, matches=fine,
                                 config=self.relpose_config)
        # An "ambiguous" or rotation-only planar fit still counts its inliers: the
        # views match even when the motion is not determined.
        n_in = int(rel.num_inliers) if (rel.valid or rel.num_inliers) else 0
        score = float(self._above_horizon(features.strongest(th.fine_features), tf, fine, rel.inliers)) if n_in else 0.0
        return TargetMatch(target_id, score, th.level(score), n_in, len(fine), True, rel if n_in else None, fine)

    def _above_horizon(self, fa: Features, fb: Features, m: Matches, inliers: np.ndarray) -> int:
        """Inliers whose rays point above the horizon in both images (wall points above the camera).

        Floor features are excluded from the score: floors are often repetitive (tiles,
        planks) and a floor patch matches a different floor patch with a perfectly
        consistent planar motion - measured as the dominant source of false positives
        (`bench/target_roc.py`).
        """
        if len(inliers) == 0:
            return 0
        pa, pb = m.take(np.asarray(inliers)).points(fa, fb)
        ya = self.camera.pixels_to_ideal_rays(pa)[:, 1]
        yb = self.camera.pixels_to_ideal_rays(pb)[:, 1]
        return int(np.count_nonzero((ya < -HORIZON_MARGIN) & (yb < -HORIZON_MARGIN)))

    def score_one(self, features: Features, target_id: int) -> TargetMatch:
        """Coarse gate, then verification, for one target."""
        votes = self.coarse_votes(features)[target_id]
        if votes < self.thresholds.min_coarse_matches:
            return TargetMatch(target_id, 0.0, MatchLevel.NO, 0, votes, False)
        return self.verify(features, target_id)

    def match(self, features: Features) -> list[TargetMatch]:
        """All targets scored, best first (descending score, then target id)."""
        if not isinstance(features, Features):
            raise TargetMatchError(f"expected Features, got {type(features).__name__}")
        th = self.thresholds
        votes = self.coarse_votes(features)
        ranked = sorted(votes, key=lambda t: (-votes[t], t))
        chosen = [t for t in ranked[:th.max_verify] if votes[t] >= th.min_coarse_matches]
        out = [self.verify(features, t) for t in chosen]
        out += [TargetMatch(t, 0.0, MatchLevel.NO, 0, votes[t], False) for t in ranked if t not in chosen]
        out.sort(key=lambda m: (-m.score, m.target_id))
        return out
