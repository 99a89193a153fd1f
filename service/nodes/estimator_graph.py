"""The target graph the estimator answers (`graph` queryable, `estimator/graph`): the joint estimate of the
targets and the edges the planner stated, or a stored map's graph held as it is (`visnav serve --map`)."""

from __future__ import annotations

import time
from typing import Any

from service.bus import query_params, reply_error, reply_json
from service.messages import TargetGraphMsg
from service.nodes.estimator_params import GRAPH_PARAMS, QueryError
from service.nodes.estimator_params import check_params as _check_params
from service.nodes.estimator_params import int_param as _int_param


class GraphAnswers:
    """`EstimatorNode`'s graph answers (needs `est`, `connected`, `failed`, `stored_graph`, `_graph_pub`,
    `_apply`, `_barrier`, `_defer`)."""

    def hold_map(self, graph, priors) -> None:
        """Serve a stored map (`visnav serve --map`): its nodes held by `priors` (`PosePrior`s, applied and
        logged like any measurement) for homing and approaching, and `graph` answered as the target graph."""
        for m in priors:
            self._apply(m, time.time_ns(), publish=True)
        self.hold_graph(graph)

    def hold_graph(self, graph) -> None:
        """Answer `graph` from now on (a served map that grew by new targets: `service.map_targets`)."""
        self._pairs_from_graph(graph.to_dict())
        self.stored_graph = graph
        self.publish_graph(graph)

    def _pairs_from_graph(self, d: dict) -> None:
        edges = d.get("edges", []) if isinstance(d, dict) else []
        pair = lambda e: (min(int(e["from"]), int(e["to"])), max(int(e["from"]), int(e["to"])))  # noqa: E731
        self.connected = {pair(e) for e in edges if e.get("status") == "ok"}
        self.failed = {pair(e) for e in edges if e.get("status") != "ok"}

    # ---------------------------------------------------------------- inputs
    def current_graph(self):
        from factors.measurements import REFERENCE

        if self.stored_graph is not None:
            return self.stored_graph
        if not self.est.has(REFERENCE):
            from factors.graph import TargetGraph

            return TargetGraph(nodes=(), edges=())
        return self.est.target_graph(self.connected, self.failed)

    def _on_graph_query(self, query) -> None:
        params = query_params(query)
        try:
            _check_params(params, GRAPH_PARAMS, "graph")
            a, b = _int_param(params, "from"), _int_param(params, "to")
            barrier = self._barrier(params, [])
        except QueryError as e:
            reply_error(query, f"bad graph query {params}: {e}")
            return

        def answer(q, ok: bool) -> None:
            g = self.current_graph()
            out: dict[str, Any] = {"graph": g.to_dict(), "table": g.table(), "barrier_met": ok}
            if a is not None and b is not None:
                e = g.edge(a, b)
                out["edge"] = e.to_dict() if e is not None else None
                p = g.shortest_path(a, b)
                out["path"] = {"ok": p.ok, "target_ids": list(p.target_ids), "cost": p.cost if p.ok else None,
                               "reason": p.reason, "edges": [x.to_dict() for x in p.edges]}
            reply_json(q, out)

        return self._defer(query, barrier, answer)

    def publish_graph(self, g=None) -> TargetGraphMsg:
        g = g or self.current_graph()
        return self._graph_pub.send(TargetGraphMsg, graph=g.to_dict(),
                                    target_poses=[(n.target_id, n.x_m, n.y_m, n.theta_rad) for n in g.nodes],
                                    edges=[(e.from_id, e.to_id) for e in g.edges if e.ok])
