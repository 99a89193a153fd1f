"""The robot's own drives measured by its camera (seed slides 11-15 applied to consecutive images).

Odometry's heading error grows with every turn (2 % of the angle, slide 32):
after a long turn and leg the robot is 0.3 m sideways of where it believes, and
a 1.2 m door is missed (`docs/decisions/0011-visual-odometry-legs.md`).
`VisualOdometer.move` drives the same motion as `Driver.move` and measures it:
- a turn goes in steps of at most `max_turn_step_deg`, an image after each;
  consecutive images are a pure rotation, whose heading change vision gives
  to about 0.1 degrees (`rotation_between`);
- the straight leg after it is measured by the planar relative pose between
  the images before and after (bearing and dtheta, slides 11-15); when two
  planar motions fit (a leg towards one wall), odometry picks the one.
Each answer is gated against the odometry's own prediction (its reported
sigma) and goes to the estimator as a `RelativePose`; an answer outside the
gate or no answer (a plain wall, too few matches) leaves the odometry alone.
Sigma floors of turns and legs: `factors.policy`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

from factors.measurements import NodeKey, RelativePose
from factors.policy import MeasurementSource, relative_pose_measurement, rotation_measurement
from frontend.features import Features, extract, match
from frontend.geometry.relpose_config import RelPoseConfig
from frontend.target_match import relpose_between
from visnav.errors import VisnavError
from visnav.se2 import wrap_angle, wrap_angles

log = logging.getLogger(__name__)


ROTATION_SPREAD_MIN_RAD = 1e-4
"""`rotation_between`'s own guard against a zero spread of the azimuth shifts (identical images); the floors a
rotation measurement is held to are `factors.policy`'s."""


def rotation_between(camera, fa: Features, fb: Features, min_inliers: int = 30, tol_rad: float = math.radians(0.5)):
    """Heading change b - a of two images taken at one position (a pure rotation), or None.

    For a rotation about the vertical axis every matched ray's azimuth in the
    level ideal frame (atan2(x, z), x right) moves by the same angle:
    dtheta = median(azimuth_b - azimuth_a), refined on the matches within
    `tol_rad` of it. Exact for a pure rotation, where the planar two-view
    model is degenerate (`docs/decisions/0011-visual-odometry-legs.md`).
    Returns (dtheta_rad, sigma_rad, inliers).
    """
    m = match(fa, fb)
    if len(m) < min_inliers:
        return None
    pa, pb = m.points(fa, fb)
    ra, rb = camera.pixels_to_ideal_rays(pa), camera.pixels_to_ideal_rays(pb)
    d = np.arctan2(rb[:, 0], rb[:, 2]) - np.arctan2(ra[:, 0], ra[:, 2])
    d = wrap_angles(d)
    med = float(np.median(d))
    inl = np.abs(d - med) < tol_rad
    if int(inl.sum()) < min_inliers:
        return None
    di = d[inl]
    med = float(np.median(di))
    sig = 1.4826 * float(np.median(np.abs(di - med))) / math.sqrt(di.size)
    return med, max(sig, ROTATION_SPREAD_MIN_RAD), int(di.size)


@dataclass(frozen=True)
class VisualOdometryConfig:
    """Thresholds of `VisualOdometer`; the sigma floors of turns and legs are `factors.policy`'s."""

    downscale: int = 2
    """turn steps' features on the image shrunk by this factor (`frontend.features.extract`): 4x less
    detection time, rotations as good; legs keep full resolution (`docs/decisions/0011-visual-odometry-legs.md`)."""
    max_turn_step_deg: float = 30.0
    """turns go in steps of at most this, an image after each (the images of a 30-degree step overlap by
    more than half of the 65-degree field of view; the stop panoramas use the same step)."""
    min_leg_m: float = 0.2
    """straight legs shorter than this are not measured (too little baseline for the bearing)."""
    gate_sigmas: float = 3.0
    gate_floor_deg: float = 1.0
    """a vision answer is used when within gate_sigmas x the odometry's sigma plus this of odometry's own."""
    min_inliers: int = 30
    """a leg's relative pose needs this many inliers (the relocalisation's keyframes use 40, wrong poses were
    seen with up to ~14)."""


@dataclass
class VisualOdometryCounts:
    """What the odometer measured: turn steps and legs tried / added to the estimator."""

    turn_steps: int = 0
    turns_added: int = 0
    legs: int = 0
    legs_added: int = 0
    rejected: int = 0


