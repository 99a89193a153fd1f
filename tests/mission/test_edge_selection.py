"""Sparse graph building (service.mission.edge_selection and the graph-building stage) on synthetic targets."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from factors.measurements import target
from service.mission import edge_selection as es
from service.mission.config import MissionConfig
from service.mission.errors import MissionError
from service.mission.stages.graph_building import GraphBuildingStage, graph_from_estimates


def _random(n: int, seed: int) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {i + 1: rng.uniform(-5.0, 5.0, 2) for i in range(n)}


def _line(n: int, seed: int) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {i + 1: np.array([1.0 + i * 0.8 + rng.uniform(0, 0.1), 0.05 * rng.standard_normal()]) for i in range(n)}


def _clusters(n: int, seed: int) -> dict[int, np.ndarray]:
    # two tight clusters far apart: the nearest neighbours of every target stay in its cluster
    rng = np.random.default_rng(seed)
    centres = (np.array([2.0, 1.0]), np.array([9.0, -4.0]))
    return {i + 1: centres[i % 2] + rng.normal(0.0, 0.3, 2) for i in range(n)}


SHAPES = {"random": _random, "line": _line, "clusters": _clusters}
CASES = [(shape, n, seed) for shape in SHAPES for n in range(3, 21) for seed in (0, 1)]


@pytest.mark.parametrize("shape,n,seed", CASES)
def test_sparse_graph_is_two_connected_with_degree_two(shape, n, seed):
    d = es.Distances.euclidean(SHAPES[shape](n, seed))
    plan = es.plan_edges(d, es.EdgePolicy.SPARSE)
    edges = plan.pairs
    assert plan.policy is es.EdgePolicy.SPARSE
    assert len(edges) == len(plan.drives)  # every edge driven once
    assert es.is_two_connected(d.ids, edges)
    assert es.articulation_points(d.ids, edges) == []
    assert es.bridges(d.ids, edges) == []
    degree = {i: sum(i in e for e in edges) for i in d.ids}
    assert min(degree.values()) >= 2
    assert edges <= set(es.all_pairs(d.ids))


def test_ten_targets_drive_well_under_all_pairs_and_the_same_plan_twice():
    for shape in SHAPES:
        for seed in range(5):
            d = es.Distances.euclidean(SHAPES[shape](10, seed))
            plan = es.plan_edges(d, "sparse")
            assert len(plan.drives) <= 20 < 45, (shape, seed, len(plan.drives))  # 45 = 10 * 9 / 2
            assert plan.travel_m < 0.5 * es.plan_edges(d, "all").travel_m
            again = es.plan_edges(es.Distances.euclidean(SHAPES[shape](10, seed)), "sparse")
            assert again == plan


def test_the_drives_start_at_the_target_nearest_the_reference():
    for seed in range(10):
        pts = _random(12, seed)
        d = es.Distances.euclidean(pts)
        first = es.plan_edges(d, "sparse").drives[0][0]
        nearest = min(pts, key=lambda i: float(np.linalg.norm(pts[i])))
        assert first == nearest


def test_the_robot_drives_every_edge_of_the_target_it_stands_at_before_moving_on():
    for shape in SHAPES:
        d = es.Distances.euclidean(SHAPES[shape](12, 2))
        drives = es.plan_edges(d, "sparse").drives
        for k in range(len(drives) - 1):
            at = drives[k][0]  # after a -> b -> a the robot stands at a
            if any(at in e for e in drives[k + 1:]):
                assert drives[k + 1][0] == at, (shape, k, drives)


def test_auto_drives_all_pairs_up_to_six_targets_and_sparse_above():
    for n in range(2, 7):
        d = es.Distances.euclidean(_random(n, 0))
        plan = es.plan_edges(d, es.EdgePolicy.AUTO)
        assert plan.policy is es.EdgePolicy.ALL
        assert plan.drives == tuple(es.all_pairs(d.ids))  # the thesis' order: every pair in id order
    assert es.plan_edges(es.Distances.euclidean(_random(7, 0)), "auto").policy is es.EdgePolicy.SPARSE
    assert es.resolve_policy("all", 20) is es.EdgePolicy.ALL


def test_two_targets_get_their_one_edge_and_a_triangle_all_three():
    d2 = es.Distances.euclidean({1: (1.0, 0.0), 2: (2.0, 0.0)})
    assert es.plan_edges(d2, "sparse").pairs == {(1, 2)}
    d3 = es.Distances.euclidean({1: (1.0, 0.0), 2: (2.0, 0.0), 3: (9.0, 0.0)})
    assert es.plan_edges(d3, "sparse").pairs == {(1, 2), (1, 3), (2, 3)}


def test_two_clusters_are_joined_by_two_edges_not_a_bridge():
    d = es.Distances.euclidean(_clusters(10, 3))
    edges = es.select_sparse(d)
    left = {i for i in d.ids if i % 2 == 1}
    across = [e for e in edges if (e[0] in left) != (e[1] in left)]
    assert len(across) >= 2 and len({v for e in across for v in e}) >= 3  # two disjoint ways, no shared target


def test_a_failed_edge_is_replaced_without_using_it_and_the_graph_stays_two_connected():
    d = es.Distances.euclidean(_random(10, 4))
    edges = es.select_sparse(d)
    for failed in sorted(edges):
        kept = edges - {failed}
        extra = es.replacement_edges(d, kept, {failed})
        assert failed not in extra
        assert es.is_two_connected(d.ids, kept | extra), failed


def test_no_replacement_is_possible_when_every_other_edge_of_a_target_failed():
    d = es.Distances.euclidean(_random(5, 0))
    failed = {es.pair(1, j) for j in range(2, 6) if j != 2}  # target 1 only reachable from 2
    kept = {(1, 2), (2, 3), (3, 4), (4, 5), (2, 5)}
    assert es.replacement_edges(d, kept, failed) == set()
    assert not es.is_two_connected(d.ids, kept)  # best reachable: 1 hangs on 2


def test_bad_distances_and_a_bad_policy_are_refused():
    with pytest.raises(ValueError, match="finite"):
        es.Distances((1, 2), np.array([[0.0, np.inf], [np.inf, 0.0]]), np.zeros(2))
    with pytest.raises(MissionError, match="edges must be one of"):
        MissionConfig(edges="some")
    with pytest.raises(MissionError, match="edge_neighbours must be >= 1"):
        MissionConfig(edge_neighbours=0)
    with pytest.raises(MissionError, match="^edge_retries must be >= 0, got -1$"):
        MissionConfig(edge_retries=-1)
    with pytest.raises(MissionError, match="^nav_relocalise_retries must be >= 0, got -2$"):
        MissionConfig(nav_relocalise_retries=-2)
    assert MissionConfig(edges="sparse").edges is es.EdgePolicy.SPARSE


# ------------------------------------------------------------------ the stage on a fake robot
class _FakeMission(SimpleNamespace):
    """The graph-building stage over a robot that fails every homing driven along a blocked pair."""

    _drive_edge, _drive_failed_again = GraphBuildingStage._drive_edge, GraphBuildingStage._drive_failed_again

    def go_to_target(self, t: int) -> bool:
        self.tries += 1
        if t in self.unreachable:
            return False
        if self.at is not None and es.pair(self.at, t) in self.blocked:
            return False
        if self.at is not None and es.pair(self.at, t) in self.blocked_once:
            self.blocked_once.discard(es.pair(self.at, t))
            return False
        self.trips.append((self.at, t))
        self.at = t
        return True

    def return_to_reference(self) -> bool:
        self.at = None
        self.returns.append(len(self.trips))  # after how many trips
        self.sigma_m = 0.01
        return True

    def lost(self) -> bool:
        return self.sigma_m > self.cfg.lost_sigma_m

    def checkpoint(self, stage, found, connected=(), failed=()) -> None:
        self.checkpoints.append((sorted(connected), sorted(failed)))


def _stage(points: dict[int, np.ndarray], blocked: set, policy: str, unreachable=(), sigma_m=0.01) -> _FakeMission:
    est = {target(i): (np.array([p[0], p[1], 0.0]), np.eye(3) * 1e-4) for i, p in points.items()}
    ctx = SimpleNamespace(estimate=lambda key: est.get(key), progress=lambda *a, **k: None)
    return _FakeMission(ctx=ctx, cfg=MissionConfig(edges=policy), room=None, at=None, trips=[], blocked=blocked,
                        unreachable=set(unreachable), tries=0, checkpoints=[], sigma_m=sigma_m, returns=[],
                        blocked_once=set())


def test_the_stage_replaces_a_failed_edge_and_absent_pairs_are_not_failed():
    pts = _random(10, 4)
    plan = es.plan_edges(es.Distances.euclidean(pts), "sparse")
    blocked = {sorted(plan.pairs)[0], sorted(plan.pairs)[3]}
    m = _stage(pts, blocked, "sparse")
    connected, failed = GraphBuildingStage.build_graph(m, list(pts))
    assert blocked <= failed and not (connected & blocked)
    assert es.is_two_connected(list(pts), connected)
    assert len(connected) + len(failed) < 45
    # a checkpoint after every edge driven, and after each failed one's second drive
    assert len(m.checkpoints) == len(connected) + 2 * len(failed)
    g = graph_from_estimates(m.ctx, sorted(pts), connected, failed)
    assert {(e.from_id, e.to_id) for e in g.edges if e.ok} == connected
    assert {(e.from_id, e.to_id) for e in g.edges if not e.ok} == failed  # a pair never planned is absent
    a, b = next(p for p in es.all_pairs(pts) if p not in connected | failed)
    assert g.edge(a, b) is None
    far = max(pts, key=lambda i: float(np.linalg.norm(pts[i])))
    near = min(pts, key=lambda i: float(np.linalg.norm(pts[i])))
    path = g.shortest_path(near, far)  # navigation's path of least uncertainty over the sparse edges
    assert path.ok and all(es.pair(*p) in connected for p in zip(path.target_ids, path.target_ids[1:]))


def test_the_stage_with_all_pairs_drives_every_pair_in_id_order():
    pts = _random(4, 1)
    m = _stage(pts, set(), "all")
    connected, failed = GraphBuildingStage.build_graph(m, list(pts))
    assert connected == set(es.all_pairs(pts)) and failed == set()
    assert [t for _, t in m.trips] == [a for i, j in es.all_pairs(pts) for a in (i, j, i)]


def test_an_edge_that_failed_once_is_driven_again_after_the_others():
    pts = _random(4, 1)
    m = _stage(pts, set(), "all")
    m.blocked_once = {(1, 3)}
    connected, failed = GraphBuildingStage.build_graph(m, list(pts))
    assert connected == set(es.all_pairs(pts)) and failed == set()
    # the failed drive went back to the reference; 1-3 again after the last planned pair (3-4), from its end
    assert m.trips[-6:] == [(2, 3), (3, 4), (4, 3), (3, 1), (1, 3), (3, 1)] and m.returns == [4, 19]
    assert m.checkpoints[-1] == (sorted(es.all_pairs(pts)), [])


def test_a_target_that_fails_its_second_drive_is_not_driven_to_again():
    pts = _random(4, 1)
    m = _stage(pts, set(), "all", unreachable={4})
    connected, failed = GraphBuildingStage.build_graph(m, list(pts))
    assert failed == {(1, 4), (2, 4), (3, 4)} and connected == {(1, 2), (1, 3), (2, 3)}
    # first round: 1-2, 1-3, 2-3 (3 trips each), and 1, 2, 3 reached on their way to 4; second round: only
    # 1-4 (from the reference its last failure returned to), then nothing more of 4
    assert len(m.trips) == 9 + 3 + 1 and m.trips[-1] == (None, 1) and m.returns == [7, 11, 12, 13, 13]
    assert len(m.checkpoints) == 6 + 1


def test_a_lost_robot_returns_to_the_reference_before_the_first_edge():
    pts = _random(4, 1)
    lost = _stage(pts, set(), "all", sigma_m=0.4)
    GraphBuildingStage.build_graph(lost, list(pts))
    assert lost.returns[0] == 0 and len(lost.trips) == 18  # back first, then every pair forth and back
    known = _stage(pts, set(), "all")
    GraphBuildingStage.build_graph(known, list(pts))
    assert known.returns == [18]  # only the return after the last edge


def test_distances_follow_the_map_around_a_wall():
    from service.mission.roommap import RoomMap
    from service.mission.stages.graph_building import target_distances

    # 6 m x 4 m at 0.1 m; a wall at x = 3 m from y = 0 to 3.5 m, the way round it at the top
    free = np.ones((60, 40), bool)
    free[29:31, :35] = False
    room = RoomMap(np.zeros((0, 4)), np.zeros((0, 2)), free, ~free, 0.0, 0.0, 0.1, np.zeros((0, 3)))
    xyt = {1: np.array([2.5, 0.5, 0.0]), 2: np.array([3.5, 0.5, 0.0]), 3: np.array([1.0, 0.5, 0.0])}
    d = target_distances(xyt, room)
    assert d.d(1, 2) == d.d(2, 1) > 6.0  # up to y = 3.5 and down again, not the 1 m through the wall
    assert d.d(1, 3) == pytest.approx(1.5, abs=0.15)
    assert d.start(3) == pytest.approx(1.1, abs=0.15)
    assert target_distances(xyt, None).d(1, 2) == pytest.approx(1.0)


def test_a_target_never_reached_draws_no_more_than_two_replacement_rounds():
    pts = _random(10, 4)
    plan = es.plan_edges(es.Distances.euclidean(pts), "sparse")
    lost = 7
    m = _stage(pts, set(), "sparse", unreachable={lost})
    connected, failed = GraphBuildingStage.build_graph(m, list(pts))
    planned_of_lost = [e for e in plan.pairs if lost in e]
    tried_of_lost = [e for e in failed if lost in e]
    # its planned edges, plus the replacements of the first failure only (2 of them make 2-connected again)
    assert set(planned_of_lost) <= set(tried_of_lost) and len(tried_of_lost) <= len(planned_of_lost) + 2
    assert all(lost not in e for e in connected)
    others = [i for i in pts if i != lost]
    assert es.is_two_connected(others, connected)


def test_result_keys_count_the_edges_driven_and_the_graph_travel():
    from factors.graph import TargetEdge, TargetGraph, TargetNode
    from service.mission.report import metrics

    cov = tuple(tuple(float(v) for v in row) for row in np.eye(3) * 1e-4)
    nodes = tuple(TargetNode(i, float(i), 0.0, 0.0, cov) for i in range(1, 8))
    ok = [TargetEdge.from_pose_cov(i, i + 1, (1.0, 0.0, 0.0), np.eye(3) * 1e-4) for i in range(1, 7)]
    graph = TargetGraph(nodes, tuple(ok) + (TargetEdge.from_pose_cov(1, 7, (6.0, 0.0, 0.0), np.eye(3) * 1e-3),
                                            TargetEdge.failed(2, 4)))
    result = SimpleNamespace(target_estimates={}, graph=graph, targets_found=tuple(range(1, 8)), targets_total=7,
                             images_taken=10, travel_m=80.0, search_images=5, search_travel_m=20.0, room=None,
                             wall_s=1.0, edge_policy="sparse", graph_travel_m=42.5)
    met = metrics(result, None)
    assert (met["edges_ok"], met["edges_total"], met["edges_all_pairs"]) == (7, 8, 21)
    assert met["edge_policy"] == "sparse" and met["graph_travel_m"] == 42.5


def test_a_resumed_sparse_stage_does_not_drive_the_edges_done_again():
    rng = np.random.default_rng(3)
    pts = {i: rng.uniform(0, 8, 2) for i in range(1, 11)}
    first = _stage(pts, set(), "sparse")
    connected, failed = GraphBuildingStage.build_graph(first, sorted(pts))
    done = set(sorted(connected)[:4])
    again = _stage(pts, set(), "sparse")
    connected2, failed2 = GraphBuildingStage.build_graph(again, sorted(pts), connected_before=done)
    assert connected2 == connected and not failed2
    assert len(again.checkpoints) == len(connected) - len(done)
