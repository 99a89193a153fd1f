"""Compiled (numba) hot loops of the planar relative-pose pipeline (seed slides 14-15; issue 3: speed).

What each kernel computes is defined by its pure-numpy (or PoseLib) reference, which stays where it
was and is what tests/geometry/test_kernels.py compares against:
- `prosac_2pt`: `prosac.run_sac` (PROSAC, Chum & Matas 2005, or RANSAC) with
  `planar_essential.solve_2pt_closed` and `SampsonData.sq`: same growth function, non-randomness /
  maximality termination tested at the same batch ends, full-set guard and soft score; one sample at
  a time and its own random stream, so individual draws differ;
- `solve_2pt_one`: one row of `planar_essential.solve_2pt_closed`;
- `refine_lm`: `refine.refine_planar` (same damping schedule, stopping rules, exact Jacobian);
- `refine_rounds`: `relpose._refine_rounds_reference` (cheirality, LM, re-selection of inliers);
- `sampson_res`: `SampsonData.residuals`; `sampson_rows`: the rows `SampsonData` precomputes;
  `depths`: `planar_essential.triangulate_depths`;
- `plane_fit`: `relpose._plane_homography_reference` (`fit_planar_homography`, `transfer_errors`);
- `parallax_median_px`: the median of `planar_essential.parallax_px`;
- `refine_general_rounds` / `lm_general`: `general.refine_general` (PoseLib's truncated-loss
  `refine_relative_pose`; same cost, analytic Jacobian, own damping: the same minimum);
- `general_res`: `general.general_sampson`; `general_covariance`: `general.general_covariance`.

Why compiled: on rendered room views a call of the pipeline was thousands of tiny numpy calls
(PROSAC 0.9 ms, refinement rounds 0.9 ms, plane test 1.4 ms of 3.9 ms per call); compiled they
cost a few percent of that. `cache=True` keeps the compiled code in numba's cache (`__pycache__`):
the first import after this file changes compiles for about 20-40 s, later processes load it in
about 1 s; `warm_up()` compiles/loads explicitly (benchmarks call it before timing).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

log = logging.getLogger(__name__)

_PI = math.pi


@njit(cache=True, inline="always")
def _wrap(a):
    return _PI - ((_PI - a) % (2.0 * _PI))


@njit(cache=True, inline="always")
def _sq_one(D, F, i, cg, sg, cb, sb, v0, v1, v2, v3, v4):
    num = D[i, 0] * cg + D[i, 1] * sg + D[i, 2] * cb + D[i, 3] * sb
    den = F[i, 0] * v0 + F[i, 1] * v1 + F[i, 2] * v2 + F[i, 3] * v3 + F[i, 4] * v4
    return num * num / (den + 1e-300)


@njit(cache=True)
def sampson_res(D, F, b, d):
    """(N,) signed Sampson errors of model (b, d) from the precomputed rows D (N, 4), F (N, 5)."""
    g = d - b
    cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    v0, v1, v2, v3, v4 = cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb
    n = D.shape[0]
    out = np.empty(n)
    for i in range(n):
        num = D[i, 0] * cg + D[i, 1] * sg + D[i, 2] * cb + D[i, 3] * sb
        den = F[i, 0] * v0 + F[i, 1] * v1 + F[i, 2] * v2 + F[i, 3] * v3 + F[i, 4] * v4
        out[i] = num / math.sqrt(max(den, 1e-300))
    return out


@njit(cache=True)
def solve_2pt_one(xa, xb, s0, s1, out):
    """Closed-form 2-point solutions of sample (s0, s1) into out (2, 2) rows (bearing, dtheta); returns count."""
    ya1, ya2, yb1, yb2 = xa[s0, 1], xa[s1, 1], xb[s0, 1], xb[s1, 1]
    P0, P1, P2, P3 = ya1 * xb[s0, 0], -ya1, ya2 * xb[s1, 0], -ya2
    Q0, Q1, Q2, Q3 = yb1 * xa[s0, 0], yb1, yb2 * xa[s1, 0], yb2
    detP = P0 * P3 - P1 * P2
    detQ = Q0 * Q3 - Q1 * Q2
    use_q = abs(detQ) >= abs(detP)
    if use_q:
        X00, X01, X10, X11 = P0, P1, P2, P3
        Y00, Y01, Y10, Y11 = Q0, Q1, Q2, Q3
        detY = detQ
    else:
        X00, X01, X10, X11 = Q0, Q1, Q2, Q3
        Y00, Y01, Y10, Y11 = P0, P1, P2, P3
        detY = detP
    B00 = Y11 * X00 - Y01 * X10
    B01 = Y11 * X01 - Y01 * X11
    B10 = -Y10 * X00 + Y00 * X10
    B11 = -Y10 * X01 + Y00 * X11
    dy2 = detY * detY
    S00 = B00 * B00 + B10 * B10 - dy2
    S11 = B01 * B01 + B11 * B11 - dy2
    S01 = B00 * B01 + B10 * B11
    m0, a, c = 0.5 * (S00 + S11), 0.5 * (S00 - S11), S01
    rho = math.hypot(a, c)
    scale = abs(Y00 * Y11) + abs(Y01 * Y10)
    if not ((abs(detY) > 1e-9 * scale) and (scale > 1e-300) and (rho > 1e-12 * dy2) and (abs(m0) <= rho)):
        return 0
    phi = math.atan2(c, a)
    delta = math.acos(min(1.0, max(-1.0, -m0 / rho)))
    for k in range(2):
        tau = 0.5 * (phi + delta) if k == 0 else 0.5 * (phi - delta)
        cx, sx = math.cos(tau), math.sin(tau)
        yx = (B00 * cx + B01 * sx) / detY
        yy = (B10 * cx + B11 * sx) / detY
        ang_y = math.atan2(yy, yx)
        if use_q:
            g, b = tau, ang_y
        else:
            g, b = ang_y, tau
        out[k, 0] = b
        out[k, 1] = _wrap(g + b)
    return 2


@njit(cache=True, inline="always")
def _k_scalar(p, eta):
    if p >= 1.0:
        return 1.0
    if p <= 0.0:
        return np.inf
    return math.log(1.0 - eta) / math.log1p(-p)


@njit(cache=True)
def prosac_2pt(xa, xb, D, F, thr, prosac, max_it, min_it, eta, full_conf, Tp_all, i_min, pre_size, seed, batch_size):
    """PROSAC (prosac=True) or RANSAC over the closed-form 2-point solver; see `prosac.run_sac`.

    Tp_all (N - 1,): the growth function T'_n for n = 2..N; i_min (N - 1,): non-randomness minima.
    pre_size: size of the fixed random subset of preemptive scoring (0, or N <= 2 pre_size: off): a
    hypothesis is scored on all data only when its inlier count on the subset reaches the best one's
    minus a margin.
    Returns (model (2,), mask (N,), count, iterations, hypotheses, subset size n*, found).
    """
    np.random.seed(seed)
    N = xa.shape[0]
    # the fixed random subset of the preemptive scoring (partial Fisher-Yates, sorted)
    if pre_size > 0 and N > 2 * pre_size:
        perm = np.arange(N)
        for q in range(pre_size):
            j = q + int(np.random.random() * (N - q))
            perm[q], perm[j] = perm[j], perm[q]
        pre_idx = np.sort(perm[:pre_size])
    else:
        pre_idx = np.zeros(0, dtype=np.int64)
    m = 2
    thr2 = thr * thr
    inv_thr2 = 1.0 / thr2
    best_key = -np.inf
    best_b = 0.0
    best_d = 0.0
    best_mask = np.zeros(N, dtype=np.bool_)
    cur = np.zeros(N, dtype=np.bool_)
    best_count = 0
    best_pre = -1
    found = False
    n_star = N
    grow_cap = N
    k_max = float(max_it)
    t = 0
    hyps = 0
    kp = 0  # growth-function pointer: smallest index with Tp_all[kp] >= t
    models = np.empty((2, 2))
    npre = pre_idx.shape[0]
    I_n = np.empty(N - 1)
    boundary = 0
    batches = 0
    while True:
        if t >= boundary:
            # termination is tested at the ends of the reference's batches (8, 16, 32, 64, 64, ... samples)
            if not (t < min(k_max, max_it) or t < min_it):
                break
            boundary = t + min(batch_size, 8 << min(batches, 10), max(1, max_it - t))
            batches += 1
        t += 1
        if prosac:
            while kp < N - 2 and Tp_all[kp] < t:
                kp += 1
            k_idx = min(kp, grow_cap - m)
            lim = k_idx + m
            forced = lim - 1 if t <= Tp_all[k_idx] else -1
        else:
            lim = N
            forced = -1
        # two distinct indices in [0, lim), the second one `forced` when set
        if forced >= 0:
            s1 = forced
            s0 = int(np.random.random() * (lim - 1))
            if lim - 1 <= 0:
                continue
        else:
            s0 = int(np.random.random() * lim)
            s1 = int(np.random.random() * (lim - 1))
            if s1 >= s0:
                s1 += 1
        if s0 == s1:
            continue
        nm = solve_2pt_one(xa, xb, s0, s1, models)
        for j in range(nm):
            b, d = models[j, 0], models[j, 1]
            g = d - b
            cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
            v0, v1, v2, v3, v4 = cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb
            hyps += 1
            if npre > 0:
                cp = 0
                for q in range(npre):
                    if _sq_one(D, F, pre_idx[q], cg, sg, cb, sb, v0, v1, v2, v3, v4) < thr2:
                        cp += 1
                if cp < 0.75 * best_pre - 3:
                    continue
            count = 0
            soft = 0.0
            for i in range(N):
                r2 = _sq_one(D, F, i, cg, sg, cb, sb, v0, v1, v2, v3, v4)
                if r2 < thr2:
                    cur[i] = True
                    count += 1
                    soft += 1.0 - r2 * inv_thr2
                else:
                    cur[i] = False
            key = count + soft / (N + 1.0)
            if key > best_key:
                best_key = key
                best_b, best_d = b, d
                best_mask[:] = cur
                best_count = count
                found = True
                if npre > 0:
                    cp = 0
                    for q in range(npre):
                        if cur[pre_idx[q]]:
                            cp += 1
                    best_pre = cp
                if prosac:
                    acc = 0
                    for i in range(N):
                        if best_mask[i]:
                            acc += 1
                        if i >= m - 1:
                            I_n[i - (m - 1)] = acc
                    best_p = -1.0
                    idx = -1
                    for q in range(N - 1):
                        if I_n[q] >= i_min[q]:
                            n = q + m
                            p = 1.0
                            for r in range(m):
                                p *= min(1.0, max(0.0, (I_n[q] - r) / (n - r)))
                            if p > best_p:
                                best_p = p
                                idx = q
                    if idx >= 0:
                        kv = _k_scalar(best_p, eta)
                        n_star = idx + m
                        k_full = 0.0
                        if full_conf > 0:
                            k_full = _k_scalar((best_count / N) ** m, full_conf)
                        k_max = min(float(max_it), max(kv, k_full))
                        grow_cap = N if k_full > kv else n_star
                else:
                    k_max = min(float(max_it), _k_scalar((best_count / N) ** m, eta))
    model = np.array([best_b, best_d])
    return model, best_mask, best_count, t, hyps, (n_star if prosac else N), found


@njit(cache=True)
def _gram(D, F, idx, b, d):
    """G = X^T X (3, 3) of X = `SampsonData.residuals_jacobian` (residuals, exact Jacobian) on rows idx."""
    g = d - b
    cb, sb, cg, sg = math.cos(b), math.sin(b), math.cos(g), math.sin(g)
    v0, v1, v2, v3, v4 = cg * cg, cg * sg, cb * cb, cb * sb, sg * sg + sb * sb
    G = np.zeros((3, 3))
    for k in range(idx.shape[0]):
        i = idx[k]
        D0, D1, D2, D3 = D[i, 0], D[i, 1], D[i, 2], D[i, 3]
        den = F[i, 0] * v0 + F[i, 1] * v1 + F[i, 2] * v2 + F[i, 3] * v3 + F[i, 4] * v4
        den = max(den, 1e-300)
        w = 1.0 / math.sqrt(den)
        x0 = (D0 * cg + D1 * sg + D2 * cb + D3 * sb) * w
        # exact Jacobian (`SampsonData.residuals_jacobian`): d/db, d/dg of numerator and denominator
        dnb = -D2 * sb + D3 * cb
        dng = -D0 * sg + D1 * cg
        ddb = F[i, 2] * (-2.0 * cb * sb) + F[i, 3] * (cb * cb - sb * sb) + F[i, 4] * (2.0 * sb * cb)
        ddg = F[i, 0] * (-2.0 * cg * sg) + F[i, 1] * (cg * cg - sg * sg) + F[i, 4] * (2.0 * sg * cg)
        half = 0.5 * x0 / den
        rb_ = dnb * w - half * ddb
        rg_ = dng * w - half * ddg
        x1 = rb_ - rg_
        x2 = rg_
        G[0, 0] += x0 * x0
        G[0, 1] += x0 * x1
        G[0, 2] += x0 * x2
        G[1, 1] += x1 * x1
        G[1, 2] += x1 * x2
        G[2, 2] += x2 * x2
    G[1, 0] = G[0, 1]
    G[2, 0] = G[0, 2]
    G[2, 1] = G[1, 2]
    return G


@njit(cache=True)
def refine_lm(D, F, idx, b, d, max_iterations, step_tol, small_step):
    """`refine.refine_planar` on rows idx.

    Returns (b, d) wrapped, G = X^T X (3, 3) at the last evaluated point (eb, ed) (G[1:, 1:] is JtJ,
    the residuals are those of (eb, ed), as in the reference), iterations, converged.
    """
    G = _gram(D, F, idx, b, d)
    cost = G[0, 0]
    eb, ed = b, d  # the point G was evaluated at
    lam = 1e-8
    it = 0
    converged = False
    for it in range(1, max_iterations + 1):
        g0, g1 = G[1, 0], G[2, 0]
        H00, H01, H11 = G[1, 1], G[1, 2], G[2, 2]
        accepted = False
        for _ in range(6):
            h00, h11 = H00 * (1 + lam), H11 * (1 + lam)
            det = h00 * h11 - H01 * H01
            if not det > 0:
                lam = max(lam * 100.0, 1e-6)
                continue
            db = -(h11 * g0 - H01 * g1) / det
            dd = -(h00 * g1 - H01 * g0) / det
            step = max(abs(db), abs(dd))
            if step < step_tol:
                eb, ed = b, d
                b, d = b + db, d + dd
                converged = True
                break
            G2 = _gram(D, F, idx, b + db, d + dd)
            c2 = G2[0, 0]
            if c2 <= cost * (1.0 + 1e-12):
                b, d, G, cost = b + db, d + dd, G2, c2
                eb, ed = b, d
                lam = max(lam * 0.1, 1e-12)
                accepted = True
                break
            if step < small_step:
                break
            lam = max(lam * 100.0, 1e-6)
        if converged or not accepted:
            converged = True
            break
    # like the reference: residuals and JtJ of the last evaluated point (G), the angles after the last step
    return _wrap(b), _wrap(d), G, eb, ed, it, converged


@njit(cache=True)
def depths(b, d, ra, rb, idx):
    """Depths along ray a and ray b of rows idx (see `planar_essential.triangulate_depths`)."""
    cd, sd = math.cos(d), math.sin(d)
    c0, c2 = -math.sin(b), math.cos(b)
    n = idx.shape[0]
    la = np.empty(n)
    lb = np.empty(n)
    for k in range(n):
        i = idx[k]
        a0, a1, a2 = ra[i, 0], ra[i, 1], ra[i, 2]
        b0 = cd * rb[i, 0] - sd * rb[i, 2]
        b1 = rb[i, 1]
        b2 = sd * rb[i, 0] + cd * rb[i, 2]
        aa = a0 * a0 + a1 * a1 + a2 * a2
        bb = b0 * b0 + b1 * b1 + b2 * b2
        ab = a0 * b0 + a1 * b1 + a2 * b2
        ac = a0 * c0 + a2 * c2
        bc = b0 * c0 + b2 * c2
        det = aa * bb - ab * ab
        if abs(det) < 1e-15:
            det = 1e-15
        la[k] = (bb * ac - ab * bc) / det
        lb[k] = (ab * ac - aa * bc) / det
    return la, lb


@njit(cache=True)
def refine_rounds(D, F, ra, rb, mask, b, d, thr, pure_rotation, rounds, min_k, max_iterations, step_tol, small_step):
    """`relpose._refine_rounds_reference`: cheirality (bearing sign), LM, re-selection (Sampson + positive depths).

    Returns (b, d, mask (N,), fit_mask (N,) the inliers of the last refinement, G (3, 3), eb, ed,
    iterations, converged, have_fit).
    """
    N = D.shape[0]
    mask = mask.copy()
    fit_mask = mask.copy()
    G = np.zeros((3, 3))
    eb, ed = b, d
    it = 0
    conv = False
    have_fit = False
    la_all = np.full(N, np.nan)
    lb_all = np.full(N, np.nan)
    have_depths = False
    for _ in range(max(1, rounds)):
        idx = np.nonzero(mask)[0]
        if not pure_rotation:
            if not have_depths:
                la, lb = depths(b, d, ra, rb, idx)
            else:
                la = la_all[idx]
                lb = lb_all[idx]
            neg = 0
            pos = 0
            for k in range(idx.shape[0]):
                if la[k] < 0 and lb[k] < 0:
                    neg += 1
                elif la[k] > 0 and lb[k] > 0:
                    pos += 1
            if neg > pos:
                b = _wrap(b + _PI)
        b, d, G, eb, ed, it, conv = refine_lm(D, F, idx, b, d, max_iterations, step_tol, small_step)
        fit_mask[:] = mask
        have_fit = True
        r = sampson_res(D, F, b, d)
        new_mask = np.abs(r) < thr
        if not pure_rotation:
            sel = np.nonzero(new_mask)[0]
            la, lb = depths(b, d, ra, rb, sel)
            la_all[:] = np.nan
            lb_all[:] = np.nan
            for k in range(sel.shape[0]):
                new_mask[sel[k]] = la[k] > 0 and lb[k] > 0
                la_all[sel[k]] = la[k]
                lb_all[sel[k]] = lb[k]
            have_depths = True
        if new_mask.sum() < min_k:
            break
        same = True
        for i in range(N):
            if new_mask[i] != mask[i]:
                same = False
                break
        mask = new_mask
        if same:
            break
    return b, d, mask, fit_mask, G, eb, ed, it, conv, have_fit


def warm_up() -> None:
    """Compile (or load from the cache) every kernel on a tiny problem; benchmarks call it before timing."""
    rng = np.random.default_rng(0)
    xa = rng.normal(0, 0.3, (12, 2))
    xb = xa + 0.01
    ra = np.concatenate([xa, np.ones((12, 1))], axis=1)
    rb = np.concatenate([xb, np.ones((12, 1))], axis=1)
    xa0, ya, xb0, yb = xa[:, 0], xa[:, 1], xb[:, 0], xb[:, 1]
    D = np.stack([ya * xb0, -ya, -yb * xa0, -yb], axis=1)
    F = np.stack([ya * ya + xb0 * xb0, -2.0 * xb0, yb * yb + xa0 * xa0, 2.0 * xa0, np.ones_like(xa0)], axis=1)
    Tp = np.arange(1.0, 12.0)
    imin = np.zeros(11)
    for pro in (True, False):
        prosac_2pt(xa, xb, D, F, 0.01, pro, 20, 0, 0.99, 0.95, Tp, imin, 4, 0, 64)
    mask = np.ones(12, dtype=np.bool_)
    refine_rounds(D, F, ra, rb, mask, 0.1, 0.0, 0.01, False, 2, 3, 15, 1e-6, 1e-5)
    sampson_res(D, F, 0.1, 0.0)
    R = np.eye(3)
    tt = np.array([1.0, 0.0, 0.0])
    ones = np.ones(12)
    refine_general_rounds(R, tt, xa, xb, mask, 0.01, 2, 5, ones, 0.0, 0.01)
    refine_general_rounds(R, tt, xa, xb, mask, np.inf, 2, 5, ones, 1e-4, 0.01)
    plane_fit(xa, xb, np.arange(12), 0.01, 2)
    parallax_median_px(0.1, ra, rb, mask, 500.0)
    general_covariance(R, tt, xa, xb, np.arange(12), 1e-5, ones)
    sampson_rows(xa, xb)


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
    less than 1e-7 of it (costs enter the tests in noise variances: 1e-7 of them is far below). Returns (R, t, iterations).
    """
    thr2 = thr * thr
    lam = 1e-4
    it = 0
    for it in range(1, max_iterations + 1):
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


