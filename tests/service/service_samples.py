"""One valid instance of every bus message (shared by the service tests)."""

from __future__ import annotations

import numpy as np

from factors import measurements as fm
from service import messages as m

HDR = dict(robot_id="r1", publisher="test-000001", seq=3, stamp_ns=1_700_000_000_123_456_789)


def gray(h: int = 48, w: int = 64, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, (h, w), dtype=np.uint8)


def sample_measurements() -> list:
    cov = np.diag([1e-4, 2e-4, 3e-5])
    return [
        fm.OdometryStep(fm.robot(0), fm.robot(1), 0.3, 0.5, 0.01, 0.02),
        fm.RelativePose(fm.robot(1), fm.target(2), 0.2, -0.1, 0.01, 0.02, 0.3, True),
        fm.Range(fm.robot(1), fm.target(2), 1.5, 0.05),
        fm.PoseCoincidence(fm.robot(4), fm.REFERENCE, 0.01, -0.02, 0.003, cov),
        fm.PosePrior(fm.REFERENCE, 0.0, 0.0, 0.0, cov),
    ]


def sample_messages() -> list[m.Message]:
    png = m.encode_image(gray(), m.ImageFormat.PNG)
    jpg = m.encode_image(gray(), m.ImageFormat.JPEG)
    cov = ((1e-4, 0, 0), (0, 2e-4, 0), (0, 0, 3e-5))
    out: list[m.Message] = [
        m.CameraImage(**HDR, camera_id="cam0", pose_index=4, command_id=7, format=m.ImageFormat.JPEG,
                      width_px=64, height_px=48, data=jpg),
        m.CameraInfo(**HDR, camera_id="cam0", width_px=640, height_px=480, fx_px=500.0, fy_px=501.0, cx_px=319.5,
                     cy_px=239.5, height_m=0.5, forward_offset_m=0.1, dist_coeffs=(0.1, -0.01, 0.0, 0.0, 0.0),
                     planar_motion=False),
        m.TargetRegistration(**HDR, target_id=2, format=m.ImageFormat.PNG, width_px=64, height_px=48, data=png),
        m.Odometry(**HDR, command_id=7, from_index=4, beta_rad=0.2, dist_m=0.4, sigma_beta_rad=0.01,
                   sigma_dist_m=0.02, blocked=True),
        m.Command(**HDR, command_id=7, kind=m.CommandKind.MOVE, beta_rad=0.2, dist_m=0.4, meas_seq=12),
        m.PoseEstimate(**HDR, key=fm.robot(4), x_m=1.0, y_m=-2.0, theta_rad=0.5, covariance=cov,
                       source_stamp_ns=99),
        m.TruthPose(**HDR, pose_index=4, x_m=1.0, y_m=2.0, theta_rad=-0.3),
        m.TargetGraphMsg(**HDR, graph={"version": 1, "nodes": [], "edges": []}, target_poses=((1, 0.5, 0.0, 0.1),
                                                                                               (2, 1.0, 1.0, 3.0)),
                         edges=((1, 2),)),
        m.NodeStatus(**HDR, node="estimator", state=m.NodeState.RUNNING, phase="search",
                     info={"targets_found": 2, "path": [1, 2]}, counters={"rejected": {"not_json": 1}}),
        m.GotoResult(**HDR, target_id=2, success=True, path=(1, 2), x_m=1.0, y_m=1.0, theta_rad=3.0, reason="reached"),
    ]
    out += [m.MeasurementMsg(**HDR, pose_index=4, measurement=x) for x in sample_measurements()]
    return out
