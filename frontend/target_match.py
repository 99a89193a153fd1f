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

`estimate_relpose` / `relpose_between` are the seam to the two-view geometry
(`frontend.geometry.relpose.estimate_relative_pose`) that homing, the triplet
code and the service share.

Thresholds: YES/MAYBE come from measured ROC curves on simulated views with
the true overlap known (see the constants below and `bench/target_roc.py`).
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import cv2
import numpy as np

from frontend.camera import PinholeCamera
from frontend.features import Features, Matches, match
from frontend.geometry.relpose import RelativePoseEstimate, RelPoseConfig, estimate_relative_pose
from frontend.geometry.relpose_result import invalid
from visnav.errors import VisnavError

log = logging.getLogger(__name__)

# Produced by `python -m bench.target_roc --json OUT` (3 shipped worlds, 360 views,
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


class TargetMatchError(VisnavError, ValueError):
    """Bad input to target matching."""


class MatchLevel(enum.IntEnum):
    """Slide 21's three-level answer, ordered (NO < MAYBE < YES): the one encoding of a target match level."""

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
def estimate_relpose(rays_a: np.ndarray, rays_b: np.ndarray, config: RelPoseConfig | None = None,
                     focal_px: float = 500.0, noise_scale: np.ndarray | None = None) -> RelativePoseEstimate:
    """Relative pose a -> b from (N, 3) ideal-frame rays ordered best-first (`estimate_relative_pose`).

    Body-frame convention (DESIGN.md): bearing = direction from centre a to centre b, CCW from a's
    forward; dtheta = heading_b - heading_a. `inliers` index the input rows.
    config: default `RelPoseConfig(focal_px=focal_px)`.
    noise_scale: optional (N,) relative localisation noise of the rows (`Matches.noise_scale`).
    """
    ra = np.asarray(rays_a, dtype=float)
    rb = np.asarray(rays_b, dtype=float)
    if ra.shape != rb.shape or ra.ndim != 2 or ra.shape[1] != 3:
        raise TargetMatchError(f"rays must be matching (N, 3) arrays, got {ra.shape} and {rb.shape}")
    if not (np.all(np.isfinite(ra)) and np.all(np.isfinite(rb))):
        raise TargetMatchError("rays contain NaN or infinite values")
    if config is None:
        config = RelPoseConfig(focal_px=float(focal_px))
    return estimate_relative_pose(ra, rb, order=np.arange(ra.shape[0]), noise_scale=noise_scale, config=config)


def relpose_between(camera: PinholeCamera, fa: Features, fb: Features, matches: Matches | None = None,
                    ratio: float = 0.8, config: RelPoseConfig | None = None
                    ) -> tuple[Matches, RelativePoseEstimate]:
    """Match (unless `matches` given) and estimate the relative pose a -> b.

    A camera with `planar_motion` False (its calibration measured an uneven floor) runs the
    estimate with `RelPoseConfig.planar_motion` False. Returns (matches, estimate); `estimate.inliers`
    index `matches`.
    """
    m = match(fa, fb, ratio=ratio) if matches is None else matches
    if len(m) == 0:
        return m, invalid("no matches")
    # with a camera the focal length is the camera's (a config's focal_px is for rays-only calls)
    config = replace(config or RelPoseConfig(), focal_px=float(camera.fx_px)).for_camera(camera)
    pa, pb = m.points(fa, fb)
    return m, estimate_relpose(camera.pixels_to_ideal_rays(pa), camera.pixels_to_ideal_rays(pb), config=config,
                               focal_px=camera.fx_px, noise_scale=m.noise_scale(fa, fb))


def above_horizon(camera: PinholeCamera, pixels: np.ndarray) -> np.ndarray:
    """(N,) bool: the pixels' rays point above the horizon by `HORIZON_MARGIN` (wall points above the camera,
    not the floor, whose repetitive patches match other floor patches with a consistent planar motion)."""
    return camera.pixels_to_ideal_rays(np.asarray(pixels, float).reshape(-1, 2))[:, 1] < -HORIZON_MARGIN


IN_PLACE_PX = 24.0
"""a match counts for `view_overlap` when it lies within this of its target keypoint: inside the homing's tolerance
(2 cm, 0.3 deg) a wall point 0.8 m away moves up to ~15 px."""


def view_overlap(camera: PinholeCamera, image: Features, target: Features, matches: Matches,
                 radius_px: float = IN_PLACE_PX) -> float:
    """The share of the target image's features above the horizon that reappear in place in `image` (a
    ratio-test match within `radius_px` of the same pixel, above the horizon too): near 1 when the image shows
    the target's whole view from its pose, low when only a part of it (a look-alike: the same box face seen
    from another side). No geometric fit is needed: at the goal the two images nearly coincide. 0 without
    such features."""
    up_t = above_horizon(camera, target.keypoints_px)
    n = int(np.count_nonzero(up_t))
    if n == 0 or len(matches) == 0:
        return 0.0
    pi, pt = matches.points(image, target)
    ok = up_t[matches.idx_b] & above_horizon(camera, pi) & (np.linalg.norm(pi - pt, axis=1) <= radius_px)
    return float(np.unique(matches.idx_b[ok]).size) / n  # a target feature matched twice counts once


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
    relpose: RelativePoseEstimate | None = None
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
                 thresholds: TargetThresholds | None = None, relpose_config: RelPoseConfig | None = None) -> None:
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
        return int(np.count_nonzero(above_horizon(self.camera, pa) & above_horizon(self.camera, pb)))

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
