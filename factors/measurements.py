"""Measurement types: the contract between the front end, the bus and the estimator.

Every measurement names the graph nodes it constrains with a `NodeKey`: robot
poses X(k), the reference pose R (seed slide 30) and target poses T(i). They
are frozen dataclasses, validated on construction, so a NaN or a
non-positive-definite covariance is refused with a clear `MeasurementError`
before it can reach GTSAM. Front-end estimates become measurements through
`factors.policy` (the sigma floors of every source in one table).

Conventions (DESIGN.md): metres, radians, poses (x, y, theta) with theta CCW
from +x; relative quantities are expressed in the body frame of `from_key`.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

import numpy as np

from visnav.errors import VisnavError


class MeasurementError(VisnavError, ValueError):
    """A measurement is malformed: non-finite value, bad sigma, bad covariance, bad key."""


class NodeKind(enum.Enum):
    ROBOT = "x"
    REFERENCE = "r"
    TARGET = "t"


_KEY_RE = re.compile(r"^([xrt])(\d+)$")


@dataclass(frozen=True, order=True)
class NodeKey:
    """One pose node of the factor graph; `str()` gives its wire form, e.g. 'x12', 'r0', 't3'."""

    kind: NodeKind
    index: int

    def __post_init__(self) -> None:
        if not isinstance(self.kind, NodeKind):
            raise MeasurementError(f"NodeKey.kind must be a NodeKind, got {self.kind!r}")
        if not isinstance(self.index, (int, np.integer)) or isinstance(self.index, bool) or self.index < 0:
            raise MeasurementError(f"NodeKey.index must be a non-negative int, got {self.index!r}")

    def __str__(self) -> str:
        return f"{self.kind.value}{self.index}"

    @classmethod
    def parse(cls, text: str) -> NodeKey:
        m = _KEY_RE.match(text or "")
        if not m:
            raise MeasurementError(f"bad node key {text!r}: expected 'x<k>', 'r<k>' or 't<k>'")
        return cls(NodeKind(m.group(1)), int(m.group(2)))


def robot(k: int) -> NodeKey:
    return NodeKey(NodeKind.ROBOT, int(k))


def target(i: int) -> NodeKey:
    return NodeKey(NodeKind.TARGET, int(i))


REFERENCE = NodeKey(NodeKind.REFERENCE, 0)


# ----------------------------------------------------------------- validation
def check_finite(name: str, *values: float) -> None:
    for v in values:
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
            raise MeasurementError(f"{name} must be a finite number, got {v!r}")


def check_sigma(name: str, value: float) -> None:
    check_finite(name, value)
    if value <= 0.0:
        raise MeasurementError(f"{name} must be > 0, got {value!r}")


def check_covariance(name: str, cov: np.ndarray, dim: int) -> np.ndarray:
    """Return `cov` as a (dim, dim) float array or raise: finite, symmetric, positive definite."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (dim, dim):
        raise MeasurementError(f"{name} must be {dim}x{dim}, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise MeasurementError(f"{name} has non-finite entries")
    if not np.allclose(c, c.T, rtol=1e-6, atol=1e-12):
        raise MeasurementError(f"{name} is not symmetric")
    try:
        np.linalg.cholesky(c)
    except np.linalg.LinAlgError:
        raise MeasurementError(f"{name} is not positive definite (eigenvalues {np.linalg.eigvalsh(c)})") from None
    return c


def _check_keys(a: NodeKey, b: NodeKey) -> None:
    if not isinstance(a, NodeKey) or not isinstance(b, NodeKey):
        raise MeasurementError(f"keys must be NodeKey, got {a!r}, {b!r}")
    if a == b:
        raise MeasurementError(f"a measurement must join two different nodes, got {a} twice")


def _as_tuple_cov(cov) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in np.asarray(cov, dtype=float))


# --------------------------------------------------------------- measurements
@dataclass(frozen=True)
class OdometryStep:
    """The thesis' motion (seed slide 32): rotate `beta_rad`, then travel `dist_m` forward.

    `sigma_beta_rad` and `sigma_dist_m` are the standard deviations of the two
    (independent) motion components: M = diag(sigma_d^2, sigma_beta^2).
    """

    from_key: NodeKey
    to_key: NodeKey
    beta_rad: float
    dist_m: float
    sigma_beta_rad: float
    sigma_dist_m: float

    def __post_init__(self) -> None:
        _check_keys(self.from_key, self.to_key)
        check_finite("OdometryStep.beta_rad", self.beta_rad)
        check_finite("OdometryStep.dist_m", self.dist_m)
        check_sigma("OdometryStep.sigma_beta_rad", self.sigma_beta_rad)
        check_sigma("OdometryStep.sigma_dist_m", self.sigma_dist_m)


