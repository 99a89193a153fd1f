"""Synthetic two-view scenes with ground truth, for tests and `bench/relpose.py`.

Random points on the walls of a rectangular room (world z up, floor z = 0),
seen by `PinholeCamera.project_world` from two robot poses; Gaussian pixel
noise, synthetic outliers (random pixel pairs) and a PROSAC quality order
(correct matches tend to rank higher, like SIFT's ratio test) are added.
Pure: the caller passes the random generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from visnav.se2 import angle_diff


@dataclass(frozen=True)
class TwoViewScene:
    """Matched pixels of two views with ground truth.

    px_a, px_b: (N, 2) measured pixels (with noise; outliers included), sorted best-first.
    is_inlier: (N,) bool, True for correct matches.
    points_w: (N, 3) world points of the correct matches (NaN rows for outliers).
    wTa, wTb: robot poses (x, y, theta) of the two views.
    bearing_rad, dtheta_rad: ground truth planar relative pose of the optical centres (body frame a).
    """

    px_a: np.ndarray
    px_b: np.ndarray
    is_inlier: np.ndarray
    points_w: np.ndarray
    wTa: tuple[float, float, float]
    wTb: tuple[float, float, float]
    bearing_rad: float
    dtheta_rad: float
    noise_px: float


def optical_centre(camera, wTb: tuple[float, float, float]) -> np.ndarray:
    x, y, th = wTb
    return np.array([x + camera.forward_offset_m * math.cos(th), y + camera.forward_offset_m * math.sin(th)])


def true_planar_pose(camera, wTa, wTb) -> tuple[float, float]:
    """(bearing_rad, dtheta_rad) of optical centre b seen from view a (body frame a)."""
    ca, cb = optical_centre(camera, wTa), optical_centre(camera, wTb)
    d = cb - ca
    th = wTa[2]
    bx = math.cos(th) * d[0] + math.sin(th) * d[1]
    by = -math.sin(th) * d[0] + math.cos(th) * d[1]
    dth = angle_diff(wTb[2], wTa[2])
    return math.atan2(by, bx), dth


def wall_points(rng: np.random.Generator, n: int, room_w_m: float = 8.0, room_d_m: float = 6.0,
                wall_h_m: float = 2.5) -> np.ndarray:
    """(n, 3) random points on the four walls of a room [0, w] x [0, d] x [0, h]."""
    perim = 2 * (room_w_m + room_d_m)
    s = rng.uniform(0, perim, n)
    z = rng.uniform(0.0, wall_h_m, n)
    x = np.empty(n)
    y = np.empty(n)
    w, d = room_w_m, room_d_m
    a = s < w
    x[a], y[a] = s[a], 0.0
    b = (s >= w) & (s < w + d)
    x[b], y[b] = w, s[b] - w
    c = (s >= w + d) & (s < 2 * w + d)
    x[c], y[c] = 2 * w + d - s[c], d
    e = s >= 2 * w + d
    x[e], y[e] = 0.0, perim - s[e]
    return np.stack([x, y, z], axis=1)


def single_wall_pixels(rng: np.random.Generator, camera, wTa, wTb, noise_px: float, n: int = 4000
                       ) -> tuple[np.ndarray, np.ndarray]:
    """((M, 2), (M, 2)) noisy pixels in views a and b of the points of one wall (y = 0 of `wall_points`) seen
    in both: a single vertical plane, where two planar motions fit."""
    pts = wall_points(rng, n)
    pts = pts[pts[:, 1] == 0.0]
    pa, va = camera.project_world(pts, wTa)
    pb, vb = camera.project_world(pts, wTb)
    ok = va & vb
    pa = pa[ok] + rng.normal(0, noise_px, (ok.sum(), 2))
    pb = pb[ok] + rng.normal(0, noise_px, (ok.sum(), 2))
    return pa, pb


def random_pose_pair(rng: np.random.Generator, dist_range_m=(0.3, 4.0), max_rot_rad=math.radians(60),
                     room_w_m: float = 8.0, room_d_m: float = 6.0, margin_m: float = 0.7):
    """Two poses inside the room: b at distance in `dist_range_m` from a, heading change up to `max_rot_rad`."""
    for _ in range(1000):
        xa = rng.uniform(margin_m, room_w_m - margin_m)
        ya = rng.uniform(margin_m, room_d_m - margin_m)
        tha = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(*dist_range_m)
        # direction mostly forward-ish (the views must overlap), up to +-80 deg off the heading
        phi = tha + rng.uniform(-math.radians(80), math.radians(80)) + (math.pi if rng.random() < 0.3 else 0.0)
        xb, yb = xa + dist * math.cos(phi), ya + dist * math.sin(phi)
        if not (margin_m < xb < room_w_m - margin_m and margin_m < yb < room_d_m - margin_m):
            continue
        thb = tha + rng.uniform(-max_rot_rad, max_rot_rad)
        return (xa, ya, tha), (xb, yb, thb)
    raise RuntimeError("could not place a pose pair in the room")


def make_scene(rng: np.random.Generator, camera, *, wTa=None, wTb=None, num_points: int = 4000,
               max_matches: int = 400, noise_px: float = 0.5, outlier_rate: float = 0.0,
               camera_b=None, dist_range_m=(0.3, 4.0), max_rot_rad=math.radians(60), min_inliers: int = 30,
               room=(8.0, 6.0, 2.5)) -> TwoViewScene | None:
    """A scene with up to `max_matches` correct matches plus outliers so that outliers / total = `outlier_rate`.

    `camera` projects view a, `camera_b` (default `camera`) view b: pass cameras with different tilt
    to simulate floor unevenness. Returns None when fewer than `min_inliers` points are seen in both.
    """
    cam_b = camera if camera_b is None else camera_b
    if wTa is None or wTb is None:
        wTa, wTb = random_pose_pair(rng, dist_range_m, max_rot_rad, room[0], room[1])
    pts = wall_points(rng, num_points, *room)
    pa, va = camera.project_world(pts, wTa)
    pb, vb = cam_b.project_world(pts, wTb)
    vis = np.nonzero(va & vb)[0]
    if vis.size < min_inliers:
        return None
    vis = vis[:max_matches]
    pts = pts[vis]
    pa = pa[vis] + rng.normal(0.0, noise_px, (vis.size, 2))
    pb = pb[vis] + rng.normal(0.0, noise_px, (vis.size, 2))
    n_in = vis.size
    n_out = int(round(outlier_rate / max(1e-9, 1.0 - outlier_rate) * n_in)) if outlier_rate > 0 else 0
    W, H = camera.width_px, camera.height_px
    oa = rng.uniform([0, 0], [W - 1, H - 1], (n_out, 2))
    ob = rng.uniform([0, 0], [W - 1, H - 1], (n_out, 2))
    px_a = np.concatenate([pa, oa])
    px_b = np.concatenate([pb, ob])
    inl = np.concatenate([np.ones(n_in, bool), np.zeros(n_out, bool)])
    pw = np.concatenate([pts, np.full((n_out, 3), np.nan)])
    # quality: correct matches rank higher on average (a ratio-test-like score)
    quality = np.where(inl, rng.uniform(0.0, 1.0, inl.size), rng.uniform(0.3, 1.3, inl.size))
    o = np.argsort(quality, kind="stable")
    b, d = true_planar_pose(camera, wTa, wTb)
    return TwoViewScene(px_a[o], px_b[o], inl[o], pw[o], tuple(wTa), tuple(wTb), b, d, noise_px)


def volume_points(rng, wTa, n=300, depth=(1.5, 6.0), half_width=3.0, height=(0.0, 2.0)):
    """(n, 3) world points in a box in front of pose wTa (world frame), not coplanar."""
    x, y, th = wTa
    fwd = rng.uniform(*depth, n)
    lat = rng.uniform(-half_width, half_width, n)
    z = rng.uniform(*height, n)
    c, s = math.cos(th), math.sin(th)
    return np.stack([x + c * fwd - s * lat, y + s * fwd + c * lat, z], axis=1)


def two_views(rng, camera, wTa, wTb, n=300, noise_px=0.0, camera_b=None):
    """Noise-free (or noisy) matches of non-coplanar points: (rays_a, rays_b, px_a, px_b, (bearing, dtheta))."""
    cam_b = camera if camera_b is None else camera_b
    pts = volume_points(rng, wTa, n * 4)
    pa, va = camera.project_world(pts, wTa)
    pb, vb = cam_b.project_world(pts, wTb)
    keep = np.nonzero(va & vb)[0][:n]
    pa = pa[keep] + rng.normal(0, noise_px, (keep.size, 2)) if noise_px else pa[keep]
    pb = pb[keep] + rng.normal(0, noise_px, (keep.size, 2)) if noise_px else pb[keep]
    return camera.pixels_to_ideal_rays(pa), cam_b.pixels_to_ideal_rays(pb), pa, pb, true_planar_pose(camera, wTa, wTb)
