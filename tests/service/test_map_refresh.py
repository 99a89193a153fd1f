"""`service.map_refresh`: the stale-edge rule, the re-measurement's drives and the map it writes back."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

import gtsam
import numpy as np
import pytest

from factors.graph import TargetEdge, TargetGraph, TargetNode
from factors.measurements import REFERENCE, NodeKey, NodeKind, robot, target
from service import map_refresh as mr
from service.map_service import keyframe_key
from service.map_store import MapUpdate, StoredKeyframe, StoredMap, load_map, save_map
from service.mission.drive import DriveOutcome

COV = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))


def _graph3() -> TargetGraph:
    nodes = (TargetNode(1, 0.0, 0.0, 0.0, COV), TargetNode(2, 1.0, 0.0, 0.0, COV), TargetNode(3, 1.0, 1.0, 0.0, COV))
    return TargetGraph(nodes=nodes, edges=(TargetEdge.failed(1, 2),))


# ------------------------------------------------------------------ the rule
def test_a_failed_homing_marks_the_edge_into_that_target_stale():
    g = _graph3()
    assert mr.stale_edges(g, (1, 2, 3), False, "homing onto target 3 failed", (1.0, 0.5, 0.0)) == [
        mr.StaleEdge(2, 3, "homing failed")]
    assert mr.stale_edges(g, (1, 2), False, "homing onto target 1 failed", None) == []  # entering the graph
    assert mr.stale_edges(g, (), False, "no graph target recognised", None) == []


def test_a_goto_ending_over_3_sigma_off_the_stored_goal_marks_the_last_edge_stale():
    g = _graph3()
    sigma_m = (1e-4 + mr.HOMING_SIGMA_M ** 2) ** 0.5
    assert mr.stale_edges(g, (1, 2, 3), True, "reached", (1.0 + 2.9 * sigma_m, 1.0, 0.0)) == []
    [st] = mr.stale_edges(g, (1, 2, 3), True, "reached", (1.0 + 3.1 * sigma_m, 1.0, 0.0))
    assert (st.from_id, st.to_id, st.pair) == (2, 3, (2, 3)) and st.why == "ends 3.1 sigma off the stored target"
    assert mr.stale_edges(g, (3,), True, "reached", (2.0, 2.0, 0.0)) == []  # no edge driven
    sigma_th = (1e-4 + math.radians(mr.HOMING_SIGMA_DEG) ** 2) ** 0.5
    [st] = mr.stale_edges(g, (3, 1), True, "reached", (0.0, 0.0, -3.2 * sigma_th))  # heading alone, wrapped
    assert st.pair == (1, 3) and st.why == "ends 3.2 sigma off the stored target"


def test_the_bench_uses_the_services_rule():
    from bench import map_sessions as ms

    assert ms.stale_edges is mr.stale_edges and ms.STALE_SIGMAS is mr.STALE_SIGMAS
    assert ms.StaleEdge is mr.StaleEdge


# ------------------------------------------------------------------ composing a pose
def test_compose_matches_gtsam_and_its_covariance_the_spread_of_samples():
    a, rel = np.array([0.4, -0.3, 2.5]), np.array([1.2, 0.7, 1.1])
    ca, cr = np.diag([4e-4, 1e-4, 2e-4]), np.array([[3e-4, 5e-5, 0.0], [5e-5, 2e-4, 1e-5], [0.0, 1e-5, 1e-4]])
    p, c = mr.compose_xyt(a, ca, rel, cr)
    want = gtsam.Pose2(*a).compose(gtsam.Pose2(*rel))
    assert p == pytest.approx([want.x(), want.y(), want.theta()], abs=1e-12)
    rng = np.random.default_rng(1)
    sa, sr = rng.multivariate_normal(a, ca, 4000), rng.multivariate_normal(rel, cr, 4000)
    out = np.array([[q.x(), q.y(), q.theta()] for q in (gtsam.Pose2(*u).compose(gtsam.Pose2(*v))
                                                       for u, v in zip(sa, sr))])
    out[:, 2] = np.unwrap(out[:, 2])
    assert np.cov(out.T) == pytest.approx(c, rel=0.15, abs=2e-5)


# ------------------------------------------------------------------ the refreshed map
def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (48, 64), dtype=np.uint8)


def _stored() -> StoredMap:
    from frontend.camera import PinholeCamera

    kfs = (StoredKeyframe(REFERENCE, (0.0, 0.0, 0.0), COV, _image(10)),
           StoredKeyframe(robot(4), (0.1, 0.0, 0.5), COV, _image(11)))
    e = np.diag([1e-3] * 3)
    g = TargetGraph(nodes=_graph3().nodes, edges=(TargetEdge.from_pose_cov(1, 2, (1.0, 0.0, 0.0), e),
                                                   TargetEdge.from_pose_cov(2, 3, (0.0, 1.0, 0.0), e)))
    return StoredMap(graph=g, target_images={i: _image(i) for i in (1, 2, 3)}, keyframes=kfs, room=None,
                     camera=PinholeCamera(width_px=64, height_px=48, fx_px=50.0, fy_px=50.0))


def test_a_new_keyframe_key_is_the_node_the_next_session_holds_it_at():
    s = _stored()
    k = mr.fresh_keyframe_key(s)
    assert k == NodeKey(NodeKind.REFERENCE, 3) and keyframe_key(k, len(s.keyframes)) == k


def test_the_refreshed_map_replaces_the_node_and_edge_adds_the_keyframe_and_round_trips(tmp_path):
    s = _stored()
    new3 = TargetNode(3, 1.02, 1.38, 0.01, COV)
    e23 = TargetEdge.from_pose_cov(2, 3, (0.02, 1.38, 0.01), np.diag([2e-4] * 3))
    kf = StoredKeyframe(mr.fresh_keyframe_key(s), (1.0, 1.3, 0.0), COV, _image(20))
    done = [mr.Remeasurement(mr.StaleEdge(2, 3, "x"), mr.Outcome.REMEASURED, "driven", node=new3, edge=e23,
                             keyframe=kf, moved_m=0.38),
            mr.Remeasurement(mr.StaleEdge(3, 1, "homing failed"), mr.Outcome.FAILED, "homing onto target 1 failed",
                             edge=TargetEdge.failed(1, 3)),
            mr.Remeasurement(mr.StaleEdge(1, 2, "x"), mr.Outcome.NOT_STARTED, "homing onto target 1 failed")]
    up = MapUpdate("2026-12-23T23:00:00Z", "/runs/serve/run.mcap", ("2-3",), ("1-3",), ("r3",))
    new = mr.refreshed_map(s, done, up)
    assert new.graph.nodes == (s.graph.nodes[0], s.graph.nodes[1], new3)  # in their order, the others as stored
    assert new.graph.edges == (s.graph.edges[0], e23, TargetEdge.failed(1, 3))  # replaced in place, N/A appended
    assert [k.key for k in new.keyframes] == [REFERENCE, robot(4), NodeKey(NodeKind.REFERENCE, 3)]
    assert new.updates == (up,) and s.updates == ()
    back = load_map(save_map(tmp_path / "map", new))
    assert back.graph == new.graph and back.updates == (up,)
    assert [k.key for k in back.keyframes] == [k.key for k in new.keyframes]
    assert np.array_equal(back.keyframes[-1].image, _image(20)) and back.keyframes[-1].pose_xyt == (1.0, 1.3, 0.0)
    again = mr.refreshed_map(back, [], MapUpdate("later"))
    assert [u.utc for u in again.updates] == ["2026-12-23T23:00:00Z", "later"]  # oldest first


# ------------------------------------------------------------------ the drives
class _Arrivals:
    """A mission state whose homings succeed unless listed; estimates: T(i) at the stored poses, the fresh
    node where target 3 truly is, the relative estimates from those."""

    def __init__(self, fail=()):
        self.poses = {target(1): (0.0, 0.0, 0.0), target(2): (1.0, 0.0, 0.0), target(3): (1.0, 1.0, 0.0)}
        self.fail = list(fail)
        self.driven: list[tuple[int, NodeKey]] = []
        self.k = 0
        self.ctx = SimpleNamespace(progress=lambda *a, **k: None, relative=self._relative,
                                   estimate=lambda key: None)
        self.drv = SimpleNamespace(capture=lambda: _image(30))

    def _relative(self, a, b):
        pa, pb = (gtsam.Pose2(*self.poses[k]) for k in (a, b))
        r = pa.between(pb)
        return np.array([r.x(), r.y(), r.theta()]), 1e-4 * np.eye(3)

    def go_to_target(self, tid, node=None):
        self.driven.append((tid, node))
        if (tid, len(self.driven)) in self.fail or tid in self.fail:
            return False
        self.k += 1
        self.ctx.pose_key = robot(self.k)
        if node is not None and node.kind is NodeKind.REFERENCE:
            self.poses[node] = (1.0, 1.4, 0.0)  # where target 3 stands now (0.4 m from its stored pose)
            self.poses[robot(self.k)] = (1.0, 1.38, 0.0)
        return True


def test_an_edge_is_driven_forth_and_back_and_the_target_placed_from_the_near_one():
    m = _Arrivals()
    fresh, kf_key = NodeKey(NodeKind.REFERENCE, 3), NodeKey(NodeKind.REFERENCE, 3)
    g = _graph3()
    r, view = mr.remeasure_edge(m, mr.StaleEdge(2, 3, "x"), fresh, target(2), kf_key, g.node(2), g.node(3))
    assert m.driven == [(2, target(2)), (3, fresh), (2, target(2)), (3, fresh)]  # a, b, a, then b again
    assert r.outcome is mr.Outcome.REMEASURED and view == robot(2)  # the image taken after the first arrival at 3
    assert (r.node.target_id, r.node.x_m, r.node.y_m) == (3, pytest.approx(1.0), pytest.approx(1.4))
    # the near one's stored covariance (its heading error swings the 1.4 m lever) plus the relative one
    assert np.diag(r.node.covariance_matrix) == pytest.approx([(1 + 1.4 ** 2) * 1e-4 + 1e-4, 2e-4, 2e-4])
    assert r.moved_m == pytest.approx(0.4)
    assert (r.edge.from_id, r.edge.to_id, r.edge.ok) == (2, 3, True)
    assert r.edge.relative_pose_xyt == pytest.approx([0.0, 1.4, 0.0])
    assert r.keyframe.key == kf_key and r.keyframe.pose_xyt == pytest.approx((1.0, 1.38, 0.0))
    assert np.array_equal(r.keyframe.image, _image(30))


def test_an_edge_listed_high_to_low_keeps_the_graphs_low_to_high_edge():
    m = _Arrivals()
    m.poses[target(3)] = (1.0, 1.0, 0.0)
    fresh = NodeKey(NodeKind.REFERENCE, 7)

    def go(tid, node=None):  # target 2 is the far one here: measured afresh
        m.driven.append((tid, node))
        m.k += 1
        m.ctx.pose_key = robot(m.k)
        if node == fresh:
            m.poses[fresh] = (1.3, 0.0, 0.0)
            m.poses[robot(m.k)] = (1.3, 0.0, 0.0)
        return True
    m.go_to_target = go
    g = _graph3()
    r, _ = mr.remeasure_edge(m, mr.StaleEdge(3, 2, "x"), fresh, target(3), fresh, g.node(3), g.node(2))
    assert (r.edge.from_id, r.edge.to_id) == (2, 3) and r.edge.relative_pose_xyt == pytest.approx([-0.3, 1.0, 0.0])
    assert (r.node.target_id, r.node.x_m, r.node.y_m) == (2, pytest.approx(1.3), pytest.approx(0.0))


@pytest.mark.parametrize("fail, outcome, reason, driven", [
    ((2,), mr.Outcome.NOT_STARTED, "homing onto target 2 failed", 1),
    ((3,), mr.Outcome.FAILED, "homing onto target 3 failed", 2),
    (((2, 3),), mr.Outcome.FAILED, "homing back onto target 2 failed", 3),
])
def test_a_failed_homing_leaves_the_map_or_marks_the_edge_failed(fail, outcome, reason, driven):
    m = _Arrivals(fail)
    g = _graph3()
    r, view = mr.remeasure_edge(m, mr.StaleEdge(2, 3, "x"), NodeKey(NodeKind.REFERENCE, 9), target(2),
                                NodeKey(NodeKind.REFERENCE, 3), g.node(2), g.node(3))
    assert (r.outcome, r.reason, len(m.driven), view, r.node, r.keyframe) == (outcome, reason, driven, None, None,
                                                                              None)
    assert r.edge == (TargetEdge.failed(2, 3) if outcome is mr.Outcome.FAILED else None)


# ------------------------------------------------------------------ after a goto
def test_after_a_goto_the_stale_edge_is_re_measured_written_held_and_not_driven_twice(tmp_path, monkeypatch):
    stored = load_map(save_map(tmp_path / "map", _stored()))
    held = []
    est = SimpleNamespace(node=SimpleNamespace(call_soon=lambda fn: fn()), hold_graph=held.append)
    planner = SimpleNamespace(nav_lock=threading.Lock(), target_nodes={}, landmarks={}, ctx=None)
    calls = []

    def remeasure(m, st, fresh, near, kf_key, near_stored, stored_node):
        calls.append((st.pair, fresh, near, kf_key))
        node = TargetNode(3, 1.0, 1.4, 0.0, COV)
        return mr.Remeasurement(st, mr.Outcome.REMEASURED, "driven forth and back", node=node,
                                edge=TargetEdge.from_pose_cov(2, 3, (0.0, 1.4, 0.0), np.diag([1e-4] * 3)),
                                keyframe=StoredKeyframe(kf_key, (1.0, 1.38, 0.0), COV, _image(40)),
                                moved_m=0.4), robot(12)

    monkeypatch.setattr(mr, "remeasure_edge", remeasure)
    ref = mr.MapRefresher(SimpleNamespace(planner=planner, estimator=est), stored, log_path=tmp_path / "run.mcap")
    ref._state = object()  # no mission state needed: the drives are replaced
    ok = SimpleNamespace(target_id=3, success=True, path=(2, 3), x_m=1.0, y_m=1.02, theta_rad=0.0, reason="reached")
    assert ref.after_goto(ok) == [] and ref.edges_remeasured == 0  # within its sigmas: nothing to do
    off = SimpleNamespace(target_id=3, success=True, path=(1, 2, 3), x_m=1.0, y_m=1.4, theta_rad=0.0,
                          reason="reached")
    [r] = ref.after_goto(off)
    fresh = NodeKey(NodeKind.REFERENCE, 3)
    assert r.outcome is mr.Outcome.REMEASURED and ref.edges_remeasured == 1
    assert calls == [((2, 3), fresh, target(2), NodeKey(NodeKind.REFERENCE, 3))]
    back = load_map(tmp_path / "map")
    assert back.graph.node(3).y_m == 1.4 and back.graph == held[-1] == ref.stored.graph
    assert [str(k.key) for k in back.keyframes] == ["r0", "x4", "r3"]
    assert back.updates == (MapUpdate(back.updates[0].utc, str(tmp_path / "run.mcap"), ("2-3",), (), ("r3",)),)
    assert planner.target_nodes == {3: fresh} and list(planner.landmarks) == [-3]
    assert planner.landmarks[-3][0] == robot(12)  # held at the node its image was taken at
    # stale again in this run (the stored pose moved under it): told, not driven again
    again = SimpleNamespace(target_id=3, success=True, path=(2, 3), x_m=1.0, y_m=1.0, theta_rad=0.0, reason="reached")
    [r2] = ref.after_goto(again)
    assert r2.outcome is mr.Outcome.SKIPPED and len(calls) == 1 and ref.edges_remeasured == 1
    assert load_map(tmp_path / "map").updates == back.updates  # nothing written


def test_a_map_that_cannot_be_written_is_served_as_it_was(tmp_path, monkeypatch, caplog):
    import dataclasses

    (tmp_path / "file").write_text("not a directory")
    stored = dataclasses.replace(_stored(), path=tmp_path / "file" / "map")
    held = []
    est = SimpleNamespace(node=SimpleNamespace(call_soon=lambda fn: fn()), hold_graph=held.append)
    planner = SimpleNamespace(nav_lock=threading.Lock(), target_nodes={}, landmarks={}, ctx=None)
    monkeypatch.setattr(mr, "remeasure_edge", lambda m, st, *a: (mr.Remeasurement(
        st, mr.Outcome.FAILED, "homing onto target 3 failed", edge=TargetEdge.failed(2, 3)), None))
    ref = mr.MapRefresher(SimpleNamespace(planner=planner, estimator=est), stored)
    ref._state = object()
    res = SimpleNamespace(target_id=3, success=False, path=(1, 2, 3), x_m=0.0, y_m=0.0, theta_rad=0.0,
                          reason="homing onto target 3 failed")
    [r] = ref.after_goto(res)
    assert r.outcome is mr.Outcome.FAILED and r.stale == mr.StaleEdge(2, 3, "homing failed")
    assert ref.stored is stored and held == [] and planner.target_nodes == {}
    assert "the refreshed map could not be written to" in caplog.text
    assert sorted(x.name for x in tmp_path.iterdir()) == ["file"]


# ------------------------------------------------------------------ stale keyframes
def _nav(landmark_id, jump):
    return SimpleNamespace(landmark_id=landmark_id, landmark_jump_sigmas=jump)


def test_a_relocalisation_whose_first_homing_jumps_over_3_sigma_marks_its_keyframe():
    assert mr.stale_keyframe(_nav(-2, 3.1)) == 1  # landmark -(i + 1) is keyframe i
    assert mr.stale_keyframe(_nav(-2, 2.9)) is None
    assert mr.stale_keyframe(_nav(None, None)) is None and mr.stale_keyframe(None) is None  # on a target
    assert mr.stale_keyframe(_nav(-1, None)) is None  # the first homing failed: no jump to judge


class _Retake(_Arrivals):
    """The goal (target 3) reached; the keyframe's stored pose driven to, its view taken there."""

    def __init__(self, path_ok=True):
        super().__init__()
        self.path_ok, self.drives = path_ok, []
        self.ctx.pose_key = robot(0)
        self.poses[robot(0)] = self.poses[target(3)]

    def drive_to(self, goal_xy, heading_rad=None, tol_m=0.15):
        self.drives.append((goal_xy, heading_rad))
        if not self.path_ok:
            return DriveOutcome.NO_PATH
        self.k += 1
        self.ctx.pose_key = robot(self.k)
        self.poses[robot(self.k)] = (goal_xy[0] + 0.02, goal_xy[1], heading_rad)  # where the drive ended
        return DriveOutcome.REACHED


