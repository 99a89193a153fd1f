"""Measurements of homing: relative-pose hypotheses, the triplet distance (slides 16-18) and the
planar resection of an image against the target map."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from frontend.camera import PinholeCamera, tilt_rotation
from frontend.features import Features, Matches, match
from frontend.geometry.relpose import RelativePoseEstimate
from frontend.homing_types import HomingConfig, MapLocalization
from frontend.target_match import relpose_between
from frontend.triplet import TripletDistance, chain_triples, distance_from_triplet, yaw_cam
from visnav import se2
from visnav.se2 import wrap_angle


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    return tuple(float(v) for v in se2.compose(a, b))


def _inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    return tuple(float(v) for v in se2.inverse(a))


def camera_to_robot(t_cam: tuple[float, float, float], forward_offset_m: float) -> tuple[float, float, float]:
    """Relative pose between camera centres -> between robot centres (both in the 'from' body frame)."""
    off = (forward_offset_m, 0.0, 0.0)
    return _compose(_compose(off, t_cam), _inverse(off))


def pose_hypotheses(rel: RelativePoseEstimate) -> list[tuple[float, float]]:
    """(bearing_rad, dtheta_rad) candidates of a relative pose estimate, best first.

    A valid estimate gives one; an ambiguous single-plane answer (invalid, with `alternatives`) gives
    both planar solutions; otherwise none.
    """
    if rel.valid:
        return [(float(rel.bearing_rad), float(rel.dtheta_rad))]
    return [(float(a.bearing_rad), float(a.dtheta_rad)) for a in rel.alternatives]


@dataclass(frozen=True)
class TripletMeasurement:
    """The triplet distance with the hypothesis it chose and the triples' target features.

    `distance.dist_m` is always the remaining distance from camera b and
    `distance.t_in_b` camera t's pose in b's frame. The per-point data
    (`distance.points_a_m`, `used`, `per_point_m`) are in the frame of `base`
    ("a": the image before the step, or "b": after it, when the b->t pose explained
    the triples better); `base_bearing_rad` / `base_dist_m` / `distance.rot_at_rad`
    give camera t relative to that base. `target_idx[k]` is the target-image feature
    of row k.
    """

    distance: TripletDistance
    base: str
    base_bearing_rad: float
    base_dtheta_rad: float
    base_dist_m: float
    target_idx: np.ndarray


def _rot2(v: tuple[float, float], th: float) -> tuple[float, float]:
    c, s = math.cos(th), math.sin(th)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1])


def measure_triplet(camera: PinholeCamera, fa: Features, fb: Features, ft: Features,
                    step_b_in_a_m: tuple[float, float], m_at: Matches | None = None,
                    rel_at: RelativePoseEstimate | None = None,
                    config: HomingConfig | None = None) -> TripletMeasurement:
    """Images a, b (after the known step) and target t -> remaining distance (slides 16-18).

    Matches a-b and b-t, estimates the relative poses, chains the geometric inliers
    into triples and runs `distance_from_triplet` for every hypothesis of where t
    lies: from a (each a->t hypothesis: two when the scene is one plane) and, with
    the roles of a and b swapped, from b (each b->t hypothesis). The slide-18 error
    expression picks the hypothesis that explains all three views best, so one
    wrong two-view estimate does not decide the distance.

    Args:
        step_b_in_a_m: (dx, dy) of camera b's centre in a's body-aligned frame (odometry).
        m_at, rel_at: the a->t matches and relative pose if already computed.
    """
    cfg = config or HomingConfig()
    kw = dict(ratio=cfg.ratio, config=cfg.relpose_config)
    if rel_at is None or m_at is None:
        m_at, rel_at = relpose_between(camera, fa, ft, **kw)
    hyps_at = pose_hypotheses(rel_at)
    empty = np.zeros(0, np.int64)

    def invalid(why: str) -> TripletMeasurement:
        return TripletMeasurement(TripletDistance(False, why), "a", math.nan, math.nan, math.nan, empty)

    m_ab, rel_ab = relpose_between(camera, fa, fb, **kw)
    m_bt, rel_bt = relpose_between(camera, fb, ft, **kw)
    hyps_ab = pose_hypotheses(rel_ab)
    hyps_bt = pose_hypotheses(rel_bt)
    if not hyps_ab or not (hyps_at or hyps_bt) or rel_bt.num_inliers == 0 or rel_at.num_inliers == 0:
        return invalid(f"two-view failure: a->t {rel_at.reason or 'ok'}, a->b {rel_ab.reason or 'ok'}, "
                       f"b->t {rel_bt.reason or 'ok'}")
    # a->b: the hypothesis whose bearing agrees with the executed motion (an
    # odometry check that also resolves the single-plane ambiguity)
    step_bearing = math.atan2(step_b_in_a_m[1], step_b_in_a_m[0])
    dth_ab = min(hyps_ab, key=lambda h: abs(wrap_angle(h[0] - step_bearing)))[1]
    ia, ib, it = chain_triples(m_ab.idx_a[rel_ab.inliers], m_ab.idx_b[rel_ab.inliers],
                               m_bt.idx_a[rel_bt.inliers], m_bt.idx_b[rel_bt.inliers],
                               m_at.idx_a[rel_at.inliers], m_at.idx_b[rel_at.inliers])
    ra, rb, rt = (camera.pixels_to_ideal_rays(fa.keypoints_px[ia]), camera.pixels_to_ideal_rays(fb.keypoints_px[ib]),
                  camera.pixels_to_ideal_rays(ft.keypoints_px[it]))
    step_a_in_b = _rot2((-step_b_in_a_m[0], -step_b_in_a_m[1]), -dth_ab)
    cands = []
    for h in hyps_at:
        cands.append(("a", h, distance_from_triplet(ra, rb, rt, step_b_in_a_m, dth_ab, h[0], h[1], cfg.triplet)))
    for h in hyps_bt:
        cands.append(("b", h, distance_from_triplet(rb, ra, rt, step_a_in_b, -dth_ab, h[0], h[1], cfg.triplet)))
    good = [c for c in cands if c[2].valid]
    if not good:
        return invalid(cands[0][2].reason if cands else "no hypothesis")
    base, h, tri = min(good, key=lambda c: c[2].error)
    if base == "b":
        d = tri.dist_from_a_m  # from the base, i.e. from b
        t_in_b = (d * math.cos(h[0]), d * math.sin(h[0]), tri.rot_at_rad)
        # refined rotation a->b of the swapped run is -(its a'->b')
        tri = replace(tri, dist_m=d, t_in_b=tuple(float(v) for v in t_in_b))
        base_dist = d
    else:
        base_dist = tri.dist_from_a_m
    return TripletMeasurement(tri, base, h[0], h[1], float(base_dist), it)


# --------------------------------------------------------------------------- map resection
def _project(points_t: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Normalised (x/z, y/z) of target-frame points seen from the current camera.

    pose = (x, z, psi[, pitch, roll]): current camera centre in t's camera frame (x right,
    z forward), its heading minus t's, and optionally the current image's extra tilt
    against the target image's (floor unevenness; `frontend.camera.tilt_rotation`).
    """
    c = np.array([pose[0], 0.0, pose[1]])
    rot = yaw_cam(pose[2])  # t <- c (level)
    if pose.shape[0] == 5:
        rot = rot @ tilt_rotation(pose[3], pose[4])
    xc = (points_t - c) @ rot  # row form of rot^T (X - C)
    z = np.where(np.abs(xc[:, 2]) > 1e-9, xc[:, 2], 1e-9)
    return np.stack([xc[:, 0] / z, xc[:, 1] / z], axis=1)


