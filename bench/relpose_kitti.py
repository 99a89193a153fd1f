"""Real frames for the relpose bench (`--kitti DIR`): a KITTI odometry clip, ours and PoseLib on the same
SIFT matches over frame gaps `KITTI_GAPS` (see `bench/relpose.py`).

DIR holds `image_l/NNNNNN.png` (rectified greyscale, no distortion), `calib.txt` (3x4 projection
matrices, the first the left camera's: K is its left 3x3) and `poses.txt` (one 3x4 camera-to-world
[R | t] per frame, camera frame x right, y down, z forward, metres).

Planar truth of frames i -> j, the way the bench's truth reads a general pose
(`planar_essential.Rt_to_planar`, the reduction the peers' estimates go through too): with
X_w = R_i X_i + t_i, a point of camera i in camera j is X_j = R X_i + t with R = R_j^T R_i and
t = R_j^T (t_i - t_j); dtheta is the angle about the camera's y axis closest to R (the yaw change),
bearing the direction of centre j (R_i^T (t_j - t_i), in camera i) projected on the x-z plane, CCW
from forward seen from above (positive to the left, -x). The robot's floor is the camera's x-z plane;
the car's small pitch and roll are left in the data (the planar model is only approximate here).

Ours runs with the default configuration (`run_ours` as on the rendered pairs: a camera with planar
motion, no override unless `--config` sets one); the matches' keypoint-size noise scales go with it as
the product's callers give them. A failure (no answer, an ambiguous one, no bearing) counts as
`FAIL_DEG` in the medians and as wrong.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.relpose_estimators import FAIL_DEG, run_ours, run_poselib, wrap_deg, wrong_mask
from frontend import features
from frontend.geometry.planar_essential import Rt_to_planar
from visnav.errors import VisnavError

KITTI_GAPS = (1, 2, 3, 5, 8)


class KittiError(VisnavError, ValueError):
    """A directory that is not a KITTI clip as this bench reads it."""


@dataclass(frozen=True)
class KittiClip:
    """Frames of one clip: K (3, 3) of the left camera, camera-to-world poses (N, 3, 4), image paths."""

    K: np.ndarray
    poses_c2w: np.ndarray
    images: tuple[Path, ...]
    width_px: int
    height_px: int


def load_clip(directory: str | Path) -> KittiClip:
    """Read calib.txt, poses.txt and image_l/*.png of a KITTI clip; KittiError when something is missing."""
    d = Path(directory)
    calib, poses_p, img_dir = d / "calib.txt", d / "poses.txt", d / "image_l"
    for p in (calib, poses_p, img_dir):
        if not p.exists():
            raise KittiError(f"{d}: no {p.name} (expected a KITTI clip: calib.txt, poses.txt, image_l/)")
    rows = [ln.split() for ln in calib.read_text().splitlines() if ln.strip()]
    vals = [float(v) for v in rows[0] if not v.endswith(":")]
    if len(vals) != 12:
        raise KittiError(f"{calib}: first line has {len(vals)} numbers, expected a 3x4 projection matrix (12)")
    K = np.array(vals, dtype=float).reshape(3, 4)[:, :3]
    poses = np.loadtxt(poses_p, dtype=float, ndmin=2)
    if poses.shape[1] != 12:
        raise KittiError(f"{poses_p}: {poses.shape[1]} numbers per line, expected 12 (a 3x4 [R | t])")
    images = tuple(sorted(img_dir.glob("*.png")))
    if len(images) != poses.shape[0]:
        raise KittiError(f"{d}: {len(images)} images but {poses.shape[0]} poses")
    first = cv2.imread(str(images[0]), cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise KittiError(f"{images[0]}: not a readable image")
    return KittiClip(K=K, poses_c2w=poses.reshape(-1, 3, 4), images=images, width_px=int(first.shape[1]),
                     height_px=int(first.shape[0]))


def planar_truth(pose_i: np.ndarray, pose_j: np.ndarray) -> tuple[float, float]:
    """(bearing_rad, dtheta_rad) of frame j seen from frame i, from their (3, 4) camera-to-world poses."""
    Ri, ti, Rj, tj = pose_i[:, :3], pose_i[:, 3], pose_j[:, :3], pose_j[:, 3]
    return Rt_to_planar(Rj.T @ Ri, Rj.T @ (ti - tj))


def pixels_to_rays(K: np.ndarray, px: np.ndarray) -> np.ndarray:
    """(N, 2) rectified pixels -> (N, 3) unit rays of the camera frame."""
    h = np.column_stack([px, np.ones(px.shape[0])]) @ np.linalg.inv(K).T
    return h / np.linalg.norm(h, axis=1, keepdims=True)


def run_kitti(directory: str | Path, gaps: tuple[int, ...] = KITTI_GAPS) -> dict:
    """Score ours and PoseLib on every pair (i, i + gap) of the clip; the `kitti_*` summary keys."""
    clip = load_clip(directory)
    K, f = clip.K, 0.5 * float(clip.K[0, 0] + clip.K[1, 1])
    cam = {"model": "PINHOLE", "width": clip.width_px, "height": clip.height_px,
           "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
    feats = [features.extract(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in clip.images]
    err = {"ours": [], "poselib": []}
    ms = {"ours": [], "poselib": []}
    models, sigmas, fails = [], [], 0
    n = len(clip.images)
    for gap in gaps:
        for i in range(n - gap):
            j = i + gap
            bt, dt = planar_truth(clip.poses_c2w[i], clip.poses_c2w[j])
            fa, fb = feats[i], feats[j]
            m = features.match(fa, fb)
            pa, pb = m.points(fa, fb)
            ra, rb = pixels_to_rays(K, pa), pixels_to_rays(K, pb)
            t0 = time.perf_counter()
            b, d, r = run_ours(ra, rb, f, "2pt", scale=m.noise_scale(fa, fb))
            ms["ours"].append((time.perf_counter() - t0) * 1e3)
            if not (math.isfinite(b) and math.isfinite(d)):
                fails += 1
            err["ours"].append((wrap_deg(b - bt) if math.isfinite(b) else FAIL_DEG,
                                wrap_deg(d - dt) if math.isfinite(d) else FAIL_DEG))
            models.append(str(r.model))
            sigmas.append((math.degrees(r.sigma_bearing_rad), math.degrees(r.sigma_dtheta_rad)))
            t0 = time.perf_counter()
            o = run_poselib(pa, pb, cam, {})
            ms["poselib"].append((time.perf_counter() - t0) * 1e3)
            err["poselib"].append((FAIL_DEG, FAIL_DEG) if o is None else (wrap_deg(o[0] - bt), wrap_deg(o[1] - dt)))
    out: dict = {"kitti_dir": str(directory), "kitti_pairs": len(models), "kitti_gaps": list(gaps),
                 "kitti_focal_px": f}
    for name in ("ours", "poselib"):
        e = np.array(err[name])
        out[f"kitti_{name}_rot_err_deg"] = float(np.median(e[:, 1]))
        out[f"kitti_{name}_dir_err_deg"] = float(np.median(e[:, 0]))
        out[f"kitti_{name}_rot_err_p90_deg"] = float(np.percentile(e[:, 1], 90))
        out[f"kitti_{name}_dir_err_p90_deg"] = float(np.percentile(e[:, 0], 90))
        out[f"kitti_{name}_ms"] = float(np.median(ms[name]))
        out[f"kitti_{name}_wrong_rate"] = float(np.mean(wrong_mask(e)))
    out["kitti_ours_fail"] = fails
    out["kitti_ours_general_rate"] = float(np.mean([m == "general" for m in models]))
    s = np.array(sigmas)
    out["kitti_ours_sigma_dir_deg_median"] = float(np.nanmedian(s[:, 0]))
    out["kitti_ours_sigma_rot_deg_median"] = float(np.nanmedian(s[:, 1]))
    out["kitti_ours_over_poselib_ms"] = out["kitti_ours_ms"] / out["kitti_poselib_ms"]
    return out


def print_kitti(s: dict) -> None:
    """The KITTI table and the targets (errors <= 1.1x PoseLib's, time <= 0.25x, <= 1 failure, wrong rate)."""
    print(f"\nKITTI {s['kitti_dir']}: {s['kitti_pairs']} pairs, gaps {s['kitti_gaps']} "
          f"(f {s['kitti_focal_px']:.1f} px)")
    print(f"{'estimator':10s} {'rot med':>8s} {'rot p90':>8s} {'dir med':>8s} {'dir p90':>8s} {'ms':>7s} {'wrong':>6s}")
    for name in ("ours", "poselib"):
        k = f"kitti_{name}"
        print(f"{name:10s} {s[k + '_rot_err_deg']:8.3f} {s[k + '_rot_err_p90_deg']:8.3f} {s[k + '_dir_err_deg']:8.3f} "
              f"{s[k + '_dir_err_p90_deg']:8.3f} {s[k + '_ms']:7.2f} {s[k + '_wrong_rate']:6.3f}")
    print(f"ours/poselib: rot {s['kitti_ours_rot_err_deg'] / s['kitti_poselib_rot_err_deg']:.2f}x, dir "
          f"{s['kitti_ours_dir_err_deg'] / s['kitti_poselib_dir_err_deg']:.2f}x (target <= 1.1), time "
          f"{s['kitti_ours_over_poselib_ms']:.3f}x (target <= 0.25); failures {s['kitti_ours_fail']} (target <= 1); "
          f"general model on {100 * s['kitti_ours_general_rate']:.1f} % of the pairs")
