"""Features: SIFT extraction and ratio-test matching (seed slide 15)."""

import cv2
import numpy as np
import pytest

import frontend.features as features
from frontend.features import FeatureError, extract, match

SHIFT_PX = (12.0, 7.0)
SHIFT_TOL_PX = 0.05


def _texture(seed: int = 0, shape=(240, 320)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min())
    return (img * 255).astype(np.uint8)


@pytest.fixture(scope="module")
def pair():
    img = _texture()
    m = np.float32([[1, 0, SHIFT_PX[0]], [0, 1, SHIFT_PX[1]]])
    img2 = cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT)
    return extract(img, 500), extract(img2, 500)


def test_extract_is_strongest_first_and_immutable(pair):
    fa, _ = pair
    assert 100 < len(fa) <= 500
    assert fa.keypoints_px.dtype == np.float64 and fa.descriptors.dtype == np.float32
    assert np.all(np.diff(fa.responses) <= 0)
    with pytest.raises(ValueError):
        fa.keypoints_px[0, 0] = 1.0
    sub = fa.strongest(50)
    assert len(sub) == 50 and np.shares_memory(sub.descriptors, fa.descriptors)


def test_matches_sorted_best_first_and_geometrically_right(pair):
    fa, fb = pair
    m = match(fa, fb, ratio=0.8)
    assert len(m) > 50
    assert np.all(np.diff(m.ratio) >= 0), "PROSAC needs the best matches first"
    pa, pb = m.points(fa, fb)
    best = slice(0, 30)
    np.testing.assert_allclose(np.median(pb[best] - pa[best], axis=0), SHIFT_PX, atol=SHIFT_TOL_PX)


def test_mutual_is_a_subset(pair):
    fa, fb = pair
    plain = match(fa, fb)
    mutual = match(fa, fb, mutual=True)
    assert 0 < len(mutual) <= len(plain)
    pairs_mutual = set(zip(mutual.idx_a.tolist(), mutual.idx_b.tolist()))
    assert pairs_mutual <= set(zip(plain.idx_a.tolist(), plain.idx_b.tolist()))


def test_unrelated_images_give_few_matches(pair):
    fa, _ = pair
    fc = extract(_texture(seed=5), 500)
    assert len(match(fa, fc, ratio=0.7)) < 0.05 * len(fa)


def test_degenerate_inputs():
    blank = np.full((100, 100), 128, np.uint8)
    f = extract(blank)
    assert len(f) == 0
    assert len(match(f, f)) == 0
    with pytest.raises(FeatureError, match="NaN"):
        extract(np.full((50, 50), np.nan))
    with pytest.raises(FeatureError, match="2-D"):
        extract(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(FeatureError, match="ratio"):
        match(f, f, ratio=1.5)


def test_matching_does_not_reextract(pair, monkeypatch):
    fa, fb = pair
    calls = []
    monkeypatch.setattr(features, "_make_sift", lambda n: calls.append(n) or cv2.SIFT_create(n))
    for _ in range(3):
        match(fa, fb)
        match(fa.strongest(100), fb.strongest(100))
    assert calls == []


def test_one_to_one_keeps_the_best_match_per_feature_of_b(pair):
    fa, fb = pair
    many = match(fa, fb, ratio=0.95, one_to_one=False)
    uniq = match(fa, fb, ratio=0.95)
    assert len(np.unique(uniq.idx_b)) == len(uniq) <= len(many)
    assert np.all(np.diff(uniq.ratio) >= 0)


DOWNSCALED_SHIFT_TOL_PX = 0.15
"""keypoints found on the half-size image, in full-resolution pixels: the known shift within this."""


def test_downscaled_extraction_reports_full_resolution_pixels():
    """A blob found on the image shrunk by 2 is reported where it is in the full image: the shifted pair's
    matches (half size) move by the true shift, and half-size keypoints match full-size ones in place."""
    img = _texture(shape=(480, 640))
    m = np.float32([[1, 0, SHIFT_PX[0]], [0, 1, SHIFT_PX[1]]])
    img2 = cv2.warpAffine(img, m, (img.shape[1], img.shape[0]), borderMode=cv2.BORDER_REFLECT)
    ha, hb = extract(img, 500, downscale=2), extract(img2, 500, downscale=2)
    assert ha.image_shape == img.shape
    mt = match(ha, hb, ratio=0.8)
    pa, pb = mt.points(ha, hb)
    np.testing.assert_allclose(np.median(pb[:30] - pa[:30], axis=0), SHIFT_PX, atol=DOWNSCALED_SHIFT_TOL_PX)
    full = extract(img, 1500)
    mf = match(ha, full, ratio=0.8)
    pa, pf = mf.points(ha, full)
    np.testing.assert_allclose(np.median(pf[:30] - pa[:30], axis=0), (0.0, 0.0), atol=DOWNSCALED_SHIFT_TOL_PX)
    with pytest.raises(FeatureError, match="downscale"):
        extract(img, downscale=0)


def _opencv_knn2(da, db):
    """OpenCV's brute-force 2-NN as `_knn2` reports it (the matcher `_knn2` replaced)."""
    res = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    best = np.array([r[0].trainIdx if r else -1 for r in res], np.int64)
    d1 = np.array([r[0].distance if r else np.inf for r in res])
    d2 = np.array([r[1].distance if len(r) > 1 else np.inf for r in res])
    return best, d1, d2


def test_knn2_agrees_with_opencv_brute_force(pair):
    a, b = pair
    for da, db in ((a.descriptors, b.descriptors), (b.descriptors, a.descriptors),
                   (a.descriptors[:5], b.descriptors[:1]), (a.descriptors, a.descriptors[::-1])):
        ours, ref = features._knn2(da, db), _opencv_knn2(da, db)
        np.testing.assert_array_equal(ours[0], ref[0])
        np.testing.assert_allclose(ours[1], ref[1], rtol=1e-6)
        np.testing.assert_allclose(ours[2], ref[2], rtol=1e-6)


def test_knn2_blocks_give_the_same_answer(pair, monkeypatch):
    a, b = pair
    whole = features._knn2(a.descriptors, b.descriptors)
    monkeypatch.setattr(features, "KNN_BLOCK_ROWS", 7)
    for x, y in zip(whole, features._knn2(a.descriptors, b.descriptors)):
        np.testing.assert_array_equal(x, y)


def test_knn2_with_no_neighbours():
    best, d1, d2 = features._knn2(np.ones((3, 128), np.float32), np.zeros((0, 128), np.float32))
    assert best.tolist() == [-1, -1, -1] and np.all(np.isinf(d1)) and np.all(np.isinf(d2))
