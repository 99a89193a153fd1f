"""Settings, records and results of closed-loop homing (`frontend.homing`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from frontend.driver import MotionReport
from frontend.geometry.relpose import RelativePoseEstimate, RelPoseConfig
from frontend.triplet import TripletConfig, TripletDistance
from visnav.errors import VisnavError


class HomingError(VisnavError, ValueError):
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
        step_back_to_target_behind: a target behind the robot's view is stepped back to (a half turn, the
            step, a turn back); False: always forward, within `max_view_offset_rad` (the thesis' step, a
            peer for `bench.homing_near`).
        confirm_dtheta_tol_rad: a map localisation inside the tolerances is accepted only if the
            two-view pose to the target image sees no parallax or agrees on the heading change within
            this (+ 3 of its sigmas) (`_Session.confirm_at_goal`); else the map is dropped and the loop
            steps again.
        undershoot_m, undershoot_frac: every travel stops this much short of the estimate
            (about two odometry sigmas), so the residual is usually ahead of the robot.
        triplet: slide-18 search settings.
        relpose_config: passed to the two-view estimator.
        allow_reverse: the driver accepts negative travel (short corrections behind the robot
            then need no half turn); `SimRobot` does not.
        closed_loop: False = stop after the first approach (odometry alone from the first
            triplet estimate; a peer for the benchmark).
        max_map_rms_px: a map localisation whose residual RMS exceeds this does not fit the map
            (a map triangulated from a wrong triplet): it is rejected and the map dropped, so the next
            triplet step builds a new one (the RMS curves: `docs/decisions/0006-homing-map-misfit-gate.md`).
        residual_sigma_scale: the reported residual's covariance is the map resection's times this
            squared: the resection treats the map points as exact and the keypoint errors as independent,
            so alone it claims too little (same record).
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
    relpose_config: RelPoseConfig | None = None
    allow_reverse: bool = False
    closed_loop: bool = True
    max_failures: int = 3
    tilt_sigma_rad: float | None = math.radians(1.0)
    max_view_offset_rad: float = math.radians(25.0)
    step_back_to_target_behind: bool = True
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
    relpose: RelativePoseEstimate | None = None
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
        goal_overlap: a success: the share of the target image's features above the horizon that reappear in
            place in the final image (`frontend.target_match.view_overlap`); NaN otherwise. A look-alike (the
            same texture elsewhere) arrives with a small share.
    """

    success: bool
    reason: str
    steps: int
    residual: tuple[float, float, float]
    residual_cov: np.ndarray
    records: tuple[HomingStep, ...]
    images_taken: int
    goal_overlap: float = math.nan

