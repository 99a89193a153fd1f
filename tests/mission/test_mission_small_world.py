"""The whole mission (seed slides 9, 19-36) on the small shipped world through the local context.

One module-scoped run: room estimation, greedy coverage with homing and
reference returns, graph building; then one navigation from a kidnapped pose.
Truth (simulator) is read here only to evaluate.
"""

import math

import numpy as np
import pytest

from service.mission.local_context import LocalMissionContext
from service.mission.mission import MissionConfig, navigate_to, run_mission
from service.mission.report import pose_to_frame, truth_from_world, write_report
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path
from visnav.se2 import wrap_angle

pytestmark = pytest.mark.slow  # the whole small-world mission runs once per module

TARGET_POS_TOL_M = 0.06
TARGET_YAW_TOL_DEG = 3.0
NAV_POS_TOL_M = 0.10
NAV_YAW_TOL_DEG = 3.0
NEES_MEDIAN_MAX = 9.0  # 3 targets: the median of three chi-square(3) draws exceeds 9 with probability < 1 %


@pytest.fixture(scope="module")
def small_run():
    world = load_world(shipped_world_path("small"))
    sim = SimRobot(world, "ideal", seed=0)
    ctx = LocalMissionContext(sim)
    res = run_mission(ctx, MissionConfig(seed=0))
    return world, sim, ctx, res


def test_finds_every_target_and_estimates_it(small_run):
    world, sim, ctx, res = small_run
    assert res.ok, res.reason
    assert sorted(res.targets_found) == sorted(t.target_id for t in world.targets)
    truth = truth_from_world(world, world.start_pose)
    for tid, (p, cov) in res.target_estimates.items():
        t = truth.targets[tid]
        assert math.hypot(p[0] - t[0], p[1] - t[1]) < TARGET_POS_TOL_M, (tid, p, t)
        assert abs(math.degrees(wrap_angle(p[2] - t[2]))) < TARGET_YAW_TOL_DEG
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the room map puts the start in free space and the true walls near the estimated ones
    assert res.room.is_free(0.0, 0.0)
    assert res.graph is not None and len(res.graph.edges) == 3


def test_navigates_from_a_kidnapped_pose(small_run, tmp_path):
    world, sim, ctx, res = small_run
    goal = res.targets_found[0]
    ctx.relocate(2.6, 3.7, math.radians(-120.0))
    nav = navigate_to(ctx, res.graph, goal, room=res.room, seed=1)
    assert nav.success, nav.reason
    want = [t for t in world.targets if t.target_id == goal][0]
    got = sim.true_pose
    assert math.hypot(got[0] - want.x, got[1] - want.y) < NAV_POS_TOL_M
    assert abs(math.degrees(wrap_angle(got[2] - want.theta))) < NAV_YAW_TOL_DEG
    # the report is written with every result.json key
    truth = truth_from_world(world, world.start_pose, ctx.trajectory_true)
    met = write_report(tmp_path, res, truth, [(pose_to_frame(world.start_pose, got), truth.targets[goal])])
    for k in ("targets_total", "targets_found", "images_taken", "travel_m", "target_pos_err_m_median",
              "target_yaw_err_deg_median", "edges_total", "edges_ok", "nav_trials", "nav_success_rate",
              "nav_pos_err_m_median", "wall_s"):
        assert k in met
    assert met["nav_success_rate"] == 1.0
    # honest target uncertainties: NEES of a chi-square(3) (median 2.37), not the 12-32 overconfident
    # scan links and blocked-move odometry give
    assert 0.05 < met["target_nees_median"] < NEES_MEDIAN_MAX
    assert (tmp_path / "report.md").exists() and (tmp_path / "map.png").exists()


WALL_ERR_MEDIAN_TOL_M = 0.10


def test_room_estimate_matches_the_simulator_walls(small_run):
    """Slides 23-25: walls fitted to triangulated points lie on the true walls (reference frame)."""
    from service.mission.report import wall_errors_m

    world, sim, ctx, res = small_run
    truth = truth_from_world(world, world.start_pose)
    room = res.room
    assert room.walls.shape[0] >= 3
    err = wall_errors_m(room.walls, truth.walls)
    assert np.median(err) < WALL_ERR_MEDIAN_TOL_M, err
    # free space: most of it truly free, and it covers a good part of the true free space
    fs = world.free_space_mask(0.1, 0.2)
    c = room.free_centres()
    cos, sin = math.cos(world.start_pose[2]), math.sin(world.start_pose[2])
    wx = world.start_pose[0] + cos * c[:, 0] - sin * c[:, 1]
    wy = world.start_pose[1] + sin * c[:, 0] + cos * c[:, 1]
    truly_free = np.array([world.is_free(x, y, 0.05) for x, y in zip(wx, wy)])
    assert truly_free.mean() > 0.95
    assert len(c) * 0.01 > 0.5 * fs.mask.sum() * 0.01
