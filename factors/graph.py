"""The graph of targets (seed slides 35-39): nodes are targets, edges the way between two of them.

An edge i -> j is what the robot does to go from target pose i to target
pose j, in the thesis' motion model: turn `angle1` at the start, travel
`dist`, turn `angle2` at the end (so angle1 + angle2 = heading change). Its
uncertainty is the joint relative covariance of T(j) in T(i)'s frame:
sigma_x, sigma_y (metres, along / across i's heading) and sigma_theta (rad).
The cost is the sum of those uncertainties, sigma_x + sigma_y + sigma_theta
(slide 36: "the cost is the sum of the uncertainties on the edges"); a pair the
robot failed to connect is N/A with infinite cost (slide 39 prints N/A, inf).

Edges are stored once per unordered pair (i < j); `edge(j, i)` reverses one,
propagating the covariance through the pose inverse. JSON: N/A numbers are
null, an infinite cost is the string "inf", so `from_json(to_json(g)) == g`.
"""

from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass, field

import numpy as np

from factors.measurements import MeasurementError
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle

GRAPH_FORMAT_VERSION = 1


class GraphError(VisnavError, ValueError):
    """A TargetGraph document or query is malformed."""


def _cov_tuple(cov) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(cov, dtype=float))


@dataclass(frozen=True)
class TargetNode:
    """A target's pose relative to the reference R with its (3, 3) covariance over (x_m, y_m, theta_rad)."""

    target_id: int
    x_m: float
    y_m: float
    theta_rad: float
    covariance: tuple[tuple[float, ...], ...]

    @classmethod
    def from_estimate(cls, target_id: int, est) -> TargetNode:
        p = est.pose_xyt
        return cls(int(target_id), float(p[0]), float(p[1]), float(p[2]), _cov_tuple(est.covariance))

    @property
    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, dtype=float)


