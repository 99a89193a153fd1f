"""The room scan's sideways step goes right when a wall stops the left one (simulator truth).

A robot scanning where a drive was blocked stands at the clearance from a wall. Its left steps towards
that wall used to cover almost nothing, and those pairs, which look along the wall, gave no points.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.mission.local_context import LocalMissionContext
from service.mission.mission import MissionConfig, _Mission
from service.mission.room_estimation import estimate_room
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path

# `small` is 4 x 4.5 m with a 0.25 m clearance: 0.30 m from the south wall (y = 0), a step towards it
# stops after 0.05 m or less, so the headings from about 120 to 240 deg cannot step left
START_NEAR_WALL = (2.0, 0.30, 0.0)


@pytest.mark.slow
def test_pairs_whose_left_step_is_blocked_step_right_and_triangulate():
    world = load_world(shipped_world_path("small"))
    robot = SimRobot(world, "ideal", seed=0)
    robot.teleport(START_NEAR_WALL)
    ctx = LocalMissionContext(robot)
    _Mission(ctx, MissionConfig(seed=0)).anchor()
    cfg = MissionConfig().room
    est = estimate_room(ctx, cfg)
    truth = ctx.trajectory_true
    steps = []
    for pr in est.pairs:
        xa, ya, tha = truth[pr.key_a.index]
        xb, yb, _ = truth[pr.key_b.index]
        # b's side of a in a's body frame: +1 left, -1 right
        lateral = -math.sin(tha) * (xb - xa) + math.cos(tha) * (yb - ya)
        steps.append((lateral, pr.points_w.shape[0]))
    lateral = np.array([s[0] for s in steps])
    points = np.array([s[1] for s in steps])
    # every pair has a real baseline, and the headings with the wall to their left stepped right
    assert np.all(np.abs(lateral) > 0.5 * cfg.baseline_m), lateral
    right = lateral < 0
    assert np.count_nonzero(right) >= 3, lateral
    # the right-step pairs that look along the wall triangulate (those facing it see too little texture)
    assert np.count_nonzero(points[right] >= 100) >= 2, (lateral, points)
    # and their points lie on the true walls and box as well as the left-step pairs' do (a baseline on the
    # wrong side would mirror them): median distance to the truth over range
    t0 = truth[0]
    c, s = math.cos(t0[2]), math.sin(t0[2])

    def relative_error(pairs) -> float:
        errs = []
        for pr in pairs:
            p = pr.points_w[(pr.points_w[:, 2] > 0.1) & (pr.points_w[:, 2] < 2.0)]
            xy = np.stack([t0[0] + c * p[:, 0] - s * p[:, 1], t0[1] + s * p[:, 0] + c * p[:, 1]], axis=1)
            xa, ya, _ = truth[pr.key_a.index]
            errs.append(world.distance_to_nearest(xy) / np.hypot(xy[:, 0] - xa, xy[:, 1] - ya))
        return float(np.median(np.concatenate(errs)))

    err_right = relative_error([pr for pr, r in zip(est.pairs, right) if r])
    err_left = relative_error([pr for pr, r in zip(est.pairs, right) if not r])
    assert err_right < 0.05 and err_right < 1.5 * err_left, (err_right, err_left)
