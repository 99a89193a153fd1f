"""Distance to the target from an image triplet (seed slides 16-18).

Two images fix the direction to the target but not the distance (slide 16).
The thesis takes a third image: the robot steps a known length lambda along
the estimated direction (slide 17), features are matched across the current
image a, the image after the step b, and the target image t, and each triple
correspondence yields the distance once the rotations are removed. The
rotations come from the two-view estimates; slide 18 refines them by
searching small changes of the rotation pair (a->b, a->t) that minimise an
error expression, then estimates the distance from all triples.

Here, in a's level ideal camera frame (x right, y down, z forward; metres):
- camera b's centre `C_b` is known metrically (odometry step), camera t's
  centre is `D * w` with `w` the unit direction from the a->t relative pose
  and `D` unknown;
- each triple i is triangulated from a and b (midpoint of the two rays after
  derotating b), giving `X_i`, and `D_i` is the least-squares solution of
  `(X_i - D w) x v_i = 0` with `v_i` the derotated t ray;
- the error expression of slide 18 is how badly the median distance explains
  all three views (median angular residual of the t rays plus the median a-b
  ray gap), minimised over a grid of small rotation changes;
- a continuous robust refinement then also estimates small pitch/roll tilts of
  b and t against a (an uneven floor tilts each image by a fraction of a
  degree, as large as the vertical parallax near the goal);
- the `D_i` are combined by a median followed by Huber IRLS, and the result
  is reported as the remaining distance from b's centre to t's centre.

All centres here are camera centres; the caller converts to robot centres
with the camera's forward offset (`frontend.homing` does).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from frontend.camera import tilt_rotation
from visnav.errors import VisnavError

log = logging.getLogger(__name__)

MIN_TRIPLES = 12
MIN_PARALLAX_RAD = math.radians(0.25)
MIN_T_ANGLE_RAD = math.radians(1.5)
HUBER_K = 1.5


class TripletError(VisnavError, ValueError):
    """Bad input to the triplet distance."""


@dataclass(frozen=True)
class TripletConfig:
    """Search and robustness settings.

    Attributes:
        search_half_width_rad: half-width of the slide-18 grid over each rotation change.
        search_steps: grid points per axis (odd, so the unperturbed pair is on the grid).
        refine: also run a finer grid around the best coarse cell.
        min_triples: fewer usable triples -> invalid.
        tilt_sigma_rad: prior sigma of the per-image pitch/roll of b and t against a,
            estimated after the grid search (None: planar rotations only).
        noise_rad: ray noise scale (about 1 px / focal) for the robust refinement.
    """

    search_half_width_rad: float = math.radians(0.6)
    search_steps: int = 9
    refine: bool = True
    min_triples: int = MIN_TRIPLES
    tilt_sigma_rad: float | None = math.radians(0.5)
    noise_rad: float = 1.0 / 500.0

    def __post_init__(self) -> None:
        if self.search_steps < 1 or self.search_steps % 2 == 0:
            raise TripletError(f"search_steps must be odd and >= 1, got {self.search_steps}")
        if self.search_half_width_rad < 0:
            raise TripletError("search_half_width_rad must be >= 0")


@dataclass(frozen=True)
class TripletDistance:
    """Result of `distance_from_triplet`.

    Attributes:
        valid: False with `reason` when the distance could not be estimated.
        dist_m: remaining distance from camera b's centre to camera t's centre.
        sigma_m: standard deviation of `dist_m` (robust spread of the triples / sqrt(n)).
        num_points: triples used in the final estimate.
        dist_from_a_m: distance from camera a's centre to camera t's centre (`D`).
        t_in_b: (dx_m, dy_m, dtheta_rad) of camera t in camera b's body-aligned frame
            (x forward, y left), from the refined rotations.
        delta_rot_rad: (d_ab, d_at) rotation changes chosen by the slide-18 search.
        per_point_m: (num_points,) the per-triple distances D_i (from a).
        used: (N,) bool, the input triples that entered the final estimate.
        points_a_m: (N, 3) each triple triangulated from all three views with the final
            distance, in a's ideal camera frame (NaN where unusable).
        rot_at_rad: refined heading of t minus heading of a.
        error: the slide-18 error expression at the chosen rotations (radians; median
            angular residuals, lower = more consistent).
    """

    valid: bool
    reason: str
    dist_m: float = math.nan
    sigma_m: float = math.inf
    num_points: int = 0
    dist_from_a_m: float = math.nan
    t_in_b: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    delta_rot_rad: tuple[float, float] = (0.0, 0.0)
    per_point_m: np.ndarray | None = None
    used: np.ndarray | None = None
    points_a_m: np.ndarray | None = None
    rot_at_rad: float = math.nan
    error: float = math.inf


def yaw_cam(theta_rad: float) -> np.ndarray:
    """(3, 3) rotation taking vectors of a camera yawed by theta (CCW seen from above) into the unyawed frame."""
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    # about the camera's -y axis (up): R_y(-theta)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _body_to_cam(v_xy: np.ndarray) -> np.ndarray:
    return np.array([-v_xy[1], 0.0, v_xy[0]])


def _rot(yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> np.ndarray:
    r = yaw_cam(yaw_rad)
    if pitch_rad or roll_rad:
        r = r @ tilt_rotation(pitch_rad, roll_rad)
    return r


def _ab_part(ra: np.ndarray, rb: np.ndarray, c_b: np.ndarray, rot_b: np.ndarray):
    """The a-b half of `_per_point` (it depends on b's rotation alone): midpoint points x, the usable mask so
    far and the a-b ray gaps."""
    q = rb @ rot_b.T
    p = ra
    # midpoint triangulation: s p - u q ~= c_b
    pp = np.einsum("ij,ij->i", p, p)
    qq = np.einsum("ij,ij->i", q, q)
    pq = np.einsum("ij,ij->i", p, q)
    pc = p @ c_b
    qc = q @ c_b
    den = pp * qq - pq * pq
    ok = den > math.sin(MIN_PARALLAX_RAD) ** 2
    den_s = np.where(ok, den, 1.0)
    s = (qq * pc - pq * qc) / den_s
    u = (pq * pc - pp * qc) / den_s
    x = 0.5 * (s[:, None] * p + (c_b[None, :] + u[:, None] * q))
    ok &= (s > 0) & (u > 0)
    # angular gap between the a and b rays at the triangulated point
    gap = np.linalg.norm(s[:, None] * p - (c_b[None, :] + u[:, None] * q), axis=1) / np.maximum(np.abs(s), 1e-9)
    return x, ok, gap


def _t_part(rt: np.ndarray, w: np.ndarray, rot_t: np.ndarray):
    """The t half of `_per_point` (it depends on t's rotation alone): derotated t rays v, w x v and |w x v|^2."""
    v = rt @ rot_t.T
    wv = np.cross(np.broadcast_to(w, v.shape), v)
    return v, wv, np.einsum("ij,ij->i", wv, wv)


def _per_point(ab, t):
    """Per-triple distances D_i, a usable mask, points, derotated t rays, a-b gaps for one rotation pair, from
    its halves `_ab_part` and `_t_part` (a grid over both rotations computes each half once per value)."""
    x, ok, gap = ab
    v, wv, ww = t
    xv = np.cross(x, v)
    ok = ok & (ww > math.sin(MIN_T_ANGLE_RAD) ** 2)
    d = np.einsum("ij,ij->i", xv, wv) / np.where(ww > 0, ww, 1.0)
    ok &= np.isfinite(d) & (d > 0)
    return d, ok, x, v, gap


def _error(d: np.ndarray, ok: np.ndarray, x: np.ndarray, v: np.ndarray, gap: np.ndarray, w: np.ndarray) -> float:
    """Slide 18's error expression: how badly one distance explains all three views.

    With D the median per-triple distance, the median angle between each t ray and
    the direction from t's centre (D w) to the triangulated point, plus the median a-b
    ray gap (radians). Unlike the spread of the D_i alone it cannot be lowered by
    pulling every D_i towards a degenerate value.
    """
    big_d = float(np.median(d[ok]))
    e = x[ok] - big_d * w
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)
    t_res = np.linalg.norm(np.cross(e, v[ok]), axis=1)
    t_res = np.where(np.einsum("ij,ij->i", e, v[ok]) > 0, t_res, 1.0)  # behind t: worst
    return float(np.median(t_res) + np.median(gap[ok]))


def _robust_spread(d: np.ndarray) -> tuple[float, float]:
    med = float(np.median(d))
    mad = float(np.median(np.abs(d - med)))
    return med, mad


def _huber_mean(d: np.ndarray, med: float, scale: float) -> float:
    if scale <= 0:
        return med
    mu = med
    for _ in range(10):
        r = np.abs(d - mu) / scale
        wts = np.where(r <= HUBER_K, 1.0, HUBER_K / np.maximum(r, 1e-12))
        new = float(np.sum(wts * d) / np.sum(wts))
        if abs(new - mu) < 1e-9 * max(1.0, abs(mu)):
            mu = new
            break
        mu = new
    return mu


def _check_rays(name: str, r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=float)
    if r.ndim != 2 or r.shape[1] != 3:
        raise TripletError(f"{name} must be (N, 3) rays, got shape {r.shape}")
    if not np.all(np.isfinite(r)):
        raise TripletError(f"{name} contains NaN or infinite values")
    return r


def distance_from_triplet(rays_a: np.ndarray, rays_b: np.ndarray, rays_t: np.ndarray,
                          step_b_in_a_m: tuple[float, float], dtheta_ab_rad: float,
                          bearing_at_rad: float, dtheta_at_rad: float,
                          config: TripletConfig | None = None) -> TripletDistance:
    """Remaining distance from camera b to camera t (slides 16-18).

    Args:
        rays_a, rays_b, rays_t: (N, 3) level ideal-frame rays of the same N scene points
            in images a, b and t (row i is one triple correspondence).
        step_b_in_a_m: (dx, dy) of camera b's centre in a's body-aligned frame (x forward,
            y left), metres: the known step (length lambda) from odometry.
        dtheta_ab_rad: heading of b minus heading of a (initial value for the search).
        bearing_at_rad: direction from camera a's centre to t's, CCW from a's forward.
        dtheta_at_rad: heading of t minus heading of a (initial value for the search).
        config: search settings.

    Raises:
        TripletError: inconsistent shapes or non-finite inputs.
    """
    cfg = config or TripletConfig()
    ra, rb, rt = (_check_rays(n, r) for n, r in (("rays_a", rays_a), ("rays_b", rays_b), ("rays_t", rays_t)))
    if not (ra.shape == rb.shape == rt.shape):
        raise TripletError(f"ray arrays differ in shape: {ra.shape}, {rb.shape}, {rt.shape}")
    step = np.asarray(step_b_in_a_m, dtype=float).reshape(-1)
    scalars = (dtheta_ab_rad, bearing_at_rad, dtheta_at_rad)
    if step.shape != (2,) or not np.all(np.isfinite(step)) or not all(math.isfinite(float(v)) for v in scalars):
        raise TripletError("step_b_in_a_m must be a finite (dx, dy) and the angles finite")
    lam = float(np.hypot(*step))
    if lam <= 1e-6:
        return TripletDistance(False, "zero step length: no baseline between a and b")
    n = ra.shape[0]
    if n < cfg.min_triples:
        return TripletDistance(False, f"too few triple correspondences ({n} < {cfg.min_triples})")
    ra = ra / np.linalg.norm(ra, axis=1, keepdims=True)
    rb = rb / np.linalg.norm(rb, axis=1, keepdims=True)
    rt = rt / np.linalg.norm(rt, axis=1, keepdims=True)
    c_b = _body_to_cam(step)
    w = _body_to_cam(np.array([math.cos(bearing_at_rad), math.sin(bearing_at_rad)]))

    ab_parts: dict = {}
    t_parts: dict = {}

    def error(d_ab: float, d_at: float, tilt: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)):
        kb, kt = (d_ab, tilt[0], tilt[1]), (d_at, tilt[2], tilt[3])
        if kb not in ab_parts:
            ab_parts[kb] = _ab_part(ra, rb, c_b, _rot(dtheta_ab_rad + d_ab, tilt[0], tilt[1]))
        if kt not in t_parts:
            t_parts[kt] = _t_part(rt, w, _rot(dtheta_at_rad + d_at, tilt[2], tilt[3]))
        d, ok, x, v, gap = _per_point(ab_parts[kb], t_parts[kt])
        if np.count_nonzero(ok) < cfg.min_triples:
            return math.inf, d, ok
        return _error(d, ok, x, v, gap, w), d, ok

    def grid(c_ab: float, c_at: float, half: float, steps: int) -> tuple[float, float, float]:
        offs = np.linspace(-half, half, steps) if steps > 1 else np.zeros(1)
        best = (math.inf, c_ab, c_at)
        for o1 in offs:
            for o2 in offs:
                e, _, _ = error(c_ab + o1, c_at + o2)
                # ties keep the offset closest to the measured rotations
                if e < best[0] - 1e-12:
                    best = (e, c_ab + o1, c_at + o2)
        return best

    e0, _, _ = error(0.0, 0.0)
    best = grid(0.0, 0.0, cfg.search_half_width_rad, cfg.search_steps)
    if cfg.refine and cfg.search_steps > 1:
        cell = 2 * cfg.search_half_width_rad / (cfg.search_steps - 1)
        best = grid(best[1], best[2], cell, 5)
    if not math.isfinite(best[0]):
        return TripletDistance(False, f"fewer than {cfg.min_triples} triples with enough parallax")
    e, d, ok = error(best[1], best[2])
    if e0 < e:  # never worse than the measured rotations
        e, d, ok = error(0.0, 0.0)
        best = (e, 0.0, 0.0)
    tilt = (0.0, 0.0, 0.0, 0.0)
    if cfg.tilt_sigma_rad:
        ref = _refine_with_tilt(ra, rb, rt, c_b, w, dtheta_ab_rad + best[1], dtheta_at_rad + best[2],
                                float(np.median(d[ok])), cfg.tilt_sigma_rad, cfg.noise_rad)
        if ref is not None:
            e2, d2, ok2 = error(best[1] + ref[0], best[2] + ref[1], ref[2:6])
            if e2 < e and np.count_nonzero(ok2) >= cfg.min_triples:
                e, d, ok = e2, d2, ok2
                best = (e2, best[1] + ref[0], best[2] + ref[1])
                tilt = tuple(float(v) for v in ref[2:6])
    dd = d[ok]
    med, mad = _robust_spread(dd)
    scale = 1.4826 * mad
    big_d = _huber_mean(dd, med, scale)
    keep = np.abs(dd - big_d) <= 3.0 * max(scale, 1e-9) if scale > 0 else np.ones(dd.shape, bool)
    nk = int(np.count_nonzero(keep))
    sigma_d = 1.253 * scale / math.sqrt(max(nk, 1)) if scale > 0 else 0.0
    c_t = big_d * w
    diff = c_t - c_b  # in a's camera frame
    dist = float(np.linalg.norm(diff))
    # sigma of |C_t - C_b| from sigma of D along w, projected on the b->t direction
    sigma = sigma_d * abs(float(np.dot(w, diff / dist))) if dist > 0 else sigma_d
    th_ab = dtheta_ab_rad + best[1]
    th_at = dtheta_at_rad + best[2]
    # a-frame body vector -> b body frame
    dx_a, dy_a = diff[2], -diff[0]
    c, s = math.cos(th_ab), math.sin(th_ab)
    t_in_b = (c * dx_a + s * dy_a, -s * dx_a + c * dy_a, th_at - th_ab)
    used = np.zeros(n, bool)
    used[np.nonzero(ok)[0][keep]] = True
    pts = triangulate_rays(np.stack([ra, rb @ _rot(th_ab, tilt[0], tilt[1]).T, rt @ _rot(th_at, tilt[2], tilt[3]).T]),
                           np.stack([np.zeros(3), c_b, c_t]))
    pts[~used] = np.nan
    log.debug("triplet: D=%.3f m from a, %.3f m from b, %d triples, rot changes %.3f/%.3f deg", big_d, dist, nk,
              math.degrees(best[1]), math.degrees(best[2]))
    return TripletDistance(True, "ok", dist, float(sigma), nk, float(big_d), tuple(float(v) for v in t_in_b),
                           (float(best[1]), float(best[2])), dd[keep], used, pts, float(th_at), float(e))


