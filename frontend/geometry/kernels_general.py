"""Compiled 5-DOF (general) kernels: Sampson errors of E = [t]x R, the truncated / Cauchy LM bundle
with inlier rounds, and the covariance reduced to (bearing, dtheta). References: see `kernels`."""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .kernels_planar import _wrap


# ------------------------------------------------------------------ general (5-DOF) refinement
@njit(cache=True)
def general_res(R, t, xa, xb, idx):
    """Signed Sampson errors of E = [t]x R on rows idx (see `general.general_sampson`)."""
    E = _essential(R, t)
    n = idx.shape[0]
    out = np.empty(n)
    for k in range(n):
        i = idx[k]
        num, den = _gen_row(E, xa[i, 0], xa[i, 1], xb[i, 0], xb[i, 1])[5:7]
        out[k] = num / math.sqrt(den)
    return out


@njit(cache=True, inline="always")
def _gen_row(E, a0, a1, b0, b1):
    """One correspondence under E: (e0, e1, e2) = E (a, 1), (f0, f1) = first two of E^T (b, 1), the epipolar
    residual num = (b, 1)^T E (a, 1) and the Sampson denominator den (floored at 1e-300)."""
    e0 = E[0, 0] * a0 + E[0, 1] * a1 + E[0, 2]
    e1 = E[1, 0] * a0 + E[1, 1] * a1 + E[1, 2]
    e2 = E[2, 0] * a0 + E[2, 1] * a1 + E[2, 2]
    f0 = E[0, 0] * b0 + E[1, 0] * b1 + E[2, 0]
    f1 = E[0, 1] * b0 + E[1, 1] * b1 + E[2, 1]
    num = b0 * e0 + b1 * e1 + e2
    den = max(e0 * e0 + e1 * e1 + f0 * f0 + f1 * f1, 1e-300)
    return e0, e1, e2, f0, f1, num, den


@njit(cache=True)
def _tangent(t):
    if abs(t[0]) < 0.9:
        a0, a1, a2 = 1.0, 0.0, 0.0
    else:
        a0, a1, a2 = 0.0, 1.0, 0.0
    u0 = t[1] * a2 - t[2] * a1
    u1 = t[2] * a0 - t[0] * a2
    u2 = t[0] * a1 - t[1] * a0
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    u0, u1, u2 = u0 / nu, u1 / nu, u2 / nu
    B = np.empty((3, 2))
    B[0, 0], B[1, 0], B[2, 0] = u0, u1, u2
    B[0, 1] = t[1] * u2 - t[2] * u1
    B[1, 1] = t[2] * u0 - t[0] * u2
    B[2, 1] = t[0] * u1 - t[1] * u0
    return B


@njit(cache=True)
def _perturb(R, t, B, p):
    """(expm(p[:3]) R, normalise(t + B p[3:])) as `general._perturb`."""
    w0, w1, w2 = p[0], p[1], p[2]
    th = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    if th < 1e-12:
        A = np.eye(3) + K
    else:
        A = np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / (th * th) * (K @ K)
    R2 = A @ R
    t2 = t + B[:, 0] * p[3] + B[:, 1] * p[4]
    t2 = t2 / math.sqrt(t2[0] * t2[0] + t2[1] * t2[1] + t2[2] * t2[2])
    return R2, t2


@njit(cache=True)
def _tcost(r, thr2):
    c = 0.0
    for k in range(r.shape[0]):
        c += min(r[k] * r[k], thr2)
    return c


@njit(cache=True)
def _essential(R, t):
    """E = [t]x R: row 0 = t1 R2 - t2 R1, row 1 = t2 R0 - t0 R2, row 2 = t0 R1 - t1 R0."""
    E = np.empty((3, 3))
    for j in range(3):
        E[0, j] = t[1] * R[2, j] - t[2] * R[1, j]
        E[1, j] = t[2] * R[0, j] - t[0] * R[2, j]
        E[2, j] = t[0] * R[1, j] - t[1] * R[0, j]
    return E


@njit(cache=True, inline="always")
def _loss(z2, thr2, cauchy2):
    """(rho, IRLS weight) of a squared residual z2: truncated, min(z2, thr2), when cauchy2 <= 0; else
    Cauchy, cauchy2 log(1 + z2 / cauchy2) (PoseLib's CAUCHY loss with scale^2 = cauchy2)."""
    if cauchy2 > 0.0:
        q = z2 / cauchy2
        return cauchy2 * math.log1p(q), 1.0 / (1.0 + q)
    if z2 >= thr2:
        return thr2, 0.0
    return z2, 1.0


