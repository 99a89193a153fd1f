"""Local features: SIFT keypoints and ratio-test matching (seed slide 15).

The thesis matches SIFT features between images and feeds them to PROSAC
(slide 15), which wants the correspondences ordered best-first. This module
owns that stage:

- `extract(gray)` runs SIFT once per image and returns an immutable
  `Features`; callers keep it (the target images are extracted once, at load).
  Features are stored strongest-first, so `Features.strongest(n)` is a cheap
  coarse subset for fast screening without re-extracting.
- `match(fa, fb)` is Lowe's ratio test (optionally mutual), returning a
  `Matches` sorted by ascending ratio (most distinctive first) - the order
  PROSAC samples in.

Pixel convention: (N, 2) float64, x right, y down, of the image as delivered
(distorted; undistortion happens in `PinholeCamera.pixels_to_ideal_rays`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from visnav.errors import VisnavError

log = logging.getLogger(__name__)

DEFAULT_MAX_FEATURES = 1500
# OpenCV's SIFT doubles the image first and maps keypoints back with x/2, not
# (x + 0.5)/2 - 0.5: every keypoint sits +0.25 px right and down of the blob
# it found (measured: 0.251, 0.248 px on 108 synthetic Gaussian blobs). A
# constant shift in both images acts as a 0.03 degree camera tilt, which the
# planar model cannot absorb, so it is removed here.
SIFT_KEYPOINT_BIAS_PX = 0.25
DEFAULT_RATIO = 0.8
DESCRIPTOR_DIM = 128
# SIFT localises a keypoint to a fraction of its detection scale (Zeisl, Georgel, Schweiger, Steinbach
# and Navab 2009, "Estimation of location uncertainty for scale invariant feature points"; ORB-SLAM weights
# its reprojection errors by the pyramid level the same way). Measured on 35k true inliers of 200 rendered
# ideal-camera pairs (`bench/relpose.py`'s pose stream; Sampson error at the true pose, 1.4826 MAD by decile
# of s = hypot(size_a, size_b)): 0.067 px at s = 2.9, 0.083 at 4.8, 0.111 at 8.0, 0.154 at 10.7, 0.280 at
# 18.6: about proportional to s above a floor where s is near SIFT's smallest size. The model
# sigma ~ hypot(MATCH_NOISE_FLOOR_PX, s) (relative, any scale) follows that curve within 20 %.
MATCH_NOISE_FLOOR_PX = 3.4


class FeatureError(VisnavError, ValueError):
    """Bad input to feature extraction or matching."""


@dataclass(frozen=True, eq=False)
class Features:
    """SIFT features of one image, strongest first.

    Attributes:
        keypoints_px: (N, 2) float64 pixel coordinates, x right, y down.
        descriptors: (N, 128) float32 SIFT descriptors.
        responses: (N,) float64 detector responses, non-increasing.
        sizes_px: (N,) float64 keypoint diameters.
        image_shape: (height_px, width_px) of the source image.
    """

    keypoints_px: np.ndarray
    descriptors: np.ndarray
    responses: np.ndarray
    sizes_px: np.ndarray
    image_shape: tuple[int, int]

    def __post_init__(self) -> None:
        n = self.keypoints_px.shape[0]
        if self.keypoints_px.shape != (n, 2) or self.descriptors.shape != (n, DESCRIPTOR_DIM):
            raise FeatureError(
                f"inconsistent feature arrays: keypoints {self.keypoints_px.shape}, "
                f"descriptors {self.descriptors.shape}")
        if self.responses.shape != (n,) or self.sizes_px.shape != (n,):
            raise FeatureError("responses and sizes must be (N,)")
        for a in (self.keypoints_px, self.descriptors, self.responses, self.sizes_px):
            a.setflags(write=False)

    def __len__(self) -> int:
        return int(self.keypoints_px.shape[0])

    def strongest(self, n: int) -> Features:
        """The first `n` (strongest) features, as views: no copy, no re-extraction."""
        n = max(0, min(int(n), len(self)))
        if n == len(self):
            return self
        return Features(self.keypoints_px[:n], self.descriptors[:n], self.responses[:n], self.sizes_px[:n],
                        self.image_shape)

    @staticmethod
    def empty(image_shape: tuple[int, int] = (0, 0)) -> Features:
        return Features(np.zeros((0, 2)), np.zeros((0, DESCRIPTOR_DIM), np.float32), np.zeros(0), np.zeros(0),
                        image_shape)


@dataclass(frozen=True, eq=False)
class Matches:
    """Ratio-test correspondences between features a and b, best (lowest ratio) first.

    Attributes:
        idx_a, idx_b: (M,) int64 indices into a's and b's feature arrays.
        ratio: (M,) float64 best/second-best descriptor distance ratio (lower = more distinctive).
        distance: (M,) float64 L2 descriptor distance of the match.
    """

    idx_a: np.ndarray
    idx_b: np.ndarray
    ratio: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return int(self.idx_a.shape[0])

    def take(self, sel: np.ndarray) -> Matches:
        """A subset (boolean mask or indices), keeping the given order."""
        return Matches(self.idx_a[sel], self.idx_b[sel], self.ratio[sel], self.distance[sel])

    def points(self, fa: Features, fb: Features) -> tuple[np.ndarray, np.ndarray]:
        """((M, 2), (M, 2)) matched pixel coordinates in a and b."""
        return fa.keypoints_px[self.idx_a], fb.keypoints_px[self.idx_b]

    def noise_scale(self, fa: Features, fb: Features) -> np.ndarray:
        """(M,) relative localisation noise of each match (`match_noise_scale` of the two keypoint sizes)."""
        return match_noise_scale(fa.sizes_px[self.idx_a], fb.sizes_px[self.idx_b])


def match_noise_scale(sizes_a_px: np.ndarray, sizes_b_px: np.ndarray) -> np.ndarray:
    """Relative pixel noise of correspondences from their keypoint diameters: hypot(floor, hypot(s_a, s_b)).

    Only ratios matter (the estimator normalises by the median); see `MATCH_NOISE_FLOOR_PX` for the curve.
    """
    sa, sb = np.asarray(sizes_a_px, dtype=float), np.asarray(sizes_b_px, dtype=float)
    return np.hypot(MATCH_NOISE_FLOOR_PX, np.hypot(sa, sb))


def _make_sift(max_features: int) -> cv2.SIFT:
    return cv2.SIFT_create(nfeatures=int(max_features))


def extract(gray: np.ndarray, max_features: int = DEFAULT_MAX_FEATURES, downscale: int = 1) -> Features:
    """SIFT features of one grayscale image, strongest first.

    Args:
        gray: (H, W) uint8 image (a float image in [0, 255] is accepted and rounded).
        max_features: keep at most this many keypoints (by detector response).
        downscale: detect on the image shrunk by this integer factor (area average) and report keypoints
            in full-resolution pixels (centre of the block: x_full = k x + (k - 1) / 2): about k^2 times
            cheaper, for uses that need many images more than sub-pixel keypoints (visual odometry).

    Raises:
        FeatureError: not a 2-D image, empty, or containing non-finite values.
    """
    img = np.asarray(gray)
    if img.ndim != 2:
        raise FeatureError(f"expected a 2-D grayscale image, got shape {img.shape}")
    if img.size == 0:
        raise FeatureError("empty image")
    if max_features <= 0:
        raise FeatureError(f"max_features must be positive, got {max_features}")
    if not (isinstance(downscale, (int, np.integer)) and downscale >= 1):
        raise FeatureError(f"downscale must be an integer >= 1, got {downscale!r}")
    if img.dtype != np.uint8:
        if not np.issubdtype(img.dtype, np.number):
            raise FeatureError(f"image dtype {img.dtype} is not numeric")
        if not np.all(np.isfinite(img)):
            raise FeatureError("image contains NaN or infinite values")
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    shape = (int(img.shape[0]), int(img.shape[1]))
    k = int(downscale)
    if k > 1:
        img = cv2.resize(img, (shape[1] // k, shape[0] // k), interpolation=cv2.INTER_AREA)
    kps, desc = _make_sift(max_features).detectAndCompute(img, None)
    if desc is None or len(kps) == 0:
        log.debug("no SIFT features in %s image", shape)
        return Features.empty(shape)
    pts = (np.array([kp.pt for kp in kps], dtype=np.float64) - SIFT_KEYPOINT_BIAS_PX) * k + 0.5 * (k - 1)
    resp = np.array([kp.response for kp in kps], dtype=np.float64)
    size = np.array([kp.size for kp in kps], dtype=np.float64) * k
    order = np.argsort(-resp, kind="stable")[:max_features]
    return Features(np.ascontiguousarray(pts[order]), np.ascontiguousarray(desc[order], dtype=np.float32),
                    resp[order], size[order], shape)


KNN_BLOCK_ROWS = 1024
"""Rows of `da` ranked per block in `_knn2`: a 1024 x 1500 float32 score block is 6 MB."""


def _knn2(da: np.ndarray, db: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each row of da: (best index in db, best distance, second-best distance); -1 and inf when db
    has no such neighbour.

    One float32 matrix product ranks db's rows (|b|^2 - 2 a.b orders them as |a - b| does), and the two
    distances are then computed directly from the descriptors. OpenCV's brute-force matcher cost 44.9 ms
    of CPU per 1500 x 1500 pair against 8.3 ms (decision 0042); only rankings within float32 rounding
    can differ, where the ratio test rejects the match anyway.
    """
    a = np.ascontiguousarray(da, dtype=np.float32)
    b = np.ascontiguousarray(db, dtype=np.float32)
    n, m = a.shape[0], b.shape[0]
    best = np.full(n, -1, np.int64)
    d1 = np.full(n, np.inf)
    d2 = np.full(n, np.inf)
    if n == 0 or m == 0:
        return best, d1, d2
    b_sq = np.einsum("ij,ij->i", b, b)
    second = np.full(n, -1, np.int64)
    for lo in range(0, n, KNN_BLOCK_ROWS):
        rows = slice(lo, min(n, lo + KNN_BLOCK_ROWS))
        score = a[rows] @ b.T
        score *= -2.0
        score += b_sq
        idx = np.arange(score.shape[0])
        best[rows] = np.argmin(score, axis=1)
        if m > 1:
            score[idx, best[rows]] = np.inf
            second[rows] = np.argmin(score, axis=1)
    d1[:] = np.linalg.norm(a - b[best], axis=1)
    if m > 1:
        d2[:] = np.linalg.norm(a - b[second], axis=1)
        # the ranking is float32; the distances are exact, so keep the pair in order
        swap = d2 < d1
        best[swap], second[swap] = second[swap], best[swap]
        d1[swap], d2[swap] = d2[swap], d1[swap]
    return best, d1, d2


