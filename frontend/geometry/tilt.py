"""Mount tilt from data: the robot's rotation axis seen in the camera frame.

The planar model (seed slides 13-15) holds in a camera whose y axis is the
robot's rotation axis. A real camera is pitched/rolled against it; in-place
rotations reveal the axis: every relative rotation R_k between two images of
an in-place turn (in the physical camera frame) satisfies (R_k - I) a = 0 for
the axis a, and every straight move's translation direction t_k is
perpendicular to it (t_k . a = 0). Stacking those rows, a is the right
singular vector of the smallest singular value. With
`frontend.camera.tilt_rotation` (iRc = Rx(pitch) Rz(roll)) the up axis (ideal
-y) in the physical frame is a = (-sin r cos p, -cos r cos p, -sin p), hence
pitch = asin(-a_z), roll = atan2(-a_x, -a_y).

Also here: a robust pure-rotation estimate between two views (2-point Kabsch
in RANSAC, refined on all inliers), used for the in-place turns.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)


def axis_from_tilt(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """(3,) unit up axis (ideal -y) in the physical camera frame of a camera with this tilt."""
    cp, sp, cr, sr = math.cos(pitch_rad), math.sin(pitch_rad), math.cos(roll_rad), math.sin(roll_rad)
    return np.array([-sr * cp, -cr * cp, -sp])


def tilt_from_axis(axis_c: np.ndarray) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of the camera whose up axis in its own frame is `axis_c` (any length, sign)."""
    a = np.asarray(axis_c, dtype=float)
    a = a / np.linalg.norm(a)
    if a[1] > 0:
        a = -a
    return math.asin(max(-1.0, min(1.0, -a[2]))), math.atan2(-a[0], -a[1])


@dataclass(frozen=True)
class AxisEstimate:
    """Rotation axis in the camera frame (unit, up = camera -y side) and fit diagnostics."""

    axis_c: np.ndarray
    singular_values: np.ndarray
    num_rotations: int
    num_translations: int
    residual_rad: float   # RMS of the stacked constraints' angles (rotation rows scaled by 1/angle)


def estimate_axis(rotations: list[np.ndarray], translations: list[np.ndarray] = (),
                  translation_weight: float = 1.0) -> AxisEstimate:
    """Rotation axis from relative rotations (3, 3) of in-place turns and unit translations (3,) of straight moves.

    Raises:
        ValueError: no rotation with a usable angle was given.
    """
    rows = []
    angles = []
    for R in rotations:
        R = np.asarray(R, dtype=float)
        ang = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))
        if ang < math.radians(1.0):
            continue  # too small to tell an axis
        rows.append(R - np.eye(3))
        angles.append(ang)
    if not rows:
        raise ValueError("need at least one relative rotation larger than 1 degree to find the rotation axis")
    A = np.concatenate(rows, axis=0)
    nt = 0
    for t in translations:
        t = np.asarray(t, dtype=float)
        n = float(np.linalg.norm(t))
        if n > 0:
            # a rotation row block has norm ~ 2 sin(angle/2) per unit tilt error; weight translations alike
            A = np.concatenate([A, translation_weight * 2.0 * math.sin(np.median(angles) / 2.0) * (t / n)[None, :]])
            nt += 1
    _, s, vt = np.linalg.svd(A)
    a = vt[-1]
    if a[1] > 0:
        a = -a
    res = []
    for R, ang in zip(rotations, angles):
        res.append(float(np.linalg.norm((np.asarray(R) - np.eye(3)) @ a)) / (2.0 * math.sin(ang / 2.0)))
    return AxisEstimate(a, s, len(angles), nt, float(np.sqrt(np.mean(np.square(res)))) if res else math.nan)


# ------------------------------------------------------------------ pure rotation
def _kabsch_batch(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(K, m, 3) rays P, Q -> (K, 3, 3) rotations R minimising sum |Q - R P|^2."""
    H = np.einsum("kmi,kmj->kij", P, Q)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", Vt.transpose(0, 2, 1), U.transpose(0, 2, 1))))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return np.einsum("kij,kjl,kln->kin", Vt.transpose(0, 2, 1), D, U.transpose(0, 2, 1))


@dataclass(frozen=True)
class RotationFit:
    """Pure rotation x_b = R x_a between two views (physical camera frames)."""

    valid: bool
    reason: str
    R: np.ndarray
    inlier_mask: np.ndarray
    num_inliers: int
    rms_px: float


def estimate_pure_rotation(rays_a: np.ndarray, rays_b: np.ndarray, *, threshold_px: float = 1.5,
                           focal_px: float = 500.0, iterations: int = 200, seed: int = 0,
                           min_inliers: int = 15) -> RotationFit:
    """Robust rotation between (N, 3) unit rays of two views of an in-place turn (2-point RANSAC + Kabsch)."""
    n = rays_a.shape[0]
    empty = np.zeros(n, dtype=bool)
    if n < max(2, min_inliers):
        return RotationFit(False, f"too few matches ({n} < {max(2, min_inliers)})", np.eye(3), empty, 0, math.nan)
    rng = np.random.default_rng(seed)
    i = rng.integers(0, n, iterations)
    j = rng.integers(0, n - 1, iterations)
    j = j + (j >= i)
    idx = np.stack([i, j], axis=1)
    Rs = _kabsch_batch(rays_a[idx], rays_b[idx])
    pred = np.einsum("kij,nj->kni", Rs, rays_a)
    cosang = np.einsum("kni,ni->kn", pred, rays_b)
    thr = math.cos(threshold_px / focal_px)
    counts = (cosang > thr).sum(axis=1)
    best = int(np.argmax(counts))
    mask = cosang[best] > thr
    R = Rs[best]
    for _ in range(3):
        if mask.sum() < 3:
            break
        R = _kabsch_batch(rays_a[mask][None], rays_b[mask][None])[0]
        c = rays_a @ R.T
        mask = np.einsum("ni,ni->n", c, rays_b) > thr
    k = int(mask.sum())
    if k < min_inliers:
        return RotationFit(False, f"too few rotation inliers ({k} < {min_inliers})", R, mask, k, math.nan)
    ang = np.arccos(np.clip(np.einsum("ni,ni->n", rays_a[mask] @ R.T, rays_b[mask]), -1, 1)) * focal_px
    return RotationFit(True, "", R, mask, k, float(np.sqrt(np.mean(ang ** 2))))
