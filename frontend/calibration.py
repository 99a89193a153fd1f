"""Camera mount tilt calibration as a closed loop over a `Driver` (math in `geometry/tilt.py`).

The robot turns in place in small steps (and makes short straight moves) at a
few spots; the relative rotations between the images, measured in the
physical camera frame (undistorted, no tilt), all share one axis: the robot's
rotation axis. Its direction in the camera frame gives pitch and roll, and
`camera.with_tilt(pitch, roll)` is the virtual level camera in which the planar
model of seed slides 13-15 holds. The straight moves add "translation is
horizontal" constraints. The loop returns the robot to its starting heading
at every spot.

Library code: no I/O; the driver is anything with `capture()` and `move()`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from frontend.driver import Driver
from frontend.geometry.general import estimate_general
from frontend.geometry.planar_essential import normalise_rays
from frontend.geometry.tilt import estimate_axis, estimate_pure_rotation, tilt_from_axis

log = logging.getLogger(__name__)

MAX_PLANAR_FLOOR_TILT_RAD = math.radians(0.1)
"""Floor tilt (`floor_tilt`) above which the planar model does not hold (see `TiltCalibration.planar_motion`).
Measured with the default calibration (3 moves of 0.3 m), 3 worlds x 3 seeds: ideal camera 0.006-0.021 deg,
realistic (0.3 deg floor jitter) 0.24-0.56 deg; 0.1 deg is 5x the ideal's largest, 0.4x the realistic's smallest."""


@dataclass(frozen=True)
class TiltCalibration:
    """Estimated mount tilt of the camera (see `frontend.camera.tilt_rotation` for the sign conventions).

    valid/reason: whether enough rotations were measured.
    pitch_rad, roll_rad: apply with `camera.with_tilt(pitch_rad, roll_rad)`.
    axis_c: (3,) the robot's up axis in the physical camera frame.
    residual_rad: RMS misfit of the rotations to one common axis.
    floor_tilt_rad: median over the straight moves of the angle by which the move's relative
        rotation turns the up axis (0 on a flat floor; the change of the floor's slope over the
        move otherwise); NaN when no move was measured. See `planar_motion`.
    """

    valid: bool
    reason: str
    pitch_rad: float
    roll_rad: float
    axis_c: np.ndarray
    num_rotations: int
    num_translations: int
    residual_rad: float
    floor_tilt_rad: float = math.nan

    @property
    def planar_motion(self) -> bool:
        """Whether the planar model holds on this floor: no straight move measured (nothing says it does
        not) or their floor tilt below `MAX_PLANAR_FLOOR_TILT_RAD`."""
        return not self.floor_tilt_rad > MAX_PLANAR_FLOOR_TILT_RAD

    def apply(self, camera):
        """The camera with this tilt (the front end's virtual level camera), marked non-planar when the
        floor tilts (`PinholeCamera.planar_motion`: every relative pose then takes the general estimate)."""
        return camera.with_tilt(self.pitch_rad, self.roll_rad).with_planar_motion(self.planar_motion)


def _default_matcher() -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    from frontend import features

    # each image of a spot is in up to three pairs: its features are kept by the image object (the
    # calibration holds its images while it runs, so an id is not reused)
    kept: dict[int, tuple[np.ndarray, features.Features]] = {}

    def feats(img: np.ndarray) -> features.Features:
        if id(img) not in kept:
            kept[id(img)] = (img, features.extract(img))
        return kept[id(img)][1]

    def match(img_a: np.ndarray, img_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fa, fb = feats(img_a), feats(img_b)
        m = features.match(fa, fb)
        return fa.keypoints_px[m.idx_a], fb.keypoints_px[m.idx_b]
    return match


def calibrate_tilt(driver: Driver, camera, *, step_rad: float = math.radians(12.0), steps: int = 3,
                   spots: int = 3, move_m: float = 0.3, turn_between_spots_rad: float = math.radians(110.0),
                   threshold_px: float = 1.5,
                   matcher: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None
                   ) -> TiltCalibration:
    """Drive in-place turns and straight moves, estimate the rotation axis, return the mount tilt.

    Args:
        driver: `capture()` / `move(beta, d)`.
        camera: the calibration as known (intrinsics + distortion; its tilt is ignored).
        step_rad, steps: each spot turns `steps` times by `step_rad`, then back.
        spots: number of places; between them the robot turns `turn_between_spots_rad` and moves `move_m`.
        matcher: (img_a, img_b) -> (px_a (M, 2), px_b (M, 2)); default SIFT from `frontend.features`.
    """
    cam0 = camera.with_tilt(0.0, 0.0)
    f = 0.5 * (cam0.fx_px + cam0.fy_px)
    match = matcher or _default_matcher()
    rotations: list[np.ndarray] = []
    translations: list[np.ndarray] = []
    move_rotations: list[np.ndarray] = []

    def rays(px):
        return cam0.pixels_to_ideal_rays(px)

    for spot in range(spots):
        imgs = [driver.capture()]
        for _ in range(steps):
            driver.move(step_rad, 0.0)
            imgs.append(driver.capture())
        pairs = [(k - 1, k) for k in range(1, len(imgs))] + [(0, k) for k in range(2, len(imgs))]
        for i, j in pairs:
            pa, pb = match(imgs[i], imgs[j])
            if pa.shape[0] < 15:
                continue
            fit = estimate_pure_rotation(rays(pa), rays(pb), threshold_px=threshold_px, focal_px=f, seed=spot)
            if fit.valid and fit.num_inliers >= 0.3 * pa.shape[0]:
                rotations.append(fit.R)
            else:
                # camera ahead of the rotation centre: the turn also translates it; use the 5-point model
                ra, rb = rays(pa), rays(pb)
                gen = estimate_general(normalise_rays(ra), normalise_rays(rb), threshold_px / f, focal_px=f)
                if gen.valid:
                    rotations.append(gen.R)
        driver.move(-steps * step_rad, 0.0)
        if move_m > 0:
            before = driver.capture()
            rep = driver.move(0.0, move_m)
            after = driver.capture()
            if rep.dist_m > 0.05:
                pa, pb = match(before, after)
                if pa.shape[0] >= 15:
                    gen = estimate_general(normalise_rays(rays(pa)), normalise_rays(rays(pb)), threshold_px / f,
                                           focal_px=f)
                    if gen.valid:
                        # centre of b in frame a: the motion direction, horizontal for the robot
                        translations.append(-gen.R.T @ gen.t)
                        move_rotations.append(gen.R)
        if spot + 1 < spots:
            driver.move(turn_between_spots_rad, 0.0)
            driver.move(0.0, move_m)
    if not rotations:
        return TiltCalibration(False, "no relative rotation could be measured (too few matches)", 0.0, 0.0,
                               np.array([0.0, -1.0, 0.0]), 0, len(translations), math.nan)
    est = estimate_axis(rotations, translations)
    pitch, roll = tilt_from_axis(est.axis_c)
    floor = floor_tilt(move_rotations, est.axis_c)
    log.info("tilt calibration: pitch %.3f deg, roll %.3f deg from %d rotations, %d moves (residual %.3f deg, "
             "floor tilt over the moves %.3f deg)", math.degrees(pitch), math.degrees(roll), est.num_rotations,
             est.num_translations, math.degrees(est.residual_rad), math.degrees(floor))
    return TiltCalibration(True, "", pitch, roll, est.axis_c, est.num_rotations, est.num_translations,
                           est.residual_rad, floor)


def floor_tilt(rotations: list[np.ndarray], axis_c: np.ndarray) -> float:
    """Median angle between the up axis and its image under each straight move's relative rotation (NaN: none).

    A robot driving straight on a flat floor does not rotate about any other axis than its own up
    axis, so R a = a; where the floor's slope changes along the move the camera pitches and rolls
    with it and R turns a by that change.
    """
    if not rotations:
        return math.nan
    a = np.asarray(axis_c, dtype=float)
    a = a / np.linalg.norm(a)
    ang = [math.acos(min(1.0, max(-1.0, float(a @ (R @ a))))) for R in rotations]
    return float(np.median(ang))
