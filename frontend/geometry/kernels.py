"""Compiled (numba) hot loops of the planar relative-pose pipeline (seed slides 14-15).

What each kernel computes is defined by its pure-numpy (or PoseLib) reference, which stays where it
was and is what tests/geometry/test_kernels.py compares against:
- `prosac_2pt`: `prosac.run_sac` (PROSAC, Chum & Matas 2005, or RANSAC) with
  `planar_essential.solve_2pt_closed` and `SampsonData.sq`: same growth function, non-randomness /
  maximality termination tested at the same batch ends, full-set guard and soft score; one sample at
  a time and its own random stream, so individual draws differ;
- `solve_2pt_one`: one row of `planar_essential.solve_2pt_closed`;
- `refine_lm`: `refine.refine_planar` (same damping schedule, stopping rules, exact Jacobian);
- `refine_rounds`: `relpose_refine.refine_rounds_reference` (cheirality, LM, re-selection of inliers);
- `sampson_res`: `SampsonData.residuals`; `sampson_rows`: the rows `SampsonData` precomputes;
  `depths`: `planar_essential.triangulate_depths`;
- `plane_fit`: `relpose_plane.plane_homography_reference` (`fit_planar_homography`, `transfer_errors`);
- `parallax_median_px`: the median of `planar_essential.parallax_px`;
- `refine_general_rounds` / `lm_general`: `general.refine_general` (PoseLib's truncated-loss
  `refine_relative_pose`; same cost, analytic Jacobian, own damping: the same minimum);
- `general_res`: `general.general_sampson`; `general_covariance`: `general.general_covariance`.

The kernels live in `kernels_planar`, `kernels_general` and `kernels_plane`; this module re-exports
them. Why compiled and what it costs: docs/decisions/0021-compiled-kernels.md. `cache=True` keeps
the compiled code in numba's cache (`__pycache__`): the first use after a kernel file changes
compiles (logged once at INFO, `_jit`), later processes load it in about 1 s; `warm_up()`
compiles/loads explicitly (benchmarks call it before timing).
"""


from __future__ import annotations

import numpy as np

from ._jit import COMPILING_MESSAGE, njit  # noqa: F401
from .kernels_general import (  # noqa: F401
    general_covariance,
    general_res,
    lm_general,
    refine_general_rounds,
)
from .kernels_planar import (  # noqa: F401
    _wrap,
    depths,
    prosac_2pt,
    refine_lm,
    refine_rounds,
    sampson_res,
    sampson_rows,
    solve_2pt_one,
)
from .kernels_plane import parallax_median_px, plane_fit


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
