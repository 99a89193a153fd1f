"""One graph from a mission's log and the logs of later sessions on its map (`visnav reoptimize LOG LOG ...`)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from factors.batch import BatchSolution
from factors.measurements import REFERENCE, NodeKey, NodeKind, OdometryStep, PoseCoincidence, PosePrior, robot, target
from service.messages.codec import encode
from service.messages.types import MeasurementMsg
from service.nodes.offline import SESSION_KEY_STRIDE, LogError, reoptimize_logs, session_measurements
from service.recorder import McapRecorder

HOMING_COV = np.diag([0.01 ** 2, 0.01 ** 2, np.radians(0.5) ** 2])
ANCHOR = PosePrior(REFERENCE, 0.0, 0.0, 0.0, np.diag([1e-6, 1e-6, 1e-8]))


def _odo(a: NodeKey, b: NodeKey, beta: float, d: float) -> OdometryStep:
    return OdometryStep(a, b, beta, d, np.radians(2.0), 0.05)


def _mission() -> list:
    # the reference, then target 1 two metres ahead and target 2 two metres to its left
    return [ANCHOR, PoseCoincidence(robot(0), REFERENCE, 0.0, 0.0, 0.0, HOMING_COV),
            _odo(robot(0), robot(1), 0.0, 2.0), PoseCoincidence(robot(1), target(1), 0.0, 0.0, 0.0, HOMING_COV),
            _odo(robot(1), robot(2), np.pi / 2, 2.0), PoseCoincidence(robot(2), target(2), 0.0, 0.0, 0.0, HOMING_COV)]


def _map_priors(ms: list) -> list:
    g = BatchSolution.from_measurements(ms)[0].target_graph(None, set())
    return [ANCHOR] + [PosePrior(target(n.target_id), n.x_m, n.y_m, n.theta_rad, n.covariance) for n in g.nodes]


def _session(priors: list, drive: bool) -> list:
    # a later session: the map's priors, then (drive) homed onto target 2 and driven to target 1 again
    if not drive:
        return list(priors)
    return priors + [PoseCoincidence(robot(0), target(2), 0.0, 0.0, 0.0, HOMING_COV),
                     _odo(robot(0), robot(1), np.pi, 2.0),   # turn about, drive back to target 1
                     _odo(robot(1), robot(2), np.pi / 2, 0.0),  # and face its heading
                     PoseCoincidence(robot(2), target(1), 0.0, 0.0, 0.0, HOMING_COV)]


def _cov(ms: list, tid: int) -> np.ndarray:
    g = BatchSolution.from_measurements(ms)[0].target_graph(None, set())
    return np.asarray(g.node(tid).covariance, float)


def test_a_session_drops_the_maps_priors_and_renames_its_robot_poses_and_keyframes():
    kf = PosePrior(NodeKey(NodeKind.REFERENCE, 1), 1.0, 0.0, 0.0, np.eye(3) * 1e-4)
    out = session_measurements(_session(_map_priors(_mission()), drive=True) + [kf], session=2)
    assert not any(isinstance(m, PosePrior) and m.key.kind is NodeKind.TARGET for m in out)
    assert not any(isinstance(m, PosePrior) and m.key == REFERENCE for m in out)
    off = 2 * SESSION_KEY_STRIDE
    assert out[0].from_key == robot(off) and out[0].to_key == target(2)
    assert (out[1].from_key, out[1].to_key) == (robot(off), robot(off + 1))
    assert out[-1].key == NodeKey(NodeKind.REFERENCE, 1 + off)


def test_a_session_that_only_held_the_map_adds_nothing_to_the_joint_graph():
    mission = _mission()
    priors = _map_priors(mission)
    joint = mission + session_measurements(_session(priors, drive=False), 1)
    np.testing.assert_allclose(_cov(joint, 2), _cov(mission, 2), rtol=1e-6)
    # concatenated as they are, the map's priors would count the mission twice: half the variance
    naive = mission + _session(priors, drive=False)
    assert _cov(naive, 2)[0, 0] < 0.6 * _cov(mission, 2)[0, 0]


def test_a_sessions_drive_between_targets_tightens_their_relative_pose():
    mission = _mission()
    joint = mission + session_measurements(_session(_map_priors(mission), drive=True), 1)
    assert _cov(joint, 2)[0, 0] < 0.9 * _cov(mission, 2)[0, 0]


def _write_log(path, ms: list) -> None:
    with McapRecorder(path) as rec:
        for i, m in enumerate(ms):
            k = m.key if isinstance(m, PosePrior) else m.to_key
            msg = MeasurementMsg(stamp_ns=1_000 + i, seq=i, robot_id="r1", publisher="estimator",
                                 pose_index=k.index if k.kind is NodeKind.ROBOT else 0, measurement=m)
            rec.write_message("visnav/r1/estimator/applied", msg, encode(msg))


def test_reoptimize_joins_a_mission_log_and_a_session_log(tmp_path):
    mission = _mission()
    _write_log(tmp_path / "mission.mcap", mission)
    _write_log(tmp_path / "session.mcap", _session(_map_priors(mission), drive=True))
    r = reoptimize_logs([tmp_path / "mission.mcap", tmp_path / "session.mcap"])
    assert r.n_measurements == len(mission) + 4
    alone = reoptimize_logs([tmp_path / "mission.mcap"])
    assert r.batch.node(2).covariance[0][0] < 0.9 * alone.batch.node(2).covariance[0][0]
    np.testing.assert_allclose([r.batch.node(2).x_m, r.batch.node(2).y_m], [2.0, 2.0], atol=1e-6)


def test_a_second_mission_log_is_refused_in_one_line(tmp_path):
    _write_log(tmp_path / "a.mcap", _mission())
    _write_log(tmp_path / "b.mcap", _mission())
    with pytest.raises(LogError) as e:
        reoptimize_logs([tmp_path / "a.mcap", tmp_path / "b.mcap"])
    assert str(e.value) == (f"log {tmp_path / 'b.mcap'} is not a session on a stored map (no target priors): give "
                            "the mission's log first, then the logs of `visnav serve --map`")
    proc = subprocess.run([sys.executable, "-m", "service.cli", "reoptimize", str(tmp_path / "a.mcap"),
                           str(tmp_path / "b.mcap")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [f"visnav reoptimize: {e.value}"]