def _refine_with_tilt(ra, rb, rt, c_b, w, th_ab, th_at, d0, tilt_sigma_rad, noise_rad):
    """Continuous refinement of (yaw_ab, yaw_at, pitch_b, roll_b, pitch_t, roll_t, D).

    Images b and t may be tilted against a by a fraction of a degree (an uneven
    floor); the vertical parallax that carries the distance is as small as that
    near the goal, so the tilts are estimated with the distance (robust least
    squares on the three-view residuals, Gaussian prior of `tilt_sigma_rad`).
    Returns the changes (d_yaw_ab, d_yaw_at, pitch_b, roll_b, pitch_t, roll_t, D) or None.
    """
    from scipy.optimize import least_squares

    prior = noise_rad / tilt_sigma_rad

    def res(x):
        q = rb @ _rot(th_ab + x[0], x[2], x[3]).T
        v = rt @ _rot(th_at + x[1], x[4], x[5]).T
        pq = np.einsum("ij,ij->i", ra, q)
        pc, qc = ra @ c_b, q @ c_b
        den = np.maximum(1.0 - pq * pq, 1e-9)
        s_ = (pc - pq * qc) / den
        u_ = (pq * pc - qc) / den
        s_ = np.maximum(s_, 1e-3)
        gap = (s_[:, None] * ra - (c_b + u_[:, None] * q)) / s_[:, None]
        xpt = 0.5 * (s_[:, None] * ra + c_b + u_[:, None] * q)
        e = xpt - x[6] * w
        e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-9)
        rt_ = np.cross(e, v)
        return np.concatenate([gap.ravel(), rt_.ravel(), prior * x[2:6]])

    try:
        sol = least_squares(res, np.array([0, 0, 0, 0, 0, 0, d0], float), loss="soft_l1", f_scale=2.0 * noise_rad,
                            max_nfev=100, x_scale=np.array([1e-3] * 6 + [max(d0, 0.1)]))
    except (ValueError, np.linalg.LinAlgError):
        return None
    log.debug("tilt refinement: status %s, nfev %d, x %s", sol.status, sol.nfev, np.round(sol.x, 4))
    if not np.all(np.isfinite(sol.x)) or np.any(np.abs(sol.x[:6]) > 0.05) or sol.x[6] <= 0:
        return None
    return sol.x