@njit(cache=True)
def _gen_cost(R, t, xa, xb, idx, thr2, w, cauchy2):
    """Cost sum rho((w_i r_i)^2) of the general Sampson errors r on rows idx (`_loss`; w: (N,) row weights)."""
    E = _essential(R, t)
    c = 0.0
    for k in range(idx.shape[0]):
        i = idx[k]
        a0, a1, b0, b1 = xa[i, 0], xa[i, 1], xb[i, 0], xb[i, 1]
        e0, e1, e2, f0, f1, num, den = _gen_row(E, a0, a1, b0, b1)
        c += _loss(w[i] * w[i] * num * num / den, thr2, cauchy2)[0]
    return c


@njit(cache=True)
def _gen_normal_equations(R, t, B, xa, xb, idx, thr2, w, cauchy2):
    """(J^T W J (5, 5), J^T W r (5,), cost) of the weighted residuals w_i r_i on rows idx: W = w_i^2 times
    the loss's IRLS weight (`_loss`: truncated, 1 below thr^2 and 0 above, or Cauchy).

    Analytic Jacobian: dE/dw_k = [t]x [e_k]x R (rotation on the left), dE/dp_j = [B_j]x R.
    """
    E = _essential(R, t)
    dE = np.empty((5, 3, 3))
    for k in range(3):
        # [e_k]x R rows, then [t]x of that
        W = np.zeros((3, 3))
        for j in range(3):
            if k == 0:
                W[1, j], W[2, j] = -R[2, j], R[1, j]
            elif k == 1:
                W[0, j], W[2, j] = R[2, j], -R[0, j]
            else:
                W[0, j], W[1, j] = -R[1, j], R[0, j]
        for j in range(3):
            dE[k, 0, j] = t[1] * W[2, j] - t[2] * W[1, j]
            dE[k, 1, j] = t[2] * W[0, j] - t[0] * W[2, j]
            dE[k, 2, j] = t[0] * W[1, j] - t[1] * W[0, j]
    for q in range(2):
        u0, u1, u2 = B[0, q], B[1, q], B[2, q]
        for j in range(3):
            dE[3 + q, 0, j] = u1 * R[2, j] - u2 * R[1, j]
            dE[3 + q, 1, j] = u2 * R[0, j] - u0 * R[2, j]
            dE[3 + q, 2, j] = u0 * R[1, j] - u1 * R[0, j]
    H = np.zeros((5, 5))
    g = np.zeros(5)
    Jr = np.empty(5)
    c = 0.0
    for kk in range(idx.shape[0]):
        i = idx[kk]
        a0, a1, b0, b1 = xa[i, 0], xa[i, 1], xb[i, 0], xb[i, 1]
        e0, e1, e2, f0, f1, num, den = _gen_row(E, a0, a1, b0, b1)
        wi2 = w[i] * w[i]
        rho, om = _loss(wi2 * num * num / den, thr2, cauchy2)
        c += rho
        if om == 0.0:
            continue
        om *= wi2
        isd = 1.0 / math.sqrt(den)
        r = num * isd
        for k in range(5):
            d0 = dE[k, 0, 0] * a0 + dE[k, 0, 1] * a1 + dE[k, 0, 2]
            d1 = dE[k, 1, 0] * a0 + dE[k, 1, 1] * a1 + dE[k, 1, 2]
            d2 = dE[k, 2, 0] * a0 + dE[k, 2, 1] * a1 + dE[k, 2, 2]
            h0 = dE[k, 0, 0] * b0 + dE[k, 1, 0] * b1 + dE[k, 2, 0]
            h1 = dE[k, 0, 1] * b0 + dE[k, 1, 1] * b1 + dE[k, 2, 1]
            dnum = b0 * d0 + b1 * d1 + d2
            dden = 2.0 * (e0 * d0 + e1 * d1 + f0 * h0 + f1 * h1)
            Jr[k] = dnum * isd - 0.5 * r * dden / den
        for a in range(5):
            g[a] += om * Jr[a] * r
            for b in range(a, 5):
                H[a, b] += om * Jr[a] * Jr[b]
    for a in range(5):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g, c


