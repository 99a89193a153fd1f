"""Which target pairs the graph building drives, and in which order (pure: distances in, pairs out).

The thesis drives every pair of found targets forth and back (slide 35): n(n-1)/2 edge drives, 45 at
10 targets. The sparse policy keeps what navigation needs: each target joined to its `k` nearest
neighbours by estimated distance, then edges added (shortest first) until the graph is 2-connected, so
that losing any one target or any one edge still leaves every other target reachable (no articulation
point; with 3 or more targets that also means no bridge). The drives are then ordered greedily from the
robot's position (nearest endpoint first; the robot drives a -> b -> a and stays at a), starting at the
reference at the origin. Why k = 2 and this rule: `docs/decisions/0028-sparse-edges-k.md`,
`docs/decisions/0029-two-connected-edge-rule.md`.

Distances come in as a `Distances` (geodesic on the room map where the stage has one, else straight
lines), so this module does no I/O and knows nothing of the mission context.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

Pair = tuple[int, int]
"""an unordered target pair, stored (low id, high id)."""

AUTO_SPARSE_ABOVE = 6
"""`EdgePolicy.AUTO` drives all pairs up to this many targets, the sparse graph above (as in the thesis)."""
K_NEAREST = 2
"""neighbours per target before the 2-connectivity augmentation (`docs/decisions/0028-sparse-edges-k.md`)."""


class EdgePolicy(enum.StrEnum):
    """Which pairs the graph building drives."""

    ALL = "all"
    """every pair (slide 35), in id order."""
    SPARSE = "sparse"
    """k nearest neighbours, augmented to 2-connected, ordered for travel."""
    AUTO = "auto"
    """ALL up to `AUTO_SPARSE_ABOVE` targets, SPARSE above."""


def resolve_policy(policy: EdgePolicy | str, n_targets: int) -> EdgePolicy:
    """ALL or SPARSE for `n_targets` found targets (AUTO decided by `AUTO_SPARSE_ABOVE`)."""
    p = EdgePolicy(policy)
    if p is EdgePolicy.AUTO:
        return EdgePolicy.SPARSE if n_targets > AUTO_SPARSE_ABOVE else EdgePolicy.ALL
    return p


def pair(a: int, b: int) -> Pair:
    return (a, b) if a < b else (b, a)


@dataclass(frozen=True, eq=False)
class Distances:
    """Estimated travel distances (m) between targets and from the reference (origin) to each (compared by
    identity: the fields are arrays)."""

    ids: tuple[int, ...]
    between_m: np.ndarray
    """(n, n) symmetric, zero diagonal, finite."""
    from_start_m: np.ndarray
    """(n,) from the reference."""

    def __post_init__(self) -> None:
        n = len(self.ids)
        b, s = np.asarray(self.between_m, float), np.asarray(self.from_start_m, float)
        if b.shape != (n, n) or s.shape != (n,) or not (np.all(np.isfinite(b)) and np.all(np.isfinite(s))):
            raise ValueError(f"distances for {n} targets must be a finite ({n}, {n}) matrix and ({n},) vector")
        object.__setattr__(self, "between_m", b)
        object.__setattr__(self, "from_start_m", s)
        object.__setattr__(self, "_pos", {t: k for k, t in enumerate(self.ids)})

    def d(self, a: int, b: int) -> float:
        p = self._pos  # type: ignore[attr-defined]
        return float(self.between_m[p[a], p[b]])

    def start(self, a: int) -> float:
        return float(self.from_start_m[self._pos[a]])  # type: ignore[attr-defined]

    def from_(self, at: int | None, a: int) -> float:
        """Distance from `at` (a target, or None for the reference) to target `a`."""
        return self.start(a) if at is None else self.d(at, a)

    @classmethod
    def euclidean(cls, xy_m: Mapping[int, Iterable[float]]) -> Distances:
        """Straight-line distances between positions (reference frame, metres)."""
        ids = tuple(sorted(xy_m))
        p = np.array([list(xy_m[i])[:2] for i in ids], float).reshape(len(ids), 2)
        between = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
        return cls(ids, between, np.linalg.norm(p, axis=1))


# ------------------------------------------------------------------ connectivity
def _adjacency(nodes: Iterable[int], edges: Iterable[Pair]) -> dict[int, set[int]]:
    adj: dict[int, set[int]] = {v: set() for v in nodes}
    for a, b in edges:
        if a in adj and b in adj:
            adj[a].add(b)
            adj[b].add(a)
    return adj


def components(nodes: Iterable[int], edges: Iterable[Pair], removed: int | None = None) -> list[set[int]]:
    """Connected components of the graph (without vertex `removed`), each a set of ids, in id order."""
    adj = _adjacency(nodes, edges)
    seen: set[int] = set() if removed is None else {removed}
    out = []
    for s in sorted(adj):
        if s in seen:
            continue
        comp, stack = set(), [s]
        seen.add(s)
        while stack:
            u = stack.pop()
            comp.add(u)
            for v in adj[u]:
                if v not in seen:
                    seen.add(v)
                    stack.append(v)
        out.append(comp)
    return out


def articulation_points(nodes: Iterable[int], edges: Iterable[Pair]) -> list[int]:
    """Targets whose removal disconnects the others (vertex removal; the graphs have tens of nodes)."""
    nodes, edges = sorted(set(nodes)), list(edges)
    base = len(components(nodes, edges))
    return [v for v in nodes if len(components(nodes, edges, removed=v)) > base]


def bridges(nodes: Iterable[int], edges: Iterable[Pair]) -> list[Pair]:
    """Edges whose removal disconnects the graph."""
    nodes, edges = sorted(set(nodes)), sorted({pair(*e) for e in edges})
    base = len(components(nodes, edges))
    return [e for e in edges if len(components(nodes, [f for f in edges if f != e])) > base]


def is_two_connected(nodes: Iterable[int], edges: Iterable[Pair]) -> bool:
    """Connected with no articulation point (2 targets: joined by their edge; 0 or 1 target: True)."""
    nodes, edges = sorted(set(nodes)), list(edges)
    if len(nodes) <= 1:
        return True
    if len(components(nodes, edges)) != 1:
        return False
    return len(nodes) == 2 or not articulation_points(nodes, edges)


# ------------------------------------------------------------------ selection
def all_pairs(ids: Iterable[int]) -> list[Pair]:
    ids = sorted(ids)
    return [(a, b) for k, a in enumerate(ids) for b in ids[k + 1:]]


def nearest_neighbour_edges(d: Distances, k: int = K_NEAREST, nodes: Iterable[int] | None = None) -> set[Pair]:
    """Each target joined to its `k` nearest others (ties by id); unordered, so a target may get more."""
    nodes = sorted(d.ids if nodes is None else nodes)
    out: set[Pair] = set()
    for a in nodes:
        near = sorted((b for b in nodes if b != a), key=lambda b: (d.d(a, b), b))
        out.update(pair(a, b) for b in near[:k])
    return out


def augment_two_connected(d: Distances, edges: Iterable[Pair], excluded: Iterable[Pair] = (),
                          nodes: Iterable[int] | None = None) -> set[Pair]:
    """`edges` plus the shortest edges (not in `excluded`) that make the graph over `nodes` 2-connected.

    While the graph is split, the shortest edge between two components is added; then, for the
    articulation point of lowest id that can be fixed, the shortest edge (not touching it) between two
    of the components its removal leaves. An added edge never splits anything and merges two of those
    components, so the loop ends. When every useful edge is excluded (failed drives) the result is the
    best reachable, not 2-connected: check with `is_two_connected`.
    """
    nodes = sorted(d.ids if nodes is None else nodes)
    node_set = set(nodes)
    have = {pair(*e) for e in edges if e[0] in node_set and e[1] in node_set}
    banned = {pair(*e) for e in excluded}

    def shortest_between(groups: list[set[int]]) -> Pair | None:
        label = {v: g for g, comp in enumerate(groups) for v in comp}
        best = None
        for a, b in all_pairs(label):
            if label[a] != label[b] and (a, b) not in have and (a, b) not in banned:
                key = (d.d(a, b), a, b)
                if best is None or key < best:
                    best = key
        return None if best is None else (best[1], best[2])

    while len(nodes) >= 2:
        comps = components(nodes, have)
        if len(comps) > 1:
            e = shortest_between(comps)
        elif len(nodes) == 2:
            break
        else:
            e = None
            for v in articulation_points(nodes, have):
                e = shortest_between([c for c in components(nodes, have, removed=v)])
                if e is not None:
                    break
        if e is None:
            break
        have.add(e)
    return have


def select_sparse(d: Distances, k: int = K_NEAREST, nodes: Iterable[int] | None = None) -> set[Pair]:
    """k nearest neighbours augmented to 2-connected (the whole sparse edge set)."""
    nodes = sorted(d.ids if nodes is None else nodes)
    return augment_two_connected(d, nearest_neighbour_edges(d, k, nodes), nodes=nodes)


def replacement_edges(d: Distances, kept: Iterable[Pair], failed: Iterable[Pair],
                      nodes: Iterable[int] | None = None) -> set[Pair]:
    """After failed drives: the new edges (never a failed one) that make `kept` 2-connected again."""
    kept = {pair(*e) for e in kept}
    return augment_two_connected(d, kept, excluded=failed, nodes=nodes) - kept


# ------------------------------------------------------------------ order
def next_drive(pending: Iterable[Pair], d: Distances, at: int | None) -> tuple[int, int]:
    """The pending edge to drive next from `at` (a target, or None at the reference), oriented (first,
    second): the robot goes to `first`, then `second`, then back to `first`. Nearest first endpoint,
    then the shorter edge, then ids."""
    best = None
    for i, j in pending:
        for a, b in ((i, j), (j, i)):
            key = (d.from_(at, a), d.d(a, b), a, b)
            if best is None or key < best:
                best = key
    if best is None:
        raise ValueError("no pending edge to drive")
    return best[2], best[3]


def order_drives(edges: Iterable[Pair], d: Distances, at: int | None = None) -> list[tuple[int, int]]:
    """Every edge oriented, in the greedy nearest-next order from `at` (None: the reference)."""
    pending = {pair(*e) for e in edges}
    out = []
    while pending:
        a, b = next_drive(sorted(pending), d, at)
        out.append((a, b))
        pending.discard(pair(a, b))
        at = a
    return out


def drives_travel_m(drives: Iterable[tuple[int, int]], d: Distances, at: int | None = None,
                    return_to_start: bool = True) -> float:
    """Estimated travel of the drives in this order: approach to `first`, first -> second -> first
    (2 x the edge), and the return to the reference at the end."""
    total = 0.0
    for a, b in drives:
        total += d.from_(at, a) + 2.0 * d.d(a, b)
        at = a
    if return_to_start and at is not None:
        total += d.start(at)
    return total


@dataclass(frozen=True)
class EdgePlan:
    """The drives the graph building starts with (a failed one may add `replacement_edges`)."""

    policy: EdgePolicy
    """ALL or SPARSE (AUTO resolved)."""
    drives: tuple[tuple[int, int], ...]
    """oriented (first, second), in driving order."""
    travel_m: float
    """`drives_travel_m` of `drives` on the distances the plan was made with."""

    @property
    def pairs(self) -> set[Pair]:
        return {pair(*e) for e in self.drives}


def plan_edges(d: Distances, policy: EdgePolicy | str, k: int = K_NEAREST) -> EdgePlan:
    """The start plan: ALL is every pair in id order (the thesis' drives, unchanged), SPARSE the
    2-connected k-nearest graph in the greedy order from the reference."""
    p = resolve_policy(policy, len(d.ids))
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    drives = all_pairs(d.ids) if p is EdgePolicy.ALL else order_drives(select_sparse(d, k), d)
    return EdgePlan(p, tuple(drives), drives_travel_m(drives, d))


def max_pairs(n: int) -> int:
    return n * (n - 1) // 2 if n > 1 else 0


__all__ = ["AUTO_SPARSE_ABOVE", "K_NEAREST", "Distances", "EdgePlan", "EdgePolicy", "all_pairs", "articulation_points",
           "augment_two_connected", "bridges", "components", "drives_travel_m", "is_two_connected", "max_pairs",
           "nearest_neighbour_edges", "next_drive", "order_drives", "pair", "plan_edges",
           "replacement_edges", "resolve_policy", "select_sparse"]
