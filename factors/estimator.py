"""The incremental estimator: measurements one at a time into GTSAM's iSAM2 (seed slides 30-35).

Nodes are robot poses X(k), the reference R and targets T(i); the thesis kept
a per-step EKF over the current pose (factors/ekf.py), here iSAM2 smooths over
all of them, so a return to the reference or a target revisit also corrects
the past.

Adding a measurement (`add`):
1. The measurement types validate themselves on construction (NaN, inf,
   non-PD covariance are refused with a `MeasurementError`); everything this
   module computes from them (covariances, initial values) is checked again.
2. Initial values for new nodes: odometry composes the step onto the known
   end (either end may be the known one); a coincidence puts the target /
   reference at robot pose * residual (or the robot at node * residual^-1);
   a prior initialises its node. A relative pose or range needs both nodes
   (no scale / no direction to initialise from): it is DEFERRED until both
   exist, and added then (its result is listed in the `released` of the
   `AddResult` that created the node). More than `max_deferred` waiting
   measurements -> REJECTED with a reason.
3. One `ISAM2.update` per measurement. iSAM2 is not exception-safe: on an
   exception (indeterminate system arrives as RuntimeError) or a non-finite
   estimate afterwards, a fresh solver is built from the accepted factors
   plus the new ones (batch LM from the nodes' initial values, then one
   iSAM2 update with the LM solution): iSAM2's incremental state can fail
   where the whole problem is well posed (measured in a two_rooms mission:
   an odometry step after repeated bumps). Only if that fails too is the
   measurement REJECTED with the logged reason and the solver rebuilt from
   the accepted factors alone; later measurements go on. A rebuild costs a
   batch solve; it happens only on failure (`Estimator.rebuilds` counts them).

A bearing needs the two nodes apart: if their current estimates are closer
than `min_bearing_dist_m`, only the heading part of a relative pose is used
(the AddResult says so).

Queries (`pose`, `relative`, `target_relative`, `target_graph`) come from
`factors.results.PoseQueries`; marginals are cached until the next update,
and nothing marginal is computed during an update.
"""

from __future__ import annotations

import enum
import logging
import math
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import odometry
from factors.factor_builder import FactorConfig, build_factors, measurement_keys
from factors.keys import from_gtsam, to_gtsam
from factors.measurements import (
    REFERENCE,
    Measurement,
    MeasurementError,
    NodeKind,
    OdometryStep,
    PoseCoincidence,
    PosePrior,
    Range,
    RelativePose,
    check_sigma,
)
from factors.results import PoseQueries
from visnav.errors import VisnavError

log = logging.getLogger(__name__)


class AddStatus(enum.Enum):
    ACCEPTED = "accepted"
    DEFERRED = "deferred"
    REJECTED = "rejected"
    IGNORED = "ignored"  # valid, but the consumer has no use for it (the thesis EKF, factors/ekf.py)


