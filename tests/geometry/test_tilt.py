"""Mount tilt from rotation axes: conventions, exact recovery, closed loop on a fake and the simulated robot."""

import math

import cv2
import numpy as np
import pytest

from frontend.calibration import MAX_PLANAR_FLOOR_TILT_RAD, calibrate_tilt, floor_tilt
from frontend.camera import PinholeCamera, tilt_rotation
from frontend.driver import MotionReport
from frontend.geometry.planar_essential import rot_y
from frontend.geometry.tilt import axis_from_tilt, estimate_axis, estimate_pure_rotation, tilt_from_axis

EXACT_RAD = 1e-9
CALIB_TOL_DEG = 0.2


@pytest.mark.parametrize("pitch_deg,roll_deg", [(0, 0), (3, 1), (-2, 4), (10, -5)])
def test_axis_is_the_ideal_up_direction_in_the_camera_frame(pitch_deg, roll_deg):
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    iRc = tilt_rotation(p, r)
    a = axis_from_tilt(p, r)
    np.testing.assert_allclose(iRc @ a, [0.0, -1.0, 0.0], atol=1e-12)
    p2, r2 = tilt_from_axis(a)
    assert abs(p2 - p) < EXACT_RAD and abs(r2 - r) < EXACT_RAD
    p3, r3 = tilt_from_axis(-2.0 * a)  # sign and length do not matter
    assert abs(p3 - p) < EXACT_RAD and abs(r3 - r) < EXACT_RAD


def test_axis_from_exact_in_place_rotations():
    p, r = math.radians(3.0), math.radians(1.0)
    iRc = tilt_rotation(p, r)
    rots = [iRc.T @ rot_y(a) @ iRc for a in np.radians([10, 20, -15, 30])]
    est = estimate_axis(rots)
    p2, r2 = tilt_from_axis(est.axis_c)
    assert abs(p2 - p) < EXACT_RAD and abs(r2 - r) < EXACT_RAD
    assert est.residual_rad < 1e-9
    with pytest.raises(ValueError, match="larger than 1 degree"):
        estimate_axis([np.eye(3)])


def test_pure_rotation_fit_recovers_rotation_with_outliers():
    rng = np.random.default_rng(40)
    R = tilt_rotation(0.05, 0.02).T @ rot_y(0.3) @ tilt_rotation(0.05, 0.02)
    ra = rng.normal(size=(200, 3)) * [0.4, 0.3, 0.0] + [0, 0, 1]
    ra /= np.linalg.norm(ra, axis=1, keepdims=True)
    rb = ra @ R.T
    rb[:50] = rng.normal(size=(50, 3)) * [0.4, 0.3, 0.0] + [0, 0, 1]
    rb /= np.linalg.norm(rb, axis=1, keepdims=True)
    fit = estimate_pure_rotation(ra, rb)
    assert fit.valid and fit.num_inliers >= 150
    np.testing.assert_allclose(fit.R, R, atol=1e-9)


class FakeRobot:
    """A driver whose 'images' are its poses; the matcher projects fixed world points with the true camera."""

    def __init__(self, camera, rng):
        self.camera = camera
        self.pose = np.array([2.0, 2.0, 0.3])
        self.rng = rng
        d = rng.uniform(2.0, 6.0, 3000)
        az = rng.uniform(-math.pi, math.pi, 3000)
        self.points = np.stack([2.0 + d * np.cos(az), 2.0 + d * np.sin(az), rng.uniform(0.0, 2.0, 3000)], axis=1)

    def capture(self):
        return self.pose.copy()

    def move(self, beta, dist):
        self.pose[2] += beta
        self.pose[:2] += dist * np.array([math.cos(self.pose[2]), math.sin(self.pose[2])])
        return MotionReport(beta, dist, 1e-3, 1e-3, False)

    def match(self, pose_a, pose_b):
        pa, va = self.camera.project_world(self.points, tuple(pose_a))
        pb, vb = self.camera.project_world(self.points, tuple(pose_b))
        ok = va & vb
        return pa[ok] + self.rng.normal(0, 0.3, (ok.sum(), 2)), pb[ok] + self.rng.normal(0, 0.3, (ok.sum(), 2))


