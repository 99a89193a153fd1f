"""Compiled single-plane kernels: the vertical-plane homography fit with its refits and transfer
errors, and the parallax median of the pure-rotation test. References: see `kernels`."""

from __future__ import annotations

import math

import numpy as np

from ._jit import njit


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
    Reference: `relpose_plane.plane_homography_reference` (`fit_planar_homography`)."""
    n = idx.shape[0]
    herr = np.empty(n)
    H, ok = _homography_fit(xa, xb, idx)
    if not ok:
        herr[:] = np.inf
        return H, herr
    _transfer(H, xa, xb, idx, herr)
    used = np.ones(n, dtype=np.bool_)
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