# ------------------------------------------------------------------ single-plane homography
@njit(cache=True)
def _homography_fit(xa, xb, idx):
    """`planar_essential.fit_planar_homography` on rows idx: (H (3, 3), ok)."""
    A = np.zeros((5, 5))
    for k in range(idx.shape[0]):
        i = idx[k]
        xa0, ya, xb0, yb = xa[i, 0], xa[i, 1], xb[i, 0], xb[i, 1]
        # x equation on columns (0, 1, 3, 4), y equation on columns (2, 3, 4)
        rx0, rx1, rx3, rx4 = xa0, 1.0, -xb0 * xa0, -xb0
        ry2, ry3, ry4 = ya, -yb * xa0, -yb
        A[0, 0] += rx0 * rx0
        A[0, 1] += rx0 * rx1
        A[0, 3] += rx0 * rx3
        A[0, 4] += rx0 * rx4
        A[1, 1] += rx1 * rx1
        A[1, 3] += rx1 * rx3
        A[1, 4] += rx1 * rx4
        A[2, 2] += ry2 * ry2
        A[2, 3] += ry2 * ry3
        A[2, 4] += ry2 * ry4
        A[3, 3] += rx3 * rx3 + ry3 * ry3
        A[3, 4] += rx3 * rx4 + ry3 * ry4
        A[4, 4] += rx4 * rx4 + ry4 * ry4
    for a in range(5):
        for b in range(a):
            A[a, b] = A[b, a]
    _, V = np.linalg.eigh(A)
    h = V[:, 0]
    H = np.zeros((3, 3))
    if abs(h[2]) < 1e-12:
        H[:, :] = np.nan
        return H, False
    h = h / h[2]
    H[0, 0], H[0, 2], H[1, 1], H[2, 0], H[2, 2] = h[0], h[1], 1.0, h[3], h[4]
    return H, True