def test_a_keyframe_is_taken_again_at_its_stored_pose_placed_from_the_goal_and_the_robot_goes_back():
    m = _Retake()
    kf = _stored().keyframes[1]
    g = _graph3()
    new, view = mr.retake_keyframe(m, kf, 3, target(3), g.node(3))
    assert m.drives == [((0.1, 0.0), 0.5)] and view == robot(1)
    assert m.driven == [(3, target(3))]  # back onto the goal
    assert new.key == kf.key and new.pose_xyt == pytest.approx((0.12, 0.0, 0.5))
    assert np.array_equal(new.image, _image(30))
    assert mr.retake_keyframe(_Retake(path_ok=False), kf, 3, target(3), g.node(3)) == (None, None)


def test_after_a_goto_a_stale_keyframe_is_replaced_written_held_and_taken_once(tmp_path, monkeypatch):
    stored = load_map(save_map(tmp_path / "map", _stored()))
    est = SimpleNamespace(node=SimpleNamespace(call_soon=lambda fn: fn()), hold_graph=lambda g: None)
    planner = SimpleNamespace(nav_lock=threading.Lock(), target_nodes={}, landmarks={}, ctx=None)
    calls = []

    def retake(m, kf, goal_id, goal_node, goal_stored):
        calls.append((kf.key, goal_id, goal_node))
        return StoredKeyframe(kf.key, (0.12, 0.0, 0.5), COV, _image(41)), robot(20)

    monkeypatch.setattr(mr, "retake_keyframe", retake)
    ref = mr.MapRefresher(SimpleNamespace(planner=planner, estimator=est), stored, log_path=tmp_path / "run.mcap")
    ref._state = object()
    res = SimpleNamespace(target_id=3, success=True, path=(1, 3), x_m=1.0, y_m=1.0, theta_rad=0.0, reason="reached")
    assert ref.after_goto(res, _nav(-2, 2.0)) == [] and calls == []  # within its sigmas
    assert ref.after_goto(res, _nav(-2, 6.5)) == [] and calls == [(robot(4), 3, target(3))]
    back = load_map(tmp_path / "map")
    assert [str(k.key) for k in back.keyframes] == ["r0", "x4"]  # replaced in place, under its key
    assert back.keyframes[1].pose_xyt == (0.12, 0.0, 0.5) and np.array_equal(back.keyframes[1].image, _image(41))
    assert back.updates[-1].keyframes_replaced == ("x4",) and back.updates[-1].keyframes_added == ()
    assert planner.landmarks[-2][0] == robot(20) and ref.keyframes_retaken == [1]
    ref.after_goto(res, _nav(-2, 6.5))
    assert len(calls) == 1 and len(load_map(tmp_path / "map").updates) == 1  # once per run
    failed = SimpleNamespace(target_id=3, success=False, path=(1, 3), x_m=0.0, y_m=0.0, theta_rad=0.0,
                             reason="homing onto target 1 failed")
    mr.MapRefresher(SimpleNamespace(planner=planner, estimator=est), back).after_goto(failed, _nav(-1, 9.0))
    assert len(calls) == 1  # a goto that did not reach its goal: the robot's pose is not known well enough