@dataclass(frozen=True)
class AddResult:
    """What became of one measurement. `released`: deferred measurements this one made addable."""

    status: AddStatus
    measurement: object
    reason: str = ""
    new_nodes: tuple = ()
    released: tuple[AddResult, ...] = ()
    update_ms: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status is AddStatus.ACCEPTED


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator settings (documented defaults).

    anchor_reference: put R at the origin with a prior of `reference_sigma_m` /
      `reference_sigma_rad` at construction, so every estimate is in R's frame.
    relinearize_threshold / relinearize_skip: iSAM2's. GTSAM's defaults (0.1 / 10) left target
      errors 2-6 % above batch LM on simulated missions; 0.05 / 1 is within 0.2 %, and 0.01 / 1
      doubled the p95 update time at 10k poses for no gain (bench/backend.py).
    partial_relinearization_check: only check the cliques an update touched for
      relinearization (GTSAM's default checks every variable: O(n) per update).
    max_deferred: how many measurements may wait for a missing node.
    min_bearing_dist_m: closer than this, a relative pose adds only its heading.
    """

    factors: FactorConfig = field(default_factory=FactorConfig)
    anchor_reference: bool = True
    reference_sigma_m: float = 1e-3
    reference_sigma_rad: float = 1e-4
    relinearize_threshold: float = 0.05
    relinearize_skip: int = 1
    partial_relinearization_check: bool = True
    max_deferred: int = 10000
    min_bearing_dist_m: float = 0.02

    def __post_init__(self) -> None:
        check_sigma("EstimatorConfig.reference_sigma_m", self.reference_sigma_m)
        check_sigma("EstimatorConfig.reference_sigma_rad", self.reference_sigma_rad)
        check_sigma("EstimatorConfig.relinearize_threshold", self.relinearize_threshold)
        if int(self.relinearize_skip) < 1:
            raise MeasurementError(f"EstimatorConfig.relinearize_skip must be >= 1, got {self.relinearize_skip}")
        if int(self.max_deferred) < 0:
            raise MeasurementError(f"EstimatorConfig.max_deferred must be >= 0, got {self.max_deferred}")

    def isam2_params(self) -> gtsam.ISAM2Params:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.relinearize_threshold)
        p.relinearizeSkip = int(self.relinearize_skip)
        p.enablePartialRelinearizationCheck = bool(self.partial_relinearization_check)
        return p


class UpdateFailed(VisnavError, RuntimeError):
    """iSAM2 refused an update (the message says why); the estimator has been rebuilt without it."""


def _pose_finite(p: gtsam.Pose2) -> bool:
    return math.isfinite(p.x()) and math.isfinite(p.y()) and math.isfinite(p.theta())


class Estimator(PoseQueries):
    """iSAM2 over X(k), R, T(i). See the module docstring. Not thread-safe: one owner calls it."""

    def __init__(self, config: EstimatorConfig | None = None) -> None:
        self.config = config or EstimatorConfig()
        self._isam = gtsam.ISAM2(self.config.isam2_params())
        self._graph = gtsam.NonlinearFactorGraph()  # every accepted factor, in order (rebuild, batch)
        self._initial = gtsam.Values()  # initial value of every node (fallback for rebuilds)
        self._nodes: set[int] = set()
        self._targets: set[int] = set()
        self._accepted: list[Measurement] = []
        self._deferred: dict[int, Measurement] = {}  # ticket -> measurement
        self._waiting: dict[int, set[int]] = {}  # missing gtsam key -> tickets
        self._next_ticket = 0
        self._version = 0  # bumps on every change of the solution
        self._cache_version = -1
        self._pose_cache: dict[int, gtsam.Pose2] = {}
        self._marg_cache: dict[int, np.ndarray] = {}
        self._joint_cache: dict[tuple[int, ...], np.ndarray] = {}
        self.rebuilds = 0
        if self.config.anchor_reference:
            cov = np.diag([self.config.reference_sigma_m**2] * 2 + [self.config.reference_sigma_rad**2])
            res = self.add(PosePrior(REFERENCE, 0.0, 0.0, 0.0, cov))
            if not res.ok:  # pragma: no cover - a fresh solver with one prior cannot fail
                raise RuntimeError(f"could not anchor the reference: {res.reason}")

    # ------------------------------------------------------------ adding
    def add(self, m: Measurement) -> AddResult:
        """Add one measurement: ACCEPTED, DEFERRED (waits for a node) or REJECTED (reason logged)."""
        if not isinstance(m, (OdometryStep, RelativePose, Range, PoseCoincidence, PosePrior)):
            return self._reject(m, f"not a measurement: {type(m).__name__}")
        t0 = time.perf_counter()
        try:
            plan = self._plan(m)
        except MeasurementError as e:
            return self._reject(m, str(e))
        if plan is None:
            return self._defer(m)
        factors, new_values, use_bearing_note = plan
        try:
            self._update(factors, new_values, measurement_keys_g(m))
        except UpdateFailed as e:
            return self._reject(m, str(e))
        self._accepted.append(m)
        new_nodes = tuple(from_gtsam(k) for k in new_values.keys())
        for k in new_values.keys():
            if from_gtsam(k).kind is NodeKind.TARGET:
                self._targets.add(from_gtsam(k).index)
        released = self._release(list(new_values.keys()))
        return AddResult(
            AddStatus.ACCEPTED, m, use_bearing_note, new_nodes, released, (time.perf_counter() - t0) * 1e3
        )

    def add_factors(self, factors: gtsam.NonlinearFactorGraph, new_values: gtsam.Values) -> float:
        """Internal entry (benchmarks, replays of raw GTSAM graphs): the same update path as `add`.

        Returns the update time in ms; raises UpdateFailed (after rebuilding) if iSAM2 refused it.
        Keys need not be visnav NodeKeys.
        """
        t0 = time.perf_counter()
        keys = list(new_values.keys())
        if not keys:
            keys = list(factors.at(factors.size() - 1).keys()) if factors.size() else []
        self._update(factors, new_values, keys, keys if new_values.size() else [])
        return (time.perf_counter() - t0) * 1e3

    def _plan(self, m: Measurement):
        return plan_measurement(m, self._nodes.__contains__, self._pose2, self.config)

    def _update(self, factors: gtsam.NonlinearFactorGraph, new_values: gtsam.Values, check_keys, new_keys=None) -> None:
        """One iSAM2 update; on failure a fresh solver with these factors, else rebuild without them and
        raise UpdateFailed."""
        try:
            self._isam.update(factors, new_values)
            # reading the touched poses runs iSAM2's (lazy) back-substitution: a NaN shows here
            fresh = {k: self._isam.calculateEstimatePose2(k) for k in check_keys}
            bad = [k for k, p in fresh.items() if not _pose_finite(p)]
            if bad:
                raise FloatingPointError(f"non-finite estimate for {[_key_name(k) for k in bad]} after the update")
        except (RuntimeError, ValueError, FloatingPointError) as e:
            why = f"{type(e).__name__}: {str(e).strip()[:300]}"
            # iSAM2's incremental state can fail where the whole problem is fine (relinearisation
            # history, GOTCHAS): first retry on a fresh solver built from everything, this included
            fresh = self._rebuild_with(factors, new_values, check_keys)
            if fresh is None:
                reason = f"iSAM2 update failed ({why}); solver rebuilt without it"
                log.warning("%s", reason)
                self._rebuild()
                raise UpdateFailed(reason) from None
            log.warning("iSAM2 update failed (%s); accepted on a solver rebuilt with it", why)
        self._graph.push_back(factors)
        self._initial.insert(new_values)
        self._nodes.update(new_keys if new_keys is not None else new_values.keys())
        self._version += 1
        self._fresh()
        self._pose_cache.update(fresh)  # the caller's next pose() query needs no second read

    def _rebuild_with(self, factors: gtsam.NonlinearFactorGraph, new_values: gtsam.Values, check_keys
                      ) -> dict | None:
        """Fresh iSAM2 from the accepted factors plus these (batch LM first); the touched poses, or None
        (then the solver is unusable and the caller rebuilds without them)."""
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(self._graph)
        graph.push_back(factors)
        initial = gtsam.Values(self._initial)
        initial.insert(new_values)
        self._new_solver()
        try:
            values = gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()
            self._isam.update(graph, values)
            fresh = {k: self._isam.calculateEstimatePose2(k) for k in check_keys}
        except (RuntimeError, ValueError) as e:
            log.info("fresh solver with the new factors failed too (%s)", str(e).strip()[:200])
            return None
        if not all(_pose_finite(p) for p in fresh.values()):
            return None
        return fresh

    def _new_solver(self) -> None:
        """An empty iSAM2 in place of the current one (counted in `rebuilds`; cached estimates go stale)."""
        self.rebuilds += 1
        self._isam = gtsam.ISAM2(self.config.isam2_params())
        self._version += 1

    def _rebuild(self) -> None:
        """Fresh iSAM2 from the accepted factors: batch LM from the initial values, then one update."""
        self._new_solver()
        if self._graph.size() == 0:
            return
        try:
            values = gtsam.LevenbergMarquardtOptimizer(self._graph, self._initial).optimize()
        except RuntimeError as e:  # pragma: no cover - the accepted graph was solvable before
            log.error("rebuild: batch LM failed (%s); using initial values", e)
            values = self._initial
        try:
            self._isam.update(self._graph, values)
        except RuntimeError as e:  # pragma: no cover - same graph as before the failure
            log.error("rebuild: iSAM2 refused the accepted graph: %s", e)
            raise RuntimeError(f"estimator cannot be rebuilt from its accepted factors: {e}") from e

    def _defer(self, m: Measurement) -> AddResult:
        missing = [k for k in measurement_keys_g(m) if k not in self._nodes]
        if len(self._deferred) >= self.config.max_deferred:
            return self._reject(
                m, f"{', '.join(_key_name(k) for k in missing)} not in the graph and the deferred queue is full "
                f"({self.config.max_deferred})"
            )
        ticket = self._next_ticket
        self._next_ticket += 1
        self._deferred[ticket] = m
        for k in missing:
            self._waiting.setdefault(k, set()).add(ticket)
        reason = f"waiting for {', '.join(_key_name(k) for k in missing)} to exist"
        log.debug("deferred %s: %s", type(m).__name__, reason)
        return AddResult(AddStatus.DEFERRED, m, reason)

    def _release(self, created: list[int]) -> tuple[AddResult, ...]:
        out: list[AddResult] = []
        tickets = sorted({t for k in created for t in self._waiting.pop(k, set())})
        for t in tickets:
            m = self._deferred.pop(t, None)
            if m is None:
                continue
            for ts in self._waiting.values():
                ts.discard(t)
            out.append(self.add(m))
        return tuple(out)

    def _reject(self, m, reason: str) -> AddResult:
        log.warning("rejected %s: %s", type(m).__name__, reason)
        return AddResult(AddStatus.REJECTED, m, reason)

    # ------------------------------------------------------------ state
    def accepted_measurements(self) -> tuple[Measurement, ...]:
        return tuple(self._accepted)

    def deferred_measurements(self) -> tuple[Measurement, ...]:
        return tuple(self._deferred[t] for t in sorted(self._deferred))

    def factor_graph(self) -> gtsam.NonlinearFactorGraph:
        """A copy of every accepted factor (for batch re-optimisation)."""
        g = gtsam.NonlinearFactorGraph()
        g.push_back(self._graph)
        return g

    def initial_values(self) -> gtsam.Values:
        return gtsam.Values(self._initial)

    def estimate(self) -> gtsam.Values:
        """The full current iSAM2 estimate (O(n): not for every update)."""
        return self._isam.calculateEstimate()

    def error(self) -> float:
        """Nonlinear error of the accepted factors at the current estimate (O(n))."""
        return float(self._graph.error(self.estimate()))

    @property
    def node_count(self) -> int:
        return len(self._nodes)

    # ------------------------------------------------------------ primitives for PoseQueries
    def _fresh(self) -> None:
        if self._cache_version != self._version:
            self._pose_cache.clear()
            self._marg_cache.clear()
            self._joint_cache.clear()
            self._cache_version = self._version

    def _has(self, gkey: int) -> bool:
        return gkey in self._nodes

    def _target_ids(self) -> list[int]:
        return list(self._targets)

    def _pose2(self, gkey: int) -> gtsam.Pose2:
        self._fresh()
        p = self._pose_cache.get(gkey)
        if p is None:
            p = self._isam.calculateEstimatePose2(gkey)
            self._pose_cache[gkey] = p
        return p

    def _marginal_tangent(self, gkey: int) -> np.ndarray:
        self._fresh()
        c = self._marg_cache.get(gkey)
        if c is None:
            c = np.asarray(self._isam.marginalCovariance(gkey))
            self._marg_cache[gkey] = c
        return c

    def _joint_tangent(self, gkeys: list[int]) -> np.ndarray:
        self._fresh()
        key = tuple(gkeys)
        c = self._joint_cache.get(key)
        if c is None:
            c = np.asarray(self._isam.jointMarginalCovariance(list(gkeys)).fullMatrix())
            self._joint_cache[key] = c
        return c


def plan_measurement(m: Measurement, exists, pose_of, config: EstimatorConfig):
    """(factors graph, new Values, note) for m, or None if it must wait for a node.

    `exists(gkey) -> bool` and `pose_of(gkey) -> gtsam.Pose2` give the current
    nodes and their estimates (iSAM2's in the Estimator, the initial values in
    batch). Raises MeasurementError for values GTSAM must not see.
    """
    cfg = config.factors
    new = gtsam.Values()
    note = ""
    if isinstance(m, PosePrior):
        g = to_gtsam(m.key)
        if not exists(g):
            new.insert(g, gtsam.Pose2(m.x_m, m.y_m, m.theta_rad))
        return _graph_of(build_factors(m, cfg)), new, note
    a, b = to_gtsam(m.from_key), to_gtsam(m.to_key)
    has_a, has_b = exists(a), exists(b)
    if isinstance(m, (OdometryStep, PoseCoincidence)):
        if isinstance(m, OdometryStep):
            odometry.check_step(m.beta_rad, m.dist_m, m.sigma_beta_rad, m.sigma_dist_m)
            rel = odometry.relative_pose(m.beta_rad, m.dist_m)
        else:
            rel = gtsam.Pose2(m.dx_m, m.dy_m, m.dtheta_rad)
        if not has_a and not has_b:
            return None
        if has_a and not has_b:
            new.insert(b, pose_of(a).compose(rel))
        elif has_b and not has_a:
            new.insert(a, pose_of(b).compose(rel.inverse()))
        for k in new.keys():
            if not _pose_finite(new.atPose2(k)):
                raise MeasurementError(f"initial value of {from_gtsam(k)} is not finite")
        return _graph_of(build_factors(m, cfg)), new, note
    # RelativePose / Range need both ends: no scale (or no direction) to initialise a node from
    if not (has_a and has_b):
        return None
    use_bearing = True
    if isinstance(m, RelativePose) and m.bearing_valid:
        pa, pb = pose_of(a), pose_of(b)
        gap = math.hypot(pb.x() - pa.x(), pb.y() - pa.y())
        if gap < config.min_bearing_dist_m:
            use_bearing = False
            note = (
                f"bearing not used: {m.from_key} and {m.to_key} are {gap:.3g} m apart "
                f"(< {config.min_bearing_dist_m} m); heading only"
            )
    return _graph_of(build_factors(m, cfg, use_bearing=use_bearing)), new, note


def measurement_keys_g(m: Measurement) -> list[int]:
    return [to_gtsam(k) for k in measurement_keys(m)]


def _graph_of(factors) -> gtsam.NonlinearFactorGraph:
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    return g


def _key_name(k: int) -> str:
    try:
        return str(from_gtsam(k))
    except MeasurementError:
        return str(gtsam.Symbol(k)) if gtsam.Symbol(k).chr() else str(k)
