"""Closed-loop homing (seed slide 10) on the simulator, and its frame helpers."""

import math

import numpy as np
import pytest

from frontend.features import extract
from frontend.homing import HomingConfig, HomingError, camera_to_robot, home
from service.mission.report import pose_to_frame, target_nees
from service.sim import robot as sim_robot
from service.sim import world as sim_world

FINAL_POS_TOL_M = 0.05
FINAL_YAW_TOL_DEG = 1.0
NEES_3DOF_P99 = 11.34


def test_camera_to_robot_offset_round_trip():
    # robot turns 90 deg in place: camera centre 0.1 m ahead moves from (0.1, 0) to (0, 0.1)
    t_cam = (-0.1, 0.1, math.pi / 2)
    np.testing.assert_allclose(camera_to_robot(t_cam, 0.1), (0.0, 0.0, math.pi / 2), atol=1e-12)
    np.testing.assert_allclose(camera_to_robot((1.0, 0.2, 0.3), 0.0), (1.0, 0.2, 0.3), atol=1e-12)


def test_homing_converges_on_the_simulator():
    world = sim_world.load_world(sim_world.shipped_world_path("room"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=1)
    t = world.targets[1]
    target = extract(robot.target_images()[t.target_id])
    start = (t.x - 1.2 * math.cos(t.theta) + 0.15, t.y - 1.2 * math.sin(t.theta) - 0.1, t.theta + math.radians(20))
    robot.teleport(start)
    res = home(robot, robot.camera, target, HomingConfig())
    x, y, th = robot.true_pose
    assert res.success, res.reason
    assert math.hypot(x - t.x, y - t.y) < FINAL_POS_TOL_M
    assert abs(math.degrees((th - t.theta + math.pi) % (2 * math.pi) - math.pi)) < FINAL_YAW_TOL_DEG
    assert res.steps == sum(len(r.commands) for r in res.records)
    assert any(r.kind == "triplet" and r.triplet is not None and r.triplet.valid for r in res.records)
    assert np.all(np.isfinite(res.residual)) and res.residual_cov.shape == (3, 3)
    # the reported residual is honest against the truth (chi-square, 3 DOF, 99 %)
    true_res = pose_to_frame((x, y, th), (t.x, t.y, t.theta))
    assert target_nees(res.residual, res.residual_cov, true_res) < NEES_3DOF_P99, (res.residual, true_res)


@pytest.mark.parametrize("side_m", [0.10, -0.10])
def test_homing_from_a_small_sideways_offset_arrives(side_m):
    """10 cm beside the goal, same heading: the triplet baseline is tiny, the answer must still converge."""
    world = sim_world.load_world(sim_world.shipped_world_path("two_rooms"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=1)
    t = world.targets[0]
    target = extract(robot.target_images()[t.target_id])
    robot.teleport((t.x - side_m * math.sin(t.theta), t.y + side_m * math.cos(t.theta), t.theta))
    res = home(robot, robot.camera, target, HomingConfig())
    x, y, th = robot.true_pose
    assert res.success, res.reason
    assert math.hypot(x - t.x, y - t.y) < FINAL_POS_TOL_M
    assert abs(math.degrees((th - t.theta + math.pi) % (2 * math.pi) - math.pi)) < FINAL_YAW_TOL_DEG


def test_homing_with_the_target_behind_and_an_obstacle_ahead_steps_back_and_arrives():
    """`cluttered`'s target 4 faces the east shelf from 1.4 m; the robot stands 1.1 m past it, 0.3 m from the
    shelf, facing it: a step to either side of the view is blocked at once, so the triplet's step is made
    backwards (a half turn, the step, a turn back) and the homing arrives."""
    world = sim_world.load_world(sim_world.shipped_world_path("cluttered"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=1)
    t = next(t for t in world.targets if t.target_id == 4)
    target = extract(robot.target_images()[t.target_id])
    robot.teleport((t.x + 1.1 * math.cos(t.theta), t.y + 1.1 * math.sin(t.theta), t.theta))
    res = home(robot, robot.camera, target, HomingConfig())
    x, y, th = robot.true_pose
    assert res.success, res.reason
    assert math.hypot(x - t.x, y - t.y) < FINAL_POS_TOL_M
    assert abs(math.degrees((th - t.theta + math.pi) % (2 * math.pi) - math.pi)) < FINAL_YAW_TOL_DEG
    backs = [r for r in res.records if r.kind == "triplet" and r.commands and r.commands[0] == (math.pi, 0.3)]
    assert backs and backs[0].triplet is not None and backs[0].triplet.valid  # the step back measured it


@pytest.mark.parametrize("camera_profile", ["ideal", "realistic"])
@pytest.mark.parametrize("ahead_m, side_m, heading_deg", [(0.10, 0.0, 5.0), (0.03, -0.01, 3.5)])
def test_homing_with_the_target_just_behind_steps_back_and_arrives(camera_profile, ahead_m, side_m, heading_deg):
    """`corridor`'s target 3 faces a wall 0.9 m away. A robot a few centimetres in front of it that stepped
    forward would see the wall a third nearer, too unlike the target image to match again (the missions'
    homings there failed that way). With the target behind its view, the triplet's step is made backwards
    (a half turn, the step, a turn back), which keeps all of the target's view in the image."""
    world = sim_world.load_world(sim_world.shipped_world_path("corridor"))
    robot = sim_robot.SimRobot(world, camera_profile=camera_profile, seed=0)
    cam = robot.camera
    if camera_profile == "realistic":
        cam = cam.with_tilt(robot.profile.camera.pitch_rad, robot.profile.camera.roll_rad)
    t = next(t for t in world.targets if t.target_id == 3)
    target = extract(robot.target_images()[t.target_id])
    c, s = math.cos(t.theta), math.sin(t.theta)
    start = (t.x + ahead_m * c - side_m * s, t.y + ahead_m * s + side_m * c, t.theta + math.radians(heading_deg))
    robot.teleport(start)
    res = home(robot, cam, target, HomingConfig())
    x, y, th = robot.true_pose
    assert res.success, res.reason
    assert math.hypot(x - t.x, y - t.y) < FINAL_POS_TOL_M
    assert abs(math.degrees((th - t.theta + math.pi) % (2 * math.pi) - math.pi)) < FINAL_YAW_TOL_DEG
    first = next(r for r in res.records if r.kind == "triplet" and r.commands)
    assert first.commands[0] == (math.pi, 0.3)  # the first step was made backwards


def test_homing_rejects_bad_input():
    with pytest.raises(HomingError, match="Features"):
        home(None, None, np.zeros((10, 10)))
    with pytest.raises(HomingError, match="step_m"):
        HomingConfig(step_m=float("nan"))


def test_a_localised_goal_the_two_view_pose_contradicts_is_not_accepted():
    """A recorded realistic two_rooms mission accepted a map localisation "at target 5" with the
    robot 0.29 m beside it and 8.4 deg off (a wall 1.7 m ahead: lateral offset and heading trade off in the
    resection). The two-view pose of that image to the target image says 8.5 deg: the goal is refused
    there, and confirmed at the target pose itself."""
    from frontend.homing import _Session

    world = sim_world.load_world(sim_world.shipped_world_path("two_rooms"))
    robot = sim_robot.SimRobot(world, camera_profile="realistic", seed=0)
    true_cam = robot.profile.camera
    cam = robot.camera.with_tilt(true_cam.pitch_rad, true_cam.roll_rad)
    t = next(t for t in world.targets if t.target_id == 5)
    s = _Session(robot, cam, extract(robot.target_images()[5]), HomingConfig())
    beside = (9.162, 3.054, math.radians(-8.40))
    why = s.confirm_at_goal(extract(robot.render_at(beside)), (0.0, 0.0, 0.0))
    assert "two-view heading change +8." in why
    jitter = (t.x + 0.005, t.y - 0.005, t.theta + math.radians(0.1))
    assert s.confirm_at_goal(extract(robot.render_at(jitter)), (0.005, 0.005, math.radians(-0.1))) == ""


def _synthetic_map_views(rng, c_in_t_cam):
    """A target camera t at the origin, 3-D points in front of it, and a current camera c at
    c_in_t_cam = (x, z, psi) in t's camera frame: matched Features of both views and the exact map."""
    from frontend.camera import PinholeCamera
    from frontend.features import Features
    from frontend.homing import _project

    cam = PinholeCamera()
    n = 120
    pts = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-0.4, 0.4, n), rng.uniform(2.0, 5.0, n)])
    K = np.array([[cam.fx_px, cam.cx_px], [cam.fy_px, cam.cy_px]])
    px_t = pts[:, :2] / pts[:, 2:] * K[:, 0] + K[:, 1]
    px_c = _project(pts, np.asarray(c_in_t_cam, float)) * K[:, 0] + K[:, 1]
    desc = rng.normal(size=(n, 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)

    def feats(px):
        return Features(px, desc.copy(), np.linspace(1.0, 0.5, n), np.full(n, 3.0), (cam.height_px, cam.width_px))

    return cam, feats(px_c), feats(px_t), {j: pts[j] for j in range(n)}


def test_map_localisation_recovers_the_pose_and_rejects_a_map_that_does_not_fit():
    from frontend.homing import _inverse, localize_against_map

    rng = np.random.default_rng(3)
    c_in_t = (0.4, -0.6, math.radians(8.0))  # camera axes: 0.4 m right, 0.6 m behind, turned 8 deg
    cam, fc, ft, map_t = _synthetic_map_views(rng, c_in_t)
    t_in_c = _inverse((c_in_t[1], -c_in_t[0], c_in_t[2]))  # body axes: x forward = z, y left = -x
    init = (t_in_c[0] + 0.05, t_in_c[1] - 0.05, t_in_c[2] + 0.02)
    loc = localize_against_map(cam, fc, ft, map_t, init, max_rms_px=2.5)
    assert loc.valid and not loc.misfit, loc.reason
    np.testing.assert_allclose(loc.t_in_c, t_in_c, atol=1e-6)
    assert loc.rms_px < 1e-3
    # the same points at wrong depths (a map from a wrong triplet): the image cannot be explained
    bad = {j: p * rng.uniform(0.5, 2.0) for j, p in map_t.items()}
    loc = localize_against_map(cam, fc, ft, bad, init, max_rms_px=2.5)
    assert not loc.valid and loc.misfit
    assert "does not fit" in loc.reason and loc.rms_px > 2.5
    # without the gate the misfit is returned as a (wrong) localisation
    assert localize_against_map(cam, fc, ft, bad, init).valid
