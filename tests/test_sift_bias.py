"""SIFT keypoints land on the blobs they found (OpenCV's +0.25 px offset removed)."""

import numpy as np

from frontend.features import extract

KEYPOINT_BIAS_TOLERANCE_PX = 0.05


def test_keypoints_centred_on_synthetic_blobs():
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    img = np.full((h, w), 128.0)
    rng = np.random.default_rng(0)
    centres = []
    for i in range(12):
        for j in range(9):
            cx, cy = 40 + i * 50 + rng.uniform(0, 1), 40 + j * 50 + rng.uniform(0, 1)
            sign = 1.0 if (i + j) % 2 else -1.0
            img += sign * 100.0 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 4.0 ** 2))
            centres.append((cx, cy))
    feats = extract(np.clip(img, 0, 255).astype(np.uint8))
    offsets = []
    for c in np.array(centres):
        d = np.linalg.norm(feats.keypoints_px - c, axis=1)
        if d.min() < 2.0:
            offsets.append(feats.keypoints_px[d.argmin()] - c)
    offsets = np.array(offsets)
    assert len(offsets) > 80
    np.testing.assert_allclose(np.median(offsets, axis=0), [0.0, 0.0], atol=KEYPOINT_BIAS_TOLERANCE_PX)
