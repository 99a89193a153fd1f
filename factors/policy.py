"""The one seam between front-end relative-pose estimates and `factors` measurements.

Every producer (stop relocalisation, visual odometry, the room scan, homing arrivals) names its
`MeasurementSource`; `MEASUREMENT_FLOORS` is the only table of the sigma floors a source's estimates
are held to before they become factors (a front end's claimed sigma can be far tighter than its
real spread). The adapters `relative_pose_measurement`, `rotation_measurement` and
`coincidence_measurement` apply them. Why each floor has its value: the decision records linked in
the table's comments.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from factors.measurements import NodeKey, PoseCoincidence, RelativePose

if TYPE_CHECKING:
    from frontend.geometry.relpose import PlanarAlternative, RelativePoseEstimate


class MeasurementSource(enum.Enum):
    """Who measured a relative pose (one row of `MEASUREMENT_FLOORS` each)."""

    STOP_RELOC_KEYFRAME = "stop_reloc_keyframe"
    """a stop image against a keyframe of similar heading (`service.mission.reloc`)."""
    STOP_RELOC_PANORAMA = "stop_reloc_panorama"
    """consecutive images of one stop: a pure rotation."""
    DRIVE_VO_TURN = "drive_vo_turn"
    """one step of a turn measured by vision (`service.mission.visual_odometry`): a pure rotation."""
    DRIVE_VO_LEG = "drive_vo_leg"
    """a straight leg measured by the planar relative pose of its end images."""
    ROOM_SCAN_HEADING_LINK = "room_scan_heading_link"
    """consecutive heading images of the room scan, 1-3 cm apart (`service.mission.room_scan`)."""
    ROOM_SCAN_STEREO = "room_scan_stereo"
    """the two images of one stereo pair of the room scan (a sideways step)."""
    HOMING = "homing"
    """'target reached' / 'back at the reference': the homing residual (`PoseCoincidence`)."""


@dataclass(frozen=True)
class SigmaFloor:
    """Floors of one source: 1-sigma of bearing and dtheta (rad), and the variance added to a coincidence
    residual's (dx, dy, dtheta) covariance (m^2, m^2, rad^2)."""

    bearing_rad: float = 0.0
    dtheta_rad: float = 0.0
    coincidence_var: tuple[float, float, float] = (0.0, 0.0, 0.0)


MEASUREMENT_FLOORS: dict[MeasurementSource, SigmaFloor] = {
    # docs/decisions/0010-stop-relocalisation.md
    MeasurementSource.STOP_RELOC_KEYFRAME: SigmaFloor(bearing_rad=math.radians(0.5), dtheta_rad=math.radians(0.1)),
    MeasurementSource.STOP_RELOC_PANORAMA: SigmaFloor(dtheta_rad=math.radians(0.1)),
    # docs/decisions/0011-visual-odometry-legs.md
    MeasurementSource.DRIVE_VO_TURN: SigmaFloor(dtheta_rad=math.radians(0.1)),
    MeasurementSource.DRIVE_VO_LEG: SigmaFloor(bearing_rad=math.radians(0.5), dtheta_rad=math.radians(0.3)),
    # docs/decisions/0012-heading-link-sigma-floor.md
    MeasurementSource.ROOM_SCAN_HEADING_LINK: SigmaFloor(bearing_rad=2e-3, dtheta_rad=math.radians(0.5)),
    MeasurementSource.ROOM_SCAN_STEREO: SigmaFloor(bearing_rad=2e-3, dtheta_rad=2e-4),
    MeasurementSource.HOMING: SigmaFloor(coincidence_var=(1e-6, 1e-6, 1e-7)),
}


@dataclass(frozen=True)
class MeasurementPolicy:
    """The floors every producer's measurements are held to (default: `MEASUREMENT_FLOORS`)."""

    floors: dict[MeasurementSource, SigmaFloor] | None = None

    def floor(self, source: MeasurementSource) -> SigmaFloor:
        table = MEASUREMENT_FLOORS if self.floors is None else self.floors
        return table[source]


