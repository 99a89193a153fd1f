"""Room estimation's pure half (seed slides 23-25): walls and free space from triangulated points."""

import math

import numpy as np

from service.mission.room_estimation import RoomEstimationConfig, map_from_points, triangulate_midpoint

WALL_POS_TOL_M = 0.08
POINT_NOISE_M = 0.03


def _seg_dist(p, seg):
    a, b = np.asarray(seg[:2]), np.asarray(seg[2:])
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def _synthetic_room(rng, w=5.0, h=4.0, n=600):
    walls = np.array([[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]], float)
    pts = []
    for x0, y0, x1, y1 in walls:
        t = rng.uniform(0, 1, n)
        pts.append(np.stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0), rng.uniform(0.1, 1.9, n)], 1))
    # a box obstacle 0.4 m wide at (3.5, 2.0): its faces towards the start
    t = rng.uniform(-0.2, 0.2, 150)
    pts.append(np.stack([np.full(150, 3.3), 2.0 + t, rng.uniform(0.1, 0.6, 150)], 1))
    # floor texture and ceiling points are not obstacles
    pts.append(np.stack([rng.uniform(0, w, 200), rng.uniform(0, h, 200), np.zeros(200)], 1))
    pts.append(np.stack([rng.uniform(0, w, 200), rng.uniform(0, h, 200), np.full(200, 2.6)], 1))
    p = np.concatenate(pts)
    return walls, p + rng.normal(0, POINT_NOISE_M, p.shape) * np.array([1, 1, 0.3])


def test_walls_and_free_space_from_synthetic_points():
    rng = np.random.default_rng(3)
    walls_true, pts = _synthetic_room(rng)
    room = map_from_points(pts, (1.5, 2.0), RoomEstimationConfig())
    assert room.walls.shape[0] >= 4
    errs = []
    for seg in room.walls:
        for p in (seg[:2], seg[2:], 0.5 * (seg[:2] + seg[2:])):
            errs.append(min(_seg_dist(p, s) for s in walls_true))
    assert np.median(errs) < WALL_POS_TOL_M, errs
    # free: the start and the room's middle; not the obstacle, not outside
    assert room.is_free(1.5, 2.0) and room.is_free(2.5, 1.0) and room.is_free(4.3, 3.3)
    assert not room.is_free(3.4, 2.0)
    assert not room.is_free(-0.3, 2.0) and not room.is_free(5.3, 2.0)
    # ray distance to the wall ahead
    assert abs(room.ray_distance(1.5, 2.0, math.pi) - 1.5) < 0.3


def test_midpoint_triangulation_exact():
    rng = np.random.default_rng(0)
    X = np.stack([rng.uniform(-2, 2, 50), rng.uniform(-1, 1, 50), rng.uniform(2, 6, 50)], 1)
    th = math.radians(3.0)
    c, s = math.cos(th), math.sin(th)
    R_ab = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    t_ab = np.array([-0.3, 0.0, 0.02])
    ra = X / np.linalg.norm(X, axis=1, keepdims=True)
    Xb = (X - t_ab) @ R_ab  # b-frame coordinates: R_ab^T (X - t)
    rb = Xb / np.linalg.norm(Xb, axis=1, keepdims=True)
    P, par, depth = triangulate_midpoint(ra, rb, R_ab, t_ab)
    np.testing.assert_allclose(P, X, atol=1e-9)
    assert np.all(par > 0)
