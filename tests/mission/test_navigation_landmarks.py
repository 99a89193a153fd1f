"""`navigate_to` relocalised on a landmark (a stored keyframe): it enters the graph at the nearest target."""

from __future__ import annotations

import numpy as np

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import NodeKey, NodeKind, robot, target
from service.mission import navigation
from service.mission.drive import DRIVE_STATE
from service.mission.navigation import NavigationState
from service.mission.results import HomingEvent

COV = tuple(tuple(float(v) for v in r) for r in np.diag([1e-4, 1e-4, 1e-5]))


class _Ctx:
    """Estimates only: the turn, the homing and the drives are replaced in the test."""

    def __init__(self):
        rng = np.random.default_rng(0)
        self.target_images = {i: rng.integers(0, 256, (48, 64), dtype=np.uint8) for i in (1, 2, 3)}
        self.camera = None
        self.pose_key = robot(9)
        self.poses = {robot(9): np.array([2.1, 0.1, 0.0]), target(1): np.array([0.0, 0.0, 0.0]),
                      target(2): np.array([2.0, 0.0, 0.0]), target(3): np.array([2.0, 3.0, 0.0])}

    def estimate(self, key):
        p = self.poses.get(key)
        return None if p is None else (p, np.asarray(COV))

    def progress(self, phase, **info):
        pass


def _graph() -> TargetGraph:
    nodes = tuple(TargetNode(i, x, y, 0.0, COV) for i, x, y in ((1, 0.0, 0.0), (2, 2.0, 0.0), (3, 2.0, 3.0)))
    e = np.diag([1e-3, 1e-3, 1e-4])
    edges = (TargetEdge.from_pose_cov(1, 2, (2.0, 0.0, 0.0), e), TargetEdge.from_pose_cov(2, 3, (0.0, 3.0, 0.0), e),
             TargetEdge.from_pose_cov(1, 3, (2.0, 3.0, 0.0), 100 * e))
    return TargetGraph(nodes=nodes, edges=edges)


def test_a_landmark_start_enters_the_graph_at_the_nearest_target(monkeypatch):
    landmark = NodeKey(NodeKind.REFERENCE, 4)
    seen = {}

    def relocalise(m, known, landmarks, rng, max_random_moves=8, kind=None):
        seen["known"], seen["landmarks"] = sorted(known), dict(landmarks)
        return -1, 0  # homed onto the landmark

    homed = []
    monkeypatch.setattr(navigation, "relocalise", relocalise)
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: None, raising=False)
    def home_onto(self, kind, tid, f, node):
        homed.append(tid)
        self.homings.append(HomingEvent(kind, tid, True, "within tolerance", 3, (0.0, 0.0, 0.0),
                                        jump_sigmas=4.2 if tid == 2 else 0.5))
        return True

    monkeypatch.setattr(NavigationState, "home_onto", home_onto)
    res = navigation.navigate_to(_Ctx(), _graph(), 3, landmarks={-1: (landmark, None)})
    assert seen["known"] == [1, 2, 3] and seen["landmarks"] == {-1: (landmark, None)}
    assert res.success and res.start_id == 2 and res.path == (2, 3)
    assert homed == [2, 3]  # the way in (nearest the robot's estimate) is approached and homed onto too
    assert res.landmark_id == -1 and res.landmark_jump_sigmas == 4.2  # the first homing after the landmark


def test_a_target_start_is_not_homed_onto_again(monkeypatch):
    homed = []
    monkeypatch.setattr(navigation, "relocalise", lambda m, known, landmarks, rng, *a, **k: (1, 0))
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: None, raising=False)
    monkeypatch.setattr(NavigationState, "home_onto", lambda self, kind, tid, f, node: homed.append(tid) or True)
    res = navigation.navigate_to(_Ctx(), _graph(), 3)
    assert res.success and res.path == (1, 2, 3) and homed == [2, 3]


