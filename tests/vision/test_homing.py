"""Closed-loop homing (seed slide 10) on the simulator, and its frame helpers."""

import math

import numpy as np
import pytest

from frontend.features import extract
from frontend.homing import HomingConfig, HomingError, camera_to_robot, home

sim_world = pytest.importorskip("service.sim.world")
sim_robot = pytest.importorskip("service.sim.robot")

FINAL_POS_TOL_M = 0.05
FINAL_YAW_TOL_DEG = 1.0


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


def test_homing_rejects_bad_input():
    with pytest.raises(HomingError, match="Features"):
        home(None, None, np.zeros((10, 10)))
    with pytest.raises(HomingError, match="step_m"):
        HomingConfig(step_m=float("nan"))


def test_a_localised_goal_the_two_view_pose_contradicts_is_not_accepted():
    """The realistic two_rooms mission (session 5 log) accepted a map localisation "at target 5" with the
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
