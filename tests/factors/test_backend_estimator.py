"""Estimator: initialisation, deferral, refusal messages, failure recovery, agreement with EKF and batch."""

import logging

import gtsam
import numpy as np
import pytest

from factors.batch import BatchSolution
from factors.ekf import EkfConfig, RevisitMode, ThesisEKF
from factors.estimator import AddStatus, Estimator, UpdateFailed
from factors.factor_builder import FactorConfig, heading_factor
from factors.keys import to_gtsam
from factors.measurements import (
    REFERENCE,
    MeasurementError,
    OdometryStep,
    PoseCoincidence,
    PosePrior,
    Range,
    RelativePose,
    robot,
    target,
)
from factors.simulate import simulate_mission
from visnav.se2 import wrap_angle

POSE_ATOL = 1e-9
COV_RTOL = 1e-6
COV_ATOL = 1e-12
BATCH_ATOL_M = 0.01  # iSAM2 vs batch LM on a simulated mission, target position
SMALL_COV = np.diag([1e-4, 1e-4, 1e-5])


def chain(n: int):
    ms = [PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, SMALL_COV)]
    rng = np.random.default_rng(1)
    for k in range(n):
        ms.append(OdometryStep(robot(k), robot(k + 1), rng.uniform(-1, 1), rng.uniform(0.2, 1.0), 0.02, 0.03))
    return ms


def test_ekf_and_isam2_agree_on_a_chain_without_loop_closures():
    est, ekf = Estimator(), ThesisEKF()
    for m in chain(30):
        assert est.add(m).ok
        assert ekf.add(m).ok
    a, b = est.relative(REFERENCE, robot(30)), ekf.relative(REFERENCE, robot(30))
    np.testing.assert_allclose(a.pose_xyt, b.pose_xyt, atol=POSE_ATOL)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=COV_RTOL, atol=COV_ATOL)


def test_target_is_initialised_by_coincidence_and_waiting_measurements_are_released():
    est = Estimator()
    for m in chain(5):
        est.add(m)
    rp = RelativePose(robot(2), target(4), 0.1, 0.2, 0.02, 0.01)
    r = est.add(rp)
    assert r.status is AddStatus.DEFERRED and "t4" in r.reason
    assert est.deferred_measurements() == (rp,)
    res = est.add(PoseCoincidence(robot(5), target(4), 0.1, 0.0, 0.05, SMALL_COV))
    assert res.ok and res.new_nodes == (target(4),)
    assert [x.measurement for x in res.released] == [rp] and res.released[0].ok
    assert est.deferred_measurements() == ()
    x5 = gtsam.Pose2(*est.pose(robot(5))[0])
    expected = x5.compose(gtsam.Pose2(0.1, 0.0, 0.05))
    got = est.target_relative(4).pose_xyt
    np.testing.assert_allclose(got[:2], [expected.x(), expected.y()], atol=0.05)
    assert est.targets() == [4]
    assert rp in est.accepted_measurements()


