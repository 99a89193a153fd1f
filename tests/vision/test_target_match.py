"""Target matching on simulated views (seed slide 21): Yes on a true view, No on an unrelated one, speed."""

import math
import time

import numpy as np
import pytest

from frontend.features import extract
from frontend.target_match import MatchLevel, TargetMatcher, TargetMatchError, TargetThresholds, estimate_relpose
from service.sim import robot as sim_robot
from service.sim import world as sim_world

# The 150 ms budget is measured by bench/target_roc.py; a shared CI machine can only
# check the design: coarse gate + top-K verification vs verifying all 20.
MAX_TIME_RATIO_VS_BRUTE = 0.6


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


@pytest.mark.slow
def test_twenty_targets_without_reextraction(room, monkeypatch):
    world, robot, targets, _ = room
    rng = np.random.default_rng(3)
    feats = []
    for _ in range(6):  # 20 targets from 5 distinct views (the matcher cannot tell), 1 query
        t = world.targets[int(rng.integers(len(world.targets)))]
        feats.append(_view(robot, (t.x - rng.uniform(0.3, 1.5) * math.cos(t.theta),
                                   t.y - rng.uniform(0.3, 1.5) * math.sin(t.theta), t.theta + rng.uniform(-0.5, 0.5))))
    matcher = TargetMatcher({i: feats[i % 5] for i in range(20)}, robot.camera)
    import frontend.features as features
    calls = []
    monkeypatch.setattr(features, "_make_sift", lambda n: calls.append(n))
    matcher.match(feats[5])  # warm-up
    brute = TargetMatcher(matcher._targets, robot.camera,
                          TargetThresholds(coarse_features=10**6, min_coarse_matches=0, max_verify=10**6))
    ours_ms, brute_ms = [], []
    for _ in range(3):  # interleaved, medians: the CI machine is shared
        t0 = time.perf_counter()
        res = matcher.match(feats[5])
        ours_ms.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        brute.match(feats[5])
        brute_ms.append(time.perf_counter() - t0)
    assert calls == [] and len(res) == 20
    assert np.median(ours_ms) < MAX_TIME_RATIO_VS_BRUTE * np.median(brute_ms)


def test_no_matches_is_an_invalid_estimate_without_numbers():
    """Two images without a single match: an invalid typed estimate (no invented pose, no stand-in)."""
    from frontend.camera import PinholeCamera
    from frontend.features import Features
    from frontend.geometry.relpose import MotionModel, RelativePoseEstimate
    from frontend.target_match import relpose_between

    empty = Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), np.zeros(0), (480, 640))
    m, rel = relpose_between(PinholeCamera(), empty, empty)
    assert len(m) == 0 and isinstance(rel, RelativePoseEstimate)
    assert not rel.valid and rel.reason == "no matches" and rel.model is MotionModel.PLANAR
    assert math.isnan(rel.bearing_rad) and math.isnan(rel.dtheta_rad) and rel.alternatives == ()


def test_match_levels_are_ordered():
    assert MatchLevel.NO < MatchLevel.MAYBE < MatchLevel.YES
    assert [lv.name for lv in MatchLevel] == ["NO", "MAYBE", "YES"]