@dataclass(frozen=True)
class RelativePose:
    """Two-view planar relative pose (seed slides 11-15), in the body frame of `from_key`.

    `bearing_rad`: direction from centre `from` to centre `to`, CCW from forward.
    `dtheta_rad`: heading(to) - heading(from). Correlation between the two from
    the refinement's covariance. When `bearing_valid` is False (pure rotation,
    zero baseline) only dtheta is used.
    """

    from_key: NodeKey
    to_key: NodeKey
    bearing_rad: float
    dtheta_rad: float
    sigma_bearing_rad: float
    sigma_dtheta_rad: float
    correlation: float = 0.0
    bearing_valid: bool = True

    def __post_init__(self) -> None:
        _check_keys(self.from_key, self.to_key)
        check_finite("RelativePose.bearing_rad", self.bearing_rad)
        check_finite("RelativePose.dtheta_rad", self.dtheta_rad)
        check_sigma("RelativePose.sigma_bearing_rad", self.sigma_bearing_rad)
        check_sigma("RelativePose.sigma_dtheta_rad", self.sigma_dtheta_rad)
        check_finite("RelativePose.correlation", self.correlation)
        if not -1.0 < self.correlation < 1.0:
            raise MeasurementError(f"RelativePose.correlation must be in (-1, 1), got {self.correlation}")

    @property
    def covariance(self) -> np.ndarray:
        """(2, 2) covariance of (bearing, dtheta)."""
        sb, st, r = self.sigma_bearing_rad, self.sigma_dtheta_rad, self.correlation
        return np.array([[sb * sb, r * sb * st], [r * sb * st, st * st]])


@dataclass(frozen=True)
class Range:
    """Distance between two camera centres from an image triplet (seed slides 16-18)."""

    from_key: NodeKey
    to_key: NodeKey
    dist_m: float
    sigma_m: float

    def __post_init__(self) -> None:
        _check_keys(self.from_key, self.to_key)
        check_finite("Range.dist_m", self.dist_m)
        if self.dist_m < 0.0:
            raise MeasurementError(f"Range.dist_m must be >= 0, got {self.dist_m}")
        check_sigma("Range.sigma_m", self.sigma_m)


@dataclass(frozen=True)
class PoseCoincidence:
    """'Target reached' / 'back at the reference' (seed slides 33-34).

    The robot pose `from_key` equals the node `to_key` up to the small residual
    `(dx_m, dy_m, dtheta_rad)` measured between the current image and the
    node's image, expressed in the frame of `from_key`, with a (3, 3)
    covariance over (dx, dy, dtheta).
    """

    from_key: NodeKey
    to_key: NodeKey
    dx_m: float
    dy_m: float
    dtheta_rad: float
    covariance: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        _check_keys(self.from_key, self.to_key)
        check_finite("PoseCoincidence residual", self.dx_m, self.dy_m, self.dtheta_rad)
        c = check_covariance("PoseCoincidence.covariance", np.asarray(self.covariance, dtype=float), 3)
        object.__setattr__(self, "covariance", _as_tuple_cov(c))

    @property
    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, dtype=float)


@dataclass(frozen=True)
class PosePrior:
    """An absolute prior on one node, e.g. the reference pose anchored at the origin."""

    key: NodeKey
    x_m: float
    y_m: float
    theta_rad: float
    covariance: tuple[tuple[float, ...], ...]

    def __post_init__(self) -> None:
        if not isinstance(self.key, NodeKey):
            raise MeasurementError(f"PosePrior.key must be a NodeKey, got {self.key!r}")
        check_finite("PosePrior pose", self.x_m, self.y_m, self.theta_rad)
        c = check_covariance("PosePrior.covariance", np.asarray(self.covariance, dtype=float), 3)
        object.__setattr__(self, "covariance", _as_tuple_cov(c))

    @property
    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, dtype=float)


Measurement = OdometryStep | RelativePose | Range | PoseCoincidence | PosePrior
