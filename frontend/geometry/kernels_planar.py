"""Compiled planar kernels: Sampson rows and errors, the 2-point solver, PROSAC, the LM refinement
and the refinement rounds (cheirality, inlier re-selection). References: see `kernels`."""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit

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
    for it in range(1, max_iterations + 1):  # noqa: B007  (it: the iteration count returned)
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
    """`relpose_refine.refine_rounds_reference`: cheirality (bearing sign), LM, re-selection
    (Sampson + positive depths).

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