@dataclass(frozen=True)
class TargetEdge:
    """The way from target `from_id` to `to_id` (slide 39 row). N/A fields are None when `ok` is False."""

    from_id: int
    to_id: int
    ok: bool
    angle1_rad: float | None = None
    dist_m: float | None = None
    angle2_rad: float | None = None
    sigma_x_m: float | None = None
    sigma_y_m: float | None = None
    sigma_theta_rad: float | None = None
    cost: float = math.inf
    covariance: tuple[tuple[float, ...], ...] | None = None
    """(3, 3) over (dx_m, dy_m, dtheta_rad) of to in from's frame; None when failed."""

    @classmethod
    def failed(cls, from_id: int, to_id: int) -> TargetEdge:
        return cls(int(from_id), int(to_id), False)

    @classmethod
    def from_relative(cls, from_id: int, to_id: int, est) -> TargetEdge:
        """Edge from a RelativeEstimate of T(to) in T(from)'s frame."""
        return cls.from_pose_cov(from_id, to_id, est.pose_xyt, est.covariance)

    @classmethod
    def from_pose_cov(cls, from_id: int, to_id: int, pose_xyt, cov) -> TargetEdge:
        dx, dy, dth = (float(v) for v in pose_xyt)
        c = np.asarray(cov, dtype=float)
        if c.shape != (3, 3) or not np.all(np.isfinite(c)) or not np.all(np.isfinite([dx, dy, dth])):
            raise GraphError(f"edge {from_id}->{to_id}: non-finite relative pose or covariance")
        angle1 = math.atan2(dy, dx)
        sx, sy, st = (math.sqrt(max(v, 0.0)) for v in np.diag(c))
        return cls(
            int(from_id), int(to_id), True,
            angle1_rad=angle1, dist_m=math.hypot(dx, dy), angle2_rad=wrap_angle(dth - angle1),
            sigma_x_m=sx, sigma_y_m=sy, sigma_theta_rad=st, cost=sx + sy + st, covariance=_cov_tuple(c),
        )

    @property
    def relative_pose_xyt(self) -> np.ndarray | None:
        if not self.ok:
            return None
        a1 = float(self.angle1_rad)
        return np.array([self.dist_m * math.cos(a1), self.dist_m * math.sin(a1), wrap_angle(a1 + self.angle2_rad)])

    def reversed(self) -> TargetEdge:
        """The same way travelled backwards, covariance propagated through the pose inverse."""
        if not self.ok:
            return TargetEdge.failed(self.to_id, self.from_id)
        x, y, th = self.relative_pose_xyt
        c, s = math.cos(th), math.sin(th)
        # inverse coordinates: (-R^T t, -theta); Jacobian w.r.t. (x, y, theta)
        inv = np.array([-(c * x + s * y), -(-s * x + c * y), -th])
        J = np.array([[-c, -s, s * x - c * y], [s, -c, c * x + s * y], [0.0, 0.0, -1.0]])
        cov = J @ np.asarray(self.covariance, dtype=float) @ J.T
        return TargetEdge.from_pose_cov(self.to_id, self.from_id, inv, 0.5 * (cov + cov.T))

    def to_dict(self) -> dict:
        num = lambda v: None if v is None else float(v)  # noqa: E731
        return {
            "from": self.from_id, "to": self.to_id, "status": "ok" if self.ok else "failed",
            "angle1_rad": num(self.angle1_rad), "dist_m": num(self.dist_m), "angle2_rad": num(self.angle2_rad),
            "sigma_x_m": num(self.sigma_x_m), "sigma_y_m": num(self.sigma_y_m),
            "sigma_theta_rad": num(self.sigma_theta_rad),
            "cost": "inf" if math.isinf(self.cost) else float(self.cost),
            "covariance": None if self.covariance is None else [list(r) for r in self.covariance],
        }

    @classmethod
    def from_dict(cls, d: dict) -> TargetEdge:
        try:
            status = d["status"]
            if status not in ("ok", "failed"):
                raise GraphError(f"edge status must be 'ok' or 'failed', got {status!r}")
            cost = d["cost"]
            cost = math.inf if cost == "inf" else float(cost)
            opt = lambda k: None if d.get(k) is None else float(d[k])  # noqa: E731
            cov = d.get("covariance")
            return cls(
                int(d["from"]), int(d["to"]), status == "ok",
                angle1_rad=opt("angle1_rad"), dist_m=opt("dist_m"), angle2_rad=opt("angle2_rad"),
                sigma_x_m=opt("sigma_x_m"), sigma_y_m=opt("sigma_y_m"), sigma_theta_rad=opt("sigma_theta_rad"),
                cost=cost, covariance=None if cov is None else _cov_tuple(cov),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise GraphError(f"bad edge record {d!r}: {e}") from None


@dataclass(frozen=True)
class PathResult:
    """Lowest-cost path; `ok` False (with `reason`) when the goal cannot be reached."""

    ok: bool
    target_ids: tuple[int, ...] = ()
    edges: tuple[TargetEdge, ...] = ()
    cost: float = math.inf
    reason: str = ""


@dataclass(frozen=True)
class TargetGraph:
    """Targets relative to the reference and the edges between them (slide 39)."""

    nodes: tuple[TargetNode, ...]
    edges: tuple[TargetEdge, ...]
    version: int = GRAPH_FORMAT_VERSION
    _index: dict = field(default=None, compare=False, repr=False)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        idx = {}
        for e in self.edges:
            if e.from_id == e.to_id:
                raise GraphError(f"edge {e.from_id}->{e.to_id} joins a target to itself")
            idx[(e.from_id, e.to_id)] = e
        object.__setattr__(self, "_index", idx)

    # ---------------------------------------------------------- queries
    def node(self, target_id: int) -> TargetNode:
        for n in self.nodes:
            if n.target_id == target_id:
                return n
        raise KeyError(f"target {target_id} is not in the graph")

    def edge(self, a: int, b: int) -> TargetEdge | None:
        """Edge a -> b (reversing the stored b -> a if needed); None if the pair was never tried."""
        e = self._index.get((a, b))
        if e is not None:
            return e
        e = self._index.get((b, a))
        return None if e is None else e.reversed()

    def shortest_path(self, start_id: int, goal_id: int) -> PathResult:
        """Dijkstra over the ok edges (both directions), cost = sum of edge costs."""
        ids = {n.target_id for n in self.nodes} | {e.from_id for e in self.edges} | {e.to_id for e in self.edges}
        for t in (start_id, goal_id):
            if t not in ids:
                return PathResult(False, reason=f"target {t} is not in the graph")
        if start_id == goal_id:
            return PathResult(True, (start_id,), (), 0.0)
        adj: dict[int, list[int]] = {}
        for (a, b), e in self._index.items():
            if e.ok:
                adj.setdefault(a, []).append(b)
                adj.setdefault(b, []).append(a)
        best = {start_id: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, start_id)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > best.get(u, math.inf):
                continue
            if u == goal_id:
                break
            for v in adj.get(u, ()):
                nd = d + self.edge(u, v).cost
                if nd < best.get(v, math.inf):
                    best[v], prev[v] = nd, u
                    heapq.heappush(heap, (nd, v))
        if goal_id not in best:
            return PathResult(False, reason=f"no connected path from target {start_id} to target {goal_id}")
        path = [goal_id]
        while path[-1] != start_id:
            path.append(prev[path[-1]])
        path.reverse()
        edges = tuple(self.edge(a, b) for a, b in zip(path, path[1:]))
        return PathResult(True, tuple(path), edges, best[goal_id])

    def table(self) -> str:
        """The slide-39 table: edge, angle1 [rad], dist [m], angle2 [rad], sigma_x [m], sigma_y [m],
        sigma_theta [rad]."""
        head = f"{'edge':>8} {'angle1':>8} {'dist':>8} {'angle2':>8} {'σx':>8} {'σy':>8} {'σθ':>8}"
        rows = [head]
        for e in sorted(self.edges, key=lambda e: (e.from_id, e.to_id)):
            name = f"{e.from_id}→{e.to_id}"
            if e.ok:
                rows.append(
                    f"{name:>8} {e.angle1_rad:8.3f} {e.dist_m:8.3f} {e.angle2_rad:8.3f} "
                    f"{e.sigma_x_m:8.3f} {e.sigma_y_m:8.3f} {e.sigma_theta_rad:8.3f}"
                )
            else:
                rows.append(f"{name:>8} {'N/A':>8} {'∞':>8} {'':>8} {'∞':>8} {'∞':>8} {'∞':>8}")
        return "\n".join(rows)

    # ---------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        return {
            "version": self.version,
            "frame": "reference r0",
            "nodes": [
                {"target_id": n.target_id, "x_m": n.x_m, "y_m": n.y_m, "theta_rad": n.theta_rad,
                 "covariance": [list(r) for r in n.covariance]}
                for n in self.nodes
            ],
            "edges": [e.to_dict() for e in self.edges],
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict) -> TargetGraph:
        if not isinstance(d, dict):
            raise GraphError(f"a TargetGraph document must be a JSON object, got {type(d).__name__}")
        version = d.get("version")
        if version != GRAPH_FORMAT_VERSION:
            raise GraphError(f"unsupported TargetGraph version {version!r}, expected {GRAPH_FORMAT_VERSION}")
        try:
            nodes = tuple(
                TargetNode(int(n["target_id"]), float(n["x_m"]), float(n["y_m"]), float(n["theta_rad"]),
                           _cov_tuple(n["covariance"]))
                for n in d["nodes"]
            )
        except (KeyError, TypeError, ValueError, MeasurementError) as e:
            raise GraphError(f"bad node record: {e}") from None
        edges = tuple(TargetEdge.from_dict(e) for e in d.get("edges", []))
        return cls(nodes=nodes, edges=edges, version=version)

    @classmethod
    def from_json(cls, text: str) -> TargetGraph:
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise GraphError(f"TargetGraph JSON does not parse: {e}") from None
        return cls.from_dict(d)