def test_a_leg_that_failed_before_a_relocalisation_is_stale_too(tmp_path, monkeypatch):
    """The goto reached its goal after relocalising, but its arrival at target 3 from 2 had failed: that
    edge is re-measured (the goal's own check finds nothing), once even when it failed on two tries."""
    stored = load_map(save_map(tmp_path / "map", _stored()))
    est = SimpleNamespace(node=SimpleNamespace(call_soon=lambda fn: fn()), hold_graph=lambda g: None)
    planner = SimpleNamespace(nav_lock=threading.Lock(), target_nodes={}, landmarks={}, ctx=None)
    calls = []
    monkeypatch.setattr(mr, "remeasure_edge", lambda m, st, *a: calls.append(st) or (mr.Remeasurement(
        st, mr.Outcome.FAILED, "homing onto target 3 failed", edge=TargetEdge.failed(2, 3)), None))
    ref = mr.MapRefresher(SimpleNamespace(planner=planner, estimator=est), stored)
    ref._state = object()
    res = SimpleNamespace(target_id=3, success=True, path=(3,), x_m=1.0, y_m=1.0, theta_rad=0.0, reason="reached")
    assert ref.after_goto(res, SimpleNamespace(failed_legs=(), landmark_id=None)) == []
    [r] = ref.after_goto(res, SimpleNamespace(failed_legs=((2, 3), (2, 3)), landmark_id=None))
    assert r.stale == mr.StaleEdge(2, 3, "homing failed, then relocalised") and calls == [r.stale]
