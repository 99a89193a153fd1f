"""SE(2) in one place: angle wrapping, composition, inverse and relative poses.

A pose is ``(x_m, y_m, theta_rad)`` in the world frame, theta counter-clockwise from +x.
Functions accept any 3-sequence (tuple, list, ndarray) and return float ndarrays of shape (3,).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(a_rad: float) -> float:
    """Angle in [-pi, pi)."""
    return (float(a_rad) + math.pi) % TWO_PI - math.pi


def wrap_angles(a_rad: np.ndarray) -> np.ndarray:
    """Element-wise ``wrap_angle`` for arrays."""
    return (np.asarray(a_rad, dtype=float) + math.pi) % TWO_PI - math.pi


def angle_diff(a_rad: float, b_rad: float) -> float:
    """``a - b`` wrapped to [-pi, pi)."""
    return wrap_angle(float(a_rad) - float(b_rad))


def as_pose(p: Sequence[float]) -> np.ndarray:
    """A pose as a float array (3,), heading wrapped; refuses anything else."""
    arr = np.asarray(p, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"a pose is 3 finite numbers (x_m, y_m, theta_rad), got {p!r}")
    arr[2] = wrap_angle(arr[2])
    return arr


def compose(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """``a * b``: pose ``b`` (expressed in ``a``'s frame) taken to the world frame."""
    ax, ay, at = (float(v) for v in a)
    bx, by, bt = (float(v) for v in b)
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(at + bt)])


def inverse(a: Sequence[float]) -> np.ndarray:
    """``a^-1``."""
    ax, ay, at = (float(v) for v in a)
    c, s = math.cos(at), math.sin(at)
    return np.array([-c * ax - s * ay, s * ax - c * ay, wrap_angle(-at)])


def between(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """``a^-1 * b``: pose ``b`` in ``a``'s frame (what a relative-pose measurement sees)."""
    return compose(inverse(a), b)


def transform_points(pose: Sequence[float], points_xy: np.ndarray) -> np.ndarray:
    """Points (N, 2) from the pose's body frame to the world frame."""
    x, y, t = (float(v) for v in pose)
    c, s = math.cos(t), math.sin(t)
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    return pts @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def bearing_to(pose: Sequence[float], xy: Sequence[float]) -> float:
    """Bearing (rad, body frame) from ``pose`` to the world point ``xy``."""
    x, y, t = (float(v) for v in pose)
    return wrap_angle(math.atan2(float(xy[1]) - y, float(xy[0]) - x) - t)
