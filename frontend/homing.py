"""Closed-loop homing onto the pose a target image was taken from (seed slide 10).

Slide 10 (after Rivlin, Shimshoni and Smolyar): two stages called
iteratively - find the direction to the target (two images, slides 11-15),
find the distance to it (a step of known length and a third image, slides
16-18). The loop here:

1. capture image a; relative pose a -> target gives the bearing and the
   heading change (slide 15);
2. rotate towards the bearing, step `step_m`, capture b (slide 17);
3. the triplet (a, b, t) gives the remaining distance and, with the refined
   rotations, the target pose in b's frame (slide 18); the triple
   correspondences, triangulated from all three views, become a small metric
   map attached to the target image's features;
4. rotate towards the target, travel the remaining distance (capped), turn
   to the target's heading so the view overlaps the target image again;
5. capture and localise against the target map (planar resection, 3 DOF);
   while the residual exceeds the tolerance, correct by the same
   rotate-travel-rotate move (no stepping near the goal, where a step of
   lambda would overshoot); far away or when the map is lost, go back to 1.

The result carries the final residual (dx, dy, dtheta) of the target pose in
the robot's final body frame with its covariance, and a record per motion.
Robot centres and camera centres differ by the camera's forward offset; the
vision works on camera centres and the motions on robot centres.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from frontend.camera import PinholeCamera, tilt_rotation
from frontend.driver import Driver, MotionReport
from frontend.features import Features, extract, match
from frontend.target_match import relpose_between
from frontend.triplet import TripletConfig, TripletDistance, yaw_cam, chain_triples, distance_from_triplet

log = logging.getLogger(__name__)


class HomingError(ValueError):
    """Bad homing input or configuration."""


@dataclass(frozen=True)
class HomingConfig:
    """Homing settings (metres, radians).

    Attributes:
        step_m: lambda, the known step taken for the triplet distance (slide 17).
        max_travel_m: cap on one travel towards the target.
        near_goal_m: below this estimated distance the loop corrects from the map and
            takes no further triplet steps.
        pos_tol_m, yaw_tol_rad: success when the measured residual is inside both.
        max_moves: give up after this many motion commands.
        max_features: SIFT features per captured image.
        ratio: ratio test for all matching.
        min_map_points: fewer matched map points -> the map localisation is not trusted.
        max_failures: consecutive failed direction/distance attempts before giving up.
        tilt_sigma_rad: prior sigma of the per-image extra pitch/roll estimated in the map
            resection (None: 3-DOF resection).
        max_view_offset_rad: the triplet step's heading stays within this of the target's
            view direction (the step is towards the target when that allows).
        max_abs_dtheta_rad: a relative pose to the target turning more than this is rejected.
        confirm_dtheta_tol_rad: a map localisation inside the tolerances is accepted only if the
            two-view pose to the target image sees no parallax or agrees on the heading change within
            this (+ 3 of its sigmas) (`_Session.confirm_at_goal`); else the map is dropped and the loop
            steps again.
        undershoot_m, undershoot_frac: every travel stops this much short of the estimate
            (about two odometry sigmas), so the residual is usually ahead of the robot.
        triplet: slide-18 search settings.
        relpose_config: passed to the two-view estimator.
        use_geometry: planar relative pose (GEOM stage); False = OpenCV 5-point (a peer).
        allow_reverse: the driver accepts negative travel (short corrections behind the robot
            then need no half turn); `SimRobot` does not.
        closed_loop: False = stop after the first approach (odometry alone from the first
            triplet estimate; a peer for the benchmark).
        max_map_rms_px: a map localisation whose residual RMS exceeds this does not fit the map
            (a map triangulated from a wrong triplet): it is rejected and the map dropped, so the next
            triplet step builds a new one. Measured on the 127 localisations of 40 `bench/homing.py`
            starts (ideal camera): RMS median 0.14 px, p90 0.39, p95 0.73; the two above 2 px (5.5
            and 7.6 px) were 13 and 33 cm off; realistic camera (84 localisations of 24 starts): median
            0.18 px, p90 0.76, and the five above 1.5 px were 8-31 cm off. A navigation trial of the
            default room mission kept correcting against a map with 11-16 px RMS for 20 motions.
        residual_sigma_scale: the reported residual's covariance is the map resection's times this
            squared. The resection's covariance (residual RMS, Gauss-Newton) treats the map points as
            exact and the keypoint errors as independent; against the truth (`bench/homing.py`, 40 runs,
            ideal camera, c25bb20) its NEES median was 9.5 instead of 2.37, the per-axis errors
            2.5 x (position) and 2.8 x (heading) the claimed sigmas: with 2.5 the NEES median is 1.7
            (kept on the conservative side: a coincidence factor that is too tight bends the graph).
    """

    step_m: float = 0.3
    max_travel_m: float = 1.5
    near_goal_m: float = 0.6
    pos_tol_m: float = 0.02
    yaw_tol_rad: float = math.radians(0.3)
    max_moves: int = 20
    max_features: int = 1500
    ratio: float = 0.8
    min_map_points: int = 12
    triplet: TripletConfig = field(default_factory=TripletConfig)
    relpose_config: Any = None
    use_geometry: bool = True
    allow_reverse: bool = False
    closed_loop: bool = True
    max_failures: int = 3
    tilt_sigma_rad: float | None = math.radians(1.0)
    max_view_offset_rad: float = math.radians(25.0)
    undershoot_m: float = 0.003
    max_abs_dtheta_rad: float = math.radians(75.0)
    undershoot_frac: float = 0.04
    confirm_dtheta_tol_rad: float = math.radians(0.75)
    residual_sigma_scale: float = 2.5
    max_map_rms_px: float = 2.5

    def __post_init__(self) -> None:
        for name in ("step_m", "max_travel_m", "pos_tol_m", "yaw_tol_rad", "residual_sigma_scale", "max_map_rms_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise HomingError(f"{name} must be finite and > 0, got {v}")
        if self.max_moves < 1:
            raise HomingError("max_moves must be >= 1")


@dataclass(frozen=True)
class MapLocalization:
    """Planar resection of the current camera against the target map.

    `t_in_c` = (dx_m, dy_m, dtheta_rad) of the target camera in the current camera's
    body-aligned frame, `cov` its 3x3 covariance, `rms_px` the residual RMS in pixels;
    `misfit`: the resection converged but its residuals say the map does not fit the image.
    """

    valid: bool
    reason: str
    t_in_c: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    cov: np.ndarray | None = None
    num_points: int = 0
    rms_px: float = math.nan
    misfit: bool = False


@dataclass(frozen=True)
class HomingStep:
    """One iteration's evidence and command.

    Attributes:
        kind: "triplet" (direction + step + distance), "correct" (map-based move), "confirm" (the
            two-view check of a localised goal, `relpose` only) or "final".
        relpose: relative pose image -> target used for the direction (triplet steps).
        triplet: the triplet distance (triplet steps).
        localization: the map localisation that drove the move (correct steps).
        target_in_body: (dx, dy, dtheta) target robot pose in the body frame the command starts from.
        commands: the (beta_rad, dist_m) motions sent.
        reports: the odometry reports received.
    """

    kind: str
    relpose: Any = None
    triplet: TripletDistance | None = None
    localization: MapLocalization | None = None
    target_in_body: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    commands: tuple[tuple[float, float], ...] = ()
    reports: tuple[MotionReport, ...] = ()


@dataclass(frozen=True)
class HomingResult:
    """Outcome of `home`.

    Attributes:
        success: residual inside the tolerances at the end.
        reason: why it stopped.
        steps: motion commands sent.
        residual: (dx_m, dy_m, dtheta_rad) of the target robot pose in the final body frame
            (the remaining error as last measured); NaN when never measured.
        residual_cov: (3, 3) covariance of `residual`.
        records: per-iteration records.
        images_taken: captures made.
    """

    success: bool
    reason: str
    steps: int
    residual: tuple[float, float, float]
    residual_cov: np.ndarray
    records: tuple[HomingStep, ...]
    images_taken: int


# --------------------------------------------------------------------------- SE(2) helpers
def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], _wrap(a[2] + b[2]))


def _inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], _wrap(-a[2]))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def camera_to_robot(t_cam: tuple[float, float, float], forward_offset_m: float) -> tuple[float, float, float]:
    """Relative pose between camera centres -> between robot centres (both in the 'from' body frame)."""
    off = (forward_offset_m, 0.0, 0.0)
    return _compose(_compose(off, t_cam), _inverse(off))


def pose_hypotheses(rel: Any) -> list[tuple[float, float]]:
    """(bearing_rad, dtheta_rad) candidates of a relative pose result, best first.

    A valid result gives one; the GEOM stage's single-plane ambiguity (invalid, with
    `diagnostics["alternatives"]`) gives both planar decompositions; otherwise none.
    """
    if rel.valid:
        return [(float(rel.bearing_rad), float(rel.dtheta_rad))]
    alts = getattr(rel, "diagnostics", {}) or {}
    alts = alts.get("alternatives") if isinstance(alts, dict) else None
    if alts:
        return [(float(b), float(d)) for b, d in alts]
    return []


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
                    step_b_in_a_m: tuple[float, float], m_at: Any = None, rel_at: Any = None,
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
    kw = dict(ratio=cfg.ratio, config=cfg.relpose_config, use_geometry=cfg.use_geometry)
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
    dth_ab = min(hyps_ab, key=lambda h: abs(_wrap(h[0] - step_bearing)))[1]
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
        jt[:, k] = [(t2[0] - t_in_c[0]) / 1e-7, (t2[1] - t_in_c[1]) / 1e-7, _wrap(t2[2] - t_in_c[2]) / 1e-7]
    cov = jt @ cov_p @ jt.T
    return MapLocalization(True, "ok", t_in_c, cov, n, rms_px)


# --------------------------------------------------------------------------- the loop
class _Session:
    def __init__(self, driver: Driver, camera: PinholeCamera, target: Features, cfg: HomingConfig) -> None:
        self.driver, self.camera, self.target, self.cfg = driver, camera, target, cfg
        self.images = 0
        self.moves = 0
        self.records: list[HomingStep] = []
        self.map_t: dict[int, np.ndarray] = {}
        self.blocked_steps = 0
        self.unconfirmed = 0

    def confirm_at_goal(self, fc: Features, t_in_c: tuple[float, float, float]) -> str:
        """'' if the two-view pose of image c to the target image agrees with the localised target pose, else why.

        `t_in_c`: the target camera's pose in c's body-aligned frame (the map localisation's). At the goal
        the two images differ by the small residual: the two-view pose sees no parallax (no bearing), or
        its heading change equals the localised one within `confirm_dtheta_tol_rad` + 3 of its sigmas.
        Measured: at accepted goals of 40 homings per camera (bench/homing.py starts, room) the two
        heading changes differed by 0.05 / 0.19 / 0.52 deg median / p95 / max (realistic 0.06 / 0.19 /
        0.50). Every refusal checked against the truth in session-5 runs was a wrong resection: the
        realistic two_rooms log's target 5 (robot 0.29 m beside it and 8.4 deg off, a wall 1.7 m ahead
        where offset and turn cancel; two-view 8.5 deg), two_rooms' target 4 from 1.5 m and 56 deg off
        (two-view -56.4, truth -56.4), target 2 from 5-7 cm and 1-3 deg off (two-view within 0.05 deg of
        the truth). A variant that also asked the two-view pose to explain more matches than "at the goal"
        let those 5 cm goals through (two runs: two such target records each).
        """
        cfg = self.cfg
        _, rel = relpose_between(self.camera, fc, self.target, ratio=cfg.ratio, config=cfg.relpose_config,
                                 use_geometry=cfg.use_geometry)
        self.records.append(HomingStep("confirm", rel, target_in_body=tuple(float(v) for v in t_in_c)))
        hyps = pose_hypotheses(rel)
        if not hyps:
            return ""  # no two-view answer (too few matches): nothing contradicts the map
        if rel.valid and not getattr(rel, "bearing_valid", True):
            return ""  # no parallax left: at the goal
        dth = float(t_in_c[2])
        sd = float(getattr(rel, "sigma_dtheta_rad", 0.0)) if rel.valid else 0.0
        tol = cfg.confirm_dtheta_tol_rad + 3.0 * (sd if math.isfinite(sd) else 0.0)
        if min(abs(_wrap(d - dth)) for _, d in hyps) <= tol:
            return ""
        return f"two-view heading change {math.degrees(hyps[0][1]):+.2f} deg vs localised {math.degrees(dth):+.2f}"

    def capture(self) -> Features:
        img = self.driver.capture()
        self.images += 1
        return extract(img, self.cfg.max_features)

    def move(self, beta: float, dist: float) -> MotionReport:
        self.moves += 1
        return self.driver.move(float(beta), float(dist))

    def triplet_step(self, fa: Features):
        """Slides 10-18: direction, step, distance.

        Returns (status, obj, info): ("ok", features b, target robot pose in b),
        ("at_goal", relpose, why), ("no_pose", None, why) before any motion, or
        ("no_distance", features b, why) after the step.
        """
        cfg, cam, ft = self.cfg, self.camera, self.target
        m_at, rel_at = relpose_between(cam, fa, ft, ratio=cfg.ratio, config=cfg.relpose_config,
                                       use_geometry=cfg.use_geometry)
        # An image that overlaps the target image cannot be turned against it by much
        # more than the field of view: such a solution is a wrong two-view fit.
        hyps_at = [h for h in pose_hypotheses(rel_at) if abs(h[1]) <= cfg.max_abs_dtheta_rad]
        if not hyps_at:
            self.records.append(HomingStep("triplet", rel_at))
            why = rel_at.reason if not pose_hypotheses(rel_at) else "implausible heading change to the target"
            return "no_pose", None, f"no relative pose to the target: {why}"
        if rel_at.valid and not getattr(rel_at, "bearing_valid", True):
            # zero baseline: the camera centres coincide (within the parallax threshold)
            self.records.append(HomingStep("triplet", rel_at))
            return "at_goal", rel_at, "no parallax to the target image"
        bearing, dth = hyps_at[0]
        # Step towards the target (slide 17), but keep the view within
        # `max_view_offset_rad` of the target's view direction so that image b still
        # overlaps the target image; the triplet does not need collinear centres.
        off = max(-cfg.max_view_offset_rad, min(cfg.max_view_offset_rad, _wrap(bearing - dth)))
        if self.blocked_steps % 2 == 1:
            # the last step was blocked (wall or obstacle ahead): try the other side
            off = -math.copysign(cfg.max_view_offset_rad, off if off else 1.0)
        beta = _wrap(dth + off)
        rep = self.move(beta, cfg.step_m)
        fb = self.capture()
        if rep.blocked and rep.dist_m < 0.5 * cfg.step_m:
            self.blocked_steps += 1
        o = cam.forward_offset_m
        d, b = rep.dist_m, rep.beta_rad
        step = ((d + o) * math.cos(b) - o, (d + o) * math.sin(b))
        meas = measure_triplet(cam, fa, fb, ft, step, m_at, rel_at, cfg)
        tri, it = meas.distance, meas.target_idx
        if not tri.valid:
            cmds, reps = [(beta, cfg.step_m)], [rep]
            back = _wrap(dth - rep.beta_rad)
            if abs(back) > cfg.yaw_tol_rad:
                # face the target's view direction again before the next attempt
                reps.append(self.move(back, 0.0))
                cmds.append((back, 0.0))
                fb = self.capture()
            self.records.append(HomingStep("triplet", rel_at, tri, None, commands=tuple(cmds), reports=tuple(reps)))
            why = tri.reason if not rep.blocked else f"step blocked after {rep.dist_m:.2f} m (obstacle ahead)"
            return "no_distance", fb, why
        beta_t = meas.base_bearing_rad
        t_in_b = camera_to_robot(tri.t_in_b, o)
        # map: triangulated triples (in the base camera's frame) into t's camera frame
        c_t = meas.base_dist_m * np.array([-math.sin(beta_t), 0.0, math.cos(beta_t)])
        pts_t = (tri.points_a_m - c_t) @ yaw_cam(tri.rot_at_rad)
        # Each point is put exactly on its target-image ray (depth from the 3-view
        # triangulation): the map then reproduces the target image exactly at the
        # target pose, so depth errors only scale the residual, never bias the goal.
        rt = cam.pixels_to_ideal_rays(ft.keypoints_px[it])
        depth = np.einsum("ij,ij->i", pts_t, rt)
        for k in np.nonzero(tri.used)[0]:
            if np.isfinite(depth[k]) and depth[k] > 0.05:
                self.map_t[int(it[k])] = depth[k] * rt[k]
        self.records.append(HomingStep("triplet", rel_at, tri, None, t_in_b, ((beta, cfg.step_m),), (rep,)))
        return "ok", fb, t_in_b

    def drive_to(self, t_in_body: tuple[float, float, float], kind: str,
                 loc: MapLocalization | None) -> tuple[float, float, float]:
        """Rotate to the target, travel (capped), rotate to its heading. Returns the predicted target pose after."""
        cfg = self.cfg
        dx, dy, dth = t_in_body
        r = math.hypot(dx, dy)
        cmds, reps = [], []
        pred = t_in_body
        if r > cfg.pos_tol_m or (kind == "approach" and r > 1e-4):
            beta = math.atan2(dy, dx)
            # Stop a little short: a residual ahead is fixed by a small forward move,
            # an overshoot needs two half turns (odometry noise grows with |beta|).
            d = min(r, cfg.max_travel_m)
            d = max(d - (cfg.undershoot_m + cfg.undershoot_frac * d), 0.5 * d)
            # a short correction behind the robot: reverse instead of turning away
            if cfg.allow_reverse and r < cfg.near_goal_m and abs(beta) > math.pi / 2:
                beta = _wrap(beta + math.pi)
                d = -d
            rep = self.move(beta, d)
            cmds.append((beta, d))
            reps.append(rep)
            pred = _compose(_inverse((rep.dist_m * math.cos(rep.beta_rad), rep.dist_m * math.sin(rep.beta_rad),
                                      rep.beta_rad)), pred)
        if abs(pred[2]) > 1e-6:
            rep = self.move(pred[2], 0.0)
            cmds.append((pred[2], 0.0))
            reps.append(rep)
            pred = _compose((0.0, 0.0, -rep.beta_rad), pred)
        self.records.append(HomingStep(kind, None, None, loc, t_in_body, tuple(cmds), tuple(reps)))
        return pred

    def localize(self, fc: Features, pred_robot: tuple[float, float, float]) -> MapLocalization:
        o = self.camera.forward_offset_m
        off = (o, 0.0, 0.0)
        init_cam = _compose(_compose(_inverse(off), pred_robot), off)
        return localize_against_map(self.camera, fc, self.target, self.map_t, init_cam, self.cfg.ratio,
                                    self.cfg.min_map_points, self.cfg.tilt_sigma_rad, self.cfg.max_map_rms_px)


def _cov_to_robot(cov_cam: np.ndarray, t_cam: tuple[float, float, float], o: float) -> np.ndarray:
    j = np.empty((3, 3))
    base = camera_to_robot(t_cam, o)
    for k in range(3):
        d = [0.0, 0.0, 0.0]
        d[k] = 1e-7
        p = camera_to_robot(tuple(t_cam[i] + d[i] for i in range(3)), o)
        j[:, k] = [(p[0] - base[0]) / 1e-7, (p[1] - base[1]) / 1e-7, _wrap(p[2] - base[2]) / 1e-7]
    return j @ cov_cam @ j.T


def home(driver: Driver, camera: PinholeCamera, target: Features, config: HomingConfig | None = None) -> HomingResult:
    """Drive until the robot is at the pose the target image was taken from (slide 10).

    Args:
        driver: captures images and executes (rotate beta, travel d) motions.
        camera: the calibrated camera of the driver.
        target: features of the target image (extracted once by the caller).
        config: homing settings.
    """
    cfg = config or HomingConfig()
    if not isinstance(target, Features):
        raise HomingError(f"target must be Features, got {type(target).__name__}")
    if len(target) < 8:
        raise HomingError(f"target image has only {len(target)} features")
    s = _Session(driver, camera, target, cfg)
    o = camera.forward_offset_m
    nan3 = (math.nan, math.nan, math.nan)
    residual, residual_cov = nan3, np.full((3, 3), np.nan)

    def result(ok: bool, why: str) -> HomingResult:
        return HomingResult(ok, why, s.moves, residual, residual_cov, tuple(s.records), s.images)

    fc = s.capture()
    pred: tuple[float, float, float] | None = None
    failures = 0
    while s.moves < cfg.max_moves:
        if s.map_t and pred is not None:
            loc = s.localize(fc, pred)
            if loc.valid:
                est = camera_to_robot(loc.t_in_c, o)
                residual = est
                residual_cov = cfg.residual_sigma_scale ** 2 * _cov_to_robot(loc.cov, loc.t_in_c, o)
                if math.hypot(est[0], est[1]) <= cfg.pos_tol_m and abs(est[2]) <= cfg.yaw_tol_rad:
                    why = s.confirm_at_goal(fc, loc.t_in_c)
                    if not why:
                        return result(True, "within tolerance")
                    # a wrong resection (a wall seen face on: lateral offset and heading trade off)
                    log.info("map localisation at the goal not confirmed (%s): map dropped, stepping again", why)
                    s.map_t.clear()
                    s.unconfirmed += 1
                    pred = None
                    if s.unconfirmed > cfg.max_failures:
                        return result(False, f"goal not confirmed by the two-view pose {s.unconfirmed} times")
                    continue
                if math.hypot(est[0], est[1]) <= cfg.near_goal_m:
                    pred = s.drive_to(est, "correct", loc)
                    fc = s.capture()
                    failures = 0
                    continue
            elif loc.misfit:
                log.info("map localisation rejected (%s): map dropped, stepping again", loc.reason)
                s.map_t.clear()
                pred = None
            else:
                log.debug("map localisation failed: %s", loc.reason)
        status, obj, info = s.triplet_step(fc)
        if status == "at_goal":
            rel = obj
            sd = float(rel.sigma_dtheta_rad)
            residual = (0.0, 0.0, float(rel.dtheta_rad))
            residual_cov = np.diag([cfg.pos_tol_m ** 2, cfg.pos_tol_m ** 2, sd * sd])
            if abs(rel.dtheta_rad) <= cfg.yaw_tol_rad:
                return result(True, "within tolerance (no parallax left to the target image)")
            pred = s.drive_to(residual, "correct", None)
            fc = s.capture()
            continue
        if status != "ok":
            failures += 1
            if failures >= cfg.max_failures:
                return result(False, f"{failures} failed attempts, last: {info}")
            # another image (fresh noise, or the pose after the step) and try again
            fc = obj if obj is not None else s.capture()
            continue
        failures = 0
        fb, t_in_b = obj, info
        residual = t_in_b
        pred = s.drive_to(t_in_b, "approach", None)
        if not cfg.closed_loop:
            residual = pred
            return result(math.hypot(pred[0], pred[1]) <= cfg.pos_tol_m, "open loop: drove to the first estimate")
        fc = s.capture()
    return result(False, f"no convergence within {cfg.max_moves} motions")