@njit(cache=True)
def _transfer(H, xa, xb, idx, out):
    for k in range(idx.shape[0]):
        i = idx[k]
        a0, a1 = xa[i, 0], xa[i, 1]
        w = H[2, 0] * a0 + H[2, 1] * a1 + H[2, 2]
        ex = (H[0, 0] * a0 + H[0, 1] * a1 + H[0, 2]) / w - xb[i, 0]
        ey = (H[1, 0] * a0 + H[1, 1] * a1 + H[1, 2]) / w - xb[i, 1]
        e = math.sqrt(ex * ex + ey * ey)
        out[k] = e if math.isfinite(e) else np.inf


@njit(cache=True)
def plane_fit(xa, xb, idx, keep_thr, refits):
    """The plane test's homography: fit on rows idx, then up to `refits` refits on the rows it transfers
    better than keep_thr (stopping when fewer than 8 or the same rows). Returns (H, transfer errors of idx).
    Reference: the loop at the top of `relpose._resolve_plane_ambiguity` (`fit_planar_homography`)."""
    n = idx.shape[0]
    herr = np.empty(n)
    H, ok = _homography_fit(xa, xb, idx)
    if not ok:
        herr[:] = np.inf
        return H, herr
    _transfer(H, xa, xb, idx, herr)
    used = np.ones(n, dtype=np.bool_)
    first = True
    for _ in range(refits):
        keep = herr < keep_thr
        nk = keep.sum()
        if nk < 8:
            break
        same = True
        for k in range(n):
            if keep[k] != used[k]:
                same = False
                break
        if same:
            break
        H2, ok = _homography_fit(xa, xb, idx[keep])
        if not ok:
            H = H2
            herr[:] = np.inf
            break
        H = H2
        _transfer(H, xa, xb, idx, herr)
        used = keep
        first = False
    return H, herr


