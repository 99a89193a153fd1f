"""The planar essential matrix: model, minimal 2-point and linear 3-point solvers (seed slides 13-15).

Under planar motion the level ("ideal") camera rotates about its vertical axis
(camera y, pointing down; "up" is camera -y) and translates in its x-z plane,
so E = [t]x R has only four non-zero entries (slide 14).

Conventions (verified by tests/geometry against `PinholeCamera.world_to_ideal`):
- Points of image a and b are ideal-frame vectors; X_b = R X_a + t with
  R = Ry(dtheta) (rotation about camera +y by dtheta = heading_b - heading_a,
  CCW positive seen from above) and t = -R M c, where c = (cos b, sin b, 0) is
  the unit direction of centre b in body frame a (bearing b CCW from forward)
  and M maps body to camera axes (cam x = -body y, cam y = -body z, cam z = body x).
- With those, E(bearing, dtheta) =
      [[0,        cos(g), 0      ],
       [-cos(b),  0,      -sin(b)],
       [0,       -sin(g), 0      ]]      g = dtheta - bearing,
  and the epipolar constraint x_b^T E x_a = 0 for normalised x = (x/z, y/z, 1) reads
      ya * (xb cos g - sin g) - yb * (xa cos b + sin b) = 0.
  It is linear in w = (cos g, sin g, cos b, sin b): row (ya xb, -ya, -yb xa, -yb).
  E and -E are the same constraint: (b, g) ~ (b + pi, g + pi) keeps dtheta and
  flips the bearing; positive depths (cheirality) pick one.

Solvers are batched (K samples at once, numpy) so PROSAC evaluates many
hypotheses per Python call. Each returns candidate models as rows
(bearing_rad, dtheta_rad) and the sample each came from.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from visnav.se2 import wrap_angle, wrap_angles

log = logging.getLogger(__name__)

# body -> ideal camera axes (cam x = -body y, cam y = -body z, cam z = body x)
M_CAM_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def rot_y(a: float) -> np.ndarray:
    """(3, 3) rotation about camera +y by `a` radians."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def planar_E(bearing_rad: float, dtheta_rad: float) -> np.ndarray:
    """(3, 3) planar essential matrix for (bearing, dtheta), unit baseline."""
    g = dtheta_rad - bearing_rad
    return np.array([[0.0, math.cos(g), 0.0],
                     [-math.cos(bearing_rad), 0.0, -math.sin(bearing_rad)],
                     [0.0, -math.sin(g), 0.0]])


def planar_pose_to_Rt(bearing_rad: float, dtheta_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with X_b = R X_a + t (ideal camera frames, unit baseline) for (bearing, dtheta)."""
    R = rot_y(dtheta_rad)
    c_cam = np.array([-math.sin(bearing_rad), 0.0, math.cos(bearing_rad)])
    return R, -R @ c_cam


def Rt_to_planar(R: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Reduce a general (R, t) (X_b = R X_a + t, ideal frames) to (bearing_rad, dtheta_rad).

    dtheta is the angle of the rotation about the vertical axis closest to R;
    bearing is the direction of centre b (= -R^T t) projected on the floor plane.
    """
    dtheta = math.atan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2])
    c = -R.T @ np.asarray(t, dtype=float)
    return math.atan2(-c[0], c[2]), dtheta


def normalise_rays(rays: np.ndarray) -> np.ndarray:
    """(N, 3) rays with z > 0 -> (N, 2) normalised coordinates (x/z, y/z)."""
    return rays[:, :2] / rays[:, 2:3]