class VisualOdometer:
    """`move(beta, d)` like a `Driver`, with the turn and the leg measured by vision (module docstring).

    `drv` moves and captures (the mission's counting proxy); `ctx` has `pose_key`, `camera`, `add`.
    The image at the current pose is kept, so consecutive moves share it.
    """

    def __init__(self, ctx, drv, config: VisualOdometryConfig | None = None, relpose_config=None):
        self.ctx = ctx
        self.drv = drv
        self.cfg = config or VisualOdometryConfig()
        # the odometry gate picks a leg's plane solution (`_leg`), so the answers carry no doubt for the
        # front end's own plane decision (`RelPoseConfig.doubt_plane_cost_p`, decision 0032): with it a leg
        # towards a wall weighed next to nothing and the heading drifted as odometry's (2.0 deg against 0.04)
        self.relpose_config = replace(relpose_config or RelPoseConfig(), doubt_plane_cost_p=0.0)
        self.counts = VisualOdometryCounts()
        self._last: tuple[NodeKey, np.ndarray, Features, bool] | None = None
        """(pose key, image, its features, at full resolution) of the latest image."""

    def _here(self, full: bool) -> tuple[NodeKey, Features]:
        """(pose key, features) of an image at the current pose: the kept one, else a new capture, its
        features at full resolution (`full`: a leg's end points) or shrunk by `downscale` (turn steps).
        A kept image is re-extracted at full resolution when a leg needs it (no new capture)."""
        key = self.ctx.pose_key
        if self._last is None or self._last[0] != key:
            img = self.drv.capture()
            self._last = (key, img, extract(img, downscale=1 if full else self.cfg.downscale), full)
        elif full and not self._last[3]:
            self._last = (key, self._last[1], extract(self._last[1]), True)
        return self._last[0], self._last[2]

    def _step(self, beta_rad: float, dist_m: float, full_before: bool, full_after: bool):
        ka, fa = self._here(full_before)
        rep = self.drv.move(beta_rad, dist_m)
        kb, fb = self._here(full_after)
        return rep, ka, fa, kb, fb

    def _gate_rad(self, sigma_rad: float) -> float:
        return self.cfg.gate_sigmas * float(sigma_rad) + math.radians(self.cfg.gate_floor_deg)

    def _add(self, meas: RelativePose) -> bool:
        try:
            self.ctx.add(meas)
            return True
        except (VisnavError, ValueError) as e:  # MeasurementError, MessageError, BusError: odometry stands
            log.debug("visual odometry %s->%s not added: %s", meas.from_key, meas.to_key, e)
            return False

    def move(self, beta_rad: float, dist_m: float):
        """Turn by beta (in measured steps), then travel d (measured); returns the last `MotionReport`."""
        c = self.cfg
        rep = None
        n = int(math.ceil(abs(beta_rad) / math.radians(c.max_turn_step_deg) - 1e-9)) if abs(beta_rad) > 1e-4 else 0
        leg = dist_m >= c.min_leg_m
        for i in range(n):
            # the last turn step's image starts the leg: full resolution then
            rep, ka, fa, kb, fb = self._step(beta_rad / n, 0.0, False, leg and i == n - 1)
            self.counts.turn_steps += 1
            rot = rotation_between(self.ctx.camera, fa, fb)
            if rot is None:
                continue
            dth, sig, _ = rot
            if abs(wrap_angle(dth - rep.beta_rad)) > self._gate_rad(rep.sigma_beta_rad):
                self.counts.rejected += 1
                log.debug("turn %s->%s: vision %.2f deg vs odometry %.2f deg: outside the gate", ka, kb,
                          math.degrees(dth), math.degrees(rep.beta_rad))
                continue
            self.counts.turns_added += self._add(
                rotation_measurement(ka, kb, dth, sig, MeasurementSource.DRIVE_VO_TURN))
        if dist_m > 0.0 or rep is None:
            rep, ka, fa, kb, fb = self._step(0.0, dist_m, leg, leg)
            if rep.dist_m >= c.min_leg_m:
                self.counts.legs += 1
                self._measure_leg(rep, ka, fa, kb, fb)
        return rep

    def _measure_leg(self, rep, ka: NodeKey, fa: Features, kb: NodeKey, fb: Features) -> None:
        """The leg's (bearing, dtheta) from the planar relative pose, the odometry choosing the solution.

        A leg drives towards a wall, so its images are often mostly one plane, where two planar motions
        fit: the estimate is then "ambiguous" with both in its diagnostics, or (when the plane test
        decides wrongly) valid and far off. Odometry knows the leg to a few degrees, so the one solution
        within the gate is used. The global fit's covariance is overconfident on the worst legs, hence
        the leg's sigma floors (`docs/decisions/0011-visual-odometry-legs.md`).
        """
        c = self.cfg
        try:
            _, rel = relpose_between(self.ctx.camera, fa, fb, config=self.relpose_config)
        except (VisnavError, ValueError) as e:  # the front end's errors, numpy's LinAlgError: no measurement
            log.debug("leg %s->%s: relative pose failed: %s", ka, kb, e)
            return
        if int(getattr(rel, "num_inliers", 0)) < c.min_inliers:
            return
        if rel.valid:
            if not rel.bearing_valid:  # no baseline seen (far scene): the leg's bearing is unobservable
                return
            sols = [rel]
        else:
            sols = list(rel.alternatives)  # each plane solution carries its own sigmas
        gate = self._gate_rad(rep.sigma_beta_rad)
        # a straight leg: travel along the heading after the turn, so bearing and dtheta are both the
        # leg's heading error (zero as commanded)
        near = [s for s in sols if math.isfinite(s.bearing_rad) and math.isfinite(s.dtheta_rad)
                and abs(wrap_angle(s.dtheta_rad - rep.beta_rad)) <= gate and abs(wrap_angle(s.bearing_rad)) <= gate]
        if len(near) != 1:
            self.counts.rejected += bool(sols)
            log.debug("leg %s->%s: %d of the solutions %s within the gate %.2f deg: not used", ka, kb, len(near),
                      [(round(math.degrees(s.bearing_rad), 2), round(math.degrees(s.dtheta_rad), 2)) for s in sols],
                      math.degrees(gate))
            return
        self.counts.legs_added += self._add(relative_pose_measurement(
            ka, kb, near[0], MeasurementSource.DRIVE_VO_LEG, use_bearing=True))


__all__ = ["VisualOdometer", "VisualOdometryConfig", "VisualOdometryCounts", "rotation_between"]
