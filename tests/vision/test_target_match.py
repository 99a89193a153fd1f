"""Target matching on simulated views (seed slide 21): Yes on a true view, No on an unrelated one, speed."""

import math
import time

import numpy as np
import pytest

from frontend.features import extract
from frontend.target_match import MatchLevel, TargetMatcher, TargetMatchError, TargetThresholds, estimate_relpose

sim_world = pytest.importorskip("service.sim.world")
sim_robot = pytest.importorskip("service.sim.robot")

MATCH_20_BUDGET_MS = 150.0 * 3  # the 150 ms, with slack for a loaded CI machine


@pytest.fixture(scope="module")
def room():
    world = sim_world.load_world(sim_world.shipped_world_path("room"))
    robot = sim_robot.SimRobot(world, camera_profile="ideal", seed=0)
    targets = {tid: extract(img) for tid, img in robot.target_images().items()}
    return world, robot, targets, TargetMatcher(targets, robot.camera)


def _view(robot, pose):
    robot.teleport(pose)
    return extract(robot.capture())


def test_true_view_is_yes_and_best(room):
    world, robot, _, matcher = room
    t = world.targets[0]
    # 0.4 m behind the target pose, 8 degrees turned: large overlap
    pose = (t.x - 0.4 * math.cos(t.theta), t.y - 0.4 * math.sin(t.theta), t.theta + math.radians(8))
    res = matcher.match(_view(robot, pose))
    assert res[0].target_id == t.target_id
    assert res[0].level is MatchLevel.YES
    assert res[0].verified and res[0].relpose is not None
    assert all(a.score >= b.score for a, b in zip(res, res[1:])), "sorted best first"


def test_unrelated_view_is_no(room):
    world, robot, _, matcher = room
    t = world.targets[0]
    # same place, facing the opposite way: sees none of the target's wall
    pose = (t.x, t.y, t.theta + math.pi)
    res = {m.target_id: m for m in matcher.match(_view(robot, pose))}
    assert res[t.target_id].level is MatchLevel.NO


def test_thresholds_validated_and_levels():
    th = TargetThresholds(yes_min_inliers=40, maybe_min_inliers=15)
    assert th.level(39) is MatchLevel.MAYBE and th.level(40) is MatchLevel.YES and th.level(3) is MatchLevel.NO
    with pytest.raises(TargetMatchError, match="maybe"):
        TargetThresholds(yes_min_inliers=10, maybe_min_inliers=20)


def test_nan_rays_are_a_clear_error():
    rays = np.tile([0.0, 0.0, 1.0], (10, 1))
    bad = rays.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN|non-finite"):
        estimate_relpose(bad, rays)


def test_twenty_targets_without_reextraction(room, monkeypatch):
    world, robot, targets, _ = room
    rng = np.random.default_rng(3)
    feats = []
    for _ in range(21):
        t = world.targets[int(rng.integers(len(world.targets)))]
        feats.append(_view(robot, (t.x - rng.uniform(0.3, 1.5) * math.cos(t.theta),
                                   t.y - rng.uniform(0.3, 1.5) * math.sin(t.theta), t.theta + rng.uniform(-0.5, 0.5))))
    matcher = TargetMatcher({i: f for i, f in enumerate(feats[:20])}, robot.camera)
    import frontend.features as features
    calls = []
    monkeypatch.setattr(features, "_make_sift", lambda n: calls.append(n))
    matcher.match(feats[20])  # warm-up
    t0 = time.perf_counter()
    res = matcher.match(feats[20])
    ms = (time.perf_counter() - t0) * 1e3
    assert calls == [] and len(res) == 20
    assert ms < MATCH_20_BUDGET_MS