def _residuals(pts: np.ndarray, obs: np.ndarray, pose: np.ndarray, prior_w: np.ndarray) -> np.ndarray:
    r = (_project(pts, pose) - obs).ravel()
    if pose.shape[0] == 5:
        r = np.concatenate([r, prior_w * pose[3:]])
    return r


def _jacobian(pts: np.ndarray, obs: np.ndarray, pose: np.ndarray, prior_w: np.ndarray, r: np.ndarray) -> np.ndarray:
    jac = np.empty((r.size, pose.shape[0]))
    for k in range(pose.shape[0]):
        dp = np.zeros(pose.shape[0])
        dp[k] = 1e-6
        jac[:, k] = (_residuals(pts, obs, pose + dp, prior_w) - r) / 1e-6
    return jac


def localize_against_map(camera: PinholeCamera, fc: Features, ft: Features, map_t: dict[int, np.ndarray],
                         init_t_in_c: tuple[float, float, float], ratio: float = 0.8,
                         min_points: int = 12, tilt_sigma_rad: float | None = None,
                         max_rms_px: float = math.inf) -> MapLocalization:
    """Planar resection of image c against target-map points (Gauss-Newton, Huber + outlier cut).

    3 DOF (x, y, heading); with `tilt_sigma_rad` also the image's extra pitch and roll
    against the target image (5 DOF, a Gaussian prior of that sigma on both): a tilt the
    planar model cannot express would otherwise be absorbed by a wrong translation along
    the ill-conditioned lateral/heading direction of a wall seen face on.

    Args:
        map_t: target feature index -> (3,) point in t's ideal camera frame (metres).
        init_t_in_c: initial (dx, dy, dtheta) of camera t in c's body-aligned frame.
        max_rms_px: a fit with a larger residual RMS is invalid (`misfit`).
    """
    m = match(fc, ft, ratio=ratio)
    sel = [i for i, j in enumerate(m.idx_b) if int(j) in map_t]
    if len(sel) < min_points:
        return MapLocalization(False, f"only {len(sel)} map points matched (< {min_points})", num_points=len(sel))
    sel = np.array(sel)
    pts = np.array([map_t[int(j)] for j in m.idx_b[sel]])
    obs = camera.pixels_to_ideal_normalized(fc.keypoints_px[m.idx_a[sel]])
    # init: c in t = inverse(t in c), in body axes -> t's camera axes (x = -y_body, z = x_body)
    ci = _inverse(init_t_in_c)
    pose = np.array([-ci[1], ci[0], ci[2]] + ([0.0, 0.0] if tilt_sigma_rad else []))
    f = camera.fx_px
    prior_w = np.full(2, (1.0 / f) / tilt_sigma_rad) if tilt_sigma_rad else np.zeros(2)
    keep = np.ones(len(sel), bool)
    huber = 2.0 / f
    for _outer in range(3):
        for _ in range(15):
            r = _residuals(pts[keep], obs[keep], pose, prior_w)
            jac = _jacobian(pts[keep], obs[keep], pose, prior_w, r)
            a = np.abs(r)
            w = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-15))
            h = jac.T @ (w[:, None] * jac)
            try:
                delta = -np.linalg.solve(h, jac.T @ (w * r))
            except np.linalg.LinAlgError:
                return MapLocalization(False, "singular resection", num_points=int(keep.sum()))
            pose = pose + delta
            if np.max(np.abs(delta)) < 1e-9:
                break
        res = np.linalg.norm(_project(pts, pose) - obs, axis=1)
        new_keep = res < max(3.0 * 1.4826 * np.median(res[keep]), 1.0 / f)
        if np.array_equal(new_keep, keep) or new_keep.sum() < min_points:
            break
        keep = new_keep
    n = int(keep.sum())
    if n < min_points:
        return MapLocalization(False, f"only {n} map points consistent", num_points=n)
    r = _residuals(pts[keep], obs[keep], pose, prior_w)
    rp = r[:2 * n]
    rms_px = float(math.sqrt(np.mean(rp * rp)) * f)
    if not rms_px <= max_rms_px:
        return MapLocalization(False, f"residual RMS {rms_px:.1f} px > {max_rms_px} px: the map does not fit the image",
                               num_points=n, rms_px=rms_px, misfit=True)
    jac = _jacobian(pts[keep], obs[keep], pose, prior_w, r)
    sigma2 = max(float(np.sum(rp * rp) / max(rp.size - pose.shape[0], 1)), (0.05 / f) ** 2)
    try:
        cov_p = np.linalg.inv(jac.T @ jac / sigma2 if not tilt_sigma_rad else
                              (jac[:2 * n].T @ jac[:2 * n]) / sigma2 + jac[2 * n:].T @ jac[2 * n:] / (1.0 / f) ** 2)
    except np.linalg.LinAlgError:
        return MapLocalization(False, "singular resection covariance", num_points=n)
    cov_p = cov_p[:3, :3]
    # c in t (t camera axes) -> c in t (t body axes) -> t in c
    c_in_t = (float(pose[1]), float(-pose[0]), float(pose[2]))
    t_in_c = _inverse(c_in_t)
    jt = np.empty((3, 3))
    for k in range(3):
        dp = np.zeros(3)
        dp[k] = 1e-7
        p2 = pose[:3] + dp
        t2 = _inverse((float(p2[1]), float(-p2[0]), float(p2[2])))
        jt[:, k] = [(t2[0] - t_in_c[0]) / 1e-7, (t2[1] - t_in_c[1]) / 1e-7, wrap_angle(t2[2] - t_in_c[2]) / 1e-7]
    cov = jt @ cov_p @ jt.T
    return MapLocalization(True, "ok", t_in_c, cov, n, rms_px)
