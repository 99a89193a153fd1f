"""The estimators the relpose bench compares (ours, OpenCV, PoseLib) on the same rays, and the
per-pair scoring against the truth (see `bench/relpose.py`)."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import poselib

from frontend.geometry.crlb import normalised_error_sq, planar_crlb
from frontend.geometry.planar_essential import Rt_to_planar, normalise_rays, sampson_residuals
from frontend.geometry.relpose import RelPoseConfig, estimate_planar_relative_pose

OUTLIER_RATES = (0.0, 0.3, 0.6)
FAIL_DEG = 180.0
TRUE_INLIER_PX = 2.0
MIN_TRUE_INLIERS = 30
OURS_OVERRIDES: dict = {}  # --config: RelPoseConfig fields of "ours"
ESTIMATORS = ("ours", "ours_guess", "ours_unweighted", "ours_3pt", "opencv_magsac", "opencv_prosac", "poselib",
              "poselib_min100")


def wrap_deg(a: float) -> float:
    return abs(math.degrees(math.remainder(a, 2 * math.pi)))


# ------------------------------------------------------------------ estimators
OVERCONFIDENT_SIGMAS = 5.0
"""a valid answer whose error exceeds this many of its own sigmas claims a confidence it does not have."""
WRONG_DIR_DEG, WRONG_ROT_DEG = 5.0, 1.0
"""a wrong answer: direction off by more than 5 deg or rotation by more than 1 deg (or no answer)."""


def wrong_mask(err_deg, direction_scored=None) -> np.ndarray:
    """(N,) wrong answers of (N, 2) (direction, rotation) errors in degrees: direction > WRONG_DIR_DEG (where
    `direction_scored`, default everywhere) or rotation > WRONG_ROT_DEG; a failure carries FAIL_DEG, so it is wrong."""
    e = np.asarray(err_deg, dtype=float).reshape(-1, 2)
    d = e[:, 0] > WRONG_DIR_DEG
    if direction_scored is not None:
        d &= np.asarray(direction_scored, dtype=bool)
    return d | (e[:, 1] > WRONG_ROT_DEG)


def sigma_multiple(res, dir_err_deg: float, rot_err_deg: float) -> float:
    """The larger of |error| / claimed sigma in rotation and (when the answer has a bearing) direction."""
    z = abs(rot_err_deg) / max(math.degrees(res.sigma_dtheta_rad), 1e-12)
    if res.bearing_valid:
        z = max(z, abs(dir_err_deg) / max(math.degrees(res.sigma_bearing_rad), 1e-12))
    return z


def overconfident(res, dir_err_deg: float, rot_err_deg: float) -> bool:
    """A valid answer off by more than OVERCONFIDENT_SIGMAS of its own claimed sigmas (rotation or direction)."""
    return sigma_multiple(res, dir_err_deg, rot_err_deg) > OVERCONFIDENT_SIGMAS


def run_ours(ra, rb, f, solver, overrides=None, scale=None, planar_motion=True):
    """Ours on the rays; `planar_motion` is the camera's (`PinholeCamera.planar_motion`, from its calibration)."""
    kw = dict(OURS_OVERRIDES if overrides is None else overrides)
    kw.setdefault("planar_motion", planar_motion)
    r = estimate_planar_relative_pose(ra, rb, noise_scale=scale, config=RelPoseConfig(solver=solver, focal_px=f, **kw))
    if not r.valid:
        return math.nan, math.nan, r
    return (r.bearing_rad if r.bearing_valid else math.nan), r.dtheta_rad, r


def guess_of(out):
    """Our best single guess: the valid result, or the first alternative of an 'ambiguous' one."""
    b, d, r = out
    if r.ambiguous:
        return r.alternatives[0].bearing_rad, r.alternatives[0].dtheta_rad, r
    return out


def virtual_px(rays, K):
    x = normalise_rays(rays)
    return x * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]


def run_opencv(pa, pb, K, method):
    try:
        E, mask = cv2.findEssentialMat(pa, pb, K, method=method, prob=0.999, threshold=1.0)
    except cv2.error:
        return None
    if E is None or E.shape[0] < 3:
        return None
    E = E[:3]
    try:
        _, R, t, _ = cv2.recoverPose(E, pa, pb, K, mask=mask)
    except cv2.error:
        return None
    b, d = Rt_to_planar(R, t.ravel())
    return b, d, None


