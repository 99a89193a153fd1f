"""A find needs the target's whole view: a homing onto a recognised target that ends at a look-alike (the same box
face seen from its other side) adds no coincidence (`MissionConfig.min_find_overlap`); nor does an arrival at an
estimate that ends at one (the reference, an edge's target, a navigation's: `MissionConfig.min_arrival_overlap`)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from factors.measurements import REFERENCE, robot, target
from frontend.features import extract
from frontend.homing_types import HomingResult
from frontend.target_match import relpose_between, view_overlap
from service.mission import arrivals
from service.mission.arrivals import ArrivalsMixin
from service.mission.config import MissionConfig
from service.mission.results import HomingKind
from service.sim.robot import SimRobot
from service.sim.world import load_world, shipped_world_path


class _M(ArrivalsMixin):
    def __init__(self):
        self.added = []
        self.ctx = SimpleNamespace(estimate=lambda k: None, add=self.added.append, pose_key=robot(9), camera=None)
        cfg = MissionConfig()
        self.cfg = SimpleNamespace(homing=None, min_find_overlap=cfg.min_find_overlap,
                                   min_arrival_overlap=cfg.min_arrival_overlap)
        self.drv = SimpleNamespace(images=0)
        self.homings = []


@pytest.fixture
def arrived(monkeypatch):
    def at(overlap):
        res = HomingResult(True, "within tolerance", 3, (0.01, 0.0, 0.0), np.eye(3) * 1e-4, (), 4, overlap)
        monkeypatch.setattr(arrivals, "home", lambda *a, **k: res)
    return at


def test_a_find_at_a_look_alike_is_a_failed_homing_and_adds_nothing(arrived):
    m = _M()
    arrived(0.13)
    assert not m.home_onto(HomingKind.TARGET, 6, None, target(6))
    ev = m.homings[-1]
    assert not ev.success and ev.reason == "look-alike: 13% of the image's features above the horizon in place " \
                                          "(< 20%)"
    assert m.added == []
    assert not m.home_onto(HomingKind.RECOVER, 6, None, target(6)) and m.added == []
    # a navigation's start: recognised from an unknown pose, no estimate to check it (l_room: 1.6 m along a
    # wall whose texture repeats, 14 % of the view)
    assert not m.home_onto(HomingKind.RELOCALISE, 6, None, target(6)) and m.added == []
    assert m.home_onto(HomingKind.REFERENCE, None, None, REFERENCE) and len(m.added) == 1  # its own floor: 10 %
    arrived(0.04)
    assert not m.home_onto(HomingKind.REFERENCE, None, None, REFERENCE) and len(m.added) == 1  # resets the pose
    assert m.homings[-1].reason == "look-alike: 4% of the image's features above the horizon in place (< 10%)"


def test_an_arrival_at_an_estimate_needs_a_tenth_of_its_view(arrived):
    m = _M()
    arrived(0.13)  # graph and navigation arrivals: a changed room may hide part of the view, so a lower floor
    assert m.home_onto(HomingKind.GRAPH, 6, None, target(6)) and len(m.added) == 1
    assert m.home_onto(HomingKind.NAV, 6, None, target(6)) and len(m.added) == 2
    arrived(0.0)  # corridor: a graph edge's homing ended 6 m from its target, facing prints of the same kind
    for kind in (HomingKind.GRAPH, HomingKind.NAV):
        assert not m.home_onto(kind, 6, None, target(6)) and len(m.added) == 2
        assert m.homings[-1].reason == "look-alike: 0% of the image's features above the horizon in place (< 10%)"
    arrived(0.5)
    assert m.home_onto(HomingKind.TARGET, 6, None, target(6)) and len(m.added) == 3
    arrived(math.nan)  # no overlap measured: no arrival
    assert not m.home_onto(HomingKind.TARGET, 6, None, target(6)) and len(m.added) == 3
    assert not m.home_onto(HomingKind.GRAPH, 6, None, target(6)) and len(m.added) == 3


def _overlap(sim: SimRobot, goal_features, pose) -> float:
    """The share of the goal image's view in place in the image rendered at `pose` (as a homing ends)."""
    fc = extract(sim.render_at(pose))
    m, _ = relpose_between(sim.camera, fc, goal_features)
    return view_overlap(sim.camera, fc, goal_features, m)


@pytest.mark.parametrize("world, tid, look_alike", [
    # cluttered's target 6 faces a box whose other long side carries the same texture: seen from across the box
    # (the pose a mission homed onto) the box face reappears in place, the wall behind it does not
    ("cluttered", 6, (6.63, 2.1, math.radians(-179.3))),
    # l_room seed 0: a navigation's relocalisation from an unknown pose homed onto target 5 from 1.6 m further
    # along the wall it faces (the texture repeats), at the target's heading
    ("l_room", 5, (0.909, 3.187, 3.1366)),
])
def test_the_overlap_tells_the_target_pose_from_its_look_alike(world, tid, look_alike):
    w = load_world(shipped_world_path(world))
    sim = SimRobot(w, "ideal", seed=0)
    t = next(t for t in w.targets if t.target_id == tid)
    ft = extract(sim.target_images()[tid])
    floor = MissionConfig().min_find_overlap
    assert _overlap(sim, ft, (t.x + 0.015, t.y - 0.01, t.theta + math.radians(0.2))) > 2 * floor
    assert _overlap(sim, ft, look_alike) < floor


def test_the_overlap_tells_the_reference_from_another_rooms_stone_wall():
    # three_rooms seed 0's reference faces room A's stone wall; a return ended in room C, facing its stone wall
    # (the same procedural kind, another seed) at the same heading
    sim = SimRobot(load_world(shipped_world_path("three_rooms")), "ideal", seed=0)
    ref = (2.117, 2.011, math.radians(-145.06))
    fr = extract(sim.render_at(ref))
    floor = MissionConfig().min_arrival_overlap
    assert _overlap(sim, fr, (ref[0] - 0.015, ref[1] + 0.01, ref[2] - math.radians(0.3))) > 2 * floor
    assert _overlap(sim, fr, (8.061, 3.823, math.radians(-144.79))) < floor