def triangulate_rays(rays: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Least-squares intersection of V views' rays per point.

    Args:
        rays: (V, N, 3) unit rays, all expressed in one frame.
        centres: (V, 3) the views' centres in that frame.
    Returns (N, 3) points minimising the summed squared distances to the rays.
    """
    eye = np.eye(3)
    proj = eye[None, None] - rays[..., :, None] * rays[..., None, :]  # (V, N, 3, 3)
    a = proj.sum(axis=0)
    b = np.einsum("vnij,vj->ni", proj, centres)
    return np.linalg.solve(a, b[..., None])[..., 0]


def chain_triples(ab_idx_a: np.ndarray, ab_idx_b: np.ndarray, bt_idx_b: np.ndarray,
                  bt_idx_t: np.ndarray, at_idx_a: np.ndarray | None = None,
                  at_idx_t: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triple correspondences (ia, ib, it) through image b's features.

    `ab_*` and `bt_*` are matched feature indices (ideally only geometric
    inliers). When a direct a->t matching is given, triples whose a and t
    features disagree with it are dropped (a free consistency check).
    """
    b_to_a = {int(b): int(a) for a, b in zip(ab_idx_a, ab_idx_b)}
    out = [(b_to_a[int(b)], int(b), int(t)) for b, t in zip(bt_idx_b, bt_idx_t) if int(b) in b_to_a]
    if at_idx_a is not None and at_idx_t is not None:
        a_to_t = {int(a): int(t) for a, t in zip(at_idx_a, at_idx_t)}
        out = [tr for tr in out if a_to_t.get(tr[0], tr[2]) == tr[2]]
    if not out:
        z = np.zeros(0, np.int64)
        return z, z.copy(), z.copy()
    arr = np.array(out, dtype=np.int64)
    return arr[:, 0], arr[:, 1], arr[:, 2]