def match(fa: Features, fb: Features, ratio: float = DEFAULT_RATIO, mutual: bool = False,
          one_to_one: bool = True) -> Matches:
    """Lowe ratio-test matches from a to b, sorted best-first (ascending ratio).

    Args:
        fa, fb: features of the two images.
        ratio: keep a match when best/second-best distance < ratio (0 < ratio <= 1).
        mutual: also require b's best match to be the same feature of a.
        one_to_one: keep only the best match of every feature of b. Repetitive texture
            (brick) otherwise sends dozens of a's features to one feature of b, and a
            planar motion whose epipole sits on that point "explains" all of them
            (measured: 150 verified inliers on a pair with no overlap).

    Returns empty `Matches` when either side has fewer than 2 features (the
    ratio test needs a second neighbour).
    """
    if not (0.0 < ratio <= 1.0):
        raise FeatureError(f"ratio must be in (0, 1], got {ratio}")
    if len(fa) < 1 or len(fb) < 2:
        z = np.zeros(0, np.int64)
        return Matches(z, z.copy(), np.zeros(0), np.zeros(0))
    best, d1, d2 = _knn2(fa.descriptors, fb.descriptors)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(d2 > 0, d1 / d2, 1.0)
    keep = (best >= 0) & (r < ratio)
    if mutual and np.any(keep):
        back, _, _ = _knn2(fb.descriptors, fa.descriptors)
        ia = np.nonzero(keep)[0]
        keep[ia] = back[best[ia]] == ia
    ia = np.nonzero(keep)[0]
    order = np.lexsort((d1[ia], r[ia]))
    ia = ia[order]
    if one_to_one and ia.size:
        _, first = np.unique(best[ia], return_index=True)
        ia = ia[np.sort(first)]
    return Matches(ia.astype(np.int64), best[ia].astype(np.int64), r[ia].astype(np.float64), d1[ia].astype(np.float64))
