"""The typed answer of the relative-pose pipeline: `RelativePoseEstimate`.

Body frame a (DESIGN.md): `bearing_rad` is the direction from optical centre a to optical centre b,
CCW from forward; `dtheta_rad` = heading_b - heading_a. Scale is unobservable.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger("frontend.geometry.relpose")


class MotionModel(str, enum.Enum):  # noqa: UP042  (StrEnum would change str() of a member)
    """Which motion model produced the estimate (a str, so `model == "planar"` keeps working)."""

    PLANAR = "planar"
    GENERAL = "general"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class PlanarAlternative:
    """One of the two planar motions of an ambiguous single-plane answer, with its own uncertainty.

    Same field names as `RelativePoseEstimate`, so it can stand in for the estimate wherever one
    solution is consumed (e.g. `factors.measurements.RelativePose.from_estimate`).
    """

    bearing_rad: float
    dtheta_rad: float
    sigma_bearing_rad: float
    sigma_dtheta_rad: float
    correlation: float
    num_inliers: int

    @property
    def covariance(self) -> np.ndarray:
        """(2, 2) covariance of (bearing_rad, dtheta_rad)."""
        return _covariance(self.sigma_bearing_rad, self.sigma_dtheta_rad, self.correlation)


@dataclass(frozen=True)
class RelativePoseEstimate:
    """Relative pose of image b seen from image a (body frame a), or why there is none.

    valid: a usable dtheta (and, if `bearing_valid`, bearing) was estimated. When False, the
        numbers (bearing, dtheta, sigmas) are NaN: an ambiguous single-plane answer carries its two
        solutions in `alternatives` instead.
    reason: "" when fully valid; otherwise what failed or what is partial
        (e.g. "pure rotation: bearing unobservable" with valid=True, bearing_valid=False).
    bearing_rad: direction from centre a to centre b, CCW from forward of a.
    dtheta_rad: heading_b - heading_a.
    sigma_*, correlation: from the Gauss-Newton covariance scaled by the estimated noise.
    inliers: indices into the input correspondences (input order, not `order`).
    model: `MotionModel.PLANAR` or `MotionModel.GENERAL` (the 5-point estimate).
    noise_px: pixel noise estimated from the inlier residuals.
    mismatch_llr: the drop of the truncated Sampson cost from the planar to the 5-DOF fit, in noise
        variances (NaN when not computed); diagnostics["mismatch_sigma_ratio"] is the deciding ratio.
    alternatives: the two planar solutions of an ambiguous single-plane answer, best guess first
        (empty otherwise).
    diagnostics: intermediate statistics for benchmarks; not part of the contract.
    """

    valid: bool
    reason: str
    bearing_rad: float
    dtheta_rad: float
    sigma_bearing_rad: float
    sigma_dtheta_rad: float
    correlation: float
    bearing_valid: bool
    inliers: np.ndarray
    num_inliers: int
    model: MotionModel
    noise_px: float = math.nan
    mismatch_llr: float = math.nan
    sac_iterations: int = 0
    alternatives: tuple[PlanarAlternative, ...] = ()
    diagnostics: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.model, MotionModel):
            object.__setattr__(self, "model", MotionModel(self.model))
        if not self.valid:
            for name in ("bearing_rad", "dtheta_rad", "sigma_bearing_rad", "sigma_dtheta_rad"):
                object.__setattr__(self, name, math.nan)
            object.__setattr__(self, "correlation", 0.0)
            object.__setattr__(self, "bearing_valid", False)

    @property
    def ambiguous(self) -> bool:
        """An invalid single-plane answer with two planar solutions."""
        return not self.valid and len(self.alternatives) > 0

    @property
    def covariance(self) -> np.ndarray:
        """(2, 2) covariance of (bearing_rad, dtheta_rad)."""
        return _covariance(self.sigma_bearing_rad, self.sigma_dtheta_rad, self.correlation)


RelativePoseResult = RelativePoseEstimate  # the former name


def _covariance(sb: float, sd: float, c: float) -> np.ndarray:
    return np.array([[sb * sb, c * sb * sd], [c * sb * sd, sd * sd]])


def invalid(reason: str, model: MotionModel = MotionModel.PLANAR, **kw) -> RelativePoseEstimate:
    """An invalid estimate (no numbers) with its reason."""
    log.debug("relative pose invalid: %s", reason)
    return RelativePoseEstimate(valid=False, reason=reason, bearing_rad=math.nan, dtheta_rad=math.nan,
                                sigma_bearing_rad=math.nan, sigma_dtheta_rad=math.nan, correlation=0.0,
                                bearing_valid=False, inliers=kw.pop("inliers", np.zeros(0, dtype=np.int64)),
                                num_inliers=kw.pop("num_inliers", 0), model=model, **kw)