def test_calibrate_tilt_closed_loop_on_fake_robot():
    true_cam = PinholeCamera(pitch_rad=math.radians(3.0), roll_rad=math.radians(1.0),
                             dist_coeffs=(-0.25, 0.08, 0, 0, 0))
    robot = FakeRobot(true_cam, np.random.default_rng(41))
    start_heading = robot.pose[2]
    cal = calibrate_tilt(robot, true_cam.with_tilt(0.0, 0.0), matcher=robot.match, spots=2)
    assert cal.valid and cal.num_rotations >= 6 and cal.num_translations >= 1
    assert abs(math.degrees(cal.pitch_rad) - 3.0) < CALIB_TOL_DEG
    assert abs(math.degrees(cal.roll_rad) - 1.0) < CALIB_TOL_DEG
    cam = cal.apply(true_cam.with_tilt(0.0, 0.0))
    assert cam.pitch_rad == cal.pitch_rad and cam.roll_rad == cal.roll_rad
    # a flat floor: the straight moves do not tilt the camera, the planar model holds
    assert cal.floor_tilt_rad < 0.2 * MAX_PLANAR_FLOOR_TILT_RAD and cal.planar_motion and cam.planar_motion
    # each spot returns to its heading, then turns on to the next
    assert abs(math.remainder(robot.pose[2] - start_heading - math.radians(110.0), 2 * math.pi)) < 1e-9


class TiltingFloorRobot(FakeRobot):
    """The fake robot on a floor whose slope changes along x: the camera pitches with it as it drives."""

    PITCH_PER_M = math.radians(1.0)

    def match(self, pose_a, pose_b):
        cams = [self.camera.with_tilt(self.camera.pitch_rad + self.PITCH_PER_M * (p[0] - 2.0), self.camera.roll_rad)
                for p in (pose_a, pose_b)]
        pa, va = cams[0].project_world(self.points, tuple(pose_a))
        pb, vb = cams[1].project_world(self.points, tuple(pose_b))
        ok = va & vb
        return pa[ok] + self.rng.normal(0, 0.3, (ok.sum(), 2)), pb[ok] + self.rng.normal(0, 0.3, (ok.sum(), 2))


def test_calibrate_tilt_says_when_the_floor_tilts():
    """0.3 m moves along x on a floor that pitches the camera 1 deg per metre: the moves' relative rotations
    turn the up axis by up to 0.3 deg (less on moves across x), so the planar model is declared not to hold."""
    true_cam = PinholeCamera(pitch_rad=math.radians(3.0), roll_rad=math.radians(1.0))
    robot = TiltingFloorRobot(true_cam, np.random.default_rng(42))
    cal = calibrate_tilt(robot, true_cam.with_tilt(0.0, 0.0), matcher=robot.match, spots=3)
    assert cal.valid and cal.num_translations == 3
    assert cal.floor_tilt_rad > MAX_PLANAR_FLOOR_TILT_RAD and not cal.planar_motion
    cam = cal.apply(true_cam.with_tilt(0.0, 0.0))
    assert not cam.planar_motion and cam.pitch_rad == cal.pitch_rad


def test_floor_tilt_is_the_angle_a_move_turns_the_up_axis():
    a = axis_from_tilt(math.radians(3.0), math.radians(1.0))
    level = [tilt_rotation(0.0, 0.0)]
    assert floor_tilt(level, a) == 0.0 and math.isnan(floor_tilt([], a))
    # a move that pitches the camera by 0.4 deg about its x axis (perpendicular to a up to the mount tilt)
    R = cv2.Rodrigues(np.array([math.radians(0.4), 0.0, 0.0]))[0]
    assert abs(math.degrees(floor_tilt([R, R, np.eye(3)], a)) - 0.4) < 0.01


@pytest.mark.slow
def test_calibrate_tilt_on_simulated_realistic_camera():
    from service.sim import robot as sim
    from service.sim import world as world_mod
    world = world_mod.load_world(world_mod.shipped_world_path("room"))
    robot = sim.SimRobot(world, "realistic", seed=3)
    truth = robot.profile.camera
    cal = calibrate_tilt(robot, robot.camera, spots=2, steps=2)
    a_true = axis_from_tilt(truth.pitch_rad, truth.roll_rad)
    err_deg = math.degrees(math.acos(min(1.0, abs(float(a_true @ cal.axis_c)))))
    assert cal.valid and err_deg < CALIB_TOL_DEG
    # the realistic profile's 0.3 deg floor jitter (measured 0.24-0.56 deg over 3 worlds x 3 seeds; ideal 0.006-0.021)
    assert cal.floor_tilt_rad > 1.5 * MAX_PLANAR_FLOOR_TILT_RAD and not cal.planar_motion


def test_default_matcher_extracts_each_calibration_image_once(monkeypatch):
    import frontend.features as features

    class TextureRobot(FakeRobot):
        """Captures a new random texture every time: the count of extractions is what is checked."""

        captures = 0

        def capture(self):
            self.captures += 1
            return (self.rng.random((120, 160)) * 255).astype(np.uint8)

    calls = []
    real = features.extract
    monkeypatch.setattr(features, "extract", lambda img, *a, **k: calls.append(id(img)) or real(img, *a, **k))
    robot = TextureRobot(PinholeCamera(), np.random.default_rng(3))
    calibrate_tilt(robot, PinholeCamera(), spots=2)
    assert len(calls) == robot.captures == len(set(calls))
