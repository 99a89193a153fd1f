"""Measurements -> GTSAM built-in factors (seed slides 11-18, 30-34; DESIGN.md).

All factors are GTSAM's C++ built-ins (a Python CustomFactor is 4-50x slower,
GOTCHAS.md):

- `OdometryStep`     -> BetweenFactorPose2, noise V M V^T of slide 32 in the
                        factor's tangent space (`odometry.tangent_covariance`).
- `RelativePose`     -> bearing + relative heading, see below.
- `Range`            -> RangeFactorPose2 (triplet distance, slides 16-18).
- `PoseCoincidence`  -> BetweenFactorPose2 ("target reached", slide 33, and
                        "back at the reference", slide 34).
- `PosePrior`        -> PriorFactorPose2.
Vision factors (relative pose, range, coincidence) get a robust M-estimator
(Huber by default); odometry and priors stay Gaussian.

The two-view measurement z = (bearing_ab, dtheta) with 2x2 covariance C is
written with three built-ins whose errors are three linear forms of z:

    BearingFactorPose2(a -> b)  measures  bearing_ab                       (e1)
    BearingFactorPose2(b -> a)  measures  bearing_ba = bearing_ab - dtheta + pi  (e1 - e2)
    BetweenFactorPose2(a, b) with precisions (0, 0, w)  measures  dtheta   (e2)

(bearing_ba identity is exact geometry, not a linearisation.) The joint
information C^-1 = [[I11, I12], [I12, I22]] equals
w1 e1e1^T + w2 (e1-e2)(e1-e2)^T + w3 e2e2^T exactly when I12 <= 0 and the
matrix is diagonally dominant, which covers moderately positively correlated
bearing and heading; the correlation is then kept exactly. Otherwise a part
w2 of (e1-e2) is taken and the remainder is bounded from below by its
diagonal scaled by (1 - |r|) (r = its correlation), which is conservative
(never more information than measured); w2 is chosen to maximise the
determinant of the resulting information. The heading-only BetweenFactorPose2 with zero x/y
precision was measured to give the same estimate and marginals as one with
loose (1e4 m) x/y sigmas and needs no arbitrary number.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import odometry
from factors.keys import to_gtsam
from factors.measurements import (
    Measurement,
    MeasurementError,
    OdometryStep,
    PoseCoincidence,
    PosePrior,
    Range,
    RelativePose,
    check_covariance,
)

_MIN_WEIGHT_FRACTION = 1e-9  # weights below this fraction of the largest are dropped (no information)


class RobustKind(enum.Enum):
    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"


@dataclass(frozen=True)
class FactorConfig:
    """How measurements become factors.

    robust: M-estimator on vision factors. robust_k: its threshold on the
    whitened error norm for factors of dimension 1, 2, 3. GTSAM applies the
    loss to the norm of the whole whitened error, so one threshold for all
    dimensions would down-weight most inliers of a 3-D factor (the mean norm
    of a 3-D standard normal is 1.6); the defaults are sqrt(chi2_d(0.95)):
    95 % of Gaussian inliers keep full weight in every dimension.
    """

    odometry_model: odometry.OdometryModel = field(default_factory=odometry.OdometryModel)
    robust: RobustKind = RobustKind.HUBER
    robust_k: tuple[float, float, float] = (1.960, 2.448, 2.795)

    def __post_init__(self) -> None:
        if not isinstance(self.robust, RobustKind):
            raise MeasurementError(f"FactorConfig.robust must be a RobustKind, got {self.robust!r}")
        if len(self.robust_k) != 3 or not all(math.isfinite(k) and k > 0 for k in self.robust_k):
            raise MeasurementError(f"FactorConfig.robust_k must be three thresholds > 0, got {self.robust_k!r}")


# ------------------------------------------------------------------ helpers
def pose_tangent_covariance(pose_xyt: tuple[float, float, float], cov_xyt: np.ndarray) -> np.ndarray:
    """Covariance over (x, y, theta) coordinates -> GTSAM local coordinates at that pose.

    actual = p * Expmap(xi) moves the translation by R(theta) xi_t, so
    xi = blockdiag(R(theta)^T, 1) delta (first order).
    """
    c, s = math.cos(pose_xyt[2]), math.sin(pose_xyt[2])
    A = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out = A @ np.asarray(cov_xyt, dtype=float) @ A.T
    return 0.5 * (out + out.T)


def gaussian(cov: np.ndarray, name: str) -> gtsam.noiseModel.Base:
    """Full-covariance Gaussian noise model, refusing non-finite / non-PD input."""
    c = check_covariance(name, cov, np.asarray(cov).shape[0])
    return gtsam.noiseModel.Gaussian.Covariance(c)


def robustify(model: gtsam.noiseModel.Base, config: FactorConfig, dim: int | None = None) -> gtsam.noiseModel.Base:
    """Wrap `model` in the configured M-estimator; `dim`: effective error dimension (default model.dim())."""
    if config.robust is RobustKind.NONE:
        return model
    k = config.robust_k[min(max(dim or model.dim(), 1), 3) - 1]
    if config.robust is RobustKind.HUBER:
        est = gtsam.noiseModel.mEstimator.Huber.Create(k)
    else:
        est = gtsam.noiseModel.mEstimator.Cauchy.Create(k)
    return gtsam.noiseModel.Robust.Create(est, model)


def split_bearing_heading_information(cov: np.ndarray) -> tuple[float, float, float]:
    """Weights (w1, w2, w3) of bearing_ab, bearing_ba, dtheta for a (bearing, dtheta) covariance.

    Exact (w1 e1e1^T + w2 uu^T + w3 e2e2^T == C^-1, u = e1 - e2) when possible,
    otherwise a conservative lower bound; see the module docstring.
    """
    C = check_covariance("RelativePose covariance", cov, 2)
    info = np.linalg.inv(C)
    var_u = C[0, 0] + C[1, 1] - 2.0 * C[0, 1]  # variance of bearing - dtheta
    w2_max = 1.0 / var_u  # beyond this, info - w2 u u^T is not PSD
    w2_exact = max(0.0, min(-info[0, 1], w2_max))
    best: tuple[float, tuple[float, float, float]] | None = None
    # Exact split if w2_exact leaves a diagonal remainder; otherwise the conservative split with the
    # largest information determinant over a small grid (cheap: 2x2 algebra per measurement).
    for w2 in [w2_exact, *np.linspace(0.0, w2_max, 33)]:
        rem = info - w2 * np.array([[1.0, -1.0], [-1.0, 1.0]])
        a, b, c = rem[0, 0], rem[1, 1], rem[0, 1]
        if a <= 0.0 or b <= 0.0:
            w1, w3 = max(a, 0.0) * (c == 0.0), max(b, 0.0) * (c == 0.0)
        else:
            r = min(1.0, abs(c) / math.sqrt(a * b))
            w1, w3 = a * (1.0 - r), b * (1.0 - r)
        approx = np.array([[w1 + w2, -w2], [-w2, w2 + w3]])
        score = float(np.linalg.det(approx))
        if best is None or score > best[0] * (1.0 + 1e-12):
            best = (score, (float(w1), float(w2), float(w3)))
    assert best is not None
    weights = best[1]
    top = max(weights)
    return tuple(w if w > _MIN_WEIGHT_FRACTION * top else 0.0 for w in weights)  # type: ignore[return-value]


def heading_factor(a: int, b: int, dtheta_rad: float, sigma_rad: float, config: FactorConfig) -> gtsam.NonlinearFactor:
    """BetweenFactorPose2 constraining only theta_b - theta_a (zero precision on x, y)."""
    model = gtsam.noiseModel.Diagonal.Precisions(np.array([0.0, 0.0, 1.0 / sigma_rad**2]))
    return gtsam.BetweenFactorPose2(a, b, gtsam.Pose2(0.0, 0.0, dtheta_rad), robustify(model, config, dim=1))


def bearing_factor(a: int, b: int, bearing_rad: float, sigma_rad: float, config: FactorConfig) -> gtsam.NonlinearFactor:
    model = gtsam.noiseModel.Isotropic.Sigma(1, sigma_rad)
    return gtsam.BearingFactorPose2(a, b, gtsam.Rot2(bearing_rad), robustify(model, config))


# ------------------------------------------------------------------ builder
def odometry_factor(m: OdometryStep, config: FactorConfig) -> gtsam.NonlinearFactor:
    cov = odometry.tangent_covariance(m.beta_rad, m.dist_m, m.sigma_beta_rad, m.sigma_dist_m, config.odometry_model)
    return gtsam.BetweenFactorPose2(
        to_gtsam(m.from_key),
        to_gtsam(m.to_key),
        odometry.relative_pose(m.beta_rad, m.dist_m),
        gaussian(cov, "odometry covariance"),
    )


def relative_pose_factors(m: RelativePose, config: FactorConfig,
                          use_bearing: bool = True) -> list[gtsam.NonlinearFactor]:
    """Bearing a->b, bearing b->a and heading factors (see module docstring); heading only if no bearing."""
    a, b = to_gtsam(m.from_key), to_gtsam(m.to_key)
    if not (m.bearing_valid and use_bearing):
        return [heading_factor(a, b, m.dtheta_rad, m.sigma_dtheta_rad, config)]
    w1, w2, w3 = split_bearing_heading_information(m.covariance)
    out: list[gtsam.NonlinearFactor] = []
    if w1 > 0.0:
        out.append(bearing_factor(a, b, m.bearing_rad, 1.0 / math.sqrt(w1), config))
    if w2 > 0.0:
        out.append(bearing_factor(b, a, m.bearing_rad - m.dtheta_rad + math.pi, 1.0 / math.sqrt(w2), config))
    if w3 > 0.0:
        out.append(heading_factor(a, b, m.dtheta_rad, 1.0 / math.sqrt(w3), config))
    return out


def range_factor(m: Range, config: FactorConfig) -> gtsam.NonlinearFactor:
    model = robustify(gtsam.noiseModel.Isotropic.Sigma(1, m.sigma_m), config)
    return gtsam.RangeFactorPose2(to_gtsam(m.from_key), to_gtsam(m.to_key), m.dist_m, model)


def coincidence_factor(m: PoseCoincidence, config: FactorConfig) -> gtsam.NonlinearFactor:
    residual = (m.dx_m, m.dy_m, m.dtheta_rad)
    cov = pose_tangent_covariance(residual, m.covariance_matrix)
    return gtsam.BetweenFactorPose2(
        to_gtsam(m.from_key), to_gtsam(m.to_key), gtsam.Pose2(*residual),
        robustify(gaussian(cov, "coincidence covariance"), config)
    )


def prior_factor(m: PosePrior) -> gtsam.NonlinearFactor:
    """Prior; `m.covariance` is over world (x, y, theta) and converted to the prior's tangent space."""
    pose = (m.x_m, m.y_m, m.theta_rad)
    cov = pose_tangent_covariance(pose, m.covariance_matrix)
    return gtsam.PriorFactorPose2(to_gtsam(m.key), gtsam.Pose2(*pose), gaussian(cov, "prior covariance"))


def build_factors(m: Measurement, config: FactorConfig, use_bearing: bool = True) -> list[gtsam.NonlinearFactor]:
    """The GTSAM factors for one measurement (1 to 3 factors)."""
    if isinstance(m, OdometryStep):
        return [odometry_factor(m, config)]
    if isinstance(m, RelativePose):
        return relative_pose_factors(m, config, use_bearing)
    if isinstance(m, Range):
        return [range_factor(m, config)]
    if isinstance(m, PoseCoincidence):
        return [coincidence_factor(m, config)]
    if isinstance(m, PosePrior):
        return [prior_factor(m)]
    raise MeasurementError(f"unknown measurement type {type(m).__name__}")


def measurement_keys(m: Measurement) -> tuple:
    """The NodeKeys a measurement touches."""
    if isinstance(m, PosePrior):
        return (m.key,)
    return (m.from_key, m.to_key)