def design_rows(xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(..., N, 2) normalised coords of a and b -> (..., N, 4) rows of the linear constraint on w."""
    ya, yb = xa[..., 1], xb[..., 1]
    return np.stack([ya * xb[..., 0], -ya, -yb * xa[..., 0], -yb], axis=-1)


def _w_to_models(w: np.ndarray) -> np.ndarray:
    """(K, 4) w = (cos g, sin g, cos b, sin b) up to scale -> (K, 2) (bearing, dtheta)."""
    b = np.arctan2(w[:, 3], w[:, 2])
    g = np.arctan2(w[:, 1], w[:, 0])
    return np.stack([b, wrap_angles(g + b)], axis=1)


def solve_3pt_linear(xa: np.ndarray, xb: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear solver (slide 15): the null vector of the (K, m>=3, 4) design matrices.

    Args:
        xa, xb: (N, 2) normalised coordinates in the ideal frames of a and b.
        samples: (K, m) indices, m >= 3.
    Returns:
        models (K', 2) (bearing_rad, dtheta_rad) and owner (K',) index of the sample.
    The linear solution ignores |(cos g, sin g)| = |(cos b, sin b)|; the angles of
    its two halves are taken, which is exact on exact data and the seed of the refinement.
    """
    A = design_rows(xa[samples], xb[samples])  # (K, m, 4)
    _, s, vt = np.linalg.svd(A)
    w = vt[:, -1, :]
    nu, nv = np.hypot(w[:, 0], w[:, 1]), np.hypot(w[:, 2], w[:, 3])
    ok = (nu > 1e-9) & (nv > 1e-9) & (s[:, min(2, s.shape[1] - 1)] > 1e-12 * np.maximum(s[:, 0], 1e-300))
    idx = np.nonzero(ok)[0]
    return _w_to_models(w[idx]), idx


def solve_2pt_minimal(xa: np.ndarray, xb: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimal 2-point solver: the model has 2 DOF (direction and rotation).

    Two rows constrain w in R^4 to a 2-D null space w = l n1 + m n2; the
    quadratic |w[:2]|^2 = |w[2:]|^2 in (l, m) has up to two real roots, each a
    candidate (sign of w is the bearing's pi ambiguity, settled by cheirality).

    Args:
        xa, xb: (N, 2) normalised coordinates; samples: (K, 2) indices.
    Returns:
        models (K', 2) (bearing_rad, dtheta_rad), owner (K',) sample index; K' <= 2K.
    """
    A = design_rows(xa[samples], xb[samples])  # (K, 2, 4)
    _, s, vt = np.linalg.svd(A, full_matrices=True)
    n1, n2 = vt[:, 2, :], vt[:, 3, :]
    # q(l, m) = c0 l^2 + 2 c1 l m + c2 m^2 with q = |u|^2 - |v|^2
    def d(p, q):
        return p[:, 0] * q[:, 0] + p[:, 1] * q[:, 1] - p[:, 2] * q[:, 2] - p[:, 3] * q[:, 3]
    c0, c1, c2 = d(n1, n1), d(n1, n2), d(n2, n2)
    # (l, m) = (cos tau, sin tau): m0 + A cos 2tau + B sin 2tau = 0
    m0, a, b = 0.5 * (c0 + c2), 0.5 * (c0 - c2), c1
    rho = np.hypot(a, b)
    good = (rho > 1e-15) & (np.abs(m0) <= rho) & (s[:, 1] > 1e-12 * np.maximum(s[:, 0], 1e-300))
    phi = np.arctan2(b, a)
    delta = np.arccos(np.clip(-m0 / np.where(rho > 0, rho, 1.0), -1.0, 1.0))
    taus = np.stack([0.5 * (phi + delta), 0.5 * (phi - delta)], axis=1)  # (K, 2)
    w = np.cos(taus)[..., None] * n1[:, None, :] + np.sin(taus)[..., None] * n2[:, None, :]  # (K, 2, 4)
    owner = np.repeat(np.arange(samples.shape[0]), 2)
    w = w.reshape(-1, 4)
    keep = np.repeat(good, 2)
    # a double root (delta = 0) gives one model twice; harmless for scoring
    return _w_to_models(w[keep]), owner[keep]


def sampson_residuals(models: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Signed Sampson errors (normalised units) of (M, 2) models on (N, 2) correspondences -> (M, N)."""
    b = models[:, 0:1]
    g = models[:, 1:2] - b
    cb, sb, cg, sg = np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    xa0, ya, xb0, yb = xa[None, :, 0], xa[None, :, 1], xb[None, :, 0], xb[None, :, 1]
    p = xb0 * cg - sg          # (E^T xb)_1
    q = xa0 * cb + sb          # -(E xa)_1
    num = ya * p - yb * q
    den = (cg * ya) ** 2 + q * q + (cb * yb) ** 2 + p * p
    return num / np.sqrt(np.maximum(den, 1e-300))


def sampson_sq(models: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """Squared Sampson errors (normalised units^2) of (M, 2) models on (N, 2) correspondences -> (M, N)."""
    b = models[:, 0:1]
    g = models[:, 1:2] - b
    cb, sb, cg, sg = np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    ya, yb = xa[None, :, 1], xb[None, :, 1]
    p = xb[None, :, 0] * cg - sg
    q = xa[None, :, 0] * cb + sb
    num = ya * p - yb * q
    return num * num / ((cg * cg) * (ya * ya) + q * q + (cb * cb) * (yb * yb) + p * p + 1e-300)


def sampson_and_jacobian(bearing_rad: float, dtheta_rad: float, xa: np.ndarray, xb: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Sampson residuals (N,) and their Jacobian (N, 2) w.r.t. (bearing, dtheta), analytic."""
    b, g = bearing_rad, dtheta_rad - bearing_rad
    cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    xa0, ya, xb0, yb = xa[:, 0], xa[:, 1], xb[:, 0], xb[:, 1]
    p = xb0 * cg - sg
    q = xa0 * cb + sb
    ya2, yb2 = ya * ya, yb * yb
    num = ya * p - yb * q
    den = (cg * cg) * ya2 + q * q + (cb * cb) * yb2 + p * p
    inv = 1.0 / np.sqrt(np.maximum(den, 1e-300))
    r = num * inv
    # derivatives w.r.t. b (g fixed) and g
    dp_dg = -xb0 * sg - cg
    dq_db = cb - xa0 * sb
    half_r_over_den = 0.5 * r * inv * inv
    dr_db = (-yb * dq_db) * inv - half_r_over_den * (2.0 * q * dq_db - (2.0 * cb * sb) * yb2)
    dr_dg = (ya * dp_dg) * inv - half_r_over_den * (2.0 * p * dp_dg - (2.0 * cg * sg) * ya2)
    J = np.empty((r.shape[0], 2))
    J[:, 0] = dr_db - dr_dg   # (bearing, dtheta): g = dtheta - bearing
    J[:, 1] = dr_dg
    return r, J


def sampson_and_jacobian_gn(bearing_rad: float, dtheta_rad: float, xa: np.ndarray, xb: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Sampson residuals (N,) and the Gauss-Newton Jacobian (N, 2) with the Sampson weight held fixed.

    The weight 1/sqrt(den) varies slowly with the parameters; dropping its derivative
    (iteratively reweighted algebraic least squares) changes the Jacobian by O(residual),
    leaves the fixed point unchanged and costs half the operations of `sampson_and_jacobian`.
    """
    b, g = bearing_rad, dtheta_rad - bearing_rad
    cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    xa0, ya, xb0, yb = xa[:, 0], xa[:, 1], xb[:, 0], xb[:, 1]
    p = xb0 * cg - sg
    q = xa0 * cb + sb
    num = ya * p - yb * q
    w = 1.0 / np.sqrt((cg * cg) * (ya * ya) + q * q + (cb * cb) * (yb * yb) + p * p)
    r = num * w
    J = np.empty((r.shape[0], 2))
    dr_dg = (ya * w) * (-xb0 * sg - cg)
    J[:, 0] = (yb * w) * (xa0 * sb - cb) - dr_dg
    J[:, 1] = dr_dg
    return r, J


def triangulate_depths(bearing_rad: float, dtheta_rad: float, rays_a: np.ndarray, rays_b: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Depths (N,), (N,) of each correspondence along ray a and ray b (midpoint method, unit baseline)."""
    cd, sd = math.cos(dtheta_rad), math.sin(dtheta_rad)
    c0, c2 = -math.sin(bearing_rad), math.cos(bearing_rad)  # centre b in frame a (y = 0)
    a0, a1, a2 = rays_a[:, 0], rays_a[:, 1], rays_a[:, 2]
    # R^T x_b with R = Ry(dtheta)
    b0 = cd * rays_b[:, 0] - sd * rays_b[:, 2]
    b1 = rays_b[:, 1]
    b2 = sd * rays_b[:, 0] + cd * rays_b[:, 2]
    aa = a0 * a0 + a1 * a1 + a2 * a2
    bb = b0 * b0 + b1 * b1 + b2 * b2
    ab = a0 * b0 + a1 * b1 + a2 * b2
    ac = a0 * c0 + a2 * c2
    bc = b0 * c0 + b2 * c2
    det = aa * bb - ab * ab
    det = np.where(np.abs(det) < 1e-15, 1e-15, det)
    return (bb * ac - ab * bc) / det, (ab * ac - aa * bc) / det


def parallax_px(dtheta_rad: float, rays_a: np.ndarray, rays_b: np.ndarray, focal_px: float) -> np.ndarray:
    """(N,) angle between ray a and the de-rotated ray b, in pixels at `focal_px` (0 for pure rotation)."""
    return rotation_parallax_px(rot_y(dtheta_rad), rays_a, rays_b, focal_px)


def rotation_parallax_px(R: np.ndarray, rays_a: np.ndarray, rays_b: np.ndarray, focal_px: float) -> np.ndarray:
    """`parallax_px` for any rotation R of X_b = R X_a (the general 5-DOF estimate; planar: `rot_y`)."""
    cosang = np.clip(np.einsum("ij,ij->i", rays_a, rays_b @ R), -1.0, 1.0)
    return np.arccos(cosang) * focal_px


def fit_planar_homography(xa: np.ndarray, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homography of a vertical plane under planar motion, H = Ry + t n^T / d with y row (0, 1, 0).

    Linear fit of h = (h00, h02, h11, h20, h22) to (N, 2) normalised correspondences.
    Returns H (3, 3) scaled so that H[1, 1] = 1, and the (N,) transfer errors
    |x_b - H x_a| in normalised units of image b.
    """
    n = xa.shape[0]
    # rows of the x equations (xa, 1, 0, -xb xa, -xb) and of the y equations (0, 0, ya, -yb xa, -yb)
    xa0, xb0, yb = xa[:, 0], xb[:, 0], xb[:, 1]
    Ax = np.stack([xa0, np.ones(n), -xb0 * xa0, -xb0], axis=1)    # columns 0, 1, 3, 4
    Ay = np.stack([xa[:, 1], -yb * xa0, -yb], axis=1)              # columns 2, 3, 4
    AtA = np.zeros((5, 5))
    ix, iy = [0, 1, 3, 4], [2, 3, 4]
    AtA[np.ix_(ix, ix)] = Ax.T @ Ax
    AtA[np.ix_(iy, iy)] += Ay.T @ Ay
    h = np.linalg.eigh(AtA)[1][:, 0]
    if abs(h[2]) < 1e-12:
        return np.full((3, 3), np.nan), np.full(n, np.inf)
    h = h / h[2]
    H = np.array([[h[0], 0.0, h[1]], [0.0, 1.0, 0.0], [h[3], 0.0, h[4]]])
    return H, transfer_errors(H, xa, xb)


def transfer_errors(H: np.ndarray, xa: np.ndarray, xb: np.ndarray) -> np.ndarray:
    """(N,) |x_b - H x_a| in normalised units of image b (inf where H x_a is at infinity)."""
    xa0, ya = xa[:, 0], xa[:, 1]
    w = H[2, 0] * xa0 + H[2, 1] * ya + H[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = 1.0 / w
        ex = (H[0, 0] * xa0 + H[0, 1] * ya + H[0, 2]) * iw - xb[:, 0]
        ey = (H[1, 0] * xa0 + H[1, 1] * ya + H[1, 2]) * iw - xb[:, 1]
        err = np.sqrt(ex * ex + ey * ey)
    return np.where(np.isfinite(err), err, np.inf)


def homography_planar_poses(H: np.ndarray) -> list[tuple[float, float]]:
    """The (up to two) planar poses (bearing_rad, dtheta_rad) whose plane induces H (H[1, 1] = 1).

    H = Ry(dtheta) + t n^T on the x-z block: det(A - R2(theta)) = 0 gives
    cos(th) (a + e) + sin(th) (b - f) = det(A) + 1; t is the column space of A - R2.
    The bearing's sign (pi ambiguity) is left to cheirality.
    """
    a, b, f, e = H[0, 0], H[0, 2], H[2, 0], H[2, 2]
    p, q, r = a + e, b - f, a * e - b * f + 1.0
    rho = math.hypot(p, q)
    if not np.isfinite(rho) or rho < 1e-12 or abs(r) > rho * 1.05:  # noise can push a double root past 1
        return []
    base = math.atan2(q, p)
    dl = math.acos(max(-1.0, min(1.0, r / rho)))
    out = []
    for th in (base + dl, base - dl):
        c, s = math.cos(th), math.sin(th)
        # (x, z) block minus Ry's block; t spans its column space: the top eigenvector of D D^T
        d00, d01, d10, d11 = a - c, b - s, f + s, e - c
        m00, m01, m11 = d00 * d00 + d01 * d01, d00 * d10 + d01 * d11, d10 * d10 + d11 * d11
        lam = 0.5 * (m00 + m11) + math.hypot(0.5 * (m00 - m11), m01)
        if not lam >= 1e-24:
            continue  # H is a pure rotation: no translation direction
        v1 = (m01, lam - m00)
        v2 = (lam - m11, m01)
        tx, tz = v1 if math.hypot(*v1) >= math.hypot(*v2) else v2
        nv = math.hypot(tx, tz)
        if not nv > 0:  # D D^T = lam I: any direction; take the first column of D
            tx, tz, nv = d00, d10, math.hypot(d00, d10)
        tx, tz = tx / nv, tz / nv
        # centre of b in frame a: c = -Ry(th)^T (tx, 0, tz)
        cc0, cc2 = -(c * tx - s * tz), -(s * tx + c * tz)
        out.append((math.atan2(-cc0, cc2), wrap_angle(th)))
    return out


class SampsonData:
    """Per-correspondence terms of the planar Sampson error, precomputed once (speed).

    With w = (cos g, sin g, cos b, sin b) the epipolar numerator is D @ w (D = `design_rows`)
    and the Sampson denominator is F @ v with v = (cos^2 g, cos g sin g, cos^2 b, cos b sin b,
    sin^2 g + sin^2 b) and F rows (ya^2 + xb^2, -2 xb, yb^2 + xa^2, 2 xa, 1): scoring M models
    on N correspondences is two (M, 4/5) x (4/5, N) matrix products instead of ~20 elementwise
    (M, N) passes. Values equal `sampson_sq` / `sampson_residuals` to rounding.
    """

    __slots__ = ("D", "F", "_T", "_sub", "n")

    def __init__(self, xa: np.ndarray, xb: np.ndarray, *, D: np.ndarray | None = None, F: np.ndarray | None = None):
        if D is None:
            xa0, ya, xb0, yb = xa[:, 0], xa[:, 1], xb[:, 0], xb[:, 1]
            D = np.stack([ya * xb0, -ya, -yb * xa0, -yb], axis=1)
            F = np.stack([ya * ya + xb0 * xb0, -2.0 * xb0, yb * yb + xa0 * xa0, 2.0 * xa0, np.ones_like(xa0)], axis=1)
        self.D, self.F = D, F
        self._T = None  # contiguous transposes for (M, 4) @ (4, N) scoring, made on first use
        self._sub = None  # (idx, D[idx].T, F[idx].T) of the last `sq(..., idx)` (PROSAC's fixed preemption set)
        self.n = D.shape[0]

    def subset(self, idx: np.ndarray) -> SampsonData:
        """The terms of correspondences `idx` (indices or a boolean mask)."""
        return SampsonData(None, None, D=self.D[idx], F=self.F[idx])

    def weighted(self, w: np.ndarray) -> SampsonData:
        """The terms whose residuals are w * the Sampson errors (numerator rows scaled; the
        denominator, a squared gradient norm, unchanged): weighted least squares with weights w^2."""
        return SampsonData(None, None, D=self.D * np.asarray(w, dtype=float)[:, None], F=self.F)

    @staticmethod
    def _wv(models: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        b = models[:, 0]
        g = models[:, 1] - b
        cb, sb, cg, sg = np.cos(b), np.sin(b), np.cos(g), np.sin(g)
        W = np.stack([cg, sg, cb, sb], axis=1)
        V = np.stack([cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb], axis=1)
        return W, V

    def sq(self, models: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """(M, N) squared Sampson errors of (M, 2) models (on `idx` only if given)."""
        W, V = self._wv(models)
        if idx is None:
            if self._T is None:
                self._T = (np.ascontiguousarray(self.D.T), np.ascontiguousarray(self.F.T))
            num, den = W @ self._T[0], V @ self._T[1]
        else:
            if self._sub is None or self._sub[0] is not idx:
                self._sub = (idx, np.ascontiguousarray(self.D[idx].T), np.ascontiguousarray(self.F[idx].T))
            num, den = W @ self._sub[1], V @ self._sub[2]
        num *= num
        den += 1e-300
        num /= den
        return num

    def residuals(self, bearing_rad: float, dtheta_rad: float) -> np.ndarray:
        """(N,) signed Sampson errors of one model."""
        b, g = bearing_rad, dtheta_rad - bearing_rad
        cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
        num = self.D @ np.array([cg, sg, cb, sb])
        den = self.F @ np.array([cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb])
        return num / np.sqrt(np.maximum(den, 1e-300))

    def residuals_jacobian(self, bearing_rad: float, dtheta_rad: float) -> np.ndarray:
        """(N, 3): column 0 the Sampson residuals, columns 1-2 their exact Jacobian (bearing, dtheta).

        Same as `sampson_and_jacobian`; Gauss-Newton with it converges to the minimum of the Sampson
        cost (the fixed-weight Jacobian of `residuals_jacobian_gn` converges elsewhere: measured on
        synthetic Gaussian noise, errors 1.31 x the CRLB against 1.11 x at the Sampson minimum).
        """
        return _sampson_exact_X(self.D, self.F, bearing_rad, dtheta_rad)

    def residuals_jacobian_gn(self, bearing_rad: float, dtheta_rad: float) -> np.ndarray:
        """(N, 3): column 0 the Sampson residuals, columns 1-2 the Gauss-Newton Jacobian (bearing, dtheta).

        Same as `sampson_and_jacobian_gn` (Sampson weight held fixed). X.T @ X holds the cost,
        the gradient and J^T J at once.
        """
        b, g = bearing_rad, dtheta_rad - bearing_rad
        cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
        # columns: w, dw/db - dw/dg (bearing with dtheta fixed), dw/dg (= d/d dtheta)
        Wm = np.array([[cg, sg, -sg], [sg, -cg, cg], [cb, -sb, 0.0], [sb, cb, 0.0]])
        X = self.D @ Wm
        den = self.F @ np.array([cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb])
        X *= (1.0 / np.sqrt(np.maximum(den, 1e-300)))[:, None]
        return X


def _sampson_exact_X(D: np.ndarray, F: np.ndarray, bearing_rad: float, dtheta_rad: float) -> np.ndarray:
    """(N, 3): Sampson residuals and their exact Jacobian w.r.t. (bearing, dtheta) from the rows D, F."""
    b, g = bearing_rad, dtheta_rad - bearing_rad
    cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    num = D @ np.array([cg, sg, cb, sb])
    den = np.maximum(F @ np.array([cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb]), 1e-300)
    isd = 1.0 / np.sqrt(den)
    r = num * isd
    # d/db and d/dg of the numerator and the denominator
    dnum_b = D @ np.array([0.0, 0.0, -sb, cb])
    dnum_g = D @ np.array([-sg, cg, 0.0, 0.0])
    dden_b = F @ np.array([0.0, 0.0, -2.0 * cb * sb, cb * cb - sb * sb, 2.0 * sb * cb])
    dden_g = F @ np.array([-2.0 * cg * sg, cg * cg - sg * sg, 0.0, 0.0, 2.0 * sg * cg])
    half = 0.5 * r / den
    dr_b = dnum_b * isd - half * dden_b
    dr_g = dnum_g * isd - half * dden_g
    X = np.empty((r.shape[0], 3))
    X[:, 0] = r
    X[:, 1] = dr_b - dr_g   # bearing with dtheta fixed (g = dtheta - bearing)
    X[:, 2] = dr_g
    return X


def solve_2pt_closed(xa: np.ndarray, xb: np.ndarray, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimal 2-point solver in closed form (same solutions as `solve_2pt_minimal`, no SVD; speed).

    With u = (cos g, sin g), v = (cos b, sin b) each correspondence reads P_i . u = Q_i . v,
    P_i = ya_i (xb_i, -1), Q_i = yb_i (xa_i, 1). Solving the better-conditioned 2x2 system
    (Q v = P u or P u = Q v) for one unit vector in terms of the other, |Y^-1 X x| = |x| is a
    quadratic form in the angle of x with up to two roots (the sign of (u, v) together is the
    bearing's pi ambiguity, left to cheirality).
    """
    s0, s1 = samples[:, 0], samples[:, 1]
    ya1, ya2, yb1, yb2 = xa[s0, 1], xa[s1, 1], xb[s0, 1], xb[s1, 1]
    P = np.stack([ya1 * xb[s0, 0], -ya1, ya2 * xb[s1, 0], -ya2])   # rows P00, P01, P10, P11
    Q = np.stack([yb1 * xa[s0, 0], yb1, yb2 * xa[s1, 0], yb2])
    detP = P[0] * P[3] - P[1] * P[2]
    detQ = Q[0] * Q[3] - Q[1] * Q[2]
    use_q = np.abs(detQ) >= np.abs(detP)  # solve v = Q^-1 P u, else u = P^-1 Q v
    X00, X01, X10, X11 = np.where(use_q, P, Q)
    Y00, Y01, Y10, Y11 = np.where(use_q, Q, P)
    detY = np.where(use_q, detQ, detP)
    # B = adj(Y) X, y = B x / detY; |B x|^2 = detY^2 |x|^2
    B00 = Y11 * X00 - Y01 * X10
    B01 = Y11 * X01 - Y01 * X11
    B10 = -Y10 * X00 + Y00 * X10
    B11 = -Y10 * X01 + Y00 * X11
    dy2 = detY * detY
    S00 = B00 * B00 + B10 * B10 - dy2
    S11 = B01 * B01 + B11 * B11 - dy2
    S01 = B00 * B01 + B10 * B11
    m0, a, c = 0.5 * (S00 + S11), 0.5 * (S00 - S11), S01
    rho = np.hypot(a, c)
    scale = np.abs(Y00 * Y11) + np.abs(Y01 * Y10)
    good = (np.abs(detY) > 1e-9 * scale) & (scale > 1e-300) & (rho > 1e-12 * dy2) & (np.abs(m0) <= rho)
    idx = np.nonzero(good)[0]
    phi = np.arctan2(c[idx], a[idx])
    delta = np.arccos(np.clip(-m0[idx] / rho[idx], -1.0, 1.0))
    tau = np.concatenate([0.5 * (phi + delta), 0.5 * (phi - delta)])
    idx2 = np.concatenate([idx, idx])
    cx, sx = np.cos(tau), np.sin(tau)
    dY = detY[idx2]
    yx = (B00[idx2] * cx + B01[idx2] * sx) / dY
    yy = (B10[idx2] * cx + B11[idx2] * sx) / dY
    ang_x = tau
    ang_y = np.arctan2(yy, yx)
    uq = use_q[idx2]
    g = np.where(uq, ang_x, ang_y)
    b = np.where(uq, ang_y, ang_x)
    order = np.argsort(idx2, kind="stable")
    return np.stack([b, wrap_angles(g + b)], axis=1)[order], idx2[order]
