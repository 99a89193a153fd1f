"""The thesis' EKF (seed slides 30-34), kept as a faithful baseline over the same measurement stream.

State: the current robot pose P plus the saved poses (targets T(i), and for a
target seen but not yet reached, the pose P_J of the image J that matched it),
all in the reference frame; R is the origin and known exactly (slide 30: the
robot returns to the reference pose after each exploration).

- Predict (slides 31-32): P' = f(P, d, beta), Sigma' = G Sigma G^T + V M V^T,
  G and V from `factors.odometry.jacobians_G_V` (plus the same tiny floor the
  factor graph uses, so both see the same step noise).
- Target first matched (a RelativePose from the current pose to an unknown
  target, slide 33): save J = a copy of the current pose in the state (so its
  correlation with P is kept: "from then on the covariance is calculated
  relative to P_J") and the measured angle.
- Target reached (PoseCoincidence current -> unknown target): T = P * residual
  joins the state; observation I: the angle from J to the target (bearing and
  heading between image J and the target image) updates T (and P) with the
  covariance relative to P_J; J is dropped.
- Observation II (slides 34-35): a PoseCoincidence current -> R (back at the
  reference) is a relative-pose observation; through the cross-covariances it
  improves the saved target poses the path started from.
- A target reached again (graph building, slide 35) re-localises the robot on
  the saved target (`RevisitMode.RELOCALIZE`, the thesis) or, as a stronger
  variant, updates both jointly (`RevisitMode.JOINT`, EKF-SLAM).

What the thesis' filter has no observation for is IGNORED with a reason:
relative poses to known targets or between images that are not the current
one, ranges, priors on nodes other than the current pose. That difference, and
the single linearisation, is what iSAM2 is measured against (bench/backend.py).
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors import odometry
from factors.estimator import AddResult, AddStatus
from factors.keys import to_gtsam
from factors.measurements import (
    REFERENCE,
    Measurement,
    NodeKey,
    NodeKind,
    OdometryStep,
    PoseCoincidence,
    PosePrior,
    Range,
    RelativePose,
)
from factors.results import PoseQueries
from visnav.se2 import wrap_angle

log = logging.getLogger(__name__)


class RevisitMode(enum.Enum):
    """What a 'target reached' on a target already saved does.

    RELOCALIZE (the thesis): the robot is at the saved target, so its pose is
    re-set from P_T (keeping the correlation); the target itself is only
    improved by observation II, the path back to the reference (slide 34).
    JOINT: a full EKF update of robot and target (EKF-SLAM over the targets),
    a stronger filter than the thesis describes, reported beside it.
    """

    RELOCALIZE = "relocalize"
    JOINT = "joint"


@dataclass(frozen=True)
class EkfConfig:
    odometry_model: odometry.OdometryModel = field(default_factory=odometry.OdometryModel)
    revisit: RevisitMode = RevisitMode.RELOCALIZE


def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def between_coords(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(h (3,), d h/d a (3, 3), d h/d b (3, 3)) of b in a's frame over coordinates (x, y, theta)."""
    Rt = _rot(a[2]).T
    dt = b[:2] - a[:2]
    h = np.array([*(Rt @ dt), wrap_angle(b[2] - a[2])])
    c, s = math.cos(a[2]), math.sin(a[2])
    dRt = np.array([[-s, c], [-c, -s]])  # d R(theta)^T / d theta
    Ha = np.zeros((3, 3))
    Ha[:2, :2] = -Rt
    Ha[:2, 2] = dRt @ dt
    Ha[2, 2] = -1.0
    Hb = np.zeros((3, 3))
    Hb[:2, :2] = Rt
    Hb[2, 2] = 1.0
    return h, Ha, Hb


def inverse_coords(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r^-1 (3,), d r^-1 / d r (3, 3)) over coordinates."""
    x, y, th = (float(v) for v in r)
    c, s = math.cos(th), math.sin(th)
    inv = np.array([-(c * x + s * y), -(-s * x + c * y), wrap_angle(-th)])
    J = np.array([[-c, -s, s * x - c * y], [s, -c, c * x + s * y], [0.0, 0.0, -1.0]])
    return inv, J


def compose_coords(a: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a * r (3,), d/d a, d/d r) over coordinates."""
    R = _rot(a[2])
    out = np.array([*(a[:2] + R @ r[:2]), wrap_angle(a[2] + r[2])])
    c, s = math.cos(a[2]), math.sin(a[2])
    Ja = np.eye(3)
    Ja[:2, 2] = np.array([[-s, -c], [c, -s]]) @ r[:2]
    Jr = np.eye(3)
    Jr[:2, :2] = R
    return out, Ja, Jr