@njit(cache=True)
def lm_general(R, t, xa, xb, idx, thr, max_iterations, w, cauchy2):
    """Levenberg-Marquardt of the truncated Sampson cost sum min(r^2, thr^2) over rows idx, 5 DOF
    (with row weights w and cauchy2 > 0: the Cauchy cost of the weighted residuals w_i r_i, `_loss`).

    The cost PoseLib's `refine_relative_pose` minimises with loss TRUNCATED (the product's reference,
    `general.refine_general`): inlier weights 1 below the threshold, 0 above, re-evaluated every
    iteration; rotation updated on the left by the exponential map, translation on its tangent plane;
    analytic Jacobian (`_gen_normal_equations`). Stops when a step is below 1e-9 or lowers the cost by
    less than 1e-7 of it (costs enter the tests in noise variances: 1e-7 of them is far below).
    Returns (R, t, iterations).
    """
    thr2 = thr * thr
    lam = 1e-4
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007  (it: the iteration count returned)
        B = _tangent(t)
        H, g, cost = _gen_normal_equations(R, t, B, xa, xb, idx, thr2, w, cauchy2)
        gmax = 0.0
        for a in range(5):
            gmax = max(gmax, abs(g[a]))
        if gmax < 1e-16:
            break
        accepted = False
        stop = False
        for _ in range(10):
            A = H.copy()
            for a in range(5):
                A[a, a] += lam * H[a, a] + 1e-18
            dp = np.linalg.solve(A, -g)
            step = 0.0
            for a in range(5):
                step = max(step, abs(dp[a]))
            R2, t2 = _perturb(R, t, B, dp)
            c2 = _gen_cost(R2, t2, xa, xb, idx, thr2, w, cauchy2)
            if c2 < cost:
                stop = step < 1e-9 or cost - c2 < 1e-7 * cost
                R, t = R2, t2
                lam = max(lam * 0.1, 1e-10)
                accepted = True
                break
            if step < 1e-9:
                stop = True
                break
            lam = min(lam * 10.0, 1e10)
        if not accepted or stop:
            break
    return R, t, it


@njit(cache=True)
def refine_general_rounds(R, t, xa, xb, mask, thr, rounds, max_iterations, w, cauchy2, select_thr):
    """`general.refine_general`'s loop: LM on the current inliers, re-selection over all rows
    (|w_i r_i| < select_thr; `lm_general` for thr, w, cauchy2).

    Returns (R, t, mask, residuals of all rows, converged = the last round re-selected the same inliers).
    """
    N = xa.shape[0]
    allidx = np.arange(N)
    m = mask.copy()
    r = general_res(R, t, xa, xb, allidx)
    have = False
    done = False
    for _ in range(max(1, rounds)):
        if m.sum() < 6:
            break
        idx = np.nonzero(m)[0]
        R, t, _it = lm_general(R, t, xa, xb, idx, thr, max_iterations, w, cauchy2)
        r = general_res(R, t, xa, xb, allidx)
        have = True
        new = np.abs(w * r) < select_thr
        done = True
        for i in range(N):
            if new[i] != m[i]:
                done = False
                break
        m = new
        if done:
            break
    if not have:
        r = general_res(R, t, xa, xb, allidx)
    return R, t, m, r, done


@njit(cache=True)
def _rt_to_planar(R, t):
    """`planar_essential.Rt_to_planar`: (bearing, dtheta) of a general (R, t)."""
    dtheta = math.atan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2])
    c0 = -(R[0, 0] * t[0] + R[1, 0] * t[1] + R[2, 0] * t[2])
    c2 = -(R[0, 2] * t[0] + R[1, 2] * t[1] + R[2, 2] * t[2])
    return math.atan2(-c0, c2), dtheta


@njit(cache=True)
def general_covariance(R, t, xa, xb, idx, min_sigma, w):
    """`general.general_covariance` on rows idx with row weights w: (cov (2, 2) of (bearing, dtheta), sigma).

    Weighted least squares: sigma^2 of the weighted residuals w_i r_i times (J^T W^2 J)^+ (w = 1: unweighted).

    sigma^2 (J^T J)^+ over the 5 DOF with the analytic Jacobian of `_gen_normal_equations` (the
    reference differentiates numerically), propagated through the planar reduction by a numerical
    Jacobian of `_rt_to_planar` (same steps as the reference).
    """
    B = _tangent(t)
    H, _g, _c = _gen_normal_equations(R, t, B, xa, xb, idx, np.inf, w, 0.0)
    r = general_res(R, t, xa, xb, idx) * w[idx]
    n = idx.shape[0]
    dof = max(n - 5, 1)
    sigma = max(math.sqrt(np.sum(r * r) / dof), min_sigma)
    cov5 = sigma * sigma * np.linalg.pinv(H)
    b0, d0 = _rt_to_planar(R, t)
    G = np.empty((2, 5))
    p = np.zeros(5)
    eps = 1e-7
    for k in range(5):
        p[:] = 0.0
        p[k] = eps
        R2, t2 = _perturb(R, t, B, p)
        b1, d1 = _rt_to_planar(R2, t2)
        G[0, k] = _wrap(b1 - b0) / eps
        G[1, k] = _wrap(d1 - d0) / eps
    return G @ cov5 @ G.T, sigma