def poselib_camera(K) -> dict:
    """PoseLib's camera dict of the 640x480 level virtual camera with intrinsics K."""
    return {"model": "PINHOLE", "width": 640, "height": 480, "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}


def run_poselib(pa, pb, cam, opts):
    pose, info = poselib.estimate_relative_pose(pa, pb, cam, cam, opts, {})
    R, t = np.asarray(pose.R), np.asarray(pose.t)
    if info.get("num_inliers", 0) < 5 or np.linalg.norm(t) < 1e-12:
        return None
    b, d = Rt_to_planar(R, t)
    return b, d, None


def evaluate(ra, rb, scale, K, f, truth, timings, errors, crlb_d2, extra, tag="", planar_motion=True):
    pa, pb = virtual_px(ra, K), virtual_px(rb, K)
    cam = poselib_camera(K)
    calls = {
        "ours": lambda: run_ours(ra, rb, f, "2pt", scale=scale, planar_motion=planar_motion),
        "ours_unweighted": lambda: run_ours(ra, rb, f, "2pt", planar_motion=planar_motion),
        "ours_3pt": lambda: run_ours(ra, rb, f, "3pt", scale=scale, planar_motion=planar_motion),
        "opencv_magsac": lambda: run_opencv(pa, pb, K, cv2.USAC_MAGSAC),
        "opencv_prosac": lambda: run_opencv(pa, pb, K, cv2.USAC_PROSAC),
        "poselib": lambda: run_poselib(pa, pb, cam, {}),
        "poselib_min100": lambda: run_poselib(pa, pb, cam, {"min_iterations": 100}),
    }
    bt, dt = truth
    # CRLB from the true inliers
    xa, xb = normalise_rays(ra), normalise_rays(rb)
    rt = sampson_residuals(np.array([[bt, dt]]), xa, xb)[0] * f
    tin = np.abs(rt) < TRUE_INLIER_PX
    sigma_px = max(float(np.sqrt(np.mean(rt[tin] ** 2))), 0.05) if tin.sum() >= 5 else math.nan
    C = planar_crlb(bt, dt, ra[tin], rb[tin], sigma_px, f) if tin.sum() >= 5 else None
    extra.setdefault(tag + "crlb_rot_deg", []).append(math.degrees(math.sqrt(C[1, 1])) if C is not None else math.nan)
    extra.setdefault(tag + "crlb_dir_deg", []).append(math.degrees(math.sqrt(C[0, 0])) if C is not None else math.nan)
    extra.setdefault(tag + "noise_px", []).append(sigma_px)
    last_ours = None
    for name in ESTIMATORS:
        t0 = time.perf_counter()
        c0 = time.process_time()
        try:
            if name == "ours_guess":
                out = guess_of(last_ours)
            else:
                out = calls[name]()
        except Exception as exc:  # noqa: BLE001 - a peer crashing is a failure of that peer
            out = None
            extra.setdefault(tag + "exceptions", []).append(f"{name}: {exc}")
        dt_ms = (time.perf_counter() - t0) * 1e3
        cpu_ms = (time.process_time() - c0) * 1e3
        if name == "ours":
            last_ours, ours_ms, ours_cpu = out, dt_ms, cpu_ms
        timings.setdefault(tag + name, []).append(ours_ms if name == "ours_guess" else dt_ms)
        timings.setdefault(tag + name + "_cpu", []).append(ours_cpu if name == "ours_guess" else cpu_ms)
        if out is not None and out[2] is not None and name == "ours" and out[2].diagnostics.get("plane_events"):
            extra.setdefault(tag + "plane_events", []).append((out[2].diagnostics["plane_events"], truth))
        if out is not None and out[2] is not None and name in ("ours", "ours_3pt"):
            extra.setdefault(tag + name + "_reasons", []).append(out[2].reason.split(" (")[0][:60])
            extra.setdefault(tag + name + "_general", []).append(out[2].model == "general")
        if out is not None and not math.isfinite(out[1]):
            out = None
        if out is None:
            eb, ed = FAIL_DEG, FAIL_DEG
        else:
            b, d, res = out
            ed = wrap_deg(d - dt)
            eb = FAIL_DEG if not math.isfinite(b) else wrap_deg(b - bt)
            if C is not None and math.isfinite(b):
                crlb_d2.setdefault(tag + name, []).append(normalised_error_sq(np.array([b - bt, d - dt]), C))
            if name == "ours" and res is not None and res.valid:
                extra.setdefault(tag + "ours_overconfident", []).append(overconfident(res, eb, ed))
        errors.setdefault(tag + name, []).append((eb, ed))