def test_a_target_measured_afresh_is_approached_and_homed_onto_at_its_fresh_node(monkeypatch):
    fresh = NodeKey(NodeKind.REFERENCE, 7)
    ctx = _Ctx()
    ctx.poses[fresh] = np.array([2.0, 3.4, 0.0])  # where target 3 was measured again; T(3) holds the old pose
    seen = {}

    def relocalise(m, known, landmarks, rng, *a, **k):
        seen["known"] = {i: node for i, (node, _) in known.items()}
        return 1, 0

    approached, homed = [], []
    monkeypatch.setattr(navigation, "relocalise", relocalise)
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: approached.append(tuple(t)), raising=False)
    monkeypatch.setattr(NavigationState, "home_onto",
                        lambda self, kind, tid, f, node: homed.append((tid, node)) or True)
    res = navigation.navigate_to(ctx, _graph(), 3, target_nodes={3: fresh})
    assert seen["known"] == {1: target(1), 2: target(2), 3: fresh}  # relocalising onto 3 also holds it there
    assert res.success and res.path == (1, 2, 3) and homed == [(2, target(2)), (3, fresh)]
    assert approached[-1] == (2.0, 3.4, 0.0)


def test_the_navigation_state_has_everything_a_drive_works_on(monkeypatch):
    missing = []

    def relocalise(m, known, landmarks, rng, *a, **k):
        missing.extend(a for a in DRIVE_STATE if not hasattr(m, a))
        return None, 0

    monkeypatch.setattr(navigation, "relocalise", relocalise)
    res = navigation.navigate_to(_Ctx(), _graph(), 3)
    assert not res.success and missing == []


def test_a_failed_arrival_on_the_path_relocalises_again_and_replans(monkeypatch):
    """The arrival at target 2 fails once: the robot turns again, homes onto target 2 (seen from where it
    stands now) and follows the path from there; the failed leg is reported for the map's refresh."""
    starts = iter([(1, 0), (2, 1)])
    relocs = []

    def relocalise(m, known, landmarks, rng, *a, **k):
        relocs.append(m.ctx.pose_key)
        return next(starts)

    tries = {2: [False, False]}  # the first arrival at 2 fails on both of its homing tries
    homed = []
    monkeypatch.setattr(navigation, "relocalise", relocalise)
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: None, raising=False)
    monkeypatch.setattr(NavigationState, "home_onto",
                        lambda self, kind, tid, f, node: homed.append(tid) or (tries.get(tid) or [True]).pop(0))
    res = navigation.navigate_to(_Ctx(), _graph(), 3)
    assert len(relocs) == 2 and homed == [2, 2, 3]
    assert res.success and res.reason == "reached" and res.start_id == 2 and res.path == (2, 3)
    assert res.relocalisations == 1 and res.failed_legs == ((1, 2),) and res.random_moves == 1


def test_a_navigation_gives_up_after_its_relocalisation_retries(monkeypatch):
    relocs = []
    monkeypatch.setattr(navigation, "relocalise", lambda m, *a, **k: relocs.append(1) or (1, 0))
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: None, raising=False)
    monkeypatch.setattr(NavigationState, "home_onto", lambda self, kind, tid, f, node: tid != 2)
    res = navigation.navigate_to(_Ctx(), _graph(), 3)
    retries = navigation.MissionConfig().nav_relocalise_retries
    assert len(relocs) == 1 + retries and res.relocalisations == retries
    assert not res.success and res.reason == "homing onto target 2 failed" and res.path == (1, 2, 3)
    assert res.failed_legs == ((1, 2),) * (1 + retries)


def test_no_target_recognised_after_a_failed_arrival_says_so(monkeypatch):
    starts = iter([(1, 0), (None, 8)])
    monkeypatch.setattr(navigation, "relocalise", lambda m, *a, **k: next(starts))
    monkeypatch.setattr(NavigationState, "approach", lambda self, t: None, raising=False)
    monkeypatch.setattr(NavigationState, "home_onto", lambda self, kind, tid, f, node: False)
    res = navigation.navigate_to(_Ctx(), _graph(), 3)
    assert not res.success and res.reason == "no graph target recognised after homing onto target 2 failed"
    assert res.start_id is None and res.path == () and res.random_moves == 8 and res.final_pose is None