class ThesisEKF(PoseQueries):
    """EKF over [current pose, saved poses...] fed the same measurements as the Estimator."""

    CURRENT = "current"

    def __init__(self, config: EkfConfig | None = None) -> None:
        self.config = config or EkfConfig()
        self.x = np.zeros(0)
        self.P = np.zeros((0, 0))
        self._slots: dict[object, int] = {}  # CURRENT / NodeKey (targets) / ("J", target_id) -> offset
        self.current_key: NodeKey | None = None
        self._pending: dict[int, RelativePose] = {}  # target id -> first match measurement (image J)

    # --------------------------------------------------------- state helpers
    def _block(self, name) -> slice:
        i = self._slots[name]
        return slice(i, i + 3)

    def _augment(self, name, value: np.ndarray, J_state: np.ndarray, cov_extra: np.ndarray) -> None:
        """Append a pose value = g(state, noise) with d g/d state = J_state (3, n), noise covariance cov_extra."""
        n = self.x.size
        P = np.zeros((n + 3, n + 3))
        P[:n, :n] = self.P
        P[n:, :n] = J_state @ self.P
        P[:n, n:] = P[n:, :n].T
        P[n:, n:] = J_state @ self.P @ J_state.T + cov_extra
        self.x = np.concatenate([self.x, value])
        self.P = 0.5 * (P + P.T)
        self._slots[name] = n

    def _drop(self, name) -> None:
        i = self._slots.pop(name)
        keep = np.r_[0:i, i + 3 : self.x.size]
        self.x, self.P = self.x[keep], self.P[np.ix_(keep, keep)]
        for k, v in self._slots.items():
            if v > i:
                self._slots[k] = v - 3

    def _update(self, innovation: np.ndarray, H: np.ndarray, Rm: np.ndarray, angle_rows: tuple[int, ...]) -> float:
        """Joseph-form EKF update; returns the innovation's squared Mahalanobis norm."""
        y = innovation.copy()
        for r in angle_rows:
            y[r] = wrap_angle(y[r])
        S = H @ self.P @ H.T + Rm
        K = np.linalg.solve(S, H @ self.P).T
        self.x = self.x + K @ y
        for _name, i in self._slots.items():
            self.x[i + 2] = wrap_angle(self.x[i + 2])
        IKH = np.eye(self.x.size) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ Rm @ K.T
        self.P = 0.5 * (self.P + self.P.T)
        return float(y @ np.linalg.solve(S, y))

    def _ok(self, m, note: str = "") -> AddResult:
        return AddResult(AddStatus.ACCEPTED, m, note)

    def _ignore(self, m, reason: str) -> AddResult:
        log.debug("EKF ignores %s: %s", type(m).__name__, reason)
        return AddResult(AddStatus.IGNORED, m, reason)

    def _set_current(self, key: NodeKey, value: np.ndarray, cov: np.ndarray) -> None:
        """(Re)start the current pose, uncorrelated with the saved poses."""
        if self.CURRENT in self._slots:
            self._drop(self.CURRENT)
        self._augment(self.CURRENT, value, np.zeros((3, self.x.size)), cov)
        self.current_key = key

    # --------------------------------------------------------- measurements
    def add(self, m: Measurement) -> AddResult:
        if isinstance(m, OdometryStep):
            return self._odometry(m)
        if isinstance(m, PoseCoincidence):
            return self._coincidence(m)
        if isinstance(m, RelativePose):
            return self._relative(m)
        if isinstance(m, PosePrior):
            return self._prior(m)
        if isinstance(m, Range):
            return self._ignore(m, "the thesis EKF has no range observation")
        return AddResult(AddStatus.REJECTED, m, f"not a measurement: {type(m).__name__}")

    def _odometry(self, m: OdometryStep) -> AddResult:
        if self.current_key is None or m.from_key != self.current_key:
            return self._ignore(m, f"the EKF is at {self.current_key}, the step starts at {m.from_key}")
        b = self._block(self.CURRENT)
        G, V = odometry.jacobians_G_V(self.x[b][2], m.beta_rad, m.dist_m)
        M = odometry.step_covariance_M(m.sigma_beta_rad, m.sigma_dist_m)
        self.x[b] = odometry.propagate(self.x[b], m.beta_rad, m.dist_m)
        n = self.x.size
        F = np.eye(n)
        F[b, b] = G
        Q = np.zeros((n, n))
        Q[b, b] = V @ M @ V.T + _rot3(self.x[b][2]) @ self.config.odometry_model.floor @ _rot3(self.x[b][2]).T
        self.P = F @ self.P @ F.T + Q
        self.P = 0.5 * (self.P + self.P.T)
        self.current_key = m.to_key
        return self._ok(m)

    def _coincidence(self, m: PoseCoincidence) -> AddResult:
        r = np.array([m.dx_m, m.dy_m, m.dtheta_rad])
        Rm = m.covariance_matrix
        node = m.to_key
        if self.current_key is None or m.from_key != self.current_key:
            if node == REFERENCE and m.from_key.kind is NodeKind.ROBOT:
                # (re)start at the reference: P = R * residual^-1 with R the exact origin
                pose, J = inverse_coords(r)
                self._set_current(m.from_key, pose, J @ Rm @ J.T)
                return self._ok(m, "EKF started at the reference")
            return self._ignore(m, f"the EKF is at {self.current_key}, the coincidence is for {m.from_key}")
        bc = self._block(self.CURRENT)
        if node == REFERENCE:
            h, Ha, _ = between_coords(self.x[bc], np.zeros(3))
            H = np.zeros((3, self.x.size))
            H[:, bc] = Ha
            self._update(r - h, H, Rm, (2,))
            return self._ok(m, "observation II (back at the reference)")
        if node in self._slots and self.config.revisit is RevisitMode.RELOCALIZE:
            # at the saved target: P = P_T * residual^-1 (correlated with P_T), the target is unchanged
            self._drop(self.CURRENT)
            bt = self._block(node)
            inv_r, J_inv = inverse_coords(r)
            value, Ja, Jr = compose_coords(self.x[bt], inv_r)
            J_state = np.zeros((3, self.x.size))
            J_state[:, bt] = Ja
            self._augment(self.CURRENT, value, J_state, Jr @ J_inv @ Rm @ J_inv.T @ Jr.T)
            return self._ok(m, f"relocalised on {node}")
        if node in self._slots:
            bt = self._block(node)
            h, Ha, Hb = between_coords(self.x[bc], self.x[bt])
            H = np.zeros((3, self.x.size))
            H[:, bc], H[:, bt] = Ha, Hb
            self._update(r - h, H, Rm, (2,))
            return self._ok(m, f"observation II (revisit of {node})")
        if node.kind is not NodeKind.TARGET:
            return self._ignore(m, f"the thesis EKF keeps only targets and the reference, not {node}")
        value, Ja, Jr = compose_coords(self.x[bc], r)
        J_state = np.zeros((3, self.x.size))
        J_state[:, bc] = Ja
        self._augment(node, value, J_state, Jr @ Rm @ Jr.T)
        note = "target saved"
        first = self._pending.pop(node.index, None)
        if first is not None and ("J", node.index) in self._slots:
            note += "; " + self._observation_I(node, first)
        if ("J", node.index) in self._slots:
            self._drop(("J", node.index))
        return self._ok(m, note)

    def _observation_I(self, node: NodeKey, rp: RelativePose) -> str:
        """Angle from image J to the target (slide 33), with the covariance relative to P_J."""
        bj, bt = self._block(("J", node.index)), self._block(node)
        h, Hj, Ht = between_coords(self.x[bj], self.x[bt])
        if rp.bearing_valid and math.hypot(h[0], h[1]) > 1e-6:
            rho2 = h[0] ** 2 + h[1] ** 2
            # bearing = atan2(hy, hx): d/d(hx, hy) = (-hy, hx) / rho^2
            dB = np.array([-h[1] / rho2, h[0] / rho2, 0.0])
            Hz = np.vstack([dB @ np.hstack([Hj, Ht]), np.hstack([Hj, Ht])[2]])
            z = np.array([rp.bearing_rad, rp.dtheta_rad])
            hz = np.array([math.atan2(h[1], h[0]), h[2]])
            Rm = rp.covariance
        else:
            Hz = np.hstack([Hj, Ht])[2:3]
            z, hz = np.array([rp.dtheta_rad]), np.array([h[2]])
            Rm = np.array([[rp.sigma_dtheta_rad**2]])
        H = np.zeros((Hz.shape[0], self.x.size))
        H[:, bj], H[:, bt] = Hz[:, :3], Hz[:, 3:]
        self._update(z - hz, H, Rm, tuple(range(Hz.shape[0])))
        return f"observation I from {rp.from_key}"

    def _relative(self, m: RelativePose) -> AddResult:
        if m.to_key.kind is NodeKind.TARGET and m.to_key not in self._slots:
            if self.current_key is None or m.from_key != self.current_key:
                return self._ignore(m, f"first match from {m.from_key}, but the EKF is at {self.current_key}")
            if m.to_key.index in self._pending:
                return self._ignore(m, f"{m.to_key} already has its image J")
            bc = self._block(self.CURRENT)
            J_state = np.zeros((3, self.x.size))
            J_state[:, bc] = np.eye(3)
            self._augment(("J", m.to_key.index), self.x[bc].copy(), J_state, np.zeros((3, 3)))
            self._pending[m.to_key.index] = m
            return self._ok(m, f"image J saved for {m.to_key}")
        return self._ignore(m, "the thesis EKF uses a relative pose only as the first match of a target (slide 33)")

    def _prior(self, m: PosePrior) -> AddResult:
        if m.key == REFERENCE:
            return self._ignore(m, "the reference is the EKF's origin")
        if m.key.kind is NodeKind.ROBOT and self.current_key is None:
            self._set_current(m.key, np.array([m.x_m, m.y_m, m.theta_rad]), m.covariance_matrix)
            return self._ok(m, "EKF started at a prior")
        if m.key == self.current_key:
            bc = self._block(self.CURRENT)
            H = np.zeros((3, self.x.size))
            H[:, bc] = np.eye(3)
            self._update(np.array([m.x_m, m.y_m, m.theta_rad]) - self.x[bc], H, m.covariance_matrix, (2,))
            return self._ok(m)
        return self._ignore(m, f"prior on {m.key}, which is not the current pose")

    # --------------------------------------------------------- queries
    def _name(self, gkey: int):
        if self.current_key is not None and gkey == to_gtsam(self.current_key):
            return self.CURRENT
        for k in self._slots:
            if isinstance(k, NodeKey) and to_gtsam(k) == gkey:
                return k
        if gkey == to_gtsam(REFERENCE):
            return REFERENCE
        return None

    def _has(self, gkey: int) -> bool:
        return self._name(gkey) is not None

    def _target_ids(self) -> list[int]:
        return [k.index for k in self._slots if isinstance(k, NodeKey) and k.kind is NodeKind.TARGET]

    def _pose2(self, gkey: int) -> gtsam.Pose2:
        name = self._name(gkey)
        if name == REFERENCE:
            return gtsam.Pose2()
        return gtsam.Pose2(*self.x[self._block(name)])

    def _coords_cov(self, names: list) -> np.ndarray:
        idx = []
        for n in names:
            idx.append(None if n == REFERENCE else self._slots[n])
        out = np.zeros((3 * len(names), 3 * len(names)))
        for a, ia in enumerate(idx):
            for b, ib in enumerate(idx):
                if ia is not None and ib is not None:
                    out[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] = self.P[ia : ia + 3, ib : ib + 3]
        return out

    def _to_tangent(self, names: list, cov: np.ndarray) -> np.ndarray:
        A = np.zeros_like(cov)
        for a, n in enumerate(names):
            th = 0.0 if n == REFERENCE else self.x[self._slots[n] + 2]
            A[3 * a : 3 * a + 3, 3 * a : 3 * a + 3] = _rot3(th).T
        return A @ cov @ A.T

    def _marginal_tangent(self, gkey: int) -> np.ndarray:
        names = [self._name(gkey)]
        return self._to_tangent(names, self._coords_cov(names))

    def _joint_tangent(self, gkeys: list[int]) -> np.ndarray:
        names = [self._name(g) for g in gkeys]
        return self._to_tangent(names, self._coords_cov(names))


def _rot3(th: float) -> np.ndarray:
    R = np.eye(3)
    R[:2, :2] = _rot(th)
    return R