@njit(cache=True)
def parallax_median_px(d, ra, rb, mask, focal_px):
    """Median over rows `mask` of `planar_essential.parallax_px` (angle between ray a and the de-rotated ray b)."""
    cd, sd = math.cos(d), math.sin(d)
    idx = np.nonzero(mask)[0]
    n = idx.shape[0]
    if n == 0:
        return np.nan
    out = np.empty(n)
    for k in range(n):
        i = idx[k]
        # rb @ rot_y(d): row vector times Ry = (x c - z s, y, x s + z c)
        b0 = rb[i, 0] * cd - rb[i, 2] * sd
        b2 = rb[i, 0] * sd + rb[i, 2] * cd
        cosang = ra[i, 0] * b0 + ra[i, 1] * rb[i, 1] + ra[i, 2] * b2
        out[k] = math.acos(min(1.0, max(-1.0, cosang))) * focal_px
    return np.median(out)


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


@njit(cache=True)
def sampson_rows(xa, xb):
    """The rows D (N, 4), F (N, 5) of `planar_essential.SampsonData` from (N, 2) normalised coordinates."""
    n = xa.shape[0]
    D = np.empty((n, 4))
    F = np.empty((n, 5))
    for i in range(n):
        xa0, ya, xb0, yb = xa[i, 0], xa[i, 1], xb[i, 0], xb[i, 1]
        D[i, 0] = ya * xb0
        D[i, 1] = -ya
        D[i, 2] = -yb * xa0
        D[i, 3] = -yb
        F[i, 0] = ya * ya + xb0 * xb0
        F[i, 1] = -2.0 * xb0
        F[i, 2] = yb * yb + xa0 * xa0
        F[i, 3] = 2.0 * xa0
        F[i, 4] = 1.0
    return D, F
