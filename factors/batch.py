"""Batch re-optimisation: Levenberg-Marquardt over every accepted factor (DESIGN.md offline path).

The accuracy reference for iSAM2 and the solver behind `visnav reoptimize`:
either take an Estimator's accepted factors and initial values
(`BatchSolution.from_estimator`) or rebuild the graph from a measurement
stream with the same initialisation and deferral rules as the Estimator
(`BatchSolution.from_measurements`, e.g. replayed from an MCAP log).
Queries are those of the Estimator (`factors.results.PoseQueries`), with
marginals from one `gtsam.Marginals` factorisation computed on first use.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.estimator import AddResult, AddStatus, Estimator, EstimatorConfig, plan_measurement
from factors.keys import from_gtsam
from factors.measurements import REFERENCE, Measurement, MeasurementError, NodeKind, PosePrior
from factors.results import PoseQueries

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BatchConfig:
    max_iterations: int = 100
    relative_error_tol: float = 1e-10
    absolute_error_tol: float = 1e-10

    def lm_params(self) -> gtsam.LevenbergMarquardtParams:
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(int(self.max_iterations))
        p.setRelativeErrorTol(self.relative_error_tol)
        p.setAbsoluteErrorTol(self.absolute_error_tol)
        return p


class BatchSolution(PoseQueries):
    """LM optimum of a factor graph; same pose/relative/target queries as the Estimator."""

    def __init__(self, graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, config: BatchConfig | None = None):
        self.config = config or BatchConfig()
        self.graph = graph
        opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, self.config.lm_params())
        self.values = opt.optimize()
        self.iterations = int(opt.iterations())
        self.final_error = float(graph.error(self.values))
        self._marginals: gtsam.Marginals | None = None
        self._keys = set(int(k) for k in self.values.keys())

    @classmethod
    def from_estimator(cls, est: Estimator, config: BatchConfig | None = None) -> BatchSolution:
        return cls(est.factor_graph(), est.initial_values(), config)

    @classmethod
    def from_measurements(
        cls,
        measurements: Iterable[Measurement],
        estimator_config: EstimatorConfig | None = None,
        config: BatchConfig | None = None,
    ) -> tuple[BatchSolution, tuple[AddResult, ...]]:
        """Build graph + initial values like the Estimator (without iSAM2) and solve once.

        Returns the solution and one AddResult per input measurement (DEFERRED
        ones that never found their node stay DEFERRED).
        """
        ecfg = estimator_config or EstimatorConfig()
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        results: list[AddResult] = []
        pending: list[Measurement] = []
        stream = list(measurements)
        if ecfg.anchor_reference:
            cov = np.diag([ecfg.reference_sigma_m**2] * 2 + [ecfg.reference_sigma_rad**2])
            stream.insert(0, PosePrior(REFERENCE, 0.0, 0.0, 0.0, cov))

        def try_add(m: Measurement) -> AddResult:
            try:
                plan = plan_measurement(m, values.exists, values.atPose2, ecfg)
            except MeasurementError as e:
                return AddResult(AddStatus.REJECTED, m, str(e))
            if plan is None:
                return AddResult(AddStatus.DEFERRED, m, "waiting for a node to exist")
            factors, new, note = plan
            graph.push_back(factors)
            values.insert(new)
            return AddResult(AddStatus.ACCEPTED, m, note, tuple(from_gtsam(k) for k in new.keys()))

        for m in stream:
            r = try_add(m)
            results.append(r)
            if r.status is AddStatus.DEFERRED:
                pending.append(m)
            elif r.new_nodes and pending:
                progress = True
                while progress and pending:  # a new node may release deferred ones, which may create more
                    progress = False
                    for p in list(pending):
                        rp = try_add(p)
                        if rp.status is not AddStatus.DEFERRED:
                            pending.remove(p)
                            progress = True
        if ecfg.anchor_reference:
            results.pop(0)
        return cls(graph, values, config), tuple(results)

    # --------------------------------------------------- PoseQueries primitives
    def _m(self) -> gtsam.Marginals:
        if self._marginals is None:
            self._marginals = gtsam.Marginals(self.graph, self.values)
        return self._marginals

    def _has(self, gkey: int) -> bool:
        return gkey in self._keys

    def _target_ids(self) -> list[int]:
        out = []
        for k in self._keys:
            try:
                nk = from_gtsam(k)
            except MeasurementError:
                continue
            if nk.kind is NodeKind.TARGET:
                out.append(nk.index)
        return out

    def _pose2(self, gkey: int) -> gtsam.Pose2:
        return self.values.atPose2(gkey)

    def _marginal_tangent(self, gkey: int) -> np.ndarray:
        return np.asarray(self._m().marginalCovariance(gkey))

    def _joint_tangent(self, gkeys: list[int]) -> np.ndarray:
        return np.asarray(self._m().jointMarginalCovariance(list(gkeys)).fullMatrix())
