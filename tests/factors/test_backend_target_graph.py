"""TargetGraph: JSON round trip (N/A and infinity), reversed edges, Dijkstra on a hand-made graph, the table."""

import math

import numpy as np
import pytest

from factors.graph import GraphError, TargetEdge, TargetGraph, TargetNode

COV = np.diag([0.01, 0.02, 0.003])


def edge(a, b, x, y, th, cost_scale=1.0):
    return TargetEdge.from_pose_cov(a, b, (x, y, th), COV * cost_scale)


def make_graph() -> TargetGraph:
    nodes = tuple(TargetNode(i, float(i), 0.5 * i, 0.1 * i, tuple(map(tuple, COV))) for i in range(1, 5))
    edges = (
        edge(1, 2, 2.0, 0.0, 0.3, cost_scale=9.0),   # expensive direct edge
        edge(1, 3, 1.0, 1.0, -0.2),
        edge(3, 2, 1.0, -1.0, 0.5),
        TargetEdge.failed(2, 4),
        edge(3, 4, 0.5, 0.5, 1.0),
    )
    return TargetGraph(nodes=nodes, edges=edges)


def test_json_round_trip_keeps_na_and_infinity():
    g = make_graph()
    text = g.to_json()
    assert '"cost": "inf"' in text and "NaN" not in text and "Infinity" not in text
    back = TargetGraph.from_json(text)
    assert back == g
    assert back.edge(2, 4).cost == math.inf and back.edge(2, 4).dist_m is None


def test_bad_documents_say_what_is_wrong():
    with pytest.raises(GraphError, match="version"):
        TargetGraph.from_json('{"version": 99, "nodes": [], "edges": []}')
    with pytest.raises(GraphError, match="does not parse"):
        TargetGraph.from_json("{")
    with pytest.raises(GraphError, match="status"):
        TargetGraph.from_json('{"version": 1, "nodes": [], '
                              '"edges": [{"from": 1, "to": 2, "status": "maybe", "cost": 1}]}')


def test_edge_is_turn_travel_turn():
    e = edge(1, 2, 1.0, 1.0, 0.0)
    assert e.angle1_rad == pytest.approx(math.pi / 4)
    assert e.dist_m == pytest.approx(math.sqrt(2))
    assert e.angle2_rad == pytest.approx(-math.pi / 4)
    assert e.cost == pytest.approx(sum(math.sqrt(v) for v in np.diag(COV)))


def test_reversed_twice_is_the_edge():
    e = edge(1, 2, 1.5, -0.7, 2.0)
    rr = e.reversed().reversed()
    np.testing.assert_allclose(rr.relative_pose_xyt, e.relative_pose_xyt, atol=1e-12)
    np.testing.assert_allclose(np.array(rr.covariance), np.array(e.covariance), atol=1e-12)
    assert e.reversed().from_id == 2


def test_shortest_path_prefers_low_uncertainty():
    g = make_graph()
    p = g.shortest_path(1, 2)
    assert p.ok and p.target_ids == (1, 3, 2)
    assert p.cost == pytest.approx(g.edge(1, 3).cost + g.edge(3, 2).cost)
    assert g.shortest_path(2, 4).target_ids == (2, 3, 4)  # the failed 2-4 edge is not used
    assert g.shortest_path(4, 1).ok
    assert g.shortest_path(1, 1).target_ids == (1,)
    missing = g.shortest_path(1, 9)
    assert not missing.ok and "not in the graph" in missing.reason


def test_unreachable_target_is_reported():
    nodes = tuple(TargetNode(i, 0.0, 0.0, 0.0, tuple(map(tuple, COV))) for i in (1, 2))
    g = TargetGraph(nodes=nodes, edges=(TargetEdge.failed(1, 2),))
    p = g.shortest_path(1, 2)
    assert not p.ok and p.cost == math.inf and "no connected path" in p.reason


def test_table_prints_na_row():
    t = make_graph().table()
    assert "2→4" in t and "N/A" in t and "∞" in t
    assert len(t.splitlines()) == 1 + 5