def test_bad_measurements_are_refused_with_what_was_wrong():
    with pytest.raises(MeasurementError, match="finite"):
        OdometryStep(robot(0), robot(1), float("nan"), 1.0, 0.1, 0.1)
    with pytest.raises(MeasurementError, match="sigma_dist_m must be > 0"):
        OdometryStep(robot(0), robot(1), 0.1, 1.0, 0.1, 0.0)
    with pytest.raises(MeasurementError, match="not positive definite"):
        PoseCoincidence(robot(0), target(1), 0, 0, 0, np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(MeasurementError, match="non-finite"):
        PosePrior(robot(0), 0, 0, 0, np.diag([1.0, np.inf, 1.0]))
    with pytest.raises(MeasurementError, match="two different nodes"):
        Range(robot(1), robot(1), 1.0, 0.1)
    r = Estimator().add("x1->x2")  # not a measurement at all
    assert r.status is AddStatus.REJECTED and "not a measurement" in r.reason


def test_failing_update_is_survived_and_later_measurements_accepted(caplog):
    est = Estimator()
    for m in chain(5):
        est.add(m)
    before = est.pose(robot(5))[0]
    # a new node constrained only in heading: indeterminate system inside iSAM2
    g = gtsam.NonlinearFactorGraph()
    g.add(heading_factor(to_gtsam(robot(5)), to_gtsam(robot(6)), 0.1, 0.01, FactorConfig()))
    v = gtsam.Values()
    v.insert(to_gtsam(robot(6)), gtsam.Pose2())
    with caplog.at_level(logging.WARNING, logger="factors.estimator"):
        with pytest.raises(UpdateFailed, match="Indeterminate"):
            est.add_factors(g, v)
    # two rebuilds: a fresh solver with the factor (indeterminate again), then one without it
    assert "rebuilt" in caplog.text and est.rebuilds == 2
    assert not est.has(robot(6))
    np.testing.assert_allclose(est.pose(robot(5))[0], before, atol=1e-6)
    r = est.add(OdometryStep(robot(5), robot(6), 0.1, 0.5, 0.02, 0.03))
    assert r.ok and est.has(robot(6))


class _Exploding:
    """Stands in for iSAM2 for one update, as a NaN-producing solver would."""

    def __init__(self, real):
        self.real = real

    def update(self, *args):
        raise RuntimeError("simulated failure inside ISAM2::update")

    def __getattr__(self, name):
        return getattr(self.real, name)


def test_a_failing_incremental_update_is_accepted_on_a_fresh_solver(caplog):
    est = Estimator()
    for m in chain(5):
        est.add(m)
    before = est.pose(robot(5))[0]
    est._isam = _Exploding(est._isam)
    step = OdometryStep(robot(5), robot(6), 0.1, 0.5, 0.02, 0.03)
    with caplog.at_level(logging.WARNING, logger="factors.estimator"):
        r = est.add(step)
    assert r.ok and "accepted on a solver rebuilt with it" in caplog.text and est.rebuilds == 1
    assert step in est.accepted_measurements() and est.has(robot(6))
    np.testing.assert_allclose(est.pose(robot(5))[0], before, atol=1e-6)
    assert est.pose(robot(6))[1].shape == (3, 3)
    assert est.add(OdometryStep(robot(6), robot(7), 0.0, 0.4, 0.02, 0.03)).ok  # the fresh solver goes on


def test_add_rejects_a_measurement_no_solver_takes(monkeypatch):
    est = Estimator()
    for m in chain(5):
        est.add(m)
    est._isam = _Exploding(est._isam)
    monkeypatch.setattr(Estimator, "_rebuild_with", lambda self, *a: None)  # the fresh solver refuses it too
    step = OdometryStep(robot(5), robot(6), 0.1, 0.5, 0.02, 0.03)
    r = est.add(step)
    monkeypatch.undo()
    assert r.status is AddStatus.REJECTED and "simulated failure" in r.reason
    assert step not in est.accepted_measurements() and not est.has(robot(6))
    assert est.add(step).ok  # the rebuilt solver takes it
    assert est.pose(robot(6))[1].shape == (3, 3)


def test_isam2_matches_batch_and_beats_thesis_ekf_on_a_mission():
    sim = simulate_mission(3)
    est = Estimator()
    for m in sim.measurements:
        assert est.add(m).status is not AddStatus.REJECTED
    assert est.deferred_measurements() == ()
    batch = BatchSolution.from_estimator(est)
    replay, results = BatchSolution.from_measurements(sim.measurements)
    ekf = ThesisEKF(EkfConfig(revisit=RevisitMode.RELOCALIZE))
    for m in sim.measurements:
        ekf.add(m)
    assert est.targets() == batch.targets() == replay.targets() == ekf.targets() == sorted(range(4))
    for tid in est.targets():
        a, b, c = (s.target_relative(tid).pose_xyt for s in (est, batch, replay))
        np.testing.assert_allclose(a[:2], b[:2], atol=BATCH_ATOL_M)
        np.testing.assert_allclose(b, c, atol=1e-6)
    assert all(r.status is not AddStatus.REJECTED for r in results)

    def err(s):
        e = [s.target_relative(t).pose_xyt - sim.target_truth(t) for t in s.targets()]
        return float(np.sqrt(np.mean([x[0] ** 2 + x[1] ** 2 for x in e])))

    assert err(est) < err(ekf)


def test_target_graph_from_estimator_marks_failed_pairs():
    sim = simulate_mission(5)
    est = Estimator()
    for m in sim.measurements:
        est.add(m)
    g = est.target_graph(connected_pairs=set(sim.connected_pairs), failed_pairs=set(sim.failed_pairs))
    assert {n.target_id for n in g.nodes} == set(range(4))
    for i, j in sim.connected_pairs:
        e = g.edge(i, j)
        rel = est.relative(target(i), target(j))
        assert e.ok and abs(e.dist_m - np.hypot(*rel.pose_xyt[:2])) < 1e-9
        assert abs(wrap_angle(e.angle1_rad + e.angle2_rad - rel.pose_xyt[2])) < 1e-9
    for i, j in sim.failed_pairs:
        assert not g.edge(i, j).ok and g.edge(i, j).cost == float("inf")


def test_ekf_observations_I_and_II_shrink_the_target_uncertainty():
    rng = np.random.default_rng(4)
    ekf = ThesisEKF()
    ekf.add(PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, SMALL_COV))
    k = 0
    for _ in range(5):
        ekf.add(OdometryStep(robot(k), robot(k + 1), rng.uniform(-0.3, 0.3), 0.6, 0.03, 0.03))
        k += 1
    pose_J = gtsam.Pose2(*ekf.pose(robot(k))[0])
    r = ekf.add(RelativePose(robot(k), target(0), 0.0, 0.0, 0.01, 0.01))
    assert r.ok and "image J" in r.reason
    for _ in range(2):
        ekf.add(OdometryStep(robot(k), robot(k + 1), 0.0, 0.5, 0.03, 0.03))
        k += 1
    r = ekf.add(PoseCoincidence(robot(k), target(0), 0.0, 0.0, 0.0, SMALL_COV))
    assert r.ok and "observation I" in r.reason
    # observation I pulls the target towards the measured bearing/heading from J (both 0 here)
    rel = pose_J.between(gtsam.Pose2(*ekf.target_relative(0).pose_xyt))
    assert abs(rel.theta()) < 0.02 and abs(np.arctan2(rel.y(), rel.x())) < 0.02
    before = np.trace(ekf.target_relative(0).covariance)
    for _ in range(3):
        ekf.add(OdometryStep(robot(k), robot(k + 1), 0.5, 0.7, 0.03, 0.03))
        k += 1
    x_est = gtsam.Pose2(*ekf.pose(robot(k))[0])
    back = x_est.inverse()  # pretend the robot is exactly back at R: residual = what the EKF predicts
    r = ekf.add(PoseCoincidence(robot(k), REFERENCE, back.x(), back.y(), back.theta(), SMALL_COV))
    assert r.ok and "observation II" in r.reason
    assert np.trace(ekf.target_relative(0).covariance) < 0.8 * before