DEFAULT_POLICY = MeasurementPolicy()

MAX_CORRELATION = 0.99
"""the (bearing, dtheta) correlation kept within +-this (a correlation of 1 is a singular covariance)."""


def relative_pose_measurement(from_key: NodeKey, to_key: NodeKey, est: RelativePoseEstimate | PlanarAlternative,
                              source: MeasurementSource, use_bearing: bool,
                              policy: MeasurementPolicy = DEFAULT_POLICY) -> RelativePose:
    """A front end's planar relative pose a -> b as a `RelativePose`, its sigmas floored for `source`.

    `est` is a valid estimate or one plane solution of an ambiguous one (each carries its own
    sigmas). Without the bearing only dtheta counts (bearing 0, sigma 1, no correlation).
    Raises `MeasurementError` for a non-finite estimate.
    """
    fl = policy.floor(source)
    b, d = float(est.bearing_rad), float(est.dtheta_rad)
    cov = est.covariance
    sd = max(math.sqrt(float(cov[1, 1])), fl.dtheta_rad)
    if not use_bearing:
        return RelativePose(from_key, to_key, bearing_rad=0.0, dtheta_rad=d, sigma_bearing_rad=1.0,
                            sigma_dtheta_rad=sd, correlation=0.0, bearing_valid=False)
    return RelativePose(from_key, to_key, bearing_rad=b, dtheta_rad=d,
                        sigma_bearing_rad=max(math.sqrt(float(cov[0, 0])), fl.bearing_rad), sigma_dtheta_rad=sd,
                        correlation=float(np.clip(est.correlation, -MAX_CORRELATION, MAX_CORRELATION)),
                        bearing_valid=True)


def rotation_measurement(from_key: NodeKey, to_key: NodeKey, dtheta_rad: float, sigma_rad: float,
                         source: MeasurementSource, policy: MeasurementPolicy = DEFAULT_POLICY) -> RelativePose:
    """A pure rotation b - a (two images from one position) as a dtheta-only `RelativePose`, sigma floored."""
    return RelativePose(from_key, to_key, bearing_rad=0.0, dtheta_rad=dtheta_rad, sigma_bearing_rad=1.0,
                        sigma_dtheta_rad=max(sigma_rad, policy.floor(source).dtheta_rad), correlation=0.0,
                        bearing_valid=False)


COINCIDENCE_UNKNOWN_COV = np.diag([1e-4, 1e-4, 1e-5])
"""stands in for a homing residual covariance with non-finite entries."""


def coincidence_measurement(from_key: NodeKey, to_key: NodeKey, residual, residual_cov,
                            source: MeasurementSource = MeasurementSource.HOMING,
                            policy: MeasurementPolicy = DEFAULT_POLICY) -> PoseCoincidence:
    """Pose `from_key` = node `to_key` up to the residual (dx, dy, dtheta): its covariance symmetrised, the
    source's variance added, made positive definite."""
    c = np.asarray(residual_cov, float).reshape(3, 3)
    if not np.all(np.isfinite(c)):
        c = COINCIDENCE_UNKNOWN_COV
    c = 0.5 * (c + c.T) + np.diag(policy.floor(source).coincidence_var)
    w, v = np.linalg.eigh(c)
    dx, dy, dth = (float(r) for r in residual)
    return PoseCoincidence(from_key, to_key, dx_m=dx, dy_m=dy, dtheta_rad=dth,
                           covariance=(v * np.maximum(w, 1e-9)) @ v.T)


__all__ = ["MeasurementSource", "SigmaFloor", "MEASUREMENT_FLOORS", "MeasurementPolicy", "DEFAULT_POLICY",
           "relative_pose_measurement", "rotation_measurement", "coincidence_measurement"]
