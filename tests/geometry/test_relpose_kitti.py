"""The KITTI reader of the relpose bench: the planar truth of two camera-to-world poses, and clear errors."""

import math

import numpy as np
import pytest

from bench.relpose_kitti import KittiError, load_clip, planar_truth
from frontend.geometry.planar_essential import planar_pose_to_Rt


@pytest.mark.parametrize("b, d", [(0.3, 0.1), (-1.2, 0.4), (2.8, -0.6)])
def test_planar_truth_round_trip(b, d):
    """Frame j placed at the planar pose (b, d) from frame i (any i): planar_truth gives (b, d) back."""
    R, t = planar_pose_to_Rt(b, d)  # X_j = R X_i + t
    Ri = np.array([[math.cos(0.7), 0, math.sin(0.7)], [0, 1, 0], [-math.sin(0.7), 0, math.cos(0.7)]])
    ti = np.array([3.0, 0.2, -5.0])
    # camera-to-world: X_w = R_i X_i + t_i and X_i = R^T (X_j - t), so R_j = R_i R^T, t_j = t_i - R_i R^T t
    pose_i = np.column_stack([Ri, ti])
    pose_j = np.column_stack([Ri @ R.T, ti - Ri @ R.T @ t])
    bt, dt = planar_truth(pose_i, pose_j)
    assert abs(math.remainder(bt - b, 2 * math.pi)) < 1e-9
    assert abs(math.remainder(dt - d, 2 * math.pi)) < 1e-9


def test_forward_motion_is_bearing_zero():
    pose_i = np.column_stack([np.eye(3), np.zeros(3)])
    pose_j = np.column_stack([np.eye(3), [0.0, 0.0, 1.2]])  # 1.2 m along z (forward)
    assert planar_truth(pose_i, pose_j) == pytest.approx((0.0, 0.0), abs=1e-12)
    pose_left = np.column_stack([np.eye(3), [-1.0, 0.0, 0.0]])  # -x is left: CCW from forward
    assert planar_truth(pose_i, pose_left)[0] == pytest.approx(math.pi / 2)


def test_missing_files_are_named(tmp_path):
    with pytest.raises(KittiError, match="no calib.txt"):
        load_clip(tmp_path)
    (tmp_path / "calib.txt").write_text("P0: 1 0 0\n")
    (tmp_path / "poses.txt").write_text("")
    (tmp_path / "image_l").mkdir()
    with pytest.raises(KittiError, match="expected a 3x4 projection matrix"):
        load_clip(tmp_path)
