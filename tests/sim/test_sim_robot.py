"""Simulated robot: motion noise statistics, collisions with clearance, counters, calibration it ships with."""

from __future__ import annotations

import math

import numpy as np
import pytest

from frontend.driver import Driver, MotionReport
from service.sim.robot import FloorUnevenness, SimRobot, wrap_angle

MC_RUNS = 3000
SIGMA_REL_TOL = 0.08  # 3000 samples: std of a sample std is ~1.3 %
CLEARANCE_TOL_M = 0.002


def test_simrobot_is_a_driver_with_calibration_without_tilt(room_world):
    rb: Driver = SimRobot(room_world, "realistic")
    assert rb.camera.pitch_rad == 0.0 and rb.camera.roll_rad == 0.0
    assert rb.camera.dist_coeffs[0] == -0.25
    img = rb.capture()
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert rb.images_taken == 1


def test_odometry_noise_matches_configured_sigmas(test_world):
    beta, dist = 0.8, 0.5
    odo = test_world.odometry
    sb, sd = odo.sigmas(beta, dist)
    assert sb == pytest.approx(odo.rot_floor_rad + odo.rot_per_rad * beta + odo.rot_per_m * dist)
    assert sd == pytest.approx(odo.dist_floor_m + odo.dist_per_m * dist)
    rb = SimRobot(test_world, "ideal", seed=11)
    e_beta, e_dist = [], []
    for _ in range(MC_RUNS):
        rb.teleport((2.0, 2.0, 0.0))
        rep = rb.move(beta, dist)
        assert not rep.blocked
        assert rep.sigma_beta_rad == pytest.approx(sb) and rep.sigma_dist_m == pytest.approx(sd)
        x, y, th = rb.true_pose
        heading = th
        e_beta.append(wrap_angle(heading - rep.beta_rad))
        e_dist.append(math.hypot(x - 2.0, y - 2.0) - rep.dist_m)
    e_beta, e_dist = np.array(e_beta), np.array(e_dist)
    assert abs(e_beta.mean()) < 4 * sb / math.sqrt(MC_RUNS)
    assert abs(e_dist.mean()) < 4 * sd / math.sqrt(MC_RUNS)
    assert e_beta.std() == pytest.approx(sb, rel=SIGMA_REL_TOL)
    assert e_dist.std() == pytest.approx(sd, rel=SIGMA_REL_TOL)
    assert rb.travel_m == pytest.approx(MC_RUNS * dist, rel=0.01)


def test_pure_rotation_has_no_travel_noise(test_world):
    rb = SimRobot(test_world, "ideal", seed=1)
    rep = rb.move(math.pi / 2, 0.0)
    assert rep.dist_m == 0.0 and rep.sigma_dist_m == 0.0 and rep.sigma_beta_rad > 0
    x, y, th = rb.true_pose
    assert (x, y) == (2.0, 2.0)
    assert abs(wrap_angle(th - math.pi / 2)) < 5 * rep.sigma_beta_rad


@pytest.mark.parametrize("heading", [0.0, math.pi / 2, math.pi, -math.pi / 2, 0.7])
def test_collision_stops_short_with_clearance(test_world, heading):
    rb = SimRobot(test_world, "ideal", seed=2)
    rb.teleport((2.0, 2.0, heading))
    rep = rb.move(0.0, 10.0)
    assert rep.blocked
    x, y, _ = rb.true_pose
    d = test_world.distance_to_nearest(np.array([[x, y]]))[0]
    assert test_world.clearance_m - CLEARANCE_TOL_M <= d <= test_world.clearance_m + 0.02
    # the odometry reports what it did, not what it was told
    travelled = math.hypot(x - 2.0, y - 2.0)
    assert rep.dist_m < 10.0
    assert abs(rep.dist_m - travelled) < 5 * rep.sigma_dist_m
    # further motion the same way goes nowhere
    rep2 = rb.move(0.0, 1.0)
    assert rep2.blocked and math.hypot(rb.true_pose[0] - x, rb.true_pose[1] - y) < 0.02


def test_collision_with_obstacle(test_world):
    rb = SimRobot(test_world, "ideal", seed=2)
    rb.teleport((1.0, 1.5, math.pi / 2))  # the box is at (1, 3), 0.6 m wide: face at y = 2.7
    rep = rb.move(0.0, 3.0)
    assert rep.blocked
    assert rb.true_pose[1] == pytest.approx(2.7 - test_world.clearance_m, abs=0.05)


def test_robot_too_close_can_back_away(test_world):
    rb = SimRobot(test_world, "ideal", seed=2)
    rb.teleport((0.1, 2.0, 0.0))  # closer than the clearance to the west wall
    rep = rb.move(0.0, 0.5)
    assert not rep.blocked and rb.true_pose[0] > 0.5


def test_floor_unevenness_is_smooth_seeded_and_has_the_configured_sigma():
    f = FloorUnevenness(math.radians(0.3), seed=4)
    rng = np.random.default_rng(0)
    tilts = np.array([f.tilt(*rng.uniform(0, 20, 2), rng.uniform(-3, 3)) for _ in range(4000)])
    assert tilts.std(axis=0) == pytest.approx([math.radians(0.3)] * 2, rel=0.2)
    assert f.tilt(1.0, 2.0, 0.3) == f.tilt(1.0, 2.0, 0.3)
    a, b = np.array(f.tilt(1.0, 2.0, 0.3)), np.array(f.tilt(1.01, 2.0, 0.3))
    assert np.abs(a - b).max() < math.radians(0.05)  # 1 cm apart: nearly the same


def test_target_images_and_counters(room_world):
    rb = SimRobot(room_world, "ideal", seed=0)
    imgs = rb.target_images()
    assert sorted(imgs) == [t.target_id for t in room_world.targets]
    assert rb.images_taken == 0  # target images are the mission's input, not robot captures
    rb.capture()
    rb.move(0.5, 0.4)
    assert rb.images_taken == 1 and rb.travel_m > 0.3
    assert isinstance(rb.move(0.0, 0.0), MotionReport)


@pytest.mark.slow
def test_blocked_moves_report_the_heading_noise_they_had(test_world):
    """A bump stops the travel but not the heading error drawn before it: the reported sigma is the one
    that error was drawn with (it was once recomputed for the distance covered, 0 for no travel at all:
    the estimator then held a heading the bump had changed as exact)."""
    rb = SimRobot(test_world, "ideal", seed=5)
    z = []
    for _ in range(MC_RUNS // 3):
        rb.teleport((2.0, 2.0, 0.0))
        rb.move(0.0, 10.0)  # to the east wall's clearance
        x, y, th0 = rb.true_pose
        rep = rb.move(0.0, 0.3)  # pushes against the wall: no travel
        assert rep.blocked and rep.dist_m < 0.02
        assert rep.sigma_beta_rad > 0
        z.append(wrap_angle(rb.true_pose[2] - th0 - rep.beta_rad) / rep.sigma_beta_rad)
    z = np.array(z)
    assert z.std() == pytest.approx(1.0, rel=SIGMA_REL_TOL * 1.7)
