"""Triplet distance (seed slides 16-18) on exact and noisy synthetic triples."""

import math

import numpy as np
import pytest

from frontend.camera import PinholeCamera
from frontend.triplet import TripletConfig, TripletError, chain_triples, distance_from_triplet, triangulate_rays

EXACT_TOL_M = 1e-9
NOISY_REL_TOL = 0.02
PIXEL_NOISE_PX = 0.3

CAM = PinholeCamera(height_m=0.5)
POSE_A = (0.0, 0.0, 0.0)
POSE_B = (0.3, 0.02, 0.05)
POSE_T = (2.0, 0.3, 0.2)


def _scene(n=200, seed=1):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(4, 6, n), rng.uniform(-2, 2, n), rng.uniform(0, 2, n)])


def _rays(points, pose, noise_px=0.0, rng=None):
    px, vis = CAM.project_world(points, pose)
    if noise_px:
        px = px + rng.normal(0, noise_px, px.shape)
    return CAM.pixels_to_ideal_rays(px), vis


def _truth():
    return math.hypot(POSE_T[0] - POSE_B[0], POSE_T[1] - POSE_B[1])


def _run(noise_px=0.0, d_ab=0.0, d_at=0.0, seed=0, cfg=None):
    rng = np.random.default_rng(seed)
    pts = _scene()
    (ra, va), (rb, vb), (rt, vt) = (_rays(pts, p, noise_px, rng) for p in (POSE_A, POSE_B, POSE_T))
    vis = va & vb & vt
    return distance_from_triplet(ra[vis], rb[vis], rt[vis], POSE_B[:2], POSE_B[2] + d_ab,
                                 math.atan2(POSE_T[1], POSE_T[0]), POSE_T[2] + d_at, cfg)


def test_exact_triples_give_the_exact_distance_and_target_pose():
    r = _run()
    assert r.valid and r.num_points > 100
    assert abs(r.dist_m - _truth()) < EXACT_TOL_M
    c, s = math.cos(POSE_B[2]), math.sin(POSE_B[2])
    dx, dy = POSE_T[0] - POSE_B[0], POSE_T[1] - POSE_B[1]
    np.testing.assert_allclose(r.t_in_b, (c * dx + s * dy, -s * dx + c * dy, POSE_T[2] - POSE_B[2]), atol=1e-9)


def test_rotation_search_removes_small_rotation_errors():
    err = math.radians(0.3)
    without = _run(d_ab=err, d_at=-err, cfg=TripletConfig(search_steps=1, refine=False))
    with_search = _run(d_ab=err, d_at=-err)
    assert abs(with_search.dist_m - _truth()) < 1e-6
    assert abs(without.dist_m - _truth()) > 100 * abs(with_search.dist_m - _truth())
    np.testing.assert_allclose(with_search.delta_rot_rad, (-err, err), atol=1e-9)


def test_noisy_pixels_relative_error_and_sigma():
    errs, z = [], []
    for seed in range(5):
        r = _run(noise_px=PIXEL_NOISE_PX, seed=seed)
        assert r.valid
        errs.append(abs(r.dist_m - _truth()) / _truth())
        z.append((r.dist_m - _truth()) / r.sigma_m)
    assert np.median(errs) < NOISY_REL_TOL
    assert np.median(np.abs(z)) < 4.0, "sigma should be the right order of magnitude"


def test_degenerate_and_bad_inputs():
    pts = _scene(4)
    ra, _ = _rays(pts, POSE_A)
    r = distance_from_triplet(ra, ra, ra, (0.3, 0.0), 0.0, 0.0, 0.0)
    assert not r.valid and "too few" in r.reason
    pts = _scene()
    ra, _ = _rays(pts, POSE_A)
    r = distance_from_triplet(ra, ra, ra, (0.0, 0.0), 0.0, 0.0, 0.0)
    assert not r.valid and "zero step" in r.reason
    bad = ra.copy()
    bad[3, 1] = np.nan
    with pytest.raises(TripletError, match="NaN"):
        distance_from_triplet(bad, ra, ra, (0.3, 0.0), 0.0, 0.0, 0.0)
    with pytest.raises(TripletError, match="shape"):
        distance_from_triplet(ra, ra[:-1], ra, (0.3, 0.0), 0.0, 0.0, 0.0)


def test_triangulation_and_chaining():
    pts = np.array([[1.0, 0.2, 3.0], [-0.5, -0.1, 2.0]])
    centres = np.array([[0.0, 0, 0], [0.3, 0, 0.1], [-0.2, 0, 0.5]])
    rays = pts[None] - centres[:, None]
    rays /= np.linalg.norm(rays, axis=2, keepdims=True)
    np.testing.assert_allclose(triangulate_rays(rays, centres), pts, atol=1e-12)
    ia, ib, it = chain_triples(np.array([0, 1, 2]), np.array([5, 6, 7]), np.array([6, 7, 9]), np.array([10, 11, 12]),
                               np.array([2]), np.array([99]))
    assert ia.tolist() == [1] and ib.tolist() == [6] and it.tolist() == [10]


RENDERED_REL_TOL = 0.04


@pytest.mark.parametrize("target_index, back_m, side_m, yaw_deg", [(0, 2.0, 0.3, 10.0), (1, 1.5, -0.2, -15.0)])
def test_rendered_triplet_distance_against_truth(target_index, back_m, side_m, yaw_deg):
    from frontend.features import extract
    from frontend.homing import measure_triplet
    from service.sim import robot as sim_robot
    from service.sim import world as sim_world

    world = sim_world.load_world(sim_world.shipped_world_path("room"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=2)
    t = world.targets[target_index]
    c, s = math.cos(t.theta), math.sin(t.theta)
    a = (t.x - back_m * c - side_m * s, t.y - back_m * s + side_m * c, t.theta + math.radians(yaw_deg))
    # the step: face the target centre, go 0.3 m (what homing does)
    beta = math.atan2(t.y - a[1], t.x - a[0]) - a[2]
    lam = 0.3
    hb = a[2] + beta
    b = (a[0] + lam * math.cos(hb), a[1] + lam * math.sin(hb), hb)
    feats = []
    for pose in (a, b):
        robot.teleport(pose)
        feats.append(extract(robot.capture()))
    ft = extract(robot.target_images()[t.target_id])
    meas = measure_triplet(robot.camera, feats[0], feats[1], ft, (lam * math.cos(beta), lam * math.sin(beta)))
    truth = math.hypot(t.x - b[0], t.y - b[1])
    assert meas.distance.valid, meas.distance.reason
    assert abs(meas.distance.dist_m - truth) / truth < RENDERED_REL_TOL
    assert meas.distance.num_points >= 20
