"""bench.truth_audit: measurements evaluated at the simulator's truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.truth_audit import _error, _read, world_of
from factors.measurements import OdometryStep, PoseCoincidence, RelativePose, robot, target
from service import messages as msg
from service.messages.measurement_wire import measurement_from_dict
from service.recorder import McapRecorder

A = (1.0, 2.0, math.radians(30.0))
B = (2.0, 2.5, math.radians(75.0))
X1, X2, T3 = robot(1), robot(2), target(3)


def _body(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return c * dx + s * dy, -s * dx + c * dy, b[2] - a[2]


def test_exact_measurements_have_zero_error_and_an_offset_its_own_chi_square():
    x, y, th = _body(A, B)
    cov = np.diag([0.01 ** 2, 0.02 ** 2, 0.005 ** 2])
    kind, e, c = _error(PoseCoincidence(X1, T3, x, y, th, cov.tolist()), A, B)
    assert kind == "coincidence->t" and np.allclose(e, 0.0, atol=1e-12)
    _, e, c = _error(PoseCoincidence(X1, T3, x + 0.03, y, th, cov.tolist()), A, B)
    assert math.isclose(float(e @ np.linalg.solve(c, e)), 9.0, rel_tol=1e-9)  # 3 sigmas in x
    _, e, _ = _error(OdometryStep(X1, X2, B[2] - A[2], math.hypot(x, y), 0.01, 0.01), A, B)
    assert np.allclose(e, 0.0, atol=1e-12)
    kind, e, _ = _error(RelativePose(X1, X2, math.atan2(y, x), th, 0.01, 0.01), A, B)
    assert kind == "relpose->x" and np.allclose(e, 0.0, atol=1e-12)
    kind, e, _ = _error(RelativePose(X1, X2, 0.0, th + 0.02, 0.01, 0.01, bearing_valid=False), A, B)
    assert kind == "relpose-rotation->x" and np.allclose(e, [-0.02])


def test_logged_measurements_are_read_as_the_wire_decodes_them():
    m = measurement_from_dict({"type": "relpose", "from_key": "x1", "to_key": "x2", "bearing_rad": 0.1,
                               "dtheta_rad": 0.2, "sigma_bearing_rad": 0.01, "sigma_dtheta_rad": 0.02,
                               "correlation": 0.5, "bearing_valid": True})
    _, _, c = _error(m, A, B)
    assert np.allclose(c, [[1e-4, 0.5 * 0.01 * 0.02], [0.5 * 0.01 * 0.02, 4e-4]])


def test_the_world_comes_from_the_flag_or_the_missions_bench_directory():
    assert world_of(Path("/w/three_rooms-s1-realistic/run"), None) == "three_rooms"
    assert world_of(Path("/w/anything/run"), "small") == "small"
    with pytest.raises(ValueError, match=r"no --world given and 'anything' is not a bench.missions run"):
        world_of(Path("/w/anything/run"), None)


def test_a_truncated_log_is_audited_from_its_complete_chunks(tmp_path):
    hdr = dict(robot_id="r1", publisher="driver-1", seq=0, stamp_ns=1)
    rec = McapRecorder(tmp_path / "run.mcap", chunk_size_bytes=4096)  # many chunks
    for i in range(200):
        t = msg.TruthPose(**hdr, pose_index=i, x_m=0.01 * i, y_m=0.0, theta_rad=0.0)
        rec.write_message("visnav/r1/truth/pose", t, msg.encode(t))
        o = msg.Odometry(**hdr, command_id=i, from_index=i, beta_rad=0.0, dist_m=0.01, sigma_beta_rad=0.01,
                         sigma_dist_m=0.01, blocked=False)
        rec.write_message("visnav/r1/odometry", o, msg.encode(o))
    rec.close()
    data = (tmp_path / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])  # a run killed, or still being written: no footer, no summary
    truth, meas = _read(cut)
    assert 0 < len(truth) < 200 and truth[1] == (0.01, 0.0, 0.0)
    assert meas and all(isinstance(m, OdometryStep) for _, m in meas)
