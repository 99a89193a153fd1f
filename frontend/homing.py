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

import logging
import math

import numpy as np

from frontend.camera import PinholeCamera
from frontend.driver import Driver, MotionReport
from frontend.features import Features, extract
from frontend.homing_measure import (  # noqa: F401
    TripletMeasurement,
    _compose,
    _inverse,
    _project,
    camera_to_robot,
    localize_against_map,
    measure_triplet,
    pose_hypotheses,
)
from frontend.homing_types import HomingConfig, HomingError, HomingResult, HomingStep, MapLocalization  # noqa: F401
from frontend.target_match import relpose_between, view_overlap
from frontend.triplet import yaw_cam
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------- the loop
class _Session:
    def __init__(self, driver: Driver, camera: PinholeCamera, target: Features, cfg: HomingConfig) -> None:
        self.driver, self.camera, self.target, self.cfg = driver, camera, target, cfg
        self.images = 0
        self.moves = 0
        self.records: list[HomingStep] = []
        self.map_t: dict[int, np.ndarray] = {}
        self.blocked_steps = 0
        self.back_blocked = False  # a step back was blocked: a target behind is no longer stepped back to
        self.unconfirmed = 0
        self.goal_overlap = math.nan  # of the last image matched with the target (`view_overlap`)

    def confirm_at_goal(self, fc: Features, t_in_c: tuple[float, float, float]) -> str:
        """'' if the two-view pose of image c to the target image agrees with the localised target pose, else why.

        `t_in_c`: the target camera's pose in c's body-aligned frame (the map localisation's). At the goal
        the two images differ by the small residual: the two-view pose sees no parallax (no bearing), or
        its heading change equals the localised one within `confirm_dtheta_tol_rad` + 3 of its sigmas.
        Why the two must agree, and the measured differences: `docs/decisions/0025-homing-goal-confirmation.md`.
        """
        cfg = self.cfg
        m, rel = relpose_between(self.camera, fc, self.target, ratio=cfg.ratio, config=cfg.relpose_config)
        self.goal_overlap = view_overlap(self.camera, fc, self.target, m)
        self.records.append(HomingStep("confirm", rel, target_in_body=tuple(float(v) for v in t_in_c)))
        hyps = pose_hypotheses(rel)
        if not hyps:
            return ""  # no two-view answer (too few matches): nothing contradicts the map
        if rel.valid and not rel.bearing_valid:
            return ""  # no parallax left: at the goal
        dth = float(t_in_c[2])
        sd = float(rel.sigma_dtheta_rad) if rel.valid else 0.0
        tol = cfg.confirm_dtheta_tol_rad + 3.0 * (sd if math.isfinite(sd) else 0.0)
        if min(abs(wrap_angle(d - dth)) for _, d in hyps) <= tol:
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
        m_at, rel_at = relpose_between(cam, fa, ft, ratio=cfg.ratio, config=cfg.relpose_config)
        # An image that overlaps the target image cannot be turned against it by much
        # more than the field of view: such a solution is a wrong two-view fit.
        hyps_at = [h for h in pose_hypotheses(rel_at) if abs(h[1]) <= cfg.max_abs_dtheta_rad]
        if not hyps_at:
            self.records.append(HomingStep("triplet", rel_at))
            why = rel_at.reason if not pose_hypotheses(rel_at) else "implausible heading change to the target"
            return "no_pose", None, f"no relative pose to the target: {why}"
        if rel_at.valid and not rel_at.bearing_valid:
            # zero baseline: the camera centres coincide (within the parallax threshold)
            self.records.append(HomingStep("triplet", rel_at))
            self.goal_overlap = view_overlap(cam, fa, ft, m_at)  # only a goal's: read when the homing ends there
            return "at_goal", rel_at, "no parallax to the target image"
        bearing, dth = hyps_at[0]
        # Step towards the target (slide 17), but keep the view within
        # `max_view_offset_rad` of the target's view direction so that image b still
        # overlaps the target image; the triplet does not need collinear centres.
        off = max(-cfg.max_view_offset_rad, min(cfg.max_view_offset_rad, wrap_angle(bearing - dth)))
        if self.blocked_steps % 2 == 1:
            # the last step was blocked (wall or obstacle ahead): try the other side
            off = -math.copysign(cfg.max_view_offset_rad, off if off else 1.0)
        # The target behind (the robot stands between it and what its image shows, e.g. a wall 0.9 m ahead):
        # a step forward sees that wall a third nearer, too unlike the target image to match again. Both
        # sides blocked: the robot faces what it stands against. Either way the step is made back: a half
        # turn, the step and a turn to the target's view direction (no reverse travel needed), so that b
        # still shows all of the target's view (decision 0054).
        behind = (cfg.step_back_to_target_behind and abs(wrap_angle(bearing - dth)) > math.pi / 2
                  and not self.back_blocked)
        back = behind or (self.blocked_steps > 0 and self.blocked_steps % 2 == 0)
        if back:
            rep = self.move(math.pi, cfg.step_m)
            cmds, reps = [(math.pi, cfg.step_m)], [rep]
            face = wrap_angle(dth - rep.beta_rad)
            reps.append(self.move(face, 0.0))
            cmds.append((face, 0.0))
        else:
            beta = wrap_angle(dth + off)
            rep = self.move(beta, cfg.step_m)
            cmds, reps = [(beta, cfg.step_m)], [rep]
        fb = self.capture()
        if rep.blocked and rep.dist_m < 0.5 * cfg.step_m:
            self.blocked_steps += 1
            self.back_blocked |= back
        # camera b's centre in a's body-aligned frame, from the executed motions
        o = cam.forward_offset_m
        d, b = rep.dist_m, rep.beta_rad
        heading_b = sum(r.beta_rad for r in reps)
        step = (d * math.cos(b) + o * math.cos(heading_b) - o, d * math.sin(b) + o * math.sin(heading_b))
        meas = measure_triplet(cam, fa, fb, ft, step, m_at, rel_at, cfg)
        tri, it = meas.distance, meas.target_idx
        if not tri.valid:
            back = wrap_angle(dth - heading_b)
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
        self.records.append(HomingStep("triplet", rel_at, tri, None, t_in_b, tuple(cmds), tuple(reps)))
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
                beta = wrap_angle(beta + math.pi)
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
        j[:, k] = [(p[0] - base[0]) / 1e-7, (p[1] - base[1]) / 1e-7, wrap_angle(p[2] - base[2]) / 1e-7]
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
        return HomingResult(ok, why, s.moves, residual, residual_cov, tuple(s.records), s.images,
                            s.goal_overlap if ok else math.nan)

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
        t_in_b = info
        residual = t_in_b
        pred = s.drive_to(t_in_b, "approach", None)
        if not cfg.closed_loop:
            residual = pred
            s.goal_overlap = math.nan  # no image at the end of an open-loop drive
            return result(math.hypot(pred[0], pred[1]) <= cfg.pos_tol_m, "open loop: drove to the first estimate")
        fc = s.capture()
    return result(False, f"no convergence within {cfg.max_moves} motions")
