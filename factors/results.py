"""Result types and pose/covariance queries shared by the iSAM2 estimator and batch LM.

Covariances are returned over *coordinates* (x, y, theta), not GTSAM's local
tangent coordinates: a pose estimate's covariance is in the world (=reference
anchored) frame, a relative estimate's covariance is over (dx, dy, dtheta) of
b expressed in a's body frame. GTSAM's marginals are in the tangent space at
the estimate (p * Expmap(xi)); the first-order map to coordinates is
delta = blockdiag(R(theta), 1) xi.

Relative covariances use the joint marginal of the two nodes and the
Jacobians of between(a, b) = a^-1 b: in tangent coordinates
H_a = -Ad(between^-1), H_b = I.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.keys import to_gtsam
from factors.measurements import REFERENCE, NodeKey, target


@dataclass(frozen=True)
class RelativeEstimate:
    """Pose of `b` in the body frame of `a` with its (3, 3) covariance over (dx_m, dy_m, dtheta_rad)."""

    a: NodeKey
    b: NodeKey
    pose_xyt: np.ndarray
    covariance: np.ndarray

    @property
    def sigmas(self) -> np.ndarray:
        """(3,) standard deviations (sigma_x_m, sigma_y_m, sigma_theta_rad)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))


def pose_to_array(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def tangent_to_coordinates(theta_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """(3, 3) tangent covariance at a pose with heading theta -> covariance over (x, y, theta)."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    B = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = B @ cov_tangent @ B.T
    return 0.5 * (out + out.T)


def relative_from_joint(pa: gtsam.Pose2, pb: gtsam.Pose2, joint_tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pose (3,), covariance (3, 3) over coordinates) of a^-1 b from the (6, 6) joint tangent covariance."""
    rel = pa.between(pb)
    H = np.hstack([-rel.inverse().AdjointMap(), np.eye(3)])
    cov_t = H @ joint_tangent @ H.T
    return pose_to_array(rel), tangent_to_coordinates(rel.theta(), 0.5 * (cov_t + cov_t.T))


class PoseQueries:
    """Mixin: pose, relative and target queries on top of three primitives a solver provides.

    Subclasses implement `_pose2(gkey) -> gtsam.Pose2`, `_marginal_tangent(gkey) -> (3, 3)`,
    `_joint_tangent(gkeys) -> (3n, 3n)` and `_has(gkey) -> bool`, `_target_ids() -> list[int]`.
    """

    def _pose2(self, gkey: int) -> gtsam.Pose2:  # pragma: no cover - interface
        raise NotImplementedError

    def _marginal_tangent(self, gkey: int) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def _joint_tangent(self, gkeys: list[int]) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def _has(self, gkey: int) -> bool:  # pragma: no cover - interface
        raise NotImplementedError

    def _target_ids(self) -> list[int]:  # pragma: no cover - interface
        raise NotImplementedError

    def _require(self, key: NodeKey) -> int:
        g = to_gtsam(key)
        if not self._has(g):
            raise KeyError(f"node {key} is not in the graph")
        return g

    # ------------------------------------------------------------- public
    def has(self, key: NodeKey) -> bool:
        return self._has(to_gtsam(key))

    def pose(self, key: NodeKey) -> tuple[np.ndarray, np.ndarray]:
        """((3,) x_m, y_m, theta_rad in the world frame, (3, 3) marginal covariance over those coordinates)."""
        g = self._require(key)
        p = self._pose2(g)
        return pose_to_array(p), tangent_to_coordinates(p.theta(), self._marginal_tangent(g))

    def relative(self, a: NodeKey, b: NodeKey) -> RelativeEstimate:
        """Pose of b in a's frame with the joint relative covariance (joint marginal, then between-Jacobians)."""
        ga, gb = self._require(a), self._require(b)
        pose, cov = relative_from_joint(self._pose2(ga), self._pose2(gb), self._joint_tangent([ga, gb]))
        return RelativeEstimate(a, b, pose, cov)

    def targets(self) -> list[int]:
        """Ids of the targets in the graph, ascending."""
        return sorted(self._target_ids())

    def target_relative(self, target_id: int) -> RelativeEstimate:
        """Target T(i) relative to the reference R (seed slide 30)."""
        return self.relative(REFERENCE, target(target_id))

    def targets_relative(self) -> dict[int, RelativeEstimate]:
        return {i: self.target_relative(i) for i in self.targets()}

    def target_graph(
        self,
        connected_pairs: set[tuple[int, int]] | None = None,
        failed_pairs: set[tuple[int, int]] | None = None,
    ):
        """The TargetGraph (slide 39). Edges for `connected_pairs` (all pairs if None), N/A for `failed_pairs`.

        Pairs are unordered; a pair in both sets counts as failed.
        """
        from factors.graph import TargetEdge, TargetGraph, TargetNode

        ids = self.targets()
        if not self.has(REFERENCE):
            raise KeyError("the reference node r0 is not in the graph: targets cannot be expressed relative to it")
        norm = lambda pairs: {(min(p), max(p)) for p in pairs} if pairs is not None else None  # noqa: E731
        connected, failed = norm(connected_pairs), norm(failed_pairs) or set()
        nodes = tuple(TargetNode.from_estimate(i, self.target_relative(i)) for i in ids)
        edges = []
        for ii, i in enumerate(ids):
            for j in ids[ii + 1 :]:
                if (i, j) in failed:
                    edges.append(TargetEdge.failed(i, j))
                elif connected is None or (i, j) in connected:
                    edges.append(TargetEdge.from_relative(i, j, self.relative(target(i), target(j))))
        present = set(ids)
        for i, j in sorted(failed):
            if (i not in present or j not in present) and i != j:
                edges.append(TargetEdge.failed(i, j))
        return TargetGraph(nodes=nodes, edges=tuple(edges))
